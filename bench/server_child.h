// A `chameleon serve` server in a child process for the network benchmarks: forked before the
// benchmark has any thread, so the child's memory figures (VmRSS, VmHWM) are the server's alone.
// Header-only (benches are single files).
#pragma once
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <fstream>
#include <string>

#include "server.h"

namespace chameleon::bench {

struct ServerChild {
  pid_t pid = -1;
  uint16_t port = 0;  // 0: it did not start
  int stop_fd = -1;   // closing it stops the server

  // kB of a /proc/PID/status field (VmRSS, VmHWM); -1 if unreadable.
  long status_kb(const char* field) const {
    std::ifstream f("/proc/" + std::to_string(pid) + "/status");
    std::string line;
    const std::string key = std::string(field) + ":";
    while (std::getline(f, line))
      if (line.rfind(key, 0) == 0) return std::atol(line.c_str() + key.size());
    return -1;
  }
  // Stops the server and returns its exit status (-1 if it did not exit normally).
  int stop() {
    if (stop_fd >= 0) ::close(stop_fd), stop_fd = -1;
    int st = 0;
    if (pid > 0) ::waitpid(pid, &st, 0);
    pid = -1;
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  }
};

// `setup` runs in the child before the server starts (e.g. tune_allocator).
template <class Setup>
ServerChild start_server_child(const net::ServerOptions& options, const char* who, Setup setup) {
  ServerChild c;
  int to_parent[2], to_child[2];
  if (::pipe(to_parent) != 0 || ::pipe(to_child) != 0) return c;
  c.pid = ::fork();
  if (c.pid < 0) return c;
  if (c.pid == 0) {
    ::close(to_parent[0]);
    ::close(to_child[1]);
    setup();
    std::string err;
    auto srv = net::Server::create(options, &err);
    uint16_t port = 0;
    if (srv) srv->start(), port = srv->port();
    else std::fprintf(stderr, "%s: server: %s\n", who, err.c_str());
    if (::write(to_parent[1], &port, sizeof port) != sizeof port) _exit(1);
    char ch;
    while (::read(to_child[0], &ch, 1) > 0) {
    }  // until the parent closes the pipe
    srv.reset();
    _exit(0);
  }
  ::close(to_parent[1]);
  ::close(to_child[0]);
  c.stop_fd = to_child[1];
  if (::read(to_parent[0], &c.port, sizeof c.port) != sizeof c.port) c.port = 0;
  ::close(to_parent[0]);
  return c;
}

}  // namespace chameleon::bench
