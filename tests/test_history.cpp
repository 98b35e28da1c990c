// Restoring a document from its deltas (what the store keeps) and collecting patches that no
// face and no possible undo / redo can reach.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <unordered_map>

#include "random_session.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;

namespace {
constexpr int W = 640, H = 480;

void paint_session(Document& doc) {
  const Camera front = view(doc, "front", W, H), back = view(doc, "back", W, H);
  apply_ok(doc, stroke(front, line_points({260, 300}, {400, 300}, 50), 10, kRed), 1);
  apply_ok(doc, stroke(back, line_points({250, 250}, {390, 260}, 50), 12, kBlue, true), 2);
  FillOp fill;
  fill.camera = front;
  fill.point = {330, 300};
  fill.color = kGreen;
  apply_ok(doc, fill, 2);
  apply_ok(doc, UndoOp{}, 1);
  apply_ok(doc, RedoOp{}, 1);
  BoundaryOp b;
  b.edges = {{doc.mesh().faces[10][0], doc.mesh().faces[10][1]}};
  apply_ok(doc, b, 1);
  DunkOp dunk;
  dunk.color = {10, 20, 30, 255};
  apply_ok(doc, dunk, 2);
  apply_ok(doc, UndoOp{}, 2);
}
}  // namespace

TEST(Replay, RestoresTheSameStateAndHistory) {
  auto a = open_document("bunny-npm-lowres.obj");
  paint_session(*a);
  auto b = open_document("bunny-npm-lowres.obj");
  for (const Delta& d : a->history()) {
    auto err = b->replay(d);
    ASSERT_FALSE(err.has_value()) << err->reason;
  }
  EXPECT_EQ(b->state_hash(), a->state_hash());
  EXPECT_EQ(b->seq(), a->seq());
  const Camera cam = view(*a, "front", W, H);
  EXPECT_EQ(b->render(cam), a->render(cam));
  // The undo / redo stacks came back too: the same undo gives the same state on both.
  apply_ok(*a, UndoOp{}, 2);
  apply_ok(*b, UndoOp{}, 2);
  apply_ok(*a, UndoOp{}, 1);
  apply_ok(*b, UndoOp{}, 1);
  EXPECT_EQ(b->state_hash(), a->state_hash());
  // A new operation after the restore continues the patch ids without clashing.
  const Delta da = apply_ok(*a, stroke(cam, line_points({280, 280}, {380, 320}, 20), 6, kRed), 3);
  const Delta db = apply_ok(*b, stroke(cam, line_points({280, 280}, {380, 320}, 20), 6, kRed), 3);
  ASSERT_EQ(da.new_patches.size(), db.new_patches.size());
  EXPECT_EQ(da.new_patches[0]->id, db.new_patches[0]->id);
  EXPECT_EQ(b->state_hash(), a->state_hash());
}

TEST(Replay, RefusesADeltaThatDoesNotFit) {
  auto a = open_document("bunny-npm-lowres.obj");
  paint_session(*a);
  auto b = open_document("bunny-npm-lowres.obj");
  const uint64_t h = b->state_hash();
  auto err = b->replay(a->history()[1]);  // skips seq 1
  ASSERT_TRUE(err.has_value());
  EXPECT_EQ(err->code, "bad_delta");
  Delta bad = a->history()[0];
  bad.faces[0].face = 1u << 30;
  err = b->replay(bad);
  ASSERT_TRUE(err.has_value());
  EXPECT_EQ(b->state_hash(), h);
  EXPECT_EQ(b->seq(), 0u);
}

TEST(Garbage, CollectsPatchesNoUndoCanReach) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Delta x = apply_ok(*doc, stroke(cam, line_points({260, 300}, {400, 300}, 50), 10, kRed), 1);
  apply_ok(*doc, UndoOp{}, 1);
  // Still redoable: nothing may go.
  EXPECT_TRUE(doc->collect_garbage().empty());
  // A new stroke clears user 1's redo: the undone stroke's patch can never come back.
  apply_ok(*doc, stroke(cam, line_points({300, 250}, {300, 350}, 50), 8, kBlue), 1);
  const Image before = doc->render(cam);
  const std::vector<PatchId> dead = doc->collect_garbage();
  ASSERT_EQ(dead.size(), x.new_patches.size());
  EXPECT_EQ(dead[0], x.new_patches[0]->id);
  EXPECT_EQ(doc->patch(dead[0]), nullptr);
  EXPECT_EQ(doc->render(cam), before);
  apply_ok(*doc, UndoOp{}, 1);  // undoing what is left still works
}

TEST(Garbage, StorageStaysBoundedWithACappedUndoDepth) {
  DocumentOptions o;
  o.max_undo_steps = 2;
  auto doc = open_document("bunny-npm-lowres.obj", o);
  const Camera cam = view(*doc, "front", W, H);
  const auto pts = line_points({260, 300}, {400, 300}, 50);
  std::vector<Delta> strokes;
  size_t max_live = 0;
  for (int i = 0; i < 12; ++i) {
    strokes.push_back(apply_ok(*doc, stroke(cam, pts, 12, Rgba8{uint8_t(20 * i), 0, 0, 255}), 1));
    doc->collect_garbage();
    max_live = std::max(max_live, doc->patches().size());
  }
  // Base patch + the current stroke + the two strokes undo can still bring back.
  EXPECT_LE(max_live, 1 + 3 * strokes.back().new_patches.size() + 2);
  EXPECT_EQ(doc->patch(strokes[0].new_patches[0]->id), nullptr);
  apply_ok(*doc, UndoOp{}, 1);
  apply_ok(*doc, UndoOp{}, 1);
  auto none = doc->apply(UndoOp{}, 1);
  EXPECT_TRUE(std::holds_alternative<OpError>(none)) << "only two undo steps are kept";
}

// Three painters on the same faces; undo / redo toggles after a collection must find every
// patch they bring back (a redone operation can be undone again, bringing its `before` back).
TEST(Garbage, ToggledUndoAfterCollectionFindsItsPatches) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const auto pts = line_points({260, 300}, {400, 300}, 50);
  apply_ok(*doc, stroke(cam, pts, 12, kRed), 2);
  apply_ok(*doc, stroke(cam, pts, 12, kGreen), 1);
  apply_ok(*doc, stroke(cam, pts, 12, kBlue), 3);
  apply_ok(*doc, UndoOp{}, 1);  // changes nothing: user 3 painted over
  apply_ok(*doc, UndoOp{}, 3);  // back to user 1's green
  doc->collect_garbage();
  apply_ok(*doc, RedoOp{}, 1);
  apply_ok(*doc, UndoOp{}, 1);  // back to user 2's red
  const Image img = doc->render(cam);
  EXPECT_GT(std::count_if(img.pixels.begin(), img.pixels.end(), [](Rgba8 p) { return same_rgb(p, kRed, 2); }), 1000);
  EXPECT_NO_THROW(doc->state_hash());
}

