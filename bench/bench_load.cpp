// Load benchmark (docs/deploy.md "On a network"; figures in docs/measured.md): 64 WebSocket
// connections on 8 documents (8 per document), each sending a 50-point stroke every second for
// --seconds (default 60). Counts errors (error replies, failed connects, dropped connections,
// strokes whose delta never came) and times every stroke from send to the sender's own delta
// (median, p99). The server runs in a child process (forked before any thread exists), so its peak
// memory (VmHWM of /proc/PID/status) is the server's alone; VmRSS is sampled every second to show
// whether memory stays bounded. Prints one JSON object.
//
//   bench_load [--seconds N] [--clients N] [--documents N] [--mesh PATH] [--data DIR]
//              [--period-ms N] [--threads N] [--undo-steps N] [--collect-every N]
//
// --undo-steps sets the server's undo steps kept per user (default: the server's, 10000) and
// --collect-every the server's collection period (ops per document; default 500). Every stroke's
// patch stays reachable while its undo step is kept, so with the defaults the server's memory grows
// with the painting (about 30 KB per 50-point stroke on the bunny; 8 documents x 8 strokes/s
// reach no collection in 60 s); with e.g. --undo-steps 20 --collect-every 100 it levels off.
//
// A benchmark, not a test: it asserts nothing about time.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <set>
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
#include "server_child.h"
#include "ws_client.h"

using namespace chameleon;
using namespace chameleon::net;
using namespace chameleon::protocol;
using namespace chameleon::service;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace {

json stats(std::vector<double> v) {
  if (v.empty()) return json{{"n", 0}};
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v[std::min(v.size() - 1, size_t(p * double(v.size() - 1) + 0.5))]; };
  double sum = 0;
  for (double x : v) sum += x;
  return json{{"n", v.size()}, {"median_ms", q(0.5)}, {"p90_ms", q(0.9)}, {"p99_ms", q(0.99)},
              {"max_ms", v.back()}, {"mean_ms", sum / double(v.size())}};
}


