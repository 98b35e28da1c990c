// A whole painting session, not one stroke: the seeded random-view session of
// tests/support/random_session.h (zoom 1-3, 30 points, radius 4-20 px, 1280x720, random
// colours; untextured meshes are dunked first) on real meshes. Per block of 50 strokes: median
// and p99 stroke cost, cost per painted face and per new texel, new texels, live texels against
// the surface bound, resident memory. Prints JSON.
//   build/bench_session [--strokes N] [--seed S] [--block B] [MESH[+texture] ...]
// Default meshes: armadillo-50k, spot with its texture, igea-tris.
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
#include "mesh_io.h"
#include "tune.h"

using namespace chameleon;

namespace {
double quantile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(std::max(1.0, std::ceil(p * double(v.size())))) - 1)];
}
nlohmann::json summary(const std::vector<double>& v) { return {{"median", quantile(v, 0.5)}, {"p99", quantile(v, 0.99)}}; }

double rss_mib() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::atof(line.c_str() + 6) / 1024.0;
  return 0.0;
}
}  // namespace

int main(int argc, char** argv) {
  tune_allocator();
  int strokes = 300, block = 50;
  uint32_t seed = 1;
  std::vector<std::string> meshes;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--strokes") && i + 1 < argc) strokes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--seed") && i + 1 < argc) seed = uint32_t(std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--block") && i + 1 < argc) block = std::max(1, std::atoi(argv[++i]));
    else if (argv[i][0] == '-') {
      std::fprintf(stderr, "bench_session: unknown option %s\n", argv[i]);
      return 2;
    } else meshes.push_back(argv[i]);
  }
  const std::string dir = CHAMELEON_MESH_DIR;
  if (meshes.empty())
    meshes = {dir + "/armadillo-50k.obj", dir + "/spot/spot_triangulated.obj+texture", dir + "/igea-tris.ply"};
  std::string err;
  auto renderer = EglRenderer::create(&err);
  if (!renderer) {
    std::fprintf(stderr, "bench_session: %s\n", err.c_str());
    return 1;
  }
  session::SessionOptions so;
  so.seed = seed;
  nlohmann::json out = {{"bench", "paint_session"}, {"gl_renderer", renderer->gl_renderer()},
                        {"viewport", "1280x720"}, {"strokes", strokes}, {"seed", seed},
                        {"session", "random directions, zoom 1-3, 30 points, radius 4-20 px"},
                        {"results", nlohmann::json::array()}};
  for (std::string path : meshes) {
    LoadOptions lo;
    const bool textured = path.ends_with("+texture");
    if (textured) {
      path.resize(path.size() - 8);
      lo.texture_path = path.substr(0, path.find_last_of('/')) + "/spot_texture.png";
    }
    LoadResult r = load_mesh_file(path, lo);
    if (auto* e = std::get_if<MeshError>(&r)) {
      std::fprintf(stderr, "bench_session: %s\n", e->message().c_str());
      return 1;
    }
    Document doc(std::move(std::get<Mesh>(r)), {}, *renderer);
    if (!textured) doc.apply(DunkOp{Rgba8{230, 230, 230, 255}});
    session::RandomSession s(doc, so);
    nlohmann::json blocks = nlohmann::json::array();
    std::vector<double> fill, cost, per_face_us, per_texel_ns, texels, reproj;
    std::vector<double> all_cost;
    double first_median = 0, last_median = 0, worst_p99 = 0, worst_ratio = 0;
    for (int i = 0; i < strokes; ++i) {
      auto res = doc.apply(s.next());
      if (const auto* d = std::get_if<Delta>(&res)) {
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
        texels.push_back(double(t));
        per_face_us.push_back(1000.0 * d->times.total / double(std::max<size_t>(1, d->faces.size())));
        per_texel_ns.push_back(1e6 * d->times.total / double(std::max<size_t>(1, t)));
      }
      if ((i + 1) % block == 0 || i + 1 == strokes) {
        doc.collect_garbage();
        const double bound = session::surface_bound(doc.mesh(), so, s.finest_zoom());
        const double live = double(doc.live_texel_count());
        double required = 0;  // texels the faces' detail asks for if each were sampled exactly
        for (const FaceEntry& e : doc.entries())
          required += 0.5 * std::sqrt(std::max(0.0, double(e.detail.xx) * e.detail.yy - double(e.detail.xy) * e.detail.xy));
        double used = 0;  // texels the faces cover in their patches
        for (const FaceEntry& e : doc.entries()) {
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
                          {"us_per_painted_face", summary(per_face_us)},
                          {"ns_per_new_texel", summary(per_texel_ns)},
                          {"new_texels", summary(texels)},
                          {"new_patch_fill", summary(fill)},
                          {"live_texels", live},
                          {"surface_bound", bound},
                          {"required_texels", required},
                          {"covered_texels", used},
                          {"live_over_bound", live / bound},
                          {"rss_mib", rss_mib()}});
        all_cost.insert(all_cost.end(), cost.begin(), cost.end());
        fill.clear(), cost.clear(), per_face_us.clear(), per_texel_ns.clear(), texels.clear(), reproj.clear();
      }
    }
    out["results"].push_back({{"mesh", path.substr(path.find_last_of('/') + 1) + (textured ? " (textured)" : "")},
                              {"faces", doc.mesh().faces.size()},
                              {"ms", summary(all_cost)},
                              {"last_over_first_median", first_median > 0 ? last_median / first_median : 0.0},
                              {"worst_block_p99_ms", worst_p99},
                              {"worst_live_over_bound", worst_ratio},
                              {"blocks", blocks}});
  }
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
