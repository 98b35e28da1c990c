// The paint server over real loopback sockets (PROTOCOL.md §9): one in-process server on an
// ephemeral port for the whole binary, Beast WebSocket clients (server/net/ws_client.h).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include <csignal>
#include <sys/wait.h>
#include <unistd.h>

#include "egl_renderer.h"
#include "camera.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "png_codec.h"
#include "server.h"
#include "draco_codec.h"
#include "wire.h"
#include "client_copy.h"
#include "serve_process.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using namespace chameleon::protocol;
using namespace chameleon::service;
using nlohmann::json;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

const std::string kMeshDir = CHAMELEON_MESH_DIR;
const std::string kBunny = kMeshDir + "/bunny-npm-lowres.obj";

struct Env {
  std::unique_ptr<Server> server;
  fs::path web;
  uint16_t port = 0;
};
Env* g_env = nullptr;

class ServerEnvironment : public ::testing::Environment {
 public:
  void SetUp() override {
    g_env = new Env();
    g_env->web = fs::temp_directory_path() / ("chameleon-web-" + std::to_string(::getpid()));
    fs::create_directories(g_env->web / "lib");
    std::ofstream(g_env->web / "index.html") << "<!doctype html><title>chameleon</title>";
    std::ofstream(g_env->web / "lib" / "app.mjs") << "export const x = 1;";
    std::ofstream(g_env->web / "lib" / "d.wasm") << std::string("\0asm\1\0\0\0", 8);
    std::ofstream(g_env->web.parent_path() / ("chameleon-secret-" + std::to_string(::getpid()))) << "secret";
    std::error_code ec;
    fs::create_symlink(g_env->web.parent_path(), g_env->web / "escape", ec);

    ServerOptions o;
    o.renderer = EglRenderer::factory();
    o.port = 0;
    o.web_root = g_env->web.string();
    o.sample_path = kBunny;
    o.socket_send_buffer = 16 * 1024;
    o.hub.limits.ops_per_second = 1000;
    o.hub.limits.queue_bytes = 1u << 20;  // 1 MiB so that a stalled client backs up quickly
    o.hub.limits.upload_bytes = 8u << 20;
    std::string err;
    g_env->server = Server::create(o, &err);
    ASSERT_TRUE(g_env->server) << err;
    g_env->server->start();
    g_env->port = g_env->server->port();
  }
  void TearDown() override {
    if (g_env) {
      g_env->server.reset();
      std::error_code ec;
      fs::remove_all(g_env->web, ec);
      fs::remove(g_env->web.parent_path() / ("chameleon-secret-" + std::to_string(::getpid())), ec);
      delete g_env;
      g_env = nullptr;
    }
  }
};
const auto* const kEnv = ::testing::AddGlobalTestEnvironment(new ServerEnvironment);

std::string read_all(const std::string& path) {
  std::string s, why;
  EXPECT_TRUE(read_file(path, s, &why)) << why;
  return s;
}

HttpResult http(const std::string& method, const std::string& target, std::string body = {},
                std::map<std::string, std::string> headers = {}, uint16_t port = 0) {
  std::string err;
  auto r = http_request("127.0.0.1", port ? port : g_env->port, method, target, std::move(body), headers, &err);
  EXPECT_TRUE(r) << method << " " << target << ": " << err;
  return r ? *r : HttpResult{};
}

std::string upload(const std::string& path, const std::string& name) {
  HttpResult r = http("POST", "/api/documents?name=" + name, read_all(path));
  EXPECT_EQ(r.status, 201) << r.body;
  auto j = json::parse(r.body, nullptr, false);
  return j.is_object() ? j.value("id", "") : "";
}

// A client: its copy of the document (ClientCopy, updated from the server's messages) and the
// text messages it got, in order.
struct Painter : chameleon::test::ClientCopy {
  std::unique_ptr<WsClient> ws;
  json welcome;
  std::vector<json> texts;  // every text message, in order
  int next_id = 1;

  static std::unique_ptr<Painter> join(const std::string& doc, const std::string& extra = "", int rcvbuf = 0,
                                       uint16_t port = 0) {
    auto p = std::make_unique<Painter>();
    std::string err;
    p->ws = WsClient::connect("127.0.0.1", port ? port : g_env->port, "/ws?doc=" + doc + extra, &err, rcvbuf);
    EXPECT_TRUE(p->ws) << err;
    return p;
  }

  // Reads and applies one message; false on timeout / close.
  bool pump(std::chrono::milliseconds timeout = 20s) {
    std::string err;
    auto m = ws->read(timeout, &err);
    if (!m) return false;
    const size_t before = problems.size();
    json j = take(*m);
    for (size_t i = before; i < problems.size(); ++i) ADD_FAILURE() << problems[i];
    if (j.is_object()) {
      texts.push_back(j);
      if (j.value("type", "") == "welcome") welcome = j;
    }
    return true;
  }

  // Pumps until a text message satisfies pred; returns it (null json on timeout).
  // Only messages that arrive from now on count, unless from_start.
  json until(const std::function<bool(const json&)>& pred, std::chrono::milliseconds timeout = 30s,
             bool from_start = false) {
    const auto end = std::chrono::steady_clock::now() + timeout;
    size_t seen = from_start ? 0 : texts.size();
    for (;;) {
      for (; seen < texts.size(); ++seen)
        if (pred(texts[seen])) return texts[seen];
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - std::chrono::steady_clock::now());
      if (left <= 0ms || !pump(left)) return nullptr;
    }
  }
  json until_type(const std::string& type, std::chrono::milliseconds timeout = 30s) {
    return until([&](const json& j) { return j.value("type", "") == type; }, timeout);
  }
  json reply_to(int id, std::chrono::milliseconds timeout = 30s) {
    return until([&](const json& j) { return j.contains("id") && j["id"] == id; }, timeout, true);
  }

  void snapshot() { ASSERT_FALSE(until_type("snapshot").is_null()) << "no snapshot"; }

  int send(json j) {
    const int id = next_id++;
    j["id"] = id;
    std::string err;
    EXPECT_TRUE(ws->send_text(j.dump(), &err)) << err;
    return id;
  }
  int op(const json& op) { return send({{"type", "op"}, {"op", op}}); }

  std::string local_hash() const { return hash(); }
  std::string server_hash() {
    const int id = send({{"type", "hash"}});
    json r = reply_to(id);
    EXPECT_EQ(r.value("type", ""), "hash") << r.dump();
    return r.value("hash", "");
  }
};

Mesh load(const std::string& path) {
  auto r = load_mesh_file(path);
  EXPECT_TRUE(std::holds_alternative<Mesh>(r));
  return std::holds_alternative<Mesh>(r) ? std::get<Mesh>(std::move(r)) : Mesh{};
}

json stroke(const Mesh& mesh, const std::string& view, std::vector<glm::vec2> pts, float radius,
            const std::string& color) {
  auto cam = preset_view(view, mesh_bounds(mesh), 640, 480);
  EXPECT_TRUE(cam);
  json p = json::array();
  for (auto v : pts) p.push_back({v.x, v.y});
  return {{"op", "stroke"}, {"camera", protocol::encode_camera(*cam)}, {"points", p}, {"radius", radius},
          {"color", color}};
}

