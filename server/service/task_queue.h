// A FIFO of tasks run by one or more threads (the GL thread, the encoder pool, the store thread,
// the bulk thread each run one).
#pragma once
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>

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
