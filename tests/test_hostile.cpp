// Hostile input and access (PROTOCOL.md §7, §9; docs/deploy.md "On a network: what the server
// refuses"): the JSONTestSuite corpus sent as session messages, malformed WebSocket frames over a
// raw socket, oversized messages, uploads and headers, the Origin check and document ids that look
// like paths.
//
// One in-process server (with --data, so that nothing but the store ever touches the disk) on an
// ephemeral port for the whole binary. Good clients use the blocking Beast client (ws_client.h);
// bad ones are raw POSIX sockets, so this file has no Beast in it.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include "egl_renderer.h"
#include "camera.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "server.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using namespace chameleon::protocol;
using namespace chameleon::service;
using nlohmann::json;
namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

namespace {

const std::string kBunny = std::string(CHAMELEON_MESH_DIR) + "/bunny-npm-lowres.obj";
const std::string kCorpus = std::string(CHAMELEON_SOURCE_DIR) + "/../shared/json-test-suite/test_parsing";

struct Env {
  std::unique_ptr<Server> server;
  fs::path root;  // root/data is the server's --data; nothing else may appear under root
  uint16_t port = 0;
  Mesh mesh;
};
Env* g_env = nullptr;

ServerOptions base_options() {
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  o.hub.limits.ops_per_second = 1000;  // the corpus sends many requests quickly
  return o;
}

class HostileEnvironment : public ::testing::Environment {
 public:
  void SetUp() override {
    g_env = new Env();
    g_env->root = fs::temp_directory_path() / ("chameleon-hostile-" + std::to_string(::getpid()));
    fs::remove_all(g_env->root);
    fs::create_directories(g_env->root / "data");
    ServerOptions o = base_options();
    o.sample_path = kBunny;
    o.hub.data_dir = (g_env->root / "data").string();
    std::string err;
    g_env->server = Server::create(o, &err);
    ASSERT_TRUE(g_env->server) << err;
    g_env->server->start();
    g_env->port = g_env->server->port();
    auto m = load_mesh_file(kBunny);
    ASSERT_TRUE(std::holds_alternative<Mesh>(m));
    g_env->mesh = std::get<Mesh>(std::move(m));
  }
  void TearDown() override {
    if (!g_env) return;
    g_env->server.reset();
    std::error_code ec;
    fs::remove_all(g_env->root, ec);
    delete g_env;
    g_env = nullptr;
  }
};
const auto* const kEnv = ::testing::AddGlobalTestEnvironment(new HostileEnvironment);

std::string read_all(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

bool valid_utf8(std::string_view s) {  // RFC 3629: no overlongs, no surrogates, <= U+10FFFF
  size_t i = 0;
  while (i < s.size()) {
    const unsigned char c = s[i];
    if (c < 0x80) {
      ++i;
      continue;
    }
    size_t n;
    uint32_t cp;
    if ((c >> 5) == 6) n = 2, cp = c & 0x1f;
    else if ((c >> 4) == 14) n = 3, cp = c & 0x0f;
    else if ((c >> 3) == 30) n = 4, cp = c & 0x07;
    else return false;
    if (i + n > s.size()) return false;
    for (size_t k = 1; k < n; ++k) {
      const unsigned char d = s[i + k];
      if ((d >> 6) != 2) return false;
      cp = cp << 6 | (d & 0x3f);
    }
    if ((n == 2 && cp < 0x80) || (n == 3 && cp < 0x800) || (n == 4 && cp < 0x10000) || cp > 0x10ffff ||
        (cp >= 0xd800 && cp <= 0xdfff))
      return false;
    i += n;
  }
  return true;
}

HttpResult http(const std::string& method, const std::string& target, std::string body = {},
                std::map<std::string, std::string> headers = {}) {
  std::string err;
  auto r = http_request("127.0.0.1", g_env->port, method, target, std::move(body), headers, &err);
  EXPECT_TRUE(r) << method << " " << target << ": " << err;
  return r ? *r : HttpResult{};
}

std::string upload_bunny() {
  HttpResult r = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny));
  EXPECT_EQ(r.status, 201) << r.body;
  auto j = json::parse(r.body, nullptr, false);
  return j.is_object() ? j.value("id", "") : "";
}

json stroke_op(float dx = 0, const std::string& color = "#ff3300") {
  auto cam = preset_view("front", mesh_bounds(g_env->mesh), 640, 480);
  EXPECT_TRUE(cam);
  json pts = json::array();
  for (int i = 0; i < 20; ++i) pts.push_back({280.0f + dx + 4.0f * float(i), 220.0f + float(i)});
  return {{"op", "stroke"}, {"camera", protocol::encode_camera(*cam)}, {"points", pts}, {"radius", 6},
          {"color", color}};
}

// A good client: the Beast client plus request ids and "read until".
struct Client {
  std::unique_ptr<WsClient> ws;
  int next_id = 1;
  bool closed = false;
  uint16_t close_code = 0;
  std::string last_error;

  static std::unique_ptr<Client> join(const std::string& doc, uint16_t port = 0) {
    auto c = std::make_unique<Client>();
    std::string err;
    c->ws = WsClient::connect("127.0.0.1", port ? port : g_env->port, "/ws?doc=" + doc, &err);
    EXPECT_TRUE(c->ws) << doc << ": " << err;
    if (!c->ws) c->closed = true;
    return c;
  }

  // Reads until a text message satisfies pred (returned) or the connection ends / times out
  // (null; `closed` and `close_code` say which). `seen` collects the text messages before it.
  json until(const std::function<bool(const json&)>& pred, std::vector<json>* seen = nullptr,
             std::chrono::milliseconds timeout = 30s) {
    const auto end = Clock::now() + timeout;
    while (!closed) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - Clock::now());
      if (left <= 0ms) return nullptr;
      std::string err;
      auto m = ws->read(left, &err);
      if (!m) {
        if (err != "timed out") {
          last_error = err;
          closed = true;
          close_code = ws->close_code();
        }
        return nullptr;
      }
      if (m->binary) continue;
      json j = json::parse(m->data, nullptr, false);
      EXPECT_TRUE(j.is_object()) << m->data.substr(0, 200);
      if (pred(j)) return j;
      if (seen) seen->push_back(std::move(j));
    }
    return nullptr;
  }
  json until_type(const std::string& type) {
    return until([&](const json& j) { return j.value("type", "") == type; });
  }
  json reply(int id, std::vector<json>* seen = nullptr) {
    return until([&](const json& j) { return j.contains("id") && j["id"] == id && j.value("type", "") != "error"; },
                 seen);
  }
  int send(json j) {
    const int id = next_id++;
    j["id"] = id;
    std::string err;
    EXPECT_TRUE(ws->send_text(j.dump(), &err)) << err;
    return id;
  }
  bool snapshot() { return !until_type("snapshot").is_null(); }
  std::string hash() {
    const int id = send({{"type", "hash"}});
    json r = reply(id);
    EXPECT_EQ(r.value("type", ""), "hash") << r.dump();
    return r.value("hash", "");
  }
  // A stroke; true once its ack came.
  bool paint(float dx = 0) {
    const int id = send({{"type", "op"}, {"op", stroke_op(dx)}});
    std::vector<json> seen;
    json r = until([&](const json& j) { return j.contains("id") && j["id"] == id; }, &seen);
    EXPECT_EQ(r.value("type", ""), "ack") << r.dump();
    return r.value("type", "") == "ack";
  }
};

