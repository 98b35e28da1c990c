#include "hub.h"

#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <future>
#include <mutex>
#include <random>
#include <thread>
#include <unordered_map>

#include "admission.h"
#include "bulk.h"
#include "host.h"
#include "log.h"
#include "mesh_io.h"
#include "file.h"
#include "png_codec.h"
#include "persistence.h"
#include "session_out.h"
#include "store.h"
#include "task_queue.h"
#include "wire_mesh.h"
#include "wire.h"

namespace chameleon::service {

using protocol::RequestId;
namespace fs = std::filesystem;

protocol::SessionLimits HubOptions::session_limits() const {
  protocol::SessionLimits l;
  l.message_bytes = limits.message_bytes;
  l.stroke_points = limits.stroke_points;
  l.ops_per_second = limits.ops_per_second;
  l.queue_bytes = limits.queue_bytes;
  l.upload_bytes = limits.upload_bytes;
  l.presence_per_second = limits.presence_per_second;
  l.undo_bytes = document.undo_bytes;  // 0: no limit
  l.undo_steps = document.max_undo_steps;
  l.max_faces = limits.max_faces;
  l.max_vertices = limits.max_vertices;
  l.max_texture_pixels = limits.max_texture_pixels;
  l.max_coordinate = limits.max_coordinate;
  l.max_viewport_pixels = limits.max_viewport_pixels;
  l.max_brush_pixels = limits.max_brush_pixels;
  l.max_connections = limits.max_connections;
  l.max_documents = limits.max_documents;
  return l;
}

LoadOptions Limits::load_options() const {
  LoadOptions o;
  o.max_faces = max_faces;
  o.max_vertices = max_vertices;
  o.max_texture_pixels = max_texture_pixels;
  o.max_coordinate = max_coordinate;
  return o;
}

namespace {

std::string extension_of(const std::string& name) {
  const auto dot = name.rfind('.');
  if (dot == std::string::npos) return {};
  std::string e = name.substr(dot);
  for (char& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
  return e;
}
}  // namespace

using HostPtr = std::shared_ptr<DocHost>;

// One GL worker: a thread, its EGL context (in its renderer) and the fair queue of the
// documents assigned to it.
struct GlWorker {
  FairQueue queue;
  std::thread thread;
  std::unique_ptr<Renderer> renderer;  // made, used and destroyed on `thread` only
  std::string name;
  std::promise<void> finished;         // its queue is done (shutdown)
};

struct Hub::Impl {
  std::vector<std::unique_ptr<GlWorker>> workers;
  std::promise<void> release_gate;  // set once every worker has finished: renderers go then
  TaskQueue encoders;  // PNG encoding of deltas and snapshots: the painting path
  std::vector<std::thread> encoder_threads;
  std::unique_ptr<BulkJobs> bulk;
  std::unique_ptr<Persistence> persistence;  // --data
  HostContext context;  // the hub's part; context_for() adds a worker's

  HostContext context_for(int w) const {
    HostContext c = context;
    c.worker = w;
    c.gl_thread = workers[size_t(w)]->thread.get_id();
    return c;
  }
  // Runs `f` on document `d`'s GL worker, in turn with the worker's other documents.
  void push(const HostPtr& d, std::function<void()> f) { workers[size_t(d->worker())]->queue.push(d.get(), std::move(f)); }
  bool on_gl_thread() const {
    for (const auto& w : workers)
      if (std::this_thread::get_id() == w->thread.get_id()) return true;
    return false;
  }
  // The worker for a new document: the one holding the fewest now.
  int pick_worker() {
    std::vector<size_t> n(workers.size(), 0);
    {
      std::lock_guard<std::mutex> lk(docs_mu);
      for (auto& [id, d] : docs) ++n[size_t(d->worker())];
    }
    return int(std::min_element(n.begin(), n.end()) - n.begin());
  }

  std::mutex docs_mu;
  std::unordered_map<std::string, HostPtr> docs;

  // Shared store (PROTOCOL.md §9.10): documents load on first use, one at a time; the lease
  // thread checks the epochs of the ones held here.
  std::mutex load_mu;
  std::thread lease_thread;
  std::mutex lease_mu;
  std::condition_variable lease_cv;
  bool stopping = false;

