// Export (the paper's section 4.3): packing, atlas, gutters, size limit, UV convention, GLB / OBJ /
// zip writers, atomic writes, the Khronos validator and assimp. Synthetic documents (plain data),
// so these run without the paint engine.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include <nlohmann/json.hpp>
#include <cstring>

#include "export.h"
#include "pack.h"
#include "png_codec.h"

using namespace chameleon;
namespace fs = std::filesystem;

namespace {

// A synthetic painted document: an n x n grid of quads on z = 0; blocks of quads map into
// patches (each with an unused margin, to exercise trimming), some blocks show 1x1 colours.
struct Synth {
  Mesh mesh;
  std::vector<FaceEntry> entries;
  std::unordered_map<PatchId, PatchPtr> patches;
  std::vector<Rgba8> solid;  // per patch id (when solid_patches): its colour
  ExportInput input() const { return {&mesh, &entries, &patches, nullptr, nullptr}; }
};

PatchPtr make_patch(PatchId id, Image im) {
  auto p = std::make_shared<Patch>();
  p->id = id;
  p->image = std::move(im);
  return p;
}

// solid: every textured patch is one flat colour covering the whole patch (for bleed tests).
Synth make_synth(int n, int block, unsigned seed, bool solid, double scale = 1.0) {
  Synth s;
  std::mt19937 rng(seed);
  for (int y = 0; y <= n; ++y)
    for (int x = 0; x <= n; ++x) s.mesh.positions.push_back({float(x), float(y), 0.0f});
  auto vid = [&](int x, int y) { return uint32_t(y * (n + 1) + x); };
  std::uniform_int_distribution<int> size_d(int(16 * scale), int(90 * scale)), margin_d(0, 12), col(0, 255);
  // Base colour patch and two more colours (one duplicate of the base's colour).
  s.patches[1] = make_patch(1, Image(1, 1, Rgba8{200, 200, 200, 255}));
  s.patches[2] = make_patch(2, Image(1, 1, Rgba8{10, 200, 30, 255}));
  s.patches[3] = make_patch(3, Image(1, 1, Rgba8{200, 200, 200, 255}));
  PatchId next = 10;
  s.solid.resize(100000);
  int nb = (n + block - 1) / block;
  for (int by = 0; by < nb; ++by)
    for (int bx = 0; bx < nb; ++bx) {
      int kind = (bx + 3 * by) % 5;
      PatchId id;
      int pw = 1, ph = 1, mx = 0, my = 0, cw = 1, ch = 1;
      if (kind == 0) id = 1 + PatchId((bx + by) % 3);
      else {
        id = next++;
        cw = size_d(rng); ch = size_d(rng);
        mx = solid ? 0 : margin_d(rng); my = solid ? 0 : margin_d(rng);
        pw = cw + mx + (solid ? 0 : margin_d(rng)); ph = ch + my + (solid ? 0 : margin_d(rng));
        Image im(pw, ph);
        Rgba8 c{uint8_t(col(rng)), uint8_t(col(rng)), uint8_t(col(rng)), 255};
        s.solid[id] = c;
        for (int y = 0; y < ph; ++y)
          for (int x = 0; x < pw; ++x)
            im.at(x, y) = solid ? c : Rgba8{uint8_t(x * 7 + y), uint8_t(y * 5), uint8_t(col(rng) / 4 + 60), 255};
        s.patches[id] = make_patch(id, std::move(im));
      }
      for (int qy = by * block; qy < std::min(n, (by + 1) * block); ++qy)
        for (int qx = bx * block; qx < std::min(n, (bx + 1) * block); ++qx) {
          auto uv = [&](int x, int y) {
            if (kind == 0) return glm::vec2(0.5f, 0.5f);
            float fx = float(x - bx * block) / block, fy = float(y - by * block) / block;
            return glm::vec2((mx + fx * cw) / float(pw), (my + fy * ch) / float(ph));
          };
          s.mesh.faces.push_back({vid(qx, qy), vid(qx + 1, qy), vid(qx + 1, qy + 1)});
          s.entries.push_back({id, {uv(qx, qy), uv(qx + 1, qy), uv(qx + 1, qy + 1)}});
          s.mesh.faces.push_back({vid(qx, qy), vid(qx + 1, qy + 1), vid(qx, qy + 1)});
          s.entries.push_back({id, {uv(qx, qy), uv(qx + 1, qy + 1), uv(qx, qy + 1)}});
        }
    }
  return s;
}

// Bilinear, clamp to edge, uv with v = 0 at the top row.
glm::vec4 sample(const Image& im, glm::vec2 uv) {
  double px = double(uv.x) * im.width - 0.5, py = double(uv.y) * im.height - 0.5;
  int x0 = int(std::floor(px)), y0 = int(std::floor(py));
  double fx = px - x0, fy = py - y0;
  auto at = [&](int x, int y) {
    const Rgba8& c = im.at(std::clamp(x, 0, im.width - 1), std::clamp(y, 0, im.height - 1));
    return glm::dvec4(c.r, c.g, c.b, c.a);
  };
  glm::dvec4 v = (at(x0, y0) * (1 - fx) + at(x0 + 1, y0) * fx) * (1 - fy) +
                 (at(x0, y0 + 1) * (1 - fx) + at(x0 + 1, y0 + 1) * fx) * fy;
  return glm::vec4(v);
}

Image box_down(const Image& im, int f) {
  Image out((im.width + f - 1) / f, (im.height + f - 1) / f);
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      double acc[4] = {0, 0, 0, 0};
      int n = 0;
      for (int j = y * f; j < std::min(im.height, y * f + f); ++j)
        for (int i = x * f; i < std::min(im.width, x * f + f); ++i, ++n) {
          const Rgba8& c = im.at(i, j);
          acc[0] += c.r; acc[1] += c.g; acc[2] += c.b; acc[3] += c.a;
        }
      out.at(x, y) = {uint8_t(std::lround(acc[0] / n)), uint8_t(std::lround(acc[1] / n)),
                      uint8_t(std::lround(acc[2] / n)), uint8_t(std::lround(acc[3] / n))};
    }
  return out;
}

