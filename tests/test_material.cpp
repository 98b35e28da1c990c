// Material channels (docs/painting.md "Material", PROTOCOL.md §4.1 "Material"): roughness,
// metalness and emission painted with the same brush and fill as colour, carried with the face
// through re-projection, painting in place, repacking, the store's stacked PNG, and read back
// from the exported maps at the painted point and nowhere else. Renders from the stroke's
// camera (EGL on llvmpipe) of the bunny from ../shared/meshes.
#include <gtest/gtest.h>

#include <cmath>

#include "export.h"
#include "png_codec.h"
#include "session_out.h"

#include <nlohmann/json.hpp>
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;

namespace {
constexpr int W = 640, H = 480;

StrokeOp material_stroke(const Camera& cam, std::vector<glm::vec2> line, float radius, std::optional<float> rough,
                         std::optional<float> metal) {
  StrokeOp s = stroke(cam, std::move(line), radius, kRed);
  s.material.color = false;
  s.material.roughness = rough;
  s.material.metalness = metal;
  return s;
}

// What an export's image holds at the surface point under screen point p (nearest texel through
// the face's atlas UVs, perspective-correct), or nullopt off the model.
std::optional<Rgba8> export_at(const ExportInput& in, const Atlas& atlas, const Image& img, const Camera& cam, glm::vec2 p) {
  const glm::mat4 vp = cam.proj * cam.view;
  float best = 1e30f;
  std::optional<Rgba8> out;
  for (uint32_t f = 0; f < in.mesh->faces.size(); ++f) {
    ScreenTri st;
    if (!project_face(*in.mesh, f, vp, cam.width, cam.height, st) || std::abs(st.area2) < 1e-6f) continue;
    float b[3];
    for (int k = 0; k < 3; ++k) {
      const glm::vec2 a = st.s[(k + 1) % 3], c = st.s[(k + 2) % 3];
      b[k] = ((c.x - a.x) * (p.y - a.y) - (c.y - a.y) * (p.x - a.x)) / st.area2;
    }
    if (b[0] < 0 || b[1] < 0 || b[2] < 0) continue;
    float w = 0, den = 0;
    glm::vec2 uv(0.0f);
    for (int k = 0; k < 3; ++k) w += b[k] * st.w[k], den += b[k] / st.w[k], uv += b[k] / st.w[k] * atlas.uvs[f][size_t(k)];
    if (w >= best) continue;
    best = w;
    uv /= den;
    out = img.at(std::clamp(int(uv.x * float(img.width)), 0, img.width - 1), std::clamp(int(uv.y * float(img.height)), 0, img.height - 1));
  }
  return out;
}
}  // namespace

// A stroke of roughness 0.25 and metalness 0.9 (colour off): the surface channel holds them under
// the brush, nothing outside it, and the colour is untouched everywhere.
TEST(Material, AStrokePaintsRoughnessAndMetalnessWhereItWentAndNowhereElse) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Image colour_before = doc->render(cam);
  const StrokeOp s = material_stroke(cam, line_points({260, 250}, {380, 250}, 20), 16, 0.25f, 0.9f);
  apply_ok(*doc, s);
  const Image colour_after = doc->render(cam);
  const Image surface = doc->render_channel(cam, kSurface);
  EXPECT_TRUE(doc->render_channel(cam, kEmission).pixels == Image(W, H).pixels) << "no emission was painted";
  size_t inside = 0, right = 0, outside = 0, leaked = 0, recoloured = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      recoloured += max_channel_diff(colour_before.at(x, y), colour_after.at(x, y)) > 0;
      if (!colour_before.at(x, y).a) continue;  // off the model
      const float d = float(distance_to_polyline({x + 0.5f, y + 0.5f}, s.points));
      const Rgba8 t = surface.at(x, y);
      if (d <= s.radius - 2.0f) {
        ++inside;
        right += std::abs(int(t.r) - 64) <= 2 && t.g >= 253 && std::abs(int(t.b) - 230) <= 2 && t.a >= 253;
      } else if (d >= s.radius + 2.0f) {
        ++outside;
        leaked += (t.r | t.g | t.b | t.a) != 0;
      }
    }
  std::printf("material stroke: %zu of %zu pixels under the brush hold (0.25, 0.9); %zu of %zu outside hold paint; %zu recoloured\n",
              right, inside, leaked, outside, recoloured);
  EXPECT_GT(inside, 1000u);
  EXPECT_EQ(right, inside);
  EXPECT_EQ(leaked, 0u);
  EXPECT_EQ(recoloured, 0u) << "a stroke of material alone changed the colour";
}