// Trimming the history of operations no undo / redo can reach keeps every later undo, redo and
// restore exact: a trimmed document and an untrimmed copy stay identical through more painting.
TEST(Garbage, TrimmedHistoryBehavesLikeTheFullOne) {
  DocumentOptions o;
  o.max_undo_steps = 3;
  auto a = open_document("bunny-npm-lowres.obj", o);
  auto b = open_document("bunny-npm-lowres.obj", o);
  const Camera cam = view(*a, "front", W, H);
  size_t faces_before = 0, faces_after = 0;
  for (int i = 0; i < 16; ++i) {
    const UserId user = UserId(1 + i % 2);
    const auto pts = line_points({260.f + 4 * i, 280.f + 3 * i}, {380.f, 320.f - 2 * i}, 30);
    const Operation op = i % 5 == 4 ? Operation(UndoOp{}) : Operation(stroke(cam, pts, 10, Rgba8{uint8_t(15 * i), 90, 200, 255}));
    apply_ok(*a, op, user);
    apply_ok(*b, op, user);
    if (i % 4 == 3) {
      for (const Delta& d : a->history()) faces_before += d.faces.size();
      a->collect_garbage();
      for (const Delta& d : a->history()) faces_after += d.faces.size();
    }
    ASSERT_EQ(a->state_hash(), b->state_hash()) << "after op " << i;
  }
  EXPECT_LT(faces_after, faces_before) << "trimming dropped nothing";
  for (UserId u : {1u, 2u})
    for (int k = 0; k < 3; ++k) {
      auto ra = a->apply(UndoOp{}, u), rb = b->apply(UndoOp{}, u);
      ASSERT_EQ(ra.index(), rb.index());
      ASSERT_EQ(a->state_hash(), b->state_hash());
    }
  EXPECT_EQ(a->render(cam), b->render(cam));
}

// History's memory (DocumentOptions::undo_bytes). With a patch source (the store), patches only
// undo can reach leave memory and come back when undone to: undoing the whole session gives the
// untouched model, pixel for pixel.
TEST(UndoBudget, EvictedPatchesComeBackOnUndo) {
  DocumentOptions o;
  o.undo_bytes = 256 << 10;
  o.refine = false;  // refinement is never undone: the whole session's undo would keep its halves
  auto doc = open_document("spot/spot_triangulated.obj", o);
  std::unordered_map<PatchId, PatchPtr> store;  // stands for the store: every committed patch
  int reads = 0;
  doc->set_patch_source([&](PatchId id) -> PatchPtr {
    ++reads;
    auto it = store.find(id);
    return it == store.end() ? nullptr : it->second;
  });
  const Camera cam = view(*doc, "left", W, H, 2.0f);
  const Image untouched = doc->render(cam);
  const uint64_t untouched_hash = doc->state_hash();
  session::SessionOptions so;
  so.width = W, so.height = H, so.seed = 11;
  session::RandomSession s(*doc, so);
  int painted = 0;
  size_t evicted = 0;
  for (int i = 0; i < 60; ++i) {
    auto r = doc->apply(s.next());
    if (auto* d = std::get_if<Delta>(&r)) {
      ++painted;
      for (const PatchPtr& p : d->new_patches) store[p->id] = p;
    }
    const UndoBudgetResult b = doc->enforce_undo_budget();
    evicted += b.evicted.size();
    EXPECT_TRUE(b.collected.empty() && b.undo_depth.empty());
  }
  EXPECT_GT(evicted, 0u);
  EXPECT_GT(doc->evicted_patch_count(), 0u);
  // Undo reads back what it needs; memory for history was within budget (+ one step's growth).
  for (int i = 0; i < painted; ++i) apply_ok(*doc, UndoOp{});
  EXPECT_GT(reads, 0);
  EXPECT_EQ(doc->state_hash(), untouched_hash);
  EXPECT_EQ(doc->render(cam), untouched);
  // A patch that cannot be read back makes the undo fail with a reason, changing nothing.
  for (int i = 0; i < painted; ++i) apply_ok(*doc, RedoOp{});
  store.clear();
  doc->enforce_undo_budget();
  bool refused = false;
  for (int i = 0; i < painted && !refused; ++i) {
    const uint64_t before = doc->state_hash();
    auto r = doc->apply(UndoOp{});
    if (auto* e = std::get_if<OpError>(&r)) {
      refused = true;
      EXPECT_EQ(e->code, "undo_unavailable");
      EXPECT_EQ(doc->state_hash(), before);
    }
  }
  EXPECT_TRUE(refused);
}

// Without a store the oldest undo steps go instead; what is left undoes exactly, and the
// document says how deep undo now goes.
TEST(UndoBudget, WithoutAStoreTheOldestStepsGo) {
  DocumentOptions o;
  o.undo_bytes = 256 << 10;
  auto doc = open_document("spot/spot_triangulated.obj", o);
  auto ref = open_document("spot/spot_triangulated.obj", {});  // the same strokes, unlimited
  session::SessionOptions so;
  so.width = W, so.height = H, so.seed = 12;
  session::RandomSession s(*doc, so);
  std::vector<StrokeOp> ops;
  std::vector<uint64_t> hash_after;  // reference state after k strokes
  hash_after.push_back(ref->state_hash());
  size_t depth = 0;
  bool told = false;
  for (int i = 0; i < 60; ++i) {
    const StrokeOp op = s.next();
    auto a = doc->apply(op);
    auto b = ref->apply(op);
    ASSERT_EQ(a.index(), b.index());
    if (a.index() != 0) continue;
    ops.push_back(op);
    hash_after.push_back(ref->state_hash());
    const UndoBudgetResult r = doc->enforce_undo_budget();
    for (const auto& [user, d] : r.undo_depth) {
      told = true;
      depth = d;
      EXPECT_EQ(user, 0u);
    }
    EXPECT_TRUE(r.evicted.empty());
  }
  ASSERT_TRUE(told);
  depth = doc->undo_depth(0);
  ASSERT_LT(depth, ops.size());
  ASSERT_GT(depth, 0u);
  EXPECT_EQ(doc->state_hash(), ref->state_hash());
  for (size_t i = 0; i < depth; ++i) apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->state_hash(), hash_after[ops.size() - depth]);
  auto r = doc->apply(UndoOp{});
  ASSERT_TRUE(std::holds_alternative<OpError>(r));
  EXPECT_EQ(std::get<OpError>(r).code, "nothing_to_undo");
}