// ---- raw sockets -------------------------------------------------------------------------------

struct Raw {
  int fd = -1;
  std::string in;  // bytes received after the HTTP response head
  ~Raw() {
    if (fd >= 0) ::close(fd);
  }
};

int raw_connect(uint16_t port) {
  int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  return fd;
}

// Sends everything it can; false once the peer stopped taking bytes.
bool send_all(int fd, std::string_view data) {
  while (!data.empty()) {
    pollfd p{fd, POLLOUT, 0};
    if (::poll(&p, 1, 5000) <= 0) return false;
    const ssize_t n = ::send(fd, data.data(), data.size(), MSG_NOSIGNAL);
    if (n <= 0) return false;
    data.remove_prefix(size_t(n));
  }
  return true;
}

// Reads what arrives within `timeout`; returns 0 on more data, 1 on EOF, -1 on error (reset), 2 on
// timeout.
int recv_some(int fd, std::string& out, std::chrono::milliseconds timeout) {
  pollfd p{fd, POLLIN, 0};
  if (::poll(&p, 1, int(timeout.count())) <= 0) return 2;
  char buf[65536];
  const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
  if (n == 0) return 1;
  if (n < 0) return -1;
  out.append(buf, size_t(n));
  return 0;
}

struct HttpHead {
  int status = 0;
  std::string head, body;  // body: what came after the head until EOF / timeout (small bodies)
};

// Reads a response head (and whatever body follows within a short while).
HttpHead read_response(int fd, std::string& rest, std::chrono::milliseconds timeout = 10s, bool read_body = true) {
  HttpHead h;
  std::string buf;
  const auto end = Clock::now() + timeout;
  size_t pos;
  while ((pos = buf.find("\r\n\r\n")) == std::string::npos) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - Clock::now());
    if (left <= 0ms || recv_some(fd, buf, left) != 0) break;
  }
  if (pos == std::string::npos) {
    h.head = buf;
    return h;
  }
  h.head = buf.substr(0, pos);
  rest = buf.substr(pos + 4);
  if (h.head.rfind("HTTP/1.", 0) == 0 && h.head.size() > 12) h.status = std::atoi(h.head.c_str() + 9);
  if (read_body) {
    const std::string lo = [&] {
      std::string s = h.head;
      for (char& c : s) c = char(std::tolower(static_cast<unsigned char>(c)));
      return s;
    }();
    size_t want = 0;
    if (auto p = lo.find("content-length:"); p != std::string::npos) want = std::strtoul(lo.c_str() + p + 15, nullptr, 10);
    while (rest.size() < want) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - Clock::now());
      if (left <= 0ms || recv_some(fd, rest, left) != 0) break;
    }
    h.body = rest.substr(0, std::min(want, rest.size()));
  }
  return h;
}

std::string upgrade_request(const std::string& target, const std::map<std::string, std::string>& headers,
                            const std::string& host) {
  std::string r = "GET " + target + " HTTP/1.1\r\nHost: " + host +
                  "\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n";
  for (auto& [k, v] : headers) r += k + ": " + v + "\r\n";
  return r + "\r\n";
}

// A raw WebSocket upgrade; `status` 101 on success (raw->in holds what followed the head).
std::unique_ptr<Raw> raw_upgrade(uint16_t port, const std::string& target, const std::map<std::string, std::string>& headers,
                                 HttpHead* head, std::string host = {}) {
  auto r = std::make_unique<Raw>();
  r->fd = raw_connect(port);
  EXPECT_GE(r->fd, 0);
  if (host.empty()) host = "127.0.0.1:" + std::to_string(port);
  EXPECT_TRUE(send_all(r->fd, upgrade_request(target, headers, host)));
  *head = read_response(r->fd, r->in, 10s, /*read_body=*/false);
  if (head->status != 101) {  // read the error body
    std::string lo = head->head;
    for (char& c : lo) c = char(std::tolower(static_cast<unsigned char>(c)));
    size_t want = 0;
    if (auto p = lo.find("content-length:"); p != std::string::npos) want = std::strtoul(lo.c_str() + p + 15, nullptr, 10);
    while (r->in.size() < want && recv_some(r->fd, r->in, 5s) == 0) {
    }
    head->body = r->in;
  }
  return r;
}

int upgrade_status(uint16_t port, const std::map<std::string, std::string>& headers, std::string host = {},
                   std::string* body = nullptr, const std::string& doc = "sample") {
  HttpHead h;
  auto r = raw_upgrade(port, "/ws?doc=" + doc, headers, &h, std::move(host));
  if (body) *body = h.body;
  return h.status;
}

// A client frame: FIN/RSV/opcode byte, then the length and a masking key (unless unmasked).
std::string frame(uint8_t b0, std::string_view payload, bool masked = true, std::optional<uint64_t> length = {}) {
  std::string f;
  f.push_back(char(b0));
  const uint64_t n = length ? *length : payload.size();
  const uint8_t m = masked ? 0x80 : 0;
  if (n < 126) {
    f.push_back(char(m | n));
  } else if (n <= 0xffff) {
    f.push_back(char(m | 126));
    f.push_back(char(n >> 8));
    f.push_back(char(n));
  } else {
    f.push_back(char(m | 127));
    for (int i = 7; i >= 0; --i) f.push_back(char(n >> (8 * i)));
  }
  const uint8_t key[4] = {0x37, 0xfa, 0x21, 0x3d};
  if (masked) f.append(reinterpret_cast<const char*>(key), 4);
  for (size_t i = 0; i < payload.size(); ++i) f.push_back(char(payload[i] ^ (masked ? key[i % 4] : 0)));
  return f;
}

// Reads server frames until the connection ends (EOF / reset) or `timeout`; returns whether it
// ended, and the close code of a close frame if one came.
struct Ending {
  bool ended = false;
  bool close_frame = false;
  uint16_t code = 0;
};
Ending read_until_end(Raw& r, std::chrono::milliseconds timeout = 15s) {
  Ending e;
  const auto end = Clock::now() + timeout;
  std::string& buf = r.in;
  size_t at = 0;
  for (;;) {
    // Parse complete frames from `at` (server frames are unmasked).
    for (;;) {
      if (buf.size() < at + 2) break;
      const uint8_t b0 = buf[at], b1 = buf[at + 1];
      uint64_t n = b1 & 0x7f;
      size_t h = 2;
      if (n == 126) {
        if (buf.size() < at + 4) break;
        n = uint64_t(uint8_t(buf[at + 2])) << 8 | uint8_t(buf[at + 3]);
        h = 4;
      } else if (n == 127) {
        if (buf.size() < at + 10) break;
        n = 0;
        for (int i = 0; i < 8; ++i) n = n << 8 | uint8_t(buf[at + 2 + i]);
        h = 10;
      }
      if (buf.size() < at + h + n) break;
      if ((b0 & 0x0f) == 0x8) {
        e.close_frame = true;
        if (n >= 2) e.code = uint16_t(uint8_t(buf[at + h]) << 8 | uint8_t(buf[at + h + 1]));
      }
      at += h + size_t(n);
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - Clock::now());
    if (left <= 0ms) return e;
    const int rc = recv_some(r.fd, buf, left);
    if (rc == 1 || rc == -1) {
      e.ended = true;
      return e;
    }
    if (rc == 2) return e;
  }
}