  // GL thread: a host for a document rebuilt from the store; empty + *error when it cannot be.
  HostPtr restored_host(int w, const store::StoredDocument& sd, uint64_t epoch, std::string* error) {
    // A stored mesh was accepted under the limits of its day: today's may be lower, and the
    // document must still open. Only the pipeline's own bounds (coordinates) stay.
    LoadOptions stored_limits;
    stored_limits.max_faces = stored_limits.max_vertices = size_t(1) << 28;
    stored_limits.max_texture_pixels = uint64_t(1) << 30;
    std::variant<std::unique_ptr<Document>, std::string> r;
    try {
      r = store::restore_document(sd, *workers[size_t(w)]->renderer, stored_limits);
    } catch (const std::exception& e) {
      r = std::string("document ") + sd.record.id + ": " + e.what();
    }
    if (auto* e = std::get_if<std::string>(&r)) {
      *error = *e;
      return nullptr;
    }
    auto doc = std::move(std::get<std::unique_ptr<Document>>(r));
    auto d = std::make_shared<DocHost>(context_for(w), sd.record.id, sd.record.name, sd.record.mesh_name, sd.record.id == "sample");
    d->load_settings(sd.record.settings);
    d->set_epoch(epoch);
    auto mesh = std::make_shared<const Mesh>(doc->base_mesh());  // refinements go as records
    std::string derr;
    d->set_mesh(mesh, encode_wire_mesh(*mesh, &derr));
    d->restore(std::move(doc), sd);
    return d;
  }

  // Writes are refused while the store takes none (a full disk, PostgreSQL away).
  std::optional<ServiceError> write_refusal() const {
    if (!persistence || persistence->writable()) return std::nullopt;
    return ServiceError{ErrorCode::unavailable,
                        "the store takes no writes now (" + persistence->unwritable_reason() + "); try again shortly"};
  }
  void store_failed(const std::string& why) {
    if (persistence) persistence->write_failed(why);
  }

  // The document held here, or loaded from the store now (on first use since the start, after
  // it left memory idle, or after its copy here was dropped when the store failed; with a
  // shared store, taken over from another server). Null when there is no such document, or
  // (with *error set) when the store cannot say now (unavailable), the memory budget is spent
  // (unavailable), or the stored document cannot be rebuilt (internal, with the reason).
  HostPtr find_or_load(const std::string& id, std::optional<ServiceError>* error = nullptr) {
    if (error) error->reset();
    if (HostPtr d = find(id)) return touch(d);
    if (!persistence || id.empty() || (id == "sample" && !sample_stored())) return nullptr;
    // Loading waits on the store thread and then the GL thread: never from either of them.
    if (on_gl_thread() || persistence->on_store_thread()) return nullptr;
    std::lock_guard<std::mutex> one(load_mu);
    if (HostPtr d = find(id)) return touch(d);
    std::string why;
    bool damaged = false;
    auto got = persistence->acquire(id, &why, &damaged);
    if (!got) {
      if (!why.empty()) {
        log::error(log::Doc{id}, "store: %s", why.c_str());
        if (error)
          *error = damaged ? ServiceError{ErrorCode::internal, "the stored document cannot be read: " + why}
                           : ServiceError{ErrorCode::unavailable, "the document cannot be loaded now; try again"};
      }
      return nullptr;
    }
    return load_acquired(id, *got, error);
  }

  // The sample is stored like any document with a store of this server's own (--data DIR); with
  // a shared one each server keeps its own in memory (it is never shared).
  bool sample_stored() const { return persistence && !persistence->shared(); }

  // A document taken from the store (acquire) made a host on a worker, and held.
  HostPtr load_acquired(const std::string& id, Persistence::Acquired& got, std::optional<ServiceError>* error) {
    std::string why;
    std::promise<HostPtr> made;
    auto f = made.get_future();
    const int w = pick_worker();
    workers[size_t(w)]->queue.push(&made, [this, w, &got, &made, &why] { made.set_value(restored_host(w, got.doc, got.epoch, &why)); });
    HostPtr d = f.get();
    if (!d) {
      log::error(log::Doc{id}, "%s: %s", persistence->path().c_str(), why.c_str());
      if (error) *error = ServiceError{ErrorCode::internal, "the stored document cannot be rebuilt: " + why};
      return nullptr;
    }
    touch(d);
    {
      std::lock_guard<std::mutex> lk(docs_mu);
      docs[d->id()] = d;
    }
    // Its size is known now: idle others leave memory for it, or it does not stay.
    std::optional<ServiceError> full = memory_refusal(0, d.get());
    if (!full) full = count_refusal(0, d.get());
    if (full) {
      unload(d);
      if (error) *error = full;
      return nullptr;
    }
    return d;
  }

  static HostPtr touch(const HostPtr& d) {
    d->touch();
    return d;
  }