// Later operations move the channel with the face: a colour stroke across it (re-projection),
// a second material stroke over part (only metalness: roughness stays), the eraser over another
// part (the material's own again), undo of everything (nothing left), and a colour fill.
TEST(Material, ChannelsTravelThroughStrokesEraserFillAndUndo) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, material_stroke(cam, line_points({260, 250}, {380, 250}, 20), 16, 0.25f, 0.9f));
  // A red bar across the band, then metalness 0.1 over its left end, then the eraser on its right.
  apply_ok(*doc, stroke(cam, line_points({320, 200}, {320, 300}, 10), 6, kRed));
  apply_ok(*doc, material_stroke(cam, line_points({270, 250}, {285, 250}, 4), 8, std::nullopt, 0.1f));
  StrokeOp erase = stroke(cam, line_points({355, 250}, {370, 250}, 4), 8, kRed);
  erase.erase = true;
  apply_ok(*doc, erase);
  const Image colour = doc->render(cam);
  const Image surface = doc->render_channel(cam, kSurface);
  save(surface, "material_surface.png");
  auto near = [](Rgba8 t, int r, int g, int b, int a) {
    return std::abs(int(t.r) - r) <= 3 && std::abs(int(t.g) - g) <= 3 && std::abs(int(t.b) - b) <= 3 && std::abs(int(t.a) - a) <= 3;
  };
  EXPECT_TRUE(same_rgb(colour.at(320, 250), kRed, 2)) << "the red bar shows";
  EXPECT_TRUE(near(surface.at(320, 250), 64, 255, 230, 255)) << "under the red bar the roughness and metalness stay";
  EXPECT_TRUE(near(surface.at(300, 250), 64, 255, 230, 255));
  EXPECT_TRUE(near(surface.at(277, 250), 64, 255, 26, 255)) << "metalness 0.1 over it, roughness kept";
  EXPECT_TRUE(near(surface.at(362, 250), 0, 0, 0, 0)) << "the eraser brings the material's own back";
  EXPECT_TRUE(near(surface.at(362, 256), 0, 0, 0, 0));
  // A colour fill over the whole bunny keeps every channel.
  FillOp fill;
  fill.camera = cam;
  fill.point = {320, 350};
  fill.color = kBlue;
  apply_ok(*doc, fill);
  const Image filled = doc->render(cam), surface_filled = doc->render_channel(cam, kSurface);
  EXPECT_TRUE(same_rgb(filled.at(300, 250), kBlue, 2)) << "the fill reached the band";
  size_t differ = 0;
  for (size_t i = 0; i < surface.pixels.size(); ++i) differ += max_channel_diff(surface.pixels[i], surface_filled.pixels[i]) > 2;
  std::printf("material after a colour fill: %zu pixels of the surface channel moved\n", differ);
  EXPECT_LE(differ, 40u) << "a colour fill carried the channel along (only resampling at edges)";
  // Undo everything: no channel anywhere.
  for (int i = 0; i < 5; ++i) apply_ok(*doc, UndoOp{});
  EXPECT_TRUE(doc->render_channel(cam, kSurface).pixels == Image(W, H).pixels);
}

// A fill of material alone (roughness 0.5, colour off) over a region bounded by a red ring: the
// region's surface channel holds it, the ring's and the rest's none, the colour is unchanged.
TEST(Material, AFillPaintsMaterialOverItsRegion) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, stroke(cam, line_points({300, 300}, {340, 300}, 4), 30, kRed));
  const Image before = doc->render(cam);
  FillOp fill;
  fill.camera = cam;
  fill.point = {320, 300};
  fill.material.color = false;
  fill.material.roughness = 0.5f;
  apply_ok(*doc, fill);
  const Image after = doc->render(cam), surface = doc->render_channel(cam, kSurface);
  size_t moved = 0;
  for (size_t i = 0; i < before.pixels.size(); ++i) moved += max_channel_diff(before.pixels[i], after.pixels[i]) > 0;
  EXPECT_EQ(moved, 0u) << "a fill of material alone changed the colour";
  EXPECT_NEAR(surface.at(320, 300).r, 128, 2);
  EXPECT_EQ(surface.at(320, 300).g, 255);
  EXPECT_EQ(surface.at(320, 300).a, 0) << "metalness was not filled";
  EXPECT_EQ(surface.at(320, 380).g, 0) << "outside the red region nothing was filled";
}

