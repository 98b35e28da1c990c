// Export end to end (issue 3): a real mesh painted with strokes through the engine, exported, the
// export rendered unlit from the preset views and compared with the live document's render;
// the GLB checked by the Khronos validator and assimp, GLB and OBJ read back by our own loader.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include <nlohmann/json.hpp>

#include "export.h"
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
std::unique_ptr<Document> textured(const Mesh& base, const Atlas& atlas) {
  Mesh m = base;
  m.corner_uvs.clear();
  for (const auto& t : atlas.uvs) m.corner_uvs.insert(m.corner_uvs.end(), t.begin(), t.end());
  m.texture = atlas.image;
  return open_document(std::move(m));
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
  ASSERT_TRUE(std::holds_alternative<Atlas>(built)) << std::get<std::string>(built);
  const Atlas& atlas = std::get<Atlas>(built);
  std::printf("bunny: %zu faces, %zu painted, %zu live patches (%zu texels); atlas %dx%d, %zu patches (%zu rects) + %zu "
              "colours, efficiency %.3f\n",
              doc->mesh().faces.size(), doc->painted_face_count(), doc->live_patch_count(), doc->live_texel_count(),
              atlas.image.width, atlas.image.height, atlas.patch_count, atlas.rect_count, atlas.colour_count,
              atlas.efficiency);
  RecordProperty("atlas_efficiency", std::to_string(atlas.efficiency));

  // The atlas itself (the UVs as exported) against the live document.
  auto exported = textured(doc->mesh(), atlas);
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
  auto full = std::get<Atlas>(build_atlas(export_input(*doc), o));
  o.max_size = std::max(full.image.width, full.image.height) / 2;
  auto built = build_atlas(export_input(*doc), o);
  ASSERT_TRUE(std::holds_alternative<Atlas>(built));
  const Atlas& half = std::get<Atlas>(built);
  EXPECT_LE(std::max(half.image.width, half.image.height), o.max_size);
  auto exported = textured(doc->mesh(), half);
  double p = worst_psnr(*doc, *exported, "half");
  std::printf("half-size export (scale %.3f, %dx%d): worst PSNR %.2f dB\n", half.scale, half.image.width,
              half.image.height, p);
  EXPECT_GE(p, 25.0);
}