std::vector<glm::vec2> line(glm::vec2 a, glm::vec2 b, int n) {
  std::vector<glm::vec2> v;
  for (int i = 0; i < n; ++i) v.push_back(a + (b - a) * (float(i) / float(std::max(1, n - 1))));
  return v;
}

}  // namespace

TEST(ServerHttp, ServesStaticFilesWithMimeTypesAndNeverEscapesTheRoot) {
  HttpResult r = http("GET", "/");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers["content-type"].rfind("text/html", 0), 0u);
  r = http("GET", "/lib/app.mjs");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers["content-type"].rfind("text/javascript", 0), 0u);
  r = http("GET", "/lib/d.wasm");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers["content-type"], "application/wasm");
  EXPECT_EQ(r.body.size(), 8u);
  const std::string secret = "chameleon-secret-" + std::to_string(::getpid());
  for (const std::string& bad : std::vector<std::string>{"/../" + secret, "/%2e%2e/" + secret, "/lib/..%2f..%2f" + secret, "/escape/" + secret,
                          "/lib%5c..%5c" + secret, std::string("/index.html%00.png"), std::string("/nope.html")}) {
    r = http("GET", bad);
    EXPECT_TRUE(r.status == 404 || r.status == 400) << bad << " gave " << r.status;
    EXPECT_EQ(r.body.find("secret"), std::string::npos) << bad;
  }
  EXPECT_EQ(http("POST", "/index.html").status, 405);
  // PROTOCOL.md §9.1: a path with %00 names nothing (404), as one with ".." does; a malformed
  // escape is a bad request.
  EXPECT_EQ(http("GET", "/index.html%00.png").status, 404);
  EXPECT_EQ(http("GET", "/api/documents/sample%00").status, 404);
  EXPECT_EQ(http("GET", "/index.html%zz").status, 400);
}

TEST(ServerHttp, DocumentsAreCreatedRenamedDeletedAndNeverListed) {
  EXPECT_EQ(http("GET", "/api/documents").status, 404);
  const std::string id = upload(kBunny, "bunny.obj");
  ASSERT_EQ(id.size(), 32u);
  EXPECT_EQ(id.find_first_not_of("0123456789abcdef"), std::string::npos);
  EXPECT_NE(upload(kBunny, "bunny.obj"), id);
  HttpResult r = http("GET", "/api/documents/" + id);
  ASSERT_EQ(r.status, 200);
  json j = json::parse(r.body);
  EXPECT_EQ(j["faces"], 3674);
  EXPECT_EQ(j["name"], "bunny");
  r = http("PATCH", "/api/documents/" + id, R"({"name":"Bun"})");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(json::parse(r.body)["name"], "Bun");
  EXPECT_EQ(http("DELETE", "/api/documents/" + id).status, 204);
  EXPECT_EQ(http("GET", "/api/documents/" + id).status, 404);
  EXPECT_EQ(http("DELETE", "/api/documents/sample").status, 403);
  EXPECT_EQ(http("GET", "/api/documents/sample").status, 200);
  // Bad uploads.
  r = http("POST", "/api/documents?name=junk.obj", "f 1 2 3\nthis is not a mesh\n");
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(json::parse(r.body)["code"], "bad_mesh");
  EXPECT_EQ(http("POST", "/api/documents", read_all(kBunny)).status, 400);  // no name
  EXPECT_EQ(http("POST", "/api/documents", read_all(kBunny), {{"X-Filename", "b.obj"}}).status, 201);
  r = http("POST", "/api/documents?name=big.obj", std::string(9u << 20, ' '));
  EXPECT_EQ(r.status, 413);
  // ?seams=1: the model's UV seams are boundary edges; anything but 0 or 1 is refused.
  EXPECT_EQ(http("POST", "/api/documents?name=bunny.obj&seams=1", read_all(kBunny)).status, 201);
  r = http("POST", "/api/documents?name=bunny.obj&seams=yes", read_all(kBunny));
  EXPECT_EQ(r.status, 400);
  EXPECT_NE(r.body.find("seams"), std::string::npos) << r.body;
}

TEST(ServerSession, SnapshotCarriesTheMeshInOrderAndTheState) {
  auto a = Painter::join("sample");
  a->snapshot();
  ASSERT_FALSE(a->welcome.is_null());
  EXPECT_EQ(a->welcome["v"], protocol::kSessionVersion);
  EXPECT_EQ(a->welcome["doc"], "sample");
  Mesh m = load(kBunny);
  ASSERT_TRUE(a->mesh);
  ASSERT_EQ(a->mesh->faces.size(), m.faces.size());
  ASSERT_EQ(a->mesh->positions.size(), m.positions.size());
  for (size_t f = 0; f < m.faces.size(); ++f) ASSERT_EQ(a->mesh->faces[f], m.faces[f]) << "face " << f;
  const Bounds b = mesh_bounds(m);
  const float tol = glm::length(b.hi - b.lo) / 65535.0f * 2.0f;
  for (size_t v = 0; v < m.positions.size(); ++v)
    ASSERT_LE(glm::length(a->mesh->positions[v] - m.positions[v]), tol) << "vertex " << v;
  EXPECT_EQ(a->entries.size(), m.faces.size());
  EXPECT_EQ(a->local_hash(), a->server_hash());
}

namespace {
// A fresh bunny document and two painters who have its snapshot.
struct TwoPainters {
  std::string id;
  Mesh mesh;
  std::unique_ptr<Painter> a, b;
};
TwoPainters two_painters_on_a_fresh_bunny() {
  TwoPainters t{upload(kBunny, "bunny.obj"), load(kBunny), nullptr, nullptr};
  t.a = Painter::join(t.id);
  t.b = Painter::join(t.id);
  t.a->snapshot();
  t.b->snapshot();
  return t;
}
}  // namespace

