#include "persistence.h"

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <future>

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
  queue_.stop();
  if (thread_.joinable()) thread_.join();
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
    std::string why;
    const store::AppendResult r = store_->append(doc_id, epoch, *delta, &why, png);  // SQLite ignores the epoch
    if (r == store::AppendResult::fenced && fenced_) {
      // Not an error of this server: the document moved. Nothing of it was written, sent or
      // acknowledged; its clients are closed with "moved" and reconnect to the new owner.
      std::fprintf(stderr, "chameleon serve: %s moved to another server (%s); closing it here\n", doc_id.c_str(),
                   why.c_str());
      fenced_(doc_id, epoch);
      return;
    }
    if (r != store::AppendResult::ok) {
      std::fprintf(stderr, "chameleon serve: store: %s: seq %llu: %s; stopping (nothing that is not stored was sent)\n",
                   doc_id.c_str(), static_cast<unsigned long long>(delta->seq), why.c_str());
      std::fflush(stderr);
      std::_Exit(70);
    }
    if (committed) committed();
  });
}

void Persistence::compact(std::string doc_id, store::CompactionPlan plan) {
  queue_.push([this, doc_id = std::move(doc_id), plan = std::move(plan)] {
    std::string why;
    if (!store_->collect_and_compact(doc_id, plan, &why))
      std::fprintf(stderr, "chameleon serve: store: compact %s: %s\n", doc_id.c_str(), why.c_str());
  });
}

std::optional<Persistence::Acquired> Persistence::acquire(const std::string& doc_id, std::string* error) {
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
      return done.set_value(std::nullopt);
    }
    done.set_value(Acquired{*epoch, std::move(*sd)});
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
  if (!p) std::fprintf(stderr, "chameleon serve: store: %s: %s\n", doc_id.c_str(), why.c_str());
  return p;
}

}  // namespace chameleon::service
