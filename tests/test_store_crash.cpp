// Crash safety of `chameleon serve --data` (the SQLite store): the real binary, 8 painting
// clients, SIGKILL mid-run, restart; every acknowledged operation is there and the state hash is
// the one the clients saw. A corrupt or truncated database makes the server refuse to start with
// a message naming the file.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "png_codec.h"
#include "wire.h"
#include "test_support.h"
#include "client_copy.h"
#include "serve_process.h"
#include "ws_client.h"

using namespace chameleon;
using chameleon::test::TempDir;
using namespace chameleon::net;
using namespace chameleon::protocol;
using nlohmann::json;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

const std::string kBunny = std::string(CHAMELEON_MESH_DIR) + "/bunny-npm-lowres.obj";
const std::string kBin = std::string(CHAMELEON_BINARY_DIR) + "/chameleon";
constexpr int kPainters = 8;

using chameleon::test::wait_exit;
using Server = chameleon::test::ServeProcess;

// `chameleon serve --data DATA` (collecting every 40 operations, so that restarts also read
// compacted logs); stderr goes to `log`.
Server start(const fs::path& data, const fs::path& web, const fs::path& log, std::vector<std::string> extra = {}) {
  std::vector<std::string> args = {"--data", data.string(), "--web", web.string(), "--ops-per-second", "1000",
                                   "--collect-every", "40"};
  args.insert(args.end(), extra.begin(), extra.end());
  return chameleon::test::start_serve(kBin, args, log.string());
}

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

// A client's copy of the document, from the snapshot and every delta (tests/support).
using Copy = chameleon::test::ClientCopy;

std::unique_ptr<WsClient> join(uint16_t port, const std::string& doc, const std::string& token, Copy& copy,
                               json* welcome = nullptr) {
  std::string err;
  auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + doc + (token.empty() ? "" : "&user=" + token), &err);
  if (!ws) {
    ADD_FAILURE() << err;
    return nullptr;
  }
  while (!copy.have_snapshot) {
    auto m = ws->read(30s, &err);
    if (!m) {
      ADD_FAILURE() << "no snapshot: " << err;
      return nullptr;
    }
    json j = copy.take(*m);
    if (welcome && j.is_object() && j.value("type", "") == "welcome") *welcome = j;
  }
  return ws;
}

// Sends a request and reads (applying deltas) until its reply.
json request(WsClient& ws, Copy& copy, json j, int id, std::chrono::milliseconds timeout = 30s) {
  j["id"] = id;
  if (!ws.send_text(j.dump())) return nullptr;
  const auto end = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - std::chrono::steady_clock::now());
    if (left <= 0ms) return nullptr;
    auto m = ws.read(left);
    if (!m) return nullptr;
    json r = copy.take(*m);
    if (r.is_object() && r.contains("id") && r["id"] == id) return r;
  }
}

struct PainterResult {
  uint64_t last_acked = 0;
  int acked = 0, refused = 0;
  bool connected = false;
};

// Paints until the connection drops or `stop`: strokes, and every 6th an undo.
void paint(uint16_t port, std::string doc, std::string token, int seed, const Camera& cam,
           std::atomic<bool>& stop, std::atomic<int>& total_acks, PainterResult& out) {
  Copy copy;
  auto ws = join(port, doc, token, copy);
  if (!ws) return;
  out.connected = true;
  std::mt19937 rng{uint32_t(seed)};
  std::uniform_real_distribution<float> x(220, 420), y(200, 330);
  for (int n = 1; !stop.load(); ++n) {
    json op;
    if (n % 6 == 0) {
      op = {{"op", "undo"}};
    } else {
      StrokeOp s;
      s.camera = cam;
      const glm::vec2 a(x(rng), y(rng)), b(x(rng), y(rng));
      for (int k = 0; k < 12; ++k) s.points.push_back(a + (b - a) * (float(k) / 11.0f));
      s.radius = 6;
      s.color = {uint8_t(rng()), uint8_t(rng()), uint8_t(rng()), 255};
      op = protocol::encode_operation(s);
    }
    json r = request(*ws, copy, {{"type", "op"}, {"op", op}}, n, 20s);
    if (r.is_null()) return;  // the server is gone
    if (r.value("type", "") == "ack") {
      out.last_acked = std::max(out.last_acked, r.value("seq", uint64_t(0)));
      ++out.acked;
      total_acks.fetch_add(1);
    } else {
      ++out.refused;
    }
  }
}


