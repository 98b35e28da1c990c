// `chameleon serve`: one TCP port for the web client's static files, the WebSocket sessions and
// the HTTP document API (PROTOCOL.md §9). This header has no Beast in it; Beast lives in
// server_beast.cpp alone (each Beast translation unit costs ~20 s and 1 GB to compile).
//
// Threads: Asio runs on `io_threads` threads (every connection on its own strand); the service's
// Hub (server/service) owns the GL thread, the encoders, the store and bulk threads. Server is created, run and stopped from one thread;
// stop() may be called from any thread (and from a signal handler's Asio wake-up).
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "hub.h"

namespace chameleon::net {

struct ServerOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 8080;       // 0: an ephemeral port (see Server::port())
  std::string web_root;       // static files; empty: none served
  std::string sample_path;    // mesh of the public document "sample"; empty: none
  int io_threads = 2;
  bool handle_signals = false;  // SIGINT / SIGTERM stop the server (the CLI sets it)
  int socket_send_buffer = 0;   // SO_SNDBUF of accepted sockets; 0: the kernel's (tests lower it)
  // WebSocket Origin check (PROTOCOL.md §9.1). An upgrade is refused with HTTP 403
  // {"code":"forbidden_origin",...} unless
  //   - it has no Origin header (non-browser clients: tools, tests; a browser always sends one), or
  //   - its Origin (compared case-insensitively, a trailing "/" ignored) is one of the server's own:
  //       http://HOST:PORT as bound (HOST = --host, IPv6 in brackets; no ":80" when PORT is 80);
  //       bound to a loopback address: also http://127.0.0.1:PORT, http://localhost:PORT,
  //       http://[::1]:PORT;
  //       bound to a wildcard address (0.0.0.0, ::, e.g. inside a container): the loopback ones, and
  //       an Origin equal to http:// or https:// + the request's Host header (the page was loaded
  //       from this server under the name the browser used; needed behind port mappings), or
  //   - it is in allowed_origins (--allow-origin, repeatable), where "*" allows any Origin.
  // A loopback server never trusts the Host header for this (DNS rebinding would defeat it).
  bool check_origin = true;              // false: no Origin check at all (same as "*")
  std::vector<std::string> allowed_origins;  // extra origins, e.g. "https://paint.example.org"
  service::HubOptions hub;
  // Makes the renderer on the GL thread (EglRenderer::factory() in `chameleon serve`).
  RendererFactory renderer;
};

class Server {
 public:
  // Binds, starts the service (GL thread) and loads the sample; null + *error on failure.
  static std::unique_ptr<Server> create(ServerOptions options, std::string* error);
  ~Server();  // stops and joins everything
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  uint16_t port() const;
  service::Hub& hub();

  void start();  // runs the Asio threads in the background and returns
  void wait();   // blocks until stop() (or a signal) has shut the server down
  void stop();   // closes the listener and every connection (going_away), then ends the Asio threads

  struct Impl;  // server_beast.cpp only

 private:
  Server();
  std::unique_ptr<Impl> impl_;
};

}  // namespace chameleon::net
