#include "hub.h"

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <future>
#include <mutex>
#include <random>
#include <thread>
#include <unordered_map>

#include "bulk.h"
#include "host.h"
#include "mesh_io.h"
#include "png_codec.h"
#include "persistence.h"
#include "session.h"
#include "store.h"
#include "task_queue.h"
#include "draco_codec.h"
#include "wire.h"

namespace chameleon::service {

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
std::string dump(const json& j) { return j.dump(-1, ' ', false, json::error_handler_t::replace); }

std::string extension_of(const std::string& name) {
  const auto dot = name.rfind('.');
  if (dot == std::string::npos) return {};
  std::string e = name.substr(dot);
  for (char& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
  return e;
}
}  // namespace

using HostPtr = std::shared_ptr<DocHost>;

struct Hub::Impl {
  TaskQueue gl;
  std::thread gl_thread;
  TaskQueue encoders;  // PNG encoding of deltas and snapshots: the painting path
  std::vector<std::thread> encoder_threads;
  std::unique_ptr<BulkJobs> bulk;
  std::unique_ptr<Persistence> persistence;  // --data
  std::unique_ptr<Renderer> renderer;        // GL thread only
  std::string gl_name;
  HostContext context;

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
  HostPtr restored_host(const store::StoredDocument& sd, uint64_t epoch, std::string* error) {
    auto r = store::restore_document(sd, *renderer);
    if (auto* e = std::get_if<std::string>(&r)) {
      *error = *e;
      return nullptr;
    }
    auto doc = std::move(std::get<std::unique_ptr<Document>>(r));
    auto d = std::make_shared<DocHost>(context, sd.record.id, sd.record.name, sd.record.mesh_name, false);
    d->load_settings(sd.record.settings);
    d->set_epoch(epoch);
    auto mesh = std::make_shared<const Mesh>(doc->base_mesh());  // refinements go as records
    std::string derr;
    d->set_mesh(mesh, std::make_shared<const std::string>(encode_draco(*mesh, 16, &derr)));
    d->restore(std::move(doc), sd);
    return d;
  }

  // The document held here, or (shared store) taken over and loaded from the store now. Null
  // when there is no such document, or (with *failed set) when the store could not say.
  HostPtr find_or_load(const std::string& id, bool* failed = nullptr) {
    if (failed) *failed = false;
    if (HostPtr d = find(id)) return d;
    if (!persistence || !persistence->shared() || id.empty() || id == "sample") return nullptr;
    // Loading waits on the store thread and then the GL thread: never from either of them.
    if (std::this_thread::get_id() == gl_thread.get_id() || persistence->on_store_thread()) return nullptr;
    std::lock_guard<std::mutex> one(load_mu);
    if (HostPtr d = find(id)) return d;
    std::string why;
    auto got = persistence->acquire(id, &why);
    if (!got) {
      if (!why.empty()) {
        std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
        if (failed) *failed = true;
      }
      return nullptr;
    }
    std::promise<HostPtr> made;
    auto f = made.get_future();
    gl.push([this, &got, &made, &why] { made.set_value(restored_host(got->doc, got->epoch, &why)); });
    HostPtr d = f.get();
    if (!d) {
      std::fprintf(stderr, "chameleon serve: %s: %s\n", persistence->path().c_str(), why.c_str());
      if (failed) *failed = true;
      return nullptr;
    }
    std::lock_guard<std::mutex> lk(docs_mu);
    docs[d->id()] = d;
    return d;
  }

  // Another server took `id` over (its epoch is past `epoch`, or the document is gone): its
  // clients here are told "moved" and the document leaves this server.
  void moved(const std::string& id, uint64_t epoch) {
    HostPtr d;
    {
      std::lock_guard<std::mutex> lk(docs_mu);
      auto it = docs.find(id);
      if (it == docs.end() || it->second->epoch() != epoch) return;
      d = it->second;
      docs.erase(it);
    }
    gl.push([d] { d->move_away(); });
  }

