#include "hub.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <filesystem>
#include <future>
#include <map>
#include <mutex>
#include <random>
#include <thread>
#include <unordered_map>
#include <unordered_set>

#include "egl_renderer.h"
#include "mesh_io.h"
#include "png_codec.h"
#include "store.h"
#if __has_include("export.h")
#include "export.h"
#define CHAMELEON_NET_EXPORT 1
#endif

namespace chameleon::net {

using nlohmann::json;
namespace fs = std::filesystem;

nlohmann::json Limits::to_json() const {
  return json{{"message_bytes", message_bytes},   {"stroke_points", stroke_points},
              {"ops_per_second", ops_per_second}, {"queue_bytes", queue_bytes},
              {"upload_bytes", upload_bytes},     {"presence_per_second", presence_per_second}};
}

nlohmann::json DocInfo::to_json() const {
  return json{{"id", id},           {"name", name},       {"faces", faces}, {"vertices", vertices},
              {"seq", seq},         {"patches", patches}, {"clients", clients}};
}

namespace {

// A FIFO of tasks run by one or more threads.
class TaskQueue {
 public:
  void push(std::function<void()> f) {
    {
      std::lock_guard<std::mutex> lk(mu_);
      q_.push_back(std::move(f));
    }
    cv_.notify_one();
  }
  // Returns false once stopped and empty.
  bool pop(std::function<void()>& f) {
    std::unique_lock<std::mutex> lk(mu_);
    cv_.wait(lk, [&] { return stop_ || !q_.empty(); });
    if (q_.empty()) return false;
    f = std::move(q_.front());
    q_.pop_front();
    return true;
  }
  void stop() {
    {
      std::lock_guard<std::mutex> lk(mu_);
      stop_ = true;
    }
    cv_.notify_all();
  }

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> q_;
  bool stop_ = false;
};

// One outgoing action of a slot. Frames left null are being encoded by a worker.
struct Out {
  enum Kind { All, One, Subscribe, CloseAll };
  Out(Kind k, uint32_t c = 0, FramePtr f = nullptr, uint16_t cd = 0, std::string why = {})
      : kind(k), client(c), frame(std::move(f)), code(cd), reason(std::move(why)) {}
  Kind kind = All;
  uint32_t client = 0;
  FramePtr frame;
  uint16_t code = 0;
  std::string reason;
};

struct Slot {
  std::vector<Out> outs;
  std::atomic<int> pending{0};
};

json error_json(const json& id, const std::string& code, const std::string& reason) {
  return json{{"type", "error"}, {"id", id}, {"code", code}, {"reason", reason}};
}

// The refinement records of an operation (or all of them, in a snapshot): [face, edge, vertex,
// x, y, z] each, applied in order (PROTOCOL.md §9.9).
json refine_json(uint32_t seq, const std::vector<Refinement>& rs) {
  json a = json::array();
  for (const Refinement& r : rs)
    a.push_back(json::array({r.face, int(r.edge), r.vertex, r.position.x, r.position.y, r.position.z}));
  return json{{"type", "refine"}, {"seq", seq}, {"records", std::move(a)}};
}

std::string dump(const json& j) { return j.dump(-1, ' ', false, json::error_handler_t::replace); }

std::string extension_of(const std::string& name) {
  const auto dot = name.rfind('.');
  if (dot == std::string::npos) return {};
  std::string e = name.substr(dot);
  for (char& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

}  // namespace

struct Channel::Doc {
  std::string id;
  bool is_sample = false;
  std::shared_ptr<const Mesh> mesh;           // immutable copy, for export off the GL thread
  std::shared_ptr<const std::string> draco;   // encoded once
  uint32_t faces = 0, vertices = 0;
  std::atomic<bool> deleted{false};
  std::atomic<size_t> pending_ops{0};
  std::atomic<uint64_t> seq{0};
  std::atomic<size_t> live_patches{0};

  std::mutex meta_mu;
  std::string name;
  std::string filename;  // as uploaded; its extension names the stored mesh file

  // GL thread only.
  std::unique_ptr<Document> doc;
  std::unordered_map<PatchId, uint32_t> live;  // faces per patch in use
  std::unordered_map<PatchId, uint32_t> born;  // seq of the operation that made a patch
  bool stored = false;                         // kept in the Store (--data)
  uint64_t ops_since_compact = 0;

  // Encoded PATCH messages, shared by every delta and snapshot that sends them.
  std::mutex frames_mu;
  std::unordered_map<PatchId, FramePtr> patch_frames;

  // Outbox and clients.
  struct Client {
    PeerPtr peer;
    uint32_t user = 0;
    bool subscribed = false;
    json presence;  // null until the client sends one
  };
  std::mutex out_mu;
  std::deque<std::shared_ptr<Slot>> outbox;
  std::map<uint32_t, Client> clients;
  uint32_t next_client = 1;
  std::unordered_map<std::string, uint32_t> users;  // token -> user
  uint32_t next_user = 1;
};

struct Hub::Impl {
  Hub* hub = nullptr;
  TaskQueue gl;
  TaskQueue work;  // PNG / Draco encoding of deltas and snapshots: the painting path
  std::thread gl_thread;
  std::vector<std::thread> workers;
  // Uploads and exports run on a thread of their own, at most kMaxBulkJobs queued, so that a
  // stream of export requests (the sample's is public) never delays anyone's deltas.
  static constexpr int kMaxBulkJobs = 8;
  TaskQueue bulk;
  std::thread bulk_thread;
  std::atomic<int> bulk_jobs{0};
  bool reserve_bulk() {
    if (bulk_jobs.fetch_add(1) >= kMaxBulkJobs) {
      bulk_jobs.fetch_sub(1);
      return false;
    }
    return true;
  }
  std::unique_ptr<EglRenderer> renderer;  // GL thread only
  std::string gl_name;
  // --data: the durable store, written by one thread in GL order (so an operation's delta goes
  // out, and is acknowledged, only after its COMMIT).
  std::unique_ptr<store::Store> store;
  TaskQueue store_q;
  std::thread store_thread;

  std::mutex docs_mu;
  std::unordered_map<std::string, std::shared_ptr<Channel::Doc>> docs;

  using DocPtr = std::shared_ptr<Channel::Doc>;

  void flush(Channel::Doc& d) {
    std::lock_guard<std::mutex> lk(d.out_mu);
    while (!d.outbox.empty() && d.outbox.front()->pending.load(std::memory_order_acquire) == 0) {
      std::shared_ptr<Slot> s = std::move(d.outbox.front());
      d.outbox.pop_front();
      for (Out& o : s->outs) deliver(d, o);
    }
  }

  // Called with out_mu held.
  void deliver(Channel::Doc& d, Out& o) {
    switch (o.kind) {
      case Out::All:
        for (auto& [c, cl] : d.clients)
          if (cl.subscribed) cl.peer->send(o.frame);
        break;
      case Out::One: {
        auto it = d.clients.find(o.client);
        if (it != d.clients.end()) it->second.peer->send(o.frame);
        break;
      }
      case Out::Subscribe: {
        auto it = d.clients.find(o.client);
        if (it == d.clients.end()) break;
        it->second.subscribed = true;
        for (auto& [c, cl] : d.clients)
          if (c != o.client && !cl.presence.is_null())
            it->second.peer->send(text_frame(dump(presence_json(c, cl))));
        break;
      }
      case Out::CloseAll:
        for (auto& [c, cl] : d.clients) cl.peer->close(o.code, o.reason);
        break;
    }
  }

  static json presence_json(uint32_t client, const Channel::Doc::Client& cl) {
    json j = {{"type", "presence"}, {"client", client}, {"user", cl.user}};
    for (auto& [k, v] : cl.presence.items()) j[k] = v;
    return j;
  }

  // GL thread: appends a slot in document order, then hands its encodings to the workers.
  void push_slot(const DocPtr& d, std::shared_ptr<Slot> s, std::vector<std::pair<size_t, PatchPtr>> encode,
                 std::function<void()> durable = {}) {
    s->pending.store(int(encode.size()) + (durable ? 1 : 0), std::memory_order_release);
    {
      std::lock_guard<std::mutex> lk(d->out_mu);
      d->outbox.push_back(s);
    }
    if (durable)
      store_q.push([this, d, s, durable = std::move(durable)] {
        durable();
        if (s->pending.fetch_sub(1, std::memory_order_acq_rel) == 1) flush(*d);
      });
    if (encode.empty()) {
      if (!durable) flush(*d);
      return;
    }
    const int level = hub->options_.png_level;
    for (auto& [index, patch] : encode) {
      const uint32_t born = d->born.count(patch->id) ? d->born[patch->id] : 0;
      work.push([this, d, s, index = index, patch = patch, born, level] {
        FramePtr f = binary_frame(patch_message(*patch, born, level));
        {
          std::lock_guard<std::mutex> lk(d->frames_mu);
          d->patch_frames.emplace(patch->id, f);
        }
        s->outs[index].frame = std::move(f);
        if (s->pending.fetch_sub(1, std::memory_order_acq_rel) == 1) flush(*d);
      });
    }
  }

  // GL thread: an Out for patch `id`, from the cache or queued for encoding.
  void add_patch_out(const DocPtr& d, Slot& s, Out::Kind kind, uint32_t client, PatchId id,
                     std::vector<std::pair<size_t, PatchPtr>>& encode) {
    Out o{kind, client, nullptr};
    {
      std::lock_guard<std::mutex> lk(d->frames_mu);
      auto it = d->patch_frames.find(id);
      if (it != d->patch_frames.end()) o.frame = it->second;
    }
    if (!o.frame) {
      PatchPtr p = d->doc->patch(id);
      if (!p) return;  // not expected: every entry names a patch the document holds
      encode.emplace_back(s.outs.size(), std::move(p));
    }
    s.outs.push_back(std::move(o));
  }

  void one(const DocPtr& d, uint32_t client, json j) {
    auto s = std::make_shared<Slot>();
    s->outs.push_back({Out::One, client, text_frame(dump(j))});
    push_slot(d, s, {});
  }

  // Faces per patch, from the document (faces that refinement retired show nothing).
  static void recount_live(Channel::Doc& d) {
    d.live.clear();
    const std::vector<FaceEntry>& es = d.doc->entries();
    for (uint32_t f = 0; f < es.size(); ++f)
      if (!d.doc->retired(f)) ++d.live[es[f].patch];
  }

  void update_counters(Channel::Doc& d) {
    d.seq.store(d.doc->seq());
    size_t n = 0;
    for (auto& [id, c] : d.live) n += c > 0;
    d.live_patches.store(n);
  }

  // ---- GL thread tasks ---------------------------------------------------------------------

  // History's memory (DocumentOptions::undo_bytes): a stored document reads evicted patches back
  // from the store (after the appends queued so far, so that the patch is committed).
  void attach_history_memory(const DocPtr& d) {
    d->doc->set_undo_bytes(hub->options_.document.undo_bytes);
    if (!store || !d->stored) return;
    d->doc->set_patch_source([this, id = d->id](PatchId pid) -> PatchPtr {
      std::promise<void> flushed;
      auto f = flushed.get_future();
      store_q.push([&flushed] { flushed.set_value(); });
      f.wait();
      std::string why;
      PatchPtr p = store->load_patch(id, pid, &why);
      if (!p) std::fprintf(stderr, "chameleon serve: store: %s: %s\n", id.c_str(), why.c_str());
      return p;
    });
    // A restored document replayed its whole history into memory: within budget from the start.
    d->doc->enforce_undo_budget();
  }

  // After each operation: keep history's pixels within the budget. Evicted and collected patches
  // leave the PNG cache too; users whose oldest undo steps were dropped are told how deep their
  // undo now goes.
  void enforce_history_memory(const DocPtr& d) {
    const UndoBudgetResult r = d->doc->enforce_undo_budget();
    if (r.empty()) return;
    {
      std::lock_guard<std::mutex> lk(d->frames_mu);
      for (PatchId p : r.evicted) d->patch_frames.erase(p);
      for (PatchId p : r.collected) d->patch_frames.erase(p), d->born.erase(p);
    }
    if (r.undo_depth.empty()) return;
    auto s = std::make_shared<Slot>();
    for (const auto& [user, depth] : r.undo_depth)
      s->outs.push_back({Out::All, 0, text_frame(dump({{"type", "undo_depth"}, {"user", user}, {"depth", depth},
                                                         {"reason", "memory"}}))});
    push_slot(d, s, {});
  }

  void gl_join(const DocPtr& d, uint32_t client, uint32_t user) {
    if (!d->doc) {
      // The document was deleted between the join and now: say so rather than leave the
      // client waiting for a snapshot that will never come.
      auto s = std::make_shared<Slot>();
      s->outs.push_back({Out::One, client, text_frame(dump({{"type", "closed"}, {"reason", "deleted"}}))});
      s->outs.push_back({Out::CloseAll, 0, nullptr, 4410, "document deleted"});
      push_slot(d, s, {});
      return;
    }
    const Document& doc = *d->doc;
    const uint32_t seq = uint32_t(doc.seq());
    std::string name;
    {
      std::lock_guard<std::mutex> lk(d->meta_mu);
      name = d->name;
    }
    auto s = std::make_shared<Slot>();
    std::vector<std::pair<size_t, PatchPtr>> encode;
    json welcome = {{"type", "welcome"}, {"v", kSessionVersion}, {"doc", d->id},     {"name", name},
                    {"client", client},  {"user", user},         {"seq", seq},       {"faces", d->faces},
                    {"vertices", d->vertices}, {"base", protocol::color_to_hex(doc.base_color())},
                    {"limits", hub->options_.limits.to_json()}};
    welcome["limits"]["undo_bytes"] = hub->options_.document.undo_bytes;  // 0: no limit
    welcome["limits"]["undo_steps"] = hub->options_.document.max_undo_steps;
    s->outs.push_back({Out::One, client, text_frame(dump(welcome))});
    s->outs.push_back({Out::One, client, binary_frame(mesh_message(seq, d->faces, d->vertices, *d->draco))});
    if (!doc.refinements().empty())
      s->outs.push_back({Out::One, client, text_frame(dump(refine_json(seq, doc.refinements())))});
    std::vector<PatchId> ids;
    for (auto& [id, c] : d->live)
      if (c > 0) ids.push_back(id);
    std::sort(ids.begin(), ids.end());
    for (PatchId id : ids) add_patch_out(d, *s, Out::One, client, id, encode);
    std::vector<uint32_t> all;  // every face but those refinement retired
    all.reserve(doc.entries().size());
    for (uint32_t f = 0; f < doc.entries().size(); ++f)
      if (!doc.retired(f)) all.push_back(f);
    s->outs.push_back({Out::One, client, binary_frame(faces_message(seq, true, all, doc.entries()))});
    s->outs.push_back({Out::One, client,
                       text_frame(dump({{"type", "snapshot"}, {"seq", seq}, {"patches", ids.size()}}))});
    s->outs.push_back({Out::Subscribe, client, nullptr});
    push_slot(d, s, std::move(encode));
  }

  void gl_op(const DocPtr& d, uint32_t client, uint32_t user, json id, Operation op,
             std::chrono::steady_clock::time_point queued) {
    d->pending_ops.fetch_sub(1);
    if (!d->doc) return;
    const auto t0 = std::chrono::steady_clock::now();
    const double queue_ms = std::chrono::duration<double, std::milli>(t0 - queued).count();
    std::variant<Delta, OpError> r;
    try {
      r = d->doc->apply(op, user);
    } catch (const std::exception& e) {
      r = OpError{"internal", std::string("the engine failed: ") + e.what()};
    }
    const double apply_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (auto* e = std::get_if<OpError>(&r)) {
      one(d, client, error_json(id, e->code, e->reason));
      return;
    }
    const Delta& delta = std::get<Delta>(r);
    const uint32_t seq = uint32_t(delta.seq);
    for (const PatchPtr& p : delta.new_patches) d->born[p->id] = seq;
    // Patches the faces now use that were not in use before the operation: the clients may not
    // hold them (new ones, or old ones an undo brings back).
    std::vector<PatchId> send;
    {
      std::unordered_set<PatchId> seen;
      for (const FaceChange& c : delta.faces) {
        auto it = d->live.find(c.after.patch);
        if ((it == d->live.end() || it->second == 0) && seen.insert(c.after.patch).second)
          send.push_back(c.after.patch);
      }
      for (const FaceChange& c : delta.faces) {
        auto it = d->live.find(c.before.patch);
        if (it != d->live.end() && it->second > 0 && --it->second == 0) d->live.erase(it);
        ++d->live[c.after.patch];
      }
    }
    std::sort(send.begin(), send.end());
    // Refined faces: their halves show the retired faces' patches (no face change says so).
    if (!delta.refinements.empty()) recount_live(*d);
    update_counters(*d);
    auto s = std::make_shared<Slot>();
    std::vector<std::pair<size_t, PatchPtr>> encode;
    for (PatchId p : send) add_patch_out(d, *s, Out::All, 0, p, encode);
    // Records before the FACES frame that names the new faces (session version 2, PROTOCOL.md §9.9).
    if (!delta.refinements.empty()) s->outs.push_back({Out::All, 0, text_frame(dump(refine_json(seq, delta.refinements)))});
    s->outs.push_back({Out::All, 0, binary_frame(faces_message(seq, delta.faces))});
    json dj = {{"type", "delta"}, {"seq", seq},     {"op", delta.op},         {"user", user},
               {"client", client}, {"faces", delta.faces.size()}, {"patches", send}};
    dj["apply_ms"] = std::round(apply_ms * 1000.0) / 1000.0;
    dj["queue_ms"] = std::round(queue_ms * 1000.0) / 1000.0;
    if (delta.target_seq) dj["target_seq"] = *delta.target_seq;
    if (delta.base_after) dj["base"] = protocol::color_to_hex(*delta.base_after);
    if (!delta.boundaries.empty()) {
      json b = json::array();
      for (const BoundaryChange& c : delta.boundaries) b.push_back(json::array({c.a, c.b, c.after}));
      dj["boundaries"] = std::move(b);
    }
    s->outs.push_back({Out::All, 0, text_frame(dump(dj))});
    s->outs.push_back({Out::One, client, text_frame(dump({{"type", "ack"}, {"id", id}, {"seq", seq}}))});
    std::function<void()> durable;
    if (store && d->stored) {
      durable = [this, d, delta = std::make_shared<const Delta>(delta)] {
        std::string why;
        if (!store->append(d->id, *delta, &why)) {
          // Crash-only: the operation was neither sent nor acknowledged (its slot never
          // completes), and memory is now ahead of the database; stopping keeps "everything
          // anyone was told is durable". A restart comes back at the last commit.
          std::fprintf(stderr, "chameleon serve: store: %s: seq %llu: %s; stopping (nothing that is not stored was sent)\n",
                       d->id.c_str(), static_cast<unsigned long long>(delta->seq), why.c_str());
          std::fflush(stderr);
          std::_Exit(70);
        }
      };
    }
    push_slot(d, s, std::move(encode), std::move(durable));
    enforce_history_memory(d);
    // Keep memory and the database bounded now and then: patches that no face and no possible
    // undo / redo reaches go, from the document, the renderer, our PNG cache and the store. The
    // store's collect + compact reads the document, so it runs here on the GL thread, once every
    // append so far (this one included) is in.
    if (++d->ops_since_compact >= std::max<size_t>(1, hub->options_.collect_every_ops)) {
      d->ops_since_compact = 0;
      if (store && d->stored) {
        std::promise<void> flushed;
        auto f = flushed.get_future();
        store_q.push([&flushed] { flushed.set_value(); });
        f.wait();
        std::string why;
        if (!store->collect_and_compact(d->id, *d->doc, &why))
          std::fprintf(stderr, "chameleon serve: store: compact %s: %s\n", d->id.c_str(), why.c_str());
      }
      const std::vector<PatchId> gone = d->doc->collect_garbage();
      std::lock_guard<std::mutex> lk(d->frames_mu);
      for (PatchId p : gone) {
        d->patch_frames.erase(p);
        d->born.erase(p);
      }
    }
  }

  void gl_pick(const DocPtr& d, uint32_t client, json id, const protocol::PickQuery& q) {
    if (!d->doc) return;
    json j = {{"type", "pick"}, {"id", id}};
    const auto c = d->doc->pick_color(q.camera, q.point);
    j["hit"] = c.has_value();
    if (c) {
      j["color"] = protocol::color_to_hex(*c);
      const uint32_t f = d->doc->pick_face(q.camera, q.point);
      if (f != kNoFace) j["face"] = f;
    }
    one(d, client, std::move(j));
  }

  void gl_hash(const DocPtr& d, uint32_t client, json id) {
    if (!d->doc) return;
    one(d, client, {{"type", "hash"}, {"id", id}, {"seq", d->doc->seq()}, {"hash", hash_hex(d->doc->state_hash())}});
  }

  void gl_rename(const DocPtr& d, uint32_t client, json id, std::string name) {
    if (!d->doc) return;
    auto s = std::make_shared<Slot>();
    s->outs.push_back({Out::All, 0, text_frame(dump({{"type", "renamed"}, {"name", name}}))});
    if (client) s->outs.push_back({Out::One, client, text_frame(dump({{"type", "ack"}, {"id", id}}))});
    push_slot(d, s, {});
  }

  void gl_delete(const DocPtr& d) {
    auto s = std::make_shared<Slot>();
    s->outs.push_back({Out::All, 0, text_frame(dump({{"type", "closed"}, {"reason", "deleted"}}))});
    s->outs.push_back({Out::CloseAll, 0, nullptr, 4410, "document deleted"});
    push_slot(d, s, {});
    d->doc.reset();  // on the GL thread, as every Document call
    d->live.clear();
    // Queued from here, the removal comes after the appends of every operation applied before
    // it (they were queued by this thread); queued from the caller's thread it could overtake
    // them, and a late append would then fail and stop the server.
    if (d->stored)
      store_later([id = d->id](store::Store& st) {
        std::string why;
        if (!st.remove_document(id, &why)) std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
      });
  }

  // ---- store -------------------------------------------------------------------------------

  // Any thread: queued behind the appends already queued.
  void store_later(std::function<void(store::Store&)> f) {
    if (!store) return;
    store_q.push([this, f = std::move(f)] { f(*store); });
  }
  void store_rename(const Channel::Doc& d, const std::string& name) {
    if (!d.stored) return;
    store_later([id = d.id, name](store::Store& st) {
      std::string why;
      if (!st.rename_document(id, name, &why)) std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
    });
  }
};

// ---- Channel ---------------------------------------------------------------------------------

Channel::Channel(std::shared_ptr<Doc> doc, Hub* hub, uint32_t client, uint32_t user)
    : doc_(std::move(doc)), hub_(hub), client_(client), user_(user) {}

Channel::~Channel() { leave(); }

const std::string& Channel::doc_id() const { return doc_->id; }

void Channel::op(nlohmann::json id, Operation op) {
  const Limits& lim = hub_->options_.limits;
  if (doc_->pending_ops.load() >= lim.pending_ops_per_document) {
    std::lock_guard<std::mutex> lk(doc_->out_mu);
    auto it = doc_->clients.find(client_);
    if (it != doc_->clients.end())
      it->second.peer->send(text_frame(dump(error_json(id, "busy", "the document's operation queue is full; try again"))));
    return;
  }
  doc_->pending_ops.fetch_add(1);
  auto* impl = hub_->impl_.get();
  impl->gl.push([impl, d = doc_, c = client_, u = user_, id = std::move(id), op = std::move(op),
                 t = std::chrono::steady_clock::now()]() mutable { impl->gl_op(d, c, u, std::move(id), std::move(op), t); });
}

void Channel::pick(nlohmann::json id, protocol::PickQuery q) {
  auto* impl = hub_->impl_.get();
  impl->gl.push([impl, d = doc_, c = client_, id = std::move(id), q] { impl->gl_pick(d, c, id, q); });
}

void Channel::hash(nlohmann::json id) {
  auto* impl = hub_->impl_.get();
  impl->gl.push([impl, d = doc_, c = client_, id = std::move(id)] { impl->gl_hash(d, c, id); });
}

void Channel::rename(nlohmann::json id, std::string name) {
  {
    std::lock_guard<std::mutex> lk(doc_->meta_mu);
    doc_->name = name;
  }
  auto* impl = hub_->impl_.get();
  impl->store_rename(*doc_, name);
  impl->gl.push([impl, d = doc_, c = client_, id = std::move(id), name = std::move(name)] {
    impl->gl_rename(d, c, id, name);
  });
}

void Channel::presence(nlohmann::json state) {
  std::lock_guard<std::mutex> lk(doc_->out_mu);
  auto me = doc_->clients.find(client_);
  if (me == doc_->clients.end()) return;
  if (me->second.presence.is_null()) me->second.presence = json::object();
  for (auto& [k, v] : state.items()) me->second.presence[k] = v;
  FramePtr f = text_frame(dump(Hub::Impl::presence_json(client_, me->second)));
  for (auto& [c, cl] : doc_->clients)
    if (c != client_ && cl.subscribed) cl.peer->send(f);
}

void Channel::leave() {
  if (left_) return;
  left_ = true;
  std::lock_guard<std::mutex> lk(doc_->out_mu);
  auto me = doc_->clients.find(client_);
  if (me == doc_->clients.end()) return;
  const bool announce = !me->second.presence.is_null();
  doc_->clients.erase(me);
  if (!announce) return;
  FramePtr f = text_frame(dump({{"type", "leave"}, {"client", client_}}));
  for (auto& [c, cl] : doc_->clients)
    if (cl.subscribed) cl.peer->send(f);
}

// ---- Hub -------------------------------------------------------------------------------------

Hub::Hub(HubOptions options) : options_(std::move(options)), impl_(std::make_unique<Impl>()) {
  impl_->hub = this;
}

std::unique_ptr<Hub> Hub::create(HubOptions options, std::string* error) {
  std::unique_ptr<Hub> hub(new Hub(std::move(options)));
  Impl* impl = hub->impl_.get();
  std::promise<std::string> started;
  auto fut = started.get_future();
  impl->gl_thread = std::thread([impl, &started] {
    std::string why;
    impl->renderer = EglRenderer::create(&why);
    if (impl->renderer) impl->gl_name = impl->renderer->gl_renderer();
    const bool ok = impl->renderer != nullptr;
    started.set_value(ok ? std::string() : (why.empty() ? std::string("EGL failed") : why));
    if (!ok) return;
    std::function<void()> f;
    while (impl->gl.pop(f)) f();
  });
  std::string why = fut.get();
  if (!why.empty()) {
    impl->gl_thread.join();
    if (error) *error = "no OpenGL through EGL: " + why;
    hub->impl_->gl.stop();
    return nullptr;
  }
  const int n = std::max(1, hub->options_.workers);
  for (int i = 0; i < n; ++i)
    impl->workers.emplace_back([impl] {
      std::function<void()> f;
      while (impl->work.pop(f)) f();
    });
  impl->bulk_thread = std::thread([impl] {
    std::function<void()> f;
    while (impl->bulk.pop(f)) {
      f();
      impl->bulk_jobs.fetch_sub(1);
    }
  });

  // Reload the store: every document, rebuilt on the GL thread by replaying its deltas.
  if (!hub->options_.data_dir.empty()) {
    std::error_code ec;
    fs::create_directories(hub->options_.data_dir, ec);
    std::string why;
    store::StoreOptions so;
    so.synchronous_full = hub->options_.store_synchronous_full;
    impl->store = store::Store::open(hub->options_.data_dir, so, &why);
    if (!impl->store) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;  // ~Hub stops the threads
    }
    impl->store_thread = std::thread([impl] {
      std::function<void()> f;
      while (impl->store_q.pop(f)) f();
    });
    auto all = impl->store->load_all(&why);
    if (!all) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;
    }
    std::promise<std::string> done;
    auto fut = done.get_future();
    impl->gl.push([impl, all = std::move(*all), &done]() mutable {
      for (store::StoredDocument& sd : all) {
        auto r = store::restore_document(sd, *impl->renderer);
        if (auto* e = std::get_if<std::string>(&r)) {
          // Never a silently missing document: the server does not start.
          done.set_value(impl->store->path() + ": " + *e);
          return;
        }
        auto d = std::make_shared<Channel::Doc>();
        d->id = sd.record.id;
        d->name = sd.record.name;
        d->filename = sd.record.mesh_name;
        d->stored = true;
        d->doc = std::move(std::get<std::unique_ptr<Document>>(r));
        impl->attach_history_memory(d);
        d->mesh = std::make_shared<const Mesh>(d->doc->base_mesh());  // refinements go as records
        d->faces = uint32_t(d->mesh->faces.size());
        d->vertices = uint32_t(d->mesh->positions.size());
        std::string derr;
        d->draco = std::make_shared<const std::string>(encode_draco(*d->mesh, 16, &derr));
        Impl::recount_live(*d);
        uint32_t max_user = 0;
        for (const Delta& delta : sd.deltas) {
          for (const PatchPtr& p : delta.new_patches) d->born[p->id] = uint32_t(delta.seq);
          max_user = std::max(max_user, delta.user);
        }
        for (const store::StoredUser& u : sd.users) {
          d->users[u.token] = u.user;
          max_user = std::max(max_user, u.user);
        }
        d->next_user = max_user + 1;
        impl->update_counters(*d);
        std::lock_guard<std::mutex> lk(impl->docs_mu);
        impl->docs[d->id] = d;
      }
      done.set_value({});
    });
    if (std::string bad = fut.get(); !bad.empty()) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + bad;
      return nullptr;  // ~Hub destroys the documents restored so far on the GL thread
    }
  }
  return hub;
}

