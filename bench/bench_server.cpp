// Paint server benchmark over loopback (figures in docs/measured.md): stroke round trip (sent ->
// own delta received), median and p99, for 1 client and for 16 clients on 4 documents, each sending
// a 50-point stroke every 250 ms; snapshot bytes and time for a painted 50k-face model; Draco bytes
// against raw arrays. Prints one JSON object.
//
//   bench_server [--seconds S] [--mesh-dir DIR] [--strokes N] [--data DIR]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "egl_renderer.h"
#include "camera.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "server.h"
#include "draco_codec.h"
#include "wire.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using namespace chameleon::protocol;
using namespace chameleon::service;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace {

double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

json stats(std::vector<double> v) {
  if (v.empty()) return json{{"n", 0}};
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v[std::min(v.size() - 1, size_t(p * double(v.size() - 1) + 0.5))]; };
  double sum = 0;
  for (double x : v) sum += x;
  return json{{"n", v.size()}, {"median_ms", q(0.5)}, {"p90_ms", q(0.9)}, {"p99_ms", q(0.99)},
              {"max_ms", v.back()}, {"mean_ms", sum / double(v.size())}};
}

Mesh load(const std::string& path) {
  auto r = load_mesh_file(path);
  if (auto* e = std::get_if<MeshError>(&r)) {
    std::fprintf(stderr, "bench_server: %s\n", e->message().c_str());
    std::exit(1);
  }
  return std::get<Mesh>(std::move(r));
}

// A 50-point stroke across the middle of the model from one of the preset views.
std::string stroke_message(const Mesh& mesh, std::mt19937& rng, int id, const char* view, float spread = 40.0f) {
  static thread_local std::map<std::string, Camera> cams;
  auto it = cams.find(view);
  if (it == cams.end()) it = cams.emplace(view, *preset_view(view, mesh_bounds(mesh), 640, 480)).first;
  std::uniform_real_distribution<float> u(-spread, spread);
  const glm::vec2 c(320.0f, 240.0f);
  const glm::vec2 a = c + glm::vec2(u(rng), u(rng)), b = c + glm::vec2(u(rng), u(rng));
  json pts = json::array();
  for (int i = 0; i < 50; ++i) {
    const glm::vec2 p = a + (b - a) * (float(i) / 49.0f);
    pts.push_back({p.x, p.y});
  }
  static const char* colours[] = {"#e6194b", "#3cb44b", "#ffe119", "#4363d8", "#f58231", "#911eb4"};
  json op = {{"op", "stroke"}, {"camera", protocol::encode_camera(it->second)}, {"points", pts}, {"radius", 6},
             {"color", colours[id % 6]}};
  return json{{"type", "op"}, {"id", id}, {"op", op}}.dump();
}

struct RttResult {
  std::vector<double> rtt, apply, queue;
  int errors = 0;
};

// One painter: every `period` sends a stroke and times it until its own delta arrives, reading
// everybody else's deltas meanwhile.
void painter(uint16_t port, const std::string& doc, const Mesh& mesh, int seed, double seconds,
             std::chrono::milliseconds period, RttResult& out, std::atomic<int>& ready, int total) {
  std::string err;
  auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + doc, &err);
  if (!ws) {
    std::fprintf(stderr, "bench_server: connect: %s\n", err.c_str());
    std::exit(1);
  }
  uint32_t me = 0;
  for (;;) {  // snapshot
    auto m = ws->read(std::chrono::seconds(60), &err);
    if (!m) {
      std::fprintf(stderr, "bench_server: snapshot: %s\n", err.c_str());
      std::exit(1);
    }
    if (m->binary) continue;
    json j = json::parse(m->data);
    if (j["type"] == "welcome") me = j["client"];
    if (j["type"] == "snapshot") break;
  }
  std::mt19937 rng{static_cast<uint32_t>(seed)};
  static const char* views[] = {"front", "left", "right", "back"};
  int id = 1;
  // Warm-up (not measured): the first renders of a process JIT their shaders (15-57 ms on llvmpipe).
  for (int w = 0; w < 3; ++w) {
    const int want = id++;
    ws->send_text(stroke_message(mesh, rng, want, views[w % 4]));
    for (;;) {
      auto m = ws->read(std::chrono::seconds(60), &err);
      if (!m) std::exit(1);
      if (m->binary) continue;
      json j = json::parse(m->data);
      if ((j["type"] == "ack" || j["type"] == "error") && j["id"] == want) break;
    }
  }
  ready.fetch_add(1);
  while (ready.load() < total) ws->read(std::chrono::milliseconds(1), nullptr);
  const auto start = Clock::now();
  const auto end = start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  auto next = start + std::chrono::milliseconds(rng() % uint32_t(period.count()));
  while (next < end) {
    // Idle until the tick, consuming other painters' traffic.
    for (auto now = Clock::now(); now < next; now = Clock::now()) {
      auto left = std::chrono::duration_cast<std::chrono::milliseconds>(next - now);
      if (left.count() < 1) break;
      ws->read(left, nullptr);
    }
    const std::string msg = stroke_message(mesh, rng, id, views[(seed + id) % 4]);
    const auto t0 = Clock::now();
    ws->send_text(msg);
    const int want = id++;
    for (;;) {
      auto m = ws->read(std::chrono::seconds(30), &err);
      if (!m) {
        std::fprintf(stderr, "bench_server: read: %s\n", err.c_str());
        std::exit(1);
      }
      if (m->binary) continue;
      json j = json::parse(m->data);
      if (j["type"] == "delta" && j["client"] == me) {
        out.rtt.push_back(ms_since(t0));
        out.apply.push_back(j.value("apply_ms", 0.0));
        out.queue.push_back(j.value("queue_ms", 0.0));
        break;
      }
      if (j["type"] == "error" && j["id"] == want) {
        ++out.errors;
        break;
      }
    }
    next += period;
  }
  ws->close();
}