// Points inside a triangle: corners, edge points and interior (barycentric grid).
std::vector<glm::vec3> bary_points(int steps) {
  std::vector<glm::vec3> out;
  for (int i = 0; i <= steps; ++i)
    for (int j = 0; j <= steps - i; ++j) {
      float a = float(i) / steps, b = float(j) / steps;
      out.push_back({a, b, 1.0f - a - b});
    }
  return out;
}
glm::vec2 at_bary(const std::array<glm::vec2, 3>& t, glm::vec3 b) { return t[0] * b.x + t[1] * b.y + t[2] * b.z; }

float max_diff(glm::vec4 a, glm::vec4 b) {
  glm::vec4 d = glm::abs(a - b);
  return std::max(std::max(d.x, d.y), std::max(d.z, d.w));
}

Atlas build_ok(const ExportInput& in, const ExportOptions& o) {
  auto r = build_atlas(in, o);
  if (!r) ADD_FAILURE() << r.error().reason;
  return std::move(r).value();
}

std::string out_dir() {
  fs::path d = fs::path(CHAMELEON_BINARY_DIR) / "test_export_out";
  fs::create_directories(d);
  return d.string();
}

std::string run(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return out;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  ::pclose(p);
  return out;
}

std::vector<pack::Size> lognormal(int n, unsigned seed, int gutter) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> nd(std::log(40.0), 0.7);
  std::vector<pack::Size> s;
  for (int i = 0; i < n; ++i) {
    int w = std::max(1, int(std::lround(std::exp(nd(rng)))));
    int h = std::max(1, int(std::lround(std::exp(nd(rng)))));
    s.push_back({w + 2 * gutter, h + 2 * gutter});
  }
  return s;
}

}  // namespace

TEST(Pack, NoOverlapInsideAllMethods) {
  for (pack::Method m : {pack::Method::MaxRects, pack::Method::Skyline, pack::Method::Paper})
    for (int n : {1, 7, 100, 600})
      for (int g : {0, 2}) {
        auto sizes = lognormal(n, 42u + unsigned(n), g);
        pack::Options o;
        o.method = m;
        o.trim = g;
        pack::Result r = pack::pack(sizes, o);
        std::string why;
        ASSERT_TRUE(r.ok);
        EXPECT_TRUE(pack::valid(r, sizes, g, &why)) << pack::method_name(m) << " n=" << n << ": " << why;
      }
}

TEST(Pack, EfficiencyTargetWithGutters) {
  // The packing target (docs/measured.md, packing): >= 0.84 with 2 px gutters on 500 to 2000
  // patches (lognormal sizes, ln 40, sigma 0.7).
  for (int n : {500, 2000}) {
    auto padded = lognormal(n, 1000u + unsigned(n), 2);  // the bench's sets
    double content = 0;
    for (auto s : padded) content += double(s.w - 4) * (s.h - 4);
    pack::Options o;
    o.trim = 2;
    auto t0 = std::chrono::steady_clock::now();
    pack::Result r = pack::pack(padded, o);
    double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    ASSERT_TRUE(r.ok && pack::valid(r, padded, 2));
    double eff = content / (double(r.width) * r.height);
    pack::Options p;
    p.method = pack::Method::Paper;
    p.trim = 2;
    pack::Result rp = pack::pack(padded, p);
    double eff_paper = content / (double(rp.width) * rp.height);
    std::printf("n=%d maxrects %.4f (%.0f ms)  paper %.4f\n", n, eff, ms, eff_paper);
    RecordProperty("efficiency_" + std::to_string(n), std::to_string(eff));
    EXPECT_GE(eff, 0.84) << n;
    EXPECT_GT(eff, eff_paper);
  }
}

TEST(Pack, PowerOfTwoAndMaxSide) {
  auto sizes = lognormal(300, 5, 2);
  pack::Options o;
  o.power_of_two = true;
  o.trim = 2;
  pack::Result r = pack::pack(sizes, o);
  ASSERT_TRUE(r.ok);
  EXPECT_EQ(r.width & (r.width - 1), 0);
  EXPECT_EQ(r.height & (r.height - 1), 0);
  EXPECT_TRUE(pack::valid(r, sizes, 2));
  o.power_of_two = false;
  o.max_side = 64;
  EXPECT_FALSE(pack::pack(sizes, o).ok);
}