// A web root with an index page, as `chameleon serve --web` needs.
void with_web(const TempDir& tmp) {
  fs::create_directories(tmp.path / "web");
  std::ofstream(tmp.path / "web" / "index.html") << "<!doctype html><title>chameleon</title>";
}

}  // namespace

TEST(StoreCrash, SigkillMidRunLosesNoAcknowledgedOperation) {
  if (!fs::exists(kBin)) GTEST_SKIP() << kBin << " not built";
  TempDir tmp("chameleon-crash-");
  const fs::path data = tmp.path / "data", web = tmp.path / "web", log = tmp.path / "serve.log";
  with_web(tmp);
  auto lr = load_mesh_file(kBunny);
  ASSERT_TRUE(std::holds_alternative<Mesh>(lr));
  const Camera cam = *preset_view("front", mesh_bounds(std::get<Mesh>(lr)), 640, 480);

  Server srv = start(data, web, log);
  ASSERT_NE(srv.port, 0) << slurp(log);
  std::string err;
  auto up = http_request("127.0.0.1", srv.port, "POST", "/api/documents?name=bunny.obj", slurp(kBunny), {}, &err);
  ASSERT_TRUE(up) << err;
  ASSERT_EQ(up->status, 201) << up->body;
  const std::string doc = json::parse(up->body)["id"];

  // Rounds 0 and 1 kill with requests in flight; round 2 lets the painters finish their last
  // request first (still SIGKILL, no clean shutdown), so the restored hash can be compared with
  // the one the clients computed at exactly that seq.
  for (int round = 0; round < 3; ++round) {
    const bool quiesced = round == 2;
    // A watcher keeps a copy and its hash at every seq it saw (a delta goes out only after its
    // commit, so everything it saw must come back).
    std::atomic<bool> stop{false};
    std::atomic<int> total_acks{0};
    std::map<uint64_t, std::string> watched;  // seq -> hash after it
    std::mutex watched_mu;
    std::thread watcher([&] {
      Copy copy;
      auto ws = join(srv.port, doc, "", copy);
      if (!ws) return;
      {
        std::lock_guard l(watched_mu);
        watched[copy.seq] = copy.hash();
      }
      for (;;) {
        auto m = ws->read(20s);
        if (!m) return;
        json j = copy.take(*m);
        if (j.is_object() && j.value("type", "") == "delta") {
          std::lock_guard l(watched_mu);
          watched[copy.seq] = copy.hash();
        }
      }
    });
    std::vector<PainterResult> res(kPainters);
    std::vector<std::thread> painters;
    for (int i = 0; i < kPainters; ++i)
      painters.emplace_back(paint, srv.port, doc, "painter" + std::to_string(i), round * 100 + i, std::cref(cam),
                            std::ref(stop), std::ref(total_acks), std::ref(res[i]));
    // Kill mid-run: once the painters are well under way, with requests in flight.
    const auto t0 = std::chrono::steady_clock::now();
    while (total_acks.load() < 120 + round * 40 && std::chrono::steady_clock::now() - t0 < 60s)
      std::this_thread::sleep_for(5ms);
    if (quiesced) {
      stop = true;
      for (auto& t : painters) t.join();
      uint64_t want = 0;
      for (const PainterResult& r : res) want = std::max(want, r.last_acked);
      for (int i = 0; i < 500; ++i) {
        {
          std::lock_guard l(watched_mu);
          if (!watched.empty() && watched.rbegin()->first >= want) break;
        }
        std::this_thread::sleep_for(10ms);
      }
    }
    ASSERT_EQ(::kill(srv.pid, SIGKILL), 0);
    EXPECT_EQ(wait_exit(srv.pid), 128 + SIGKILL);
    if (!quiesced)
      for (auto& t : painters) t.join();
    watcher.join();

    uint64_t max_acked = 0;
    int acked = 0;
    for (int i = 0; i < kPainters; ++i) {
      EXPECT_TRUE(res[i].connected) << "painter " << i;
      max_acked = std::max(max_acked, res[i].last_acked);
      acked += res[i].acked;
    }
    ASSERT_FALSE(watched.empty());
    const uint64_t watched_last = watched.rbegin()->first;

    srv = start(data, web, log);
    ASSERT_NE(srv.port, 0) << "the server did not restart after SIGKILL:\n" << slurp(log);
    Copy copy;
    json welcome;
    auto ws = join(srv.port, doc, "", copy, &welcome);
    ASSERT_TRUE(ws);
    const uint64_t found = welcome.value("seq", uint64_t(0));
    json h = request(*ws, copy, {{"type", "hash"}}, 1);
    ASSERT_EQ(h.value("type", ""), "hash") << h.dump();
    std::printf("round %d%s: %d operations acknowledged (highest seq %llu), watcher saw up to seq %llu; "
                "after SIGKILL + restart the document is at seq %llu, hash %s\n",
                round, quiesced ? " (painters idle at the kill)" : "", acked, (unsigned long long)max_acked, (unsigned long long)watched_last,
                (unsigned long long)found, h.value("hash", "").c_str());
    for (int i = 0; i < kPainters; ++i)
      EXPECT_GE(found, res[i].last_acked) << "painter " << i << " lost an acknowledged operation";
    EXPECT_GE(found, watched_last) << "a delta that went out before the kill is gone";
    EXPECT_GE(acked, 100);
    // The restored state is exactly the one the clients saw at that seq.
    EXPECT_EQ(copy.hash(), h.value("hash", "")) << "the snapshot does not match the server's hash";
    EXPECT_EQ(h.value("seq", uint64_t(0)), found);
    if (quiesced) {
      EXPECT_EQ(found, watched_last);
    }
    if (watched.count(found)) {
      EXPECT_EQ(watched[found], h.value("hash", "")) << "state at seq " << found << " differs after the restart";
    } else {
      // Committed but killed before it went out: allowed (nobody was told), at most one in-flight
      // operation per painter.
      EXPECT_LE(found - watched_last, uint64_t(kPainters));
      std::printf("  (seq %llu..%llu were committed but not yet broadcast at the kill)\n",
                  (unsigned long long)watched_last + 1, (unsigned long long)found);
    }
    // Undo history per user token survived: painter0 can undo one of its own operations.
    {
      Copy c0;
      auto w0 = join(srv.port, doc, "painter0", c0);
      ASSERT_TRUE(w0);
      json u = request(*w0, c0, {{"type", "op"}, {"op", {{"op", "undo"}}}}, 7);
      EXPECT_EQ(u.value("type", ""), "ack") << u.dump();
    }
  }
  // A clean stop afterwards, and the database is still good.
  ::kill(srv.pid, SIGTERM);
  EXPECT_EQ(wait_exit(srv.pid), 0) << slurp(log);
}

