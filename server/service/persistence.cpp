#include "persistence.h"

#include <cstdlib>
#include <filesystem>
#include <future>
#include <mutex>

#include "log.h"

namespace chameleon::service {

std::unique_ptr<Persistence> Persistence::open(const std::string& location, const store::StoreOptions& options,
                                               std::string* error) {
  std::unique_ptr<Persistence> p(new Persistence());
  std::string why;
  p->store_ = store::Store::open(location, options, &why);
  if (!p->store_) {
    if (error) *error = why;
    return nullptr;
  }
  p->thread_ = std::thread([q = &p->queue_] { q->run(); });
  return p;
}

Persistence::~Persistence() {
  {
    std::lock_guard<std::mutex> lk(state_mu_);
    stopping_ = true;
  }
  probe_cv_.notify_all();
  if (probe_thread_.joinable()) probe_thread_.join();
  queue_.stop();
  if (thread_.joinable()) thread_.join();
}

std::string Persistence::unwritable_reason() const {
  std::lock_guard<std::mutex> lk(state_mu_);
  return reason_;
}

void Persistence::write_failed(const std::string& why) {
  {
    std::lock_guard<std::mutex> lk(state_mu_);
    reason_ = why;
    if (stopping_) return;
    if (!writable_.exchange(false)) return;  // already probing
    log::error("store: %s; refusing writes until the store takes them again", why.c_str());
  }
  // The previous probe thread, if any, ended when the store became writable (it leaves its loop
  // holding state_mu_, so it is past it now).
  if (probe_thread_.joinable()) probe_thread_.join();
  probe_thread_ = std::thread([this] { probe_until_writable(); });
}

// Every kProbeEvery, a probe write on the store thread (behind what is queued), until one works.
void Persistence::probe_until_writable() {
  std::unique_lock<std::mutex> lk(state_mu_);
  while (!stopping_ && !writable_.load()) {
    if (probe_cv_.wait_for(lk, kProbeEvery, [this] { return stopping_; })) return;
    lk.unlock();
    std::promise<std::string> p;
    auto f = p.get_future();
    queue_.push([this, &p] {
      std::string why;
      p.set_value(store_->probe_write(&why) ? std::string() : (why.empty() ? std::string("write failed") : why));
    });
    const std::string why = f.get();
    lk.lock();
    if (why.empty()) {
      writable_.store(true);
      reason_.clear();
      log::info("store: writable again");
    } else {
      reason_ = why;
    }
  }
}

std::optional<std::vector<store::StoredDocument>> Persistence::load_all(std::string* error) {
  return store_->load_all(error);
}

void Persistence::later(std::function<void(store::Store&)> f) {
  queue_.push([this, f = std::move(f)] { f(*store_); });
}

void Persistence::append(std::string doc_id, uint64_t epoch, std::shared_ptr<const Delta> delta,
                         std::function<void()> committed, store::PngFor png) {
  queue_.push([this, doc_id = std::move(doc_id), epoch, delta = std::move(delta), committed = std::move(committed),
               png = std::move(png)] {
    if (auto it = min_epoch_.find(doc_id); it != min_epoch_.end() && epoch < it->second)
      return;  // a copy dropped after a failed append: what it did after that is not stored
    std::string why;
    const store::AppendResult r = store_->append(doc_id, epoch, *delta, &why, png);  // SQLite ignores the epoch
    if (r == store::AppendResult::fenced && fenced_) {
      // Not an error of this server: the document moved. Nothing of it was written, sent or
      // acknowledged; its clients are closed with "moved" and reconnect to the new owner.
      log::warn(log::Doc{doc_id}, "moved to another server (%s); closing it here", why.c_str());
      fenced_(doc_id, epoch);
      return;
    }
    if (r != store::AppendResult::ok) {
      // Nothing of it was sent or acknowledged. The copy in memory is ahead of the store: it
      // goes, and the document comes back from its last commit.
      log::error(log::Doc{doc_id}, "store: seq %llu not stored: %s", static_cast<unsigned long long>(delta->seq),
                 why.c_str());
      min_epoch_[doc_id] = std::max(min_epoch_[doc_id], epoch + 1);
      write_failed(why.empty() ? "an operation could not be stored" : why);
      if (failed_) failed_(doc_id, epoch);
      return;
    }
    if (committed) committed();
  });
}

void Persistence::compact(std::string doc_id, store::CompactionPlan plan) {
  queue_.push([this, doc_id = std::move(doc_id), plan = std::move(plan)] {
    std::string why;
    if (!store_->collect_and_compact(doc_id, plan, &why))
      log::error(log::Doc{doc_id}, "store: compact: %s", why.c_str());
  });
}

std::optional<Persistence::Acquired> Persistence::acquire(const std::string& doc_id, std::string* error,
                                                          bool* damaged) {
  if (damaged) *damaged = false;
  std::promise<std::optional<Acquired>> done;
  auto f = done.get_future();
  queue_.push([&] {
    std::string why;
    auto epoch = store_->acquire(doc_id, &why);
    if (!epoch) {
      if (error) *error = why;
      return done.set_value(std::nullopt);
    }
    auto sd = store_->load(doc_id, &why);
    if (!sd) {
      if (error) *error = why;
      if (damaged) *damaged = true;
      return done.set_value(std::nullopt);
    }
    uint64_t e = *epoch;
    if (auto it = min_epoch_.find(doc_id); it != min_epoch_.end()) e = std::max(e, it->second);
    min_epoch_[doc_id] = e;
    done.set_value(Acquired{e, std::move(*sd)});
  });
  return f.get();
}

void Persistence::barrier() {
  std::promise<void> done;
  auto f = done.get_future();
  queue_.push([&done] { done.set_value(); });
  f.wait();
}

PatchPtr Persistence::load_patch(const std::string& doc_id, PatchId id) {
  barrier();
  std::string why;
  PatchPtr p = store_->load_patch(doc_id, id, &why);
  if (!p) log::error(log::Doc{doc_id}, "store: %s", why.c_str());
  return p;
}

}  // namespace chameleon::service