  // ---- memory (HubOptions::memory_bytes) ----
  std::atomic<size_t> other_bytes{0};  // send queues and uploads being received (the network's)
  size_t document_bytes() {
    size_t n = 0;
    std::lock_guard<std::mutex> lk(docs_mu);
    for (auto& [id, d] : docs) n += d->memory_bytes();
    return n;
  }
  // Documents that may leave memory now: stored ones nobody is in, with nothing queued, idle
  // for `idle_ms` (0: any), the longest idle first.
  std::vector<HostPtr> idle_documents(int64_t idle_ms) {
    std::vector<HostPtr> out;
    const int64_t now = DocHost::now_ms();
    std::lock_guard<std::mutex> lk(docs_mu);
    for (auto& [id, d] : docs)
      if (d->stored() && !d->is_sample() && d->open_for_eviction() && now - d->last_active_ms() >= idle_ms)
        out.push_back(d);
    std::sort(out.begin(), out.end(), [](const HostPtr& a, const HostPtr& b) { return a->last_active_ms() < b->last_active_ms(); });
    return out;
  }
  // Drops a document from memory (it is in the store; the next request loads it again).
  void unload(const HostPtr& d) {
    {
      std::lock_guard<std::mutex> lk(docs_mu);
      auto it = docs.find(d->id());
      if (it == docs.end() || it->second != d) return;
      docs.erase(it);
    }
    // A join that raced the unload is told "unavailable" (try_again_later) and comes back to a fresh load.
    push(d, [d] { d->move_away(true); });
  }
  // Makes room for `need` more bytes by unloading idle documents; the refusal when that is not
  // enough.
  std::optional<ServiceError> memory_refusal(size_t need, const DocHost* keep = nullptr) {
    const size_t budget = context.options->memory_bytes;
    if (budget == 0) return std::nullopt;
    size_t used = document_bytes() + other_bytes.load();
    if (used + need <= budget) return std::nullopt;
    for (const HostPtr& d : idle_documents(0)) {
      if (d.get() == keep) continue;
      used -= std::min(used, d->memory_bytes());
      unload(d);
      if (used + need <= budget) return std::nullopt;
    }
    return ServiceError{ErrorCode::unavailable, "the server's memory budget (" + std::to_string(budget >> 20) +
                                                    " MiB) is in use; try again later"};
  }
  // Room for `adding` more documents under Limits::max_documents, unloading the longest idle
  // stored ones (not `keep`) if need be; the refusal when nothing can leave.
  std::optional<ServiceError> count_refusal(size_t adding, const DocHost* keep = nullptr) {
    const size_t limit = context.options->limits.max_documents;
    auto held = [&] {
      std::lock_guard<std::mutex> lk(docs_mu);
      return docs.size();
    };
    if (held() + adding <= limit) return std::nullopt;
    for (const HostPtr& d : idle_documents(0)) {
      if (d.get() == keep) continue;
      unload(d);
      if (held() + adding <= limit) return std::nullopt;
    }
    return ServiceError{ErrorCode::unavailable, "the server holds " + std::to_string(held()) +
                                                    " documents open (its limit); try again later"};
  }

  // Every housekeeping tick: documents idle past HubOptions::idle_unload_ms leave memory, and
  // more of them (longest idle first) while the budget is exceeded.
  void housekeeping() {
    if (!persistence) return;
    for (const HostPtr& d : idle_documents(context.options->idle_unload_ms)) unload(d);
    memory_refusal(0);
  }

  // Another server took `id` over (its epoch is past `epoch`, or the document is gone): its
  // clients here are told "moved" and the document leaves this server. With `failed`, an
  // append of this copy could not be stored: its clients are told "unavailable" (try_again_later) and the
  // document is loaded again, from its last commit, when next asked for.
  void moved(const std::string& id, uint64_t epoch, bool failed = false) {
    HostPtr d;
    {
      std::lock_guard<std::mutex> lk(docs_mu);
      auto it = docs.find(id);
      if (it == docs.end() || it->second->epoch() != epoch) return;
      d = it->second;
      docs.erase(it);
    }
    push(d, [d, failed] { d->move_away(failed); });
  }

  // Every `every_ms`: housekeeping, and (shared store) compares the epochs of the documents held
  // here with the store's.
  void check_leases(int every_ms) {
    std::unique_lock<std::mutex> lk(lease_mu);
    while (!lease_cv.wait_for(lk, std::chrono::milliseconds(every_ms), [this] { return stopping; })) {
      lk.unlock();
      housekeeping();
      lk.lock();
      if (!persistence->shared()) continue;
      std::vector<std::pair<std::string, uint64_t>> mine;
      {
        std::lock_guard<std::mutex> dl(docs_mu);
        for (auto& [id, d] : docs)
          if (d->stored()) mine.emplace_back(id, d->epoch());
      }
      if (mine.empty()) continue;
      persistence->later([this, mine = std::move(mine)](store::Store& st) {
        std::vector<std::string> ids;
        for (auto& m : mine) ids.push_back(m.first);
        std::string why;
        auto now = st.epochs(ids, &why);
        if (!now) return log::warn("lease check: %s", why.c_str());
        std::unordered_map<std::string, uint64_t> have(now->begin(), now->end());
        for (auto& [id, epoch] : mine) {
          auto it = have.find(id);
          if (it == have.end() || it->second != epoch) moved(id, epoch);
        }
      });
    }
  }