TEST(Atlas, RemapsUvsExactly) {
  // Sampling the atlas at the new UVs gives what the patch gave at the old ones (bilinear,
  // clamp to edge), at every corner, edge and interior point of every face.
  Synth s = make_synth(24, 3, 7, false);
  ExportOptions o;
  Atlas a = build_ok(s.input(), o);
  EXPECT_EQ(a.scale, 1.0);
  EXPECT_EQ(a.colour_count, 2u);  // 200,200,200 twice and 10,200,30
  bool any_rot = false;
  for (auto& it : a.items) any_rot |= it.rotated;
  float worst = 0;
  for (size_t f = 0; f < s.entries.size(); ++f) {
    const Image& src = s.patches.at(s.entries[f].patch)->image;
    for (glm::vec3 b : bary_points(6)) {
      glm::vec4 want = sample(src, at_bary(s.entries[f].uv, b));
      glm::vec4 got = sample(a.image, at_bary(a.uvs[f], b));
      worst = std::max(worst, max_diff(want, got));
    }
  }
  std::printf("atlas %dx%d, %zu patches, efficiency %.3f, rotated items: %d, worst diff %.4f\n",
              a.image.width, a.image.height, a.patch_count, a.efficiency, int(any_rot), worst);
  EXPECT_LT(worst, 0.02f);
  EXPECT_TRUE(any_rot) << "test should exercise rotated placements";
}

TEST(Atlas, TrimsToUsedTexels) {
  // A 1000x1000 patch of which the faces use a 10x10 corner: the atlas stays small.
  Synth s;
  s.mesh.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  s.mesh.faces = {{0, 1, 2}};
  s.patches[5] = make_patch(5, Image(1000, 1000, Rgba8{1, 2, 3, 255}));
  s.patches[9] = make_patch(9, Image(8, 8, Rgba8{9, 9, 9, 255}));  // unused: not packed
  s.entries = {{5, {glm::vec2(0.100f, 0.100f), glm::vec2(0.110f, 0.100f), glm::vec2(0.100f, 0.110f)}}};
  Atlas a = build_ok(s.input(), ExportOptions{});
  EXPECT_EQ(a.patch_count, 1u);
  EXPECT_LE(a.image.width * a.image.height, 16 * 16);
}

TEST(Atlas, GuttersStopBleedingWhenDownscaled) {
  // Solid-colour patches: any other colour at a face's sample points is a neighbour bleeding in.
  Synth s = make_synth(30, 3, 11, true, 1.5);
  ExportOptions o;
  Atlas full = build_ok(s.input(), o);
  auto bleed = [&](const Atlas& a, const Image& im) {
    float worst = 0;
    size_t bad = 0, total = 0;
    for (size_t f = 0; f < s.entries.size(); ++f) {
      const Image& src = s.patches.at(s.entries[f].patch)->image;
      glm::vec4 want = sample(src, {0.5f, 0.5f});
      for (glm::vec3 b : bary_points(4)) {
        float d = max_diff(want, sample(im, at_bary(a.uvs[f], b)));
        worst = std::max(worst, d);
        bad += d > 2.0f;
        ++total;
      }
    }
    return std::pair<float, double>(worst, double(bad) / double(total));
  };
  // Naive: the finished atlas box-filtered 4x.
  auto [naive_worst, naive_frac] = bleed(full, box_down(full.image, 4));
  // Seam-safe: patches resampled at 1/4, re-packed, gutters re-dilated (max_size forces it).
  o.max_size = std::max(full.image.width, full.image.height) / 4;
  Atlas small = build_ok(s.input(), o);
  EXPECT_LT(small.scale, 0.3);
  EXPECT_LE(std::max(small.image.width, small.image.height), o.max_size);
  auto [safe_worst, safe_frac] = bleed(small, small.image);
  // And its first mip level (2x box): still no bleed with 2 px gutters.
  auto [mip_worst, mip_frac] = bleed(small, box_down(small.image, 2));
  std::printf("4x downscale bleed (max channel diff / share of samples > 2): naive atlas shrink %.1f / %.3f,"
              " seam-safe repack %.1f / %.3f, its mip 1 %.1f / %.3f (atlas %dx%d -> %dx%d, scale %.3f)\n",
              naive_worst, naive_frac, safe_worst, safe_frac, mip_worst, mip_frac, full.image.width,
              full.image.height, small.image.width, small.image.height, small.scale);
  RecordProperty("bleed_naive", std::to_string(naive_worst));
  RecordProperty("bleed_seam_safe", std::to_string(safe_worst));
  EXPECT_GT(naive_worst, 20.0f);  // the naive shrink does bleed (so the test can see it)
  EXPECT_LE(safe_worst, 1.0f);
  EXPECT_LE(mip_worst, 1.0f);
}

TEST(Atlas, SizeLimitAndPowerOfTwo) {
  Synth s = make_synth(20, 2, 3, false);
  ExportOptions o;
  o.max_size = 256;
  o.power_of_two = true;
  Atlas a = build_ok(s.input(), o);
  EXPECT_LE(a.image.width, 256);
  EXPECT_LE(a.image.height, 256);
  EXPECT_EQ(a.image.width & (a.image.width - 1), 0);
  EXPECT_EQ(a.image.height & (a.image.height - 1), 0);
  for (auto& t : a.uvs)
    for (auto& uv : t) {
      EXPECT_GE(uv.x, 0.0f); EXPECT_LE(uv.x, 1.0f); EXPECT_GE(uv.y, 0.0f); EXPECT_LE(uv.y, 1.0f);
    }
}

