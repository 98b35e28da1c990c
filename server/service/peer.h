// A connection as the service sees it: somewhere to send frames. No sockets here.
#pragma once
#include <cstdint>
#include <memory>
#include <string>

#include "wire.h"

namespace chameleon::service {

using protocol::FramePtr;

// Both calls are thread-safe and never block (the connection queues).
class Peer {
 public:
  virtual ~Peer() = default;
  virtual void send(FramePtr frame) = 0;
  // Sends what is queued, then closes the WebSocket with `code`.
  virtual void close(uint16_t code, std::string reason) = 0;
};
using PeerPtr = std::shared_ptr<Peer>;

}  // namespace chameleon::service
