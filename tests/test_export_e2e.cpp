// Export end to end (the paper's section 4.3): a real mesh painted with strokes through the engine,
// exported, the export rendered unlit from the preset views and compared with the live document's
// render; the GLB checked by the Khronos validator and assimp, GLB and OBJ read back by our own
// loader.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include <nlohmann/json.hpp>

#include "export.h"
#include "raycast.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;
namespace fs = std::filesystem;

namespace {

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

std::unique_ptr<Document> painted_bunny() {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera front = view(*doc, "front", 640, 480);
  const Camera left = view(*doc, "left", 640, 480);
  const Camera topc = view(*doc, "top", 640, 480, 1.6f);
  apply_ok(*doc, stroke(front, line_points({200, 240}, {440, 250}, 40), 14, kRed));
  apply_ok(*doc, stroke(front, line_points({320, 120}, {330, 380}, 40), 6, kBlue));
  apply_ok(*doc, stroke(left, line_points({250, 200}, {400, 300}, 30), 20, kGreen));
  apply_ok(*doc, stroke(topc, line_points({200, 200}, {450, 260}, 30), 10, Rgba8{250, 200, 20, 255}));
  apply_ok(*doc, stroke(front, line_points({260, 300}, {380, 200}, 30), 9, Rgba8{120, 30, 160, 255}, true));
  return doc;
}

// Renders a mesh carrying the atlas as its imported texture: a fresh document shows it as is.
std::unique_ptr<Document> textured(const Document& doc, const Atlas& atlas) {
  Mesh m = *export_input(doc).mesh;  // the exported faces (a refined document's, retired ones left out)
  m.corner_uvs.clear();
  for (const auto& t : atlas.uvs) m.corner_uvs.insert(m.corner_uvs.end(), t.begin(), t.end());
  m.texture = atlas.image;
  m.wrap_u = m.wrap_v = Mesh::Wrap::clamp_to_edge;  // the sampler the GLB writes
  return open_document(std::move(m));
}


// Painted pixels (near red) in a render.
std::vector<bool> red_mask(const Image& im) {
  std::vector<bool> m(im.pixels.size());
  for (size_t i = 0; i < m.size(); ++i) {
    const Rgba8 p = im.pixels[i];
    m[i] = p.a > 0 && p.r > 180 && p.g < 90 && p.b < 90;
  }
  return m;
}

double worst_psnr(const Document& live, const Document& exported, const std::string& tag) {
  double worst = INFINITY;
  for (const char* name : kPresetViews) {
    const Camera cam = view(live, name, 640, 480);
    Image a = live.render(cam), b = exported.render(cam);
    double p = psnr_covered(a, b);
    std::printf("  %s %-6s PSNR %.2f dB\n", tag.c_str(), name, p);
    if (p < 35) {
      save(a, "export_" + tag + "_" + name + "_live.png");
      save(b, "export_" + tag + "_" + name + "_export.png");
    }
    worst = std::min(worst, p);
  }
  return worst;
}

}  // namespace

