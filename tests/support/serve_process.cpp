#include "serve_process.h"

#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <thread>

namespace chameleon::test {

uint16_t free_loopback_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof a;
  uint16_t port = 0;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0)
    port = ntohs(a.sin_port);
  ::close(fd);
  return port;
}

ServeProcess start_serve(const std::string& bin, const std::vector<std::string>& args, const std::string& log) {
  int fds[2];
  if (::pipe(fds) != 0) return {};
  ServeProcess s;
  s.pid = ::fork();
  if (s.pid == 0) {
    ::dup2(fds[1], 1);
    ::close(fds[0]);
    ::close(fds[1]);
    if (!log.empty())
      if (std::FILE* e = std::fopen(log.c_str(), "a")) ::dup2(::fileno(e), 2);
    std::vector<std::string> all = {"chameleon", "serve", "--port", "0"};
    all.insert(all.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    ::execv(bin.c_str(), argv.data());
    ::_exit(127);
  }
  ::close(fds[1]);
  std::FILE* f = ::fdopen(fds[0], "r");
  char line[512];
  while (f && std::fgets(line, sizeof line, f)) {
    unsigned port = 0;
    if (std::sscanf(line, "chameleon serve: listening on http://127.0.0.1:%u/", &port) == 1) {
      s.port = uint16_t(port);
      break;
    }
  }
  if (f) std::fclose(f);
  return s;
}

int wait_exit(pid_t pid, std::chrono::milliseconds timeout) {
  int status = 0;
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (::waitpid(pid, &status, WNOHANG) == pid) return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, &status, 0);
  return -1;
}

int stop_serve(const ServeProcess& p, std::chrono::milliseconds timeout) {
  ::kill(p.pid, SIGTERM);
  return wait_exit(p.pid, timeout);
}

}  // namespace chameleon::test