TEST(ServerSession, TwoPaintersSeeEachOthersStrokesAndConvergeAndALateJoinerMatches) {
  auto [id, m, a, b] = two_painters_on_a_fresh_bunny();
  const int ia = a->op(stroke(m, "front", line({250, 200}, {390, 260}, 40), 12, "#ff0000"));
  const int ib = b->op(stroke(m, "front", line({300, 150}, {330, 330}, 40), 9, "#0000ff"));
  json acka = a->reply_to(ia);
  json ackb = b->reply_to(ib);
  ASSERT_EQ(acka.value("type", ""), "ack") << acka.dump();
  ASSERT_EQ(ackb.value("type", ""), "ack") << ackb.dump();
  EXPECT_NE(acka["seq"], ackb["seq"]);
  // Each sees both deltas, in the same order, the sender included.
  const uint64_t last = std::max(acka["seq"].get<uint64_t>(), ackb["seq"].get<uint64_t>());
  for (auto* p : {a.get(), b.get()})
    ASSERT_FALSE(p->until([&](const json& j) { return j.value("type", "") == "delta" && j["seq"] == last; }, 30s, true)
                     .is_null());
  EXPECT_EQ(a->delta_seqs, b->delta_seqs);
  EXPECT_EQ(a->delta_seqs.size(), 2u);
  // A fill and an undo too, then compare.
  a->op(stroke(m, "left", line({280, 240}, {360, 240}, 10), 20, "#00ff00"));
  const int iu = b->op({{"op", "undo"}});
  ASSERT_EQ(b->reply_to(iu).value("type", ""), "ack");
  const std::string ha = a->server_hash();
  const std::string hb = b->server_hash();
  EXPECT_EQ(ha, hb);
  EXPECT_EQ(a->local_hash(), ha);
  EXPECT_EQ(b->local_hash(), hb);
  EXPECT_EQ(a->delta_seqs, b->delta_seqs);
  // Late joiner.
  auto c = Painter::join(id);
  c->snapshot();
  EXPECT_EQ(c->seq, a->seq);
  EXPECT_EQ(c->local_hash(), ha);
  // Everyone still converges after the joiner paints.
  const int ic = c->op(stroke(m, "front", line({200, 240}, {440, 240}, 60), 15, "#ffff00"));
  ASSERT_EQ(c->reply_to(ic).value("type", ""), "ack");
  const std::string h2 = c->server_hash();
  a->server_hash();
  b->server_hash();
  EXPECT_EQ(a->local_hash(), h2);
  EXPECT_EQ(b->local_hash(), h2);
  EXPECT_EQ(c->local_hash(), h2);
}

// The painter's tools through the server: pen pressure, the eraser (stroke and fill) and a
// mirrored fill from two painters: both see the same state, and each undo is one step.
TEST(ServerSession, PainterToolsConvergeAndUndoOneStepEach) {
  auto [id, m, a, b] = two_painters_on_a_fresh_bunny();
  auto ok = [](Painter& p, const json& op) {
    const json r = p.reply_to(p.op(op));
    EXPECT_EQ(r.value("type", ""), "ack") << r.dump() << " for " << op.dump().substr(0, 200);
  };
  json pen = stroke(m, "front", line({250, 200}, {390, 260}, 20), 14, "#ff0000");
  for (size_t i = 0; i < pen["points"].size(); ++i) pen["points"][i].push_back(1.0 - 0.04 * double(i));
  pen["pen"] = "both";
  ok(*a, pen);
  const std::string after_pen = a->server_hash();
  json erase = stroke(m, "front", line({260, 205}, {320, 230}, 10), 18, "#000000");
  erase["erase"] = true;
  ok(*b, erase);
  json fill = {{"op", "fill"}, {"camera", pen["camera"]}, {"point", {300, 222}}, {"erase", true}, {"mirror", "x"}};
  ok(*a, fill);
  json colour_fill = {{"op", "fill"}, {"camera", pen["camera"]}, {"point", {370, 252}}, {"color", "#00ff00"}, {"mirror", "z"}};
  ok(*b, colour_fill);
  const std::string ha = a->server_hash(), hb = b->server_hash();
  EXPECT_EQ(ha, hb);
  EXPECT_EQ(a->local_hash(), ha) << "a's copy is the server's";
  EXPECT_EQ(b->local_hash(), ha) << "b's copy is the server's";
  // Undone latest first (b's fill, a's eraser fill, b's eraser stroke): back to the pen stroke.
  ok(*b, {{"op", "undo"}});
  ok(*a, {{"op", "undo"}});
  ok(*b, {{"op", "undo"}});
  EXPECT_EQ(a->server_hash(), after_pen) << "each tool's operation is one undo step";
  EXPECT_EQ(a->local_hash(), after_pen);
  b->server_hash();
  EXPECT_EQ(b->local_hash(), after_pen);
}

TEST(ServerSession, UndoIsPerUserAndTokensShareAUser) {
  const std::string id = upload(kBunny, "bunny.obj");
  Mesh m = load(kBunny);
  auto a = Painter::join(id, "&user=alice");
  auto b = Painter::join(id);
  a->snapshot();
  b->snapshot();
  const int is = a->op(stroke(m, "front", line({260, 220}, {380, 220}, 20), 10, "#ff00ff"));
  const uint64_t s = a->reply_to(is)["seq"].get<uint64_t>();
  json e = b->reply_to(b->op({{"op", "undo"}}));
  EXPECT_EQ(e.value("type", ""), "error");
  EXPECT_EQ(e.value("code", ""), "nothing_to_undo");
  // A second connection with the same token is the same user: it can undo alice's stroke.
  auto a2 = Painter::join(id, "&user=alice");
  a2->snapshot();
  EXPECT_EQ(a2->welcome["user"], a->welcome["user"]);
  const int iu = a2->op({{"op", "undo"}});
  ASSERT_EQ(a2->reply_to(iu).value("type", ""), "ack");
  json d = a->until([&](const json& j) { return j.value("type", "") == "delta" && j.value("op", "") == "undo"; }, 30s,
                     true);
  ASSERT_FALSE(d.is_null());
  EXPECT_EQ(d["target_seq"], s);
  EXPECT_EQ(a->local_hash(), a->server_hash());
}

TEST(ServerSession, EyeDropperAnswersWithTheColour) {
  const std::string id = upload(kBunny, "bunny.obj");
  Mesh m = load(kBunny);
  auto a = Painter::join(id);
  a->snapshot();
  a->reply_to(a->op({{"op", "dunk"}, {"color", "#123456"}}));
  auto cam = preset_view("front", mesh_bounds(m), 640, 480);
  json r = a->reply_to(a->send({{"type", "pick"}, {"camera", protocol::encode_camera(*cam)}, {"point", {320, 240}}}));
  EXPECT_EQ(r.value("type", ""), "pick");
  EXPECT_EQ(r.value("hit", false), true);
  EXPECT_EQ(r.value("color", ""), "#123456");
  r = a->reply_to(a->send({{"type", "pick"}, {"camera", protocol::encode_camera(*cam)}, {"point", {2, 2}}}));
  EXPECT_EQ(r.value("hit", true), false);
}