Hub::~Hub() {
  Impl* impl = impl_.get();
  std::vector<std::shared_ptr<Channel::Doc>> docs;
  {
    std::lock_guard<std::mutex> lk(impl->docs_mu);
    for (auto& [id, d] : impl->docs) docs.push_back(d);
    impl->docs.clear();
  }
  for (auto& d : docs) {
    std::lock_guard<std::mutex> lk(d->out_mu);
    for (auto& [c, cl] : d->clients) cl.peer->close(1001, "server shutting down");
  }
  impl->gl.push([impl, docs] {
    for (auto& d : docs) {
      d->doc.reset();
      d->live.clear();
    }
    impl->renderer.reset();
  });
  impl->gl.stop();
  if (impl->gl_thread.joinable()) impl->gl_thread.join();
  impl->store_q.stop();  // after the GL thread: it queues the appends
  if (impl->store_thread.joinable()) impl->store_thread.join();
  impl->work.stop();
  for (auto& t : impl->workers) t.join();
  impl->bulk.stop();
  if (impl->bulk_thread.joinable()) impl->bulk_thread.join();
  for (auto& d : docs) {
    std::lock_guard<std::mutex> lk(d->out_mu);
    d->clients.clear();  // breaks the peer <-> document cycle
    d->outbox.clear();
  }
}

