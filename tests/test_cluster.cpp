// Several servers on one shared store (PROTOCOL.md §9.10), on loopback: a throwaway PostgreSQL,
// a blob folder, three `chameleon serve --data postgres://…` and nginx in front (consistent hash
// of the document id, for /ws?doc=ID and /api/documents/ID alike). Painters paint 8 documents
// through nginx while nginx is reloaded from two servers onto three (documents move: their old
// owners are fenced and close their clients with "moved", who reconnect) and while one server
// is killed with SIGKILL (its documents come back on another). Afterwards every client of a
// document holds the same state hash as the server and as a fresh replay from PostgreSQL, no
// acknowledged operation is lost, each document has one owner, and PostgreSQL's log is
// contiguous per document with epochs that never go down and every patch it names present.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "client_copy.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "pg_server.h"
#include "serve_process.h"
#include "store.h"
#include "test_support.h"
#include "wire.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using chameleon::test::ClientCopy;
using chameleon::test::PgServer;
using chameleon::test::TempDir;
using nlohmann::json;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

const std::string kBunny = std::string(CHAMELEON_MESH_DIR) + "/bunny-npm-lowres.obj";
const std::string kBin = std::string(CHAMELEON_BINARY_DIR) + "/chameleon";
constexpr int kDocs = 8, kPaintersPerDoc = 4;

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

std::string run(const std::string& cmd) {
  std::string out;
  if (FILE* p = ::popen(cmd.c_str(), "r")) {
    char buf[4096];
    size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
    ::pclose(p);
  }
  return out;
}

// nginx in front of some of the servers, from a folder of its own.
struct Nginx {
  fs::path dir;
  uint16_t port = 0;
  bool write(const std::vector<uint16_t>& backends) {
    std::ostringstream c;
    c << "worker_processes 1;\npid " << (dir / "nginx.pid").string() << ";\nerror_log " << (dir / "error.log").string()
      << " warn;\nevents { worker_connections 1024; }\nhttp {\n  access_log off;\n";
    for (const char* t : {"client_body", "proxy", "fastcgi", "uwsgi", "scgi"})
      c << "  " << t << "_temp_path " << (dir / t).string() << ";\n";
    c << "  client_max_body_size 300m;\n  client_body_buffer_size 64m;\n"
         "  map $uri $doc_of_path { ~^/api/documents/(?<d>[^/?]+) $d; default \"\"; }\n"
         "  map $arg_doc $doc_key { \"\" $doc_of_path; default $arg_doc; }\n"
         "  map $http_upgrade $connection_upgrade { default upgrade; \"\" close; }\n"
         "  upstream chameleon {\n    hash $doc_key consistent;\n";
    for (uint16_t b : backends) c << "    server 127.0.0.1:" << b << " max_fails=1 fail_timeout=30s;\n";
    c << "  }\n  server {\n    listen 127.0.0.1:" << port << ";\n    location / {\n"
         "      proxy_pass http://chameleon;\n      proxy_http_version 1.1;\n"
         "      proxy_set_header Upgrade $http_upgrade;\n      proxy_set_header Connection $connection_upgrade;\n"
         "      proxy_set_header Host $host;\n"
         "      proxy_read_timeout 3600s;\n      proxy_buffering off;\n"
         "      proxy_next_upstream error timeout;\n    }\n  }\n}\n";
    std::ofstream(dir / "nginx.conf") << c.str();
    return true;
  }
  std::string cmd(const std::string& extra = "") const {
    return "nginx -e " + (dir / "error.log").string() + " -p " + dir.string() + " -c " + (dir / "nginx.conf").string() +
           " " + extra + " 2>&1";
  }
};

struct Acked {
  uint64_t seq;
  std::string token;
};

struct PainterState {
  std::string doc, token;
  int acked = 0, moved = 0, dropped = 0, joins = 0;
  std::vector<Acked> acks;
  std::string server;     // from the latest welcome
  std::string final_hash, final_server_hash;
  std::vector<std::string> problems;
};