// Gestures (PROTOCOL.md §4.1): the pieces of one drag are one stroke.
namespace {
// An n x n grid of quads (2 triangles each) in the plane z, over [x0, x1] x [-1, 1].
void add_grid(Mesh& m, int n, float x0, float x1, float z) {
  const uint32_t base = uint32_t(m.positions.size());
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i)
      m.positions.push_back({x0 + (x1 - x0) * float(i) / float(n), -1.0f + 2.0f * float(j) / float(n), z});
  const uint32_t group = uint32_t(m.group_names.size());
  m.group_names.push_back("grid" + std::to_string(group));
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const uint32_t a = base + uint32_t(j * (n + 1) + i), b = a + 1, c = a + uint32_t(n + 1), d = c + 1;
      m.faces.push_back({a, b, d});
      m.faces.push_back({a, d, c});
      m.face_group.push_back(group);
      m.face_group.push_back(group);
    }
}
StrokeOp piece(const Camera& cam, glm::vec2 a, glm::vec2 b, float r, Rgba8 c, uint64_t gesture, bool end = false,
               float opacity = 1.0f) {
  StrokeOp op = stroke(cam, line_points(a, b, 12), r, c, false, opacity);
  op.gesture = gesture;
  op.gesture_end = end;
  return op;
}
const Camera kFront = look_at_camera({0, 0, 4}, {0, 0, 0}, {0, 1, 0}, 40.0f, W, H, 0.1f, 100.0f);
glm::vec2 on_screen(glm::vec3 p) {
  const glm::vec4 c = kFront.proj * kFront.view * glm::vec4(p, 1.0f);
  return {(c.x / c.w * 0.5f + 0.5f) * float(W), (0.5f - c.y / c.w * 0.5f) * float(H)};
}
}  // namespace

// A drag that starts on a front sheet and goes on over a sheet behind it stays on the front
// sheet (the smart brush): its next piece, beginning over the back sheet, continues the front
// sheet's surface and paints nothing there. Sent as separate strokes, that piece paints the back.
TEST(Gesture, ALaterPieceContinuesTheSurfaceTheDragIsOn) {
  for (bool as_gesture : {true, false}) {
    Mesh m;
    add_grid(m, 8, -1.5f, 0.0f, 0.5f);  // front sheet, left half
    add_grid(m, 8, -2.0f, 2.0f, 0.0f);  // back sheet, wider
    auto doc = open_document(std::move(m));
    apply_ok(*doc, DunkOp{kWhite});
    const glm::vec2 a = on_screen({-0.8f, 0.0f, 0.5f}), mid = on_screen({0.3f, 0.0f, 0.0f}), b = on_screen({1.2f, 0.0f, 0.0f});
    apply_ok(*doc, piece(kFront, a, mid, 6, kRed, as_gesture ? 7 : 0), 1);
    auto second = doc->apply(piece(kFront, mid, b, 6, kRed, as_gesture ? 7 : 0, true), 1);
    const Image im = doc->render(kFront);
    const glm::vec2 back_px = on_screen({0.9f, 0.0f, 0.0f});
    const bool back_painted = same_rgb(im.at(int(back_px.x), int(back_px.y)), kRed, 24);
    std::printf("%s: second piece %s, back sheet %s\n", as_gesture ? "one gesture" : "two strokes",
                std::holds_alternative<Delta>(second) ? "painted" : std::get<OpError>(second).code.c_str(),
                back_painted ? "painted" : "not painted");
    EXPECT_EQ(back_painted, !as_gesture);
    EXPECT_TRUE(same_rgb(im.at(int(on_screen({-0.5f, 0, 0.5f}).x), int(on_screen({-0.5f, 0, 0.5f}).y)), kRed, 24));
    EXPECT_EQ(doc->open_gestures(), 0u) << "the last piece ends the gesture";
  }
}

// Undo and redo take a whole gesture, as one operation, and a replay (a restart) agrees.
TEST(Gesture, UndoAndRedoTakeTheWholeGesture) {
  Mesh m;
  add_grid(m, 12, -2.0f, 2.0f, 0.0f);
  auto doc = open_document(m);
  apply_ok(*doc, DunkOp{kWhite}, 1);
  const uint64_t before = doc->state_hash();
  std::vector<Delta> log;
  for (const Delta& d : {apply_ok(*doc, piece(kFront, {150, 240}, {250, 240}, 8, kRed, 3), 1),
                         apply_ok(*doc, piece(kFront, {250, 240}, {350, 260}, 8, kRed, 3), 1),
                         apply_ok(*doc, piece(kFront, {350, 260}, {450, 240}, 8, kRed, 3, true), 1)})
    log.push_back(d);
  EXPECT_EQ(log[0].gesture, log[0].seq);
  EXPECT_EQ(log[1].gesture, log[0].seq);
  EXPECT_EQ(log[2].gesture, log[0].seq);
  const uint64_t painted = doc->state_hash();
  // Another gesture right after: an undo takes only the last one.
  apply_ok(*doc, piece(kFront, {200, 100}, {300, 120}, 6, kBlue, 4), 1);
  apply_ok(*doc, piece(kFront, {300, 120}, {400, 100}, 6, kBlue, 4, true), 1);
  const Delta u1 = apply_ok(*doc, UndoOp{}, 1);
  EXPECT_EQ(u1.targets.size(), 2u);
  EXPECT_EQ(doc->state_hash(), painted);
  const Delta u2 = apply_ok(*doc, UndoOp{}, 1);
  ASSERT_EQ(u2.targets.size(), 3u);
  EXPECT_EQ(u2.targets.front(), log[2].seq);  // the last piece first
  EXPECT_EQ(doc->state_hash(), before);
  for (size_t i = 1; i < u2.faces.size(); ++i) EXPECT_LT(u2.faces[i - 1].face, u2.faces[i].face) << "one change per face";
  const Delta r = apply_ok(*doc, RedoOp{}, 1);
  EXPECT_EQ(r.targets, (std::vector<uint64_t>{log[0].seq, log[1].seq, log[2].seq}));
  EXPECT_EQ(doc->state_hash(), painted);
  // Replayed from its deltas, the document undoes the same way.
  std::vector<Delta> all;
  auto copy = open_document(m);
  // (the history as the store would hand it back)
  for (const Delta& d : doc->history()) ASSERT_FALSE(copy->replay(d).has_value()) << d.seq;
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
  const Delta cu = apply_ok(*copy, UndoOp{}, 1);
  EXPECT_EQ(cu.targets.size(), 3u);
  EXPECT_EQ(copy->state_hash(), before);
}

