// Fair painting under a starving load (docs/deploy.md "On a network"): one connection sends, on
// document A, the most expensive operations the server's limits admit (a 4K viewport, a brush
// sweeping the most pixels allowed; fills from a 4K viewport), as fast as its rate limit lets it; a
// painter on document B sends an ordinary stroke every 100 ms and times each round trip (sent ->
// its ack). Reports the painter's median and p99 (ms) with and without the load, and what one of
// the attacker's operations costs the server (apply_ms). Prints one JSON object.
//
//   bench_starve [--seconds S] [--gl-threads N] [--max-brush-pixels N] [--data DIR] [--mesh-dir DIR]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "bench_util.h"
#include "camera.h"
#include "egl_renderer.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "server.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace {

// Median, p99, max, mean (bench_util.h) and the count, in milliseconds.
json stats(const std::vector<double>& v) {
  json s = bench::summary(v);
  s["n"] = v.size();
  return s;
}

std::unique_ptr<WsClient> join(uint16_t port, const std::string& doc) {
  std::string err;
  auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + doc, &err);
  if (!ws) {
    std::fprintf(stderr, "bench_starve: %s\n", err.c_str());
    std::exit(1);
  }
  for (;;) {
    auto m = ws->read(std::chrono::seconds(60), &err);
    if (!m) std::exit(1);
    if (!m->binary && json::parse(m->data)["type"] == "snapshot") return ws;
  }
}

bool meshio_read(const std::string& path, std::string& out) {
  FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return false;
  char buf[65536];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) out.append(buf, n);
  std::fclose(f);
  return true;
}

