// A whole painting session, not one stroke: the seeded random-view session of
// tests/support/random_session.h (zoom 1-3, 30 points, radius 4-20 px, 1280x720, random
// colours; untextured meshes are dunked first) on real meshes. Per block of 50 strokes: median
// and p99 stroke cost, cost per painted face and per new texel, new texels, live texels against
// the surface bound, resident memory. Beside new texels, two floors that show where growth comes
// from (floors() below): what the painted faces' detail asks for, and what the texels under the
// brush alone ask for; and the new patches a stroke makes. Prints JSON.
//   build/bench_session [--strokes N] [--seed S] [--seeds K] [--block B] [--no-in-place] [--refine-min T] [--refine-ratio R] [MESH[+texture] ...]
//   build/bench_session --server [--painters N] [--strokes N] [--data DIR|postgres://… --blobs DIR] [--undo-mib N] [MESH]
// --no-in-place re-projects every painted face (DocumentOptions::paint_in_place off), for A/B runs;
// --refine-min / --refine-ratio set DocumentOptions' refinement rule.
// Default meshes: armadillo-50k, spot with its texture, igea-tris (engine); spot (server).
// --server runs `chameleon serve`'s server in a child process (forked before any thread) and N
// painters over WebSocket on one document, each painting its own seeded session, one stroke at
// a time (send, wait for its own delta): per block, the round trip median / p99 and the
// server's RSS (VmRSS; VmHWM at the end).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "../tests/support/random_session.h"
#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "bench_util.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "wire.h"
#include "server_child.h"
#include "tune.h"
#include "ws_client.h"

#include <atomic>
#include <thread>

using namespace chameleon;

namespace {
using bench::quantile;
using bench::summary;

double rss_mib() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::atof(line.c_str() + 6) / 1024.0;
  return 0.0;
}

// What the detail rule alone makes a stroke write, whatever the patches are made of: `faces`,
// the texels its painted faces' detail asks for if each were sampled exactly (the least any
// design that gives a painted face a new patch of its own must write); `brush`, the texels
// under the brush alone, each at the density its face's detail asks for there (never below
// one texel per pixel, the brush's own detail): the least a design that rewrites only the
// texels the brush touches (tiles, copy-on-write) must write. Faces wholly under the opaque
// core (one colour afterwards) count for nothing.
struct Floors {
  double faces = 0, brush = 0;
};
Floors floors(const Document& doc, const StrokeOp& op, const Delta& d) {
  Floors out;
  const glm::mat4 vp = op.camera.proj * op.camera.view;
  auto dist2 = [&](glm::vec2 q) {
    float best = 1e30f;
    for (size_t i = 0; i < op.points.size(); ++i) {
      const glm::vec2 a = op.points[i], b = op.points[std::min(i + 1, op.points.size() - 1)];
      const glm::vec2 ab = b - a;
      const float l2 = glm::dot(ab, ab);
      const float t = l2 > 0.0f ? std::clamp(glm::dot(q - a, ab) / l2, 0.0f, 1.0f) : 0.0f;
      const glm::vec2 o = q - a - ab * t;
      best = std::min(best, glm::dot(o, o));
    }
    return best;
  };
  const float r2 = op.radius * op.radius;
  for (const FaceChange& c : d.faces) {
    const Detail& k = c.after.detail;
    if (k.empty() || (c.after.detail == c.before.detail && c.before.patch == c.after.patch)) continue;
    const double need = 0.5 * std::sqrt(std::max(0.0, double(k.xx) * k.yy - double(k.xy) * k.xy));
    ScreenTri st;
    if (c.face >= doc.mesh().faces.size() || !project_face(doc.mesh(), c.face, vp, op.camera.width, op.camera.height, st))
      continue;
    const double area = 0.5 * std::abs(double(st.area2));
    if (!(area > 0.0)) continue;
    // The part of the face under the brush, from a lattice of points over the triangle.
    constexpr int n = 8;
    int in = 0, all = 0;
    for (int i = 0; i < n; ++i)
      for (int j = 0; i + j < n; ++j, ++all) {
        const float u = (float(i) + 1.0f / 3.0f) / float(n), v = (float(j) + 1.0f / 3.0f) / float(n);
        const glm::vec2 q = st.s[0] + (st.s[1] - st.s[0]) * u + (st.s[2] - st.s[0]) * v;
        in += dist2(q) <= r2;
      }
    if (in == 0) continue;  // moved by repacking, not painted
    out.faces += need;
    out.brush += area * double(in) / double(all) * std::max(1.0, need / area);
  }
  return out;
}