// Two tabs of one user (one token, so one user for undo): tab B paints between the pieces of tab
// A's drag. A's undo takes its whole gesture (PROTOCOL.md §4.1), B's stroke stays; the next undo
// takes B's; redo brings them back in turn, and a replay agrees.
TEST(Gesture, UndoTakesTheWholeGestureWhenAnotherTabPaintedBetweenItsPieces) {
  Mesh m;
  add_grid(m, 12, -2.0f, 2.0f, 0.0f);
  auto doc = open_document(m);
  auto only_b = open_document(m);
  apply_ok(*doc, DunkOp{kWhite}, 9);  // another user's: not on user 1's stack
  apply_ok(*only_b, DunkOp{kWhite}, 9);
  const uint64_t before = doc->state_hash();
  const uint64_t tab_a = (uint64_t(1) << 32) | 5, tab_b = (uint64_t(2) << 32) | 1;
  const Delta a1 = apply_ok(*doc, piece(kFront, {150, 300}, {300, 300}, 8, kRed, tab_a), 1);
  const StrokeOp b = piece(kFront, {150, 120}, {450, 110}, 6, kBlue, tab_b, true);
  apply_ok(*doc, b, 1);
  apply_ok(*only_b, b, 1);
  const Delta a2 = apply_ok(*doc, piece(kFront, {300, 300}, {450, 320}, 8, kRed, tab_a, true), 1);
  const uint64_t painted = doc->state_hash();
  const Delta u1 = apply_ok(*doc, UndoOp{}, 1);
  EXPECT_EQ(u1.targets, (std::vector<uint64_t>{a2.seq, a1.seq})) << "the whole gesture, the last piece first";
  const Image left = doc->render(kFront), want = only_b->render(kFront);
  int differ = 0;
  for (size_t i = 0; i < left.pixels.size(); ++i) differ += !same_rgb(left.pixels[i], want.pixels[i], 0);
  EXPECT_EQ(differ, 0) << "after A's undo only B's stroke is left";
  const Delta u2 = apply_ok(*doc, UndoOp{}, 1);
  EXPECT_TRUE(u2.targets.empty());
  EXPECT_EQ(u2.target_seq, std::optional<uint64_t>(a1.seq + 1)) << "then B's stroke";
  EXPECT_EQ(doc->state_hash(), before);
  auto none = doc->apply(UndoOp{}, 1);
  EXPECT_TRUE(std::holds_alternative<OpError>(none)) << "everything is undone";
  apply_ok(*doc, RedoOp{}, 1);                 // B's stroke
  const Delta r2 = apply_ok(*doc, RedoOp{}, 1);  // A's gesture, the first piece first
  EXPECT_EQ(r2.targets, (std::vector<uint64_t>{a1.seq, a2.seq}));
  EXPECT_EQ(doc->state_hash(), painted);
  auto copy = open_document(m);
  for (const Delta& d : doc->history()) ASSERT_FALSE(copy->replay(d).has_value()) << d.seq;
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
}

// Opacity composites once over the whole gesture: where two pieces meet (and overlap) the paint
// is no darker than along either piece; two separate strokes leave a darker bead there.
TEST(Gesture, TranslucentPiecesCompositeOnce) {
  for (bool as_gesture : {true, false}) {
    Mesh m;
    add_grid(m, 12, -2.0f, 2.0f, 0.0f);
    auto doc = open_document(std::move(m));
    apply_ok(*doc, DunkOp{kWhite});
    const Rgba8 c{40, 60, 200, 255};
    apply_ok(*doc, piece(kFront, {150, 240}, {320, 240}, 10, c, as_gesture ? 9 : 0, false, 0.5f));
    apply_ok(*doc, piece(kFront, {320, 240}, {490, 240}, 10, c, as_gesture ? 9 : 0, true, 0.5f));
    const Image im = doc->render(kFront);
    const Rgba8 joint = im.at(320, 240), along = im.at(230, 240), later = im.at(410, 240);
    std::printf("%s: along (%d,%d,%d), at the joint (%d,%d,%d), later (%d,%d,%d)\n", as_gesture ? "one gesture" : "two strokes",
                along.r, along.g, along.b, joint.r, joint.g, joint.b, later.r, later.g, later.b);
    if (as_gesture) {
      EXPECT_LE(max_channel_diff(joint, along), 3);
      EXPECT_LE(max_channel_diff(later, along), 3);
    } else {
      EXPECT_GT(max_channel_diff(joint, along), 20) << "separate strokes composite twice where they overlap";
    }
  }
}

// "Paint everything under the brush" (StrokeOp::under, PROTOCOL.md §4.1): every surface the
// centre line passes over is painted, where the smart brush stays on the one it started on; a
// boundary edge still stops the paint's spread.
TEST(Under, PaintsEverySurfaceTheCentrePassesOver) {
  for (bool under : {false, true}) {
    Mesh m;
    add_grid(m, 8, -1.5f, 0.0f, 0.5f);  // front sheet, left half
    add_grid(m, 8, -2.0f, 2.0f, 0.0f);  // back sheet, wider
    auto doc = open_document(std::move(m));
    apply_ok(*doc, DunkOp{kWhite});
    StrokeOp op = stroke(kFront, line_points(on_screen({-0.8f, 0.0f, 0.5f}), on_screen({1.2f, 0.0f, 0.0f}), 24), 6, kRed);
    op.under = under;
    apply_ok(*doc, op);
    const Image im = doc->render(kFront);
    const glm::vec2 front_px = on_screen({-0.5f, 0.0f, 0.5f}), back_px = on_screen({0.9f, 0.0f, 0.0f});
    EXPECT_TRUE(same_rgb(im.at(int(front_px.x), int(front_px.y)), kRed, 24)) << "under " << under;
    EXPECT_EQ(same_rgb(im.at(int(back_px.x), int(back_px.y)), kRed, 24), under)
        << (under ? "under the brush paints the sheet behind" : "the smart brush stays on the front sheet");
  }
}

TEST(Under, StopsAtABoundaryEdge) {
  Mesh m;
  add_grid(m, 8, -2.0f, 2.0f, 0.0f);
  // Mark the grid's middle column line (x = 0: vertex column 4) as a boundary.
  BoundaryOp cut;
  for (uint32_t j = 0; j < 8; ++j) cut.edges.push_back({j * 9 + 4, (j + 1) * 9 + 4});
  auto doc = open_document(std::move(m));
  apply_ok(*doc, DunkOp{kWhite});
  apply_ok(*doc, cut);
  // A vertical stroke just left of the cut, its brush reaching well across it.
  const glm::vec2 top = on_screen({-0.06f, 0.6f, 0.0f}), bottom = on_screen({-0.06f, -0.6f, 0.0f});
  const float r = 3.0f * (on_screen({0.0f, 0.0f, 0.0f}).x - on_screen({-0.06f, 0.0f, 0.0f}).x);
  StrokeOp op = stroke(kFront, line_points(top, bottom, 24), r, kRed);
  op.under = true;
  apply_ok(*doc, op);
  const Image im = doc->render(kFront);
  const glm::vec2 left = on_screen({-0.1f, 0.0f, 0.0f}), right = on_screen({0.05f, 0.0f, 0.0f});
  EXPECT_TRUE(same_rgb(im.at(int(left.x), int(left.y)), kRed, 24));
  EXPECT_TRUE(same_rgb(im.at(int(right.x), int(right.y)), kWhite, 8)) << "paint crossed the marked edge";
}