  HostPtr find(const std::string& id) {
    std::lock_guard<std::mutex> lk(docs_mu);
    auto it = docs.find(id);
    return it == docs.end() ? nullptr : it->second;
  }
  // Registers a host under its id (a fresh random one should it be taken: 2^-128, never).
  void add(const HostPtr& d) {
    std::lock_guard<std::mutex> lk(docs_mu);
    while (docs.count(d->id())) d->set_id(random_id());
    docs[d->id()] = d;
  }
};

// ---- Channel ---------------------------------------------------------------------------------

Channel::Channel(std::shared_ptr<DocHost> doc, Hub* hub, uint32_t client, uint32_t user)
    : doc_(std::move(doc)), hub_(hub), client_(client), user_(user) {}

Channel::~Channel() { leave(); }

const std::string& Channel::doc_id() const { return doc_->id(); }

void Channel::refuse(const RequestId& id, Error e) {
  doc_->outbox().send_now(client_, protocol::text_frame(protocol::encode(protocol::ErrorMessage{id, std::move(e)})));
}

void Channel::op(RequestId id, Operation op) {
  // A gesture id is the sender's: the key is unique in the document (client << 32 | id).
  if (auto* s = std::get_if<StrokeOp>(&op); s && s->gesture) s->gesture = (uint64_t(client_) << 32) | (s->gesture & 0xffffffffu);
  if (auto why = over_cost(op, hub_->options_.limits)) {
    return refuse(id, {"over_limit", *why});
  }
  doc_->touch();
  if (!doc_->try_queue_op()) {
    return refuse(id, {"busy", "the document's operation queue is full; try again"});
  }
  hub_->impl_->push(doc_, [d = doc_, c = client_, u = user_, id = std::move(id), op = std::move(op),
                        t = std::chrono::steady_clock::now()]() mutable { d->op(c, u, std::move(id), std::move(op), t); });
}

void Channel::pick(RequestId id, protocol::PickQuery q) {
  if (auto why = over_cost(q.camera, hub_->options_.limits)) return refuse(id, {"over_limit", *why});
  hub_->impl_->push(doc_, [d = doc_, c = client_, id = std::move(id), q] { d->pick(c, id, q); });
}

void Channel::hash(RequestId id) {
  hub_->impl_->push(doc_, [d = doc_, c = client_, id = std::move(id)] { d->hash(c, id); });
}

void Channel::rename(RequestId id, std::string name) {
  if (doc_->is_sample()) return refuse(id, {"forbidden", "the sample cannot be renamed"});
  hub_->impl_->push(doc_, [d = doc_, c = client_, id = std::move(id), name = std::move(name)]() mutable {
    d->rename(c, std::move(id), std::move(name), nullptr);
  });
}

void Channel::set_settings(RequestId id, protocol::SettingsMessage change) {
  hub_->impl_->push(doc_, [d = doc_, c = client_, id = std::move(id), change = std::move(change)]() mutable {
    d->change_settings(c, std::move(id), std::move(change), nullptr);
  });
}

void Channel::presence(const protocol::PresenceState& state) { doc_->outbox().presence(client_, state); }

void Channel::leave() {
  if (left_) return;
  left_ = true;
  doc_->outbox().remove_client(client_);
  doc_->touch();  // idle from now
  // The sender's disconnect (or reload) ends its gesture (at the document's next task on the GL
  // thread; a channel may outlive the hub's queues at shutdown, so nothing is queued here).
  doc_->note_client_left(client_);
}

// ---- Hub -------------------------------------------------------------------------------------

Hub::Hub(HubOptions options) : options_(std::move(options)), impl_(std::make_unique<Impl>()) {}

std::unique_ptr<Hub> Hub::create(HubOptions options, RendererFactory make_renderer, std::string* error) {
  if (!make_renderer) {
    if (error) *error = "no renderer factory";
    return nullptr;
  }
  std::unique_ptr<Hub> hub(new Hub(std::move(options)));
  Impl* impl = hub->impl_.get();
  // The GL workers, each making its renderer (EGL context) on its own thread.
  std::shared_future<void> gate = impl->release_gate.get_future().share();
  const int n_gl = std::max(1, hub->options_.gl_threads);
  std::vector<std::future<std::string>> started;
  for (int i = 0; i < n_gl; ++i) {
    auto w = std::make_unique<GlWorker>();
    GlWorker* wp = w.get();
    auto ready = std::make_shared<std::promise<std::string>>();
    started.push_back(ready->get_future());
    wp->thread = std::thread([wp, ready, make_renderer, gate] {
      std::string why;
      wp->renderer = make_renderer(&why);
      if (wp->renderer) wp->name = wp->renderer->name();
      const bool ok = wp->renderer != nullptr;
      ready->set_value(ok ? std::string() : (why.empty() ? std::string("EGL failed") : why));
      if (ok) wp->queue.run();
      wp->finished.set_value();
      // Contexts share the EGL display: none is torn down while another worker still draws.
      gate.wait();
      static std::mutex one_at_a_time;
      std::lock_guard<std::mutex> lk(one_at_a_time);
      wp->renderer.reset();
    });
    impl->workers.push_back(std::move(w));
  }
  std::string gl_error;
  for (auto& f : started)
    if (std::string why = f.get(); !why.empty() && gl_error.empty()) gl_error = why;
  if (!gl_error.empty()) {
    if (error) *error = "no OpenGL through EGL: " + gl_error;
    return nullptr;  // ~Hub stops the workers
  }
  for (int i = 0; i < std::max(1, hub->options_.workers); ++i)
    impl->encoder_threads.emplace_back([impl] { impl->encoders.run(); });
  impl->bulk = std::make_unique<BulkJobs>();
  impl->context = HostContext{&hub->options_, &impl->encoders, nullptr, {}, 0};

  // Reload the store: every document, rebuilt on the GL thread by replaying its deltas.
  if (!hub->options_.data_dir.empty()) {
    std::string why;
    store::StoreOptions so;
    so.synchronous_full = hub->options_.store_synchronous_full;
    so.blobs = hub->options_.blobs;
    so.owner = hub->options_.server_name;
    // Start-up reads no more than it must: the whole file is checked only when every document
    // is rebuilt now too (--check-at-start).
    so.check_whole_file = hub->options_.restore_at_start;
    impl->persistence = Persistence::open(hub->options_.data_dir, so, &why);
    // PostgreSQL not up yet (started together with this server, or restarting): wait for it,
    // saying so once, rather than exit.
    const bool postgres = hub->options_.data_dir.rfind("postgres", 0) == 0;
    for (bool said = false; !impl->persistence && postgres && why.find("cannot connect") != std::string::npos;) {
      if (!said) log::warn("waiting for PostgreSQL (%s)", why.c_str());
      said = true;
      std::this_thread::sleep_for(std::chrono::seconds(1));
      why.clear();
      impl->persistence = Persistence::open(hub->options_.data_dir, so, &why);
      if (impl->persistence) log::info("PostgreSQL is up");
    }
    if (!impl->persistence) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;  // ~Hub stops the threads
    }
    impl->context.persistence = impl->persistence.get();
    impl->persistence->on_failed([impl](const std::string& id, uint64_t epoch) { impl->moved(id, epoch, true); });
    // Nothing is loaded now: a document is loaded (with a shared store, taken over) when it is
    // first asked for, so start-up costs the same with 10 000 stored documents as with one.
    if (impl->persistence->shared())
      impl->persistence->on_fenced([impl](const std::string& id, uint64_t epoch) { impl->moved(id, epoch); });
    const int every = impl->persistence->shared() ? std::max(50, hub->options_.lease_check_ms) : 500;
    impl->lease_thread = std::thread([impl, every] { impl->check_leases(every); });
    if (impl->persistence->shared() || !hub->options_.restore_at_start) return hub;
    // --check-at-start: every document rebuilt now, so that a damaged one stops the start.
    auto all = impl->persistence->load_all(&why);
    if (!all) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;
    }
    // Restored on every worker at once, each document on the worker it will live on.
    const size_t nw = impl->workers.size();
    std::vector<std::vector<store::StoredDocument>> share(nw);
    for (size_t i = 0; i < all->size(); ++i) share[i % nw].push_back(std::move((*all)[i]));
    std::vector<std::promise<std::string>> done(nw);
    for (size_t w = 0; w < nw; ++w)
      impl->workers[w]->queue.push(nullptr, [impl, w, docs = std::move(share[w]), &done]() mutable {
        for (store::StoredDocument& sd : docs) {
          if (sd.record.id == "sample") continue;  // opened with --sample, when it is still that mesh
          std::string e;
          HostPtr d = impl->restored_host(int(w), sd, 1, &e);
          // Never a silently missing document: the server does not start.
          if (!d) return done[w].set_value(impl->persistence->path() + ": " + e);
          std::lock_guard<std::mutex> lk(impl->docs_mu);
          impl->docs[d->id()] = d;
        }
        done[w].set_value({});
      });
    std::string bad;
    for (auto& p : done)
      if (std::string b = p.get_future().get(); !b.empty() && bad.empty()) bad = b;
    if (!bad.empty()) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + bad;
      return nullptr;  // ~Hub destroys the documents restored so far on their workers
    }
  }
  return hub;
}