// One connection's deltas came in seq order, one after the other from its snapshot's seq.
void check_order(PainterState& st, const ClientCopy& copy, uint64_t snapshot_seq) {
  uint64_t want = snapshot_seq + 1;
  for (uint64_t s : copy.delta_seqs) {
    if (s != want) {
      st.problems.push_back("deltas out of order: seq " + std::to_string(s) + " where " + std::to_string(want) + " was due");
      return;
    }
    ++want;
  }
}

// Joins (retrying while the document moves or a server restarts) and returns the connection.
std::unique_ptr<WsClient> join(uint16_t port, PainterState& st, ClientCopy& copy) {
  for (int attempt = 0; attempt < 100; ++attempt) {
    std::string err;
    copy = ClientCopy{};
    auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + st.doc + "&user=" + st.token, &err);
    if (ws) {
      bool ok = true;
      while (!copy.have_snapshot) {
        auto m = ws->read(20s, &err);
        if (!m) {
          ok = false;
          break;
        }
        json j = copy.take(*m);
        if (j.is_object() && j.value("type", "") == "welcome") st.server = j.value("server", "");
      }
      if (ok) {
        ++st.joins;
        return ws;
      }
    }
    std::this_thread::sleep_for(100ms);
  }
  st.problems.push_back("could not join " + st.doc);
  return nullptr;
}

// Paints until `stop`, reconnecting whenever the connection closes ("moved", or a killed server).
void paint(uint16_t port, PainterState& st, int seed, const Camera& cam, std::atomic<bool>& stop,
           std::atomic<int>& total_acks, std::atomic<int>& done_painting, int painters) {
  std::mt19937 rng{uint32_t(seed)};
  std::uniform_real_distribution<float> x(220, 420), y(200, 330);
  ClientCopy copy;
  auto ws = join(port, st, copy);
  uint64_t snapshot_seq = copy.seq;
  int id = 0;
  while (ws && !stop.load()) {
    ++id;
    StrokeOp s;
    s.camera = cam;
    const glm::vec2 a(x(rng), y(rng)), b(x(rng), y(rng));
    for (int k = 0; k < 10; ++k) s.points.push_back(a + (b - a) * (float(k) / 9.0f));
    s.radius = 5;
    s.color = {uint8_t(rng()), uint8_t(rng()), uint8_t(rng()), 255};
    json req = {{"type", "op"}, {"id", id}, {"op", protocol::encode_operation(s)}};
    json reply;
    if (ws->send_text(req.dump())) {
      const auto end = std::chrono::steady_clock::now() + 20s;
      while (std::chrono::steady_clock::now() < end) {
        auto m = ws->read(5s);
        if (!m) break;
        json r = copy.take(*m);
        if (r.is_object() && r.contains("id") && r["id"] == id) {
          reply = r;
          break;
        }
      }
    }
    if (reply.is_object()) {
      if (reply.value("type", "") == "ack") {
        ++st.acked;
        total_acks.fetch_add(1);
        st.acks.push_back({reply.value("seq", uint64_t(0)), st.token});
      }
      continue;
    }
    // The connection ended: the document moved (4307) or its server died. Join again.
    if (ws->close_code() == 4307) ++st.moved; else ++st.dropped;
    check_order(st, copy, snapshot_seq);
    ws = join(port, st, copy);
    snapshot_seq = copy.seq;
  }
  // The end, once every painter has stopped: the server's hash beside this copy's.
  done_painting.fetch_add(1);
  for (int i = 0; i < 3000 && done_painting.load() < painters; ++i) std::this_thread::sleep_for(10ms);
  if (!ws) return;
  json req = {{"type", "hash"}, {"id", 999999}};
  for (int tries = 0; tries < 20 && st.final_server_hash.empty(); ++tries) {
    if (ws->send_text(req.dump())) {
      for (;;) {
        auto m = ws->read(10s);
        if (!m) break;
        json r = copy.take(*m);
        if (r.is_object() && r.value("type", "") == "hash") {
          st.final_server_hash = r.value("hash", "");
          st.final_hash = copy.hash();
          break;
        }
      }
    }
    if (st.final_server_hash.empty()) {
      check_order(st, copy, snapshot_seq);
      ws = join(port, st, copy);
      if (!ws) return;
      snapshot_seq = copy.seq;
    }
  }
  check_order(st, copy, snapshot_seq);
  for (const std::string& p : copy.problems) st.problems.push_back(p);
}