TEST(Atlas, Errors) {
  Synth s = make_synth(4, 2, 1, false);
  s.entries[0].patch = 999;
  auto r = build_atlas(s.input(), ExportOptions{});
  ASSERT_TRUE(!r.has_value());
  Synth e;
  EXPECT_FALSE(build_atlas(e.input(), ExportOptions{}).has_value());
}

namespace {

// One patch (id 7) of size w x h whose faces form a thin diagonal band of quads from the top-left
// to the bottom-right, plus two isolated faces in the far corners: one bounding box would be
// nearly the whole patch. Texels carry a pattern (or one colour when solid).
Synth diagonal_band(int w, int h, int quads, bool solid, Rgba8 colour = {30, 140, 220, 255}) {
  Synth s;
  Image im(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      im.at(x, y) = solid ? colour : Rgba8{uint8_t(x * 3), uint8_t(y * 5), uint8_t((x * y) & 0xFF), 255};
  s.patches[7] = make_patch(7, std::move(im));
  s.patches[1] = make_patch(1, Image(1, 1, Rgba8{200, 200, 200, 255}));
  auto quad = [&](glm::vec2 a, glm::vec2 b, glm::vec2 c, glm::vec2 d, PatchId id) {
    uint32_t v = uint32_t(s.mesh.positions.size());
    for (glm::vec2 p : {a, b, c, d}) s.mesh.positions.push_back({p.x, p.y, 0.0f});
    s.mesh.faces.push_back({v, v + 1, v + 2});
    s.entries.push_back({id, {a, b, c}});
    s.mesh.faces.push_back({v, v + 2, v + 3});
    s.entries.push_back({id, {a, c, d}});
  };
  const float bw = 0.04f;  // band width in uv
  for (int i = 0; i < quads; ++i) {
    float t0 = 0.05f + 0.9f * float(i) / quads, t1 = 0.05f + 0.9f * float(i + 1) / quads;
    quad({t0, t0}, {t1, t1}, {t1, t1 + bw}, {t0, t0 + bw}, 7);
  }
  quad({0.90f, 0.02f}, {0.94f, 0.02f}, {0.94f, 0.06f}, {0.90f, 0.06f}, 7);
  quad({0.02f, 0.90f}, {0.06f, 0.90f}, {0.06f, 0.94f}, {0.02f, 0.94f}, 7);
  quad({0.5f, 0.5f}, {0.5f, 0.5f}, {0.5f, 0.5f}, {0.5f, 0.5f}, 1);
  return s;
}

float worst_remap_diff(const Synth& s, const Atlas& a) {
  float worst = 0;
  for (size_t f = 0; f < s.entries.size(); ++f) {
    const Image& src = s.patches.at(s.entries[f].patch)->image;
    for (glm::vec3 b : bary_points(6))
      worst = std::max(worst, max_diff(sample(src, at_bary(s.entries[f].uv, b)), sample(a.image, at_bary(a.uvs[f], b))));
  }
  return worst;
}

}  // namespace

TEST(Atlas, SplitsPatchIntoSeveralRectangles) {
  Synth s = diagonal_band(300, 300, 30, false);
  ExportOptions one;
  one.split_patches = false;
  Atlas box = build_ok(s.input(), one);
  Atlas split = build_ok(s.input(), ExportOptions{});
  const double box_area = double(box.image.width) * box.image.height;
  const double split_area = double(split.image.width) * split.image.height;
  std::printf("diagonal band: one box %dx%d (%zu rects), split %dx%d (%zu rects), %.1f%% of the texels\n",
              box.image.width, box.image.height, box.rect_count, split.image.width, split.image.height,
              split.rect_count, 100 * split_area / box_area);
  EXPECT_EQ(box.rect_count, 1u);
  EXPECT_EQ(split.patch_count, 1u);
  EXPECT_GE(split.rect_count, 4u);                 // the corners on their own, the band cut up
  EXPECT_LE(split.rect_count, 64u);
  EXPECT_LT(split_area, 0.35 * box_area);
  // Every face still samples exactly what it sampled in its patch.
  EXPECT_LT(worst_remap_diff(s, split), 0.02f);
  EXPECT_LT(worst_remap_diff(s, box), 0.02f);
}

TEST(Atlas, SplitRectanglesGetTheirOwnGutters) {
  // Each rectangle's gutter repeats its own border texels: the texel just outside a rectangle's
  // content equals the content's edge texel (not whatever its neighbour holds).
  Synth s = diagonal_band(200, 200, 20, false);
  Atlas a = build_ok(s.input(), ExportOptions{});
  ASSERT_GT(a.rect_count, 2u);
  const int g = ExportOptions{}.gutter;
  size_t checked = 0;
  for (const AtlasItem& it : a.items) {
    if (it.patch == 0) continue;
    const int pw = it.rotated ? it.h : it.w, ph = it.rotated ? it.w : it.h;  // as placed
    for (int d = 1; d <= g; ++d)
      for (int j = 0; j < ph; ++j) {
        int yy = it.y + j;
        if (it.x - d >= 0) { EXPECT_EQ(a.image.at(it.x - d, yy), a.image.at(it.x, yy)); ++checked; }
        if (it.x + pw - 1 + d < a.image.width) {
          EXPECT_EQ(a.image.at(it.x + pw - 1 + d, yy), a.image.at(it.x + pw - 1, yy));
          ++checked;
        }
      }
  }
  EXPECT_GT(checked, 100u);
}

TEST(Atlas, SplitPatchesDownscaleWithoutBleeding) {
  // Two solid patches, each cut into several rectangles, downscaled 4x seam-safely: no face
  // samples the other patch's colour.
  Synth s = diagonal_band(400, 400, 24, true, Rgba8{250, 10, 10, 255});
  Synth t = diagonal_band(400, 400, 24, true, Rgba8{10, 10, 250, 255});
  s.patches[8] = t.patches.at(7);
  const uint32_t off = uint32_t(s.mesh.positions.size());
  s.mesh.positions.insert(s.mesh.positions.end(), t.mesh.positions.begin(), t.mesh.positions.end());
  for (size_t f = 0; f < t.mesh.faces.size(); ++f) {
    s.mesh.faces.push_back(t.mesh.faces[f] + glm::uvec3(off));
    FaceEntry e = t.entries[f];
    if (e.patch == 7) e.patch = 8;
    s.entries.push_back(e);
  }
  ExportOptions o;
  Atlas full = build_ok(s.input(), o);
  o.max_size = std::max(full.image.width, full.image.height) / 4;
  Atlas small = build_ok(s.input(), o);
  ASSERT_LT(small.scale, 0.3);
  EXPECT_GT(small.rect_count, 4u);
  float worst = 0;
  for (size_t f = 0; f < s.entries.size(); ++f) {
    glm::vec4 want = sample(s.patches.at(s.entries[f].patch)->image, {0.5f, 0.5f});
    for (const Image* im : {&small.image}) {
      Image mip = box_down(*im, 2);
      for (glm::vec3 b : bary_points(4)) {
        worst = std::max(worst, max_diff(want, sample(*im, at_bary(small.uvs[f], b))));
        worst = std::max(worst, max_diff(want, sample(mip, at_bary(small.uvs[f], b))));
      }
    }
  }
  std::printf("split patches 4x downscale (atlas %dx%d -> %dx%d, %zu rects): worst bleed %.1f\n", full.image.width,
              full.image.height, small.image.width, small.image.height, small.rect_count, worst);
  EXPECT_LE(worst, 1.0f);
}

TEST(Atlas, SplitDoesNotExplode) {
  // 2000 isolated single faces scattered over one patch: far more clusters than the per-patch
  // limit, so the patch keeps one box rather than thousands of gutter-wrapped scraps.
  Synth s;
  s.patches[3] = make_patch(3, Image(512, 512, Rgba8{5, 6, 7, 255}));
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.01f, 0.98f);
  for (int i = 0; i < 2000; ++i) {
    uint32_t v = uint32_t(s.mesh.positions.size());
    glm::vec2 a(u(rng), u(rng));
    s.mesh.positions.insert(s.mesh.positions.end(), {{a.x, a.y, 0}, {a.x + 0.003f, a.y, 0}, {a.x, a.y + 0.003f, 0}});
    s.mesh.faces.push_back({v, v + 1, v + 2});
    s.entries.push_back({3, {a, a + glm::vec2(0.003f, 0), a + glm::vec2(0, 0.003f)}});
  }
  auto t0 = std::chrono::steady_clock::now();
  Atlas a = build_ok(s.input(), ExportOptions{});
  double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LE(a.rect_count, 64u);
  EXPECT_LT(worst_remap_diff(s, a), 0.02f);
  std::printf("[ timing ] split atlas of 2000 scattered faces: %.1f ms (bench_export measures)\n", ms);
}