TEST(StoreCrash, CorruptOrTruncatedDatabaseStopsTheServerWithTheReason) {
  if (!fs::exists(kBin)) GTEST_SKIP() << kBin << " not built";
  TempDir tmp("chameleon-crash-");
  const fs::path data = tmp.path / "data", web = tmp.path / "web";
  with_web(tmp);
  // A real database with a document in it.
  std::string doc_id;
  {
    Server srv = start(data, web, tmp.path / "ok.log");
    ASSERT_NE(srv.port, 0) << slurp(tmp.path / "ok.log");
    std::string err;
    auto up = http_request("127.0.0.1", srv.port, "POST", "/api/documents?name=bunny.obj", slurp(kBunny), {}, &err);
    ASSERT_TRUE(up && up->status == 201) << err;
    // One stroke, so that there are a delta and live patches to lose.
    auto lr = load_mesh_file(kBunny);
    ASSERT_TRUE(std::holds_alternative<Mesh>(lr));
    StrokeOp st;
    st.camera = *preset_view("front", mesh_bounds(std::get<Mesh>(lr)), 640, 480);
    for (int k = 0; k < 20; ++k) st.points.push_back({260.0f + 6.0f * float(k), 260.0f});
    st.radius = 10;
    st.color = {255, 0, 0, 255};
    Copy copy;
    doc_id = json::parse(up->body)["id"];
    auto ws = join(srv.port, doc_id, "", copy);
    ASSERT_TRUE(ws);
    json r = request(*ws, copy, {{"type", "op"}, {"op", protocol::encode_operation(st)}}, 1);
    ASSERT_EQ(r.value("type", ""), "ack") << r.dump();
    ws.reset();
    ::kill(srv.pid, SIGTERM);
    ASSERT_EQ(wait_exit(srv.pid), 0);
  }
  const fs::path db = data / "chameleon.db";
  ASSERT_TRUE(fs::exists(db));
  const std::string good = slurp(db);
  ASSERT_GT(good.size(), 4096u);
  auto refused = [&](const std::string& what, const std::string& expect) {
    const fs::path log = tmp.path / (what + ".log");
    Server srv = start(data, web, log, {"--check-at-start"});
    EXPECT_EQ(srv.port, 0) << what << ": the server started on a bad database";
    const int rc = wait_exit(srv.pid);
    const std::string msg = slurp(log);
    std::printf("%s: exit %d: %s", what.c_str(), rc, msg.c_str());
    EXPECT_NE(rc, 0) << what;
    EXPECT_NE(msg.find("chameleon.db"), std::string::npos) << what << ": " << msg;
    EXPECT_NE(msg.find(expect), std::string::npos) << what << ": " << msg;
  };
  auto edit = [&](const char* sql) {
    sqlite3* h = nullptr;
    ASSERT_EQ(sqlite3_open(db.c_str(), &h), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(h, sql, nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(h);
    sqlite3_close(h);
  };
  auto put_back = [&] {
    std::ofstream(db, std::ios::binary | std::ios::trunc) << good;
    fs::remove(data / "chameleon.db-wal");
    fs::remove(data / "chameleon.db-shm");
  };
  // A sound database whose document cannot be rebuilt: a patch in use is gone, or a delta.
  // With --check-at-start the server does not start; by default it starts (loading documents
  // when first opened) and refuses that document, with the reason, while serving the others.
  auto refused_when_opened = [&](const std::string& what, const std::string& expect) {
    const fs::path log = tmp.path / (what + "-lazy.log");
    Server srv = start(data, web, log);
    ASSERT_NE(srv.port, 0) << what << ": " << slurp(log);
    std::string err;
    auto r = http_request("127.0.0.1", srv.port, "GET", "/api/documents/" + doc_id, {}, {}, &err);
    ASSERT_TRUE(r) << err;
    EXPECT_EQ(r->status, 500) << what << ": " << r->body;
    EXPECT_NE(r->body.find(expect), std::string::npos) << what << ": " << r->body;
    auto other = http_request("127.0.0.1", srv.port, "POST", "/api/documents?name=bunny.obj", slurp(kBunny), {}, &err);
    ASSERT_TRUE(other) << err;
    EXPECT_EQ(other->status, 201) << other->body;
    ::kill(srv.pid, SIGTERM);
    EXPECT_EQ(wait_exit(srv.pid), 0);
  };
  edit("DELETE FROM patches");
  refused("lost-patch", "still on a face");
  refused_when_opened("lost-patch", "still on a face");
  put_back();
  edit("DELETE FROM deltas WHERE seq = 1");
  refused("lost-delta", "deltas lost");
  refused_when_opened("lost-delta", "deltas lost");
  put_back();
  // A delta whose faces were emptied (or otherwise changed) is found by its checksum, not
  // replayed into another picture.
  edit("UPDATE deltas SET faces = X'' WHERE seq = 1");
  refused("emptied-faces", "damaged: its faces do not match their checksum");
  refused_when_opened("emptied-faces", "damaged: its faces do not match their checksum");
  put_back();
  edit("UPDATE deltas SET user = user + 1 WHERE seq = 1");
  refused_when_opened("changed-user", "damaged: its data does not match its checksum");
  put_back();
  // Truncated to half.
  fs::remove(data / "chameleon.db-wal");
  fs::remove(data / "chameleon.db-shm");
  fs::resize_file(db, good.size() / 2);
  refused("truncated", "truncated");
  // Not a database at all.
  {
    std::ofstream f(db, std::ios::binary | std::ios::trunc);
    std::mt19937 rng(3);
    for (size_t i = 0; i < good.size(); ++i) f.put(char(rng()));
  }
  refused("garbage", "not a SQLite database");
  // Empty.
  { std::ofstream f(db, std::ios::binary | std::ios::trunc); }
  refused("empty", "empty");
}

namespace {
std::string upload(uint16_t port, const std::string& name) {
  std::string err;
  auto up = http_request("127.0.0.1", port, "POST", "/api/documents?name=" + name, slurp(kBunny), {}, &err);
  EXPECT_TRUE(up) << err;
  if (!up || up->status != 201) return {};
  return json::parse(up->body)["id"];
}
int status_of(uint16_t port, const std::string& method, const std::string& target, const std::string& body = {}) {
  std::string err;
  auto r = http_request("127.0.0.1", port, method, target, body, {}, &err);
  return r ? r->status : 0;
}
}  // namespace

// Acknowledged means stored, for what is no operation too (PROTOCOL.md §9.1): a SIGKILL right
// after the answer to a rename, a settings change or a deletion keeps what was answered.
TEST(StoreCrash, RenamesSettingsAndDeletionsAnsweredBeforeAKillAreKept) {
  if (!fs::exists(kBin)) GTEST_SKIP() << kBin << " not built";
  TempDir tmp("chameleon-crash-");
  const fs::path data = tmp.path / "data", web = tmp.path / "web", log = tmp.path / "serve.log";
  with_web(tmp);
  Server srv = start(data, web, log);
  ASSERT_NE(srv.port, 0) << slurp(log);
  std::vector<std::string> docs;
  for (int i = 0; i < 4; ++i) docs.push_back(upload(srv.port, "bunny.obj"));
  for (const auto& d : docs) ASSERT_FALSE(d.empty());
  for (int round = 0; round < 4; ++round) {
    const std::string& doc = docs[size_t(round)];
    const std::string name = "round " + std::to_string(round);
    if (round % 2 == 0) {
      // A rename, then at once a deletion of the next round's neighbour... the kill follows the
      // last answer immediately.
      ASSERT_EQ(status_of(srv.port, "PATCH", "/api/documents/" + doc, json{{"name", name}}.dump()), 200);
    } else {
      // A settings change over the session, then a deletion over HTTP.
      Copy copy;
      auto ws = join(srv.port, doc, "", copy);
      ASSERT_TRUE(ws);
      json r = request(*ws, copy, {{"type", "settings"}, {"up", "z"}}, 1);
      ASSERT_EQ(r.value("type", ""), "ack") << r.dump();
      ASSERT_EQ(status_of(srv.port, "DELETE", "/api/documents/" + doc), 204);
    }
    ASSERT_EQ(::kill(srv.pid, SIGKILL), 0);
    EXPECT_EQ(wait_exit(srv.pid), 128 + SIGKILL);
    srv = start(data, web, log);
    ASSERT_NE(srv.port, 0) << slurp(log);
    std::string err;
    auto info = http_request("127.0.0.1", srv.port, "GET", "/api/documents/" + doc, {}, {}, &err);
    ASSERT_TRUE(info) << err;
    if (round % 2 == 0) {
      ASSERT_EQ(info->status, 200);
      EXPECT_EQ(json::parse(info->body).value("name", ""), name) << "an answered rename came back undone";
    } else {
      EXPECT_EQ(info->status, 404) << "a document answered as deleted came back";
    }
  }
  ::kill(srv.pid, SIGTERM);
  EXPECT_EQ(wait_exit(srv.pid), 0) << slurp(log);
}

// A full disk (here: a file-size limit of one byte on the running server) is a refusal, not a
// crash loop: the operation that could not be stored is not acknowledged, its document comes
// back as last committed, every later write gets "unavailable" while reads go on, and once the
// disk takes writes again the server resumes by itself, having lost nothing it acknowledged.
TEST(StoreCrash, AFullDiskRefusesWritesKeepsServingAndResumesByItself) {
  if (!fs::exists(kBin)) GTEST_SKIP() << kBin << " not built";
  TempDir tmp("chameleon-crash-");
  const fs::path data = tmp.path / "data", web = tmp.path / "web", log = tmp.path / "serve.log";
  with_web(tmp);
  auto lr = load_mesh_file(kBunny);
  ASSERT_TRUE(std::holds_alternative<Mesh>(lr));
  const Camera cam = *preset_view("front", mesh_bounds(std::get<Mesh>(lr)), 640, 480);
  auto stroke = [&](float y) {
    StrokeOp s;
    s.camera = cam;
    for (int k = 0; k < 12; ++k) s.points.push_back({250.0f + 12.0f * float(k), y});
    s.radius = 6;
    s.color = {200, 30, 30, 255};
    return json{{"type", "op"}, {"op", protocol::encode_operation(s)}};
  };
  Server srv = start(data, web, log);
  ASSERT_NE(srv.port, 0) << slurp(log);
  const std::string doc = upload(srv.port, "bunny.obj");
  ASSERT_FALSE(doc.empty());
  Copy copy;
  auto ws = join(srv.port, doc, "painter", copy);
  ASSERT_TRUE(ws);
  for (int i = 0; i < 3; ++i) ASSERT_EQ(request(*ws, copy, stroke(220.0f + 10.0f * float(i)), 10 + i).value("type", ""), "ack");
  const std::string committed = request(*ws, copy, {{"type", "hash"}}, 20).value("hash", "");

  // The disk fills.
  // Only the soft limit moves (raising a hard one needs a capability a container may not give).
  rlimit was{};
  ASSERT_EQ(::prlimit(srv.pid, RLIMIT_FSIZE, nullptr, &was), 0) << std::strerror(errno);
  rlimit one{1, was.rlim_max};
  ASSERT_EQ(::prlimit(srv.pid, RLIMIT_FSIZE, &one, nullptr), 0) << std::strerror(errno);
  // The next stroke cannot be stored: no ack; the connection is closed with 1013.
  json r = request(*ws, copy, stroke(270.0f), 30, 20s);
  EXPECT_TRUE(r.is_null() || r.value("type", "") != "ack") << r.dump();
  EXPECT_EQ(ws->close_code(), 1013);
  // Reconnecting shows the document as committed; writes are refused with the reason, reads work.
  Copy again;
  ws = join(srv.port, doc, "painter", again);
  ASSERT_TRUE(ws);
  EXPECT_EQ(request(*ws, again, {{"type", "hash"}}, 40).value("hash", ""), committed);
  json refused = request(*ws, again, stroke(280.0f), 41);
  EXPECT_EQ(refused.value("code", ""), "unavailable") << refused.dump();
  EXPECT_EQ(status_of(srv.port, "POST", "/api/documents?name=bunny.obj", slurp(kBunny)), 503);
  EXPECT_EQ(status_of(srv.port, "PATCH", "/api/documents/" + doc, R"({"name":"x"})"), 503);
  EXPECT_EQ(status_of(srv.port, "DELETE", "/api/documents/" + doc), 503);
  EXPECT_EQ(status_of(srv.port, "GET", "/api/documents/" + doc), 200);
  EXPECT_EQ(::kill(srv.pid, 0), 0) << "the server stopped";

  // Space again: within a few probe intervals the same request is acknowledged.
  ASSERT_EQ(::prlimit(srv.pid, RLIMIT_FSIZE, &was, nullptr), 0) << std::strerror(errno);
  bool acked = false;
  for (int i = 0; i < 40 && !acked; ++i) {
    json a = request(*ws, again, stroke(280.0f), 50 + i);
    acked = a.value("type", "") == "ack";
    if (!acked) std::this_thread::sleep_for(250ms);
  }
  EXPECT_TRUE(acked) << slurp(log);
  const std::string after = request(*ws, again, {{"type", "hash"}}, 100).value("hash", "");
  ws.reset();
  // Nothing acknowledged was lost: a restart shows exactly that.
  ::kill(srv.pid, SIGTERM);
  EXPECT_EQ(wait_exit(srv.pid), 0) << slurp(log);
  srv = start(data, web, log);
  ASSERT_NE(srv.port, 0) << slurp(log);
  Copy restarted;
  ws = join(srv.port, doc, "", restarted);
  ASSERT_TRUE(ws);
  EXPECT_EQ(request(*ws, restarted, {{"type", "hash"}}, 1).value("hash", ""), after);
  ws.reset();
  ::kill(srv.pid, SIGTERM);
  EXPECT_EQ(wait_exit(srv.pid), 0) << slurp(log);
}