TEST(ServerSession, BadMessagesGetErrorsAndTheConnectionGoesOn) {
  const std::string id = upload(kBunny, "bunny.obj");
  Mesh m = load(kBunny);
  auto a = Painter::join(id);
  a->snapshot();
  const std::string suite = std::string(CHAMELEON_SOURCE_DIR) + "/../shared/json-test-suite/test_parsing/";
  int n = 0;
  for (const char* f : {"n_structure_unclosed_array.json", "n_object_trailing_comma.json", "n_string_single_quote.json",
                        "n_number_NaN.json", "n_structure_open_object.json", "n_array_extra_comma.json",
                        "n_structure_100000_opening_arrays.json", "n_string_unescaped_ctrl_char.json"}) {
    std::string text;
    if (!read_file(suite + f, text)) continue;
    ++n;
    ASSERT_TRUE(a->ws->send_text(text));
    json e = a->until_type("error");
    ASSERT_FALSE(e.is_null()) << f;
    EXPECT_EQ(e["code"], "bad_json") << f << ": " << e.dump();
    EXPECT_TRUE(e["id"].is_null());
    EXPECT_FALSE(e.value("reason", "").empty());
  }
  EXPECT_GE(n, 6) << "json-test-suite files not found under " << suite;
  auto expect_error = [&](json msg, const std::string& code) {
    const int i = a->send(std::move(msg));
    json e = a->reply_to(i);
    EXPECT_EQ(e.value("type", ""), "error") << e.dump();
    EXPECT_EQ(e.value("code", ""), code) << e.dump();
  };
  expect_error({{"what", 1}}, "missing_field");
  expect_error({{"type", 7}}, "bad_type");
  expect_error({{"type", "dance"}}, "unknown_type");
  expect_error({{"type", "op"}}, "missing_field");
  expect_error({{"type", "op"}, {"op", {{"op", "paint"}}}}, "unknown_op");
  json s = stroke(m, "front", line({1, 1}, {2, 2}, 2), 5, "#ff0000");
  s["camera"]["view"] = json::array({1, 2, 3});
  expect_error({{"type", "op"}, {"op", s}}, "bad_camera");
  s = stroke(m, "front", line({1, 1}, {2, 2}, 2), -3, "#ff0000");
  expect_error({{"type", "op"}, {"op", s}}, "bad_value");
  expect_error({{"type", "op"}, {"op", stroke(m, "front", line({1, 1}, {5, 5}, 3), 2, "#ff0000")}}, "off_model");
  expect_error({{"type", "op"}, {"op", {{"op", "redo"}}}}, "nothing_to_redo");
  expect_error({{"type", "presence"}, {"color", "red"}}, "bad_value");
  ASSERT_TRUE(a->ws->send_binary("CH\1\1garbage"));
  EXPECT_EQ(a->until_type("error").value("code", ""), "binary_not_expected");
  ASSERT_TRUE(a->ws->send_text(std::string(5u << 20, ' ')));
  EXPECT_EQ(a->until_type("error").value("code", ""), "message_too_large");
  // Still usable, and the document is unharmed.
  const int ok = a->op(stroke(m, "front", line({250, 240}, {390, 240}, 20), 10, "#00ffff"));
  EXPECT_EQ(a->reply_to(ok).value("type", ""), "ack");
  EXPECT_EQ(a->local_hash(), a->server_hash());
  const int p = a->send({{"type", "ping"}});
  EXPECT_EQ(a->reply_to(p).value("type", ""), "pong");
}

TEST(ServerSession, UnknownDocumentIsRefusedWith4404) {
  auto a = Painter::join("0123456789abcdef0123456789abcdef");
  json e = a->until_type("error", 10s);
  EXPECT_EQ(e.value("code", ""), "unknown_document");
  while (a->pump(10s)) {
  }
  EXPECT_EQ(a->ws->close_code(), 4404);
}

TEST(ServerSession, PresenceIsForwardedToOthers) {
  const std::string id = upload(kBunny, "bunny.obj");
  auto a = Painter::join(id);
  auto b = Painter::join(id);
  a->snapshot();
  b->snapshot();
  for (int i = 0; i < 30; ++i) a->send({{"type", "presence"}, {"name", "Ann"}, {"color", "#FF8800"}, {"cursor", {0.1 * i, 0.2, 0.3}}});
  json p = b->until([](const json& j) {
    return j.value("type", "") == "presence" && j.contains("cursor") && j["cursor"][0].get<double>() > 2.8;
  });
  ASSERT_FALSE(p.is_null()) << "the last presence must arrive (coalesced, never lost)";
  EXPECT_EQ(p["name"], "Ann");
  EXPECT_EQ(p["color"], "#ff8800");
  size_t seen = 0;
  for (const json& j : b->texts) seen += j.value("type", "") == "presence";
  EXPECT_LT(seen, 30u) << "presence must be rate-limited";
  a.reset();
  EXPECT_FALSE(b->until_type("leave").is_null());
}

TEST(ServerSession, AClientThatNeverReadsIsDroppedWhileAnotherKeepsPainting) {
  const std::string id = upload(kBunny, "bunny.obj");
  Mesh m = load(kBunny);
  auto fast = Painter::join(id);
  fast->snapshot();
  auto slow = Painter::join(id, "", 4096);  // never reads
  std::this_thread::sleep_for(100ms);
  const char* colours[] = {"#ff0000", "#00ff00", "#0000ff", "#ffffff"};
  // Every operation of the painter who reads is acknowledged while the stalled client's queue
  // fills and it is cut off (latency under load is bench_server's and bench_load's to measure:
  // tests make no timed assertions).
  bool dropped = false;
  for (int i = 0; i < 400 && !dropped; ++i) {
    // Strokes over each other in turning colours: PNG patches and FACES of ~10 KB an operation
    // (a dunk's FACES pack to almost nothing).
    const float y = 180.0f + float((i * 37) % 140), x0 = 200.0f + float((i * 53) % 80);
    const int op = fast->op(stroke(m, "front", line({x0, y}, {x0 + 200, 420 - y}, 20), 30, colours[i % 4]));
    ASSERT_EQ(fast->reply_to(op).value("type", ""), "ack");
    auto info = http("GET", "/api/documents/" + id);
    dropped = json::parse(info.body)["clients"] == 1;
  }
  EXPECT_TRUE(dropped) << "the stalled client was never cut off";
  const int op = fast->op(stroke(m, "front", line({250, 240}, {390, 240}, 20), 10, "#00ffff"));
  EXPECT_EQ(fast->reply_to(op).value("type", ""), "ack");
  EXPECT_EQ(fast->local_hash(), fast->server_hash());
  // When it reads again, what reached it are whole messages, then a close frame 1008 "too slow"
  // (PROTOCOL.md §9.1), not a stream cut in the middle of a frame.
  std::string err;
  size_t whole = 0;
  while (slow->ws->read(10s, &err)) ++whole;
  std::printf("the stalled client read %zu whole messages, then: %s (close code %u)\n", whole, err.c_str(),
              unsigned(slow->ws->close_code()));
  EXPECT_EQ(slow->ws->close_code(), 1008) << err;
}