// Brush hardness (StrokeOp::hardness, PROTOCOL.md §4.1): the rim's profile softens monotonically
// as hardness falls; hardness 1 is the hard brush of before; the centre is full colour always.
TEST(Hardness, SoftensTheRimMonotonically) {
  const float r = 16.0f;
  const glm::vec2 a = on_screen({-1.0f, 0.0f, 0.0f}), b = on_screen({1.0f, 0.0f, 0.0f});
  std::vector<std::vector<float>> profiles;  // per hardness: red amount at distances from the line
  const std::vector<float> at = {0.0f, 0.3f, 0.5f, 0.7f, 0.85f};
  for (float h : {1.0f, 0.6f, 0.2f, 0.0f}) {
    Mesh m;
    add_grid(m, 12, -2.0f, 2.0f, 0.0f);
    auto doc = open_document(std::move(m));
    apply_ok(*doc, DunkOp{kWhite});
    StrokeOp op = stroke(kFront, line_points(a, b, 16), r, kRed);
    op.hardness = h;
    apply_ok(*doc, op);
    const Image im = doc->render(kFront);
    std::vector<float> prof;
    for (float f : at) {
      const glm::vec2 p = (a + b) * 0.5f + glm::vec2(0.0f, f * r);
      const Rgba8 c = im.at(int(std::lround(p.x)), int(std::lround(p.y)));
      prof.push_back(float(255 - int(c.g)) / float(255 - int(kRed.g)));  // 1: red, 0: white
    }
    std::printf("hardness %.1f: red at 0, .3, .5, .7, .85 r: %.2f %.2f %.2f %.2f %.2f\n", double(h), double(prof[0]),
                double(prof[1]), double(prof[2]), double(prof[3]), double(prof[4]));
    profiles.push_back(prof);
  }
  for (const auto& p : profiles) EXPECT_GT(p[0], 0.95f) << "the centre is full colour";
  for (size_t k = 0; k < at.size(); ++k) EXPECT_GT(profiles[0][k], 0.95f) << "hardness 1 is hard out to 0.85 r";
  for (size_t i = 1; i < profiles.size(); ++i)
    for (size_t k = 0; k < at.size(); ++k) EXPECT_LE(profiles[i][k], profiles[i - 1][k] + 0.02f) << i << " " << k;
  EXPECT_LT(profiles[3][3], 0.3f) << "hardness 0: little colour at 0.7 r";
  EXPECT_LT(profiles[2][2], profiles[1][2] - 0.1f) << "softer is visibly softer inside the rim";
}

// Symmetry (StrokeOp::mirror, PROTOCOL.md §4.1): one operation paints the stroke and its mirror
// image across the model's centre plane, in one delta and one undo step.
TEST(Mirror, PaintsTheMirrorImageInTheSameDelta) {
  Mesh m;
  add_grid(m, 12, -2.0f, 2.0f, 0.0f);  // symmetric across x = 0
  m.positions.push_back({9.0f, 0.0f, 0.0f});  // a stray vertex no face uses: it does not move the plane
  auto doc = open_document(std::move(m));
  apply_ok(*doc, DunkOp{kWhite});
  const uint64_t before = doc->state_hash();
  const glm::vec2 a = on_screen({-1.4f, -0.5f, 0.0f}), b = on_screen({-0.4f, 0.6f, 0.0f});
  StrokeOp op = stroke(kFront, line_points(a, b, 20), 7, kRed);
  op.mirror = 'x';
  const Delta d = apply_ok(*doc, op);
  for (size_t i = 1; i < d.faces.size(); ++i) EXPECT_LT(d.faces[i - 1].face, d.faces[i].face) << "one change per face";
  const Image im = doc->render(kFront);
  // Screen x of the plane x = 0 is the middle of the view: the picture is its own mirror image.
  size_t red = 0, unmatched = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W / 2; ++x) {
      if (!same_rgb(im.at(x, y), kRed, 40)) continue;
      ++red;
      bool found = false;
      for (int dx = -1; dx <= 1 && !found; ++dx)
        for (int dy = -1; dy <= 1 && !found; ++dy) {
          const int mx = W - 1 - x + dx, my = y + dy;
          found = mx >= 0 && mx < W && my >= 0 && my < H && same_rgb(im.at(mx, my), kRed, 40);
        }
      unmatched += !found;
    }
  std::printf("mirror: %zu red pixels on the left, %zu without a red pixel within 1 px of their mirror image\n", red, unmatched);
  EXPECT_GT(red, 500u);
  EXPECT_EQ(unmatched, 0u);
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->state_hash(), before) << "one undo takes both";
}

TEST(Mirror, AMirroredDragInPiecesIsOneUndoStep) {
  Mesh m;
  add_grid(m, 12, -2.0f, 2.0f, 0.0f);
  auto doc = open_document(std::move(m));
  apply_ok(*doc, DunkOp{kWhite}, 1);
  const uint64_t before = doc->state_hash();
  // A mirrored drag sent in two pieces: the drag and its mirror image are one gesture.
  const glm::vec2 a = on_screen({-1.0f, 0.2f, 0.0f}), b = on_screen({-0.6f, 0.2f, 0.0f}), c = on_screen({-0.2f, -0.3f, 0.0f});
  StrokeOp p1 = piece(kFront, a, b, 6, kRed, 9), p2 = piece(kFront, b, c, 6, kRed, 9, true);
  p1.mirror = p2.mirror = 'x';
  const Delta d1 = apply_ok(*doc, p1, 1);
  const Delta d2 = apply_ok(*doc, p2, 1);
  EXPECT_EQ(d1.gesture, d1.seq);
  EXPECT_EQ(d2.gesture, d1.seq) << "both pieces, and their mirror images, are one gesture";
  const Delta u = apply_ok(*doc, UndoOp{}, 1);
  EXPECT_EQ(u.targets.size(), 2u);
  EXPECT_EQ(doc->state_hash(), before) << "one undo takes the drag and its mirror image";
}

