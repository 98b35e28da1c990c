// The store on a painted 50k-face document (armadillo-50k): append latency (one
// transaction per delta, returning after COMMIT) with synchronous=FULL and NORMAL, database
// bytes per stroke with and without collection (collect + compact every 10 strokes), and the
// time to open + load + restore (replay, no rendering) the painted document; with --postgres the
// same for the shared store (fenced appends into PostgreSQL, patches into a blob folder). JSON.
//   build/bench_store [--strokes N] [--undo-steps K] [--dir DIR] [--postgres URI --blobs DIR] [MESH]
// Strokes: 50 points, radius 10 px, 1280x720, a random walk over the middle of the front view,
// so later strokes paint over earlier ones as a long session does; every 8th operation an undo.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "mesh_io.h"
#include "png_codec.h"
#include "store.h"

using namespace chameleon;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {
double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

nlohmann::json summary(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v.empty() ? 0.0 : v[std::min(v.size() - 1, size_t(std::ceil(p * double(v.size()))) - 1)]; };
  double sum = 0;
  for (double x : v) sum += x;
  return {{"median_ms", q(0.5)}, {"p99_ms", q(0.99)}, {"max_ms", v.empty() ? 0.0 : v.back()},
          {"mean_ms", v.empty() ? 0.0 : sum / double(v.size())}};
}

struct Run {
  std::vector<double> append_ms;
  store::StoreStats stats;
  uint64_t empty_doc_bytes = 0;  // used bytes with the document (mesh) and no delta yet
  uint64_t hash = 0;
  size_t strokes = 0, ops = 0, live_patches = 0;
  double collect_ms_total = 0;
};

bool is_postgres(const std::string& location) { return location.rfind("postgres", 0) == 0; }

// `dir`: a folder (SQLite) or a postgres:// URI (with `blobs`).
Run paint(Renderer& renderer, const store::DocumentRecord& rec, const Mesh& mesh, const std::string& dir,
          bool full, bool gc, int strokes, const std::string& blobs = {}) {
  Run run;
  std::string err;
  if (!is_postgres(dir)) fs::remove_all(dir);
  store::StoreOptions so;
  so.synchronous_full = full;
  so.blobs = blobs;
  auto s = store::Store::open(dir, so, &err);
  if (!s) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    std::exit(1);
  }
  if (is_postgres(dir)) s->remove_document(rec.id, &err);
  if (!s->create_document(rec, &err)) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    std::exit(1);
  }
  s->checkpoint(&err);
  run.empty_doc_bytes = s->stats().used_bytes;
  // A shared store's appends are fenced by the owner's epoch, taken once as a server does.
  const uint64_t epoch = s->shared() ? s->acquire(rec.id, &err).value_or(0) : 0;
  Document doc(mesh, rec.options, renderer);
  const Camera cam = *preset_view("front", mesh_bounds(mesh), 1280, 720);
  std::mt19937 rng(42);
  std::uniform_real_distribution<float> step(-12.0f, 12.0f);
  glm::vec2 p(640, 360);
  for (int i = 0; i < strokes; ++i) {
    Operation op;
    if (i % 8 == 7) {
      op = UndoOp{};
    } else {
      StrokeOp st;
      st.camera = cam;
      st.radius = 10;
      st.color = {uint8_t(rng()), uint8_t(rng()), uint8_t(rng()), 255};
      for (int k = 0; k < 50; ++k) {
        p += glm::vec2(step(rng), step(rng));
        p = glm::clamp(p, glm::vec2(540, 260), glm::vec2(740, 460));
        st.points.push_back(p);
      }
      op = st;
      ++run.strokes;
    }
    auto r = doc.apply(op, 1 + UserId(i % 2));
    if (!std::holds_alternative<Delta>(r)) continue;
    const Delta& d = std::get<Delta>(r);
    const auto t = Clock::now();
    if (s->append(rec.id, epoch, d, &err) != store::AppendResult::ok) {
      std::fprintf(stderr, "bench_store: %s\n", err.c_str());
      std::exit(1);
    }
    run.append_ms.push_back(ms_since(t));
    ++run.ops;
    if (gc && run.ops % 10 == 0) {
      const auto t2 = Clock::now();
      if (!s->collect_and_compact(rec.id, doc, &err)) {
        std::fprintf(stderr, "bench_store: %s\n", err.c_str());
        std::exit(1);
      }
      doc.collect_garbage();
      run.collect_ms_total += ms_since(t2);
    }
  }
  s->checkpoint(&err);
  run.stats = s->stats();
  run.hash = doc.state_hash();
  run.live_patches = doc.live_patch_count();
  return run;
}
}  // namespace