TEST(ServerHttp, ExportsGlbAndZip) {
  const std::string id = upload(kBunny, "bunny.obj");
  Mesh m = load(kBunny);
  {
    auto a = Painter::join(id);
    a->snapshot();
    ASSERT_EQ(a->reply_to(a->op(stroke(m, "front", line({250, 240}, {390, 240}, 20), 10, "#00ffff"))).value("type", ""), "ack");
  }
  if (!Hub::export_available()) {
    EXPECT_EQ(http("GET", "/api/documents/" + id + "/export.glb").status, 501);
    GTEST_SKIP() << "this build has no exporter";
  }
  HttpResult r = http("GET", "/api/documents/" + id + "/export.glb");
  ASSERT_EQ(r.status, 200) << r.body.substr(0, 200);
  EXPECT_EQ(r.headers["content-type"], "model/gltf-binary");
  EXPECT_EQ(r.body.substr(0, 4), "glTF");
  // The atlas's side in a GLB: its first image's PNG header.
  auto atlas_side = [](const std::string& glb) -> int {
    auto u32 = [&](size_t o) { return uint32_t(uint8_t(glb[o])) | uint32_t(uint8_t(glb[o + 1])) << 8 | uint32_t(uint8_t(glb[o + 2])) << 16 | uint32_t(uint8_t(glb[o + 3])) << 24; };
    const uint32_t jlen = u32(12);
    const json j = json::parse(glb.substr(20, jlen), nullptr, false);
    if (!j.is_object() || !j.contains("images")) return 0;
    const json& bv = j["bufferViews"][j["images"][0]["bufferView"].get<size_t>()];
    const size_t png = 20 + jlen + 8 + bv.value("byteOffset", size_t(0));
    const std::string w = glb.substr(png + 16, 4);
    return int(uint8_t(w[0])) << 24 | int(uint8_t(w[1])) << 16 | int(uint8_t(w[2])) << 8 | int(uint8_t(w[3]));
  };
  const int full = atlas_side(r.body);
  EXPECT_GT(full, 16);
  // ?max_size=N limits the atlas (seam-safe downscaling); a bad value is refused.
  r = http("GET", "/api/documents/" + id + "/export.glb?max_size=16");
  ASSERT_EQ(r.status, 200) << r.body.substr(0, 200);
  std::printf("atlas side %d, with max_size=16: %d\n", full, atlas_side(r.body));
  EXPECT_LE(atlas_side(r.body), 16);
  EXPECT_GT(atlas_side(r.body), 0);
  for (const char* bad : {"abc", "8", "99999", ""})
    EXPECT_EQ(http("GET", "/api/documents/" + id + "/export.glb?max_size=" + bad).status, 400) << bad;
  // …/atlas?max_size=N: the atlas an export at that size gets, without the export.
  for (const int n : {16, 16384}) {
    r = http("GET", "/api/documents/" + id + "/atlas?max_size=" + std::to_string(n));
    ASSERT_EQ(r.status, 200) << r.body.substr(0, 200);
    const json a = json::parse(r.body, nullptr, false);
    ASSERT_TRUE(a.is_object()) << r.body;
    const int side = a.value("width", 0);  // atlas_side reads the PNG's width
    EXPECT_EQ(side, n == 16 ? atlas_side(http("GET", "/api/documents/" + id + "/export.glb?max_size=16").body) : full)
        << "the size the export gets";
  }
  EXPECT_EQ(http("GET", "/api/documents/" + id + "/atlas?max_size=8").status, 400);
  r = http("GET", "/api/documents/" + id + "/export.zip");
  ASSERT_EQ(r.status, 200) << r.body.substr(0, 200);
  EXPECT_EQ(r.body.substr(0, 2), "PK");
  EXPECT_EQ(http("GET", "/api/documents/nope/export.glb").status, 404);
}

TEST(ServerSession, DeletingADocumentClosesItsClientsWith4410) {
  const std::string id = upload(kBunny, "bunny.obj");
  auto a = Painter::join(id);
  a->snapshot();
  EXPECT_EQ(http("DELETE", "/api/documents/" + id).status, 204);
  EXPECT_FALSE(a->until_type("closed").is_null());
  while (a->pump(10s)) {
  }
  EXPECT_EQ(a->ws->close_code(), 4410);
}

// The Node client (tests/node/snapshot_client.mjs: npm ws, draco3d, pngjs) decodes a snapshot
// and a delta and checks the state hash. Skipped where node or those packages are missing.
TEST(ServerNode, NodeClientDecodesTheSnapshot) {
  const std::string src = CHAMELEON_SOURCE_DIR;
  const std::string script = src + "/tests/node/snapshot_client.mjs";
  if (std::system("node --version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no node";
  for (const char* pkg : {"ws", "draco3d", "pngjs"})
    if (!fs::exists(src + "/node_modules/" + pkg + "/package.json"))
      GTEST_SKIP() << "npm package " << pkg << " not installed (npm install ws draco3d pngjs)";
  const std::string cmd = "node " + script + " " + std::to_string(g_env->port) + " " + kBunny + " 2>&1";
  std::FILE* p = ::popen(cmd.c_str(), "r");
  ASSERT_TRUE(p);
  std::string out;
  char buf[4096];
  while (size_t n = std::fread(buf, 1, sizeof buf, p)) out.append(buf, n);
  const int rc = ::pclose(p);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("ok"), std::string::npos) << out;
}

// The real binary: SIGTERM shuts it down with status 0, and with --data a document (mesh, name,
// settings, operations) survives a restart with the same state hash.
namespace {
using Child = chameleon::test::ServeProcess;
Child start_server(const std::string& bin, const std::string& data, const std::string& web) {
  return chameleon::test::start_serve(bin, {"--data", data, "--web", web});
}
int stop_server(const Child& c) { return chameleon::test::stop_serve(c); }
}  // namespace

TEST(ServerProcess, SigtermStopsCleanlyAndDataSurvivesARestart) {
  const std::string bin = std::string(CHAMELEON_BINARY_DIR) + "/chameleon";
  if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built";
  const fs::path data = fs::temp_directory_path() / ("chameleon-data-" + std::to_string(::getpid()));
  fs::remove_all(data);
  Child c = start_server(bin, data.string(), g_env->web.string());
  if (c.port == 0) {
    if (c.pid > 0) stop_server(c);
    FAIL() << "the server did not start";
  }
  Mesh m = load(kBunny);
  HttpResult up = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {}, c.port);
  ASSERT_EQ(up.status, 201) << up.body;
  const std::string id = json::parse(up.body)["id"];
  std::string hash;
  {
    auto a = Painter::join(id, "&user=painter1", 0, c.port);
    a->snapshot();
    ASSERT_EQ(a->reply_to(a->op(stroke(m, "front", line({250, 240}, {390, 240}, 20), 10, "#00ffff"))).value("type", ""), "ack");
    ASSERT_EQ(a->reply_to(a->op({{"op", "dunk"}, {"color", "#808000"}})).value("type", ""), "ack");
    ASSERT_EQ(a->reply_to(a->op({{"op", "undo"}})).value("type", ""), "ack");
    ASSERT_EQ(http("PATCH", "/api/documents/" + id, R"({"name":"kept"})", {}, c.port).status, 200);
    // Two settings changes back to back, each naming one field: the second, applied while the
    // first is still being stored, keeps the first's field.
    const int s1 = a->send({{"type", "settings"}, {"up", "z"}});
    const int s2 = a->send({{"type", "settings"}, {"texel_floor", 2048}});
    EXPECT_EQ(a->reply_to(s1).value("type", ""), "ack");
    EXPECT_EQ(a->reply_to(s2).value("type", ""), "ack");
    hash = a->server_hash();
    EXPECT_EQ(a->local_hash(), hash);
  }
  EXPECT_EQ(stop_server(c), 0);
  Child c2 = start_server(bin, data.string(), g_env->web.string());
  ASSERT_NE(c2.port, 0);
  HttpResult info = http("GET", "/api/documents/" + id, {}, {}, c2.port);
  EXPECT_EQ(info.status, 200);
  if (info.status == 200) {
    EXPECT_EQ(json::parse(info.body)["name"], "kept");
    EXPECT_EQ(json::parse(info.body)["seq"], 3);
  }
  {
    auto b = Painter::join(id, "", 0, c2.port);
    b->snapshot();
    EXPECT_EQ(b->welcome["settings"].value("up", ""), "z") << b->welcome["settings"].dump();
    EXPECT_EQ(b->welcome["settings"].value("texel_floor", 0), 2048) << b->welcome["settings"].dump();
    EXPECT_EQ(b->local_hash(), hash);
    EXPECT_EQ(b->server_hash(), hash);
    // The token's undo history came back too: it undoes the stroke (seq 1).
    auto a = Painter::join(id, "&user=painter1", 0, c2.port);
    a->snapshot();
    json u = a->reply_to(a->op({{"op", "undo"}}));
    EXPECT_EQ(u.value("type", ""), "ack") << u.dump();
    json d = a->until([](const json& j) { return j.value("type", "") == "delta"; }, 30s, true);
    EXPECT_EQ(d.value("target_seq", 0), 1) << d.dump();
    EXPECT_EQ(a->local_hash(), a->server_hash());
  }
  EXPECT_EQ(http("DELETE", "/api/documents/" + id, {}, {}, c2.port).status, 204);
  EXPECT_EQ(stop_server(c2), 0);
  // Deleted for good: a third start does not bring it back.
  Child c3 = start_server(bin, data.string(), g_env->web.string());
  ASSERT_NE(c3.port, 0);
  EXPECT_EQ(http("GET", "/api/documents/" + id, {}, {}, c3.port).status, 404);
  EXPECT_EQ(stop_server(c3), 0);
  fs::remove_all(data);
}