namespace {

// A two-face document whose patch is red in its top half and blue in its bottom half; face 0 maps
// into the top half (small v), face 1 into the bottom half.
Synth red_top() {
  Synth s;
  s.mesh.positions = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
  s.mesh.faces = {{0, 1, 2}, {0, 2, 3}};
  Image im(16, 16);
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x) im.at(x, y) = y < 8 ? Rgba8{255, 0, 0, 255} : Rgba8{0, 0, 255, 255};
  s.patches[4] = make_patch(4, std::move(im));
  s.entries = {{4, {glm::vec2(0.1f, 0.1f), glm::vec2(0.9f, 0.1f), glm::vec2(0.5f, 0.4f)}},
               {4, {glm::vec2(0.1f, 0.6f), glm::vec2(0.9f, 0.6f), glm::vec2(0.5f, 0.9f)}}};
  return s;
}

}  // namespace

TEST(Writers, GlbUvConventionRoundTrip) {
  Synth s = red_top();
  ExportOptions o;
  Atlas a = build_ok(s.input(), o);
  std::string glb = encode_glb(s.input(), a, o);
  // Parse the GLB by hand: header, JSON chunk, BIN chunk.
  auto u32 = [&](size_t off) { uint32_t v; std::memcpy(&v, glb.data() + off, 4); return v; };
  ASSERT_GE(glb.size(), 20u);
  ASSERT_EQ(glb.substr(0, 4), "glTF");
  ASSERT_EQ(u32(4), 2u);
  ASSERT_EQ(u32(8), glb.size());
  const uint32_t jlen = u32(12);
  ASSERT_EQ(u32(16), 0x4E4F534Au);
  nlohmann::json j = nlohmann::json::parse(glb.substr(20, jlen));
  const size_t bin = 20 + jlen + 8;
  ASSERT_EQ(u32(20 + jlen + 4), 0x004E4942u);
  ASSERT_EQ(j["meshes"].size(), 1u);
  const auto& prim = j["meshes"][0]["primitives"][0];
  const auto& acc = j["accessors"][prim["attributes"]["TEXCOORD_0"].get<int>()];
  const auto& bv = j["bufferViews"][acc["bufferView"].get<int>()];
  ASSERT_EQ(acc["count"].get<int>(), 6);
  std::vector<float> uv(12);
  std::memcpy(uv.data(), glb.data() + bin + bv.value("byteOffset", 0) + acc.value("byteOffset", 0), 48);
  // The embedded PNG, decoded on its own (top row first).
  const auto& ibv = j["bufferViews"][j["images"][0]["bufferView"].get<int>()];
  EXPECT_EQ(j["images"][0]["mimeType"], "image/png");
  auto img = decode_png(std::string_view(glb.data() + bin + ibv.value("byteOffset", 0), ibv["byteLength"].get<size_t>()));
  ASSERT_TRUE(std::holds_alternative<Image>(img));
  const Image& tex = std::get<Image>(img);
  for (int f = 0; f < 2; ++f) {
    glm::vec2 c = (glm::vec2(uv[f * 6 + 0], uv[f * 6 + 1]) + glm::vec2(uv[f * 6 + 2], uv[f * 6 + 3]) +
                   glm::vec2(uv[f * 6 + 4], uv[f * 6 + 5])) / 3.0f;
    glm::vec4 col = sample(tex, c);  // row = v * height: glTF's convention
    if (f == 0) { EXPECT_GT(col.r, 250); EXPECT_LT(col.b, 5); }
    else { EXPECT_GT(col.b, 250); EXPECT_LT(col.r, 5); }
  }
  // OBJ: vt v = 1 - v.
  ObjFiles obj = encode_obj(s.input(), a, "m", o);
  std::istringstream is(obj.obj);
  std::string line;
  size_t k = 0;
  while (std::getline(is, line)) {
    if (line.rfind("vt ", 0) != 0) continue;
    float u = 0, v = 0;
    std::sscanf(line.c_str(), "vt %f %f", &u, &v);
    EXPECT_NEAR(u, a.uvs[k / 3][k % 3].x, 1e-6);
    EXPECT_NEAR(v, 1.0f - a.uvs[k / 3][k % 3].y, 1e-6);
    ++k;
  }
  EXPECT_EQ(k, 6u);
}