int main(int argc, char** argv) {
  int strokes = 200;
  size_t undo_steps = 50;
  std::string dir = (fs::temp_directory_path() / "chameleon-bench-store").string();
  std::string postgres, blobs;  // --postgres URI --blobs DIR: the shared store too
  std::string mesh_file = std::string(CHAMELEON_MESH_DIR) + "/armadillo-50k.obj";
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) strokes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--undo-steps") && i + 1 < argc) undo_steps = size_t(std::atol(argv[++i]));
    else if (!std::strcmp(argv[i], "--dir") && i + 1 < argc) dir = argv[++i];
    else if (!std::strcmp(argv[i], "--postgres") && i + 1 < argc) postgres = argv[++i];
    else if (!std::strcmp(argv[i], "--blobs") && i + 1 < argc) blobs = argv[++i];
    else if (argv[i][0] == '-') {
      std::fprintf(stderr, "usage: bench_store [--strokes N] [--undo-steps N] [--dir DIR] [--postgres URI --blobs DIR] [MESH]\n");
      return 2;
    } else mesh_file = argv[i];
  }
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    return 1;
  }
  store::DocumentRecord rec;
  rec.id = "bench";
  rec.name = "bench";
  rec.mesh_name = fs::path(mesh_file).filename().string();
  rec.mesh_format = fs::path(mesh_file).extension().string().substr(1);
  if (!read_file(mesh_file, rec.mesh_bytes, &err)) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    return 1;
  }
  rec.options.max_undo_steps = undo_steps;
  LoadResult lr = load_mesh_bytes(rec.mesh_bytes, rec.mesh_name, "");
  if (auto* e = std::get_if<MeshError>(&lr)) {
    std::fprintf(stderr, "bench_store: %s\n", e->message().c_str());
    return 1;
  }
  const Mesh mesh = std::get<Mesh>(lr);

  const std::string d_full = dir + "/full", d_normal = dir + "/normal", d_gc = dir + "/gc";
  const Run full = paint(*renderer, rec, mesh, d_full, true, false, strokes);
  const Run normal = paint(*renderer, rec, mesh, d_normal, false, false, strokes);
  const Run gc = paint(*renderer, rec, mesh, d_gc, true, true, strokes);

  // Restore the painted document (no collection) as a restarting server does.
  auto t0 = Clock::now();
  auto s = store::Store::open(d_full, {}, &err);
  if (!s) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    return 1;
  }
  const double open_ms = ms_since(t0);
  auto t1 = Clock::now();
  auto sd = s->load(rec.id, &err);
  if (!sd) {
    std::fprintf(stderr, "bench_store: %s\n", err.c_str());
    return 1;
  }
  const double load_ms = ms_since(t1);
  auto t2 = Clock::now();
  auto restored = store::restore_document(*sd, *renderer);
  const double restore_ms = ms_since(t2);
  if (auto* e = std::get_if<std::string>(&restored)) {
    std::fprintf(stderr, "bench_store: %s\n", e->c_str());
    return 1;
  }
  bool same = std::get<std::unique_ptr<Document>>(restored)->state_hash() == full.hash;
  // The collected one restores too.
  auto sg = store::Store::open(d_gc, {}, &err);
  auto t3 = Clock::now();
  auto sdg = sg ? sg->load(rec.id, &err) : std::nullopt;
  auto rg = sdg ? store::restore_document(*sdg, *renderer) : std::variant<std::unique_ptr<Document>, std::string>(err);
  const double gc_load_restore_ms = ms_since(t3);
  const bool same_gc = std::holds_alternative<std::unique_ptr<Document>>(rg) &&
                       std::get<std::unique_ptr<Document>>(rg)->state_hash() == gc.hash;

  auto bytes = [&](const Run& r) {
    return nlohmann::json{{"db_file_bytes", r.stats.file_bytes},
                          {"db_used_bytes", r.stats.used_bytes},
                          {"db_used_bytes_before_painting", r.empty_doc_bytes},
                          {"db_bytes_per_stroke", double(r.stats.used_bytes - r.empty_doc_bytes) / double(std::max<size_t>(1, r.strokes))},
                          {"patch_rows", r.stats.patches},
                          {"patch_png_bytes", r.stats.patch_bytes},
                          {"delta_rows", r.stats.deltas},
                          {"delta_bytes", r.stats.delta_bytes},
                          {"live_patches", r.live_patches}};
  };
  nlohmann::json out = {
      {"bench", "store"},
      {"mesh", rec.mesh_name},
      {"faces", mesh.faces.size()},
      {"mesh_bytes", rec.mesh_bytes.size()},
      {"gl_renderer", renderer->gl_renderer()},
      {"strokes", full.strokes},
      {"operations", full.ops},
      {"max_undo_steps", undo_steps},
      {"stroke", "50 points, radius 10 px, 1280x720, random walk in the middle of the front view; every 8th op an undo"},
      {"dir", dir},
      {"append_synchronous_full", summary(full.append_ms)},
      {"append_synchronous_normal", summary(normal.append_ms)},
      {"storage_without_collection", bytes(full)},
      {"storage_with_collection_every_10_ops", bytes(gc)},
      {"collection_ms_total", gc.collect_ms_total},
      {"restore_painted_doc",
       {{"open_with_quick_check_ms", open_ms},
        {"load_rows_and_decode_png_ms", load_ms},
        {"parse_mesh_and_replay_ms", restore_ms},
        {"total_ms", open_ms + load_ms + restore_ms},
        {"same_state_hash", same},
        {"collected_store_load_restore_ms", gc_load_restore_ms},
        {"collected_store_same_state_hash", same_gc}}}};
  if (!postgres.empty()) {
    // The shared store: PostgreSQL rows + patch PNGs in the blob folder (PROTOCOL.md §9.10).
    const Run pg = paint(*renderer, rec, mesh, postgres, true, false, strokes, blobs);
    store::StoreOptions so;
    so.blobs = blobs;
    auto t4 = Clock::now();
    auto sp = store::Store::open(postgres, so, &err);
    auto sdp = sp ? sp->load(rec.id, &err) : std::nullopt;
    const double pg_load_ms = ms_since(t4);
    auto t5 = Clock::now();
    auto rp = sdp ? store::restore_document(*sdp, *renderer) : std::variant<std::unique_ptr<Document>, std::string>(err);
    const double pg_restore_ms = ms_since(t5);
    const bool same_pg = std::holds_alternative<std::unique_ptr<Document>>(rp) &&
                         std::get<std::unique_ptr<Document>>(rp)->state_hash() == pg.hash;
    out["postgres"] = {{"append_fenced", summary(pg.append_ms)},
                       {"patch_rows", pg.stats.patches},
                       {"patch_png_bytes", pg.stats.patch_bytes},
                       {"load_rows_and_objects_ms", pg_load_ms},
                       {"parse_mesh_and_replay_ms", pg_restore_ms},
                       {"same_state_hash", same_pg}};
    if (sp) sp->remove_document(rec.id, &err);
    same = same && same_pg;
  }
  std::printf("%s\n", out.dump(2).c_str());
  fs::remove_all(dir);
  return same && same_gc ? 0 : 2;
}