std::string read_all(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

// The same session through the server: N painters on one document.
int run_server(const std::string& mesh_path, int painters, int strokes, int block, uint32_t seed,
               const std::string& data_dir, const std::string& blobs, long undo_mib) {
  using namespace chameleon::net;
  using namespace chameleon::protocol;
  using nlohmann::json;
  ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.port = 0;
  o.hub.data_dir = data_dir;
  o.hub.blobs = blobs;  // with --data postgres://: the shared store's objects
  o.hub.limits.ops_per_second = 1e6;  // painters send as fast as deltas come back
  if (undo_mib >= 0) o.hub.document.undo_bytes = size_t(undo_mib) << 20;
  bench::ServerChild child = bench::start_server_child(o, "bench_session", [] { tune_allocator(); });
  if (child.port == 0) return 1;
  const uint16_t port = child.port;
  const std::string name = mesh_path.substr(mesh_path.find_last_of('/') + 1);
  std::string err;
  auto up = http_request("127.0.0.1", port, "POST", "/api/documents?name=" + name, read_all(mesh_path), {}, &err);
  if (!up || up->status != 201) {
    std::fprintf(stderr, "bench_session: upload failed: %s\n", err.c_str());
    return 1;
  }
  const std::string doc_id = json::parse(up->body).value("id", "");
  // Strokes need the model under their first point: a local document answers pick_face.
  std::string rerr;
  auto renderer = EglRenderer::create(&rerr);
  LoadResult r = load_mesh_file(mesh_path);
  if (!renderer || !std::holds_alternative<Mesh>(r)) return 1;
  Document local(std::move(std::get<Mesh>(r)), {}, *renderer);
  std::vector<std::vector<std::string>> scripts{size_t(painters)};
  const int per = strokes / painters;
  for (int p = 0; p < painters; ++p) {
    session::SessionOptions so;
    so.seed = seed + uint32_t(p) * 7919u;
    session::RandomSession s(local, so);
    for (int i = 0; i < per; ++i)
      scripts[size_t(p)].push_back(json{{"type", "op"}, {"id", i + 1}, {"op", protocol::encode_operation(Operation{s.next()})}}.dump());
  }
  std::vector<std::vector<double>> rtt{size_t(painters)};
  std::atomic<int> errors{0}, progress{0};
  std::vector<std::thread> ts;
  for (int p = 0; p < painters; ++p)
    ts.emplace_back([&, p] {
      std::string e;
      auto ws = WsClient::connect("127.0.0.1", port, "/ws?doc=" + doc_id, &e);
      if (!ws) return void(++errors);
      long me = -1;
      for (;;) {
        auto m = ws->read(std::chrono::seconds(60), &e);
        if (!m) return void(++errors);
        if (m->binary) continue;
        json j = json::parse(m->data, nullptr, false);
        if (j.value("type", "") == "welcome") me = j.value("client", -1L);
        if (j.value("type", "") == "snapshot") break;
      }
      for (const std::string& msg : scripts[size_t(p)]) {
        const auto t0 = std::chrono::steady_clock::now();
        if (!ws->send_text(msg, &e)) return void(++errors);
        for (;;) {
          auto m = ws->read(std::chrono::seconds(120), &e);
          if (!m) return void(++errors);
          if (m->binary) continue;
          json j = json::parse(m->data, nullptr, false);
          const std::string type = j.value("type", "");
          if (type == "delta" && j.value("client", -2L) == me) {
            rtt[size_t(p)].push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
            break;
          }
          if (type == "error" && j.contains("id")) {
            if (j.value("code", "") != "off_model") {
              ++errors;
              std::fprintf(stderr, "bench_session: %s\n", m->data.c_str());
            }
            break;
          }
        }
        ++progress;
      }
      ws->close();
    });
  nlohmann::json blocks = nlohmann::json::array();
  int reported = 0;
  while (reported < per * painters) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    const int done = progress.load();
    if (done >= reported + block || done >= per * painters) {
      reported = std::min(per * painters, (done / block) * block);
      if (done >= per * painters) reported = per * painters;
      blocks.push_back({{"strokes", done}, {"server_rss_mib", double(child.status_kb("VmRSS")) / 1024.0}});
    }
    if (errors.load() > 0 && done + errors.load() >= per * painters) break;
  }
  for (auto& t : ts) t.join();
  std::vector<double> all;
  for (auto& v : rtt) all.insert(all.end(), v.begin(), v.end());
  // Round trips per block of the session, in stroke order per painter.
  nlohmann::json rtt_blocks = nlohmann::json::array();
  for (int b = 0; b * block < per; ++b) {
    std::vector<double> v;
    for (auto& pr : rtt)
      for (int i = b * block; i < std::min(per, (b + 1) * block) && i < int(pr.size()); ++i) v.push_back(pr[size_t(i)]);
    rtt_blocks.push_back({{"strokes_per_painter", std::min(per, (b + 1) * block)}, {"round_trip_ms", summary(v)}});
  }
  const double hwm = double(child.status_kb("VmHWM")) / 1024.0;
  child.stop();
  nlohmann::json out = {{"bench", "paint_session_server"}, {"mesh", name}, {"painters", painters},
                        {"strokes", per * painters}, {"seed", seed}, {"data_dir", data_dir},
                        {"undo_mib", undo_mib >= 0 ? nlohmann::json(undo_mib) : nlohmann::json("server default")},
                        {"errors", errors.load()}, {"round_trip_ms", summary(all)}, {"blocks", rtt_blocks},
                        {"server_rss", blocks}, {"server_peak_rss_mib", hwm}};
  std::printf("%s\n", out.dump(2).c_str());
  return errors.load() ? 1 : 0;
}
}  // namespace