std::string read_all(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

struct ClientTally {
  std::vector<double> rtt;
  long sent = 0, acked = 0, error_replies = 0, off_model = 0, lost = 0, connect_failures = 0, drops = 0;
  std::map<std::string, long> error_codes;
};

std::string stroke_message(const Camera& cam, std::mt19937& rng, int id) {
  std::uniform_real_distribution<float> u(-25.0f, 25.0f);  // stays on the bunny from every preset view
  const glm::vec2 c(320.0f, 240.0f);
  const glm::vec2 a = c + glm::vec2(u(rng), u(rng)), b = c + glm::vec2(u(rng), u(rng));
  json pts = json::array();
  for (int i = 0; i < 50; ++i) {
    const glm::vec2 p = a + (b - a) * (float(i) / 49.0f);
    pts.push_back({p.x, p.y});
  }
  static const char* colours[] = {"#e6194b", "#3cb44b", "#ffe119", "#4363d8", "#f58231", "#911eb4"};
  json op = {{"op", "stroke"}, {"camera", protocol::encode_camera(cam)}, {"points", pts}, {"radius", 6},
             {"color", colours[id % 6]}};
  return json{{"type", "op"}, {"id", id}, {"op", op}}.dump();
}

// One connection: a stroke every `period` (phase-shifted at random), pipelined: the next one goes
// out on time whether or not the previous delta came. RTT = send -> own delta.
void painter(uint16_t port, const std::string& doc, const std::vector<Camera>& cams, int seed, Clock::time_point start,
             Clock::time_point end, std::chrono::milliseconds period, ClientTally& out, std::atomic<int>& ready) {
  std::string err;
  auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + doc, &err);
  if (!ws) {
    ++out.connect_failures;
    ready.fetch_add(1);
    return;
  }
  long me = -1;
  for (;;) {
    auto m = ws->read(std::chrono::seconds(60), &err);
    if (!m) {
      ++out.connect_failures;
      ready.fetch_add(1);
      return;
    }
    if (m->binary) continue;
    json j = json::parse(m->data, nullptr, false);
    if (j.value("type", "") == "welcome") me = j.value("client", -1L);
    if (j.value("type", "") == "snapshot") break;
  }
  ready.fetch_add(1);
  std::mt19937 rng{uint32_t(seed)};
  std::map<int, Clock::time_point> pending;  // id -> send time, ascending = the server's order for us
  std::set<int> unacked;                     // ids without their ack (or error) yet
  int id = 1;
  auto next = start + std::chrono::milliseconds(rng() % uint32_t(period.count()));
  const auto drain_end = end + std::chrono::seconds(30);
  for (;;) {
    const auto now = Clock::now();
    if (now >= next && next < end) {
      if (!ws->send_text(stroke_message(cams[size_t(seed + id) % cams.size()], rng, id), &err)) {
        ++out.drops;
        break;
      }
      unacked.insert(id);
      pending.emplace(id++, Clock::now());
      ++out.sent;
      next += period;
      continue;
    }
    if (next >= end && ((pending.empty() && unacked.empty()) || now >= drain_end)) break;
    auto until = next < end ? next : drain_end;
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - now);
    auto m = ws->read(std::max(left, std::chrono::milliseconds(1)), &err);
    if (!m) {
      if (err != "timed out") {  // closed or failed
        ++out.drops;
        break;
      }
      continue;
    }
    if (m->binary) continue;
    const auto t = Clock::now();
    json j = json::parse(m->data, nullptr, false);
    const std::string type = j.value("type", "");
    if (type == "delta" && j.value("client", -2L) == me && !pending.empty()) {
      out.rtt.push_back(std::chrono::duration<double, std::milli>(t - pending.begin()->second).count());
      pending.erase(pending.begin());
    } else if (type == "ack") {
      ++out.acked;
      if (j.contains("id") && j["id"].is_number_integer()) unacked.erase(j["id"].get<int>());
    } else if (type == "error") {
      // off_model is the engine's answer to a stroke that missed the model (geometry of the
      // random stroke, not a failure of the server); counted apart.
      if (j.value("code", "") == "off_model") ++out.off_model;
      else ++out.error_replies;
      ++out.error_codes[j.value("code", "?")];
      if (j.contains("id") && j["id"].is_number_integer()) {
        pending.erase(j["id"].get<int>());
        unacked.erase(j["id"].get<int>());
      }
    }
  }
  out.lost += long(std::max(pending.size(), unacked.size()));
  ws->close();
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 60;
  int clients = 64, documents = 8, threads = 2, period_ms = 1000;
  long undo_steps = -1, collect_every = -1;
  std::string mesh_path, data_dir;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_load: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--seconds") seconds = std::atof(value().c_str());
    else if (a == "--clients") clients = std::atoi(value().c_str());
    else if (a == "--documents") documents = std::atoi(value().c_str());
    else if (a == "--threads") threads = std::atoi(value().c_str());
    else if (a == "--period-ms") period_ms = std::atoi(value().c_str());
    else if (a == "--mesh") mesh_path = value();
    else if (a == "--data") data_dir = value();
    else if (a == "--undo-steps") undo_steps = std::atol(value().c_str());
    else if (a == "--collect-every") collect_every = std::atol(value().c_str());
    else {
      std::fprintf(stderr,
                   "usage: bench_load [--seconds N] [--clients N] [--documents N] [--mesh PATH] [--data DIR] "
                   "[--period-ms N] [--threads N] [--undo-steps N] [--collect-every N]\n");
      return 2;
    }
  }
  if (seconds <= 0 || clients < 1 || documents < 1 || period_ms < 1) {
    std::fprintf(stderr, "bench_load: bad arguments\n");
    return 2;
  }
  if (mesh_path.empty()) {
    const char* env = std::getenv("CHAMELEON_MESH_DIR");
    std::string dir = env && *env ? env : CHAMELEON_MESH_DIR;
    mesh_path = dir + "/bunny-npm-lowres.obj";
    if (!std::ifstream(mesh_path)) mesh_path = "/work/shared/meshes/bunny-npm-lowres.obj";
  }
  const std::string mesh_bytes = read_all(mesh_path);
  if (mesh_bytes.empty()) {
    std::fprintf(stderr, "bench_load: cannot read %s\n", mesh_path.c_str());
    return 1;
  }

  // The server, in a child: fork first, before this process has any thread.
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  o.io_threads = threads;
  o.hub.data_dir = data_dir;
  if (undo_steps >= 0) o.hub.document.max_undo_steps = size_t(undo_steps);
  if (collect_every > 0) o.hub.collect_every_ops = size_t(collect_every);
  bench::ServerChild child = bench::start_server_child(o, "bench_load", [] {});
  const uint16_t port = child.port;
  if (port == 0) {
    std::fprintf(stderr, "bench_load: the server did not start\n");
    return 1;
  }
  const long rss_idle_kb = child.status_kb("VmRSS");

  auto mesh_r = load_mesh_file(mesh_path);
  if (!std::holds_alternative<Mesh>(mesh_r)) {
    std::fprintf(stderr, "bench_load: cannot load %s\n", mesh_path.c_str());
    return 1;
  }
  const Mesh mesh = std::get<Mesh>(std::move(mesh_r));
  std::vector<Camera> cams;
  for (const char* v : {"front", "left", "right", "back"}) cams.push_back(*preset_view(v, mesh_bounds(mesh), 640, 480));

  // Documents, uploaded over HTTP.
  std::vector<std::string> docs;
  const std::string name = mesh_path.substr(mesh_path.find_last_of('/') + 1);
  for (int d = 0; d < documents; ++d) {
    std::string err;
    auto r = http_request("127.0.0.1", port, "POST", "/api/documents?name=" + name, mesh_bytes, {}, &err);
    if (!r || r->status != 201) {
      std::fprintf(stderr, "bench_load: upload: %s %s\n", err.c_str(), r ? r->body.c_str() : "");
      return 1;
    }
    docs.push_back(json::parse(r->body).value("id", ""));
  }
  const long rss_docs_kb = child.status_kb("VmRSS");

  std::vector<ClientTally> results(static_cast<size_t>(clients));
  std::vector<std::thread> ts;
  std::atomic<int> ready{0};
  // Everyone starts painting together, a few seconds from now (time to connect and take snapshots).
  const auto start = Clock::now() + std::chrono::seconds(5);
  const auto end = start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  for (int c = 0; c < clients; ++c)
    ts.emplace_back(painter, port, docs[size_t(c % documents)], std::cref(cams), 1000 + c, start, end,
                    std::chrono::milliseconds(period_ms), std::ref(results[size_t(c)]), std::ref(ready));
  std::vector<long> rss_samples;  // kB, one per second while painting
  while (Clock::now() < end + std::chrono::seconds(1)) {
    std::this_thread::sleep_for(std::chrono::seconds(1));
    rss_samples.push_back(child.status_kb("VmRSS"));
  }
  for (auto& t : ts) t.join();
  const long hwm_kb = child.status_kb("VmHWM");
  const long rss_end_kb = child.status_kb("VmRSS");

  const int server_exit = child.stop();

  ClientTally all;
  for (ClientTally& r : results) {
    all.rtt.insert(all.rtt.end(), r.rtt.begin(), r.rtt.end());
    all.sent += r.sent;
    all.acked += r.acked;
    all.error_replies += r.error_replies;
    all.off_model += r.off_model;
    all.lost += r.lost;
    all.connect_failures += r.connect_failures;
    all.drops += r.drops;
    for (auto& [k, n] : r.error_codes) all.error_codes[k] += n;
  }
  const size_t half = rss_samples.size() / 2;
  long rss_first_half_max = 0, rss_second_half_max = 0;
  for (size_t i = 0; i < rss_samples.size(); ++i)
    (i < half ? rss_first_half_max : rss_second_half_max) =
        std::max(i < half ? rss_first_half_max : rss_second_half_max, rss_samples[i]);
  json out = {
      {"bench", "load"},
      {"clients", clients},
      {"documents", documents},
      {"seconds", seconds},
      {"period_ms", period_ms},
      {"stroke_points", 50},
      {"mesh", name},
      {"faces", mesh.faces.size()},
      {"data_dir", data_dir.empty() ? json(nullptr) : json(data_dir)},
      {"undo_steps_per_user", undo_steps >= 0 ? json(undo_steps) : json("server default (10000)")},
      {"collect_every_ops", collect_every > 0 ? json(collect_every) : json("server default (500)")},
      {"strokes_sent", all.sent},
      {"acks", all.acked},
      {"errors",
       {{"total", all.error_replies + all.lost + all.connect_failures + all.drops},
        {"error_replies", all.error_replies},
        {"off_model_refusals_not_counted", all.off_model},
        {"codes", all.error_codes},
        {"no_delta_or_ack", all.lost},
        {"connect_failures", all.connect_failures},
        {"dropped_connections", all.drops}}},
      {"round_trip", stats(all.rtt)},
      {"server_memory_mib",
       {{"idle_rss", double(rss_idle_kb) / 1024.0},
        {"with_documents_rss", double(rss_docs_kb) / 1024.0},
        {"peak_vmhwm", double(hwm_kb) / 1024.0},
        {"end_rss", double(rss_end_kb) / 1024.0},
        {"max_rss_first_half", double(rss_first_half_max) / 1024.0},
        {"max_rss_second_half", double(rss_second_half_max) / 1024.0},
        {"rss_every_5s", [&] {
           json a = json::array();
           for (size_t i = 4; i < rss_samples.size(); i += 5) a.push_back(std::round(double(rss_samples[i]) / 1024.0));
           return a;
         }()}}},
      {"server_exit", server_exit},
  };
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
