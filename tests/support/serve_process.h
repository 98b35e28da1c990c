// `chameleon serve` in a child process, for the tests that need the real binary (signals, kill -9,
// restarts): started on a free port (read from its first line of output), stopped by a signal.
#pragma once
#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

namespace chameleon::test {

struct ServeProcess {
  pid_t pid = -1;
  uint16_t port = 0;  // 0: it did not start
};

// A TCP port free on 127.0.0.1 just now (bound to 0 and released), for a server a test starts.
uint16_t free_loopback_port();

// Runs `BIN serve --port 0 ARGS...`; its stderr goes to `log` when given (appended).
ServeProcess start_serve(const std::string& bin, const std::vector<std::string>& args, const std::string& log = "");
// Waits for the process to exit: its exit status, 128 + the signal that ended it, or -1 when it
// did not end within the timeout (it is then killed).
int wait_exit(pid_t pid, std::chrono::milliseconds timeout = std::chrono::seconds(20));
// SIGTERM, then wait_exit.
int stop_serve(const ServeProcess& p, std::chrono::milliseconds timeout = std::chrono::seconds(10));

}  // namespace chameleon::test