namespace {

nlohmann::json glb_json(const std::string& glb, size_t* bin_len = nullptr) {
  auto u32 = [&](size_t off) { uint32_t v; std::memcpy(&v, glb.data() + off, 4); return v; };
  if (glb.size() < 28 || glb.substr(0, 4) != "glTF") return {};
  const uint32_t jlen = u32(12);
  if (bin_len) *bin_len = u32(20 + jlen);
  return nlohmann::json::parse(glb.substr(20, jlen));
}

}  // namespace

TEST(Writers, GlbLayout) {
  // The hand-written GLB: aligned, padded chunks; accessors, views and the painted material.
  Synth s = make_synth(8, 2, 4, false);
  Atlas a = build_ok(s.input(), ExportOptions{});
  for (bool draco : {false, true}) {
    ExportOptions o;
    o.draco = draco;
    std::string glb = encode_glb(s.input(), a, o);
    ASSERT_FALSE(glb.empty());
    auto u32 = [&](size_t off) { uint32_t v; std::memcpy(&v, glb.data() + off, 4); return v; };
    const uint32_t jlen = u32(12);
    EXPECT_EQ(jlen % 4, 0u);
    EXPECT_EQ(glb[20 + jlen - 1] == ' ' || glb[20 + jlen - 1] == '}', true);
    size_t bin_len = 0;
    nlohmann::json j = glb_json(glb, &bin_len);
    EXPECT_EQ(bin_len % 4, 0u);
    EXPECT_EQ(glb.size(), 20 + jlen + 8 + bin_len);
    EXPECT_LE(j["buffers"][0]["byteLength"].get<size_t>(), bin_len);
    EXPECT_GT(j["buffers"][0]["byteLength"].get<size_t>() + 4, bin_len);
    EXPECT_FALSE(j["buffers"][0].contains("uri"));
    EXPECT_EQ(j["asset"]["version"], "2.0");
    const auto& mat = j["materials"][0]["pbrMetallicRoughness"];
    EXPECT_EQ(mat["baseColorTexture"]["index"], 0);
    EXPECT_EQ(mat["metallicFactor"].get<double>(), 0.0);
    EXPECT_EQ(mat["roughnessFactor"].get<double>(), 1.0);
    EXPECT_EQ(j["textures"][0]["source"], 0);
    EXPECT_EQ(j["textures"][0]["sampler"], 0);
    // Clamped and without mipmaps: the atlas packs unrelated patches edge to edge, so a viewer's
    // mip levels would mix them (the live document samples without mipmaps too).
    EXPECT_EQ(j["samplers"][0]["minFilter"], 9729);
    EXPECT_EQ(j["samplers"][0]["magFilter"], 9729);
    EXPECT_EQ(j["samplers"][0]["wrapS"], 33071);
    EXPECT_EQ(j["samplers"][0]["wrapT"], 33071);
    EXPECT_EQ(j["images"][0]["mimeType"], "image/png");
    EXPECT_EQ(j["scenes"][0]["nodes"], nlohmann::json::array({0}));
    EXPECT_EQ(j["nodes"][0]["mesh"], 0);
    for (const auto& v : j["bufferViews"]) EXPECT_EQ(v["byteOffset"].get<size_t>() % 4, 0u);
    const auto& prim = j["meshes"][0]["primitives"][0];
    const auto& pos = j["accessors"][prim["attributes"]["POSITION"].get<int>()];
    ASSERT_EQ(pos["min"].size(), 3u);
    ASSERT_EQ(pos["max"].size(), 3u);
    EXPECT_EQ(pos["min"][0].get<double>(), 0.0);
    EXPECT_EQ(pos["max"][1].get<double>(), 8.0);
    if (!draco) {
      EXPECT_FALSE(j.contains("extensionsUsed"));
      for (const char* attr : {"POSITION", "NORMAL", "TEXCOORD_0"}) {
        const auto& acc = j["accessors"][prim["attributes"][attr].get<int>()];
        const auto& bv = j["bufferViews"][acc["bufferView"].get<int>()];
        EXPECT_EQ(bv["target"], 34962) << attr;
        EXPECT_EQ(bv["byteStride"], std::string(attr) == "TEXCOORD_0" ? 8 : 12) << attr;
        // Welded: corners that share position, normal and UV are one vertex.
        EXPECT_LT(acc["count"].get<size_t>(), s.mesh.faces.size() * 3) << attr;
        EXPECT_EQ(acc["count"], j["accessors"][prim["attributes"]["POSITION"].get<int>()]["count"]) << attr;
      }
      ASSERT_TRUE(prim.contains("indices"));
      const auto& idx = j["accessors"][prim["indices"].get<int>()];
      EXPECT_EQ(idx["count"].get<size_t>(), s.mesh.faces.size() * 3);
      EXPECT_EQ(idx["componentType"], 5123);  // unsigned short: few vertices
      EXPECT_EQ(j["bufferViews"][idx["bufferView"].get<int>()]["target"], 34963);
      EXPECT_FALSE(j["bufferViews"][j["images"][0]["bufferView"].get<int>()].contains("target"));
    } else {
      EXPECT_EQ(j["extensionsUsed"], nlohmann::json::array({"KHR_draco_mesh_compression"}));
      EXPECT_EQ(j["extensionsRequired"], nlohmann::json::array({"KHR_draco_mesh_compression"}));
      const auto& ext = prim["extensions"]["KHR_draco_mesh_compression"];
      EXPECT_TRUE(ext.contains("bufferView"));
      EXPECT_EQ(ext["attributes"].size(), 3u);
      EXPECT_FALSE(pos.contains("bufferView"));
      EXPECT_TRUE(prim.contains("indices"));
    }
  }
}