// ---------------------------------------------------------------------------------------------
// Eraser (StrokeOp::erase, FillOp::erase; PROTOCOL.md §4.1, §4.2): the document's base comes
// back under the brush: the imported texture, or the latest dunk's colour.

namespace {
// PSNR (dB, RGB) of b against a over the pixels where `mask` is set; +inf when equal there.
double psnr_where(const Image& a, const Image& b, const std::vector<uint8_t>& mask) {
  double se = 0;
  size_t n = 0;
  for (size_t i = 0; i < a.pixels.size(); ++i) {
    if (!mask[i]) continue;
    for (int k = 0; k < 3; ++k) {
      const double dd = double((&a.pixels[i].r)[k]) - double((&b.pixels[i].r)[k]);
      se += dd * dd;
    }
    n += 3;
  }
  if (!n || se == 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(255.0 * 255.0 / (se / double(n)));
}
std::vector<uint8_t> changed_mask(const Image& a, const Image& b, int tol) {
  std::vector<uint8_t> m(a.pixels.size(), 0);
  for (size_t i = 0; i < a.pixels.size(); ++i) m[i] = max_channel_diff(a.pixels[i], b.pixels[i]) > tol;
  return m;
}
size_t count_set(const std::vector<uint8_t>& m) { return size_t(std::count(m.begin(), m.end(), uint8_t(1))); }

std::unique_ptr<Document> textured_spot() {
  LoadOptions lo;
  lo.texture_path = mesh_path("spot/spot_texture.png");
  return open_document(load("spot/spot_triangulated.obj", lo));
}
}  // namespace

TEST(Eraser, BringsTheImportedTextureBack) {
  auto doc = textured_spot();
  const Camera cam = view(*doc, "left", W, H);
  const Image textured = doc->render(cam);
  const std::vector<glm::vec2> path = line_points({200, 230}, {440, 250}, 30);
  apply_ok(*doc, stroke(cam, path, 14, kRed));
  const uint64_t painted_hash = doc->state_hash();
  const Image painted = doc->render(cam);
  const std::vector<uint8_t> red = changed_mask(textured, painted, 24);
  // A soft eraser over the first half of the stroke only, wider than the stroke.
  StrokeOp erase = stroke(cam, line_points({190, 229}, {320, 240}, 16), 22, kBlue);
  erase.erase = true;
  const Delta d = apply_ok(*doc, erase);
  EXPECT_EQ(d.op, OpKind::stroke);
  const Image erased = doc->render(cam);
  save(erased, "eraser_spot.png");
  std::vector<uint8_t> back(red.size(), 0), kept(red.size(), 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const size_t i = size_t(y) * W + size_t(x);
      if (!red[i]) continue;
      const glm::vec2 p(float(x) + 0.5f, float(y) + 0.5f);
      if (distance_to_polyline(p, line_points({190, 229}, {320, 240}, 16)) < 22 - 2) back[i] = 1;
      else if (distance_to_polyline(p, line_points({190, 229}, {320, 240}, 16)) > 22 + 2) kept[i] = 1;
    }
  const double db = psnr_where(textured, erased, back);
  size_t still_red = 0;
  for (size_t i = 0; i < kept.size(); ++i) still_red += kept[i] && same_rgb(erased.pixels[i], kRed, 30);
  std::printf("eraser: %zu painted pixels under it come back at %.1f dB; %zu of %zu beyond it are still red\n",
              count_set(back), db, still_red, count_set(kept));
  ASSERT_GT(count_set(back), 1500u);
  EXPECT_GE(db, 35.0) << "the imported texture comes back";
  EXPECT_GT(still_red, count_set(kept) * 95 / 100) << "beyond the eraser the paint stays";
  // Nothing the eraser did not reach changed, and one undo brings the paint back.
  const std::vector<uint8_t> moved = changed_mask(painted, erased, 24);
  size_t stray = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (moved[size_t(y) * W + size_t(x)] &&
          distance_to_polyline({float(x) + 0.5f, float(y) + 0.5f}, line_points({190, 229}, {320, 240}, 16)) > 22 + 2)
        ++stray;
  std::printf("eraser: %zu pixels changed beyond its reach\n", stray);
  // Faces the eraser touched are re-projected at the imported texture's density (finer than the
  // stroke's): the red edge beyond the eraser is resampled, which moves a few of its pixels.
  EXPECT_LE(stray, count_set(kept) / 100);
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->state_hash(), painted_hash);
}

TEST(Eraser, AfterADunkPaintsTheDunkColourAndAfterItsUndoTheTexture) {
  auto doc = textured_spot();
  const Camera cam = view(*doc, "left", W, H);
  const Image textured = doc->render(cam);
  apply_ok(*doc, DunkOp{kGreen});
  const std::vector<glm::vec2> path = line_points({220, 240}, {420, 240}, 20);
  apply_ok(*doc, stroke(cam, path, 12, kRed));
  StrokeOp erase = stroke(cam, path, 20, kBlue);
  erase.erase = true;
  apply_ok(*doc, erase);
  const Image green = doc->render(cam);
  size_t red = 0, under = 0, wrong = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const Rgba8 c = green.at(x, y);
      if (!c.a) continue;
      red += same_rgb(c, kRed, 60);
      if (distance_to_polyline({float(x) + 0.5f, float(y) + 0.5f}, path) < 10) ++under, wrong += !same_rgb(c, kGreen, 2);
    }
  EXPECT_EQ(red, 0u);
  EXPECT_GT(under, 1000u);
  EXPECT_EQ(wrong, 0u) << "after a dunk the base is the dunk's colour";
  // Undo the eraser, the stroke and the dunk: with no dunk in effect the base is the texture.
  for (int i = 0; i < 3; ++i) apply_ok(*doc, UndoOp{});
  apply_ok(*doc, stroke(cam, path, 12, kRed));
  apply_ok(*doc, erase);
  const double db = psnr_covered(textured, doc->render(cam));
  std::printf("eraser after the dunk's undo: %.1f dB against the imported texture\n", db);
  EXPECT_GE(db, 35.0);
}

TEST(Eraser, AsAFillBringsTheRegionBack) {
  auto doc = textured_spot();
  const Camera cam = view(*doc, "left", W, H);
  const Image textured = doc->render(cam);
  apply_ok(*doc, stroke(cam, line_points({240, 220}, {400, 260}, 20), 30, kRed));
  const Image painted = doc->render(cam);
  // The fill takes the clicked colour's texels (the stroke's anti-aliased rim is other colours).
  std::vector<uint8_t> red(painted.pixels.size(), 0);
  for (size_t i = 0; i < red.size(); ++i) red[i] = painted.pixels[i].a && same_rgb(painted.pixels[i], kRed, 8);
  FillOp fill;
  fill.camera = cam;
  fill.point = {320, 240};
  fill.erase = true;
  const uint64_t before = doc->state_hash();
  apply_ok(*doc, fill);
  const Image erased = doc->render(cam);
  save(erased, "eraser_fill_spot.png");
  const double db = psnr_where(textured, erased, red);
  std::printf("fill eraser: %zu painted pixels back at %.1f dB\n", count_set(red), db);
  EXPECT_GT(count_set(red), 5000u);
  EXPECT_GE(db, 35.0);
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->state_hash(), before);
}

