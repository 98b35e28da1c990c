// A FIFO of tasks run by one or more threads (the GL thread, the encoder pool, the store thread,
// the bulk thread each run one).
#pragma once
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <unordered_map>

namespace chameleon::service {

class TaskQueue {
 public:
  void push(std::function<void()> f) {
    {
      std::lock_guard<std::mutex> lk(mu_);
      q_.push_back(std::move(f));
    }
    cv_.notify_one();
  }
  // Blocks for the next task; false once stopped and empty.
  bool pop(std::function<void()>& f) {
    std::unique_lock<std::mutex> lk(mu_);
    cv_.wait(lk, [&] { return stop_ || !q_.empty(); });
    if (q_.empty()) return false;
    f = std::move(q_.front());
    q_.pop_front();
    return true;
  }
  // Runs tasks until stopped and empty (a thread's body).
  void run() {
    std::function<void()> f;
    while (pop(f)) f();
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

}  // namespace chameleon::service

namespace chameleon::service {

// A GL worker's queue: tasks in FIFO order per key (a document), and the keys served in turn,
// one task each, so that a document with a thousand queued operations delays another
// document's next operation by one operation, not by a thousand. Tasks of one key never
// overtake each other.
class FairQueue {
 public:
  void push(const void* key, std::function<void()> f) {
    {
      std::lock_guard<std::mutex> lk(mu_);
      auto& q = per_key_[key];
      if (q.empty()) ring_.push_back(key);
      q.push_back(std::move(f));
    }
    cv_.notify_one();
  }
  bool pop(std::function<void()>& f) {
    std::unique_lock<std::mutex> lk(mu_);
    cv_.wait(lk, [&] { return stop_ || !ring_.empty(); });
    if (ring_.empty()) return false;
    const void* key = ring_.front();
    ring_.pop_front();
    auto it = per_key_.find(key);
    f = std::move(it->second.front());
    it->second.pop_front();
    if (it->second.empty()) per_key_.erase(it);
    else ring_.push_back(key);
    ++running_;
    return true;
  }
  void run() {
    std::function<void()> f;
    while (pop(f)) {
      f();
      f = nullptr;
      std::lock_guard<std::mutex> lk(mu_);
      --running_;
      if (ring_.empty() && running_ == 0) idle_.notify_all();
    }
  }
  // Blocks until nothing is queued or running (tests, benchmarks, shutdown).
  void wait_idle() {
    std::unique_lock<std::mutex> lk(mu_);
    idle_.wait(lk, [&] { return ring_.empty() && running_ == 0; });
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
  std::condition_variable cv_, idle_;
  std::unordered_map<const void*, std::deque<std::function<void()>>> per_key_;
  std::deque<const void*> ring_;
  int running_ = 0;
  bool stop_ = false;
};

}  // namespace chameleon::service