TEST(Writers, ZipHoldsTheThreeFiles) {
  Synth s = make_synth(6, 2, 2, false);
  Atlas a = build_ok(s.input(), ExportOptions{});
  ObjFiles f = encode_obj(s.input(), a, "painted");
  std::string zip = encode_obj_zip(f, "painted");
  EXPECT_EQ(crc32("123456789"), 0xCBF43926u);
  // The OBJ text is deflated: the archive is smaller than its files.
  EXPECT_LT(zip.size(), f.obj.size() + f.mtl.size() + f.png.size());
  // One vt per distinct UV, one vn per distinct normal: fewer lines than corners.
  size_t vts = 0;
  for (size_t at = f.obj.find("\nvt "); at != std::string::npos; at = f.obj.find("\nvt ", at + 1)) ++vts;
  EXPECT_LT(vts, s.mesh.faces.size() * 3);
  std::string path = out_dir() + "/zip_test.zip";
  ASSERT_FALSE(write_file_atomic(path, zip).has_value());
  if (std::system("command -v unzip >/dev/null 2>&1") == 0) {
    std::string out = run("unzip -t '" + path + "' 2>&1");
    EXPECT_NE(out.find("No errors detected"), std::string::npos) << out;
    EXPECT_NE(out.find("painted.obj"), std::string::npos);
    EXPECT_NE(out.find("painted.mtl"), std::string::npos);
    EXPECT_NE(out.find("painted.png"), std::string::npos);
  }
}