// Symmetry works with fill: one operation fills the clicked region and its mirror image.
TEST(Mirror, AFillFillsTheMirrorImageInOneUndoStep) {
  Mesh m;
  add_grid(m, 12, -2.0f, 2.0f, 0.0f);
  auto doc = open_document(std::move(m));
  apply_ok(*doc, DunkOp{kWhite});
  StrokeOp blob = stroke(kFront, line_points(on_screen({-1.2f, 0.0f, 0.0f}), on_screen({-0.6f, 0.3f, 0.0f}), 10), 12, kRed);
  blob.mirror = 'x';
  apply_ok(*doc, blob);
  const uint64_t before = doc->state_hash();
  FillOp fill;
  fill.camera = kFront;
  fill.point = on_screen({-0.9f, 0.15f, 0.0f});
  fill.color = kBlue;
  fill.mirror = 'x';
  apply_ok(*doc, fill);
  const Image im = doc->render(kFront);
  size_t left = 0, right = 0, red = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (same_rgb(im.at(x, y), kRed, 40)) ++red;
      if (!same_rgb(im.at(x, y), kBlue, 40)) continue;
      (x < W / 2 ? left : right)++;
    }
  std::printf("mirrored fill: %zu blue pixels left, %zu right, %zu red left\n", left, right, red);
  EXPECT_GT(left, 1000u);
  EXPECT_GT(right, left * 9 / 10);
  EXPECT_LT(right, left * 11 / 10);
  EXPECT_LT(red, 50u) << "both blobs filled";
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->state_hash(), before);
}

// Pen pressure ([x, y, p] points): it scales the radius ("size") or the opacity ("opacity").
TEST(Pressure, TapersTheSizeOrTheOpacityAlongTheStroke) {
  const glm::vec2 a = on_screen({-1.4f, 0.0f, 0.0f}), b = on_screen({1.4f, 0.0f, 0.0f});
  const std::vector<glm::vec2> pts = line_points(a, b, 29);
  std::vector<float> p(pts.size());
  for (size_t i = 0; i < p.size(); ++i) p[i] = 1.0f - 0.8f * float(i) / float(p.size() - 1);  // 1 -> 0.2
  for (uint8_t drives : {StrokeOp::kPressureSize, StrokeOp::kPressureOpacity}) {
    Mesh m;
    add_grid(m, 12, -2.0f, 2.0f, 0.0f);
    auto doc = open_document(std::move(m));
    apply_ok(*doc, DunkOp{kWhite});
    StrokeOp op = stroke(kFront, pts, 16, kRed);
    op.pressure = p;
    op.pressure_drives = drives;
    apply_ok(*doc, op);
    const Image im = doc->render(kFront);
    // Across the stroke at a quarter and at three quarters of its length: painted width and the
    // red at the centre.
    auto across = [&](float t) {
      const glm::vec2 c = a + (b - a) * t;
      int width = 0;
      for (int dy = -24; dy <= 24; ++dy) width += !same_rgb(im.at(int(c.x), int(c.y) + dy), kWhite, 24);
      const Rgba8 mid = im.at(int(c.x), int(c.y));
      return std::pair<int, float>(width, float(255 - int(mid.g)) / 255.0f);
    };
    const auto [w1, r1] = across(0.25f);
    const auto [w3, r3] = across(0.75f);
    std::printf("pressure %s: width %d -> %d px, centre red %.2f -> %.2f\n",
                drives == StrokeOp::kPressureSize ? "size" : "opacity", w1, w3, double(r1), double(r3));
    if (drives == StrokeOp::kPressureSize) {
      // Radius 16 x 0.8 and 16 x 0.4: widths about 25.6 and 12.8 px.
      EXPECT_NEAR(w1, 26, 3);
      EXPECT_NEAR(w3, 13, 3);
      EXPECT_GT(r3, 0.95f) << "full opacity";
    } else {
      EXPECT_NEAR(w1, w3, 2) << "same size";
      EXPECT_NEAR(r1, 0.8f, 0.05f);
      EXPECT_NEAR(r3, 0.4f, 0.05f);
    }
  }
}

TEST(Eraser, AsAFillOnAFinelyTexturedModel) {
  auto doc = open_document(load("gltf/DamagedHelmet.glb"));
  const Camera cam = view(*doc, "front", W, H);
  const Image textured = doc->render(cam);
  // Inside one panel of the dome (its panel lines are boundary edges, which a fill stops at).
  const std::vector<glm::vec2> path = line_points({272, 198}, {332, 208}, 12);
  apply_ok(*doc, stroke(cam, path, 7, kRed));
  const Image painted = doc->render(cam);
  std::vector<uint8_t> red(painted.pixels.size(), 0);
  for (size_t i = 0; i < red.size(); ++i) red[i] = painted.pixels[i].a && same_rgb(painted.pixels[i], kRed, 8);
  FillOp fill;
  fill.camera = cam;
  fill.point = path[6];
  fill.erase = true;
  apply_ok(*doc, fill);
  const Image erased = doc->render(cam);
  save(painted, "eraser_fill_helmet_0.png");
  save(erased, "eraser_fill_helmet.png");
  const double db = psnr_where(textured, erased, red);
  std::printf("fill eraser on DamagedHelmet: %zu painted pixels back at %.1f dB\n", count_set(red), db);
  EXPECT_GT(count_set(red), 500u);
  EXPECT_GE(db, 35.0);
}

