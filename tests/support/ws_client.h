// A small blocking WebSocket / HTTP client over loopback for tests and benchmarks (Beast lives in
// ws_client.cpp only). Not for production use: one thread per client, no TLS.
#pragma once
#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

namespace chameleon::net {

class WsClient {
 public:
  struct Message {
    bool binary = false;
    std::string data;
  };
  // Connects to ws://host:port + target. recv_buffer > 0 sets SO_RCVBUF before connecting
  // (a small one makes a client that stops reading back up quickly). TCP_NODELAY is set.
  static std::unique_ptr<WsClient> connect(const std::string& host, uint16_t port, const std::string& target,
                                           std::string* error, int recv_buffer = 0);
  ~WsClient();

  bool send_text(std::string_view text, std::string* error = nullptr);
  bool send_binary(std::string_view bytes, std::string* error = nullptr);
  // Waits at most `timeout` for the next message; nullopt on timeout, close or error (*error says).
  // After a timeout the read stays pending and the next call goes on with it.
  std::optional<Message> read(std::chrono::milliseconds timeout, std::string* error = nullptr);
  // Close code the server sent, once read() has failed because of a close (0 otherwise).
  uint16_t close_code() const;
  void close();

 private:
  WsClient();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct HttpResult {
  int status = 0;
  std::string body;
  std::map<std::string, std::string> headers;  // lower-case names
};
// One request on a fresh connection; nullopt + *error when no response came.
std::optional<HttpResult> http_request(const std::string& host, uint16_t port, const std::string& method,
                                       const std::string& target, std::string body = {},
                                       const std::map<std::string, std::string>& headers = {},
                                       std::string* error = nullptr);

}  // namespace chameleon::net