std::string upload(uint16_t port, const std::string& path) {
  std::string err;
  std::string bytes;
  if (!meshio_read(path, bytes)) std::exit(1);
  auto r = http_request("127.0.0.1", port, "POST", "/api/documents?name=" + path.substr(path.rfind('/') + 1), bytes, {}, &err);
  if (!r || r->status != 201) {
    std::fprintf(stderr, "bench_starve: upload: %s\n", r ? r->body.c_str() : err.c_str());
    std::exit(1);
  }
  return json::parse(r->body)["id"];
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 10;
  int gl_threads = int(std::max(1u, std::thread::hardware_concurrency()));
  std::string mesh_dir = CHAMELEON_MESH_DIR;
  uint64_t brush = 0;    // 0: the server's default
  std::string data_dir;  // --data: documents in a SQLite store (what `scripts/run.sh` serves)
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--seconds") && i + 1 < argc) seconds = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--gl-threads") && i + 1 < argc) gl_threads = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--mesh-dir") && i + 1 < argc) mesh_dir = argv[++i];
    else if (!std::strcmp(argv[i], "--max-brush-pixels") && i + 1 < argc) brush = std::strtoull(argv[++i], nullptr, 10);
    else if (!std::strcmp(argv[i], "--data") && i + 1 < argc) data_dir = argv[++i];
    else {
      std::fprintf(stderr, "usage: bench_starve [--seconds S] [--gl-threads N] [--max-brush-pixels N] [--data DIR] [--mesh-dir DIR]\n");
      return 2;
    }
  }
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  o.hub.gl_threads = gl_threads;
  if (brush) o.hub.limits.max_brush_pixels = brush;
  o.hub.data_dir = data_dir;
  std::string err;
  auto srv = Server::create(o, &err);
  if (!srv) {
    std::fprintf(stderr, "bench_starve: %s\n", err.c_str());
    return 1;
  }
  srv->start();
  const service::Limits lim = o.hub.limits;
  const std::string mesh_path = mesh_dir + "/armadillo-50k.obj";
  auto loaded = load_mesh_file(mesh_path);
  const Mesh& mesh = std::get<Mesh>(loaded);
  const std::string a = upload(srv->port(), mesh_path), b = upload(srv->port(), mesh_path);

  // The attacker's operations: a 4K camera, and a stroke whose brush sweeps just under the
  // limit (a radius-600 line across the model), or a fill from that camera.
  const Camera big = *preset_view("front", mesh_bounds(mesh), 3840, 2160);
  auto costly = [&](int n) {
    if (n % 4 == 3) return json{{"op", "fill"}, {"camera", protocol::encode_camera(big)}, {"point", {1920, 1080}},
                                {"color", n % 8 == 3 ? "#ff0000" : "#0000ff"}};
    StrokeOp s;
    s.camera = big;
    s.radius = float(std::min(600.0, std::sqrt(double(lim.max_brush_pixels) * 0.4 / (2 * 3.14159265))));
    const double caps = 2 * 3.14159265 * s.radius * s.radius;
    const double len = (double(lim.max_brush_pixels) * 0.98 - caps) / (2 * s.radius);
    const float y = 700.0f + float(n % 7) * 100.0f;
    for (int k = 0; k <= 32; ++k) s.points.push_back({1920.0f - float(len) / 2 + float(len) * float(k) / 32.0f, y});
    s.color = {uint8_t(n * 37), uint8_t(n * 91), 200, 255};
    return protocol::encode_operation(s);
  };
  const Camera small = *preset_view("front", mesh_bounds(mesh), 1280, 720);
  auto ordinary = [&](int n) {
    StrokeOp s;
    s.camera = small;
    s.radius = 8;
    const float y = 300.0f + float(n % 20) * 6.0f;
    for (int k = 0; k < 20; ++k) s.points.push_back({560.0f + 8.0f * float(k), y});
    s.color = {30, uint8_t(n * 11), 30, 255};
    return protocol::encode_operation(s);
  };

  auto victim_run = [&](bool loaded_run, std::vector<double>& attacker_apply, int& attacker_sent, int& refused) {
    std::atomic<bool> stop{false};
    std::thread attacker;
    if (loaded_run) {
      attacker = std::thread([&] {
        auto ws = join(srv->port(), a);
        // As fast as the rate limit admits: 60 a second; the replies are read as they come.
        const auto period = std::chrono::duration<double>(1.0 / lim.ops_per_second);
        auto next = Clock::now();
        int n = 0;
        while (!stop.load()) {
          if (Clock::now() >= next) {
            json m = {{"type", "op"}, {"id", ++n}, {"op", costly(n)}};
            ws->send_text(m.dump());
            ++attacker_sent;
            next += std::chrono::duration_cast<Clock::duration>(period);
          }
          auto r = ws->read(std::chrono::milliseconds(2), nullptr);
          if (r && !r->binary) {
            json j = json::parse(r->data);
            if (j["type"] == "delta" && j.contains("apply_ms")) attacker_apply.push_back(j["apply_ms"]);
            if (j["type"] == "error") ++refused;
          }
        }
      });
      std::this_thread::sleep_for(std::chrono::seconds(2));  // the queue fills
    }
    auto ws = join(srv->port(), b);
    std::vector<double> rtt;
    const auto end = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
    for (int n = 1; Clock::now() < end; ++n) {
      const auto t0 = Clock::now();
      ws->send_text(json{{"type", "op"}, {"id", n}, {"op", ordinary(n)}}.dump());
      for (;;) {
        auto m = ws->read(std::chrono::seconds(60), nullptr);
        if (!m) std::exit(1);
        if (m->binary) continue;
        json j = json::parse(m->data);
        if ((j["type"] == "ack" || j["type"] == "error") && j["id"] == n) break;
      }
      if (n > 3) rtt.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
      std::this_thread::sleep_until(t0 + std::chrono::milliseconds(100));
    }
    stop = true;
    if (attacker.joinable()) attacker.join();
    return rtt;
  };
  std::vector<double> none_apply, apply;
  int none_sent = 0, sent = 0, none_refused = 0, refused = 0;
  json out;
  out["gl_renderer"] = srv->hub().gl_renderer();
  out["gl_threads"] = gl_threads;
  out["hardware_threads"] = std::thread::hardware_concurrency();
  out["mesh"] = "armadillo-50k.obj (both documents)";
  out["store"] = data_dir.empty() ? "none (memory only: history past --undo-mib drops undo steps on the worker)" : "SQLite in " + data_dir;
  out["limits"] = {{"max_viewport_pixels", lim.max_viewport_pixels}, {"max_brush_pixels", lim.max_brush_pixels},
                   {"ops_per_second", lim.ops_per_second}};
  out["victim_alone"] = stats(victim_run(false, none_apply, none_sent, none_refused));
  out["victim_under_load"] = stats(victim_run(true, apply, sent, refused));
  out["attacker"] = {{"sent", sent}, {"refused", refused}, {"apply", stats(apply)}};
  const double alone = out["victim_alone"]["p99"], loaded_p99 = out["victim_under_load"]["p99"];
  out["p99_ratio"] = loaded_p99 / std::max(1e-9, alone);
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