std::string Hub::gl_renderer() const { return impl_->gl_name; }

std::string Hub::random_id() {
  std::random_device rd;
  std::string s;
  char buf[9];
  for (int i = 0; i < 4; ++i) {
    std::snprintf(buf, sizeof buf, "%08x", static_cast<unsigned>(rd()));
    s += buf;
  }
  return s;
}

void Hub::create_document(std::string bytes, std::string filename, std::string name, std::string id,
                          CreateDone done) {
  Impl* impl = impl_.get();
  if (!impl->reserve_bulk())
    return done(HubError{503, "unavailable", "too many uploads and exports in progress; try again shortly"});
  impl->bulk.push([this, impl, bytes = std::move(bytes), filename = std::move(filename), name = std::move(name),
                   id = std::move(id), done = std::move(done)]() mutable {
    LoadResult loaded = load_mesh_bytes(bytes, filename, "");
    if (auto* e = std::get_if<MeshError>(&loaded)) return done(HubError{400, "bad_mesh", e->message()});
    Mesh& mesh = std::get<Mesh>(loaded);
    if (std::string why = validate_mesh(mesh); !why.empty()) return done(HubError{400, "bad_mesh", filename + ": " + why});
    if (mesh.faces.empty()) return done(HubError{400, "bad_mesh", filename + ": the mesh has no faces"});
    std::string err;
    auto draco = std::make_shared<const std::string>(encode_draco(mesh, 16, &err));
    if (draco->empty()) return done(HubError{500, "internal", err});
    auto d = std::make_shared<Channel::Doc>();
    d->is_sample = id == "sample";
    d->id = id.empty() ? random_id() : id;
    d->name = name.empty() ? filename : name;
    d->filename = filename;
    d->faces = uint32_t(mesh.faces.size());
    d->vertices = uint32_t(mesh.positions.size());
    d->draco = std::move(draco);
    d->mesh = std::make_shared<const Mesh>(mesh);
    const bool persist = !options_.data_dir.empty() && !d->is_sample && id.empty();
    impl->gl.push([this, impl, d, mesh = std::move(mesh), bytes = persist ? std::move(bytes) : std::string(),
                   filename, persist, done = std::move(done)]() mutable {
      try {
        d->doc = std::make_unique<Document>(std::move(mesh), options_.document, *impl->renderer);
      } catch (const std::exception& e) {
        return done(HubError{400, "bad_mesh", filename + ": " + e.what()});
      }
      Impl::recount_live(*d);
      impl->update_counters(*d);
      if (persist) {
        store::DocumentRecord rec;
        rec.id = d->id;
        rec.name = d->name;
        rec.mesh_name = filename;
        rec.mesh_format = extension_of(filename).substr(std::min<size_t>(1, extension_of(filename).size()));
        rec.mesh_bytes = std::move(bytes);
        rec.options = options_.document;
        rec.created_unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                                  std::chrono::system_clock::now().time_since_epoch()).count();
        d->stored = true;
        {
          std::lock_guard<std::mutex> lk(impl->docs_mu);
          while (impl->docs.count(d->id)) d->id = random_id();  // 2^-128: never, but cheap
          rec.id = d->id;
          impl->docs[d->id] = d;
        }
        impl->attach_history_memory(d);
        // The upload is answered (201, the id) only once the document and its mesh bytes are
        // committed; nobody can paint on it before, and the appends that follow are queued
        // behind it on the same store thread.
        impl->store_later([this, impl, d, rec = std::move(rec), done = std::move(done)](store::Store& st) mutable {
          std::string why;
          if (!st.create_document(rec, &why)) {
            std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
            {
              std::lock_guard<std::mutex> lk(impl->docs_mu);
              impl->docs.erase(d->id);
            }
            impl->gl.push([d] { d->doc.reset(); });
            return done(HubError{503, "unavailable", "the document could not be stored"});
          }
          done(*info(d->id));
        });
        return;
      }
      {
        std::lock_guard<std::mutex> lk(impl->docs_mu);
        while (impl->docs.count(d->id)) d->id = random_id();  // 2^-128: never, but cheap
        impl->docs[d->id] = d;
      }
      impl->attach_history_memory(d);
      done(*info(d->id));
    });
  });
}