  // Every lease_check_ms: compares the epochs of the documents held here with the store's.
  void check_leases(int every_ms) {
    std::unique_lock<std::mutex> lk(lease_mu);
    while (!lease_cv.wait_for(lk, std::chrono::milliseconds(every_ms), [this] { return stopping; })) {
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
        if (!now) return (void)std::fprintf(stderr, "chameleon serve: lease check: %s\n", why.c_str());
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

void Channel::op(nlohmann::json id, Operation op) {
  // A gesture id is the sender's: the key is unique in the document (client << 32 | id).
  if (auto* s = std::get_if<StrokeOp>(&op); s && s->gesture) s->gesture = (uint64_t(client_) << 32) | (s->gesture & 0xffffffffu);
  if (!doc_->try_queue_op()) {
    doc_->outbox().send_now(client_, protocol::text_frame(dump(protocol::error_json(
                                         id, "busy", "the document's operation queue is full; try again"))));
    return;
  }
  hub_->impl_->gl.push([d = doc_, c = client_, u = user_, id = std::move(id), op = std::move(op),
                        t = std::chrono::steady_clock::now()]() mutable { d->op(c, u, std::move(id), std::move(op), t); });
}

void Channel::pick(nlohmann::json id, protocol::PickQuery q) {
  hub_->impl_->gl.push([d = doc_, c = client_, id = std::move(id), q] { d->pick(c, id, q); });
}

void Channel::hash(nlohmann::json id) {
  hub_->impl_->gl.push([d = doc_, c = client_, id = std::move(id)] { d->hash(c, id); });
}

void Channel::rename(nlohmann::json id, std::string name) {
  doc_->set_name(name);
  hub_->impl_->gl.push([d = doc_, c = client_, id = std::move(id), name = std::move(name)] { d->renamed(c, id, name); });
}

void Channel::set_up(nlohmann::json id, std::string up) {
  doc_->set_up(up);
  hub_->impl_->gl.push([d = doc_, c = client_, id = std::move(id)] { d->settings_changed(c, id); });
}

void Channel::presence(nlohmann::json state) { doc_->outbox().presence(client_, state); }

void Channel::leave() {
  if (left_) return;
  left_ = true;
  doc_->outbox().remove_client(client_);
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
  std::promise<std::string> started;
  auto fut = started.get_future();
  impl->gl_thread = std::thread([impl, &started, make_renderer] {
    std::string why;
    impl->renderer = make_renderer(&why);
    if (impl->renderer) impl->gl_name = impl->renderer->name();
    const bool ok = impl->renderer != nullptr;
    started.set_value(ok ? std::string() : (why.empty() ? std::string("EGL failed") : why));
    if (ok) impl->gl.run();
  });
  if (std::string why = fut.get(); !why.empty()) {
    impl->gl_thread.join();
    if (error) *error = "no OpenGL through EGL: " + why;
    return nullptr;
  }
  for (int i = 0; i < std::max(1, hub->options_.workers); ++i)
    impl->encoder_threads.emplace_back([impl] { impl->encoders.run(); });
  impl->bulk = std::make_unique<BulkJobs>();
  impl->context = HostContext{&hub->options_, &impl->encoders, nullptr, impl->gl_thread.get_id()};

  // Reload the store: every document, rebuilt on the GL thread by replaying its deltas.
  if (!hub->options_.data_dir.empty()) {
    std::string why;
    store::StoreOptions so;
    so.synchronous_full = hub->options_.store_synchronous_full;
    so.blobs = hub->options_.blobs;
    so.owner = hub->options_.server_name;
    impl->persistence = Persistence::open(hub->options_.data_dir, so, &why);
    if (!impl->persistence) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;  // ~Hub stops the threads
    }
    impl->context.persistence = impl->persistence.get();
    if (impl->persistence->shared()) {
      // Nothing is loaded now: a document is taken over when it is first asked for.
      impl->persistence->on_fenced([impl](const std::string& id, uint64_t epoch) { impl->moved(id, epoch); });
      const int every = std::max(50, hub->options_.lease_check_ms);
      impl->lease_thread = std::thread([impl, every] { impl->check_leases(every); });
      return hub;
    }
    auto all = impl->persistence->load_all(&why);
    if (!all) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + why;
      return nullptr;
    }
    std::promise<std::string> done;
    auto restored = done.get_future();
    impl->gl.push([impl, all = std::move(*all), &done]() mutable {
      for (store::StoredDocument& sd : all) {
        std::string e;
        HostPtr d = impl->restored_host(sd, 1, &e);
        // Never a silently missing document: the server does not start.
        if (!d) return done.set_value(impl->persistence->path() + ": " + e);
        std::lock_guard<std::mutex> lk(impl->docs_mu);
        impl->docs[d->id()] = d;
      }
      done.set_value({});
    });
    if (std::string bad = restored.get(); !bad.empty()) {
      if (error) *error = "--data " + hub->options_.data_dir + ": " + bad;
      return nullptr;  // ~Hub destroys the documents restored so far on the GL thread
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
  for (auto& d : docs) d->outbox().close_all(1001, "server shutting down");
  if (impl->gl_thread.joinable()) {
    impl->gl.push([impl, docs] {
      for (auto& d : docs) d->close();
      impl->renderer.reset();
    });
    impl->gl.stop();
    impl->gl_thread.join();
  }
  impl->persistence.reset();  // after the GL thread (it queues the appends): finishes them
  impl->encoders.stop();
  for (auto& t : impl->encoder_threads) t.join();
  impl->bulk.reset();
  for (auto& d : docs) d->outbox().clear();  // breaks the peer <-> document cycle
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

void Hub::create_document(std::string bytes, std::string filename, std::string name, std::string id, CreateDone done,
                          bool uv_seams) {
  Impl* impl = impl_.get();
  if (!impl->bulk->reserve())
    return done(ServiceError{ErrorCode::unavailable, "too many uploads and exports in progress; try again shortly"});
  impl->bulk->run([this, impl, bytes = std::move(bytes), filename = std::move(filename), name = std::move(name),
                   id = std::move(id), done = std::move(done), uv_seams]() mutable {
    auto parsed = parse_upload(bytes, filename);
    if (auto* e = std::get_if<ServiceError>(&parsed)) return done(*e);
    ParsedUpload& up = std::get<ParsedUpload>(parsed);
    const bool is_sample = id == "sample";
    auto d = std::make_shared<DocHost>(impl->context, id.empty() ? random_id() : id, name.empty() ? filename : name,
                                       filename, is_sample);
    d->set_mesh(std::make_shared<const Mesh>(up.mesh), up.draco);
    const bool persist = impl->persistence && !is_sample && id.empty();
    impl->gl.push([this, impl, d, mesh = std::move(up.mesh), bytes = persist ? std::move(bytes) : std::string(),
                   filename, persist, done = std::move(done), uv_seams]() mutable {
      std::unique_ptr<Document> doc;
      DocumentOptions dopt = options_.document;
      dopt.topology.uv_seam_boundaries = uv_seams;
      try {
        doc = std::make_unique<Document>(std::move(mesh), dopt, *impl->renderer);
      } catch (const std::exception& e) {
        return done(ServiceError{ErrorCode::bad_mesh, filename + ": " + e.what()});
      }
      impl->add(d);
      d->attach(std::move(doc), persist);
      if (!persist) return done(*info(d->id()));
      store::DocumentRecord rec;
      rec.id = d->id();
      rec.name = d->name();
      rec.mesh_name = filename;
      rec.mesh_format = extension_of(filename).substr(std::min<size_t>(1, extension_of(filename).size()));
      rec.mesh_bytes = std::move(bytes);
      rec.options = dopt;
      rec.created_unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                                std::chrono::system_clock::now().time_since_epoch()).count();
      // The upload is answered (201, the id) only once the document and its mesh bytes are
      // committed; nobody can paint on it before (its id is not out yet), and the appends that
      // follow are queued behind it on the same store thread.
      impl->persistence->later([this, impl, d, rec = std::move(rec), done = std::move(done)](store::Store& st) mutable {
        std::string why;
        if (!st.create_document(rec, &why)) {
          std::fprintf(stderr, "chameleon serve: store: %s\n", why.c_str());
          {
            std::lock_guard<std::mutex> lk(impl->docs_mu);
            impl->docs.erase(d->id());
          }
          impl->gl.push([d] { d->close(); });
          return done(ServiceError{ErrorCode::unavailable, "the document could not be stored"});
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
  std::promise<std::variant<DocInfo, ServiceError>> p;
  auto f = p.get_future();
  const std::string filename = fs::path(path).filename().string();
  create_document(std::move(bytes), filename, name.empty() ? fs::path(path).stem().string() : name, std::move(id),
                  [&p](std::variant<DocInfo, ServiceError> r) { p.set_value(std::move(r)); });
  return f.get();
}

std::optional<DocInfo> Hub::info(const std::string& id) {
  HostPtr d = impl_->find_or_load(id);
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

std::optional<DocInfo> Hub::rename(const std::string& id, std::string name) {
  HostPtr d = impl_->find_or_load(id);
  if (!d) return std::nullopt;
  d->set_name(name);
  impl_->gl.push([d, name] { d->renamed(0, nullptr, name); });
  return info(id);
}

std::optional<ServiceError> Hub::remove(const std::string& id) {
  impl_->find_or_load(id);  // a shared store's document is taken over to be removed
  HostPtr d;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    auto it = impl_->docs.find(id);
    if (it == impl_->docs.end()) return ServiceError{ErrorCode::not_found, "no such document"};
    if (it->second->is_sample()) return ServiceError{ErrorCode::forbidden, "the sample cannot be deleted"};
    d = it->second;
    impl_->docs.erase(it);
  }
  d->deleted = true;
  impl_->gl.push([d] { d->remove(); });
  return std::nullopt;
}

bool Hub::export_available() { return service::export_available(); }

void Hub::export_document(const std::string& id, const std::string& format, ExportDone done, int max_size) {
  if (!export_available()) return done(ServiceError{ErrorCode::not_implemented, "this build has no exporter"});
  HostPtr d = impl_->find_or_load(id);
  if (!d) return done(ServiceError{ErrorCode::not_found, "no such document"});
  Impl* impl = impl_.get();
  if (!impl->bulk->reserve())
    return done(ServiceError{ErrorCode::unavailable, "too many uploads and exports in progress; try again shortly"});
  // Copy the state on the GL thread, pack and encode on the bulk thread so painting goes on.
  impl->gl.push([impl, d, format, max_size, done = std::move(done)]() mutable {
    auto shared_done = std::make_shared<ExportDone>(std::move(done));
    auto job = d->export_copy([format, max_size, shared_done](const ExportInput& in) { (*shared_done)(export_package(in, format, max_size)); });
    if (!job) {
      impl->bulk->release();
      return (*shared_done)(ServiceError{ErrorCode::not_found, "no such document"});
    }
    impl->bulk->run(std::move(job));
  });
}

std::shared_ptr<Channel> Hub::join(const std::string& id, const std::string& user_token, PeerPtr peer,
                                   bool* unavailable) {
  HostPtr d = impl_->find_or_load(id, unavailable);
  if (!d) return nullptr;
  const uint32_t user = d->user_for(user_token);
  const uint32_t client = d->outbox().add_client(std::move(peer), user);
  impl_->gl.push([d, client, user] { d->join(client, user); });
  return std::shared_ptr<Channel>(new Channel(d, this, client, user));
}

void Hub::drain() {
  std::promise<void> p;
  auto f = p.get_future();
  impl_->gl.push([&p] { p.set_value(); });
  f.wait();
  std::vector<HostPtr> docs;
  {
    std::lock_guard<std::mutex> lk(impl_->docs_mu);
    for (auto& [id, d] : impl_->docs) docs.push_back(d);
  }
  for (auto& d : docs) d->outbox().wait_idle();
}

}  // namespace chameleon::service