std::set<std::string> tree(const fs::path& root) {
  std::set<std::string> out;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(root, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec))
    out.insert(fs::relative(it->path(), root).string());
  return out;
}

std::vector<fs::path> corpus(const std::string& prefix) {
  std::vector<fs::path> v;
  std::error_code ec;
  for (auto& e : fs::directory_iterator(kCorpus, ec))
    if (e.path().filename().string().rfind(prefix, 0) == 0 && e.path().extension() == ".json") v.push_back(e.path());
  std::sort(v.begin(), v.end());
  return v;
}

// Sends every file of `prefix` as one text message, each followed by a ping. Every file must get
// an error reply with a code and a reason before the pong; or, for a file that is not valid UTF-8
// (allowed to), the server may close with 1007, and then a new connection must find the document
// as it was. `must_error`: an error reply is required (false for i_ files: any reply or none).
void run_corpus(const std::string& prefix, bool must_error) {
  const auto files = corpus(prefix);
  ASSERT_GT(files.size(), 20u) << "JSONTestSuite corpus missing at " << kCorpus;
  const std::string doc = upload_bunny();
  ASSERT_FALSE(doc.empty());
  auto c = Client::join(doc);
  ASSERT_TRUE(c->snapshot());
  ASSERT_TRUE(c->paint());
  const std::string before = c->hash();
  ASSERT_EQ(before.size(), 16u);
  int errors = 0, closes_1007 = 0;
  std::map<std::string, int> codes;
  for (const fs::path& f : files) {
    const std::string name = f.filename().string();
    const std::string text = read_all(f.string());
    std::string err;
    ASSERT_TRUE(c->ws->send_text(text, &err)) << name << ": " << err;
    std::vector<json> seen;
    // A file that is not valid UTF-8 may end the connection: wait for its answer before the ping
    // (a ping already on its way when the server closes makes the close a reset, losing the code).
    if (!valid_utf8(text)) {
      json e = c->until([](const json& j) { return j.value("type", "") == "error"; });
      if (!e.is_null()) seen.push_back(e);
    }
    json pong;
    if (!c->closed) pong = c->reply(c->send({{"type", "ping"}}), &seen);
    if (pong.is_null()) {
      ASSERT_TRUE(c->closed) << name << ": no pong within 30 s and the connection is still open";
      EXPECT_EQ(c->close_code, 1007) << name << ": connection ended, close code " << c->close_code << " (" << c->last_error << ")";
      EXPECT_FALSE(valid_utf8(text)) << name << " is valid UTF-8 but the server closed the connection";
      ++closes_1007;
      c = Client::join(doc);
      ASSERT_TRUE(c->snapshot()) << "after " << name;
      EXPECT_EQ(c->hash(), before) << "document changed after " << name;
      continue;
    }
    EXPECT_EQ(pong.value("type", ""), "pong") << name;
    // Exactly the replies to this file came before the pong: one error (code + reason).
    ASSERT_LE(seen.size(), 1u) << name << ": " << json(seen).dump().substr(0, 400);
    if (seen.empty()) {
      EXPECT_FALSE(must_error) << name << ": no reply";
      continue;
    }
    const json& e = seen[0];
    EXPECT_EQ(e.value("type", ""), "error") << name << ": " << e.dump();
    ASSERT_TRUE(e.contains("code") && e["code"].is_string() && !e["code"].get<std::string>().empty()) << name;
    ASSERT_TRUE(e.contains("reason") && e["reason"].is_string() && !e["reason"].get<std::string>().empty()) << name;
    ++errors;
    ++codes[e["code"].get<std::string>()];
  }
  // The connection (or the one after the last 1007) still paints, and nothing else changed.
  EXPECT_EQ(c->hash(), before);
  EXPECT_TRUE(c->paint(30));
  std::printf("[corpus %s] %zu files: %d error replies, %d closed with 1007; codes:", prefix.c_str(), files.size(),
              errors, closes_1007);
  for (auto& [k, n] : codes) std::printf(" %s=%d", k.c_str(), n);
  std::printf("\n");
}

}  // namespace

// ---- the JSONTestSuite corpus ------------------------------------------------------------------

TEST(HostileJson, EveryInvalidFileGetsAnErrorAndTheConnectionGoesOn) { run_corpus("n_", true); }

TEST(HostileJson, EveryValidFileGetsAnErrorAsItIsNoEnvelope) { run_corpus("y_", true); }

TEST(HostileJson, ImplementationDefinedFilesNeverKillTheServer) { run_corpus("i_", false); }

// ---- malformed frames --------------------------------------------------------------------------

TEST(HostileFrames, EachMalformedFrameEndsOnlyItsConnection) {
  const std::string doc = upload_bunny();
  ASSERT_FALSE(doc.empty());
  auto bystander = Client::join(doc);
  ASSERT_TRUE(bystander->snapshot());
  ASSERT_TRUE(bystander->paint());

  const std::string ping = R"({"type":"ping","id":1})";
  struct Case {
    const char* name;
    std::string bytes;
    std::vector<uint16_t> codes;  // close codes accepted when a close frame comes
  };
  std::string long_ping(200, 'p');
  const std::vector<Case> cases = {
      {"unmasked client frame", frame(0x81, ping, /*masked=*/false), {1002}},
      {"RSV1 set without an extension", frame(0xC1, ping), {1002}},
      {"RSV2 and RSV3 set", frame(0xB1, ping), {1002}},
      {"reserved data opcode 0x3", frame(0x83, ping), {1002}},
      {"reserved control opcode 0xB", frame(0x8B, "x"), {1002}},
      {"fragmented ping (FIN clear)", frame(0x09, "x"), {1002}},
      {"ping with a 200-byte payload", frame(0x89, long_ping), {1002}},
      {"close with a 200-byte payload", frame(0x88, std::string("\x03\xe8") + long_ping), {1002}},
      {"length field 2^63", frame(0x81, "", true, uint64_t(1) << 63), {1002, 1009}},
      {"length field 2^64-1", frame(0x81, "", true, ~uint64_t(0)), {1002, 1009}},
      {"length field 2^40 (over 64 x the message limit)", frame(0x81, "", true, uint64_t(1) << 40), {1009}},
      {"16-bit length for a 5-byte payload (non-minimal)", [] {
         std::string f = "\x81\xfe";
         f += std::string("\x00\x05", 2);
         f += std::string("\0\0\0\0", 4) + "hello";
         return f;
       }(), {1002}},
      {"text frame with invalid UTF-8", frame(0x81, "{\"type\":\"\xff\xfe\"}"), {1007}},
      {"text frame with a UTF-16 surrogate", frame(0x81, "\"\xed\xa0\x80\""), {1007}},
      {"continuation without a start", frame(0x80, ping), {1002}},
      {"new text frame inside a fragmented one", frame(0x01, "{\"ty") + frame(0x81, ping), {1002}},
      {"close frame with a 1-byte payload", frame(0x88, "x"), {1002}},
      {"close frame with code 1005 (reserved)", frame(0x88, "\x03\xed"), {1002}},
      {"close frame with an invalid UTF-8 reason", frame(0x88, "\x03\xe8\xff"), {1002, 1007}},
  };
  int k = 0;
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    HttpHead h;
    auto raw = raw_upgrade(g_env->port, "/ws?doc=" + doc, {}, &h);
    ASSERT_EQ(h.status, 101) << h.head;
    ASSERT_TRUE(send_all(raw->fd, c.bytes));
    const Ending e = read_until_end(*raw);
    EXPECT_TRUE(e.ended) << c.name << ": the server kept the connection open";
    if (e.close_frame) {
      EXPECT_NE(std::find(c.codes.begin(), c.codes.end(), e.code), c.codes.end())
          << c.name << ": close code " << e.code;
    }
    std::printf("[frames] %-50s -> %s%s\n", c.name, e.close_frame ? "close " : "dropped",
                e.close_frame ? std::to_string(e.code).c_str() : "");
    // The other client of the document is not affected.
    EXPECT_TRUE(bystander->paint(float(++k % 10)));
  }
  // The server still takes new connections and still serves HTTP.
  auto late = Client::join(doc);
  EXPECT_TRUE(late->snapshot());
  EXPECT_EQ(late->hash(), bystander->hash());
  EXPECT_EQ(http("GET", "/api/documents/" + doc).status, 200);
}