// The export's metallic-roughness and emissive maps, read at the painted point and away from it,
// over the painted look's own (rough 1, metal 0, no emission); the GLB names them and embeds
// the same images.
TEST(Material, TheExportedMapsHoldThePaintAtThePaintedPointAndNowhereElse) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, material_stroke(cam, line_points({260, 250}, {380, 250}, 20), 16, 0.25f, 0.9f));
  StrokeOp glow = stroke(cam, line_points({300, 320}, {340, 320}, 10), 10, kRed);
  glow.material.emission = Rgba8{255, 128, 0, 255};
  glow.material.emission_strength = 4.0f;
  apply_ok(*doc, glow);
  const ExportInput in = export_input(*doc);
  auto built = build_atlas(in, ExportOptions{});
  ASSERT_TRUE(built.has_value()) << built.error().reason;
  const Atlas& atlas = built.value();
  ASSERT_FALSE(atlas.channels[kSurface].empty());
  ASSERT_FALSE(atlas.channels[kEmission].empty());
  const Image mr = bake_surface(atlas.channels[kSurface], 1.0f, 0.0f);
  const Image em = bake_emission(atlas.channels[kEmission], glm::vec3(0.0f));
  const auto painted = export_at(in, atlas, mr, cam, {320, 250}), away = export_at(in, atlas, mr, cam, {300, 285});
  ASSERT_TRUE(painted.has_value()) << "the stroke point misses the model";
  ASSERT_TRUE(away.has_value()) << "the point away misses the model";
  std::printf("export: metallic-roughness at the stroke (g %d, b %d), away (g %d, b %d)\n", painted->g, painted->b, away->g, away->b);
  EXPECT_NEAR(painted->g, 64, 2) << "roughness 0.25";
  EXPECT_NEAR(painted->b, 230, 2) << "metalness 0.9";
  EXPECT_EQ(away->g, 255) << "the painted look's own roughness";
  EXPECT_EQ(away->b, 0) << "and metalness";
  const auto glowing = export_at(in, atlas, em, cam, {320, 320}), dark = export_at(in, atlas, em, cam, {300, 285});
  ASSERT_TRUE(glowing.has_value() && dark.has_value());
  const Rgba8 want = emission_texel(Rgba8{255, 128, 0, 255}, 4.0f);
  EXPECT_NEAR(glowing->r, want.r, 2);
  EXPECT_NEAR(glowing->g, want.g, 2);
  EXPECT_EQ(dark->r | dark->g | dark->b, 0) << "no emission away from the stroke";
  // The OBJ's MTL names them as PBR maps (map_Pr, map_Pm, map_Ke), grey roughness and metalness.
  const ObjFiles obj = encode_obj(in, atlas, "model");
  ASSERT_EQ(obj.maps.size(), 3u);
  for (const char* key : {"map_Pr model_roughness.png", "map_Pm model_metallic.png", "map_Ke model_emission.png"})
    EXPECT_NE(obj.mtl.find(key), std::string::npos) << obj.mtl;
  auto rough = decode_png(obj.maps[0].second);
  ASSERT_TRUE(std::holds_alternative<Image>(rough));
  const auto rough_at = export_at(in, atlas, std::get<Image>(rough), cam, {320, 250});
  ASSERT_TRUE(rough_at.has_value());
  EXPECT_NEAR(rough_at->r, 64, 2) << "roughness 0.25 in the OBJ's roughness map";
  // The GLB.
  const std::string glb = encode_glb(in, atlas, ExportOptions{});
  ASSERT_FALSE(glb.empty());
  EXPECT_NE(glb.find("\"metallicRoughnessTexture\""), std::string::npos);
  EXPECT_NE(glb.find("\"emissiveTexture\""), std::string::npos);
  EXPECT_NE(glb.find("KHR_materials_emissive_strength"), std::string::npos);
  EXPECT_EQ(glb.find(encode_png(mr, ExportOptions{}.png_level)) != std::string::npos, true) << "the GLB embeds the baked map";
}

