// History (the paper's "unlimited undo"; PROTOCOL.md §4.1, §4.5): each user's undo and redo
// stacks, undo / redo of an operation or a whole gesture, replay of stored deltas, and garbage
// collection of what no face and no possible undo can reach.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"
#include "history_fold.h"

namespace chameleon {

// The operation on top of the stack and, when it is a gesture's piece, every other piece of that
// gesture still on the stack, top first. Pieces need not be consecutive: two tabs of one user
// (one token) are one user, and the other tab's strokes may land between a gesture's pieces
// (PROTOCOL.md §4.1: undo takes the whole gesture); they stay where they are.
std::vector<uint64_t> Document::group_on(const std::vector<uint64_t>& stack) const {
  std::vector<uint64_t> group;
  if (stack.empty()) return group;
  group.push_back(stack.back());
  const uint64_t g = history_[stack.back() - 1].gesture;
  if (g == 0) return group;
  for (size_t i = stack.size() - 1; i-- > 0;)
    if (history_[stack[i] - 1].gesture == g) group.push_back(stack[i]);
  return group;
}

namespace {
// Removes `seq` from a stack, looking from the top (where it nearly always is).
void take_from(std::vector<uint64_t>& stack, uint64_t seq) {
  for (size_t i = stack.size(); i-- > 0;)
    if (stack[i] == seq) {
      stack.erase(stack.begin() + ptrdiff_t(i));
      return;
    }
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// Undo / redo (per user) and boundary edges.

void Document::update_stacks(const Delta& d) {
  auto& undo = undo_[d.user];
  auto& redo = redo_[d.user];
  const std::vector<uint64_t> targets = d.targets.empty() && d.target_seq ? std::vector<uint64_t>{*d.target_seq} : d.targets;
  if (d.op == OpKind::undo) {
    for (uint64_t t : targets) take_from(undo, t), redo.push_back(t), undone_.insert(t);
  } else if (d.op == OpKind::redo) {
    for (uint64_t t : targets) take_from(redo, t), undo.push_back(t), undone_.erase(t);
  } else {
    undo.push_back(d.seq);
    redo.clear();
    if (options_.max_undo_steps && undo.size() > options_.max_undo_steps) undo.erase(undo.begin());
  }
}

std::optional<OpError> Document::replay(const Delta& stored, bool derive_befores) {
  // A delta from before faces carried their detail: each face's detail is what its patch holds
  // (texel metric of its UVs), the old rule's estimate.
  std::optional<Delta> derived;
  if (!stored.detail_stored) {
    derived = stored;
    derived->detail_stored = true;
    auto find = [&](PatchId id) -> const Patch* {
      for (const PatchPtr& p : stored.new_patches)
        if (p && p->id == id) return p.get();
      auto it = patches_.find(id);
      return it == patches_.end() ? nullptr : it->second.get();
    };
    for (FaceChange& c : derived->faces)
      for (FaceEntry* e : {&c.before, &c.after})
        if (const Patch* p = find(e->patch)) {
          const glm::vec2 size(float(p->image.width), float(p->image.height));
          e->detail = p->image.width * p->image.height > 1
                          ? metric_of(glm::mat2((e->uv[1] - e->uv[0]) * size, (e->uv[2] - e->uv[0]) * size))
                          : Detail{};
        }
  }
  const Delta& d = derived ? *derived : stored;
  auto bad = [](std::string why) { return OpError{"bad_delta", std::move(why)}; };
  if (d.seq != seq_ + 1) return bad("delta " + std::to_string(d.seq) + " does not follow " + std::to_string(seq_));
  if (size_t(d.op) >= std::variant_size_v<Operation>) return bad("unknown operation " + std::to_string(int(d.op)));
  if (d.op == OpKind::undo || d.op == OpKind::redo) {
    const auto& stack = d.op == OpKind::undo ? undo_[d.user] : redo_[d.user];
    const std::vector<uint64_t> targets = d.targets.empty() && d.target_seq ? std::vector<uint64_t>{*d.target_seq} : d.targets;
    // The first target is on top; a gesture's other pieces anywhere below (group_on).
    bool ok = d.target_seq && !targets.empty() && targets.front() == *d.target_seq && targets.size() <= stack.size() &&
              stack.back() == targets.front();
    for (size_t i = 1; ok && i < targets.size(); ++i) ok = std::find(stack.begin(), stack.end(), targets[i]) != stack.end();
    if (!ok)
      return bad(std::string(op_name(d.op)) + " of seq " + (d.target_seq ? std::to_string(*d.target_seq) : "?") + " does not match the user's history");
  }
  for (const PatchPtr& p : d.new_patches)
    if (!p || p->id == 0 || patches_.count(p->id) || p->image.empty())
      return bad("delta " + std::to_string(d.seq) + " brings an invalid or duplicate patch");
  auto known = [&](PatchId id) {
    return patches_.count(id) || std::any_of(d.new_patches.begin(), d.new_patches.end(), [&](const PatchPtr& p) { return p->id == id; });
  };
  {
    // Refinements: each halves a live face at a midpoint that is appended or already exists,
    // its halves appended next; a twin record follows its pair.
    size_t nf = mesh_.faces.size(), nv = mesh_.positions.size();
    std::unordered_set<uint32_t> halved;
    for (size_t i = 0; i < d.refinements.size(); ++i) {
      const Refinement& r = d.refinements[i];
      const bool ok = r.face < nf && !retired(r.face) && !halved.count(r.face) && r.edge < 3 && r.vertex <= nv &&
                      r.first_child == nf && std::isfinite(r.position.x) && std::isfinite(r.position.y) &&
                      std::isfinite(r.position.z) &&
                      (r.twin == kNoFace || (i + 1 < d.refinements.size() && d.refinements[i + 1].face == r.twin));
      if (!ok) return bad("delta " + std::to_string(d.seq) + " has an invalid refinement of face " + std::to_string(r.face));
      halved.insert(r.face);
      nv += r.vertex == nv;
      nf += 2;
    }
    for (const FaceChange& c : d.faces)
      if (c.face >= nf || !known(c.after.patch))
        return bad("delta " + std::to_string(d.seq) + " sets face " + std::to_string(c.face) + " to an unknown patch or past the last face");
  }
  for (const BoundaryChange& b : d.boundaries)
    if (b.a >= mesh_.positions.size() || b.b >= mesh_.positions.size())
      return bad("delta " + std::to_string(d.seq) + " names a vertex past the last");
  for (const PatchPtr& p : d.new_patches) {
    insert_patch(p);
    next_patch_ = std::max(next_patch_, p->id + 1);
  }
  apply_refinements(d.refinements);
  history_.push_back(d);
  Delta& kept = history_.back();
  if (derive_befores)
    for (FaceChange& c : kept.faces) c.before = entries_[c.face];
  note_patch_faces(kept);
  note_face_ops(kept);
  for (const FaceChange& c : kept.faces) entries_[c.face] = c.after;
  for (const BoundaryChange& b : kept.boundaries)
    topology_.set_user_boundary(edge_key(topology_.weld(b.a), topology_.weld(b.b)), b.after);
  if (kept.base_after) base_color_ = *kept.base_after;
  seq_ = kept.seq;
  update_stacks(kept);
  return std::nullopt;
}

void Document::note_face_ops(const Delta& d) {
  if (d.op == OpKind::undo || d.op == OpKind::redo) return;
  for (const FaceChange& c : d.faces) face_ops_[c.face].push_back(d.seq);
}

FaceEntry Document::without_undone(uint32_t f, FaceEntry e, uint64_t seq) const {
  if (undone_.empty()) return e;
  auto it = face_ops_.find(f);
  if (it == face_ops_.end()) return e;
  const std::vector<uint64_t>& ops = it->second;
  for (size_t i = size_t(std::lower_bound(ops.begin(), ops.end(), seq) - ops.begin()); i-- > 0;) {
    const std::vector<FaceChange>& faces = history_[ops[i] - 1].faces;  // sorted by face
    auto c = std::lower_bound(faces.begin(), faces.end(), f, [](const FaceChange& a, uint32_t x) { return a.face < x; });
    if (c == faces.end() || c->face != f || !(c->after == e)) continue;  // folded away, or not what left e
    if (!undone_.count(ops[i])) return e;
    e = c->before;
  }
  return e;
}

std::vector<uint64_t> Document::held_seqs() const {
  std::vector<uint64_t> out(undone_.begin(), undone_.end());
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks) out.insert(out.end(), stack.begin(), stack.end());
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<PatchId> Document::reachable_patches() const {
  std::unordered_set<PatchId> live{base_patch_};
  if (texture_patch_) live.insert(texture_patch_);
  live.insert(import_patches_.begin(), import_patches_.end());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) live.insert(entries_[f].patch);
  // An operation on an undo or redo stack can be toggled any number of times (undo, redo, undo
  // ...), each bringing back its `before` or its `after`: both stay alive while it is held.
  auto hold = [&](uint64_t seq, bool after) {
    for (const FaceChange& c : history_[seq - 1].faces) {
      live.insert(c.before.patch);
      if (after) live.insert(c.after.patch);
    }
  };
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks)
      for (uint64_t seq : stack) hold(seq, true);
  // An undone operation nobody can redo: another's undo may go back to the state before it
  // (without_undone); what it painted can never come back.
  for (uint64_t seq : undone_) hold(seq, false);
  std::vector<PatchId> out(live.begin(), live.end());
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<PatchId> Document::collect_garbage() {
  const std::vector<PatchId> live = reachable_patches();
  std::vector<PatchId> dead;
  for (auto it = patches_.begin(); it != patches_.end();) {
    auto next = std::next(it);
    if (!std::binary_search(live.begin(), live.end(), it->first)) {
      dead.push_back(it->first);
      patch_faces_.erase(it->first);
      erase_patch(it);
    }
    it = next;
  }
  for (auto it = evicted_.begin(); it != evicted_.end();) {
    if (!std::binary_search(live.begin(), live.end(), it->first)) {
      dead.push_back(it->first);
      patch_faces_.erase(it->first);
      it = evicted_.erase(it);
    } else {
      ++it;
    }
  }
  // History keeps its record of what changed, but no longer holds dead patches' pixels.
  if (!dead.empty()) {
    std::sort(dead.begin(), dead.end());
    for (Delta& d : history_)
      std::erase_if(d.new_patches, [&](const PatchPtr& p) { return std::binary_search(dead.begin(), dead.end(), p->id); });
  }
  trim_history();
  return dead;
}

void Document::trim_history() {
  // The fold's rule is in history_fold.h (the store folds its deltas by the same function).
  const std::vector<uint64_t> held = held_seqs();
  const std::vector<std::vector<uint32_t>> kept = fold_history(history_, held, entries_.size());
  for (size_t i = 0; i < history_.size(); ++i) {
    Delta& d = history_[i];
    if (std::binary_search(held.begin(), held.end(), d.seq) || kept[i].size() == d.faces.size()) continue;
    size_t w = 0;
    for (uint32_t r : kept[i]) d.faces[w++] = d.faces[r];  // r >= w: compacts in place
    d.faces.resize(w);
    d.faces.shrink_to_fit();
  }
}


// Undo / redo take a whole gesture (its pieces on the user's stack, group_on), as one
// operation: each piece is reverted in turn (the last first), and a face two pieces changed is
// one change in the delta (from its entry before to its entry after).
namespace {
void merge_face_changes(std::vector<FaceChange>& faces) {
  std::stable_sort(faces.begin(), faces.end(), [](const FaceChange& a, const FaceChange& b) { return a.face < b.face; });
  size_t out = 0;
  for (size_t i = 0; i < faces.size(); ++i) {
    if (out && faces[out - 1].face == faces[i].face) {
      faces[out - 1].after = faces[i].after;  // applied later: its after wins, the first before stays
      continue;
    }
    faces[out++] = faces[i];
  }
  faces.resize(out);
}
}  // namespace

std::optional<OpError> Document::apply_undo(UserId user, Delta& d) { return apply_history(user, d, true); }
std::optional<OpError> Document::apply_redo(UserId user, Delta& d) { return apply_history(user, d, false); }

// Undo (back = true) or redo of the user's latest operation, or latest gesture, on that stack.
// Only faces still as the operation left them (undo) or as the undo left them (redo) change:
// paint laid since, by anyone, is never damaged. Nothing is re-rendered; the earlier entries and
// patches still exist (in memory, or read back from the store first). A face refined since shows
// through its halves: they change where they still show that state (restore_where).
std::optional<OpError> Document::apply_history(UserId user, Delta& d, bool back) {
  end_gestures_of(user);  // an undo or redo mid-gesture ends it first
  auto& stack = back ? undo_[user] : redo_[user];
  if (stack.empty())
    return back ? OpError{"nothing_to_undo", "there is no operation of yours to undo"}
                : OpError{"nothing_to_redo", "there is no undone operation of yours to redo"};
  // Undo takes a gesture's last piece first; redo its first (the undo left it on top).
  const std::vector<uint64_t> group = group_on(stack);
  d.target_seq = group.front();
  if (group.size() > 1) d.targets = group;
  // The state before an operation, as it is now: with the operations undone since taken out
  // (without_undone), the group counted as undone (undo) or in effect (redo). An undo goes back
  // there, a redo starts from there, so undos compose: once everyone has undone everything, the
  // document is as it was, whoever undid first (PROTOCOL.md §9.7).
  const std::set<uint64_t> was_undone = undone_;
  for (uint64_t t : group) back ? void(undone_.insert(t)) : void(undone_.erase(t));
  std::vector<std::vector<FaceEntry>> before(group.size());
  for (size_t g = 0; g < group.size(); ++g)
    for (const FaceChange& c : history_[group[g] - 1].faces) before[g].push_back(without_undone(c.face, c.before, group[g]));
  undone_ = was_undone;  // update_stacks sets it when the operation commits
  size_t gi = 0, ci = 0;
  auto from = [&](const FaceChange& c) -> const FaceEntry& { return back ? c.after : before[gi][ci]; };
  auto to = [&](const FaceChange& c) -> const FaceEntry& { return back ? before[gi][ci] : c.after; };
  for (gi = 0; gi < group.size(); ++gi)
    for (ci = 0; ci < history_[group[gi] - 1].faces.size(); ++ci) {
      const FaceChange& c = history_[group[gi] - 1].faces[ci];
      PatchId need = 0;
      restore_where(d, c.face, from(c), to(c), true, &need);
      // Across a gesture a face may show an earlier piece's state only once a later piece is
      // reverted: every state it may go to is made resident.
      if (group.size() > 1 && !need && !patches_.count(to(c).patch)) need = to(c).patch;
      if (need && !make_resident(need))
        return OpError{"undo_unavailable", "patch " + std::to_string(need) + " of the state to go back to cannot be read back"};
    }
  for (gi = 0; gi < group.size(); ++gi) {
    const Delta& t = history_[group[gi] - 1];
    for (ci = 0; ci < t.faces.size(); ++ci) restore_where(d, t.faces[ci].face, from(t.faces[ci]), to(t.faces[ci]), false, nullptr);
    for (const BoundaryChange& b : t.boundaries) {
      const uint64_t key = edge_key(topology_.weld(b.a), topology_.weld(b.b));
      const bool was = back ? b.after : b.before, now = back ? b.before : b.after;
      if (topology_.user_boundary(key) == was) {
        topology_.set_user_boundary(key, now);
        d.boundaries.push_back({b.a, b.b, was, now});
      }
    }
    const std::optional<Rgba8>& base_was = back ? t.base_after : t.base_before;
    const std::optional<Rgba8>& base_now = back ? t.base_before : t.base_after;
    if (base_now && base_was && base_color_ == *base_was) {
      if (!d.base_before) d.base_before = base_color_;
      d.base_after = *base_now;
      base_color_ = *base_now;
    }
  }
  if (group.size() > 1) merge_face_changes(d.faces);
  return std::nullopt;
}

}  // namespace chameleon