int main(int argc, char** argv) {
  tune_allocator();
  int strokes = 300, block = 50;
  uint32_t seed = 1;
  int seeds = 1;
  bool server = false;
  int painters = 1;
  long undo_mib = -1;
  DocumentOptions doc_options;  // --refine-min / --refine-ratio: the refinement rule (document.h)
  std::string data_dir, blobs;
  std::vector<std::string> meshes;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) strokes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--seed") && i + 1 < argc) seed = uint32_t(std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--seeds") && i + 1 < argc) seeds = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--block") && i + 1 < argc) block = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--server")) server = true;
    else if (!std::strcmp(argv[i], "--painters") && i + 1 < argc) painters = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--data") && i + 1 < argc) data_dir = argv[++i];
    else if (!std::strcmp(argv[i], "--blobs") && i + 1 < argc) blobs = argv[++i];
    else if (!std::strcmp(argv[i], "--undo-mib") && i + 1 < argc) undo_mib = std::atol(argv[++i]);
    else if (!std::strcmp(argv[i], "--refine-min") && i + 1 < argc) doc_options.refine_min_texels = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--refine-ratio") && i + 1 < argc) doc_options.refine_ratio = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--no-in-place")) doc_options.paint_in_place = false;
    else if (argv[i][0] == '-') {
      std::fprintf(stderr, "bench_session: unknown option %s\n", argv[i]);
      return 2;
    } else meshes.push_back(argv[i]);
  }
  const std::string dir = CHAMELEON_MESH_DIR;
  if (server) return run_server(meshes.empty() ? dir + "/spot/spot_triangulated.obj" : meshes[0], painters, strokes, block, seed, data_dir, blobs, undo_mib);
  if (meshes.empty())
    meshes = {dir + "/armadillo-50k.obj", dir + "/spot/spot_triangulated.obj+texture", dir + "/igea-tris.ply"};
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) {
    std::fprintf(stderr, "bench_session: %s\n", err.c_str());
    return 1;
  }
  session::SessionOptions so;
  nlohmann::json out = {{"bench", "paint_session"}, {"gl_renderer", renderer->gl_renderer()},
                        {"viewport", "1280x720"}, {"strokes", strokes}, {"seed", seed}, {"seeds", seeds},
                        {"session", "random directions, zoom 1-3, 30 points, radius 4-20 px"},
                        {"results", nlohmann::json::array()}};
  // Each mesh with seeds seed .. seed + seeds - 1: the last-over-first ratio is a median of 50
  // strokes of very different sizes against another such median, so one seed's ratio moves
  // by 10-15 % from the strokes drawn alone.
  std::vector<std::pair<std::string, uint32_t>> runs;
  for (const std::string& path : meshes)
    for (int k = 0; k < seeds; ++k) runs.push_back({path, seed + uint32_t(k)});
  for (const auto& [path, run_seed] : runs) {
    so.seed = run_seed;
    std::optional<bench::BenchMesh> bm = bench::load_bench_mesh(path, "bench_session");
    if (!bm) return 1;
    // A model with a texture of its own keeps it (painting keeps its density); one without is
    // dunked first, as a painter would start.
    const bool textured = bm->mesh.has_texture();
    Document doc(std::move(bm->mesh), doc_options, *renderer);
    {
      // Warm-up on a throwaway copy: the first strokes pay llvmpipe's shader compilation (as in
      // bench_paint, which drops its first three), which is not the session's cost.
      Document scratch(Mesh(doc.mesh()), {}, *renderer);
      session::SessionOptions wo = so;
      wo.seed = seed + 1000;
      session::RandomSession w(scratch, wo);
      for (int i = 0; i < 3; ++i) scratch.apply(w.next());
    }
    if (!textured) doc.apply(DunkOp{Rgba8{230, 230, 230, 255}});
    session::RandomSession s(doc, so);
    nlohmann::json blocks = nlohmann::json::array();
    std::vector<double> fill, cost, per_face_us, per_texel_ns, texels, reproj, search, alloc, brush, uvs;
    std::vector<double> face_floor, brush_floor, npatches;
    std::vector<double> all_cost;
    double first_median = 0, last_median = 0, worst_p99 = 0, worst_ratio = 0;
    for (int i = 0; i < strokes; ++i) {
      const StrokeOp op = s.next();
      auto res = doc.apply(op);
      if (const auto* d = std::get_if<Delta>(&res)) {
        const Floors fl = floors(doc, op, *d);
        face_floor.push_back(fl.faces);
        brush_floor.push_back(fl.brush);
        npatches.push_back(double(d->new_patches.size()));
        size_t t = 0;
        for (const PatchPtr& p : d->new_patches) t += size_t(p->image.width) * size_t(p->image.height);
        double cov = 0;
        for (const FaceChange& c : d->faces) {
          const Image& im = doc.patch(c.after.patch)->image;
          if (im.width * im.height <= 1) continue;
          const glm::vec2 sz(im.width, im.height);
          const glm::vec2 a = (c.after.uv[1] - c.after.uv[0]) * sz, b = (c.after.uv[2] - c.after.uv[0]) * sz;
          cov += 0.5 * std::abs(double(a.x) * b.y - double(a.y) * b.x);
        }
        fill.push_back(t ? cov / double(t) : 1.0);
        cost.push_back(d->times.total);
        reproj.push_back(d->times.reprojection);
        search.push_back(d->times.face_search);
        alloc.push_back(d->times.patch_allocation);
        brush.push_back(d->times.brush);
        uvs.push_back(d->times.uv_update);
        texels.push_back(double(t));
        per_face_us.push_back(1000.0 * d->times.total / double(std::max<size_t>(1, d->faces.size())));
        per_texel_ns.push_back(1e6 * d->times.total / double(std::max<size_t>(1, t)));
      }
      if ((i + 1) % block == 0 || i + 1 == strokes) {
        doc.collect_garbage();
        const double bound = session::surface_bound(doc.mesh(), so, s.finest_zoom());
        const double live = double(doc.live_texel_count());
        double required = 0;  // texels the faces' detail asks for if each were sampled exactly
        double used = 0;      // texels the faces cover in their patches
        for (uint32_t f = 0; f < doc.entries().size(); ++f) {
          if (doc.retired(f)) continue;  // refined: its halves count
          const FaceEntry& e = doc.entries()[f];
          required += 0.5 * std::sqrt(std::max(0.0, double(e.detail.xx) * e.detail.yy - double(e.detail.xy) * e.detail.xy));
          const Image& im = doc.patch(e.patch)->image;
          if (im.width * im.height <= 1) continue;
          const glm::vec2 sz(im.width, im.height);
          const glm::vec2 a = (e.uv[1] - e.uv[0]) * sz, b = (e.uv[2] - e.uv[0]) * sz;
          used += 0.5 * std::abs(double(a.x) * b.y - double(a.y) * b.x);
        }
        const double med = quantile(cost, 0.5), p99 = quantile(cost, 0.99);
        if (blocks.empty()) first_median = med;
        last_median = med;
        worst_p99 = std::max(worst_p99, p99);
        worst_ratio = std::max(worst_ratio, live / bound);
        blocks.push_back({{"strokes", i + 1},
                          {"ms", summary(cost)},
                          {"reprojection_ms", summary(reproj)},
                          {"face_search_ms", summary(search)},
                          {"patch_allocation_ms", summary(alloc)},
                          {"brush_ms", summary(brush)},
                          {"uv_update_ms", summary(uvs)},
                          {"us_per_painted_face", summary(per_face_us)},
                          {"ns_per_new_texel", summary(per_texel_ns)},
                          {"new_texels", summary(texels)},
                          {"face_floor_texels", summary(face_floor)},
                          {"brush_floor_texels", summary(brush_floor)},
                          {"new_patches", summary(npatches)},
                          {"new_patch_fill", summary(fill)},
                          {"live_texels", live},
                          {"surface_bound", bound},
                          {"required_texels", required},
                          {"covered_texels", used},
                          {"live_over_bound", live / bound},
                          {"rss_mib", rss_mib()}});
        all_cost.insert(all_cost.end(), cost.begin(), cost.end());
        fill.clear(), cost.clear(), per_face_us.clear(), per_texel_ns.clear(), texels.clear(), reproj.clear();
        search.clear(), alloc.clear(), brush.clear(), uvs.clear(), face_floor.clear(), brush_floor.clear(), npatches.clear();
      }
    }
    out["results"].push_back({{"mesh", bm->label}, {"seed", run_seed}, {"textured", textured},
                              {"faces", doc.mesh().faces.size()},
                              {"ms", summary(all_cost)},
                              {"last_over_first_median", first_median > 0 ? last_median / first_median : 0.0},
                              {"worst_block_p99_ms", worst_p99},
                              {"worst_live_over_bound", worst_ratio},
                              // What the session painted, for A/B runs of changes that must not
                              // change it (Document::state_hash, hex).
                              {"state_hash", protocol::hash_hex(doc.state_hash())},
                              {"blocks", blocks}});
  }
  if (seeds > 1) {  // per mesh over its seeds
    nlohmann::json by_mesh = nlohmann::json::array();
    for (size_t i = 0; i < out["results"].size(); i += size_t(seeds)) {
      std::vector<double> ratio;
      double live = 0, p99 = 0;
      for (size_t k = i; k < i + size_t(seeds); ++k) {
        const nlohmann::json& r = out["results"][k];
        ratio.push_back(r["last_over_first_median"].get<double>());
        live = std::max(live, r["worst_live_over_bound"].get<double>());
        p99 = std::max(p99, r["worst_block_p99_ms"].get<double>());
      }
      std::sort(ratio.begin(), ratio.end());
      by_mesh.push_back({{"mesh", out["results"][i]["mesh"]}, {"seeds", seeds},
                         {"last_over_first_median", {{"min", ratio.front()}, {"median", quantile(ratio, 0.5)}, {"max", ratio.back()}}},
                         {"worst_live_over_bound", live}, {"worst_block_p99_ms", p99}});
    }
    out["by_mesh"] = by_mesh;
  }
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