TEST(ExportE2E, PaintedBunnyMatchesLiveRender) {
  auto doc = painted_bunny();
  ASSERT_GT(doc->painted_face_count(), 50u);
  ExportOptions o;
  auto built = build_atlas(export_input(*doc), o);
  ASSERT_TRUE(built.has_value()) << built.error().reason;
  const Atlas& atlas = built.value();
  std::printf("bunny: %zu faces, %zu painted, %zu live patches (%zu texels); atlas %dx%d, %zu patches (%zu rects) + %zu "
              "colours, efficiency %.3f\n",
              doc->mesh().faces.size(), doc->painted_face_count(), doc->live_patch_count(), doc->live_texel_count(),
              atlas.image.width, atlas.image.height, atlas.patch_count, atlas.rect_count, atlas.colour_count,
              atlas.efficiency);
  RecordProperty("atlas_efficiency", std::to_string(atlas.efficiency));

  // The atlas itself (the UVs as exported) against the live document.
  auto exported = textured(*doc, atlas);
  EXPECT_GE(worst_psnr(*doc, *exported, "atlas"), 35.0);

  // The files, read back through the project's own loaders.
  const std::string dir = std::string(CHAMELEON_BINARY_DIR) + "/test_export_out";
  fs::create_directories(dir);
  for (const char* ext : {".glb", ".obj", "_draco.glb"}) {
    const std::string path = dir + "/bunny" + ext;
    ExportOptions oe = o;
    oe.draco = std::string(ext) == "_draco.glb";
    ASSERT_FALSE(export_to_file(*doc, path, oe).has_value());
    std::printf("  %s: %zu bytes\n", ext, size_t(fs::file_size(path)));
    LoadResult r = load_mesh_file(path);
    ASSERT_TRUE(std::holds_alternative<Mesh>(r)) << std::get<MeshError>(r).message();
    Mesh m = std::get<Mesh>(std::move(r));
    ASSERT_EQ(m.faces.size(), doc->mesh().faces.size());
    ASSERT_TRUE(m.has_texture());
    auto back = open_document(std::move(m));
    EXPECT_GE(worst_psnr(*doc, *back, std::string("file") + ext), 35.0) << ext;
    if (!oe.draco && std::system("command -v assimp >/dev/null 2>&1") == 0) {
      std::string out = run("assimp info '" + path + "' 2>&1");
      EXPECT_NE(out.find("Faces:              " + std::to_string(doc->mesh().faces.size()) + "\n"), std::string::npos)
          << out;
      EXPECT_NE(out.find("$tex.file"), std::string::npos) << out;
    }
  }
  const fs::path validator = fs::path(CHAMELEON_SOURCE_DIR) / "node_modules" / "gltf-validator";
  if (!fs::exists(validator) || std::system("command -v node >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "gltf-validator not installed";
  for (const char* name : {"bunny.glb", "bunny_draco.glb"}) {
    std::string out = run("node '" + std::string(CHAMELEON_SOURCE_DIR) + "/tests/validate_gltf.mjs' '" + dir + "/" +
                          name + "' 2>&1");
    nlohmann::json j = nlohmann::json::parse(out, nullptr, false);
    ASSERT_FALSE(j.is_discarded()) << out;
    std::printf("gltf-validator on %s: errors %d warnings %d infos %d hints %d\n", name, j.value("errors", -1),
                j.value("warnings", -1), j.value("infos", -1), j.value("hints", -1));
    EXPECT_EQ(j.value("errors", -1), 0) << j.dump(1);
    EXPECT_EQ(j.value("warnings", -1), 0) << j.dump(1);
  }
}

TEST(ExportE2E, DownscaledExportStaysClose) {
  // Over the size limit: patches resampled, gutters re-dilated. Blurrier, so a lower bar, but no
  // neighbour colours (which would cost far more than this).
  auto doc = painted_bunny();
  ExportOptions o;
  auto full = build_atlas(export_input(*doc), o).value();
  o.max_size = std::max(full.image.width, full.image.height) / 2;
  auto built = build_atlas(export_input(*doc), o);
  ASSERT_TRUE(built.has_value());
  const Atlas& half = built.value();
  EXPECT_LE(std::max(half.image.width, half.image.height), o.max_size);
  auto exported = textured(*doc, half);
  double p = worst_psnr(*doc, *exported, "half");
  std::printf("half-size export (scale %.3f, %dx%d): worst PSNR %.2f dB\n", half.scale, half.image.width,
              half.image.height, p);
  EXPECT_GE(p, 25.0);
}

// The export looks like the live document where q varies (exports bake q: docs/painting.md
// "Patches and re-projection"). 25 dots on a cube seen from three-quarters at 35 degrees: the
// exported model, drawn as any viewer draws a glTF (plain UVs, perspective-correct), against the
// live render of the same camera.
TEST(ExportE2E, DotsOnBigObliqueFacesStayWhereTheyWerePainted) {
  auto doc = open_document(cube_mesh());
  apply_ok(*doc, DunkOp{Rgba8{235, 235, 235, 255}});
  const int W = 800, H = 600;
  const glm::vec3 eye = glm::normalize(glm::vec3(1.0f, 0.75f, 1.3f)) * 6.1f;
  const Camera cam = look_at_camera(eye, {0, 0, 0}, {0, 1, 0}, 35.0f, W, H, 0.1f, 100.0f);
  const Image before = doc->render(cam);
  int dots = 0;
  for (int j = 0; j < 5; ++j)
    for (int i = 0; i < 5; ++i) {
      const glm::vec2 p(260.0f + 70.0f * i, 160.0f + 70.0f * j);
      if (before.at(int(p.x), int(p.y)).a == 0) continue;
      auto r = doc->apply(stroke(cam, {p}, 5, kRed));
      dots += std::holds_alternative<Delta>(r);
    }
  ASSERT_GE(dots, 20);
  auto built = build_atlas(export_input(*doc), {});
  ASSERT_TRUE(built.has_value()) << built.error().reason;
  auto exported = textured(*doc, built.value());
  const Image live = doc->render(cam), ex = exported->render(cam);
  const double psnr = psnr_covered(live, ex);
  const auto a = red_mask(live), b = red_mask(ex);
  size_t both = 0, either = 0;
  for (size_t i = 0; i < a.size(); ++i) both += a[i] && b[i], either += a[i] || b[i];
  const double overlap = either ? double(both) / double(either) : 0.0;
  std::printf("cube, %d dots: export vs live %.1f dB, painted pixels overlap %.3f (%zu px)\n", dots, psnr, overlap, either);
  save(live, "cube_dots_live.png");
  save(ex, "cube_dots_export.png");
  EXPECT_GE(psnr, 40.0);
  EXPECT_GE(overlap, 0.9);
}

// A grid of 1 px lines every 8 px painted at 8x zoom on a dense mesh, then exported.
TEST(ExportE2E, FineGridPaintedZoomedInExportsInPlace) {
  auto doc = open_document("bunny-npm-lowres.obj");
  apply_ok(*doc, DunkOp{Rgba8{235, 235, 235, 255}});
  const Camera cam = view(*doc, "front", 640, 480, 8.0f);
  const Image before = doc->render(cam);
  int lines = 0;
  for (int k = 0; k < 24; ++k) {
    const float c = 224.0f + 8.0f * float(k) - 96.0f;
    lines += std::holds_alternative<Delta>(doc->apply(stroke(cam, line_points({c, 144}, {c, 336}, 40), 0.6f, kRed)));
    lines += std::holds_alternative<Delta>(doc->apply(stroke(cam, line_points({224, c + 112}, {416, c + 112}, 40), 0.6f, kBlue)));
  }
  ASSERT_GE(lines, 40);
  auto built = build_atlas(export_input(*doc), {});
  ASSERT_TRUE(built.has_value()) << built.error().reason;
  auto exported = textured(*doc, built.value());
  const Image live = doc->render(cam), ex = exported->render(cam);
  const double psnr = psnr_covered(live, ex);
  std::printf("bunny grid at 8x zoom, %d lines: export vs live %.1f dB\n", lines, psnr);
  save(live, "grid8x_live.png");
  save(ex, "grid8x_export.png");
  EXPECT_GE(psnr, 30.0);
}

// A texture the file tiles 3x3 (REPEAT, UVs over [-1, 2]): the export, drawn as a viewer draws a
// glTF, looks like the live document, before and after a stroke across tiles.
TEST(ExportE2E, RepeatingTextureExportsAsShown) {
  for (int sub : {1, 3}) {
    auto doc = open_document(tiled_quad(Mesh::Wrap::repeat, sub));
    const Camera cam = look_at_camera({0.3f, 0.2f, 3.2f}, {0, 0, 0}, {0, 1, 0}, 45.0f, 640, 480, 0.1f, 100.0f);
    for (int pass = 0; pass < 2; ++pass) {
      if (pass == 1) apply_ok(*doc, stroke(cam, line_points({200, 150}, {450, 330}, 20), 7, kRed));
      auto built = build_atlas(export_input(*doc), {});
      ASSERT_TRUE(built.has_value()) << built.error().reason;
      auto exported = textured(*doc, built.value());
      const double p = psnr_covered(doc->render(cam), exported->render(cam));
      std::printf("tiled quad %dx%d%s: export vs live %.1f dB\n", sub, sub, pass ? " after a stroke" : "", p);
      EXPECT_GE(p, pass ? 35.0 : 30.0);
    }
  }
}

// Imported textures against a render of the original file made without the engine: a ray cast
// per pixel, the file's own UVs interpolated at the hit (3D barycentrics: perspective-correct)
// and its texture sampled bilinear with the file's sampler (REPEAT here). The live document,
// its GLB export, and that export after a stroke (against live) are compared.
namespace {
Image reference_render(const Mesh& m, const Camera& cam) {
  RayCaster rays(m);
  Image out(cam.width, cam.height, Rgba8{0, 0, 0, 0});
  const Image& t = *m.texture;
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      auto hit = rays.first_hit(ray_through(cam, {x + 0.5f, y + 0.5f}));
      if (!hit) continue;
      glm::vec2 uv(0.0f);
      for (int k = 0; k < 3; ++k) uv += hit->bary[k] * m.corner_uvs[size_t(hit->face) * 3 + size_t(k)];
      out.at(x, y) = sample_wrapped(t, uv, m.wrap_u, m.wrap_v);
      out.at(x, y).a = 255;
    }
  return out;
}
}  // namespace

TEST(ExportE2E, ImportedTexturesLookAsTheFileSays) {
  for (const char* name : {"gltf/BoxTextured-draco.glb", "gltf/DamagedHelmet.glb"}) {
    const Mesh original = load(name);
    ASSERT_TRUE(original.has_texture()) << name;
    auto doc = open_document(name);
    for (const char* v : {"front", "left"}) {
      const Camera cam = view(*doc, v, 480, 360);
      const Image ref = reference_render(original, cam), live = doc->render(cam);
      auto built = build_atlas(export_input(*doc), {});
      ASSERT_TRUE(built.has_value()) << built.error().reason;
      const Image exported = textured(*doc, built.value())->render(cam);
      const double pl = psnr_covered(live, ref), pe = psnr_covered(exported, ref);
      std::printf("%s %s: live vs original %.1f dB, export vs original %.1f dB\n", name, v, pl, pe);
      if (pl < 30) save(live, std::string("imported_live_") + v + ".png"), save(ref, std::string("imported_ref_") + v + ".png");
      EXPECT_GE(pl, 30.0) << name << " " << v;
      EXPECT_GE(pe, 30.0) << name << " " << v;
    }
    // After a stroke the export still matches the live document.
    const Camera cam = view(*doc, "front", 480, 360);
    auto r = doc->apply(stroke(cam, line_points({228, 172}, {252, 184}, 10), 5, kRed));
    ASSERT_TRUE(std::holds_alternative<Delta>(r)) << name;
    auto built = build_atlas(export_input(*doc), {});
    ASSERT_TRUE(built.has_value());
    const Image painted = doc->render(cam);
    const auto red = red_mask(painted);
    const size_t n_red = size_t(std::count(red.begin(), red.end(), true));
    EXPECT_GT(n_red, 120u) << name << ": the stroke does not show";
    const double ps = psnr_covered(painted, textured(*doc, built.value())->render(cam));
    std::printf("%s after a stroke (%zu px red): export vs live %.1f dB\n", name, n_red, ps);
    EXPECT_GE(ps, 35.0) << name;
  }
}

// Paintable UVs (?uv=paintable): every face has texture area of its own (one-colour faces share a
// texel otherwise), at least a texel's worth; the export still looks as the live document does.
TEST(ExportE2E, PaintableUvsGiveEveryFaceArea) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", 480, 360);
  apply_ok(*doc, stroke(cam, line_points({200, 180}, {280, 180}, 12), 10, kRed));
  ExportOptions o;
  o.paintable_uvs = true;
  auto built = build_atlas(export_input(*doc), o);
  ASSERT_TRUE(built.has_value()) << built.error().reason;
  const Atlas& atlas = built.value();
  size_t small = 0;
  double least = INFINITY;
  for (const auto& t : atlas.uvs) {
    const glm::vec2 a = (t[1] - t[0]) * glm::vec2(atlas.width, atlas.height), b = (t[2] - t[0]) * glm::vec2(atlas.width, atlas.height);
    const double area = 0.5 * std::abs(double(a.x) * b.y - double(a.y) * b.x);
    least = std::min(least, area);
    small += area < 1.0;
  }
  ExportOptions plain;
  auto shared = build_atlas(export_input(*doc), plain);
  ASSERT_TRUE(shared.has_value());
  size_t zero = 0;
  for (const auto& t : shared.value().uvs) zero += t[0] == t[1] && t[1] == t[2];
  std::printf("paintable: %zu faces, least %.2f texels, %zu under one texel (compact: %zu faces at one point); atlas %dx%d vs %dx%d\n",
              atlas.uvs.size(), least, small, zero, atlas.width, atlas.height, shared.value().width, shared.value().height);
  EXPECT_GT(zero, atlas.uvs.size() / 2);  // the compact layout: most faces on one texel
  EXPECT_GT(least, 0.0);
  EXPECT_LE(small, atlas.uvs.size() / 100);
  const double ps = worst_psnr(*doc, *textured(*doc, atlas), "paintable");
  EXPECT_GE(ps, 35.0);
}