std::variant<DocInfo, HubError> Hub::create_document_from_file(const std::string& path, std::string id,
                                                               std::string name) {
  std::string bytes, why;
  if (!read_file(path, bytes, &why)) return HubError{404, "not_found", why};
  std::promise<std::variant<DocInfo, HubError>> p;
  auto f = p.get_future();
  const std::string filename = fs::path(path).filename().string();
  create_document(std::move(bytes), filename, name.empty() ? fs::path(path).stem().string() : name,
                  std::move(id), [&p](std::variant<DocInfo, HubError> r) { p.set_value(std::move(r)); });
  return f.get();
}

std::optional<DocInfo> Hub::info(const std::string& id) {
  std::shared_ptr<Channel::Doc> d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return std::nullopt;
    d = it->second;
  }
  DocInfo i;
  i.id = d->id;
  {
    std::lock_guard<std::mutex> lk(d->meta_mu);
    i.name = d->name;
  }
  i.faces = d->faces;
  i.vertices = d->vertices;
  i.seq = d->seq.load();
  i.patches = d->live_patches.load();
  {
    std::lock_guard<std::mutex> lk(d->out_mu);
    i.clients = d->clients.size();
  }
  return i;
}

std::optional<DocInfo> Hub::rename(const std::string& id, std::string name) {
  std::shared_ptr<Channel::Doc> d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return std::nullopt;
    d = it->second;
  }
  {
    std::lock_guard<std::mutex> lk(d->meta_mu);
    d->name = name;
  }
  Impl* impl = impl_.get();
  impl->store_rename(*d, name);
  impl->gl.push([impl, d, name] { impl->gl_rename(d, 0, nullptr, name); });
  return info(id);
}