TEST(HostileFrames, AClientThatHangsUpMidFrameOrMidHandshakeHurtsNobody) {
  const std::string doc = upload_bunny();
  auto bystander = Client::join(doc);
  ASSERT_TRUE(bystander->snapshot());
  for (int i = 0; i < 4; ++i) {
    HttpHead h;
    auto raw = raw_upgrade(g_env->port, "/ws?doc=" + doc, {}, &h);
    ASSERT_EQ(h.status, 101);
    std::string f = frame(0x81, std::string(1000, 'x'));
    ASSERT_TRUE(send_all(raw->fd, std::string_view(f).substr(0, 10 + 100 * size_t(i))));
    raw.reset();  // hang up in the middle of the frame
    int fd = raw_connect(g_env->port);
    std::string req = upgrade_request("/ws?doc=" + doc, {}, "127.0.0.1");
    ASSERT_TRUE(send_all(fd, req.substr(0, req.size() / 2)));
    ::close(fd);  // and in the middle of the handshake
  }
  EXPECT_TRUE(bystander->paint());
}

// ---- oversized input ---------------------------------------------------------------------------

TEST(HostileSize, AMessageOverTheLimitIsSkippedWithAnErrorAndOthersGoOn) {
  const std::string doc = upload_bunny();
  auto a = Client::join(doc);
  auto b = Client::join(doc);
  ASSERT_TRUE(a->snapshot());
  ASSERT_TRUE(b->snapshot());
  // 4 MiB + 1 byte: a JSON string, so that only its size is wrong.
  const size_t limit = 4u << 20;
  std::string big = "\"" + std::string(limit - 1, 'x') + "\"";
  ASSERT_EQ(big.size(), limit + 1);
  std::string err;
  ASSERT_TRUE(a->ws->send_text(big, &err)) << err;
  json e = a->until_type("error");
  ASSERT_FALSE(e.is_null()) << "no error for the oversized message (closed=" << a->closed << " code=" << a->close_code << ")";
  EXPECT_EQ(e.value("code", ""), "message_too_large");
  EXPECT_TRUE(e["id"].is_null());
  // Exactly at the limit is a message like any other (here: not an object).
  big.pop_back();
  big.back() = '"';
  ASSERT_EQ(big.size(), limit);
  ASSERT_TRUE(a->ws->send_text(big, &err)) << err;
  e = a->until_type("error");
  EXPECT_EQ(e.value("code", ""), "bad_type") << e.dump().substr(0, 200);
  EXPECT_TRUE(b->paint());
  EXPECT_TRUE(a->paint(10));
  EXPECT_EQ(a->hash(), b->hash());
}

TEST(HostileSize, AFragmentedMessageOverTheLimitIsSkippedToo) {
  const std::string doc = upload_bunny();
  auto bystander = Client::join(doc);
  ASSERT_TRUE(bystander->snapshot());
  HttpHead h;
  auto raw = raw_upgrade(g_env->port, "/ws?doc=" + doc, {}, &h);
  ASSERT_EQ(h.status, 101);
  // 3 fragments of 2 MiB: 6 MiB in all, then a ping in one frame.
  const std::string chunk(2u << 20, ' ');
  ASSERT_TRUE(send_all(raw->fd, frame(0x01, chunk)));
  ASSERT_TRUE(send_all(raw->fd, frame(0x00, chunk)));
  ASSERT_TRUE(send_all(raw->fd, frame(0x80, chunk)));
  ASSERT_TRUE(send_all(raw->fd, frame(0x81, R"({"type":"ping","id":77})")));
  // Read until the pong; the error must come before it.
  std::string& buf = raw->in;
  const auto end = Clock::now() + 30s;
  while (buf.find("\"pong\"") == std::string::npos && Clock::now() < end)
    if (recv_some(raw->fd, buf, 1s) == 1) break;
  const size_t err = buf.find("message_too_large"), pong = buf.find("\"pong\"");
  EXPECT_NE(err, std::string::npos);
  EXPECT_NE(pong, std::string::npos);
  EXPECT_LT(err, pong);
  EXPECT_TRUE(bystander->paint());
}

