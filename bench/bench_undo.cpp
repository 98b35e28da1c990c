// Undo that composes (PROTOCOL.md §9.7), measured: two painters alternate crossing strokes over
// one region of a mesh, then undo all of theirs, one painter first, then the other (both orders),
// each undo timed. The first painter's undos find nothing undone before them (the entry swap
// alone); the second's look through every operation the first undid (without_undone). Prints
// JSON: undo ms median / p99 per phase, the stroke ms for scale, and whether the document ended
// exactly as it began (the state hash).
//   build/bench_undo [--strokes N] [MESH]        (default: armadillo-50k, 200 strokes a painter)
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "bench_util.h"
#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "mesh_io.h"
#include "tune.h"

using namespace chameleon;
using bench::summary;

int main(int argc, char** argv) {
  tune_allocator();
  int strokes = 200;
  std::string path = std::string(CHAMELEON_MESH_DIR) + "/armadillo-50k.obj";
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) strokes = std::atoi(argv[++i]);
    else path = argv[i];
  }
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) {
    std::fprintf(stderr, "bench_undo: %s\n", err.c_str());
    return 1;
  }
  nlohmann::json out = {{"bench", "undo_composes"}, {"gl_renderer", renderer->gl_renderer()}, {"results", nlohmann::json::array()}};
  for (const bool first_painter_first : {true, false}) {
    std::optional<bench::BenchMesh> bm = bench::load_bench_mesh(path, "bench_undo");
    if (!bm) return 1;
    Document doc(std::move(bm->mesh), {}, *renderer);
    const auto start = doc.state_hash();
    const Camera cam = *preset_view("front", mesh_bounds(doc.mesh()), 1280, 720);
    std::mt19937 rng(99);
    std::uniform_real_distribution<float> u(-120, 120), ua(0, 6.2831853f);
    std::vector<double> stroke_ms;
    for (int i = 0; i < 2 * strokes; ++i) {  // painters 1 and 2 in turn, crossing near the centre
      const glm::vec2 c = glm::vec2(640, 360) + glm::vec2(u(rng), u(rng));
      const float a = ua(rng);
      StrokeOp op;
      op.camera = cam;
      op.radius = 10;
      op.color = {uint8_t(rng() & 255), uint8_t(rng() & 255), uint8_t(rng() & 255), 255};
      for (int k = -20; k <= 20; ++k) op.points.push_back(c + 4.0f * float(k) * glm::vec2(std::cos(a), std::sin(a)));
      auto r = doc.apply(op, UserId(1 + i % 2));
      if (auto* d = std::get_if<Delta>(&r)) stroke_ms.push_back(d->times.total);
    }
    nlohmann::json phases = nlohmann::json::array();
    for (const UserId user : first_painter_first ? std::vector<UserId>{1, 2} : std::vector<UserId>{2, 1}) {
      std::vector<double> ms, faces;
      for (;;) {
        const auto t0 = std::chrono::steady_clock::now();
        auto r = doc.apply(UndoOp{}, user);
        const double t = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        if (!std::holds_alternative<Delta>(r)) break;
        ms.push_back(t);
        faces.push_back(double(std::get<Delta>(r).faces.size()));
      }
      phases.push_back({{"painter", user}, {"undos", ms.size()}, {"undo_ms", summary(ms)}, {"faces_changed", summary(faces)}});
    }
    out["results"].push_back({{"mesh", bm->label},
                              {"faces", doc.mesh().faces.size()},
                              {"strokes_per_painter", strokes},
                              {"order", first_painter_first ? "painter 1 undoes all, then painter 2" : "painter 2 first, then painter 1"},
                              {"stroke_ms", summary(stroke_ms)},
                              {"phases", phases},
                              {"back_to_start", doc.state_hash() == start}});
  }
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