// The store and the wire carry a patch with channels as one stacked PNG: read back, it is the
// same patch (and an all-zero channel stays absent).
TEST(Material, AStackedPatchReadsBackAsItWas) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Delta d = apply_ok(*doc, material_stroke(cam, line_points({260, 250}, {380, 250}, 20), 16, 0.25f, std::nullopt));
  size_t with = 0;
  for (const PatchPtr& p : d.new_patches) {
    if (!p->has_channels()) continue;
    ++with;
    EXPECT_TRUE(p->channel[kSurface] != nullptr);
    EXPECT_TRUE(p->channel[kEmission] == nullptr);
    auto decoded = decode_png(encode_png(stacked_image(*p), 1));
    ASSERT_TRUE(std::holds_alternative<Image>(decoded));
    Patch back;
    ASSERT_TRUE(unstack_image(std::get<Image>(std::move(decoded)), p->image.width, p->image.height, back));
    EXPECT_TRUE(back.image == p->image);
    ASSERT_TRUE(back.channel[kSurface] != nullptr);
    EXPECT_TRUE(back.channel[kSurface]->image == p->channel[kSurface]->image);
    EXPECT_TRUE(back.channel[kEmission] == nullptr);
  }
  EXPECT_GT(with, 0u);
  Patch wrong;
  EXPECT_FALSE(unstack_image(Image(4, 7), 4, 4, wrong)) << "neither the recorded size nor a stack of it";
}

// Bad material values are refused by the engine with the reason, and change nothing.
TEST(Material, BadValuesAreRefused) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const uint64_t h = doc->state_hash();
  StrokeOp s = material_stroke(cam, line_points({260, 250}, {380, 250}, 4), 10, 1.5f, std::nullopt);
  StrokeOp none = material_stroke(cam, line_points({260, 250}, {380, 250}, 4), 10, std::nullopt, std::nullopt);
  StrokeOp blur = stroke(cam, line_points({260, 250}, {380, 250}, 4), 10, kRed);
  blur.tool = StrokeOp::Tool::blur;
  blur.material.roughness = 0.5f;
  for (const StrokeOp& bad : {s, none, blur}) {
    auto r = doc->apply(bad, 0);
    ASSERT_TRUE(std::holds_alternative<OpError>(r));
    EXPECT_EQ(std::get<OpError>(r).code, "bad_value") << std::get<OpError>(r).reason;
  }
  EXPECT_EQ(doc->state_hash(), h);
}

// The eye dropper picks every channel at a point: the painted values where they were painted
// (as a stroke would paint them again), none where the material's own shows.
TEST(Material, TheEyeDropperPicksThePaintedChannels) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  StrokeOp s = material_stroke(cam, line_points({260, 250}, {380, 250}, 20), 16, 0.25f, 0.9f);
  s.material.emission = Rgba8{255, 128, 0, 255};
  s.material.emission_strength = 4.0f;
  apply_ok(*doc, s);
  const auto at = doc->pick_channels(cam, {320, 250}), away = doc->pick_channels(cam, {300, 285});
  ASSERT_TRUE(at.has_value() && away.has_value());
  EXPECT_NEAR((*at)[kSurface].r, 64, 1);
  EXPECT_EQ((*at)[kSurface].g, 255);
  EXPECT_TRUE((*away)[kSurface] == Rgba8{} && (*away)[kEmission] == Rgba8{}) << "nothing painted there";
  EXPECT_FALSE(doc->pick_channels(cam, {5, 5}).has_value()) << "off the model";
  const nlohmann::json j = nlohmann::json::parse(protocol::encode(protocol::PickReply{protocol::RequestId{}, kRed, 7u, *at}));
  ASSERT_TRUE(j.contains("material")) << j.dump();
  EXPECT_NEAR(j["material"]["roughness"].get<double>(), 0.25, 0.01);
  EXPECT_NEAR(j["material"]["metalness"].get<double>(), 0.9, 0.01);
  const std::string hex = j["material"]["emission"];
  ASSERT_EQ(hex.size(), 7u);
  const int rgb[3] = {std::stoi(hex.substr(1, 2), nullptr, 16), std::stoi(hex.substr(3, 2), nullptr, 16), std::stoi(hex.substr(5, 2), nullptr, 16)};
  EXPECT_TRUE(rgb[0] == 255 && std::abs(rgb[1] - 128) <= 2 && rgb[2] <= 2) << hex << " (8-bit rounding of #ff8000 x 4 / 8)";
  EXPECT_NEAR(j["material"]["emission_strength"].get<double>(), 4.0, 0.1);
  const nlohmann::json none = nlohmann::json::parse(protocol::encode(protocol::PickReply{protocol::RequestId{}, kRed, 7u, *away}));
  EXPECT_FALSE(none.contains("material"));
}