TEST(HostileSize, AnUploadOverTheLimitGets413) {
  int fd = raw_connect(g_env->port);
  ASSERT_GE(fd, 0);
  // Announce 300 MiB (the limit is 256 MiB): refused from the header alone.
  ASSERT_TRUE(send_all(fd, "POST /api/documents?name=big.obj HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                           "Content-Length: 314572800\r\n\r\n" + std::string(4096, 'v')));
  std::string rest;
  HttpHead h = read_response(fd, rest);
  ::close(fd);
  EXPECT_EQ(h.status, 413) << h.head;
  EXPECT_NE(h.body.find("too_large"), std::string::npos) << h.body;
  // Chunked, with no length given: refused once the body passes the limit. (A second server with
  // a 1 MiB limit, so that the test does not send 256 MiB.)
  ServerOptions o = base_options();
  o.hub.limits.upload_bytes = 1u << 20;
  std::string e;
  auto small = Server::create(o, &e);
  ASSERT_TRUE(small) << e;
  small->start();
  fd = raw_connect(small->port());
  std::string req = "POST /api/documents?name=big.obj HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\n";
  for (int i = 0; i < 24; ++i) req += "10000\r\n" + std::string(0x10000, 'v') + "\r\n";  // 1.5 MiB
  req += "0\r\n\r\n";
  send_all(fd, req);  // may stop early: the server answers and closes
  h = read_response(fd, rest);
  ::close(fd);
  EXPECT_EQ(h.status, 413) << h.head;
  small.reset();
  // The server goes on.
  EXPECT_EQ(http("GET", "/api/documents/sample").status, 200);
}

TEST(HostileSize, AHugeHeaderGets431) {
  for (size_t n : {size_t(20) << 10, size_t(100) << 10}) {
    int fd = raw_connect(g_env->port);
    ASSERT_GE(fd, 0);
    send_all(fd, "GET /api/documents/sample HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Junk: " + std::string(n, 'j') + "\r\n\r\n");
    std::string rest;
    HttpHead h = read_response(fd, rest);
    ::close(fd);
    EXPECT_TRUE(h.status == 431 || h.status == 400) << n << " bytes: " << h.head.substr(0, 200);
  }
  // Many small headers add up the same way.
  int fd = raw_connect(g_env->port);
  std::string req = "GET /api/documents/sample HTTP/1.1\r\nHost: 127.0.0.1\r\n";
  for (int i = 0; i < 4000; ++i) req += "X-H" + std::to_string(i) + ": v\r\n";
  send_all(fd, req + "\r\n");
  std::string rest;
  HttpHead h = read_response(fd, rest);
  ::close(fd);
  EXPECT_TRUE(h.status == 431 || h.status == 400) << h.head.substr(0, 200);
  // Garbage instead of HTTP: 400 (or a drop), and the server goes on.
  fd = raw_connect(g_env->port);
  send_all(fd, std::string("\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03 not http\r\n\r\n", 25));
  h = read_response(fd, rest, 5s);
  ::close(fd);
  EXPECT_TRUE(h.status == 400 || h.status == 0) << h.head.substr(0, 200);
  EXPECT_EQ(http("GET", "/api/documents/sample").status, 200);
}

// ---- access ------------------------------------------------------------------------------------

TEST(HostileAccess, OriginsOtherThanTheServersOwnAreRefused) {
  const uint16_t p = g_env->port;
  const std::string ps = std::to_string(p);
  EXPECT_EQ(upgrade_status(p, {}), 101) << "no Origin (a non-browser client)";
  EXPECT_EQ(upgrade_status(p, {{"Origin", "http://127.0.0.1:" + ps}}), 101);
  EXPECT_EQ(upgrade_status(p, {{"Origin", "http://localhost:" + ps}}), 101);
  EXPECT_EQ(upgrade_status(p, {{"Origin", "HTTP://LocalHost:" + ps}}), 101);
  std::string body;
  EXPECT_EQ(upgrade_status(p, {{"Origin", "http://evil.example"}}, {}, &body), 403);
  EXPECT_NE(body.find("forbidden_origin"), std::string::npos) << body;
  EXPECT_NE(body.find("--allow-origin"), std::string::npos) << body;
  for (const std::string& o : std::vector<std::string>{"http://127.0.0.1:" + std::to_string(p + 1), "https://127.0.0.1:" + ps,
                               "http://127.0.0.1", "null", "", "http://127.0.0.1:" + ps + ".evil.example",
                               "http://evil.example/http://127.0.0.1:" + ps, "file://"})
    EXPECT_EQ(upgrade_status(p, {{"Origin", o}}), 403) << "Origin: " << o;
  // DNS rebinding: the attacker's name resolves to 127.0.0.1, so Host and Origin agree; a
  // loopback server does not trust that.
  EXPECT_EQ(upgrade_status(p, {{"Origin", "http://evil.example:" + ps}}, "evil.example:" + ps), 403);
  // The refusal leaves the document alone; the server goes on.
  auto c = Client::join("sample");
  EXPECT_TRUE(c->snapshot());

  // --allow-origin adds origins; "*" allows any.
  ServerOptions o = base_options();
  o.allowed_origins = {"https://paint.example.org", "http://tool.example:9000/"};
  std::string e;
  auto s = Server::create(o, &e);
  ASSERT_TRUE(s) << e;
  s->start();
  const uint16_t q = s->port();
  EXPECT_EQ(upgrade_status(q, {{"Origin", "https://paint.example.org"}}, {}, nullptr, "nope"), 101);
  EXPECT_EQ(upgrade_status(q, {{"Origin", "http://tool.example:9000"}}, {}, nullptr, "nope"), 101);
  EXPECT_EQ(upgrade_status(q, {{"Origin", "http://127.0.0.1:" + std::to_string(q)}}, {}, nullptr, "nope"), 101);
  EXPECT_EQ(upgrade_status(q, {{"Origin", "http://paint.example.org"}}, {}, nullptr, "nope"), 403);
  EXPECT_EQ(upgrade_status(q, {{"Origin", "http://evil.example"}}, {}, nullptr, "nope"), 403);
  s.reset();
  o.allowed_origins = {"*"};
  s = Server::create(o, &e);
  ASSERT_TRUE(s) << e;
  s->start();
  EXPECT_EQ(upgrade_status(s->port(), {{"Origin", "http://evil.example"}}, {}, nullptr, "nope"), 101);
  s.reset();
  // Bound to every address (a container): the loopback origins and the one the browser used to
  // reach it (Origin = the Host it sent), nothing else.
  o = base_options();
  o.host = "0.0.0.0";
  s = Server::create(o, &e);
  ASSERT_TRUE(s) << e;
  s->start();
  const std::string w = std::to_string(s->port());
  EXPECT_EQ(upgrade_status(s->port(), {{"Origin", "http://localhost:" + w}}, {}, nullptr, "nope"), 101);
  EXPECT_EQ(upgrade_status(s->port(), {{"Origin", "http://paint.lan:9000"}}, "paint.lan:9000", nullptr, "nope"), 101);
  EXPECT_EQ(upgrade_status(s->port(), {{"Origin", "http://evil.example"}}, "paint.lan:9000", nullptr, "nope"), 403);
  s.reset();
}

TEST(HostileAccess, TheDefaultBindIsLoopback) {
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  EXPECT_EQ(o.host, "127.0.0.1");
  EXPECT_TRUE(o.check_origin);
  EXPECT_TRUE(o.allowed_origins.empty());
}

TEST(HostileAccess, UnknownAndPathLikeDocumentIdsAreRefusedWithoutTouchingTheDisk) {
  const std::set<std::string> before = tree(g_env->root);
  ASSERT_FALSE(before.empty());
  std::vector<std::string> ids = {Hub::random_id(), "0", "SAMPLE", "sample%2f..", "..", "../..", "..%2f..%2fetc%2fpasswd",
                                  "%2e%2e", "%2e%2e%2f%2e%2e%2fdata", "..%5c..%5cdata", "%2fetc%2fpasswd",
                                  "data%2fchameleon.db", "chameleon.db", "sample%00", "sample%20", "%00",
                                  "a%0d%0aX-Injected:%201", std::string(5000, 'a'), std::string(300, '.'),
                                  "%c0%ae%c0%ae%2f", "~", "*", ""};
  for (const std::string& id : ids) {
    SCOPED_TRACE(id.substr(0, 60));
    std::string err;
    auto ws = WsClient::connect("127.0.0.1", g_env->port, "/ws?doc=" + id, &err);
    if (!ws) continue;  // refused at the upgrade (e.g. a malformed target): fine
    bool got_error = false;
    for (;;) {
      auto m = ws->read(10s, &err);
      if (!m) break;
      if (m->binary) {
        ADD_FAILURE() << "binary message: the document was opened";
        break;
      }
      json j = json::parse(m->data, nullptr, false);
      EXPECT_NE(j.value("type", ""), "welcome");
      if (j.value("code", "") == "unknown_document") got_error = true;
    }
    EXPECT_TRUE(got_error);
    EXPECT_EQ(ws->close_code(), 4404);
    for (const char* sub : {"", "/export.glb", "/export.zip"}) {
      auto r = http_request("127.0.0.1", g_env->port, "GET", "/api/documents/" + id + sub, {}, {}, &err);
      if (r) { EXPECT_TRUE(r->status == 404 || r->status == 400) << sub << ": " << r->status; }
    }
    auto r = http_request("127.0.0.1", g_env->port, "DELETE", "/api/documents/" + id, {}, {}, &err);
    if (r) { EXPECT_TRUE(r->status == 404 || r->status == 400 || r->status == 405) << r->status; }
    r = http_request("127.0.0.1", g_env->port, "PATCH", "/api/documents/" + id, R"({"name":"x"})", {}, &err);
    if (r) { EXPECT_TRUE(r->status == 404 || r->status == 400 || r->status == 405) << r->status; }
  }
  // Upload names are never paths either: the upload goes to the store, not to ../x.obj.
  HttpResult up = http("POST", "/api/documents?name=..%2f..%2fescaped.obj", read_all(kBunny));
  EXPECT_TRUE(up.status == 201 || up.status == 400) << up.status;
  EXPECT_EQ(tree(g_env->root), before) << "files appeared or vanished under the server's --data parent";
  EXPECT_FALSE(fs::exists(g_env->root / "escaped.obj"));
  EXPECT_FALSE(fs::exists(fs::temp_directory_path() / "escaped.obj"));
  // The sample is still there.
  auto c = Client::join("sample");
  EXPECT_TRUE(c->snapshot());
}

TEST(HostileAccess, DocumentsAreNotListed) {
  for (const char* m : {"GET", "HEAD", "PUT", "DELETE", "PATCH"})
    for (const char* t : {"/api/documents", "/api/documents/", "/api/documents?list=1", "/api/documents/?"}) {
      std::string err;
      auto r = http_request("127.0.0.1", g_env->port, m, t, {}, {}, &err);
      ASSERT_TRUE(r) << m << " " << t << ": " << err;
      EXPECT_TRUE(r->status == 404 || r->status == 405) << m << " " << t << ": " << r->status;
      EXPECT_EQ(r->body.find("sample"), std::string::npos) << m << " " << t;
    }
}

// A document deleted while its operations are still queued: the deletion waits for their
// appends, the painter is told, and the server (every other document) goes on. Queued from the
// HTTP thread, the store's removal used to overtake the appends, whose failure stopped the server.
TEST(HostileAccess, DeletingADocumentMidPaintingKeepsTheServerUp) {
  const std::string doc = upload_bunny();
  ASSERT_FALSE(doc.empty());
  auto painter = Client::join(doc);
  ASSERT_TRUE(painter->snapshot());
  for (int i = 0; i < 40; ++i) painter->send({{"type", "op"}, {"op", stroke_op(float(i % 8))}});
  EXPECT_EQ(http("DELETE", "/api/documents/" + doc).status, 204);
  painter->until([](const json&) { return false; }, nullptr, 10s);  // read to the end
  EXPECT_TRUE(painter->closed);
  EXPECT_EQ(painter->close_code, 4410);
  // Still serving: another document paints and the sample answers.
  const std::string other = upload_bunny();
  auto c = Client::join(other);
  ASSERT_TRUE(c->snapshot());
  EXPECT_TRUE(c->paint());
  EXPECT_EQ(http("GET", "/api/documents/sample").status, 200);
  EXPECT_EQ(http("GET", "/api/documents/" + doc).status, 404);
}

// ---- A server you can put on a network: what an input may cost (docs/deploy.md "On a network") --

namespace {

uint32_t crc32_of(std::string_view bytes) {
  uint32_t c = 0xffffffffu;
  for (unsigned char b : bytes) {
    c ^= b;
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
  }
  return ~c;
}

std::string be32(uint32_t v) {
  return {char(v >> 24), char(v >> 16), char(v >> 8), char(v)};
}

std::string png_chunk(const std::string& type, const std::string& data) {
  return be32(uint32_t(data.size())) + type + data + be32(crc32_of(type + data));
}

// A PNG whose header announces width x height RGB pixels, and whose one IDAT holds a few bytes:
// what a decompression bomb looks like up to its first pixel.
std::string png_header_only(uint32_t width, uint32_t height) {
  const std::string sig = "\x89PNG\r\n\x1a\n";
  const std::string ihdr = be32(width) + be32(height) + std::string("\x08\x02\x00\x00\x00", 5);
  return sig + png_chunk("IHDR", ihdr) + png_chunk("IDAT", std::string("\x78\x9c\x03\x00\x00\x00\x00\x01", 8)) +
         png_chunk("IEND", "");
}

// A GLB: one textured triangle whose base-colour image is `image` (in the binary chunk).
std::string textured_triangle_glb(const std::string& image) {
  std::string bin;
  const float pos[9] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
  const float uv[6] = {0, 0, 1, 0, 0, 1};
  bin.append(reinterpret_cast<const char*>(pos), sizeof pos);
  bin.append(reinterpret_cast<const char*>(uv), sizeof uv);
  const size_t img_at = bin.size();
  bin += image;
  while (bin.size() % 4) bin.push_back('\0');
  json g = {{"asset", {{"version", "2.0"}}},
            {"buffers", {{{"byteLength", bin.size()}}}},
            {"bufferViews",
             {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", 36}},
              {{"buffer", 0}, {"byteOffset", 36}, {"byteLength", 24}},
              {{"buffer", 0}, {"byteOffset", img_at}, {"byteLength", image.size()}}}},
            {"accessors",
             {{{"bufferView", 0}, {"componentType", 5126}, {"count", 3}, {"type", "VEC3"},
               {"min", {0, 0, 0}}, {"max", {1, 1, 0}}},
              {{"bufferView", 1}, {"componentType", 5126}, {"count", 3}, {"type", "VEC2"}}}},
            {"images", {{{"bufferView", 2}, {"mimeType", "image/png"}}}},
            {"textures", {{{"source", 0}}}},
            {"materials", {{{"pbrMetallicRoughness", {{"baseColorTexture", {{"index", 0}}}}}}}},
            {"meshes", {{{"primitives", {{{"attributes", {{"POSITION", 0}, {"TEXCOORD_0", 1}}}, {"material", 0}}}}}}},
            {"nodes", {{{"mesh", 0}}}},
            {"scenes", {{{"nodes", {0}}}}},
            {"scene", 0}};
  std::string js = g.dump();
  while (js.size() % 4) js.push_back(' ');
  auto le32 = [](uint32_t v) { return std::string{char(v), char(v >> 8), char(v >> 16), char(v >> 24)}; };
  const uint32_t total = uint32_t(12 + 8 + js.size() + 8 + bin.size());
  return "glTF" + le32(2) + le32(total) + le32(uint32_t(js.size())) + "JSON" + js + le32(uint32_t(bin.size())) +
         std::string("BIN\0", 4) + bin;
}

json error_body(const HttpResult& r) { return json::parse(r.body, nullptr, false); }

// This process's peak resident memory (VmHWM, KiB) since the last reset_peak_rss() (Linux:
// writing 5 to clear_refs sets the peak to the current resident size).
long peak_rss_kib() {
  std::ifstream in("/proc/self/status");
  for (std::string line; std::getline(in, line);)
    if (line.rfind("VmHWM:", 0) == 0) return std::strtol(line.c_str() + 6, nullptr, 10);
  return -1;
}
bool reset_peak_rss() {
  std::ofstream out("/proc/self/clear_refs");
  out << "5";
  out.flush();
  return bool(out) && peak_rss_kib() > 0;
}

}  // namespace

TEST(HostileFiles, CoordinatesNearTheFloatRangeAreRefusedNotACrash) {
  // Every coordinate finite, the bounding box's extent infinite in float: it crashed the Draco
  // encoder (and with it the server) before.
  for (const char* big : {"3e38", "1.8e38", "1e10"}) {
    const std::string obj = std::string("v ") + big + " 0 0\nv -" + big + " 0 0\nv 0 " + big + " 0\nf 1 2 3\n";
    HttpResult r = http("POST", "/api/documents?name=far.obj", obj);
    EXPECT_EQ(r.status, 413) << big << ": " << r.body;
    EXPECT_EQ(error_body(r).value("code", ""), "too_large") << r.body;
    EXPECT_NE(r.body.find("the limit is 1e+09"), std::string::npos) << r.body;
  }
  // A model that is merely big (1e8 across) is a model.
  HttpResult ok = http("POST", "/api/documents?name=big.obj", "v 1e8 0 0\nv -1e8 0 0\nv 0 1e8 0\nf 1 2 3\n");
  EXPECT_EQ(ok.status, 201) << ok.body;
  EXPECT_EQ(http("GET", "/api/documents/sample").status, 200);
}

TEST(HostileFiles, ATextureBombIsRefusedFromItsHeaderBeforeAnyPixelIsDecoded) {
  // 16384 x 8192 announced, a few bytes of data: refused at the header (413, naming the limit),
  // before any memory is taken for the pixels, whatever they would have been.
  const std::string glb = textured_triangle_glb(png_header_only(16384, 8192));
  ASSERT_LT(glb.size(), 2000u);
  // Decoding it would take 512 MiB (16384 x 8192 RGBA): the server runs in this process, so a
  // decode shows in its peak resident memory, whatever the machine's speed.
  ASSERT_TRUE(reset_peak_rss()) << "/proc/self/clear_refs";
  const long peak0 = peak_rss_kib();
  HttpResult r = http("POST", "/api/documents?name=bomb.glb", glb);
  const long grew = peak_rss_kib() - peak0;
  std::printf("[ memory ] the texture bomb's upload: peak RSS +%ld KiB\n", grew);
  EXPECT_LT(grew, 64L * 1024) << "peak RSS grew by " << grew << " KiB: were pixels decoded?";
  EXPECT_EQ(r.status, 413) << r.body;
  EXPECT_NE(r.body.find("134217728 pixels; the limit is 16777216"), std::string::npos) << r.body;
  // Within the limit the same file loads (its truncated pixels make it untextured, not refused).
  HttpResult small = http("POST", "/api/documents?name=ok.glb", textured_triangle_glb(png_header_only(64, 64)));
  EXPECT_EQ(small.status, 201) << small.body;
}

TEST(HostileFiles, AnAccessorWithoutDataCannotAskForGigabytes) {
  // 1.5 M zero positions from ~250 bytes of JSON (under the vertex limit): what is present is
  // what counts.
  const std::string gltf =
      R"({"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],)"
      R"("accessors":[{"componentType":5126,"count":1500000,"type":"VEC3"}],"nodes":[{"mesh":0}],)"
      R"("scenes":[{"nodes":[0]}],"scene":0})";
  // Its 1.5 M positions alone would be 18 MB: refused before anything is allocated for them.
  ASSERT_TRUE(reset_peak_rss()) << "/proc/self/clear_refs";
  const long peak0 = peak_rss_kib();
  HttpResult r = http("POST", "/api/documents?name=zeros.gltf", gltf);
  const long grew = peak_rss_kib() - peak0;
  std::printf("[ memory ] the data-less accessor's upload: peak RSS +%ld KiB\n", grew);
  EXPECT_LT(grew, 8L * 1024) << "peak RSS grew by " << grew << " KiB: were the positions allocated?";
  EXPECT_EQ(r.status, 413) << r.body;
  EXPECT_NE(r.body.find("without a buffer view"), std::string::npos) << r.body;
  // Past the vertex limit, the count alone refuses it.
  std::string huge = gltf;
  huge.replace(huge.find("1500000"), 7, "20000000");
  r = http("POST", "/api/documents?name=zeros.gltf", huge);
  EXPECT_EQ(r.status, 413) << r.body;
  EXPECT_NE(r.body.find("over the limit of 2000000"), std::string::npos) << r.body;
}

