#include "outbox.h"

namespace chameleon::service {

FramePtr Outbox::presence_frame(uint32_t client, const Client& c) {
  return protocol::text_frame(protocol::encode(protocol::PeerPresenceMessage{client, c.user, &*c.presence}));
}

std::vector<PeerPtr> Outbox::subscribed_except(uint32_t client) const {
  std::vector<PeerPtr> to;
  for (auto& [id, c] : clients_)
    if (id != client && c.subscribed) to.push_back(c.peer);
  return to;
}

uint32_t Outbox::add_client(PeerPtr peer, uint32_t user) {
  std::lock_guard<std::mutex> lk(mu_);
  const uint32_t id = next_client_++;
  clients_[id] = Client{std::move(peer), user, false, std::nullopt};
  return id;
}

void Outbox::remove_client(uint32_t client) {
  std::vector<PeerPtr> to;
  {
    std::lock_guard<std::mutex> lk(mu_);
    auto me = clients_.find(client);
    if (me == clients_.end()) return;
    const bool announce = me->second.presence.has_value();
    clients_.erase(me);
    if (!announce) return;
    to = subscribed_except(client);
  }
  FramePtr f = protocol::text_frame(protocol::encode(protocol::LeaveMessage{client}));
  for (const PeerPtr& p : to) p->send(f);
}

void Outbox::presence(uint32_t client, const protocol::PresenceState& state) {
  std::vector<PeerPtr> to;
  FramePtr f;
  {
    std::lock_guard<std::mutex> lk(mu_);
    auto me = clients_.find(client);
    if (me == clients_.end()) return;
    if (!me->second.presence) me->second.presence.emplace();
    me->second.presence->merge(state);
    f = presence_frame(client, me->second);
    to = subscribed_except(client);
  }
  for (const PeerPtr& p : to) p->send(f);
}

void Outbox::send_now(uint32_t client, FramePtr frame) {
  PeerPtr p;
  {
    std::lock_guard<std::mutex> lk(mu_);
    auto it = clients_.find(client);
    if (it == clients_.end()) return;
    p = it->second.peer;
  }
  p->send(std::move(frame));
}

void Outbox::close_all(uint16_t code, const std::string& reason) {
  std::vector<PeerPtr> to;
  {
    std::lock_guard<std::mutex> lk(mu_);
    for (auto& [id, c] : clients_) to.push_back(c.peer);
  }
  for (const PeerPtr& p : to) p->close(code, reason);
}

void Outbox::abandon(FramePtr last, uint16_t code, const std::string& reason) {
  std::vector<PeerPtr> to;
  {
    std::lock_guard<std::mutex> lk(mu_);
    for (auto& [id, c] : clients_) to.push_back(c.peer);
    slots_.clear();  // what waits on a commit that will never come goes nowhere
    idle_.notify_all();
  }
  for (const PeerPtr& p : to) {
    p->send(last);
    p->close(code, reason);
  }
}

void Outbox::clear() {
  std::lock_guard<std::mutex> lk(mu_);
  clients_.clear();
  slots_.clear();
  idle_.notify_all();
}

size_t Outbox::client_count() const {
  std::lock_guard<std::mutex> lk(mu_);
  return clients_.size();
}

void Outbox::push(std::shared_ptr<Slot> slot) {
  const bool ready = slot->pending.load(std::memory_order_acquire) == 0;
  {
    std::lock_guard<std::mutex> lk(mu_);
    slots_.push_back(std::move(slot));
  }
  if (ready) flush();
}

void Outbox::settle(Slot& slot) {
  if (slot.pending.fetch_sub(1, std::memory_order_acq_rel) == 1) flush();
}

void Outbox::flush() {
  {
    std::lock_guard<std::mutex> lk(mu_);
    if (delivering_) {
      look_again_ = true;  // the thread delivering now will see what became complete
      return;
    }
    delivering_ = true;
  }
  for (;;) {
    std::shared_ptr<Slot> s;
    {
      std::lock_guard<std::mutex> lk(mu_);
      if (!slots_.empty() && slots_.front()->pending.load(std::memory_order_acquire) == 0) {
        s = std::move(slots_.front());
        slots_.pop_front();
      } else if (look_again_) {
        look_again_ = false;
        continue;
      } else {
        delivering_ = false;
        if (slots_.empty()) idle_.notify_all();
        return;
      }
    }
    for (const Out& o : s->outs) deliver(o);
  }
}

void Outbox::deliver(const Out& o) {
  std::vector<PeerPtr> to;
  std::vector<FramePtr> others;  // Subscribe: the others' presence, for the new subscriber
  {
    std::lock_guard<std::mutex> lk(mu_);
    switch (o.kind) {
      case Out::All:
        for (auto& [id, c] : clients_)
          if (c.subscribed) to.push_back(c.peer);
        break;
      case Out::One: {
        auto it = clients_.find(o.client);
        if (it != clients_.end()) to.push_back(it->second.peer);
        break;
      }
      case Out::Subscribe: {
        auto it = clients_.find(o.client);
        if (it == clients_.end()) break;
        it->second.subscribed = true;
        to.push_back(it->second.peer);
        for (auto& [id, c] : clients_)
          if (id != o.client && c.presence) others.push_back(presence_frame(id, c));
        break;
      }
      case Out::CloseAll:
        for (auto& [id, c] : clients_) to.push_back(c.peer);
        break;
    }
  }
  switch (o.kind) {
    case Out::All:
    case Out::One:
      for (const PeerPtr& p : to) p->send(o.frame);
      break;
    case Out::Subscribe:
      for (const PeerPtr& p : to)
        for (const FramePtr& f : others) p->send(f);
      break;
    case Out::CloseAll:
      for (const PeerPtr& p : to) p->close(o.code, o.reason);
      break;
  }
}

void Outbox::wait_idle() {
  std::unique_lock<std::mutex> lk(mu_);
  idle_.wait(lk, [&] { return slots_.empty() && !delivering_; });
}

}  // namespace chameleon::service