int Hub::remove(const std::string& id) {
  std::shared_ptr<Channel::Doc> d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return 404;
    if (it->second->is_sample) return 403;
    d = it->second;
    impl_->docs.erase(it);
  }
  d->deleted = true;
  Impl* impl = impl_.get();
  impl->gl.push([impl, d] { impl->gl_delete(d); });
  return 0;
}

bool Hub::export_available() {
#ifdef CHAMELEON_NET_EXPORT
  return true;
#else
  return false;
#endif
}

void Hub::export_document(const std::string& id, const std::string& format, ExportDone done) {
#ifdef CHAMELEON_NET_EXPORT
  std::shared_ptr<Channel::Doc> d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return done(HubError{404, "not_found", "no such document"});
    d = it->second;
  }
  Impl* impl = impl_.get();
  if (!impl->reserve_bulk())
    return done(HubError{503, "unavailable", "too many uploads and exports in progress; try again shortly"});
  // Copy the state on the GL thread (entries by value, patches by shared pointer), pack and
  // encode on the bulk thread so painting goes on meanwhile.
  impl->gl.push([impl, d, format, done = std::move(done)]() mutable {
    if (!d->doc) {
      impl->bulk_jobs.fetch_sub(1);
      return done(HubError{404, "not_found", "no such document"});
    }
    auto patches = std::make_shared<std::unordered_map<PatchId, PatchPtr>>(d->doc->patches());
    // A refined document exports its refined mesh (export_input copies it); else the loaded mesh
    // with a copy of the entries.
    ExportInput copied = export_input(*d->doc);
    std::shared_ptr<std::vector<FaceEntry>> entries;
    if (!copied.owned_mesh) {
      entries = std::make_shared<std::vector<FaceEntry>>(d->doc->entries());
      copied = ExportInput{d->mesh.get(), entries.get(), nullptr, nullptr, nullptr};
    }
    copied.patches = patches.get();
    impl->bulk.push([d, entries, patches, copied, format, done = std::move(done)] {
      try {
        const ExportInput& in = copied;
        ExportOptions eo;
        auto atlas = build_atlas(in, eo);
        if (auto* e = std::get_if<std::string>(&atlas)) return done(HubError{500, "export_failed", *e});
        const Atlas& a = std::get<Atlas>(atlas);
        if (format == "glb") return done(encode_glb(in, a, eo));
        ObjFiles files = encode_obj(in, a, "model", eo);
        return done(encode_obj_zip(files, "model"));
      } catch (const std::exception& e) {
        return done(HubError{500, "export_failed", e.what()});
      }
    });
  });