TEST(Writers, AtomicWritesLeaveNothingOnFailure) {
  Synth s = make_synth(6, 2, 2, false);
  std::string dir = out_dir() + "/atomic";
  fs::remove_all(dir);
  fs::create_directories(dir);
  // Into a missing directory: an error, and nothing anywhere.
  auto e = export_to_file(s.input(), dir + "/missing/x.obj", ExportOptions{});
  EXPECT_TRUE(e.has_value());
  e = export_to_file(s.input(), dir + "/x.fbx", ExportOptions{});
  EXPECT_TRUE(e.has_value());
  // An OBJ whose PNG cannot be renamed into place (a directory is in the way): nothing left.
  fs::create_directories(dir + "/y.png/blocker");
  e = export_to_file(s.input(), dir + "/y.obj", ExportOptions{});
  EXPECT_TRUE(e.has_value());
  EXPECT_FALSE(fs::exists(dir + "/y.obj"));
  EXPECT_FALSE(fs::exists(dir + "/y.mtl"));
  fs::remove_all(dir + "/y.png");
  // Successes: only the final files.
  EXPECT_FALSE(export_to_file(s.input(), dir + "/ok.glb", ExportOptions{}).has_value());
  EXPECT_FALSE(export_to_file(s.input(), dir + "/ok.obj", ExportOptions{}).has_value());
  EXPECT_FALSE(export_to_file(s.input(), dir + "/ok.zip", ExportOptions{}).has_value());
  std::vector<std::string> names;
  for (auto& p : fs::directory_iterator(dir)) names.push_back(p.path().filename().string());
  std::sort(names.begin(), names.end());
  EXPECT_EQ(names, (std::vector<std::string>{"ok.glb", "ok.mtl", "ok.obj", "ok.png", "ok.zip"}));
}

namespace {

bool have_validator() {
  return fs::exists(fs::path(CHAMELEON_SOURCE_DIR) / "node_modules" / "gltf-validator") &&
         std::system("command -v node >/dev/null 2>&1") == 0;
}

nlohmann::json validate(const std::string& path) {
  std::string out = run("node '" + std::string(CHAMELEON_SOURCE_DIR) + "/tests/validate_gltf.mjs' '" + path + "' 2>&1");
  try {
    return nlohmann::json::parse(out);
  } catch (...) {
    ADD_FAILURE() << "validator output: " << out;
    return {};
  }
}

// assimp info: face count and whether a texture came along.
void check_assimp(const std::string& path, size_t faces, bool embedded) {
  if (std::system("command -v assimp >/dev/null 2>&1") != 0) return;
  std::string out = run("assimp info '" + path + "' 2>&1");
  EXPECT_NE(out.find("Faces:              " + std::to_string(faces) + "\n"), std::string::npos) << out;
  if (embedded) {
    EXPECT_NE(out.find("Textures (embed.):  1\n"), std::string::npos) << out;
  }
  EXPECT_NE(out.find("$tex.file"), std::string::npos) << out;
}

}  // namespace

TEST(Writers, ValidatorAndAssimpAcceptSyntheticExports) {
  Synth s = make_synth(30, 3, 5, false);
  std::string dir = out_dir();
  ExportOptions o;
  ASSERT_FALSE(export_to_file(s.input(), dir + "/synth.glb", o).has_value());
  ASSERT_FALSE(export_to_file(s.input(), dir + "/synth.obj", o).has_value());
  check_assimp(dir + "/synth.glb", s.mesh.faces.size(), true);
  check_assimp(dir + "/synth.obj", s.mesh.faces.size(), false);
  if (!have_validator()) GTEST_SKIP() << "node_modules/gltf-validator not installed (npm install --no-save gltf-validator)";
  nlohmann::json r = validate(dir + "/synth.glb");
  std::printf("gltf-validator: %s\n", r.dump().substr(0, 600).c_str());
  EXPECT_EQ(r.value("errors", -1), 0) << r.dump(1);
  EXPECT_EQ(r.value("warnings", -1), 0) << r.dump(1);
  o.draco = true;
  ASSERT_FALSE(export_to_file(s.input(), dir + "/synth_draco.glb", o).has_value());
  EXPECT_LT(fs::file_size(dir + "/synth_draco.glb"), fs::file_size(dir + "/synth.glb"));
  r = validate(dir + "/synth_draco.glb");
  EXPECT_EQ(r.value("errors", -1), 0) << r.dump(1);
  EXPECT_EQ(r.value("warnings", -1), 0) << r.dump(1);
  EXPECT_TRUE(export_to_file(s.input(), dir + "/synth_draco.obj", o).has_value());  // Draco is GLB only
}

TEST(Writers, DegenerateFacesStillValid) {
  // Zero-area faces must not produce non-unit normals (a validator error).
  Synth s = red_top();
  s.mesh.positions.push_back({0, 0, 0});
  s.mesh.faces.push_back({0, 4, 1});  // 0 and 4 coincide
  s.mesh.faces.push_back({0, 0, 0});
  s.entries.push_back(s.entries[0]);
  s.entries.push_back(s.entries[1]);
  std::string path = out_dir() + "/degenerate.glb";
  ASSERT_FALSE(export_to_file(s.input(), path, ExportOptions{}).has_value());
  if (!have_validator()) GTEST_SKIP();
  nlohmann::json r = validate(path);
  EXPECT_EQ(r.value("errors", -1), 0) << r.dump(1);
  EXPECT_EQ(r.value("warnings", -1), 0) << r.dump(1);
}
