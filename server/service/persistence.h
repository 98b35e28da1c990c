// Durability (--data): the store and the one thread that writes it, in the order writes are
// queued. The GL thread queues an operation's append as it applies it, and the operation's
// delta goes out (and is acknowledged) only after its COMMIT: "everything anyone was told is
// durable". Compaction runs here too, from a plan the GL thread made (store::plan_compaction),
// so the GL thread never waits on the database.
#pragma once
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "store.h"
#include "task_queue.h"

namespace chameleon::service {

class Persistence {
 public:
  // Opens (or creates) DIR/chameleon.db, or the postgres:// store, and starts the store thread;
  // null + *error on failure.
  static std::unique_ptr<Persistence> open(const std::string& location, const store::StoreOptions& options,
                                           std::string* error);
  ~Persistence();  // finishes every queued write
  Persistence(const Persistence&) = delete;
  Persistence& operator=(const Persistence&) = delete;

  const std::string& path() const { return store_->path(); }
  // Several servers share the store: documents load on first use, appends are fenced.
  bool shared() const { return store_->shared(); }
  // Called (on the store thread) when an append of `doc_id` under `epoch` was fenced: another
  // server owns the document now. Without one a fenced append stops the process like a failure.
  void on_fenced(std::function<void(const std::string& doc_id, uint64_t epoch)> f) { fenced_ = std::move(f); }
  // Takes the document over and loads it (blocks the caller; behind every write queued so far).
  struct Acquired {
    uint64_t epoch = 0;
    store::StoredDocument doc;
  };
  // nullopt with *error empty: no such document.
  std::optional<Acquired> acquire(const std::string& doc_id, std::string* error);
  // Every stored document (at start, before any write is queued).
  std::optional<std::vector<store::StoredDocument>> load_all(std::string* error);

  // Queued behind everything queued so far; runs on the store thread.
  void later(std::function<void(store::Store&)> f);
  // The delta and its new patches in one transaction, then `committed` (on the store thread).
  // An append that fails stops the process: memory would be ahead of the database, and the
  // operation was neither sent nor acknowledged; a restart comes back at the last commit.
  // `epoch`: the owner's (0 in a store that is not shared).
  // `png` makes the new patches' PNGs (the ones the wire streams), else the store encodes.
  void append(std::string doc_id, uint64_t epoch, std::shared_ptr<const Delta> delta, std::function<void()> committed,
              store::PngFor png = {});
  // Collect + compact from a plan (queued behind the appends up to plan.seq).
  void compact(std::string doc_id, store::CompactionPlan plan);
  // A committed patch, read back once every write queued so far is done (blocks the caller).
  PatchPtr load_patch(const std::string& doc_id, PatchId id);
  bool on_store_thread() const { return std::this_thread::get_id() == thread_.get_id(); }
  // Waits for every write queued so far (tests, shutdown).
  void barrier();

 private:
  Persistence() = default;
  std::unique_ptr<store::Store> store_;
  std::function<void(const std::string&, uint64_t)> fenced_;
  TaskQueue queue_;
  std::thread thread_;
};

}  // namespace chameleon::service