Hub::~Hub() {
  Impl* impl = impl_.get();
  if (impl->lease_thread.joinable()) {
    {
      std::lock_guard<std::mutex> lk(impl->lease_mu);
      impl->stopping = true;
    }
    impl->lease_cv.notify_all();
    impl->lease_thread.join();
  }
  std::vector<HostPtr> docs;
  {
    std::lock_guard<std::mutex> lk(impl->docs_mu);
    for (auto& [id, d] : impl->docs) docs.push_back(d);
    impl->docs.clear();
  }
  for (auto& d : docs)
    d->outbox().close_all(protocol::close_value(protocol::CloseCode::going_away),
                          protocol::close_reason(protocol::CloseCode::going_away));
  for (auto& d : docs) impl->push(d, [d] { d->close(); });
  for (auto& w : impl->workers) w->queue.stop();
  for (auto& w : impl->workers)
    if (w->thread.joinable()) w->finished.get_future().wait();
  impl->release_gate.set_value();
  for (auto& w : impl->workers)
    if (w->thread.joinable()) w->thread.join();
  impl->persistence.reset();  // after the GL thread (it queues the appends): finishes them
  impl->encoders.stop();
  for (auto& t : impl->encoder_threads) t.join();
  impl->bulk.reset();
  for (auto& d : docs) d->outbox().clear();  // breaks the peer <-> document cycle
}

