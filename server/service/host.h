// One document in the service: its identity and counters (any thread), its clients and outbox,
// and the tasks the GL thread runs on it (join's snapshot, operations, picks, hashes, renames,
// deletion). Every Document call happens in those tasks, on the GL thread, which owns the EGL
// context; the host checks that it is on that thread.
#pragma once
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "document.h"
#include "errors.h"
#include "ops.h"
#include "ops_json.h"
#include "options.h"
#include "outbox.h"
#include "png_codec.h"
#include "session.h"
#include "session_out.h"
#include "task_queue.h"
#include "wire_mesh.h"

namespace chameleon {
struct ExportInput;
namespace store {
struct StoredDocument;
class Store;
}
}  // namespace chameleon

namespace chameleon::service {

class Persistence;

// What a host uses of the service around it.
struct HostContext {
  const HubOptions* options = nullptr;
  TaskQueue* encoders = nullptr;         // PNG encoding of patches
  Persistence* persistence = nullptr;    // null: memory only
  std::thread::id gl_thread;             // where every Document call must run (its GL worker's)
  int worker = 0;                        // which of the hub's GL workers that is
};

class DocHost : public std::enable_shared_from_this<DocHost> {
 public:
  DocHost(HostContext ctx, std::string id, std::string name, std::string filename, bool is_sample);

  // ---- any thread ----------------------------------------------------------------------------
  const std::string& id() const { return id_; }
  void set_id(std::string id) { id_ = std::move(id); }  // before it is registered
  bool is_sample() const { return is_sample_; }
  int worker() const { return ctx_.worker; }
  bool stored() const { return stored_; }
  std::string name() const;
  // Document settings (stored; PROTOCOL.md §9.4).
  protocol::DocumentSettings settings() const;
  void load_settings(const std::string& json);    // as the store kept them (bad ones: defaults)
  const std::string& filename() const { return filename_; }
  uint32_t faces() const { return faces_; }
  uint32_t vertices() const { return vertices_; }
  uint64_t seq() const { return seq_.load(); }
  size_t live_patches() const { return live_patches_.load(); }
  Outbox& outbox() { return outbox_; }
  const Outbox& outbox() const { return outbox_; }
  // The loaded mesh (for exports of unrefined documents off the GL thread) and its Draco bytes.
  void set_mesh(std::shared_ptr<const Mesh> mesh, WireMesh wire);
  // The user number a token stands for: a fresh one the first time (stored with --data).
  uint32_t user_for(const std::string& token);
  uint32_t new_user();
  // Operations queued on the GL thread and not yet applied ("busy" past the limit).
  bool try_queue_op();
  // Memory held (an estimate: faces x kBytesPerFace + twice the resident patch pixels, once in
  // memory and once in GL), and when it was last used; for the hub's memory budget.
  static constexpr size_t kBytesPerFace = 400;  // measured (bench_memory): armadillo, 50k faces, 14.9 MiB RSS
  size_t memory_bytes() const { return memory_.load(); }
  static int64_t now_ms();
  void touch() { last_active_ms_.store(now_ms()); }
  int64_t last_active_ms() const { return last_active_ms_.load(); }
  // Nobody is in it and nothing is queued for it.
  bool open_for_eviction() const { return outbox_.client_count() == 0 && pending_ops_.load() == 0; }
  // A client left (any thread): the gesture it was drawing ends at the host's next GL task.
  void note_client_left(uint32_t client);

  // A deletion is being committed: operations are refused meanwhile (none may follow it).
  std::atomic<bool> removing{false};
  // Shared store: the epoch this server holds the document under (PROTOCOL.md §9.10).
  uint64_t epoch() const { return epoch_.load(); }
  void set_epoch(uint64_t e) { epoch_.store(e); }
  std::atomic<bool> moved_away{false};