// The sample keeps its paint with --data (a store of the server's own): a restart shows the
// same pixels; another mesh given as the sample starts afresh; the welcome says which it is.
// Material paint over the wire: roughness and metalness painted by one painter (colour off),
// then a fill of emission; a late joiner's copy (stacked patches) hashes as the server's, the
// eye dropper names the painted values, and after a restart the stored document is the same.
TEST(ServerProcess, MaterialPaintReachesEveryoneAndSurvivesARestart) {
  const std::string bin = std::string(CHAMELEON_BINARY_DIR) + "/chameleon";
  if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built";
  const fs::path data = fs::temp_directory_path() / ("chameleon-material-" + std::to_string(::getpid()));
  fs::remove_all(data);
  Child c = start_server(bin, data.string(), g_env->web.string());
  if (c.port == 0) {
    if (c.pid > 0) stop_server(c);
    FAIL() << "the server did not start";
  }
  Mesh m = load(kBunny);
  HttpResult up = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {}, c.port);
  ASSERT_EQ(up.status, 201) << up.body;
  const std::string id = json::parse(up.body)["id"];
  std::string hash;
  {
    auto a = Painter::join(id, "", 0, c.port);
    a->snapshot();
    json s = stroke(m, "front", line({250, 240}, {390, 240}, 20), 14, "#ff0000");
    s.erase("color");
    s["material"] = {{"color", false}, {"roughness", 0.25}, {"metalness", 1}};
    json ack = a->reply_to(a->op(s));
    ASSERT_EQ(ack.value("type", ""), "ack") << ack.dump();
    json bad = a->reply_to(a->op(json{{"op", "stroke"}, {"camera", s["camera"]}, {"points", s["points"]}, {"radius", 4},
                                     {"material", {{"color", false}}}}));
    EXPECT_EQ(bad.value("code", ""), "bad_value") << "a stroke that paints nothing: " << bad.dump();
    hash = a->server_hash();
    EXPECT_EQ(a->local_hash(), hash);
    EXPECT_TRUE(a->problems.empty()) << a->problems.front();
    // The eye dropper at the middle of the stroke.
    json pick = a->reply_to(a->send({{"type", "pick"}, {"camera", s["camera"]}, {"point", s["points"][10]}}));
    ASSERT_TRUE(pick.contains("material")) << pick.dump();
    EXPECT_NEAR(pick["material"]["roughness"].get<double>(), 0.25, 0.01);
    EXPECT_NEAR(pick["material"]["metalness"].get<double>(), 1.0, 0.01);
    auto late = Painter::join(id, "", 0, c.port);
    late->snapshot();
    EXPECT_EQ(late->local_hash(), hash) << "a late joiner decodes the stacked patches as they are";
  }
  EXPECT_EQ(stop_server(c), 0);
  Child c2 = start_server(bin, data.string(), g_env->web.string());
  ASSERT_NE(c2.port, 0);
  {
    auto b = Painter::join(id, "", 0, c2.port);
    b->snapshot();
    EXPECT_EQ(b->local_hash(), hash);
    EXPECT_EQ(b->server_hash(), hash) << "the store kept the channels";
  }
  EXPECT_EQ(stop_server(c2), 0);
  fs::remove_all(data);
}

TEST(ServerProcess, TheSampleKeepsItsPaintAcrossARestart) {
  const std::string bin = std::string(CHAMELEON_BINARY_DIR) + "/chameleon";
  if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built";
  const fs::path data = fs::temp_directory_path() / ("chameleon-sample-" + std::to_string(::getpid()));
  fs::remove_all(data);
  const std::string web = g_env->web.string();
  Child c = chameleon::test::start_serve(bin, {"--data", data.string(), "--web", web, "--sample", kBunny});
  ASSERT_NE(c.port, 0);
  Mesh m = load(kBunny);
  std::string hash, fresh;
  {
    auto a = Painter::join("sample", "&user=p", 0, c.port);
    a->snapshot();
    EXPECT_EQ(a->welcome.value("sample", ""), "stored") << a->welcome.dump();
    fresh = a->server_hash();
    ASSERT_EQ(a->reply_to(a->op(stroke(m, "front", line({250, 240}, {390, 240}, 20), 10, "#ff00ff"))).value("type", ""), "ack");
    hash = a->server_hash();
    ASSERT_NE(hash, fresh);
  }
  EXPECT_EQ(stop_server(c), 0);
  Child c2 = chameleon::test::start_serve(bin, {"--data", data.string(), "--web", web, "--sample", kBunny});
  ASSERT_NE(c2.port, 0);
  {
    auto b = Painter::join("sample", "&user=p", 0, c2.port);
    b->snapshot();
    EXPECT_EQ(b->server_hash(), hash) << "the sample's paint is back";
    EXPECT_EQ(b->local_hash(), hash);
    // Its painter's undo came back with it.
    EXPECT_EQ(b->reply_to(b->op({{"op", "undo"}})).value("type", ""), "ack");
    EXPECT_EQ(b->server_hash(), fresh);
    EXPECT_EQ(b->reply_to(b->op({{"op", "redo"}})).value("type", ""), "ack");
  }
  EXPECT_EQ(http("DELETE", "/api/documents/sample", {}, {}, c2.port).status, 403);
  EXPECT_EQ(stop_server(c2), 0);
  // Another mesh as the sample: it starts afresh.
  Child c3 = chameleon::test::start_serve(bin, {"--data", data.string(), "--web", web, "--sample", kMeshDir + "/suzanne.obj"});
  ASSERT_NE(c3.port, 0);
  {
    auto s = Painter::join("sample", "", 0, c3.port);
    s->snapshot();
    EXPECT_EQ(s->welcome.value("seq", -1), 0);
    EXPECT_EQ(s->welcome.value("faces", 0), load(kMeshDir + "/suzanne.obj").faces.size());
  }
  EXPECT_EQ(stop_server(c3), 0);
  // Without --data it is not kept, and says so.
  Child c4 = chameleon::test::start_serve(bin, {"--web", web, "--sample", kBunny});
  ASSERT_NE(c4.port, 0);
  {
    auto s = Painter::join("sample", "", 0, c4.port);
    s->snapshot();
    EXPECT_EQ(s->welcome.value("sample", ""), "memory");
  }
  EXPECT_EQ(stop_server(c4), 0);
  fs::remove_all(data);
}