std::string Hub::gl_renderer() const {
  const auto& w = impl_->workers;
  if (w.empty()) return {};
  return w.size() == 1 ? w[0]->name : w[0]->name + " x" + std::to_string(w.size());
}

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

void Hub::create_document(std::string bytes, std::string filename, std::string name, std::string id, CreateDone done,
                          bool uv_seams) {
  Impl* impl = impl_.get();
  if (auto busy = impl->write_refusal()) return done(*busy);
  if (auto full = impl->count_refusal(1)) return done(*full);
  // What the new document will hold, roughly: its bytes again as faces and patches.
  if (auto full = impl->memory_refusal(bytes.size() * 4)) return done(*full);
  if (!impl->bulk->reserve())
    return done(ServiceError{ErrorCode::unavailable, "too many uploads and exports in progress; try again shortly"});
  // Parsing, validation, Draco and the unwrap (the Document without its GL part) run on the
  // bulk thread; the document's GL worker only hands its textures to GL.
  impl->bulk->run([this, impl, bytes = std::move(bytes), filename = std::move(filename), name = std::move(name),
                   id = std::move(id), done = std::move(done), uv_seams]() mutable {
    auto parsed = parse_upload(bytes, filename, options_.limits.load_options());
    if (auto* e = std::get_if<ServiceError>(&parsed)) return done(*e);
    ParsedUpload& up = std::get<ParsedUpload>(parsed);
    size_t texels = up.mesh.texture ? up.mesh.texture->pixels.size() : 0;
    for (const Image& t : up.mesh.extra_textures) texels += t.pixels.size();
    if (auto full = impl->memory_refusal(up.mesh.faces.size() * DocHost::kBytesPerFace + texels * 8)) return done(*full);
    const bool is_sample = id == "sample";
    const int w = impl->pick_worker();
    auto d = std::make_shared<DocHost>(impl->context_for(w), id.empty() ? random_id() : id,
                                       name.empty() ? filename : name, filename, is_sample);
    {
      // The host keeps the geometry for exports off the GL thread; the pixels go to the
      // document's patches (exports read those), so the copy holds none: a texture at the
      // pixel limit is 256 MiB that was kept twice.
      std::optional<Image> texture;
      std::vector<Image> extra;
      texture.swap(up.mesh.texture);
      extra.swap(up.mesh.extra_textures);
      d->set_mesh(std::make_shared<const Mesh>(up.mesh), up.wire);
      texture.swap(up.mesh.texture);
      extra.swap(up.mesh.extra_textures);
    }
    // The up axis the preset views keep: guessed from how the model rests (glTF: Y, by its
    // specification); anyone may change it (settings, §9.4).
    d->load_settings(protocol::encode(protocol::DocumentSettings{std::string(1, guess_up_axis(up.mesh)), 0}));
    const bool persist = impl->persistence && (id.empty() || (is_sample && impl->sample_stored()));
    // The upload's answer names what the file holds that painting does not show (Mesh::import_notes).
    done = [notes = up.mesh.import_notes, done = std::move(done)](std::variant<DocInfo, ServiceError> r) {
      if (auto* i = std::get_if<DocInfo>(&r)) i->notes = notes;
      done(std::move(r));
    };
    DocumentOptions dopt = options_.document;
    dopt.topology.uv_seam_boundaries = uv_seams;
    // Carried to the worker in a shared holder (a task must be copyable); the host owns it there.
    auto doc = std::make_shared<std::unique_ptr<Document>>();
    try {
      *doc = std::make_unique<Document>(std::move(up.mesh), dopt, *impl->workers[size_t(w)]->renderer, Document::NoGl{});
    } catch (const std::exception& e) {
      return done(ServiceError{ErrorCode::bad_mesh, filename + ": " + e.what()});
    }
    impl->push(d, [this, impl, d, doc, dopt, bytes = persist ? std::move(bytes) : std::string(), filename, persist,
                   done = std::move(done)]() mutable {
      (*doc)->prepare_renderer();
      impl->add(d);
      d->attach(std::move(*doc), persist);
      if (!persist) return done(*info(d->id()));
      store::DocumentRecord rec;
      rec.id = d->id();
      rec.name = d->name();
      rec.mesh_name = filename;
      rec.mesh_format = extension_of(filename).substr(std::min<size_t>(1, extension_of(filename).size()));
      rec.mesh_bytes = std::move(bytes);
      rec.options = dopt;
      rec.settings = protocol::encode(d->settings());
      rec.created_unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                                std::chrono::system_clock::now().time_since_epoch()).count();
      // The upload is answered (201, the id) only once the document and its mesh bytes are
      // committed; nobody can paint on it before (its id is not out yet), and the appends that
      // follow are queued behind it on the same store thread.
      impl->persistence->later([this, impl, d, rec = std::move(rec), done = std::move(done)](store::Store& st) mutable {
        std::string why;
        if (!st.create_document(rec, &why)) {
          log::error(log::Doc{d->id()}, "store: %s", why.c_str());
          impl->store_failed(why);
          {
            std::lock_guard<std::mutex> lk(impl->docs_mu);
            impl->docs.erase(d->id());
          }
          impl->push(d, [d] { d->close(); });
          return done(ServiceError{ErrorCode::unavailable, "the document could not be stored: " + why});
        }
        done(*info(d->id()));
      });
    });
  });
}