// The imported UV layout's seams as boundary edges (Topology::Options::uv_seam_boundaries, the
// upload's ?seams=1): a grid whose left and right halves are two UV islands.
TEST(UvSeams, AStrokeStopsAtAUvSeamWhenAsked) {
  const glm::vec2 a = on_screen({-1.2f, 0.1f, 0.0f}), b = on_screen({1.2f, -0.1f, 0.0f});
  size_t right_painted[2] = {0, 0};
  for (bool seams : {false, true}) {
    Mesh m;
    add_grid(m, 12, -2.0f, 2.0f, 0.0f);
    for (const glm::uvec3& f : m.faces)
      for (int k = 0; k < 3; ++k) {
        const glm::vec3 p = m.positions[f[k]];
        // Each face is wholly on one side of x = 0; its island is by the face's centroid.
        const float cx = (m.positions[f[0]].x + m.positions[f[1]].x + m.positions[f[2]].x) / 3.0f;
        const float u = (p.x + 2.0f) / 4.0f * 0.45f + (cx > 0.0f ? 0.5f : 0.0f), v = (p.y + 1.0f) / 2.0f;
        m.corner_uvs.push_back({u, v});
      }
    DocumentOptions o;
    o.topology.uv_seam_boundaries = seams;
    auto doc = open_document(std::move(m), o);
    size_t seam_edges = 0;
    for (uint32_t f = 0; f < doc->mesh().faces.size(); ++f)
      for (int k = 0; k < 3; ++k) seam_edges += doc->topology().is_boundary(f, k) && doc->topology().raw_neighbour(f, k) != kNoFace;
    EXPECT_EQ(seam_edges, seams ? 24u : 0u) << "the 12 edges along x = 0, seen from both sides";
    apply_ok(*doc, DunkOp{kWhite});
    apply_ok(*doc, stroke(kFront, line_points(a, b, 20), 8, kRed));
    const Image im = doc->render(kFront);
    size_t left = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        if (same_rgb(im.at(x, y), kRed, 40)) (x < W / 2 ? left : right_painted[seams])++;
    EXPECT_GT(left, 1000u);
  }
  std::printf("uv seams: right of the seam %zu red pixels without the option, %zu with it\n", right_painted[0], right_painted[1]);
  EXPECT_GT(right_painted[0], 1000u) << "without the option the stroke crosses";
  EXPECT_EQ(right_painted[1], 0u) << "with it the stroke stops at the seam";
}

// Undo composes (PROTOCOL.md §9.7): painters whose strokes cross, each undoing all of theirs in
// any order, leave the document exactly as it was before them (the state hash: every face entry
// and every patch's pixels); an undo never changes what another painter's operation in effect
// left, and redo brings each one back.
namespace {
struct Crossing {
  std::unique_ptr<Document> doc;
  decltype(std::declval<Document&>().state_hash()) start{};
  std::vector<Delta> ops;  // per painter 0, 1, 2
};
Crossing cross(size_t painters) {
  Crossing c{open_document("bunny-npm-lowres.obj"), {}, {}};
  c.start = c.doc->state_hash();
  const Camera front = view(*c.doc, "front", W, H);
  // A red wave, a blue line across it, a green line across both.
  std::vector<glm::vec2> wave;
  for (int i = 0; i <= 40; ++i) wave.push_back({250.0f + 4.0f * float(i), 300.0f + 25.0f * std::sin(float(i) * 0.35f)});
  c.ops.push_back(apply_ok(*c.doc, stroke(front, wave, 12, kRed), 1));
  c.ops.push_back(apply_ok(*c.doc, stroke(front, line_points({330, 240}, {345, 360}, 30), 10, kBlue), 2));
  if (painters > 2) c.ops.push_back(apply_ok(*c.doc, stroke(front, line_points({270, 330}, {400, 280}, 30), 9, kGreen), 3));
  return c;
}
}  // namespace

TEST(UndoComposes, TwoPaintersUndoingInEitherOrderLeaveNothingBehind) {
  for (const bool a_first : {true, false}) {
    Crossing c = cross(2);
    // Blue re-painted faces that held red: those faces' patches hold both.
    size_t shared = 0;
    for (const FaceChange& b : c.ops[1].faces)
      for (const FaceChange& a : c.ops[0].faces) shared += a.face == b.face;
    ASSERT_GT(shared, 5u) << "the strokes do not cross";
    apply_ok(*c.doc, UndoOp{}, a_first ? 1 : 2);
    if (a_first) {
      // Red's undo leaves blue's faces as blue's stroke left them.
      for (const FaceChange& b : c.ops[1].faces) EXPECT_EQ(c.doc->entries()[b.face], b.after) << "face " << b.face;
    }
    apply_ok(*c.doc, UndoOp{}, a_first ? 2 : 1);
    EXPECT_EQ(c.doc->state_hash(), c.start) << (a_first ? "red undone first" : "blue undone first");
    auto nothing = c.doc->apply(UndoOp{}, 1);
    ASSERT_TRUE(std::holds_alternative<OpError>(nothing));
    // Redo in the other order: all of it back, as painted.
    apply_ok(*c.doc, RedoOp{}, a_first ? 1 : 2);
    apply_ok(*c.doc, RedoOp{}, a_first ? 2 : 1);
    for (const FaceChange& b : c.ops[1].faces) EXPECT_EQ(c.doc->entries()[b.face], b.after) << "redone, face " << b.face;
    // A restart (replaying the stored deltas) agrees, and so do its undos.
    auto r = open_document("bunny-npm-lowres.obj");
    for (const Delta& d : c.doc->history()) {
      ASSERT_FALSE(r->replay(d).has_value());
    }
    EXPECT_EQ(r->state_hash(), c.doc->state_hash());
    for (UserId u : {UserId(1), UserId(2)}) apply_ok(*r, UndoOp{}, u), apply_ok(*c.doc, UndoOp{}, u);
    EXPECT_EQ(r->state_hash(), c.start);
    EXPECT_EQ(c.doc->state_hash(), c.start);
  }
}

TEST(UndoComposes, ThreePaintersInEveryOrder) {
  std::vector<UserId> order = {1, 2, 3};
  size_t orders = 0;
  do {
    Crossing c = cross(3);
    for (UserId u : order) {
      apply_ok(*c.doc, UndoOp{}, u);
      // Whoever has not undone yet keeps every face their stroke left.
      for (UserId v = 1; v <= 3; ++v) {
        if (std::find(order.begin(), order.end(), v) <= std::find(order.begin(), order.end(), u)) continue;
        // Faces a later stroke painted over show that later stroke, not v's.
        std::set<uint32_t> later;
        for (UserId w = v + 1; w <= 3; ++w) {
          if (std::find(order.begin(), order.end(), w) > std::find(order.begin(), order.end(), u))
            for (const FaceChange& x : c.ops[w - 1].faces) later.insert(x.face);
        }
        for (const FaceChange& x : c.ops[v - 1].faces) {
          if (!later.count(x.face)) {
            EXPECT_EQ(c.doc->entries()[x.face], x.after) << "painter " << v << " face " << x.face;
          }
        }
      }
    }
    EXPECT_EQ(c.doc->state_hash(), c.start) << "undo order " << order[0] << order[1] << order[2];
    ++orders;
  } while (std::next_permutation(order.begin(), order.end()));
  EXPECT_EQ(orders, 6u);
}