// A model that rests on its lowest Z opens with Z up (the preset views follow it), the same
// model as it came Y up with Y; stored with the document.
TEST(ServerSession, TheUpAxisIsGuessedAtUpload) {
  const Mesh m = load(kBunny);
  std::string obj;
  for (const glm::vec3& p : m.positions) obj += "v " + std::to_string(p.x) + " " + std::to_string(-p.z) + " " + std::to_string(p.y) + "\n";
  for (const glm::uvec3& f : m.faces) obj += "f " + std::to_string(f.x + 1) + " " + std::to_string(f.y + 1) + " " + std::to_string(f.z + 1) + "\n";
  HttpResult up = http("POST", "/api/documents?name=zup.obj", obj);
  ASSERT_EQ(up.status, 201) << up.body;
  auto z = Painter::join(json::parse(up.body)["id"]);
  z->snapshot();
  EXPECT_EQ(z->welcome["settings"].value("up", ""), "z") << z->welcome.dump();
  auto y = Painter::join(upload(kBunny, "bunny.obj"));
  y->snapshot();
  EXPECT_EQ(y->welcome["settings"].value("up", ""), "y");
}

// The texel-density floor is a document setting (PROTOCOL.md §9.4): set by one painter, told to
// everyone, in a later joiner's welcome, and the strokes after it paint finer: the same stroke
// on a copy of the document without it brings fewer texels. A bad value is refused and the
// setting stays. The client copies and the server agree on every texel (hash).
TEST(ServerSession, TheTexelFloorIsSetForEveryoneAndStrokesAfterItPaintFiner) {
  const Mesh m = load(kBunny);
  const json op = stroke(m, "front", line({250, 250}, {390, 236}, 30), 6, "#dc1e1e");
  auto texels_of_stroke = [&](Painter& p) {
    std::map<PatchId, Image> before = p.patches;
    const int id = p.op(op);
    EXPECT_EQ(p.reply_to(id).value("type", ""), "ack");  // after its delta and patches
    size_t t = 0;
    for (const auto& [pid, img] : p.patches)
      if (!before.count(pid)) t += size_t(img.width) * size_t(img.height);
    return t;
  };
  const std::string plain_id = upload(kBunny, "bunny.obj"), id = upload(kBunny, "bunny.obj");
  auto plain = Painter::join(plain_id);
  plain->snapshot();
  const size_t as_painted = texels_of_stroke(*plain);
  auto a = Painter::join(id), b = Painter::join(id);
  a->snapshot();
  b->snapshot();
  EXPECT_EQ(a->welcome["settings"].value("texel_floor", -1), 0) << a->welcome.dump();
  const int bad = a->send({{"type", "settings"}, {"texel_floor", 100}});
  EXPECT_EQ(a->reply_to(bad).value("code", ""), "bad_value");
  const int set = a->send({{"type", "settings"}, {"texel_floor", 2048}});
  EXPECT_EQ(a->reply_to(set).value("type", ""), "ack");
  json told = b->until_type("settings");
  EXPECT_EQ(told.value("texel_floor", 0), 2048) << told.dump();
  EXPECT_EQ(told.value("up", ""), "y") << "a floor alone keeps the up axis";
  const size_t floored = texels_of_stroke(*a);
  std::printf("the same stroke: %zu new texels as painted, %zu with a 2048 floor\n", as_painted, floored);
  EXPECT_GT(floored, 4 * as_painted);
  b->until_type("delta");
  EXPECT_EQ(a->local_hash(), a->server_hash());
  EXPECT_EQ(b->local_hash(), a->server_hash());
  auto late = Painter::join(id);
  late->snapshot();
  EXPECT_EQ(late->welcome["settings"].value("texel_floor", 0), 2048);
  EXPECT_EQ(late->local_hash(), a->server_hash());
}

TEST(ServerSession, RequestsOverTheRateLimitAreRefusedAndTheConnectionGoesOn) {
  const std::string id = upload(kBunny, "bunny.obj");
  auto a = Painter::join(id);
  a->snapshot();
  // The test server allows 1000 requests per second (burst 1000): 1500 at once must hit it.
  std::string burst;
  int first = 0;
  for (int i = 0; i < 1500; ++i) {
    const int rid = a->next_id++;
    if (!first) first = rid;
    ASSERT_TRUE(a->ws->send_text(json{{"type", "hash"}, {"id", rid}}.dump()));
  }
  int limited = 0, answered = 0;
  while (answered + limited < 1500) {
    json j = a->until([](const json& m) { return m.value("type", "") == "hash" || m.value("type", "") == "error"; });
    ASSERT_FALSE(j.is_null());
    if (j["type"] == "error") {
      EXPECT_EQ(j["code"], "rate_limited");
      ++limited;
    } else {
      ++answered;
    }
  }
  EXPECT_GT(limited, 0);
  EXPECT_GE(answered, 1000);
  std::this_thread::sleep_for(1100ms);
  EXPECT_FALSE(a->server_hash().empty());
}

