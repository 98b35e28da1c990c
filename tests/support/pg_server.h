// A throwaway PostgreSQL server for the shared-store tests: initdb into a temporary folder and
// postgres on a free loopback port (as the `postgres` user when the tests run as root, since
// PostgreSQL refuses to run as root), stopped and removed at the end of the process.
#pragma once
#include <cstdint>
#include <string>

namespace chameleon::test {

class PgServer {
 public:
  // The process's server, started on first use; ok() false (and error() says why) when
  // PostgreSQL is not installed or does not start.
  static PgServer& shared();
  bool ok() const { return port_ != 0; }
  const std::string& error() const { return error_; }
  uint16_t port() const { return port_; }
  // A fresh, empty database on it: its postgresql:// URI ("" + error() on failure).
  std::string fresh_database(const std::string& prefix = "t");
  // Stops the server (fast shutdown: connections are cut) and starts it again on the same port.
  bool stop();
  bool start();
  ~PgServer();

 private:
  PgServer();
  std::string root_, bin_, error_, start_cmd_;
  uint16_t port_ = 0;
  int next_db_ = 0;
};

}  // namespace chameleon::test
