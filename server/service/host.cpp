#include "host.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdlib>
#include <unordered_set>

#include "log.h"
#include "persistence.h"
#include "session_out.h"
#include "store.h"
#include "wire.h"
#if __has_include("export.h")
#include "export.h"
#define CHAMELEON_SERVICE_EXPORT 1
#endif

namespace chameleon::service {

using protocol::binary_frame;
using protocol::CloseCode;
using protocol::RequestId;
using protocol::text_frame;

namespace {
// welcome.eraser and delta.eraser (PROTOCOL.md §9.2): what the eraser paints back.
protocol::Eraser eraser_of(const Document& doc) { return {doc.eraser_colour()}; }

template <class Message>
FramePtr text(const Message& m) {
  return text_frame(protocol::encode(m));
}

// A close of every client, with the reason the protocol gives the code.
Out close_all(CloseCode c) { return {Out::CloseAll, 0, nullptr, protocol::close_value(c), protocol::close_reason(c)}; }


// EDGES (§9.3): every face's boundary mask, faces 0..F'-1.
FramePtr edges_frame(const Document& doc, uint32_t seq) {
  std::vector<uint8_t> masks(doc.entries().size());
  for (uint32_t f = 0; f < masks.size(); ++f) masks[f] = doc.boundary_mask(f);
  return binary_frame(protocol::edges_message(seq, masks));
}

}  // namespace

DocHost::DocHost(HostContext ctx, std::string id, std::string name, std::string filename, bool is_sample)
    : ctx_(ctx), id_(std::move(id)), is_sample_(is_sample), name_(std::move(name)), filename_(std::move(filename)) {}

void DocHost::check_gl_thread() const {
  // Every Document call runs on the GL thread (the EGL context is bound to it). A contract, so
  // checked in every build: a violation corrupts GL state silently.
  if (std::this_thread::get_id() != ctx_.gl_thread) {
    log::error(log::Doc{id_}, "document used off the GL thread");
    std::abort();
  }
}

std::string DocHost::name() const {
  std::lock_guard<std::mutex> lk(meta_mu_);
  return name_;
}

protocol::DocumentSettings DocHost::settings() const {
  std::lock_guard<std::mutex> lk(meta_mu_);
  return {up_, texel_floor_};
}

void DocHost::load_settings(const std::string& text) {
  protocol::DocumentSettings s = protocol::decode_settings(text);
  std::lock_guard<std::mutex> lk(meta_mu_);
  asked_ = s;
  up_ = std::move(s.up);
  texel_floor_ = s.texel_floor;
}

void DocHost::set_mesh(std::shared_ptr<const Mesh> mesh, WireMesh wire) {
  mesh_ = std::move(mesh);
  wire_ = std::move(wire);
  faces_ = uint32_t(mesh_->faces.size());
  vertices_ = uint32_t(mesh_->positions.size());
}

uint32_t DocHost::new_user() {
  std::lock_guard<std::mutex> lk(meta_mu_);
  return next_user_++;
}

uint32_t DocHost::user_for(const std::string& token) {
  if (token.empty()) return new_user();
  std::lock_guard<std::mutex> lk(meta_mu_);
  auto [it, fresh] = users_.emplace(token, 0);
  if (fresh) {
    it->second = next_user_++;
    if (stored_ && ctx_.persistence)
      ctx_.persistence->later([id = id_, token, u = it->second](store::Store& st) {
        std::string why;
        if (!st.put_user(id, token, u, &why)) log::error(log::Doc{id}, "store: %s", why.c_str());
      });
  }
  return it->second;
}

bool DocHost::try_queue_op() {
  if (pending_ops_.fetch_add(1) >= ctx_.options->limits.pending_ops_per_document) {
    pending_ops_.fetch_sub(1);
    return false;
  }
  return true;
}

// ---- GL thread -----------------------------------------------------------------------------

void DocHost::attach(std::unique_ptr<Document> doc, bool stored) {
  check_gl_thread();
  doc_ = std::move(doc);
  stored_ = stored;
  recount_live();
  update_counters();
  attach_history_memory();
}

void DocHost::restore(std::unique_ptr<Document> doc, const store::StoredDocument& sd) {
  check_gl_thread();
  doc_ = std::move(doc);
  stored_ = true;
  attach_history_memory();
  recount_live();
  uint32_t max_user = 0;
  for (const Delta& delta : sd.deltas) {
    for (const PatchPtr& p : delta.new_patches) born_[p->id] = uint32_t(delta.seq);
    max_user = std::max(max_user, delta.user);
  }
  {
    std::lock_guard<std::mutex> lk(meta_mu_);
    for (const store::StoredUser& u : sd.users) {
      users_[u.token] = u.user;
      max_user = std::max(max_user, u.user);
    }
    next_user_ = max_user + 1;
  }
  update_counters();
}

void DocHost::close() {
  check_gl_thread();
  memory_.store(0);
  doc_.reset();
  live_.clear();
}

// GL thread: appends a slot in document order, then hands its encodings to the encoders. With
// `durable_later` the slot also waits for the commit the caller queues next (one pending part).
void DocHost::push_slot(std::shared_ptr<Slot> s, std::vector<Encode> encode, bool durable_later) {
  s->pending.store(int(encode.size()) + (durable_later ? 1 : 0), std::memory_order_release);
  outbox_.push(s);
  // The tasks hold the host: a deleted document's host lives until its last frame is made.
  for (Encode& e : encode)
    ctx_.encoders->push([self = shared_from_this(), s, index = e.index, make = std::move(e.make)] {
      s->outs[index].frame = make();
      self->outbox_.settle(*s);
    });
}

// GL thread: an Out for patch `id`, from the cache or encoded (PNG) for it.
void DocHost::add_patch_out(Slot& s, Out::Kind kind, uint32_t client, PatchId id, std::vector<Encode>& encode,
                            std::shared_ptr<PngOnce> png) {
  Out o{kind, client, nullptr};
  {
    std::lock_guard<std::mutex> lk(frames_mu_);
    auto it = patch_frames_.find(id);
    if (it != patch_frames_.end()) o.frame = it->second;
  }
  if (!o.frame) {
    PatchPtr p = doc_->patch(id);
    if (!p) return;  // not expected: every entry names a patch the document holds
    const uint32_t born = born_.count(id) ? born_[id] : 0;
    encode.push_back({s.outs.size(), [self = shared_from_this(), p = std::move(p), born, level = ctx_.options->png_level,
                                      png = std::move(png)] {
                        FramePtr f = binary_frame(png && !p->encoded ? protocol::patch_message(*p, born, png->get_encoded([&] { return encode_patch_png(*p, level); }))
                                                                     : protocol::patch_message(*p, born, level));
                        std::lock_guard<std::mutex> lk(self->frames_mu_);
                        self->patch_frames_.emplace(p->id, f);
                        return f;
                      }});
  }
  s.outs.push_back(std::move(o));
}

// GL thread: an Out for a FACES message, packed by an encoder when that makes it smaller.
void DocHost::add_faces_out(Slot& s, Out::Kind kind, uint32_t client, std::string plain, std::vector<Encode>& encode,
                            size_t min_faces) {
  const int level = ctx_.options->faces_level;
  if (level <= 0 || plain.size() < protocol::kHeaderBytes + min_faces * protocol::kFaceBytes) {
    s.outs.push_back({kind, client, binary_frame(std::move(plain))});
    return;
  }
  encode.push_back({s.outs.size(), [plain = std::move(plain), level, min_faces]() mutable {
                      return binary_frame(protocol::pack_faces_message(std::move(plain), level, min_faces));
                    }});
  s.outs.push_back({kind, client, nullptr});
}

void DocHost::one(uint32_t client, std::string text) {
  auto s = std::make_shared<Slot>();
  s->outs.push_back({Out::One, client, text_frame(std::move(text))});
  push_slot(s, {}, false);
}

void DocHost::refuse(uint32_t client, const RequestId& id, Error e) {
  one(client, protocol::encode(protocol::ErrorMessage{id, std::move(e)}));
}

// Faces per patch, from the document (faces that refinement retired show nothing).
void DocHost::recount_live() {
  live_.clear();
  const std::vector<FaceEntry>& es = doc_->entries();
  for (uint32_t f = 0; f < es.size(); ++f)
    if (!doc_->retired(f)) ++live_[es[f].patch];
}

int64_t DocHost::now_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void DocHost::update_counters() {
  seq_.store(doc_->seq());
  memory_.store(size_t(faces_) * kBytesPerFace + 2 * doc_->resident_patch_bytes() + (wire_.draco ? wire_.draco->size() : 0) +
                (wire_.look ? wire_.look->size() : 0));
  size_t n = 0;
  for (auto& [id, c] : live_) n += c > 0;
  live_patches_.store(n);
}

// History's memory (DocumentOptions::undo_bytes): a stored document reads evicted patches back
// from the store (after the writes queued so far, so that the patch is committed).
void DocHost::attach_history_memory() {
  doc_->set_undo_bytes(ctx_.options->document.undo_bytes);
  if (!ctx_.persistence || !stored_) return;
  doc_->set_patch_source([p = ctx_.persistence, id = id_](PatchId pid) { return p->load_patch(id, pid); });
  // A restored document replayed its whole history into memory: within budget from the start.
  doc_->enforce_undo_budget();
}

// After each operation: keep history's pixels within the budget. Evicted and collected patches
// leave the PNG cache too; users whose oldest undo steps were dropped are told how deep their
// undo now goes.
void DocHost::enforce_history_memory() {
  const UndoBudgetResult r = doc_->enforce_undo_budget();
  if (r.empty()) return;
  {
    std::lock_guard<std::mutex> lk(frames_mu_);
    for (PatchId p : r.evicted) patch_frames_.erase(p);
    for (PatchId p : r.collected) patch_frames_.erase(p), born_.erase(p);
  }
  if (r.undo_depth.empty()) return;
  auto s = std::make_shared<Slot>();
  for (const auto& [user, depth] : r.undo_depth)
    s->outs.push_back({Out::All, 0, text(protocol::UndoDepthMessage{user, depth})});
  push_slot(s, {}, false);
}

void DocHost::join(uint32_t client, uint32_t user) {
  check_gl_thread();
  if (!doc_) {
    // The document was deleted (or moved to another server) between the join and now: say so
    // rather than leave the client waiting for a snapshot that will never come.
    const bool moved = moved_away.load();
    auto s = std::make_shared<Slot>();
    s->outs.push_back(
        {Out::One, client, text(protocol::ClosedMessage{moved ? protocol::ClosedReason::moved : protocol::ClosedReason::deleted})});
    s->outs.push_back(close_all(moved ? CloseCode::moved : CloseCode::deleted));
    push_slot(s, {}, false);
    return;
  }
  const Document& doc = *doc_;
  const uint32_t seq = uint32_t(doc.seq());
  auto s = std::make_shared<Slot>();
  std::vector<Encode> encode;
  protocol::WelcomeMessage welcome;
  welcome.doc = id_;
  welcome.name = name();
  welcome.client = client;
  welcome.user = user;
  welcome.seq = seq;
  welcome.faces = faces_;
  welcome.vertices = vertices_;
  welcome.base = doc.base_color();
  welcome.limits = ctx_.options->session_limits();
  welcome.settings = settings();
  welcome.eraser = eraser_of(doc);
  // Which server holds the document (a cluster: the one the router sent this client to).
  welcome.server = ctx_.options->server_name;
  if (is_sample_) welcome.sample = stored_ ? "stored" : "memory";
  // The welcome and the mesh go at once, in a slot of their own; the patches and FACES follow
  // in the next as their encoders finish (a large snapshot's FACES take tens of ms to pack).
  s->outs.push_back({Out::One, client, text(welcome)});
  s->outs.push_back({Out::One, client, binary_frame(protocol::mesh_message(seq, faces_, vertices_, *wire_.draco))});
  if (wire_.look && !wire_.look->empty())
    s->outs.push_back({Out::One, client, binary_frame(protocol::look_message(seq, wire_.materials, *wire_.look))});
  if (!doc.refinements().empty())
    s->outs.push_back({Out::One, client, text(protocol::RefineMessage{seq, doc.refinements()})});
  // Boundary edges (open borders, groups, user marks): clients walk the surface for feedback.
  s->outs.push_back({Out::One, client, edges_frame(doc, seq)});
  push_slot(s, {}, false);
  s = std::make_shared<Slot>();
  std::vector<PatchId> ids;
  for (auto& [id, c] : live_)
    if (c > 0) ids.push_back(id);
  std::sort(ids.begin(), ids.end());
  for (PatchId id : ids) add_patch_out(*s, Out::One, client, id, encode);
  std::vector<uint32_t> all;  // every face but those refinement retired
  all.reserve(doc.entries().size());
  for (uint32_t f = 0; f < doc.entries().size(); ++f)
    if (!doc.retired(f)) all.push_back(f);
  add_faces_out(*s, Out::One, client, protocol::faces_message(seq, true, all, doc.entries()), encode, 256);
  s->outs.push_back({Out::One, client, text(protocol::SnapshotMessage{seq, ids.size()})});
  s->outs.push_back({Out::Subscribe, client, nullptr});
  push_slot(s, std::move(encode), false);
}

void DocHost::op(uint32_t client, uint32_t user, RequestId id, Operation op, std::chrono::steady_clock::time_point queued) {
  check_gl_thread();
  pending_ops_.fetch_sub(1);
  if (!doc_) return;
  if (removing) return refuse(client, id, {"unavailable", "the document is being deleted"});
  if (stored_ && ctx_.persistence && !ctx_.persistence->writable())
    return refuse(client, id,
                  {"unavailable", "the store takes no writes now (" + ctx_.persistence->unwritable_reason() +
                                      "); the operation was not applied: try again shortly"});
  end_departed_gestures();
  const auto t0 = std::chrono::steady_clock::now();
  const double queue_ms = std::chrono::duration<double, std::milli>(t0 - queued).count();
  track_gesture(client, op, t0, true);
  std::variant<Delta, OpError> r;
  doc_->set_texel_floor(settings().texel_floor);
  try {
    r = doc_->apply(op, user);
  } catch (const std::exception& e) {
    r = OpError{"internal", std::string("the engine failed: ") + e.what()};
  }
  const double apply_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  track_gesture(client, op, t0, false);
  if (auto* e = std::get_if<OpError>(&r)) return refuse(client, id, std::move(*e));
  const Delta& delta = std::get<Delta>(r);
  const uint32_t seq = uint32_t(delta.seq);
  for (const PatchPtr& p : delta.new_patches) born_[p->id] = seq;
  // Patches the faces now use that were not in use before the operation: the clients may not
  // hold them (new ones, or old ones an undo brings back).
  std::vector<PatchId> send;
  {
    std::unordered_set<PatchId> seen;
    for (const FaceChange& c : delta.faces) {
      auto it = live_.find(c.after.patch);
      if ((it == live_.end() || it->second == 0) && seen.insert(c.after.patch).second) send.push_back(c.after.patch);
    }
    for (const FaceChange& c : delta.faces) {
      auto it = live_.find(c.before.patch);
      if (it != live_.end() && it->second > 0 && --it->second == 0) live_.erase(it);
      ++live_[c.after.patch];
    }
  }
  std::sort(send.begin(), send.end());
  // Refined faces: their halves show the retired faces' patches (no face change says so).
  if (!delta.refinements.empty()) recount_live();
  update_counters();
  auto s = std::make_shared<Slot>();
  std::vector<Encode> encode;
  const bool durable = ctx_.persistence && stored_;
  // A new patch is encoded once, by the wire's encoder or the store's append, whichever asks
  // first; the other reuses the bytes.
  auto shared = std::make_shared<std::unordered_map<PatchId, std::shared_ptr<PngOnce>>>();
  if (durable)
    for (const PatchPtr& p : delta.new_patches) shared->emplace(p->id, std::make_shared<PngOnce>());
  for (PatchId p : send) {
    auto it = shared->find(p);
    add_patch_out(*s, Out::All, 0, p, encode, it == shared->end() ? nullptr : it->second);
  }
  // Records before the FACES frame that names the new faces (session version 2, PROTOCOL.md §9.9).
  if (!delta.refinements.empty()) s->outs.push_back({Out::All, 0, text(protocol::RefineMessage{seq, delta.refinements})});
  // Marked or cleared boundary edges (the operation, its undo or redo): every face's masks again.
  if (!delta.boundaries.empty()) s->outs.push_back({Out::All, 0, edges_frame(*doc_, seq)});
  // A delta's FACES are packed only when large (a dunk, a big fill): packing a stroke's few
  // hundred faces would add a millisecond or two to its round trip for a few kilobytes.
  add_faces_out(*s, Out::All, 0, protocol::faces_message(seq, delta.faces), encode, 4096);
  protocol::DeltaMessage dm;
  dm.seq = seq;
  dm.op = delta.op;
  dm.user = user;
  dm.client = client;
  dm.faces = delta.faces.size();
  dm.patches = send;
  dm.apply_ms = apply_ms;
  dm.queue_ms = queue_ms;
  dm.target_seq = delta.target_seq;
  dm.targets = delta.targets;
  dm.gesture = delta.gesture;
  dm.base = delta.base_after;
  if (delta.base_after) dm.eraser = eraser_of(*doc_);
  dm.boundaries = delta.boundaries;
  s->outs.push_back({Out::All, 0, text(dm)});
  s->outs.push_back({Out::One, client, text(protocol::AckMessage{id, seq})});
  push_slot(s, std::move(encode), durable);
  if (durable)
    ctx_.persistence->append(
        id_, epoch_.load(), std::make_shared<const Delta>(delta), [self = shared_from_this(), s] { self->outbox_.settle(*s); },
        [shared, level = ctx_.options->png_level](const Patch& p) {
          auto it = shared->find(p.id);
          return it == shared->end() ? encode_patch_png(p, level) : it->second->get_encoded([&] { return encode_patch_png(p, level); });
        });
  enforce_history_memory();
  collect_now_and_then();
}

// Keeps memory and the database bounded now and then: patches that no face and no possible
// undo / redo reaches go, from the document, the renderer, the PNG cache and the store. The
// store's part is planned here (what is reachable now) and runs on the store thread, behind
// this operation's append.
void DocHost::collect_now_and_then() {
  if (++ops_since_collect_ < std::max<size_t>(1, ctx_.options->collect_every_ops)) return;
  ops_since_collect_ = 0;
  if (ctx_.persistence && stored_) {
    store::CompactionPlan plan = store::plan_compaction(*doc_);
    plan.epoch = epoch_.load();
    ctx_.persistence->compact(id_, std::move(plan));
  }
  const std::vector<PatchId> gone = doc_->collect_garbage();
  std::lock_guard<std::mutex> lk(frames_mu_);
  for (PatchId p : gone) {
    patch_frames_.erase(p);
    born_.erase(p);
  }
}

// Gesture ends the service decides (the document ends one at its last piece and at an undo):
// the client starts another gesture or sends something else, falls idle for kGestureIdle, or
// leaves. Before an operation: end what it ends; after: remember the gesture it continues.
void DocHost::track_gesture(uint32_t client, const Operation& op, std::chrono::steady_clock::time_point now, bool before) {
  const auto* s = std::get_if<StrokeOp>(&op);
  const uint64_t key = s ? s->gesture : 0;
  auto it = gestures_.find(client);
  if (before) {
    if (it == gestures_.end()) return;
    if (it->second.key != key || now - it->second.last > kGestureIdle) {
      doc_->end_gesture(it->second.key);
      gestures_.erase(it);
    }
    return;
  }
  if (!key) return;
  if (s->gesture_end) {
    gestures_.erase(client);
    return;
  }
  gestures_[client] = {key, now};
}

void DocHost::note_client_left(uint32_t client) {
  std::lock_guard<std::mutex> lk(meta_mu_);
  departed_.push_back(client);
}

void DocHost::end_departed_gestures() {
  std::vector<uint32_t> gone;
  {
    std::lock_guard<std::mutex> lk(meta_mu_);
    gone.swap(departed_);
  }
  for (uint32_t client : gone) {
    auto it = gestures_.find(client);
    if (it == gestures_.end()) continue;
    if (doc_) doc_->end_gesture(it->second.key);
    gestures_.erase(it);
  }
}

void DocHost::pick(uint32_t client, RequestId id, const protocol::PickQuery& q) {
  check_gl_thread();
  if (!doc_) return;
  protocol::PickReply reply{std::move(id), doc_->pick_color(q.camera, q.point), std::nullopt};
  if (reply.color) {
    if (const uint32_t f = doc_->pick_face(q.camera, q.point); f != kNoFace) reply.face = f;
    if (auto ch = doc_->pick_channels(q.camera, q.point)) reply.channels = *ch;
  }
  one(client, protocol::encode(reply));
}

void DocHost::hash(uint32_t client, RequestId id) {
  check_gl_thread();
  if (!doc_) return;
  one(client, protocol::encode(protocol::HashReply{std::move(id), doc_->seq(), doc_->state_hash()}));
}

void DocHost::commit_meta(uint32_t client, const RequestId& id, std::shared_ptr<Slot> s,
                          std::function<bool(store::Store&, std::string*)> write, std::function<void()> apply, Done done,
                          std::function<void()> failed) {
  const bool durable = stored_ && ctx_.persistence;
  push_slot(s, {}, durable);
  if (!durable) {
    apply();
    if (done) done(std::nullopt);
    return;
  }
  ctx_.persistence->later([self = shared_from_this(), s, client, id, write = std::move(write), apply = std::move(apply),
                           done = std::move(done), failed = std::move(failed)](store::Store& st) {
    std::string why;
    if (write(st, &why)) {
      apply();
      self->outbox_.settle(*s);
      if (done) done(std::nullopt);
      return;
    }
    log::error(log::Doc{self->id_}, "store: %s", why.c_str());
    if (failed) failed();
    self->ctx_.persistence->write_failed(why.empty() ? "a change could not be stored" : why);
    ServiceError e{ErrorCode::unavailable, "the change could not be stored (" + why + "); nothing changed"};
    s->outs.clear();  // nobody is told of a change that did not happen; the requester gets why
    if (client) s->outs.push_back({Out::One, client, text(protocol::ErrorMessage{id, e.to_error()})});
    self->outbox_.settle(*s);
    if (done) done(e);
  });
}

void DocHost::rename(uint32_t client, RequestId id, std::string name, Done done) {
  check_gl_thread();
  if (!doc_) return done ? done(ServiceError{ErrorCode::not_found, "no such document"}) : void();
  auto s = std::make_shared<Slot>();
  s->outs.push_back({Out::All, 0, text(protocol::RenamedMessage{name})});
  if (client) s->outs.push_back({Out::One, client, text(protocol::AckMessage{id, std::nullopt})});
  commit_meta(
      client, id, s, [doc = id_, name](store::Store& st, std::string* why) { return st.rename_document(doc, name, why); },
      [self = shared_from_this(), name] {
        std::lock_guard<std::mutex> lk(self->meta_mu_);
        self->name_ = name;
      },
      std::move(done));
}

void DocHost::change_settings(uint32_t client, RequestId id, protocol::SettingsMessage change, Done done) {
  check_gl_thread();
  if (!doc_) return done ? done(ServiceError{ErrorCode::not_found, "no such document"}) : void();
  protocol::DocumentSettings settings;
  {
    std::lock_guard<std::mutex> lk(meta_mu_);
    settings = asked_;
    if (change.up) settings.up = *change.up;
    if (change.texel_floor) settings.texel_floor = *change.texel_floor;
    asked_ = settings;
  }
  const std::string stored = protocol::encode(settings);
  auto s = std::make_shared<Slot>();
  s->outs.push_back({Out::All, 0, text(protocol::SettingsChangedMessage{settings})});
  if (client) s->outs.push_back({Out::One, client, text(protocol::AckMessage{id, std::nullopt})});
  commit_meta(
      client, id, s,
      [doc = id_, stored](store::Store& st, std::string* why) { return st.set_document_settings(doc, stored, why); },
      [self = shared_from_this(), settings] {
        // Operations applied from here on take the new floor (DocHost::op).
        std::lock_guard<std::mutex> lk(self->meta_mu_);
        self->up_ = settings.up;
        self->texel_floor_ = settings.texel_floor;
      },
      std::move(done),
      [self = shared_from_this()] {  // not stored: the next change starts from what is
        std::lock_guard<std::mutex> lk(self->meta_mu_);
        self->asked_ = protocol::DocumentSettings{self->up_, self->texel_floor_};
      });
}

void DocHost::remove(Done done) {
  check_gl_thread();
  if (!stored_ || !ctx_.persistence) return done(std::nullopt);
  removing = true;
  // Queued from here, the removal comes after the appends of every operation applied before it
  // (this thread queued them), and no operation is applied after it (removing).
  ctx_.persistence->later([self = shared_from_this(), done = std::move(done)](store::Store& st) {
    std::string why;
    if (st.remove_document(self->id_, &why)) return done(std::nullopt);
    log::error(log::Doc{self->id_}, "store: %s", why.c_str());
    self->ctx_.persistence->write_failed(why.empty() ? "a deletion could not be stored" : why);
    self->removing = false;
    done(ServiceError{ErrorCode::unavailable, "the deletion could not be stored (" + why + "); the document is kept"});
  });
}

void DocHost::finish_remove() {
  check_gl_thread();
  auto s = std::make_shared<Slot>();
  s->outs.push_back({Out::All, 0, text(protocol::ClosedMessage{protocol::ClosedReason::deleted})});
  s->outs.push_back(close_all(CloseCode::deleted));
  push_slot(s, {}, false);
  close();
}

void DocHost::move_away(bool failed) {
  check_gl_thread();
  moved_away = true;
  // Not through the ordered slots: those after a fenced append wait on a commit that never comes.
  const CloseCode code = failed ? CloseCode::try_again_later : CloseCode::moved;
  outbox_.abandon(text(protocol::ClosedMessage{failed ? protocol::ClosedReason::unavailable : protocol::ClosedReason::moved}),
                  protocol::close_value(code), protocol::close_reason(code));
  close();
}

std::function<void()> DocHost::export_copy(ExportJob job) {
  check_gl_thread();
#ifdef CHAMELEON_SERVICE_EXPORT
  if (!doc_) return {};
  auto patches = std::make_shared<std::unordered_map<PatchId, PatchPtr>>(doc_->patches());
  // A refined document exports its refined mesh (export_input copies it); else the loaded mesh
  // with a copy of the entries.
  auto copied = std::make_shared<ExportInput>(export_input(*doc_));
  std::shared_ptr<std::vector<FaceEntry>> entries;
  if (!copied->owned_mesh) {
    entries = std::make_shared<std::vector<FaceEntry>>(doc_->entries());
    *copied = ExportInput{mesh_.get(), entries.get(), nullptr, nullptr, nullptr};
  }
  copied->patches = patches.get();
  return [mesh = mesh_, entries, patches, copied, job = std::move(job)] { job(*copied); };
#else
  (void)job;
  return {};
#endif
}

}  // namespace chameleon::service