TEST(HostileFiles, FaceAndVertexLimitsAreTheServersAndToldInWelcome) {
  ServerOptions o = base_options();
  o.hub.limits.max_faces = 1000;  // the low-res bunny has ~5k
  std::string e;
  auto small = Server::create(o, &e);
  ASSERT_TRUE(small) << e;
  small->start();
  std::string err;
  auto r = http_request("127.0.0.1", small->port(), "POST", "/api/documents?name=bunny.obj", read_all(kBunny), {}, &err);
  ASSERT_TRUE(r) << err;
  EXPECT_EQ(r->status, 413) << r->body;
  EXPECT_NE(r->body.find("more than 1000 faces"), std::string::npos) << r->body;
  small.reset();
  // The default server tells its limits to every client.
  auto c = Client::join("sample");
  json w = c->until_type("welcome");
  ASSERT_TRUE(w.is_object());
  for (const char* k : {"max_faces", "max_vertices", "max_texture_pixels", "max_coordinate", "max_viewport_pixels",
                        "max_brush_pixels", "max_connections", "max_documents"})
    EXPECT_TRUE(w["limits"].contains(k)) << k << " missing from " << w["limits"].dump();
  EXPECT_EQ(w["limits"]["max_faces"], 2000000);
}

TEST(HostileCost, AnOperationBeyondTheCostLimitsIsRefusedAndTheConnectionGoesOn) {
  const std::string doc = upload_bunny();
  ASSERT_FALSE(doc.empty());
  auto c = Client::join(doc);
  ASSERT_TRUE(c->snapshot());
  const std::string before = c->hash();
  // A 16384 x 16384 viewport: every pass of the operation would render 268 M pixels.
  json huge_view = stroke_op();
  huge_view["camera"]["width"] = 16384;
  huge_view["camera"]["height"] = 16384;
  // A dab of radius 4096 at a normal viewport: 105 M pixels of brush (the limit is 2 M).
  json huge_brush = stroke_op();
  huge_brush["radius"] = 4096;
  huge_brush["points"] = json::array({json::array({320, 240})});
  // A fill from a huge viewport too.
  json huge_fill = {{"op", "fill"}, {"camera", huge_view["camera"]}, {"point", {320, 240}}, {"color", "#00ff00"}};
  // A blur of the widest sigma along a long line: a brush well inside the limit as a colour
  // stroke, but the blur filters 3 sigma further with 385 taps a pass.
  json huge_blur = stroke_op();
  huge_blur.erase("color");
  huge_blur["tool"] = "blur";
  huge_blur["blur"] = 64;
  huge_blur["radius"] = 60;
  huge_blur["points"] = json::array({json::array({0, 240}), json::array({640, 240})});
  for (const json& op : {huge_view, huge_brush, huge_fill, huge_blur}) {
    const int id = c->send({{"type", "op"}, {"op", op}});
    json r = c->until([&](const json& j) { return j.contains("id") && j["id"] == id; });
    EXPECT_EQ(r.value("type", ""), "error") << r.dump();
    EXPECT_EQ(r.value("code", ""), "over_limit") << r.dump();
    EXPECT_NE(r.value("reason", "").find("the limit is"), std::string::npos) << r.dump();
  }
  // A pick from a huge viewport as well.
  const int pid = c->send({{"type", "pick"}, {"camera", huge_view["camera"]}, {"point", {320, 240}}});
  json pr = c->until([&](const json& j) { return j.contains("id") && j["id"] == pid; });
  EXPECT_EQ(pr.value("code", ""), "over_limit") << pr.dump();
  // Nothing changed, and the connection paints on.
  EXPECT_EQ(c->hash(), before);
  EXPECT_TRUE(c->paint());
}