#else
  (void)id;
  (void)format;
  done(HubError{501, "not_implemented", "this build has no exporter"});
#endif
}

std::shared_ptr<Channel> Hub::join(const std::string& id, const std::string& user_token, PeerPtr peer) {
  std::shared_ptr<Channel::Doc> d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return nullptr;
    d = it->second;
  }
  uint32_t client, user;
  {
    std::lock_guard<std::mutex> lk(d->out_mu);
    client = d->next_client++;
    if (user_token.empty()) {
      user = d->next_user++;
    } else {
      auto [it, fresh] = d->users.emplace(user_token, 0);
      if (fresh) {
        it->second = d->next_user++;
        if (d->stored)
          impl_->store_later([id = d->id, tok = user_token, u = it->second](store::Store& st) {
            std::string why;
            if (!st.put_user(id, tok, u, &why)) std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
          });
      }
      user = it->second;
    }
    d->clients[client] = Channel::Doc::Client{std::move(peer), user, false, nullptr};
  }
  Impl* impl = impl_.get();
  impl->gl.push([impl, d, client, user] { impl->gl_join(d, client, user); });
  return std::shared_ptr<Channel>(new Channel(d, this, client, user));
}

void Hub::drain() {
  std::promise<void> p;
  auto f = p.get_future();
  impl_->gl.push([&p] { p.set_value(); });
  f.wait();
  std::vector<std::shared_ptr<Channel::Doc>> docs;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    for (auto& [id, d] : impl_->docs) docs.push_back(d);
  }
  for (auto& d : docs)
    for (;;) {
      {
        std::lock_guard<std::mutex> lk(d->out_mu);
        if (d->outbox.empty()) break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
}

}  // namespace chameleon::net
