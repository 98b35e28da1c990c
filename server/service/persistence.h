// Durability (--data): the store and the one thread that writes it, in the order writes are
// queued. The GL thread queues an operation's append as it applies it, and the operation's
// delta goes out (and is acknowledged) only after its COMMIT: "everything anyone was told is
// durable". Compaction runs here too, from a plan the GL thread made (store::plan_compaction),
// so the GL thread never waits on the database.
#pragma once
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <unordered_map>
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
  // Called (on the store thread) when an append of `doc_id` under `epoch` failed (a full disk,
  // a lost database): memory is ahead of the store, so the service drops that copy (its
  // clients are told "unavailable") and loads the document again from what was committed.
  // Later appends of the same copy are skipped, never committed out of order.
  void on_failed(std::function<void(const std::string& doc_id, uint64_t epoch)> f) { failed_ = std::move(f); }

  // Whether the store takes writes now. After a failed write it does not, until a probe write
  // (every kProbeEvery) succeeds: meanwhile the service refuses every write with
  // `unavailable` and this reason, and goes on serving what it holds.
  bool writable() const { return writable_.load(); }
  std::string unwritable_reason() const;
  // A write failed with `why` (any thread): writes are refused until the store takes one again.
  void write_failed(const std::string& why);
  static constexpr std::chrono::milliseconds kProbeEvery{1000};
  // Takes the document over and loads it (blocks the caller; behind every write queued so far).
  // The epoch is past that of any copy whose append failed.
  struct Acquired {
    uint64_t epoch = 0;
    store::StoredDocument doc;
  };
  // nullopt with *error empty: no such document.
  // *damaged: the store has the document but its rows cannot make one (error says why).
  std::optional<Acquired> acquire(const std::string& doc_id, std::string* error, bool* damaged = nullptr);
  // Every stored document (at start, before any write is queued).
  std::optional<std::vector<store::StoredDocument>> load_all(std::string* error);

  // Queued behind everything queued so far; runs on the store thread.
  void later(std::function<void(store::Store&)> f);
  // The delta and its new patches in one transaction, then `committed` (on the store thread).
  // An append that fails is neither sent nor acknowledged: on_failed, and writes are refused
  // until the store takes them again (writable()).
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
  std::function<void(const std::string&, uint64_t)> fenced_, failed_;
  TaskQueue queue_;
  std::thread thread_;
  std::atomic<bool> writable_{true};
  mutable std::mutex state_mu_;  // reason_, stopping_
  std::string reason_;
  bool stopping_ = false;
  std::condition_variable probe_cv_;
  std::thread probe_thread_;
  // Store thread only: the oldest epoch of each document whose appends may still be committed
  // (a failed append's copy and everything it queued after it are older).
  std::unordered_map<std::string, uint64_t> min_epoch_;
  void probe_until_writable();
};

}  // namespace chameleon::service