TEST(HostileAccess, APageOnAnotherSiteCannotChangeAnything) {
  const std::string doc = upload_bunny();
  ASSERT_FALSE(doc.empty());
  const std::string evil = "http://evil.example";
  const std::string own = "http://127.0.0.1:" + std::to_string(g_env->port);
  // Cross-site writes (browsers send Origin on every one): refused, nothing done.
  HttpResult up = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {{"Origin", evil}});
  EXPECT_EQ(up.status, 403) << up.body;
  EXPECT_EQ(error_body(up).value("code", ""), "forbidden_origin");
  HttpResult ren = http("PATCH", "/api/documents/" + doc, R"({"name":"pwned"})", {{"Origin", evil}});
  EXPECT_EQ(ren.status, 403) << ren.body;
  HttpResult del = http("DELETE", "/api/documents/" + doc, "", {{"Origin", "null"}});
  EXPECT_EQ(del.status, 403) << del.body;
  HttpResult info = http("GET", "/api/documents/" + doc);
  EXPECT_EQ(info.status, 200);
  EXPECT_EQ(error_body(info).value("name", ""), "bunny");
  // A body any page may send without a preflight is no upload.
  for (const char* type : {"text/plain", "text/plain;charset=UTF-8", "application/x-www-form-urlencoded",
                           "multipart/form-data; boundary=x"}) {
    HttpResult r = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {{"Content-Type", type}});
    EXPECT_EQ(r.status, 415) << type << ": " << r.body;
  }
  // DNS rebinding: the attacker's name resolving to 127.0.0.1 carries its own Host.
  const std::string rebound = "evil.example:" + std::to_string(g_env->port);
  HttpResult rb = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {{"Host", rebound}, {"Origin", "http://" + rebound}});
  EXPECT_EQ(rb.status, 403) << rb.body;
  EXPECT_EQ(error_body(rb).value("code", ""), "forbidden_host");
  HttpResult rg = http("GET", "/api/documents/" + doc, "", {{"Host", rebound}});
  EXPECT_EQ(rg.status, 403) << rg.body;
  // The server's own page may, under any loopback name.
  HttpResult mine = http("PATCH", "/api/documents/" + doc, R"({"name":"renamed"})", {{"Origin", own}});
  EXPECT_EQ(mine.status, 200) << mine.body;
  HttpResult local = http("GET", "/api/documents/" + doc, "", {{"Host", "localhost:" + std::to_string(g_env->port)}});
  EXPECT_EQ(local.status, 200);
  EXPECT_EQ(error_body(local).value("name", ""), "renamed");
  HttpResult typed = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny),
                          {{"Content-Type", "application/octet-stream"}, {"Origin", own}});
  EXPECT_EQ(typed.status, 201) << typed.body;
}