// History's memory (--undo-mib) as a client sees it. With --data, patches only undo can reach
// leave memory and are read back from the store: undoing a whole session brings back the
// untouched model, and every client agrees. Without --data the oldest steps go and the user is
// told how deep undo goes (undo_depth), and welcome says the budget.
TEST(ServerSession, UndoBeyondTheMemoryBudgetIsExact) {
  for (const bool with_data : {true, false}) {
    const fs::path data = fs::temp_directory_path() / ("chameleon-undo-" + std::to_string(::getpid()));
    fs::remove_all(data);
    ServerOptions o;
    o.renderer = EglRenderer::factory();
    o.port = 0;
    o.hub.limits.ops_per_second = 1000;
    o.hub.document.undo_bytes = 192 << 10;
    if (with_data) o.hub.data_dir = data.string();
    std::string err;
    auto srv = Server::create(o, &err);
    ASSERT_TRUE(srv) << err;
    srv->start();
    HttpResult up = http("POST", "/api/documents?name=bunny.obj", read_all(kBunny), {}, srv->port());
    ASSERT_EQ(up.status, 201) << up.body;
    const std::string id = json::parse(up.body)["id"];
    auto a = Painter::join(id, "&user=u1", 0, srv->port());
    a->snapshot();
    EXPECT_EQ(a->welcome["limits"].value("undo_bytes", 0), 192 << 10);
    const std::string fresh = a->server_hash();
    Mesh m = load(kBunny);
    const char* views[] = {"front", "left", "back", "right"};
    int strokes = 0;
    for (int i = 0; i < 40; ++i) {
      const float y = 200.0f + float((i * 37) % 90), x = 230.0f + float((i * 53) % 80);
      json r = a->reply_to(a->op(stroke(m, views[i % 4], line({x, y}, {x + 90, y + 15}, 20), 14, "#ff0000")));
      if (r.value("type", "") == "ack") ++strokes;
    }
    ASSERT_GT(strokes, 30);
    int undone = 0;
    for (int i = 0; i < strokes; ++i) {
      json r = a->reply_to(a->op({{"op", "undo"}}));
      if (r.value("type", "") != "ack") {
        EXPECT_FALSE(with_data) << r.dump();
        EXPECT_EQ(r.value("code", ""), "nothing_to_undo") << r.dump();
        break;
      }
      ++undone;
    }
    EXPECT_EQ(a->local_hash(), a->server_hash());
    if (with_data) {
      EXPECT_EQ(undone, strokes);
      EXPECT_EQ(a->server_hash(), fresh);
    } else {
      EXPECT_LT(undone, strokes);
      json told = a->until([](const json& j) { return j.value("type", "") == "undo_depth"; }, 1s, true);
      ASSERT_FALSE(told.is_null()) << "the user was not told that undo steps were dropped";
      EXPECT_EQ(told.value("user", 0u), a->welcome.value("user", 1u));
      EXPECT_EQ(told.value("reason", ""), "memory");
    }
    // A late joiner sees the same state.
    auto b = Painter::join(id, "", 0, srv->port());
    b->snapshot();
    EXPECT_EQ(b->local_hash(), a->server_hash());
    a.reset();
    b.reset();
    srv.reset();
    fs::remove_all(data);
  }
}

// Refinement over the wire (PROTOCOL.md §9.9): a dot on a big face of a 12-face box halves it;
// every client gets the records before the FACES that name the new faces, a late joiner gets
// them in its snapshot, and all hold the server's state (equal hashes).
TEST(ServerSession, RefinementReachesEveryClient) {
  const std::string path = kMeshDir + "/gltf/Box-draco.glb";
  const std::string doc = upload(path, "box.glb");
  const Mesh mesh = load(path);
  auto a = Painter::join(doc), b = Painter::join(doc);
  a->snapshot();
  b->snapshot();
  ASSERT_EQ(a->welcome["v"], protocol::kSessionVersion);
  // Close to one face: it covers the view, far more than a 4 px dot needs.
  const Bounds bb = mesh_bounds(mesh);
  const glm::vec3 mid = bb.centre(), size = bb.hi - bb.lo;
  const Camera close = look_at_camera(mid + glm::vec3(0.03f, 0.02f, 1.2f * size.z), mid + glm::vec3(0.03f, 0.02f, 0.0f), {0, 1, 0},
                                      30.0f, 640, 480, 0.01f, 100.0f);
  const int id = a->op({{"op", "stroke"}, {"camera", protocol::encode_camera(close)}, {"points", json::array({{320, 240}})},
                        {"radius", 4}, {"color", "#ff0000"}});
  json r = a->reply_to(id);
  ASSERT_EQ(r.value("type", ""), "ack") << r.dump();
  b->until([&](const json& j) { return j.value("type", "") == "delta" && j["seq"] == r["seq"]; });
  ASSERT_FALSE(a->records.empty()) << "no refinement on a box face";
  EXPECT_EQ(b->records.size(), a->records.size());
  EXPECT_EQ(a->entries.size(), mesh.faces.size() + 2 * a->records.size());
  const std::string h = a->server_hash();
  EXPECT_EQ(a->local_hash(), h);
  EXPECT_EQ(b->local_hash(), h);
  auto c = Painter::join(doc);
  c->snapshot();
  EXPECT_EQ(c->records.size(), a->records.size());
  EXPECT_EQ(c->local_hash(), h);
  // Undo goes back to the look before (the refinement stays): the clients agree again.
  const int u = a->op({{"op", "undo"}});
  ASSERT_EQ(a->reply_to(u).value("type", ""), "ack");
  c->until_type("delta");
  const std::string h2 = a->server_hash();
  EXPECT_EQ(a->local_hash(), h2);
  EXPECT_EQ(c->local_hash(), h2);
}

// An imported JPEG texture goes to clients as a JPEG (PROTOCOL.md §9.3), not as its PNG: the
// helmet's snapshot is a few times smaller, and the client holds the texture it shows.
TEST(ServerSession, ImportedJpegTexturesTravelAsJpeg) {
  // A server with the default send queue (the shared one's 1 MiB is less than the texture).
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  std::string err;
  auto srv = Server::create(o, &err);
  ASSERT_TRUE(srv) << err;
  srv->start();
  const std::string path = kMeshDir + "/gltf/DamagedHelmet.glb";
  HttpResult up = http("POST", "/api/documents?name=helmet.glb", read_all(path), {}, srv->port());
  ASSERT_EQ(up.status, 201) << up.body;
  auto a = Painter::join(json::parse(up.body)["id"], "", 0, srv->port());
  a->snapshot();
  EXPECT_TRUE(a->problems.empty()) << a->problems.front();
  EXPECT_EQ(a->looks, 1u) << "a glTF's snapshot carries its materials (LOOK)";
  const Mesh mesh = load(path);
  ASSERT_TRUE(mesh.has_texture());
  // The base colour's patch: the texture with its REPEAT border, as the client decoded it.
  bool found = false;
  for (const auto& [id, img] : a->patches)
    if (img.width == mesh.texture->width + 4 && img.height == mesh.texture->height + 4) {
      found = true;
      double se = 0;
      for (int y = 0; y < mesh.texture->height; y += 7)
        for (int x = 0; x < mesh.texture->width; x += 7) {
          const Rgba8 p = img.at(x + 2, y + 2), q = mesh.texture->at(x, y);
          se += (double(p.r) - q.r) * (double(p.r) - q.r) + (double(p.g) - q.g) * (double(p.g) - q.g) + (double(p.b) - q.b) * (double(p.b) - q.b);
        }
      const double n = 3.0 * double((mesh.texture->height + 6) / 7) * double((mesh.texture->width + 6) / 7);
      const double psnr = 10.0 * std::log10(255.0 * 255.0 / std::max(se / n, 1e-9));
      std::printf("helmet base colour on the wire: %.1f dB against the file's texture\n", psnr);
      EXPECT_GE(psnr, 35.0);
    }
  EXPECT_TRUE(found);
  EXPECT_GT(a->jpeg_patches, 0u);
}