std::variant<DocInfo, ServiceError> Hub::create_document_from_file(const std::string& path, std::string id,
                                                                   std::string name) {
  std::string bytes, why;
  if (!read_file(path, bytes, &why)) return ServiceError{ErrorCode::not_found, why};
  // The sample painted before a restart comes back with its paint, when it is still this mesh;
  // another mesh given as the sample starts afresh (the old one's paint goes with it).
  if (id == "sample" && impl_->sample_stored()) {
    bool damaged = false;
    auto got = impl_->persistence->acquire(id, &why, &damaged);
    if (got && got->doc.record.mesh_bytes == bytes) {
      std::optional<ServiceError> err;
      if (impl_->load_acquired(id, *got, &err)) return *info(id);
      // Its rows do not make a document: a fresh sample rather than no server. Anything else
      // (no memory for it now) keeps the stored one and says so.
      if (err && err->code != ErrorCode::internal) return *err;
      damaged = true;
    }
    if (got || damaged) {
      log::warn(log::Doc{id}, "the stored sample is %s: it starts afresh", damaged ? "damaged" : "another mesh");
      std::promise<bool> gone;
      impl_->persistence->later([&gone](store::Store& st) { gone.set_value(st.remove_document("sample")); });
      if (!gone.get_future().get()) return ServiceError{ErrorCode::unavailable, "the stored sample could not be replaced"};
    }
  }
  std::promise<std::variant<DocInfo, ServiceError>> p;
  auto f = p.get_future();
  const std::string filename = fs::path(path).filename().string();
  create_document(std::move(bytes), filename, name.empty() ? fs::path(path).stem().string() : name, std::move(id),
                  [&p](std::variant<DocInfo, ServiceError> r) { p.set_value(std::move(r)); });
  return f.get();
}

std::optional<DocInfo> Hub::info(const std::string& id, std::optional<ServiceError>* error) {
  HostPtr d = impl_->find_or_load(id, error);
  if (!d) return std::nullopt;
  DocInfo i;
  i.id = d->id();
  i.name = d->name();
  i.faces = d->faces();
  i.vertices = d->vertices();
  i.seq = d->seq();
  i.patches = d->live_patches();
  i.clients = d->outbox().client_count();
  return i;
}