// A dunk with material: the whole model one colour and one roughness and metalness; the eraser
// afterwards brings back the dunk's colour and the material's own channels; undo the dunk and
// nothing is painted in any channel.
TEST(Material, ADunkPaintsMaterialOverTheWholeModel) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  MaterialPaint m;
  m.roughness = 0.3f;
  m.metalness = 1.0f;
  apply_ok(*doc, DunkOp{kBlue, m});
  const Image colour = doc->render(cam), surface = doc->render_channel(cam, kSurface);
  size_t on = 0, right = 0;
  for (size_t i = 0; i < colour.pixels.size(); ++i) {
    if (!colour.pixels[i].a) continue;
    ++on;
    const Rgba8 t = surface.pixels[i];
    right += same_rgb(colour.pixels[i], kBlue, 0) && std::abs(int(t.r) - 77) <= 1 && t.g == 255 && t.b == 255 && t.a == 255;
  }
  EXPECT_GT(on, 10000u);
  EXPECT_EQ(right, on) << "every pixel of the model blue, roughness 0.3, metalness 1";
  StrokeOp erase = stroke(cam, line_points({260, 250}, {380, 250}, 20), 12, kRed);
  erase.erase = true;
  apply_ok(*doc, erase);
  EXPECT_TRUE(same_rgb(doc->render(cam).at(320, 250), kBlue, 2)) << "the eraser brings back the dunk's colour";
  EXPECT_TRUE(doc->render_channel(cam, kSurface).at(320, 250) == Rgba8{}) << "and the material's own channels";
  apply_ok(*doc, UndoOp{});
  apply_ok(*doc, UndoOp{});
  EXPECT_TRUE(doc->render_channel(cam, kSurface).pixels == Image(W, H).pixels);
  MaterialPaint off;
  off.color = false;
  off.roughness = 0.5f;
  auto r = doc->apply(DunkOp{kBlue, off});
  ASSERT_TRUE(std::holds_alternative<OpError>(r)) << "a dunk always paints the colour";
}

// Blur and clone act on the material channels as on the colour: across the edge of a painted
// roughness band a blur makes a ramp of roughness, and a clone copies the band's roughness and
// metalness to where it paints (onto faces that had none).
TEST(Material, BlurAndCloneActOnTheChannels) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  // A band of roughness 0.2 / metalness 1 (colour off), its lower edge along y = 262.
  apply_ok(*doc, material_stroke(cam, line_points({250, 250}, {400, 250}, 30), 12, 0.2f, 1.0f));
  const Image before = doc->render_channel(cam, kSurface);
  StrokeOp blur = stroke(cam, line_points({300, 262}, {350, 262}, 20), 14, kRed);
  blur.tool = StrokeOp::Tool::blur;
  blur.blur = 4.0f;
  apply_ok(*doc, blur);
  const Image after = doc->render_channel(cam, kSurface);
  // Cover of metalness (alpha) down across the edge at x = 325: a step before, a ramp after.
  int ramp_before = 0, ramp_after = 0;
  bool monotonic = true;
  for (int y = 252; y <= 276; ++y) {
    ramp_before += before.at(325, y).a > 30 && before.at(325, y).a < 225;
    ramp_after += after.at(325, y).a > 30 && after.at(325, y).a < 225;
    if (y > 252) monotonic = monotonic && after.at(325, y).a <= after.at(325, y - 1).a + 2;
  }
  std::printf("blur over the surface channel: ramp %d px before, %d px after; monotonic %d\n", ramp_before, ramp_after, int(monotonic));
  EXPECT_LE(ramp_before, 3);
  EXPECT_GE(ramp_after, 6) << "the blur did not soften the channel's edge";
  EXPECT_TRUE(monotonic);
  // Clone: from the band (60 px up) onto the bare surface below it.
  StrokeOp clone = stroke(cam, line_points({280, 310}, {320, 310}, 10), 6, kRed);
  clone.tool = StrokeOp::Tool::clone;
  clone.offset = {0.0f, -60.0f};
  apply_ok(*doc, clone);
  const Rgba8 copied = doc->render_channel(cam, kSurface).at(300, 310);
  std::printf("clone over the surface channel: (%d, %d, %d, %d) at the brush\n", copied.r, copied.g, copied.b, copied.a);
  EXPECT_NEAR(copied.r, 51, 3) << "roughness 0.2 copied";
  EXPECT_GE(copied.g, 250);
  EXPECT_GE(copied.b, 250) << "metalness 1 copied";
  EXPECT_TRUE(same_rgb(doc->render(cam).at(300, 310), kWhite, 3)) << "the bare white under the band copied too";
}
