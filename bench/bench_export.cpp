// Export benchmark (the paper's section 4.3): paint a real mesh until about a quarter of its faces
// are painted (the paper's 24.3 %), export, and report the atlas's texel utilisation and the
// texture bytes against covering the whole surface at the same texel density, for patches trimmed
// to one box ("one_box", the earlier layout) and split into several rectangles ("split", the
// default). JSON.
//
//   bench_export [MESH (default bunny-npm-lowres.obj)] [--target 0.25]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "export.h"
#include "mesh_io.h"
#include "png_codec.h"

using namespace chameleon;

namespace {

double tri_area2(glm::vec2 a, glm::vec2 b, glm::vec2 c) {
  return std::abs((b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y));
}

// Atlas texels whose centre lies in some face's UV triangle.
size_t covered_texels(const Atlas& a) {
  std::vector<uint8_t> hit(size_t(a.image.width) * size_t(a.image.height), 0);
  for (const auto& t : a.uvs) {
    glm::vec2 p[3];
    for (int k = 0; k < 3; ++k) p[k] = t[size_t(k)] * glm::vec2(a.image.width, a.image.height);
    int x0 = std::max(0, int(std::floor(std::min({p[0].x, p[1].x, p[2].x}))));
    int x1 = std::min(a.image.width - 1, int(std::ceil(std::max({p[0].x, p[1].x, p[2].x}))));
    int y0 = std::max(0, int(std::floor(std::min({p[0].y, p[1].y, p[2].y}))));
    int y1 = std::min(a.image.height - 1, int(std::ceil(std::max({p[0].y, p[1].y, p[2].y}))));
    double area = tri_area2(p[0], p[1], p[2]);
    if (area <= 0) continue;
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        glm::vec2 c(x + 0.5f, y + 0.5f);
        double s = tri_area2(c, p[1], p[2]) + tri_area2(p[0], c, p[2]) + tri_area2(p[0], p[1], c);
        if (s <= area * (1 + 1e-6)) hit[size_t(y) * size_t(a.image.width) + size_t(x)] = 1;
      }
  }
  size_t n = 0;
  for (uint8_t h : hit) n += h;
  return n;
}

}  // namespace

int main(int argc, char** argv) {
  std::string name = "bunny-npm-lowres.obj";
  double target = 0.25;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--target") && i + 1 < argc) target = std::atof(argv[++i]);
    else name = argv[i];
  }
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) { std::fprintf(stderr, "no EGL: %s\n", err.c_str()); return 1; }
  LoadResult lr = load_mesh_file(std::string(CHAMELEON_MESH_DIR) + "/" + name);
  if (auto* e = std::get_if<MeshError>(&lr)) { std::fprintf(stderr, "%s\n", e->message().c_str()); return 1; }
  Document doc(std::get<Mesh>(std::move(lr)), DocumentOptions{}, *renderer);
  const Bounds b = mesh_bounds(doc.mesh());
  std::mt19937 rng(2001);
  std::uniform_real_distribution<float> ux(150, 490), uy(100, 380), ur(6, 18);
  std::uniform_int_distribution<int> view_d(0, 5), col(0, 255);
  int strokes = 0;
  const size_t nf = doc.mesh().faces.size();
  while (doc.painted_face_count() < size_t(target * double(nf)) && strokes < 400) {
    auto cam = preset_view(kPresetViews[view_d(rng)], b, 640, 480);
    StrokeOp s;
    s.camera = *cam;
    glm::vec2 a(ux(rng), uy(rng)), c(ux(rng), uy(rng));
    for (int k = 0; k <= 20; ++k) s.points.push_back(a + (c - a) * (k / 20.0f));
    s.radius = ur(rng);
    s.color = {uint8_t(col(rng)), uint8_t(col(rng)), uint8_t(col(rng)), 255};
    doc.apply(s);
    ++strokes;
  }
  nlohmann::json out;
  out["mesh"] = name;
  out["faces"] = nf;
  out["strokes"] = strokes;
  out["painted_faces"] = doc.painted_face_count();
  out["painted_share"] = double(doc.painted_face_count()) / double(nf);
  out["live_patches"] = doc.live_patch_count();
  out["live_patch_texels"] = doc.live_texel_count();
  // "split": each patch trimmed into several rectangles (the default); "one_box": each patch
  // trimmed to one bounding rectangle (the earlier layout), for comparison.
  for (bool split : {false, true}) {
    ExportOptions o;
    o.split_patches = split;
    auto t0 = std::chrono::steady_clock::now();
    auto built = build_atlas(export_input(doc), o);
    double atlas_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (!built) { std::fprintf(stderr, "%s\n", built.error().reason.c_str()); return 1; }
    const Atlas& atlas = *built;
    const std::string png = encode_png(atlas.image, o.png_level);
    t0 = std::chrono::steady_clock::now();
    std::string glb = encode_glb(export_input(doc), atlas, o);
    double glb_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();

    // Texel density of the painted faces (atlas texels per unit of surface area), and what the
    // whole surface would need at that density.
    double painted_uv = 0, painted_area = 0, total_area = 0;
    const ExportInput in = export_input(doc);  // the exported faces (a refined mesh's leaves)
    const auto& m = *in.mesh;
    for (size_t f = 0; f < m.faces.size(); ++f) {
      glm::vec3 p0 = m.positions[m.faces[f][0]], p1 = m.positions[m.faces[f][1]], p2 = m.positions[m.faces[f][2]];
      double area = 0.5 * glm::length(glm::cross(p1 - p0, p2 - p0));
      total_area += area;
      const Image& im = doc.patches().at((*in.entries)[f].patch)->image;
      if (im.width == 1 && im.height == 1) continue;
      glm::vec2 s(atlas.image.width, atlas.image.height);
      painted_uv += 0.5 * tri_area2(atlas.uvs[f][0] * s, atlas.uvs[f][1] * s, atlas.uvs[f][2] * s);
      painted_area += area;
    }
    const double density = painted_area > 0 ? painted_uv / painted_area : 0;
    const double whole_texels = density * total_area;
    const size_t covered = covered_texels(atlas);
    const char* key = split ? "split" : "one_box";
    out[key]["atlas"] = {{"width", atlas.image.width}, {"height", atlas.image.height},
                         {"patches", atlas.patch_count}, {"rects", atlas.rect_count},
                         {"colours", atlas.colour_count}, {"packing_efficiency", atlas.efficiency},
                         {"texels_sampled_by_faces", covered},
                         {"texel_utilisation", double(covered) / (double(atlas.image.width) * atlas.image.height)},
                         {"raw_bytes", size_t(atlas.image.width) * size_t(atlas.image.height) * 4},
                         {"png_bytes", png.size()}, {"glb_bytes", glb.size()}, {"build_ms", atlas_ms},
                         {"glb_ms", glb_ms}};
    out[key]["whole_surface_same_density"] = {
        {"texels", whole_texels}, {"raw_bytes", whole_texels * 4},
        {"note", "an ideal unwrap with no packing loss, at the painted faces' density"}};
    out[key]["ratio_atlas_to_whole_raw"] = double(atlas.image.width) * atlas.image.height / std::max(1.0, whole_texels);
  }
  std::printf("%s\n", out.dump(1).c_str());
  return 0;
}