void Hub::rename(const std::string& id, std::string name, RenameDone done) {
  std::optional<ServiceError> err;
  HostPtr d = impl_->find_or_load(id, &err);
  if (!d) return done(err ? *err : ServiceError{ErrorCode::not_found, "no such document"});
  if (d->is_sample()) return done(ServiceError{ErrorCode::forbidden, "the sample cannot be renamed"});
  if (auto refused = impl_->write_refusal()) return done(*refused);
  impl_->push(d, [this, d, name = std::move(name), done = std::move(done)]() mutable {
    d->rename(0, {}, std::move(name), [this, d, done = std::move(done)](std::optional<ServiceError> e) {
      if (e) return done(*e);
      auto i = info(d->id());
      if (!i) return done(ServiceError{ErrorCode::not_found, "no such document"});
      done(*i);
    });
  });
}

void Hub::remove(const std::string& id, RemoveDone done) {
  std::optional<ServiceError> err;
  HostPtr d = impl_->find_or_load(id, &err);  // a stored document not in memory is loaded to be removed
  if (!d) return done(err ? *err : ServiceError{ErrorCode::not_found, "no such document"});
  if (d->is_sample()) return done(ServiceError{ErrorCode::forbidden, "the sample cannot be deleted"});
  if (auto refused = impl_->write_refusal()) return done(*refused);
  Impl* impl = impl_.get();
  impl->push(d, [impl, d, done = std::move(done)]() mutable {
    if (!d->open()) return done(ServiceError{ErrorCode::not_found, "no such document"});
    d->remove([impl, d, done = std::move(done)](std::optional<ServiceError> e) {
      if (e) return done(e);
      {
        std::lock_guard<std::mutex> lk(impl->docs_mu);
        auto it = impl->docs.find(d->id());
        if (it != impl->docs.end() && it->second == d) impl->docs.erase(it);
      }
      impl->push(d, [d] { d->finish_remove(); });
      done(std::nullopt);
    });
  });
}

std::optional<ServiceError> Hub::remove(const std::string& id) {
  std::promise<std::optional<ServiceError>> p;
  auto f = p.get_future();
  remove(id, [&p](std::optional<ServiceError> e) { p.set_value(std::move(e)); });
  return f.get();
}

void Hub::charge_memory(size_t bytes) { impl_->other_bytes.fetch_add(bytes); }
void Hub::release_memory(size_t bytes) { impl_->other_bytes.fetch_sub(bytes); }

bool Hub::export_available() { return service::export_available(); }

void Hub::export_document(const std::string& id, const std::string& format, ExportDone done, ExportRequest req) {
  if (!export_available()) return done(ServiceError{ErrorCode::not_implemented, "this build has no exporter"});
  std::optional<ServiceError> err;
  HostPtr d = impl_->find_or_load(id, &err);
  if (!d) return done(err ? *err : ServiceError{ErrorCode::not_found, "no such document"});
  Impl* impl = impl_.get();
  if (!impl->bulk->reserve())
    return done(ServiceError{ErrorCode::unavailable, "too many uploads and exports in progress; try again shortly"});
  // Copy the state on the GL thread, pack and encode on the bulk thread so painting goes on.
  impl->push(d, [impl, d, format, req, done = std::move(done)]() mutable {
    auto shared_done = std::make_shared<ExportDone>(std::move(done));
    auto job = d->export_copy([format, req, shared_done](const ExportInput& in) { (*shared_done)(export_package(in, format, req)); });
    if (!job) {
      impl->bulk->release();
      return (*shared_done)(ServiceError{ErrorCode::not_found, "no such document"});
    }
    impl->bulk->run(std::move(job));
  });
}

std::shared_ptr<Channel> Hub::join(const std::string& id, const std::string& user_token, PeerPtr peer,
                                   std::optional<ServiceError>* error) {
  HostPtr d = impl_->find_or_load(id, error);
  if (!d) return nullptr;
  const uint32_t user = d->user_for(user_token);
  const uint32_t client = d->outbox().add_client(std::move(peer), user);
  impl_->push(d, [d, client, user] { d->join(client, user); });
  return std::shared_ptr<Channel>(new Channel(d, this, client, user));
}

size_t Hub::documents_in_memory() {
  std::lock_guard<std::mutex> lk(impl_->docs_mu);
  return impl_->docs.size();
}

void Hub::drain() {
  for (auto& w : impl_->workers) w->queue.wait_idle();
  std::vector<HostPtr> docs;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    for (auto& [id, d] : impl_->docs) docs.push_back(d);
  }
  for (auto& d : docs) d->outbox().wait_idle();
}

}  // namespace chameleon::service
