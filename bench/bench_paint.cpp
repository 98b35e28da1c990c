// One stroke's latency on real meshes: median and p99 in total and per phase (face search,
// patch allocation, re-projection, brush, UV update) for a 50-point stroke of radius 10 px in a
// 1280x720 view, and the cost per painted face and per new texel (meshes of different density
// paint different numbers of faces under the same stroke). Prints JSON.
//   build/bench_paint [--strokes N] [--eraser] [--fill] [MESH ...]   (default: spot with and without its
//                                                    texture, armadillo-50k, igea-tris)
// --floor N: the document's texel-density floor (PROTOCOL.md §9.4 `texel_floor`: at least an
// N² atlas over the whole surface; 0, the default, paints as painted).
// --tool blur|smudge|clone: each stroke is that screen tool (blur 3 px; clone from 40 px left)
// over the strokes painted before it (PROTOCOL.md §4.1 "Screen tools"); every other stroke
// paints colour, so there is something to blur.
// --fill: each stroke is soft (hardness 3 %, radius 16 px), then a fill of another colour is
// clicked 40 px beside it and timed (the fill that takes the stroke's falloff, PROTOCOL.md §4.2).
// A MESH ending in "+texture" loads spot's texture (spot_texture.png beside it).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "bench_util.h"
#include "mesh_io.h"
#include "tune.h"

using namespace chameleon;

using bench::summary;