std::string psql(const std::string& db_uri, const std::string& sql) {
  return run("psql -At -F ' ' '" + db_uri + "' -c \"" + sql + "\"");
}

}  // namespace

TEST(Cluster, ThreeServersBehindNginxReshardAndSurviveAKill) {
  if (!fs::exists(kBin)) GTEST_SKIP() << kBin << " not built";
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string uri = pg.fresh_database("cluster");
  ASSERT_FALSE(uri.empty()) << pg.error();
  ASSERT_FALSE(run("command -v nginx").empty()) << "nginx is not installed (scripts/setup.sh installs nginx-light)";
  TempDir tmp("chameleon-cluster-");
  const fs::path blobs = tmp.path / "blobs", web = tmp.path / "web";
  fs::create_directories(web);
  std::ofstream(web / "index.html") << "<!doctype html><title>chameleon</title>";

  // Three servers on the one store.
  std::vector<chameleon::test::ServeProcess> srv(3);
  std::vector<std::string> names = {"s1", "s2", "s3"};
  auto start = [&](int i) {
    srv[i] = chameleon::test::start_serve(kBin, {"--data", uri, "--blobs", blobs.string(), "--web", web.string(),
                                                 "--server-name", names[i], "--lease-ms", "250",
                                                 "--ops-per-second", "1000", "--collect-every", "100000"},
                                          (tmp.path / (names[i] + ".log")).string());
    return srv[i].port != 0;
  };
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(start(i)) << slurp(tmp.path / (names[i] + ".log"));

  Nginx nx;
  nx.dir = tmp.path / "nginx";
  fs::create_directories(nx.dir);
  fs::permissions(nx.dir, fs::perms::all);
  nx.port = chameleon::test::free_loopback_port();
  ASSERT_NE(nx.port, 0);
  nx.write({srv[0].port, srv[1].port});
  {
    const std::string out = run(nx.cmd());
    ASSERT_TRUE(fs::exists(nx.dir / "nginx.pid")) << "nginx did not start: " << out << slurp(nx.dir / "error.log");
  }
  struct StopNginx {
    Nginx& n;
    ~StopNginx() { run(n.cmd("-s stop")); }
  } stop_nginx{nx};

  // 8 documents, uploaded through nginx.
  std::vector<std::string> docs;
  const std::string bunny = slurp(kBunny);
  for (int d = 0; d < kDocs; ++d) {
    std::string err;
    auto up = http_request("127.0.0.1", nx.port, "POST", "/api/documents?name=bunny.obj", bunny, {}, &err);
    ASSERT_TRUE(up) << err;
    ASSERT_EQ(up->status, 201) << up->body;
    docs.push_back(json::parse(up->body)["id"]);
  }
  auto lr = load_mesh_file(kBunny);
  ASSERT_TRUE(std::holds_alternative<Mesh>(lr));
  const Camera cam = *preset_view("front", mesh_bounds(std::get<Mesh>(lr)), 640, 480);

  std::atomic<bool> stop{false};
  std::atomic<int> total_acks{0}, done_painting{0};
  std::vector<PainterState> st(kDocs * kPaintersPerDoc);
  std::vector<std::thread> painters;
  for (int d = 0; d < kDocs; ++d)
    for (int p = 0; p < kPaintersPerDoc; ++p) {
      PainterState& s = st[d * kPaintersPerDoc + p];
      s.doc = docs[d];
      s.token = "painter-" + std::to_string(d) + "-" + std::to_string(p);
      painters.emplace_back(paint, nx.port, std::ref(s), d * 10 + p, std::cref(cam), std::ref(stop), std::ref(total_acks),
                            std::ref(done_painting), kDocs * kPaintersPerDoc);
    }
  auto wait_acks = [&](int more) {
    const int goal = total_acks.load() + more;
    const auto t0 = std::chrono::steady_clock::now();
    while (total_acks.load() < goal && std::chrono::steady_clock::now() - t0 < 30s) std::this_thread::sleep_for(10ms);
  };
  auto owners = [&] {
    std::map<std::string, std::string> o;
    for (const std::string& line : [&] {
           std::vector<std::string> ls;
           std::istringstream in(psql(uri, "SELECT id, owner FROM documents"));
           for (std::string l; std::getline(in, l);) ls.push_back(l);
           return ls;
         }()) {
      const auto sp = line.find(' ');
      if (sp != std::string::npos) o[line.substr(0, sp)] = line.substr(sp + 1);
    }
    return o;
  };
  wait_acks(300);
  const auto owners_before = owners();

  // Reshard: nginx onto all three servers, reloaded while painting. Old connections stay on
  // their old owners until a client of the same document arrives through the new routing (a
  // watcher per document): then the new owner takes over and the old one is fenced.
  auto reshard = [&](const std::vector<uint16_t>& backends) {
    nx.write(backends);
    run(nx.cmd("-s reload"));
    std::this_thread::sleep_for(300ms);
    for (const std::string& d : docs) {
      PainterState w;
      w.doc = d;
      w.token = "watcher";
      ClientCopy c;
      auto ws = join(nx.port, w, c);
      EXPECT_TRUE(ws) << "a watcher could not join " << d;
    }
    wait_acks(300);
  };
  auto moved_since = [&](const std::map<std::string, std::string>& before) {
    int n = 0;
    for (const auto& [d, o] : owners()) n += before.count(d) && before.at(d) != o;
    return n;
  };
  reshard({srv[0].port, srv[1].port, srv[2].port});
  int moved_by_reload = moved_since(owners_before);
  if (moved_by_reload == 0) {
    // The ring gave the third server none of the 8 ids (about 4 % of runs): reshard again without
    // the server that holds the most, so that documents do move.
    std::map<std::string, int> n;
    for (const auto& [d, o] : owners_before) ++n[o];
    const int busiest = n[names[0]] >= n[names[1]] ? 0 : 1;
    const auto before_second = owners();
    reshard({srv[1 - busiest].port, srv[2].port});
    moved_by_reload = moved_since(before_second);
  }
  const auto owners_after_reload = owners();

  // Kill -9 the server that owns the most documents, while painting.
  std::map<std::string, int> held;
  for (const auto& [d, o] : owners_after_reload) ++held[o];
  int victim = 0;
  for (int i = 0; i < 3; ++i)
    if (held[names[i]] > held[names[victim]]) victim = i;
  ASSERT_EQ(::kill(srv[victim].pid, SIGKILL), 0);
  EXPECT_EQ(chameleon::test::wait_exit(srv[victim].pid), 128 + SIGKILL);
  wait_acks(300);
  stop = true;
  for (auto& t : painters) t.join();
  const auto owners_end = owners();

  // Every client's copy equals its server's hash; every client of a document ends on the same
  // server, the one PostgreSQL names as the owner.
  int acked = 0, moved = 0, dropped = 0;
  std::map<std::string, std::set<std::string>> hashes, servers;
  for (const PainterState& s : st) {
    for (const std::string& p : s.problems) ADD_FAILURE() << s.token << ": " << p;
    EXPECT_FALSE(s.final_server_hash.empty()) << s.token << " got no final hash";
    EXPECT_EQ(s.final_hash, s.final_server_hash) << s.token << ": the client's copy differs from the server";
    hashes[s.doc].insert(s.final_server_hash);
    servers[s.doc].insert(s.server);
    acked += s.acked;
    moved += s.moved;
    dropped += s.dropped;
  }
  std::string err;
  store::StoreOptions so;
  so.blobs = blobs.string();
  auto store = store::Store::open(uri, so, &err);
  ASSERT_TRUE(store) << err;
  for (const std::string& d : docs) {
    EXPECT_EQ(hashes[d].size(), 1u) << d << ": clients of one document disagree";
    EXPECT_EQ(servers[d].size(), 1u) << d << ": clients of one document on several servers";
    EXPECT_EQ(*servers[d].begin(), owners_end.at(d)) << d << ": its clients are not on the owner PostgreSQL names";
    EXPECT_NE(owners_end.at(d), names[victim]) << d << " is still owned by the killed server";
    // A fresh replay from PostgreSQL gives the hash the clients hold.
    auto sd = store->load(d, &err);
    ASSERT_TRUE(sd) << err;
    EXPECT_TRUE(sd->placeholders.empty()) << d << ": a delta names a patch that is not stored";
    auto r = store::restore_document(*sd, chameleon::test::renderer());
    ASSERT_TRUE(std::holds_alternative<std::unique_ptr<Document>>(r)) << std::get<std::string>(r);
    EXPECT_EQ(protocol::hash_hex(std::get<std::unique_ptr<Document>>(r)->state_hash()), *hashes[d].begin())
        << d << ": the replay from PostgreSQL differs from the clients";
  }
  // No acknowledged operation lost: each is in the log at its seq, by its painter.
  std::map<std::pair<std::string, uint64_t>, std::string> by_seq;  // (doc, seq) -> token
  {
    std::istringstream in(psql(uri,
                               "SELECT d.doc, d.seq, u.token FROM deltas d JOIN users u ON u.doc = d.doc AND u.user_id = d.user_id"));
    std::string doc, token;
    uint64_t seq;
    while (in >> doc >> seq >> token) by_seq[{doc, seq}] = token;
  }
  for (const PainterState& s : st)
    for (const Acked& a : s.acks) {
      auto it = by_seq.find({s.doc, a.seq});
      EXPECT_TRUE(it != by_seq.end() && it->second == a.token)
          << s.token << ": acknowledged seq " << a.seq << " of " << s.doc << " is not its operation in PostgreSQL";
    }
  // The log: seq contiguous from 1 per document, epochs never going down along it.
  {
    std::istringstream in(psql(uri, "SELECT doc, seq, epoch FROM deltas ORDER BY doc, seq"));
    std::string doc, last_doc;
    uint64_t seq, epoch, last_seq = 0, last_epoch = 0;
    while (in >> doc >> seq >> epoch) {
      if (doc != last_doc) last_doc = doc, last_seq = 0, last_epoch = 0;
      EXPECT_EQ(seq, last_seq + 1) << doc << ": the log jumps";
      EXPECT_GE(epoch, last_epoch) << doc << ": epoch goes down at seq " << seq;
      last_seq = seq;
      last_epoch = epoch;
    }
  }
  int fenced = 0;  // appends a stale owner tried and PostgreSQL refused
  for (const std::string& n : names) {
    const std::string log = slurp(tmp.path / (n + ".log"));
    for (size_t at = 0; (at = log.find("moved to another server", at)) != std::string::npos; ++at) ++fenced;
  }
  std::printf("cluster: %d documents x %d painters, %d operations acknowledged; nginx reload moved %d documents "
              "(clients closed with \"moved\": %d; fenced appends: %d), SIGKILL of %s (%d documents) dropped %d "
              "connections\n",
              kDocs, kPaintersPerDoc, acked, moved_by_reload, moved, fenced, names[victim].c_str(), held[names[victim]],
              dropped);
  EXPECT_GT(held[names[victim]], 0);
  EXPECT_GE(acked, 900);
  EXPECT_GT(moved_by_reload, 0) << "no document moved when nginx was resharded";
  EXPECT_GT(moved, 0) << "documents moved but no client was told";
  for (int i = 0; i < 3; ++i) {
    if (i == victim) continue;
    EXPECT_EQ(chameleon::test::stop_serve(srv[i]), 0) << slurp(tmp.path / (names[i] + ".log"));
  }
}