TEST(HostileAccess, TheSampleCannotBeRenamed) {
  HttpResult r = http("PATCH", "/api/documents/sample", R"({"name":"mine now"})");
  EXPECT_EQ(r.status, 403) << r.body;
  auto c = Client::join("sample");
  ASSERT_TRUE(c->snapshot());
  const int id = c->send({{"type", "rename"}, {"name", "mine now"}});
  json e = c->until([&](const json& j) { return j.contains("id") && j["id"] == id; });
  EXPECT_EQ(e.value("code", ""), "forbidden") << e.dump();
  EXPECT_NE(error_body(http("GET", "/api/documents/sample")).value("name", ""), "mine now");
}

TEST(HostileAccess, ConnectionsAreBoundedAndTheServerRecovers) {
  ServerOptions o = base_options();
  o.hub.limits.max_connections = 4;
  std::string e;
  auto small = Server::create(o, &e);
  ASSERT_TRUE(small) << e;
  small->start();
  std::vector<int> held;
  for (int i = 0; i < 4; ++i) {
    held.push_back(raw_connect(small->port()));
    ASSERT_GE(held.back(), 0);
  }
  std::this_thread::sleep_for(200ms);  // accepted
  std::string err;
  auto r = http_request("127.0.0.1", small->port(), "GET", "/api/documents/nothing", {}, {}, &err);
  ASSERT_TRUE(r) << err;
  EXPECT_EQ(r->status, 503) << r->body;
  EXPECT_NE(r->body.find("connections open"), std::string::npos) << r->body;
  for (int fd : held) ::close(fd);
  bool served = false;
  for (int i = 0; i < 200 && !served; ++i) {  // (a loaded machine takes a while to see the closes)
    std::this_thread::sleep_for(50ms);
    auto again = http_request("127.0.0.1", small->port(), "GET", "/api/documents/nothing", {}, {}, &err);
    served = again && again->status == 404;
  }
  EXPECT_TRUE(served);
}