int main(int argc, char** argv) {
  tune_allocator();  // as chameleon itself does
  int strokes = 100;
  bool eraser = false;  // --eraser: each stroke is painted, then erased along the same path (timed)
  bool fill = false;
  int floor = 0;
  std::string tool;
  bool material = false;  // --material: every stroke also paints roughness and metalness
  std::vector<std::string> meshes;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) strokes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--eraser")) eraser = true;
    else if (!std::strcmp(argv[i], "--fill")) fill = true;
    else if (!std::strcmp(argv[i], "--floor") && i + 1 < argc) floor = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--tool") && i + 1 < argc) tool = argv[++i];
    else if (!std::strcmp(argv[i], "--material")) material = true;
    else meshes.push_back(argv[i]);
  }
  const std::string dir = CHAMELEON_MESH_DIR;
  if (meshes.empty())
    meshes = {dir + "/spot/spot_triangulated.obj", dir + "/spot/spot_triangulated.obj+texture",
              dir + "/armadillo-50k.obj", dir + "/igea-tris.ply"};
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) {
    std::fprintf(stderr, "bench_paint: %s\n", err.c_str());
    return 1;
  }
  nlohmann::json out = {{"bench", "paint_stroke"}, {"gl_renderer", renderer->gl_renderer()},
                        {"viewport", "1280x720"}, {"points", 50}, {"radius_px", 10}, {"results", nlohmann::json::array()}};
  for (std::string path : meshes) {
    std::optional<bench::BenchMesh> bm = bench::load_bench_mesh(path, "bench_paint");
    if (!bm) return 1;
    Document doc(std::move(bm->mesh), {}, *renderer);
    doc.set_texel_floor(floor);
    const Camera cam = *preset_view("front", mesh_bounds(doc.mesh()), 1280, 720);
    std::mt19937 rng(1234);
    std::uniform_real_distribution<float> ux(0, 1280), uy(0, 720), ua(0, 6.2831853f);
    std::vector<double> total, search, alloc, reproj, brush, uv, faces, texels, per_face_us, per_texel_ns;
    for (int i = 0; i < strokes + 3; ++i) {
      glm::vec2 start;
      do start = {ux(rng), uy(rng)};
      while (doc.pick_face(cam, start) == kNoFace);
      const float a = ua(rng);
      StrokeOp op;
      op.camera = cam;
      op.radius = 10;
      op.color = {uint8_t(rng() & 255), uint8_t(rng() & 255), uint8_t(rng() & 255), 255};
      if (material) op.material.roughness = float(rng() % 256) / 255.0f, op.material.metalness = float(rng() % 256) / 255.0f;
      for (int k = 0; k < 50; ++k)  // a gentle curve about 150 px long
        op.points.push_back(start + 3.0f * float(k) * glm::vec2(std::cos(a + 0.01f * k), std::sin(a + 0.01f * k)));
      if (!tool.empty()) {  // paint it, then time the tool along the same path
        if (!std::holds_alternative<Delta>(doc.apply(op))) continue;
        op.tool = tool == "blur" ? StrokeOp::Tool::blur : tool == "smudge" ? StrokeOp::Tool::smudge : StrokeOp::Tool::clone;
        if (op.tool == StrokeOp::Tool::clone) op.offset = {-40.0f, 0.0f};
        for (glm::vec2& p : op.points) p += glm::vec2(0.0f, 6.0f);  // across the painted edge
      }
      if (eraser) {  // paint it, then time its erasing (the imported texture or the base back)
        if (!std::holds_alternative<Delta>(doc.apply(op))) continue;
        op.erase = true;
      }
      if (fill) {  // a soft stroke, then time a fill beside it
        op.radius = 16, op.hardness = 0.03f;
        if (!std::holds_alternative<Delta>(doc.apply(op))) continue;
        FillOp f;
        f.camera = cam;
        f.point = op.points[25] + 40.0f * glm::vec2(-std::sin(a + 0.25f), std::cos(a + 0.25f));
        f.color = {uint8_t(rng() & 255), uint8_t(rng() & 255), uint8_t(rng() & 255), 255};
        if (doc.pick_face(cam, f.point) == kNoFace) continue;
        const auto t0 = std::chrono::steady_clock::now();
        auto res = doc.apply(f);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        if (!std::holds_alternative<Delta>(res) || i < 3) continue;
        const Delta& d = std::get<Delta>(res);
        total.push_back(ms);
        faces.push_back(double(d.faces.size()));
        size_t t = 0;
        for (const PatchPtr& p : d.new_patches) t += size_t(p->image.width) * size_t(p->image.height);
        texels.push_back(double(t));
        continue;
      }
      auto res = doc.apply(op);
      if (!std::holds_alternative<Delta>(res) || i < 3) continue;  // the first strokes pay shader JIT
      const Delta& d = std::get<Delta>(res);
      total.push_back(d.times.total);
      search.push_back(d.times.face_search);
      alloc.push_back(d.times.patch_allocation);
      reproj.push_back(d.times.reprojection);
      brush.push_back(d.times.brush);
      uv.push_back(d.times.uv_update);
      faces.push_back(double(d.faces.size()));
      size_t t = 0;
      for (const PatchPtr& p : d.new_patches) t += size_t(p->image.width) * size_t(p->image.height);
      texels.push_back(double(t));
      // Cost per unit of what was painted: growth with the mesh (not with the painting) shows here.
      per_face_us.push_back(1000.0 * d.times.total / double(std::max<size_t>(1, d.faces.size())));
      per_texel_ns.push_back(1e6 * d.times.total / double(std::max<size_t>(1, t)));
    }
    if (fill) {
      out["results"].push_back({{"mesh", bm->label + " (fill beside a soft stroke)"}, {"faces", doc.mesh().faces.size()},
                                {"fills", total.size()}, {"total_ms", summary(total)},
                                {"filled_faces", summary(faces)}, {"new_texels", summary(texels)}});
      continue;
    }
    out["results"].push_back({{"mesh", bm->label + (eraser ? " (eraser)" : "") + (material ? " (material)" : "") + (tool.empty() ? "" : " (" + tool + ")")},
                              {"texel_floor", floor},
                              {"faces", doc.mesh().faces.size()},
                              {"strokes", total.size()},
                              {"total_ms", summary(total)},
                              {"face_search_ms", summary(search)},
                              {"patch_allocation_ms", summary(alloc)},
                              {"reprojection_ms", summary(reproj)},
                              {"brush_ms", summary(brush)},
                              {"uv_update_ms", summary(uv)},
                              {"painted_faces", summary(faces)},
                              {"new_texels", summary(texels)},
                              {"us_per_painted_face", summary(per_face_us)},
                              {"ns_per_new_texel", summary(per_texel_ns)}});
  }
  const auto& res = out["results"];
  // The scaling target (docs/measured.md, one stroke): 270k faces within 1.5x of 6k (both
  // untextured).
  if (res.size() >= 2)
    out["p99_ratio_last_vs_first"] = res.back()["total_ms"]["p99"].get<double>() / res.front()["total_ms"]["p99"].get<double>();
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
