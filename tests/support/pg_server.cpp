#include "pg_server.h"

#include "serve_process.h"

#include <pwd.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>

namespace chameleon::test {

namespace fs = std::filesystem;

namespace {

std::string find_bin() {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator("/usr/lib/postgresql", ec))
    if (fs::exists(e.path() / "bin" / "initdb")) return (e.path() / "bin").string();
  return {};
}

// `cmd` as the postgres user when we are root.
std::string as_owner(const std::string& cmd) {
  if (::geteuid() != 0) return cmd;
  return "runuser -u postgres -- " + cmd;
}

}  // namespace

PgServer& PgServer::shared() {
  static PgServer s;
  return s;
}

PgServer::PgServer() {
  bin_ = find_bin();
  if (bin_.empty()) {
    error_ = "PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb; scripts/setup.sh installs it)";
    return;
  }
  char tmpl[] = "/tmp/chameleon-pg-XXXXXX";
  if (!::mkdtemp(tmpl)) {
    error_ = "mkdtemp failed";
    return;
  }
  root_ = tmpl;
  if (::geteuid() == 0) {
    const passwd* pw = ::getpwnam("postgres");
    if (!pw) {
      error_ = "running as root and there is no postgres user to run PostgreSQL as";
      return;
    }
    if (::chown(root_.c_str(), pw->pw_uid, pw->pw_gid) != 0) {
      error_ = "cannot hand " + root_ + " to the postgres user";
      return;
    }
  }
  const std::string data = root_ + "/data", log = root_ + "/log";
  const std::string init = as_owner(bin_ + "/initdb -D " + data + " -U postgres --auth=trust -E UTF8 --no-sync") +
                           " > " + root_ + "/initdb.log 2>&1";
  if (std::system(init.c_str()) != 0) {
    error_ = "initdb failed (see " + root_ + "/initdb.log)";
    return;
  }
  for (int attempt = 0; attempt < 3 && !port_; ++attempt) {
    const uint16_t port = free_loopback_port();
    // Durability of PostgreSQL itself is not what these tests check: fsync off keeps them quick.
    const std::string start = as_owner(bin_ + "/pg_ctl -D " + data + " -l " + log + " -w -t 30 -o \"-p " +
                                       std::to_string(port) + " -k " + root_ +
                                       " -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off"
                                       " -c full_page_writes=off -c max_connections=200\" start") +
                              " > /dev/null 2>&1";
    if (std::system(start.c_str()) == 0) port_ = port, start_cmd_ = start;
  }
  if (!port_) error_ = "PostgreSQL did not start (see " + log + ")";
}

PgServer::~PgServer() {
  if (port_) {
    const std::string stop = as_owner(bin_ + "/pg_ctl -D " + root_ + "/data -m immediate -w stop") + " > /dev/null 2>&1";
    if (std::system(stop.c_str()) != 0) std::fprintf(stderr, "pg_server: pg_ctl stop failed\n");
  }
  std::error_code ec;
  if (!root_.empty()) fs::remove_all(root_, ec);
}

bool PgServer::stop() {
  const std::string cmd = as_owner(bin_ + "/pg_ctl -D " + root_ + "/data -m fast -w stop") + " > /dev/null 2>&1";
  return ok() && std::system(cmd.c_str()) == 0;
}

bool PgServer::start() { return ok() && std::system(start_cmd_.c_str()) == 0; }

std::string PgServer::fresh_database(const std::string& prefix) {
  if (!ok()) return {};
  const std::string name = prefix + std::to_string(::getpid()) + "_" + std::to_string(next_db_++);
  const std::string cmd = "psql -q -h 127.0.0.1 -p " + std::to_string(port_) +
                          " -U postgres -d postgres -c 'CREATE DATABASE " + name + "' > /dev/null 2>&1";
  if (std::system(cmd.c_str()) != 0) {
    error_ = "CREATE DATABASE " + name + " failed";
    return {};
  }
  return "postgresql://postgres@127.0.0.1:" + std::to_string(port_) + "/" + name;
}

}  // namespace chameleon::test
