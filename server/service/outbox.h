// One document's clients and the messages for them, in document order (PROTOCOL.md §9).
//
// The GL thread appends a slot per event (an operation's delta, a snapshot, a rename) in the
// order it applies them; encoders fill a slot's frames in any order, and the store settles its
// COMMIT. A slot goes out only when it and every slot before it are complete, so clients see
// deltas in document order although PNG encoding runs in parallel and the store commits first.
//
// Frames are handed to peers outside the lock: one thread at a time delivers (whoever completes
// the front slot), the others leave it a note to look again, so the order holds without any
// send happening under the mutex.
#pragma once
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <optional>

#include "peer.h"
#include "session_out.h"

namespace chameleon::service {

// One outgoing action of a slot. A frame left null is being encoded; the slot's pending count
// says how many parts are still to come.
struct Out {
  enum Kind {
    All,        // every subscribed client
    One,        // one client, subscribed or not (a snapshot, an answer)
    Subscribe,  // from here the client gets All outs (after its snapshot), and the others' presence
    CloseAll,   // close every client's connection with code / reason
  };
  Out(Kind k, uint32_t c = 0, FramePtr f = nullptr, uint16_t cd = 0, std::string why = {})
      : kind(k), client(c), frame(std::move(f)), code(cd), reason(std::move(why)) {}
  Kind kind = All;
  uint32_t client = 0;
  FramePtr frame;
  uint16_t code = 0;
  std::string reason;
};

struct Slot {
  std::vector<Out> outs;
  std::atomic<int> pending{0};  // frames still encoding, plus the commit when there is one
};

class Outbox {
 public:
  // A new client (not subscribed: it gets One outs only, until a Subscribe for it goes out).
  uint32_t add_client(PeerPtr peer, uint32_t user);
  // Removes it; the others are told it left if it had shown presence.
  void remove_client(uint32_t client);
  // Merges a client's presence state and forwards it to the other subscribed clients.
  void presence(uint32_t client, const protocol::PresenceState& state);
  // Out of order, now: a refusal that is no event of the document ("busy").
  void send_now(uint32_t client, FramePtr frame);
  // Closes every connection (server shutdown).
  void close_all(uint16_t code, const std::string& reason);
  // The document has gone elsewhere (PROTOCOL.md §9.10): every client gets `last` now, out of
  // order, and is closed; slots still waiting (on commits that will never come) are dropped.
  void abandon(FramePtr last, uint16_t code, const std::string& reason);
  // Forgets clients and slots (after close_all, at shutdown: breaks the peer <-> document cycle).
  void clear();
  size_t client_count() const;

  // Appends a slot whose `pending` is set; delivered once it and all before it are complete.
  void push(std::shared_ptr<Slot> slot);
  // One of the slot's pending parts is done (a frame filled in, the commit made).
  void settle(Slot& slot);
  // Blocks until every slot pushed so far has gone out (tests, benchmarks, shutdown).
  void wait_idle();

 private:
  struct Client {
    PeerPtr peer;
    uint32_t user = 0;
    bool subscribed = false;
    std::optional<protocol::PresenceState> presence;  // none until the client sends one
  };
  static FramePtr presence_frame(uint32_t client, const Client& c);
  std::vector<PeerPtr> subscribed_except(uint32_t client) const;  // mu_ held
  void flush();
  void deliver(const Out& o);

  mutable std::mutex mu_;
  std::condition_variable idle_;
  std::deque<std::shared_ptr<Slot>> slots_;
  std::map<uint32_t, Client> clients_;
  uint32_t next_client_ = 1;
  bool delivering_ = false, look_again_ = false;
};

}  // namespace chameleon::service