  // ---- GL thread only ------------------------------------------------------------------------
  // A new document (uploaded or the sample); `stored` when it is kept in the store.
  void attach(std::unique_ptr<Document> doc, bool stored);
  // A document rebuilt from the store, with the users and patch births its deltas name.
  void restore(std::unique_ptr<Document> doc, const store::StoredDocument& sd);
  bool open() const { return doc_ != nullptr; }
  void join(uint32_t client, uint32_t user);
  void op(uint32_t client, uint32_t user, protocol::RequestId id, Operation op,
          std::chrono::steady_clock::time_point queued);
  void pick(uint32_t client, protocol::RequestId id, const protocol::PickQuery& q);
  void hash(uint32_t client, protocol::RequestId id);
  // A rename or a settings change (`client` 0: through the HTTP API): committed to the store
  // first, then set, told to every client and acknowledged; `done` gets nullopt, or the error
  // the requester is answered (the store takes no writes: nothing changed).
  using Done = std::function<void(std::optional<ServiceError>)>;
  void rename(uint32_t client, protocol::RequestId id, std::string name, Done done);
  // Changes the settings the message names (the others stay).
  void change_settings(uint32_t client, protocol::RequestId id, protocol::SettingsMessage change, Done done);
  // A gesture whose sender sends nothing for this long ends (PROTOCOL.md §4.1).
  static constexpr std::chrono::seconds kGestureIdle{5};
  // Deletion, in two steps: remove() commits the stored copy's removal (operations are refused
  // meanwhile) and calls `done` (on the store thread); the caller then runs finish_remove() on
  // the GL worker: the clients are told, closed (CloseCode::deleted), and the document dropped.
  void remove(Done done);
  void finish_remove();
  // Another server owns the document now: tells the clients "moved", closes them (CloseCode::moved) and
  // drops the document here (its stored copy stays: the new owner has it). `failed`: the store
  // could not take this copy's last operation: "unavailable", try_again_later (the clients reconnect to
  // the document as last committed).
  void move_away(bool failed = false);
  // The state an export needs, copied (entries by value, patches by shared pointer): the
  // callback gets an input that stays valid while it runs, off the GL thread.
  using ExportJob = std::function<void(const ExportInput&)>;
  std::function<void()> export_copy(ExportJob job);
  void close();  // drops the Document (shutdown)

 private:
  void check_gl_thread() const;
  // A frame of a slot made by an encoder (PNG patches, packed FACES), off the GL thread.
  struct Encode {
    size_t index;  // into the slot's outs
    std::function<FramePtr()> make;
  };
  void push_slot(std::shared_ptr<Slot> s, std::vector<Encode> encode, bool durable_later);
  // `png`: the patch's PNG, shared with the store's append of the same new patch.
  void add_patch_out(Slot& s, Out::Kind kind, uint32_t client, PatchId id, std::vector<Encode>& encode,
                     std::shared_ptr<PngOnce> png = nullptr);
  void add_faces_out(Slot& s, Out::Kind kind, uint32_t client, std::string plain, std::vector<Encode>& encode,
                     size_t min_faces);
  void one(uint32_t client, std::string text);  // a text message to one client, in order
  void refuse(uint32_t client, const protocol::RequestId& id, Error e);  // an error reply, in order
  // The slot of a metadata change: stored first when the document is (see rename()); `failed`
  // runs (on the store's thread) when the write fails.
  void commit_meta(uint32_t client, const protocol::RequestId& id, std::shared_ptr<Slot> s,
                   std::function<bool(store::Store&, std::string*)> write, std::function<void()> apply, Done done,
                   std::function<void()> failed = {});
  void recount_live();
  void update_counters();
  void attach_history_memory();
  void enforce_history_memory();
  void collect_now_and_then();

  HostContext ctx_;
  std::string id_;
  const bool is_sample_;
  std::atomic<bool> stored_{false};  // set on the GL thread before the id is handed out
  mutable std::mutex meta_mu_;  // name_, users_
  std::string name_;
  std::string up_ = "y";        // under meta_mu_, as name_
  int texel_floor_ = 0;         // under meta_mu_ (DocumentSettings::texel_floor)
  // Under meta_mu_: the settings as the latest change asked for them, committed or not, which
  // the next change starts from (two changes in flight must not undo each other's field).
  protocol::DocumentSettings asked_;
  const std::string filename_;  // as uploaded; its extension names the stored mesh file
  std::unordered_map<std::string, uint32_t> users_;  // token -> user
  uint32_t next_user_ = 1;
  std::shared_ptr<const Mesh> mesh_;
  WireMesh wire_;
  uint32_t faces_ = 0, vertices_ = 0;
  std::atomic<uint64_t> seq_{0}, epoch_{1};
  std::atomic<size_t> live_patches_{0}, pending_ops_{0}, memory_{0};
  std::atomic<int64_t> last_active_ms_{now_ms()};
  Outbox outbox_;

  // Encoded PATCH messages, shared by every delta and snapshot that sends them (encoders fill it).
  std::mutex frames_mu_;
  std::unordered_map<PatchId, FramePtr> patch_frames_;

  // GL thread only.
  std::unique_ptr<Document> doc_;
  std::unordered_map<PatchId, uint32_t> live_;  // faces per patch in use
  std::unordered_map<PatchId, uint32_t> born_;  // seq of the operation that made a patch
  uint64_t ops_since_collect_ = 0;
  struct OpenGesture {
    uint64_t key = 0;
    std::chrono::steady_clock::time_point last;
  };
  std::unordered_map<uint32_t, OpenGesture> gestures_;  // by client: the gesture it is drawing
  std::vector<uint32_t> departed_;                       // clients gone since (meta_mu_)
  void end_departed_gestures();
  void track_gesture(uint32_t client, const Operation& op, std::chrono::steady_clock::time_point now, bool before);
};

}  // namespace chameleon::service