json run_rtt(Server& srv, const std::vector<std::string>& docs, const Mesh& mesh, int clients_per_doc, double seconds) {
  const int total = int(docs.size()) * clients_per_doc;
  std::vector<RttResult> res(static_cast<size_t>(total));
  std::vector<std::thread> threads;
  std::atomic<int> ready{0};
  for (int i = 0; i < total; ++i)
    threads.emplace_back(painter, srv.port(), docs[size_t(i) % docs.size()], std::cref(mesh), 1000 + i, seconds,
                         std::chrono::milliseconds(250), std::ref(res[size_t(i)]), std::ref(ready), total);
  for (auto& t : threads) t.join();
  std::vector<double> all, apply, queue;
  int errors = 0;
  for (auto& r : res) {
    all.insert(all.end(), r.rtt.begin(), r.rtt.end());
    apply.insert(apply.end(), r.apply.begin(), r.apply.end());
    queue.insert(queue.end(), r.queue.begin(), r.queue.end());
    errors += r.errors;
  }
  json j = stats(all);
  j["server_apply"] = stats(apply);
  j["server_gl_queue_wait"] = stats(queue);
  j["clients"] = total;
  j["documents"] = docs.size();
  j["errors"] = errors;
  j["seconds"] = seconds;
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 10;
  int paint_strokes = 150;
  std::string mesh_dir = CHAMELEON_MESH_DIR;
  std::string data_dir;  // --data: documents go through the SQLite store (commit before the delta)
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--seconds") && i + 1 < argc) seconds = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--mesh-dir") && i + 1 < argc) mesh_dir = argv[++i];
    else if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) paint_strokes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--data") && i + 1 < argc) data_dir = argv[++i];
    else {
      std::fprintf(stderr, "usage: bench_server [--seconds S] [--mesh-dir DIR] [--strokes N] [--data DIR]\n");
      return 2;
    }
  }
  const std::string bunny = mesh_dir + "/bunny-npm-lowres.obj";
  const std::string armadillo = mesh_dir + "/armadillo-50k.obj";

  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  o.hub.limits.ops_per_second = 1000;
  o.hub.data_dir = data_dir;
  std::string err;
  auto srv = Server::create(o, &err);
  if (!srv) {
    std::fprintf(stderr, "bench_server: %s\n", err.c_str());
    return 1;
  }
  srv->start();
  json out;
  out["gl_renderer"] = srv->hub().gl_renderer();
  out["hardware_threads"] = std::thread::hardware_concurrency();
  out["store"] = data_dir.empty() ? "none (memory only)" : "SQLite, synchronous=FULL, in " + data_dir;

  // Draco against raw arrays.
  json draco = json::array();
  for (const std::string& path : {bunny, armadillo}) {
    Mesh m = load(path);
    const size_t raw = m.positions.size() * 12 + m.faces.size() * 12;
    json row = {{"mesh", path.substr(path.rfind('/') + 1)}, {"faces", m.faces.size()}, {"vertices", m.positions.size()},
                {"raw_bytes", raw}};
    for (auto [name, bits, seq] : {std::tuple{"sequential_q16", 16, true}, std::tuple{"sequential_q14", 14, true},
                                   std::tuple{"sequential_lossless", 0, true}, std::tuple{"edgebreaker_q16", 16, false}}) {
      const auto t0 = Clock::now();
      const std::string d = encode_draco(m, bits, &err, seq);
      const double ms = ms_since(t0);
      row[name] = {{"bytes", d.size()}, {"ratio", double(raw) / double(std::max<size_t>(1, d.size()))}, {"encode_ms", ms}};
    }
    row["used"] = "sequential_q16";
    draco.push_back(row);
  }
  out["draco"] = draco;

  // Round trips.
  const Mesh bunny_mesh = load(bunny);
  auto make_doc = [&](const std::string& path) {
    auto r = srv->hub().create_document_from_file(path);
    if (auto* e = std::get_if<ServiceError>(&r)) {
      std::fprintf(stderr, "bench_server: %s\n", e->reason.c_str());
      std::exit(1);
    }
    return std::get<DocInfo>(r).id;
  };
  out["rtt_1_client"] = run_rtt(*srv, {make_doc(bunny)}, bunny_mesh, 1, seconds);
  std::vector<std::string> four;
  for (int i = 0; i < 4; ++i) four.push_back(make_doc(bunny));
  out["rtt_16_clients_4_docs"] = run_rtt(*srv, four, bunny_mesh, 4, seconds);
  out["rtt_setup"] = "bunny-npm-lowres.obj (3674 faces); each client: 3 warm-up strokes, then a 50-point stroke "
                     "(radius 6 px, 640x480 preset views) every 250 ms; round trip = send -> own delta text received";

  // Snapshot of a painted 50k-face model.
  {
    const Mesh arm = load(armadillo);
    const std::string id = make_doc(armadillo);
    auto ws = WsClient::connect("127.0.0.1", srv->port(), "/ws?doc=" + id, &err);
    std::mt19937 rng(7);
    static const char* views[] = {"front", "left", "right", "back", "top"};
    int acks = 0, errors = 0;
    const auto tp = Clock::now();
    for (int i = 1; i <= paint_strokes; ++i) ws->send_text(stroke_message(arm, rng, i, views[i % 5], 90.0f));
    while (acks + errors < paint_strokes) {
      auto m = ws->read(std::chrono::seconds(120), &err);
      if (!m) {
        std::fprintf(stderr, "bench_server: painting: %s\n", err.c_str());
        return 1;
      }
      if (m->binary) continue;
      json j = json::parse(m->data);
      if (j["type"] == "ack") ++acks;
      if (j["type"] == "error" && !j["id"].is_null()) ++errors;
    }
    const double paint_ms = ms_since(tp);
    ws->close();
    auto info = srv->hub().info(id);
    const auto t0 = Clock::now();
    auto late = WsClient::connect("127.0.0.1", srv->port(), "/ws?doc=" + id, &err);
    size_t mesh_bytes = 0, patch_bytes = 0, faces_bytes = 0, text_bytes = 0, patches = 0;
    double first_ms = -1;
    for (;;) {
      auto m = late->read(std::chrono::seconds(60), &err);
      if (!m) {
        std::fprintf(stderr, "bench_server: snapshot: %s\n", err.c_str());
        return 1;
      }
      if (first_ms < 0) first_ms = ms_since(t0);
      if (m->binary) {
        auto h = parse_header(m->data);
        if (h->kind == Kind::Mesh) mesh_bytes += m->data.size();
        if (h->kind == Kind::Patch) patch_bytes += m->data.size(), ++patches;
        if (h->kind == Kind::Faces) faces_bytes += m->data.size();
        continue;
      }
      text_bytes += m->data.size();
      if (json::parse(m->data)["type"] == "snapshot") break;
    }
    const double snap_ms = ms_since(t0);
    out["snapshot_armadillo_50k"] = {
        {"painted_strokes", acks},    {"stroke_errors", errors},       {"paint_ms", paint_ms},
        {"doc_seq", info ? info->seq : 0},
        {"live_patches", patches},    {"mesh_draco_bytes", mesh_bytes}, {"patch_png_bytes", patch_bytes},
        {"faces_bytes", faces_bytes}, {"text_bytes", text_bytes},
        {"total_bytes", mesh_bytes + patch_bytes + faces_bytes + text_bytes},
        {"connect_to_first_message_ms", first_ms}, {"connect_to_snapshot_done_ms", snap_ms}};
  }
  srv->stop();
  srv.reset();
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
