// Paint engine behaviour, checked the way a user would see it: renders from the stroke's own
// camera (EGL on llvmpipe, the product's path) of real meshes from ../shared/meshes.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

#include <glm/gtc/matrix_transform.hpp>
#include <nlohmann/json.hpp>

#include "export.h"
#include "mesh_io.h"
#include "png_codec.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;

namespace {

constexpr int W = 640, H = 480;

// The bunny split into two OBJ groups by the sign of x (relative to its centre), written as a
// real OBJ file and read back through the loader.
std::string write_two_group_bunny() {
  const Mesh m = load("bunny-npm-lowres.obj");
  const Bounds b = mesh_bounds(m);
  const std::string path = std::string(CHAMELEON_BINARY_DIR) + "/bunny-two-groups.obj";
  std::ofstream f(path);
  for (const glm::vec3& p : m.positions) f << "v " << p.x << " " << p.y << " " << p.z << "\n";
  for (int g = 0; g < 2; ++g) {
    f << "g " << (g == 0 ? "left" : "right") << "\n";
    for (const glm::uvec3& t : m.faces) {
      const float cx = (m.positions[t[0]].x + m.positions[t[1]].x + m.positions[t[2]].x) / 3.0f;
      if ((cx < b.centre().x) == (g == 0)) f << "f " << t[0] + 1 << " " << t[1] + 1 << " " << t[2] + 1 << "\n";
    }
  }
  return path;
}

// Face under every pixel centre (kNoFace off the model).
std::vector<uint32_t> face_ids(const Document& doc, const Camera& cam) {
  std::vector<uint32_t> ids(size_t(cam.width) * size_t(cam.height));
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x)
      ids[size_t(y) * size_t(cam.width) + size_t(x)] = doc.pick_face(cam, {x + 0.5f, y + 0.5f});
  return ids;
}

// Group of the face under each pixel, -1 off the model; pixels next to a different group are
// marked -2 (the rasteriser and the ray cast may disagree on which face owns an edge pixel).
std::vector<int> group_map(const Document& doc, const Camera& cam) {
  const auto ids = face_ids(doc, cam);
  std::vector<int> g(ids.size());
  for (size_t i = 0; i < ids.size(); ++i) g[i] = ids[i] == kNoFace ? -1 : int(doc.mesh().face_group[ids[i]]);
  std::vector<int> out = g;
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int xx = std::clamp(x + dx, 0, cam.width - 1), yy = std::clamp(y + dy, 0, cam.height - 1);
          if (g[size_t(yy) * size_t(cam.width) + size_t(xx)] != g[size_t(y) * size_t(cam.width) + size_t(x)])
            out[size_t(y) * size_t(cam.width) + size_t(x)] = -2;
        }
  return out;
}

size_t count_rgb(const Image& img, Rgba8 c, int tol) {
  size_t n = 0;
  for (const Rgba8& p : img.pixels) n += p.a != 0 && same_rgb(p, c, tol);
  return n;
}

}  // namespace

// Tolerance: 2 levels per channel (bilinear sampling at texel centres is exact up to rounding).
TEST(Stroke, PaintsInsideTheCapsuleAndNowhereElse) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Image before = doc->render(cam);
  const auto pts = line_points({260, 300}, {400, 310}, 50);
  const float R = 10;
  const Delta d = apply_ok(*doc, stroke(cam, pts, R, kRed));
  EXPECT_GT(d.faces.size(), 10u);
  const Image after = doc->render(cam);
  save(after, "stroke_capsule.png");
  size_t inside = 0, outside = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const Rgba8 b = before.at(x, y), a = after.at(x, y);
      const double dist = distance_to_polyline({x + 0.5f, y + 0.5f}, pts);
      if (b.a == 0) {
        ASSERT_EQ(a.a, 0) << "paint outside the model at " << x << "," << y;
      } else if (dist <= R - 1.0) {
        ++inside;
        ASSERT_TRUE(same_rgb(a, kRed, 2)) << "unpainted pixel inside the capsule at " << x << "," << y;
      } else if (dist >= R + 1.0) {
        ++outside;
        ASSERT_LE(max_channel_diff(a, b), 2) << "paint outside the capsule at " << x << "," << y;
      }
    }
  EXPECT_GT(inside, 2000u);
  EXPECT_GT(outside, 50000u);
}

// A quick flick sends few points: here both lie off the model, on either side of it. The smart
// brush starts from the first point of the centre line over the model, so the band across the
// body is painted as the same line sent with many points paints it (it was refused as
// off_model, though the feedback of a slower drag showed it).
TEST(Stroke, AFlickWhosePointsAllMissTheModelPaintsAcrossIt) {
  auto flicked = open_document("bunny-npm-lowres.obj");
  auto dragged = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*flicked, "front", W, H);
  const glm::vec2 a{8, 300}, b{W - 8.0f, 300};
  ASSERT_EQ(flicked->pick_face(cam, a), kNoFace);
  ASSERT_EQ(flicked->pick_face(cam, b), kNoFace);
  const float R = 8;
  const Delta d = apply_ok(*flicked, stroke(cam, {a, b}, R, kRed));
  EXPECT_GT(d.faces.size(), 10u);
  apply_ok(*dragged, stroke(cam, line_points(a, b, 200), R, kRed));
  const Image fl = flicked->render(cam), dr = dragged->render(cam);
  save(fl, "stroke_flick.png");
  const size_t red = count_rgb(fl, kRed, 2);
  EXPECT_GT(red, 1500u);
  size_t differ = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      differ += max_channel_diff(fl.at(x, y), dr.at(x, y)) > 8;
      if (same_rgb(fl.at(x, y), kRed, 2)) {
        ASSERT_LE(distance_to_polyline({x + 0.5f, y + 0.5f}, {a, b}), R + 1.0) << "paint off the line at " << x << "," << y;
      }
    }
  EXPECT_LE(differ, red / 100) << "the flick paints what the same line with many points paints";
}

TEST(Stroke, NeverCrossesAGroupBoundary) {
  auto doc = open_document(std::get<Mesh>(load_mesh_file(write_two_group_bunny())));
  const Camera cam = view(*doc, "front", W, H);
  const auto groups = group_map(*doc, cam);
  const Image before = doc->render(cam);
  // Starts on the left group (smaller screen x is -x in the front view) and runs across.
  const auto pts = line_points({250, 300}, {420, 300}, 50);
  apply_ok(*doc, stroke(cam, pts, 12, kRed));
  const Image after = doc->render(cam);
  save(after, "stroke_boundary.png");
  size_t red_left = 0, right_pixels = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const int g = groups[size_t(y) * W + size_t(x)];
      const Rgba8 a = after.at(x, y);
      if (g == 0 && same_rgb(a, kRed, 2)) ++red_left;
      if (g == 1) {
        ++right_pixels;
        ASSERT_EQ(max_channel_diff(a, before.at(x, y)), 0) << "paint crossed the boundary at " << x << "," << y;
      }
    }
  EXPECT_GT(red_left, 1000u);
  EXPECT_GT(right_pixels, 10000u);
}

TEST(Stroke, BoundaryOperationStopsPaintAndUndoReopensIt) {
  // The same cut as the two OBJ groups, but marked with a boundary operation on a plain mesh.
  Mesh split = std::get<Mesh>(load_mesh_file(write_two_group_bunny()));
  BoundaryOp cut;  // the edges between the groups, found from the grouped copy's topology
  {
    DocumentOptions o;
    Document grouped(split, o, renderer());
    for (uint32_t f = 0; f < grouped.mesh().faces.size(); ++f)
      for (int k = 0; k < 3; ++k)
        if (grouped.topology().is_boundary(f, k) && grouped.topology().raw_neighbour(f, k) != kNoFace)
          cut.edges.push_back({grouped.mesh().faces[f][k], grouped.mesh().faces[f][(k + 1) % 3]});
  }
  ASSERT_GT(cut.edges.size(), 20u);
  DocumentOptions plain;
  plain.topology.group_boundaries = false;
  auto doc = open_document(split, plain);
  const Camera cam = view(*doc, "front", W, H);
  const auto groups = group_map(*doc, cam);
  const Image before = doc->render(cam);
  apply_ok(*doc, cut);
  const auto pts = line_points({250, 300}, {420, 300}, 50);
  apply_ok(*doc, stroke(cam, pts, 12, kRed));
  Image after = doc->render(cam);
  for (size_t i = 0; i < groups.size(); ++i)
    if (groups[i] == 1) { ASSERT_EQ(max_channel_diff(after.pixels[i], before.pixels[i]), 0); }
  // Undo the stroke and the cut: now the same stroke paints both sides.
  apply_ok(*doc, UndoOp{});
  apply_ok(*doc, UndoOp{});
  apply_ok(*doc, stroke(cam, pts, 12, kRed));
  after = doc->render(cam);
  size_t red_right = 0;
  for (size_t i = 0; i < groups.size(); ++i) red_right += groups[i] == 1 && same_rgb(after.pixels[i], kRed, 2);
  EXPECT_GT(red_right, 1000u);
}

TEST(Stroke, NormalModeLeavesTheFarSideAndLaserPaintsIt) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera front = view(*doc, "front", W, H), back = view(*doc, "back", W, H);
  const Image back0 = doc->render(back);
  const auto pts = line_points({320, 200}, {320, 360}, 50);
  apply_ok(*doc, stroke(front, pts, 10, kRed));
  EXPECT_EQ(doc->render(back), back0) << "a normal stroke reached the far side";
  const Delta laser = apply_ok(*doc, stroke(front, pts, 10, kBlue, /*laser=*/true));
  EXPECT_GE(laser.new_patches.size(), 2u) << "front and back layers must get patches of their own";
  const Image back1 = doc->render(back);
  save(back1, "laser_back.png");
  EXPECT_GT(count_rgb(back1, kBlue, 2), 1000u);
  EXPECT_GT(count_rgb(doc->render(front), kBlue, 2), 1000u);
}

TEST(Stroke, LaserKeepsTheFarSidesEarlierPaint) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera front = view(*doc, "front", W, H), back = view(*doc, "back", W, H);
  // A green band on the front and a blue band on the back, where the two sides overlap on
  // screen; then a red laser line through the middle (x = W/2 is the plane x = centre, which both
  // cameras see as the vertical line through the image centre). The paper shared one bitmap
  // between front and back, so one side took the other's colour; here each side keeps its own.
  apply_ok(*doc, stroke(front, line_points({220, 250}, {420, 250}, 50), 14, kGreen));
  apply_ok(*doc, stroke(back, line_points({220, 250}, {420, 250}, 50), 14, kBlue));
  const Image f1 = doc->render(front), b1 = doc->render(back);
  apply_ok(*doc, stroke(front, line_points({320, 150}, {320, 380}, 50), 6, kRed, true));
  const Image f2 = doc->render(front), b2 = doc->render(back);
  save(b2, "laser_keeps_back.png");
  save(f2, "laser_keeps_front.png");
  // Interior of each band (the pixel and its 8 neighbours in the band's colour), away from the
  // laser line: re-projection resamples, so the one-pixel anti-aliased rim may shift a little.
  auto check = [&](const Image& before, const Image& after, Rgba8 colour) {
    size_t kept = 0, lost = 0;
    for (int y = 1; y < H - 1; ++y)
      for (int x = 1; x < W - 1; ++x) {
        if (std::abs(x + 0.5 - W / 2.0) < 6 + 2) continue;  // the laser's capsule and its rim
        bool interior = true;
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) interior = interior && same_rgb(before.at(x + dx, y + dy), colour, 2);
        if (!interior) continue;
        (same_rgb(after.at(x, y), colour, 2) ? kept : lost)++;
      }
    EXPECT_GT(kept, 2000u);
    EXPECT_EQ(lost, 0u);
  };
  check(b1, b2, kBlue);
  check(f1, f2, kGreen);
  EXPECT_GT(count_rgb(b2, kRed, 2), 300u);
  EXPECT_GT(count_rgb(f2, kRed, 2), 300u);
}

TEST(History, UndoAndRedoArePixelIdentical) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Image r0 = doc->render(cam);
  const uint64_t h0 = doc->state_hash();
  apply_ok(*doc, stroke(cam, line_points({260, 280}, {380, 330}, 50), 10, kRed));
  apply_ok(*doc, stroke(cam, line_points({300, 250}, {300, 350}, 50), 8, kBlue));
  const Image r2 = doc->render(cam);
  const uint64_t h2 = doc->state_hash();
  const Delta u = apply_ok(*doc, UndoOp{});
  EXPECT_TRUE(u.new_patches.empty()) << "undo re-renders nothing";
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->render(cam), r0);  // tolerance 0
  EXPECT_EQ(doc->state_hash(), h0);
  apply_ok(*doc, RedoOp{});
  apply_ok(*doc, RedoOp{});
  EXPECT_EQ(doc->render(cam), r2);
  EXPECT_EQ(doc->state_hash(), h2);
  auto none = doc->apply(RedoOp{});
  ASSERT_TRUE(std::holds_alternative<OpError>(none));
  EXPECT_EQ(std::get<OpError>(none).code, "nothing_to_redo");
}

TEST(History, UndoIsPerUserAndKeepsOthersWork) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const auto pts = line_points({260, 300}, {380, 300}, 50);
  apply_ok(*doc, stroke(cam, pts, 10, kRed), /*user=*/1);
  apply_ok(*doc, stroke(cam, line_points({320, 260}, {320, 340}, 50), 8, kBlue), /*user=*/2);
  const Image both = doc->render(cam);
  apply_ok(*doc, UndoOp{}, 1);  // user 1 takes back the red stroke
  const Image after = doc->render(cam);
  size_t blue_before = count_rgb(both, kBlue, 2), blue_after = count_rgb(after, kBlue, 2);
  EXPECT_GT(blue_before, 500u);
  EXPECT_EQ(blue_after, blue_before) << "user 2's stroke was damaged by user 1's undo";
  EXPECT_LT(count_rgb(after, kRed, 2), count_rgb(both, kRed, 2));
}

TEST(Fill, FillsOnePartAndLeavesTheRestFromEveryPresetView) {
  auto doc = open_document(std::get<Mesh>(load_mesh_file(write_two_group_bunny())));
  const int w = 320, h = 240;
  std::vector<Image> before;
  for (const char* v : kPresetViews) before.push_back(doc->render(view(*doc, v, w, h)));
  FillOp fill;
  fill.camera = view(*doc, "front", w, h);
  fill.point = {130, 150};  // on the left group
  ASSERT_EQ(doc->mesh().face_group[doc->pick_face(fill.camera, fill.point)], 0u);
  fill.color = kGreen;
  apply_ok(*doc, fill);
  size_t green = 0;
  for (size_t vi = 0; vi < std::size(kPresetViews); ++vi) {
    const Camera cam = view(*doc, kPresetViews[vi], w, h);
    const auto groups = group_map(*doc, cam);
    const Image after = doc->render(cam);
    for (size_t i = 0; i < groups.size(); ++i) {
      if (groups[i] == 1) { ASSERT_EQ(max_channel_diff(after.pixels[i], before[vi].pixels[i]), 0) << kPresetViews[vi]; }
      if (groups[i] == 0) {
        ASSERT_TRUE(same_rgb(after.pixels[i], kGreen, 0)) << kPresetViews[vi];
        ++green;
      }
    }
  }
  EXPECT_GT(green, 5000u);
}

TEST(Fill, ByColourFillsOnlyTheClickedColour) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const auto pts = line_points({260, 300}, {400, 300}, 50);
  apply_ok(*doc, stroke(cam, pts, 16, kRed));
  FillOp fill;
  fill.camera = cam;
  fill.point = {330, 300};
  fill.color = kBlue;
  const Delta d = apply_ok(*doc, fill);
  EXPECT_GT(d.faces.size(), 5u);
  const Image img = doc->render(cam);
  // Far from the stroke nothing changes; the filled faces are inside the red band.
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (img.at(x, y).a && distance_to_polyline({x + 0.5f, y + 0.5f}, pts) > 17) {
        ASSERT_TRUE(same_rgb(img.at(x, y), kWhite, 0)) << x << "," << y;
      }
  EXPECT_GT(count_rgb(img, kBlue, 0), 300u);
}

// Texel-exact fill (PROTOCOL.md §4.2): beside a stroke the fill reaches the stroke's painted
// edge; on the stroke it recolours the stroke's texels and nothing beside them. The ring is the
// 10 px band just outside the stroke's anti-aliased edge, where the model faces the camera.
namespace {
struct RingCounts {
  size_t ring = 0, ring_hit = 0, core = 0, core_hit = 0;
};
RingCounts ring_counts(const Image& img, const std::vector<glm::vec2>& pts, float R, Rgba8 colour) {
  RingCounts c;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) {
      const Rgba8 p = img.at(x, y);
      if (p.a != 255) continue;
      const double dist = distance_to_polyline({x + 0.5f, y + 0.5f}, pts);
      if (dist >= R + 2 && dist <= R + 12) ++c.ring, c.ring_hit += same_rgb(p, colour, 8);
      if (dist <= R - 2) ++c.core, c.core_hit += same_rgb(p, colour, 8);
    }
  return c;
}
}  // namespace

TEST(Fill, BesideAStrokeReachesItsEdgeAndOnItRecoloursItOnly) {
  for (const bool on_stroke : {false, true}) {
    auto doc = open_document("bunny-npm-lowres.obj");
    const Camera cam = view(*doc, "front", W, H);
    const auto pts = line_points({270, 300}, {390, 290}, 40);
    const float R = 10;
    apply_ok(*doc, stroke(cam, pts, R, kRed));
    FillOp fill;
    fill.camera = cam;
    fill.point = on_stroke ? glm::vec2(330, 295) : glm::vec2(330, 265);  // on it, or 30 px beside it
    ASSERT_NE(doc->pick_face(cam, fill.point), kNoFace);
    fill.color = kBlue;
    apply_ok(*doc, fill);
    const Image img = doc->render(cam);
    save(img, on_stroke ? "fill_on_stroke.png" : "fill_beside_stroke.png");
    const RingCounts c = ring_counts(img, pts, R, kBlue);
    ASSERT_GT(c.ring, 1500u);
    ASSERT_GT(c.core, 1000u);
    const double ring = double(c.ring_hit) / double(c.ring), core = double(c.core_hit) / double(c.core);
    std::printf("fill %s the stroke: ring beside it %.1f %% filled, stroke core %.1f %% filled\n",
                on_stroke ? "on" : "beside", 100 * ring, 100 * core);
    if (!on_stroke) {
      EXPECT_GE(ring, 0.98);  // reaches the painted edge, all around
      EXPECT_LE(core, 0.02);  // and leaves the stroke
    } else {
      EXPECT_LE(ring, 0.02);  // the ring beside it untouched
      EXPECT_GE(core, 0.98);
    }
  }
}

// A stroke's anti-aliased edge is a mix of its colour and what it was painted over. A fill of
// that old colour around the stroke takes its share of the edge too: no light line of the old
// colour is left along the stroke (it was: a stair-stepped white rim, one texel wide, between
// the red stroke and the blue fill). Along the stroke's edge band every pixel is a mix of red and
// blue: its green channel (0 in both, 255 in the white) stays low.
TEST(Fill, LeavesNoRimOfTheOldColourAlongAStroke) {
  for (const float zoom : {1.0f, 3.0f}) {
    auto doc = open_document("bunny-npm-lowres.obj");
    const Camera cam = view(*doc, "front", W, H, zoom);
    const auto pts = line_points({250, 300}, {400, 280}, 40);
    const float R = 9;
    apply_ok(*doc, stroke(cam, pts, R, kRed));
    FillOp fill;
    fill.camera = cam;
    fill.point = {325, 250};  // beside the stroke, on the white
    ASSERT_NE(doc->pick_face(cam, fill.point), kNoFace);
    fill.color = kBlue;
    apply_ok(*doc, fill);
    const Image img = doc->render(cam);
    save(img, zoom > 1 ? "fill_rim_zoomed.png" : "fill_rim.png");
    size_t band = 0, light = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const Rgba8 p = img.at(x, y);
        if (p.a == 0) continue;
        const double d = distance_to_polyline({x + 0.5f, y + 0.5f}, pts);
        if (d < R - 2.0 || d > R + 2.0) continue;
        if (p.b < 100 && p.r < 100) continue;  // not the stroke's surface (another part, unfilled)
        ++band;
        light += p.g > 60;
      }
    std::printf("zoom %.0f: %zu of %zu pixels along the stroke's edge keep the old colour\n", zoom, light, band);
    EXPECT_GT(band, 800u);
    EXPECT_LE(light, band / 100) << "a rim of the old colour along the stroke";
  }
}

// A soft brush (hardness 3 %) fades from its colour to what it was painted over across most of
// its radius. A fill of that old colour beside it takes the old colour's share of the whole
// falloff: the fade then goes from red to blue with no halo of the old white between (it was a
// band several texels wide, with a jagged outline where the tolerance cut the fade). In every
// pixel of the fade green (0 in red and blue, 255 in the white) stays low, and the stroke's core
// is still red. A tolerance on the fill (as painting programs offer) widens what counts as the
// clicked colour and leaves the result as free of halos.
TEST(Fill, BesideASoftStrokeTakesItsWholeFalloff) {
  for (const int tolerance : {-1, 40}) {
    auto doc = open_document("bunny-npm-lowres.obj");
    const Camera cam = view(*doc, "front", W, H);
    const auto pts = line_points({250, 300}, {400, 280}, 40);
    const float R = 16;
    StrokeOp soft = stroke(cam, pts, R, kRed);
    soft.hardness = 0.03f;
    apply_ok(*doc, soft);
    const Image before = doc->render(cam);
    FillOp fill;
    fill.camera = cam;
    fill.point = {325, 240};  // beside the stroke, on the white
    fill.tolerance = tolerance;
    ASSERT_NE(doc->pick_face(cam, fill.point), kNoFace);
    fill.color = kBlue;
    apply_ok(*doc, fill);
    const Image img = doc->render(cam);
    save(img, tolerance < 0 ? "fill_soft.png" : "fill_soft_tolerance.png");
    size_t fade = 0, light = 0, core = 0, core_red = 0;
    int worst = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const Rgba8 p = img.at(x, y), b = before.at(x, y);
        if (p.a == 0) continue;
        const double d = distance_to_polyline({x + 0.5f, y + 0.5f}, pts);
        if (d <= 2.0) ++core, core_red += same_rgb(p, kRed, 12);
        // The fade: where the stroke changed the white, and on the same surface as the stroke.
        if (d > R + 1.0 || b.g > 250 || b.g < 5 || b.r < 200) continue;
        ++fade;
        worst = std::max(worst, int(p.g));
        light += p.g > 40;
      }
    std::printf("tolerance %d: %zu of %zu pixels of the soft edge keep the old colour (worst green %d); "
                "core %zu of %zu red\n",
                tolerance, light, fade, worst, core_red, core);
    EXPECT_GT(fade, 2000u);
    EXPECT_LE(light, fade / 200) << "a halo of the old colour along the soft stroke";
    EXPECT_GE(core_red, core * 95 / 100);
  }
}

// The fill follows the clicked colour's texels from patch to patch: two red strokes that cross,
// painted from different views (so in different patches), fill as one.
TEST(Fill, CrossesFromPatchToPatchAlongTheColour) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const Bounds b = mesh_bounds(doc->mesh());
  const float dist = glm::length(glm::vec3(glm::inverse(cam.view)[3]) - b.centre());
  const glm::vec3 eye = b.centre() + dist * glm::normalize(glm::vec3(0.25f, 0.1f, 1.0f));
  const Camera other = look_at_camera(eye, b.centre(), {0, 1, 0}, 35.0f, W, H, dist * 0.1f, dist * 3.0f);
  const auto a = line_points({260, 300}, {400, 300}, 40);
  apply_ok(*doc, stroke(cam, a, 8, kRed));
  const Delta second = apply_ok(*doc, stroke(other, line_points({330, 220}, {330, 360}, 40), 8, kRed));
  ASSERT_FALSE(second.new_patches.empty());
  FillOp fill;
  fill.camera = cam;
  fill.point = {270, 300};  // on the first stroke, far from the crossing
  fill.color = kBlue;
  apply_ok(*doc, fill);
  const Image img = doc->render(cam);
  save(img, "fill_across_patches.png");
  EXPECT_EQ(count_rgb(img, kRed, 8), 0u) << "red left over: the fill stopped at a patch's edge";
  EXPECT_GT(count_rgb(img, kBlue, 8), 2000u);
}

// A fill that covers faces in part copies their texels into a new patch: the copies keep what
// the source's clamp-to-edge gave at its border (no bleeding from the box packed beside it), and
// the recoloured texels leave no seam of the old colour along the diagonal the two faces share.
TEST(Fill, PartialCopiesKeepTheirEdgesAndLeaveNoSeam) {
  Mesh m;
  m.positions = {{-1, -1, 0}, {1, -1, 0}, {1, 1, 0}, {-1, 1, 0}};
  m.faces = {{0, 1, 2}, {0, 2, 3}};
  m.face_group = {0, 0};
  m.group_names = {"g"};
  m.corner_uvs = {{0, 1}, {1, 1}, {1, 0}, {0, 1}, {1, 0}, {0, 0}};
  const int N = 64;
  Image tex(N, N, kWhite);
  for (int y = 0; y < N; ++y)
    for (int x = N / 2; x < N; ++x) tex.at(x, y) = Rgba8{0, 0, 0, 255};
  for (int x = 0; x < N; ++x) tex.at(x, 0) = Rgba8{0, 255, 0, 255}, tex.at(x, N - 1) = Rgba8{0, 0, 255, 255};
  for (int y = 0; y < N; ++y) tex.at(0, y) = Rgba8{255, 255, 0, 255}, tex.at(N - 1, y) = Rgba8{0, 255, 255, 255};
  m.texture = tex;
  auto doc = open_document(std::move(m));
  const Camera cam = view(*doc, "front", W, H);
  const Image before = doc->render(cam);
  FillOp f;
  f.camera = cam;
  f.point = {250, 240};  // the white half
  f.color = kRed;
  apply_ok(*doc, f);
  const Image after = doc->render(cam);
  save(after, "fill_partial_quad.png");
  size_t kept_changed = 0, white_left = 0, white = 0;
  for (size_t i = 0; i < before.pixels.size(); ++i) {
    const Rgba8 a = before.pixels[i], b = after.pixels[i];
    if (a.a == 0) continue;
    const bool was_white = a.r > 200 && a.g > 200 && a.b > 200;
    if (!was_white) {
      // Pure texels of the other colours (not blends with the filled white) stay as they were.
      if (max_channel_diff(a, kWhite) >= 250) kept_changed += max_channel_diff(a, b) > 40;
      continue;
    }
    ++white;
    white_left += b.g > 200 && b.b > 200;
  }
  EXPECT_GT(white, 20000u);
  EXPECT_EQ(kept_changed, 0u) << "texels of other colours changed (bleeding at a copied box's edge)";
  EXPECT_EQ(white_left, 0u) << "white left inside the filled region (a seam)";
}

// A model's imported texture reaches the renderer while the model loads, not with the first
// stroke that samples it (that stroke paid the upload: 15-18 ms on spot's 1024² texture, where
// strokes take 1-5 ms).
TEST(Texture, GoesToTheRendererWhenTheModelLoads) {
  struct Counting final : Renderer {
    Renderer& real;
    std::vector<PatchPtr> prepared;
    explicit Counting(Renderer& r) : real(r) {}
    Image render(const RenderRequest& r) override { return real.render(r); }
    std::vector<Image> render_all(const std::vector<RenderRequest>& r) override { return real.render_all(r); }
    void forget_patch(uint64_t key) override { real.forget_patch(key); }
    void prepare(const std::vector<PatchPtr>& p) override {
      prepared.insert(prepared.end(), p.begin(), p.end());
      real.prepare(p);
    }
  } counting(renderer());
  LoadOptions lo;
  lo.texture_path = mesh_path("spot/spot_texture.png");
  Document textured(load("spot/spot_triangulated.obj", lo), {}, counting);
  // Every patch a face shows (the texture, and the copy of the faces that cross its edge, whose
  // UVs repeat), each once.
  std::set<PatchId> shown, prepared;
  for (const FaceEntry& e : textured.entries())
    if (textured.patch(e.patch)->image.width > 1) shown.insert(e.patch);
  for (const PatchPtr& p : counting.prepared) EXPECT_TRUE(prepared.insert(p->id).second) << "prepared twice";
  EXPECT_EQ(prepared, shown);
  EXPECT_TRUE(std::any_of(counting.prepared.begin(), counting.prepared.end(),
                          // The 1024² texture with its REPEAT border (2 texels a side, import_unwrap.cpp).
                          [](const PatchPtr& p) { return p->image.width == 1028 && p->image.height == 1028; }));
  counting.prepared.clear();
  Document plain(load("spot/spot_triangulated.obj"), {}, counting);  // one colour: nothing to send
  EXPECT_TRUE(counting.prepared.empty());
}

TEST(Dunk, ReplacesEverythingAndUndoBringsTheTextureBack) {
  LoadOptions lo;
  lo.texture_path = mesh_path("spot/spot_texture.png");
  auto doc = open_document(load("spot/spot_triangulated.obj", lo));
  const Camera cam = view(*doc, "left", W, H);
  const Image textured = doc->render(cam);
  save(textured, "spot_textured.png");
  EXPECT_LT(count_rgb(textured, kWhite, 10), count_rgb(textured, {0, 0, 0, 255}, 255) / 2)
      << "spot should show its texture";
  DunkOp dunk;
  dunk.color = kGreen;
  apply_ok(*doc, dunk);
  const Image green = doc->render(cam);
  size_t covered = 0;
  for (const Rgba8& p : green.pixels)
    if (p.a) {
      ++covered;
      ASSERT_TRUE(same_rgb(p, kGreen, 0));
    }
  EXPECT_GT(covered, 10000u);
  EXPECT_EQ(doc->base_color(), kGreen);
  apply_ok(*doc, UndoOp{});
  EXPECT_EQ(doc->render(cam), textured);
}

TEST(Zoom, ThinStrokeAtSixTimesZoomHasNoBlur) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H, 6.0f);
  const auto pts = line_points({100, 300}, {540, 300}, 50);
  const float R = 2.0f;
  apply_ok(*doc, stroke(cam, pts, R, kRed));
  const Image img = doc->render(cam);
  save(img, "zoom6_thin.png");
  size_t core = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (!img.at(x, y).a) continue;
      const double dist = distance_to_polyline({x + 0.5f, y + 0.5f}, pts);
      // The edge ramp is one pixel wide: full colour within R - 0.5, none past R + 1.
      if (dist <= R - 0.5) {
        ++core;
        ASSERT_TRUE(same_rgb(img.at(x, y), kRed, 2)) << x << "," << y;
      }
      if (dist >= R + 1.0) {
        ASSERT_TRUE(same_rgb(img.at(x, y), kWhite, 2)) << x << "," << y;
      }
    }
  EXPECT_GT(core, 800u);
}

TEST(Zoom, DetailSurvivesALaterZoomedOutStroke) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera close_cam = view(*doc, "front", W, H, 6.0f);
  const Camera far_cam = view(*doc, "front", W, H, 1.0f);
  // Fine detail painted close up: thin lines 12 px apart.
  for (int i = 0; i < 4; ++i)
    apply_ok(*doc, stroke(close_cam, line_points({150, 180.f + 12 * i}, {490, 180.f + 12 * i}, 30), 1.5f, kRed));
  const Image detail = doc->render(close_cam);
  // A zoomed-out stroke just below: its capsule stays below y = 244 (the close view's y = 264
  // and beyond), but it is within reach of the faces that carry the detail.
  const Delta d = apply_ok(*doc, stroke(far_cam, line_points({270, 254}, {370, 254}, 50), 10, kBlue));
  const Image after = doc->render(close_cam);
  save(detail, "detail_before.png");
  save(after, "detail_after.png");
  // The detail's faces were re-projected by the zoomed-out stroke...
  size_t detail_faces_touched = 0;
  for (const FaceChange& c : d.faces) detail_faces_touched += c.before.patch != 1;
  EXPECT_GT(detail_faces_touched, 0u);
  // ...and still look the same close up (PSNR over the detail band, above the new stroke).
  Image a(W, 200), b(W, 200);
  for (int y = 0; y < 200; ++y)
    for (int x = 0; x < W; ++x) a.at(x, y) = detail.at(x, y + 60), b.at(x, y) = after.at(x, y + 60);
  const double psnr = psnr_covered(a, b);
  std::printf("detail PSNR after zoomed-out stroke: %.1f dB\n", psnr);
  EXPECT_GE(psnr, 35.0);
}

TEST(Reprojection, TwentyReprojectionsFromVariedViewsStayAbove35dB) {
  LoadOptions lo;
  lo.texture_path = mesh_path("spot/spot_texture.png");
  auto doc = open_document(load("spot/spot_triangulated.obj", lo));
  const Camera cam = view(*doc, "left", W, H);
  const Image first = doc->render(cam);
  const Bounds b = mesh_bounds(doc->mesh());
  const float dist = glm::length(glm::vec3(cam.view[3]));
  for (int i = 0; i < 20; ++i) {
    // Views swinging around the model; each stroke (opacity 0) re-projects the same region.
    const float a = glm::radians(-90.0f + float((i * 7) % 41) - 20.0f);
    const float e = glm::radians(float((i * 5) % 21) - 10.0f);
    const glm::vec3 eye = b.centre() + dist * glm::vec3(std::cos(e) * std::sin(a), std::sin(e), std::cos(e) * std::cos(a));
    const Camera c = look_at_camera(eye, b.centre(), {0, 1, 0}, 35.0f, W, H, dist * 0.1f, dist * 3.0f);
    apply_ok(*doc, stroke(c, line_points({220, 240}, {420, 250}, 50), 40, kRed, false, 0.0f));
  }
  const Image last = doc->render(cam);
  save(first, "reproject_first.png");
  save(last, "reproject_last.png");
  const double psnr = psnr_covered(first, last);
  std::printf("PSNR after 20 re-projections: %.1f dB\n", psnr);
  EXPECT_GE(psnr, 35.0);
}

TEST(EyeDropper, ReturnsThePaintedColour) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, stroke(cam, line_points({260, 300}, {400, 300}, 50), 10, {12, 200, 99, 255}));
  auto c = doc->pick_color(cam, {330, 300});
  ASSERT_TRUE(c.has_value());
  EXPECT_TRUE(same_rgb(*c, {12, 200, 99, 255}, 0));
  auto w = doc->pick_color(cam, {330, 380});
  ASSERT_TRUE(w.has_value());
  EXPECT_TRUE(same_rgb(*w, kWhite, 0));
  EXPECT_FALSE(doc->pick_color(cam, {5, 5}).has_value()) << "off the model there is no colour";
}

TEST(BadInput, EachGetsItsErrorAndChangesNothing) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, stroke(cam, line_points({260, 300}, {400, 300}, 10), 10, kRed));
  const uint64_t h = doc->state_hash();
  const uint64_t seq = doc->seq();
  auto expect_error = [&](const Operation& op, const std::string& code) {
    auto r = doc->apply(op);
    ASSERT_TRUE(std::holds_alternative<OpError>(r)) << "accepted: " << code;
    EXPECT_EQ(std::get<OpError>(r).code, code) << std::get<OpError>(r).reason;
    EXPECT_FALSE(std::get<OpError>(r).reason.empty());
    EXPECT_EQ(doc->state_hash(), h);
    EXPECT_EQ(doc->seq(), seq);
  };
  const auto pts = line_points({260, 300}, {400, 300}, 10);
  expect_error(stroke(cam, pts, 0.0f, kRed), "bad_value");
  expect_error(stroke(cam, pts, -3.0f, kRed), "bad_value");
  expect_error(stroke(cam, pts, 5000.0f, kRed), "bad_value");
  expect_error(stroke(cam, std::vector<glm::vec2>(kMaxStrokePoints + 1, {300, 300}), 5, kRed), "bad_value");
  expect_error(stroke(cam, {{NAN, 3}}, 5, kRed), "bad_value");
  expect_error(stroke(cam, {}, 5, kRed), "bad_value");
  Camera singular = cam;
  singular.proj = glm::mat4(0.0f);
  expect_error(stroke(singular, pts, 5, kRed), "bad_camera");
  Camera nan_cam = cam;
  nan_cam.view[3][0] = NAN;
  expect_error(stroke(nan_cam, pts, 5, kRed), "bad_camera");
  expect_error(stroke(cam, line_points({1, 1}, {30, 2}, 5), 5, kRed), "off_model");
  BoundaryOp bad;
  bad.edges = {{0, 1u << 30}};
  expect_error(bad, "bad_value");
  FillOp miss;
  miss.camera = cam;
  miss.point = {2, 2};
  expect_error(miss, "off_model");
  // The document is still usable.
  apply_ok(*doc, UndoOp{});
}

TEST(Mesh, DegenerateAndBrokenMeshesDoNotCrash) {
  Mesh m;
  m.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 1, 0}};
  m.faces = {{0, 1, 2}, {1, 1, 2}, {0, 0, 0}, {1, 3, 2}};
  auto doc = open_document(m);
  Camera cam = look_at_camera({0.5f, 0.5f, 3}, {0.5f, 0.5f, 0}, {0, 1, 0}, 35, 200, 200, 0.1f, 10);
  apply_ok(*doc, stroke(cam, line_points({20, 100}, {180, 100}, 20), 20, kRed));
  Mesh bad = m;
  bad.faces.push_back({0, 1, 99});
  EXPECT_THROW(open_document(bad), std::invalid_argument);
  Mesh nan_mesh = m;
  nan_mesh.positions[0].x = NAN;
  EXPECT_THROW(open_document(nan_mesh), std::invalid_argument);
  EXPECT_THROW(open_document(Mesh{}), std::invalid_argument);
}

// Three parallel sheets seen face-on: a laser stroke reaches all of them in one operation, and
// overlapping faces must not copy each other's texture (DESIGN.md "Overlap").
TEST(Stroke, OverlappingLayersKeepTheirOwnTexture) {
  Mesh m;
  const int n = 10;
  const Rgba8 colours[3] = {kRed, kGreen, kBlue};
  for (int layer = 0; layer < 3; ++layer) {
    const uint32_t base = uint32_t(m.positions.size());
    for (int j = 0; j <= n; ++j)
      for (int i = 0; i <= n; ++i)
        m.positions.push_back({-1.0f + 2.0f * i / n, -1.0f + 2.0f * j / n, -0.3f * float(layer)});
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        const uint32_t a = base + uint32_t(j * (n + 1) + i), b = a + 1, c = a + uint32_t(n + 1), d = c + 1;
        m.faces.push_back({a, b, d});
        m.faces.push_back({a, d, c});
        for (int k = 0; k < 6; ++k) m.corner_uvs.push_back({(float(layer) + 0.5f) / 3.0f, 0.5f});
      }
  }
  m.texture = Image(3, 1);
  for (int k = 0; k < 3; ++k) m.texture->at(k, 0) = colours[k];
  auto doc = open_document(m);
  const Camera cam = look_at_camera({0.1f, 0.05f, 4}, {0, 0, -0.3f}, {0, 1, 0}, 35, 400, 400, 0.5f, 10);
  const auto pts = line_points({200, 60}, {200, 340}, 50);
  const float R = 8;
  const Delta d = apply_ok(*doc, stroke(cam, pts, R, {255, 255, 0, 255}, /*laser=*/true));
  int reached[3] = {0, 0, 0};
  for (const FaceChange& c : d.faces) reached[c.face / uint32_t(2 * n * n)]++;
  EXPECT_GT(reached[0], 0);
  EXPECT_GT(reached[1], 0);
  EXPECT_GT(reached[2], 0);
  EXPECT_GE(d.new_patches.size(), 3u) << "each overlapping layer needs its own patch";
  const glm::mat4 vp = cam.proj * cam.view;
  size_t checked = 0;
  for (const FaceChange& c : d.faces) {
    const glm::uvec3& f = doc->mesh().faces[c.face];
    const glm::vec3 centroid = (m.positions[f[0]] + m.positions[f[1]] + m.positions[f[2]]) / 3.0f;
    const glm::vec2 s = clip_to_screen(vp * glm::vec4(centroid, 1.0f), cam.width, cam.height);
    if (distance_to_polyline(s, pts) < R + 2) continue;
    const FaceEntry& e = doc->entries()[c.face];
    const Patch& p = *doc->patch(e.patch);
    const glm::vec2 uv = e.uv_at(glm::vec3(1.0f / 3.0f));
    const Rgba8 got = p.image.at(std::clamp(int(uv.x * p.image.width), 0, p.image.width - 1),
                                 std::clamp(int(uv.y * p.image.height), 0, p.image.height - 1));
    ASSERT_TRUE(same_rgb(got, colours[c.face / uint32_t(2 * n * n)], 0)) << "face " << c.face << " copied another layer";
    ++checked;
  }
  EXPECT_GT(checked, 20u);
}

// An imported texture is read as the file's sampler says (glTF's default is REPEAT): a quad whose
// UVs run over [-1, 2] shows the texture three times across, as any glTF viewer would, and a
// stroke on it leaves the tiles around it as they were.
namespace {
}  // namespace

TEST(ImportedTexture, RepeatingSamplersTileAsTheFileSays) {
  for (Mesh::Wrap wrap : {Mesh::Wrap::repeat, Mesh::Wrap::mirrored_repeat})
    for (int sub : {1, 3}) {  // one quad crossing every tile seam, and faces inside one tile each
      SCOPED_TRACE(std::string(wrap == Mesh::Wrap::repeat ? "repeat" : "mirrored") + ", " + std::to_string(sub) + "x" + std::to_string(sub));
      Mesh m = tiled_quad(wrap, sub);
      const Image tex = *m.texture;
      auto doc = open_document(std::move(m));
      const int W = 640, H = 480;
      const Camera cam = look_at_camera({0, 0, 3}, {0, 0, 0}, {0, 1, 0}, 45.0f, W, H, 0.1f, 100.0f);
      const Image live = doc->render(cam);
      // The quad is parallel to the image plane: screen to UV is affine. Corners on screen:
      const glm::mat4 vp = cam.proj * cam.view;
      auto screen = [&](glm::vec3 p) {
        const glm::vec4 c = vp * glm::vec4(p, 1.0f);
        return glm::vec2((c.x / c.w * 0.5f + 0.5f) * float(W), (0.5f - c.y / c.w * 0.5f) * float(H));
      };
      const glm::vec2 tl = screen({-1, 1, 0}), br = screen({1, -1, 0});
      Image ref(W, H);
      double se = 0;
      size_t n = 0;
      for (int y = int(tl.y) + 2; y < int(br.y) - 2; ++y)
        for (int x = int(tl.x) + 2; x < int(br.x) - 2; ++x) {
          const glm::vec2 t((float(x) + 0.5f - tl.x) / (br.x - tl.x), (float(y) + 0.5f - tl.y) / (br.y - tl.y));
          const Rgba8 want = sample_wrapped(tex, glm::vec2(-1.0f) + 3.0f * t, wrap, wrap), got = live.at(x, y);
          ref.at(x, y) = want;
          for (int k = 0; k < 3; ++k) {
            const double dd = double((&got.r)[k]) - double((&want.r)[k]);
            se += dd * dd;
          }
          ++n;
        }
      ASSERT_GT(n, 50000u);
      const double psnr = 10.0 * std::log10(255.0 * 255.0 / std::max(1e-9, se / double(3 * n)));
      std::printf("%s %dx%d: live vs the file's sampler %.1f dB over %zu px\n", wrap == Mesh::Wrap::repeat ? "repeat" : "mirrored", sub, sub, psnr, n);
      if (sub == 1) save(live, wrap == Mesh::Wrap::repeat ? "tiled_quad_repeat.png" : "tiled_quad_mirrored.png");
      EXPECT_GE(psnr, 30.0);

      // A dot in the middle tile changes pixels near it only; the other tiles stay as they were.
      const glm::vec2 c = (tl + br) * 0.5f;
      apply_ok(*doc, stroke(cam, {c}, 6, Rgba8{255, 0, 0, 255}));
      const Image after = doc->render(cam);
      if (sub == 1) save(after, wrap == Mesh::Wrap::repeat ? "tiled_quad_repeat_dot.png" : "tiled_quad_mirrored_dot.png");
      size_t changed_far = 0, far = 0;
      for (int y = int(tl.y) + 2; y < int(br.y) - 2; ++y)
        for (int x = int(tl.x) + 2; x < int(br.x) - 2; ++x) {
          if (glm::length(glm::vec2(x + 0.5f, y + 0.5f) - c) < 10.0f) continue;
          ++far;
          changed_far += max_channel_diff(after.at(x, y), live.at(x, y)) > 24;
        }
      EXPECT_EQ(changed_far, 0u) << "of " << far;
      EXPECT_TRUE(same_rgb(after.at(int(c.x), int(c.y)), Rgba8{255, 0, 0, 255}, 8));

      // The eraser over the dot brings the tiled texture back, as the file's sampler shows it.
      StrokeOp erase = stroke(cam, {c}, 14, Rgba8{0, 0, 255, 255});
      erase.erase = true;
      apply_ok(*doc, erase);
      const Image erased = doc->render(cam);
      double ese = 0;
      size_t en = 0;
      for (int y = int(c.y) - 10; y <= int(c.y) + 10; ++y)
        for (int x = int(c.x) - 10; x <= int(c.x) + 10; ++x) {
          for (int k = 0; k < 3; ++k) {
            const double dd = double((&erased.at(x, y).r)[k]) - double((&live.at(x, y).r)[k]);
            ese += dd * dd;
          }
          en += 3;
        }
      const double edb = ese == 0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 * double(en) / ese);
      std::printf("  erased: %.1f dB against the imported look around the dot\n", edb);
      EXPECT_GE(edb, 35.0);
    }
}

TEST(ImportedTexture, GltfSamplerWrapIsRead) {
  const Mesh box = load("gltf/BoxTextured-draco.glb");
  EXPECT_EQ(box.wrap_u, Mesh::Wrap::repeat);
  EXPECT_EQ(box.wrap_v, Mesh::Wrap::repeat);
  auto doc = open_document("gltf/BoxTextured-draco.glb");
  // Every face now reads its texels inside [0, 1] (the box's UVs run to 6).
  for (const FaceEntry& e : doc->entries())
    for (const glm::vec2& uv : e.uv) {
      EXPECT_GE(uv.x, -1e-4f);
      EXPECT_LE(uv.x, 1.0f + 1e-4f);
      EXPECT_GE(uv.y, -1e-4f);
      EXPECT_LE(uv.y, 1.0f + 1e-4f);
    }
}

// Refinement: big faces are halved where a stroke needs it (the paper's "subdividing big faces").
namespace {
size_t texels_of(const Delta& d) {
  size_t t = 0;
  for (const PatchPtr& p : d.new_patches) t += size_t(p->image.width) * size_t(p->image.height);
  return t;
}
// Of the pixels within r - 1 of the dot's centre, the share painted; and pixels painted farther
// than r + 2 from it.
std::pair<double, size_t> dot_coverage(const Image& im, glm::vec2 c, float r, Rgba8 colour) {
  size_t in = 0, painted_in = 0, out = 0;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      const float dd = glm::length(glm::vec2(x + 0.5f, y + 0.5f) - c);
      const bool p = same_rgb(im.at(x, y), colour, 24);
      if (dd <= r - 1.0f) ++in, painted_in += p;
      else if (dd > r + 2.0f) out += p;
    }
  return {in ? double(painted_in) / double(in) : 0.0, out};
}
}  // namespace

TEST(Refinement, DotOnAHugeFaceCostsWhatItPaints) {
  // Camera 2 units from a face, 4 degree field of view: the face spans ~14 viewports.
  auto doc = open_document(cube_mesh());
  apply_ok(*doc, DunkOp{Rgba8{230, 230, 230, 255}});
  const int W = 800, H = 600;
  const Camera cam = look_at_camera({0.1f, 0.05f, 3.0f}, {0.1f, 0.05f, 0.0f}, {0, 1, 0}, 4.0f, W, H, 0.1f, 100.0f);
  const glm::vec2 c(400, 300);
  const Delta d = apply_ok(*doc, stroke(cam, {c}, 5, kRed));
  const size_t texels = texels_of(d);
  const auto [cover, outside] = dot_coverage(doc->render(cam), c, 5, kRed);
  std::printf("5 px dot on a face 14x the viewport: %zu refinements, %zu faces now, %zu new texels, %.1f %% of the dot painted, %zu px outside, %.1f ms\n",
              d.refinements.size(), doc->mesh().faces.size(), texels, 100 * cover, outside, d.times.total);
  EXPECT_GT(d.refinements.size(), 0u);
  EXPECT_LE(texels, size_t(512) * 512);
  // A second dot beside it, on faces the first one refined already.
  const Delta d2 = apply_ok(*doc, stroke(cam, {c + glm::vec2(60, 20)}, 5, kRed));
  std::printf("  a second dot: %zu refinements, %zu new texels, %.1f ms (search %.1f)\n", d2.refinements.size(), texels_of(d2),
              d2.times.total, d2.times.face_search);
  EXPECT_LE(texels_of(d2), size_t(512) * 512);
  EXPECT_GE(cover, 0.99);
  EXPECT_EQ(outside, 0u);
  // The rest of the face looks as it did.
  const Camera wide = look_at_camera({0.5f, 0.7f, 5.0f}, {0, 0, 0}, {0, 1, 0}, 40.0f, W, H, 0.1f, 100.0f);
  const Image far_view = doc->render(wide);
  size_t grey = 0, other = 0;
  for (const Rgba8& p : far_view.pixels)
    if (p.a) (same_rgb(p, Rgba8{230, 230, 230, 255}, 3) ? grey : other) += 1;
  EXPECT_LT(other, 40u) << "of " << grey + other;
}

// The eraser on a huge face of a finely textured model: it needs the texture's own density, and
// refinement keeps its patch to what the brush covers.
TEST(Refinement, AnEraserDotOnAHugeTexturedFaceCostsWhatItErases) {
  Mesh m = tiled_quad(Mesh::Wrap::clamp_to_edge, 1);  // two faces
  Image tex(1024, 1024);
  for (int y = 0; y < tex.height; ++y)
    for (int x = 0; x < tex.width; ++x)
      tex.at(x, y) = Rgba8{uint8_t(x * 7), uint8_t(y * 5), uint8_t((x ^ y) & 255), 255};
  m.texture = tex;
  for (glm::vec2& uv : m.corner_uvs) uv = (uv + 1.0f) / 3.0f;  // the texture once over the quad
  auto doc = open_document(std::move(m));
  const int W = 800, H = 600;
  const Camera cam = look_at_camera({0.1f, 0.05f, 3.0f}, {0.1f, 0.05f, 0.0f}, {0, 1, 0}, 4.0f, W, H, 0.1f, 100.0f);
  const Image before = doc->render(cam);
  const glm::vec2 c(400, 300);
  apply_ok(*doc, stroke(cam, {c}, 6, kRed));
  StrokeOp erase = stroke(cam, {c}, 12, kBlue);
  erase.erase = true;
  const Delta d = apply_ok(*doc, erase);
  const Image after = doc->render(cam);
  double se = 0;
  size_t n = 0;
  for (int y = 290; y <= 310; ++y)
    for (int x = 390; x <= 410; ++x) {
      for (int k = 0; k < 3; ++k) {
        const double dd = double((&before.at(x, y).r)[k]) - double((&after.at(x, y).r)[k]);
        se += dd * dd;
      }
      n += 3;
    }
  const double db = se == 0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 * double(n) / se);
  std::printf("eraser dot on a huge textured face: %zu refinements, %zu new texels, %.1f dB, %.1f ms\n", d.refinements.size(),
              texels_of(d), db, d.times.total);
  EXPECT_LE(texels_of(d), size_t(512) * 512);
  EXPECT_GE(db, 35.0);
}

TEST(Refinement, ReplayUndoAndRedoAcrossRefinedFaces) {
  auto doc = open_document(cube_mesh());
  auto copy = open_document(cube_mesh());
  const int W = 800, H = 600;
  const Camera close = look_at_camera({0.1f, 0.05f, 3.0f}, {0.1f, 0.05f, 0.0f}, {0, 1, 0}, 4.0f, W, H, 0.1f, 100.0f);
  const Camera wide = look_at_camera({0.5f, 0.7f, 5.0f}, {0, 0, 0}, {0, 1, 0}, 40.0f, W, H, 0.1f, 100.0f);
  std::vector<Delta> log;
  auto run = [&](const Operation& op) { log.push_back(apply_ok(*doc, op)); };
  run(DunkOp{Rgba8{230, 230, 230, 255}});
  const Image plain = doc->render(wide);
  run(stroke(wide, line_points({300, 250}, {500, 330}, 20), 12, kBlue));  // before any refinement
  const Image blue = doc->render(wide);
  run(stroke(close, {glm::vec2(400, 300)}, 5, kRed));                    // refines the blue faces
  ASSERT_GT(log.back().refinements.size(), 0u);
  run(stroke(close, line_points({300, 200}, {500, 400}, 20), 3, kGreen));
  for (const Delta& dl : log) ASSERT_FALSE(copy->replay(dl).has_value());
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
  EXPECT_EQ(copy->mesh().faces.size(), doc->mesh().faces.size());
  // Undo the two close strokes, then the blue one that was painted on the faces before they
  // were halved: the halves go back too.
  run(UndoOp{});
  run(UndoOp{});
  EXPECT_GT(psnr_covered(doc->render(wide), blue), 45.0);
  run(UndoOp{});
  EXPECT_GT(psnr_covered(doc->render(wide), plain), 45.0) << "the blue stroke survived its undo on refined faces";
  run(RedoOp{});
  EXPECT_GT(psnr_covered(doc->render(wide), blue), 45.0);
  for (size_t i = 4; i < log.size(); ++i) ASSERT_FALSE(copy->replay(log[i]).has_value());
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
}

TEST(Refinement, CloseObliqueDotReachingBehindTheEyePaints) {
  // Face z = 1 of the cube; the eye just in front of it at a 20 degree grazing angle: two of
  // the face's corners are behind the eye.
  auto doc = open_document(cube_mesh());
  apply_ok(*doc, DunkOp{Rgba8{230, 230, 230, 255}});
  const int W = 800, H = 600;
  const Camera cam = look_at_camera({0, 0.1f, 1.25f}, {0.7f, 0.1f, 1.0f}, {0, 1, 0}, 60.0f, W, H, 0.01f, 100.0f);
  const glm::vec2 c(400, 300);
  ASSERT_GT(doc->render(cam).at(400, 300).a, 0) << "the face is under the screen centre";
  auto r = doc->apply(stroke(cam, {c}, 6, kRed));
  ASSERT_TRUE(std::holds_alternative<Delta>(r)) << std::get<OpError>(r).reason;
  const Delta& d = std::get<Delta>(r);
  const auto [cover, outside] = dot_coverage(doc->render(cam), c, 6, kRed);
  std::printf("close oblique dot: %zu refinements, %zu new texels, %.1f %% painted, %zu px outside\n", d.refinements.size(),
              texels_of(d), 100 * cover, outside);
  EXPECT_GE(cover, 0.99);
  EXPECT_LE(outside, 8u);
}

// A glTF whose two primitives use different base-colour images keeps both (each face shows its
// own image, in the live document and in the export).
namespace {
// mag_filter: the samplers' magFilter (0: no sampler, glTF's default).
std::string two_image_glb(Rgba8 ca, Rgba8 cb, int mag_filter = 0) {
  std::string bin;
  auto put = [&](const void* p, size_t n) {
    const size_t at = bin.size();
    bin.append(static_cast<const char*>(p), n);
    while (bin.size() % 4) bin.push_back('\0');
    return std::pair<size_t, size_t>{at, n};
  };
  const float pa[12] = {-1, -1, 0, 0, -1, 0, 0, 1, 0, -1, 1, 0}, pb[12] = {0, -1, 0, 1, -1, 0, 1, 1, 0, 0, 1, 0};
  const float uv[8] = {0, 1, 1, 1, 1, 0, 0, 0};
  const uint16_t idx[6] = {0, 1, 2, 0, 2, 3};
  auto png_of = [](Rgba8 c) {
    Image im(4, 4, c);
    im.at(0, 0) = Rgba8{255, 255, 255, 255};  // not flat: a real texture
    return encode_png(im, 3);
  };
  const std::string ia = png_of(ca), ib = png_of(cb);
  std::vector<std::pair<size_t, size_t>> v = {put(pa, 48), put(pb, 48), put(uv, 32), put(uv, 32), put(idx, 12),
                                              put(idx, 12), put(ia.data(), ia.size()), put(ib.data(), ib.size())};
  nlohmann::json views = nlohmann::json::array();
  for (auto [o, n] : v) views.push_back({{"buffer", 0}, {"byteOffset", o}, {"byteLength", n}});
  nlohmann::json acc = nlohmann::json::array();
  for (int i = 0; i < 2; ++i)
    acc.push_back({{"bufferView", i}, {"componentType", 5126}, {"count", 4}, {"type", "VEC3"},
                   {"min", {i ? 0 : -1, -1, 0}}, {"max", {i ? 1 : 0, 1, 0}}});
  for (int i = 0; i < 2; ++i) acc.push_back({{"bufferView", 2 + i}, {"componentType", 5126}, {"count", 4}, {"type", "VEC2"}});
  for (int i = 0; i < 2; ++i) acc.push_back({{"bufferView", 4 + i}, {"componentType", 5123}, {"count", 6}, {"type", "SCALAR"}});
  nlohmann::json j = {
      {"asset", {{"version", "2.0"}}},
      {"buffers", {{{"byteLength", bin.size()}}}},
      {"bufferViews", views},
      {"accessors", acc},
      {"images", {{{"bufferView", 6}, {"mimeType", "image/png"}}, {{"bufferView", 7}, {"mimeType", "image/png"}}}},
      {"textures", mag_filter ? nlohmann::json{{{"source", 0}, {"sampler", 0}}, {{"source", 1}, {"sampler", 0}}}
                              : nlohmann::json{{{"source", 0}}, {{"source", 1}}}},
      {"materials", {{{"pbrMetallicRoughness", {{"baseColorTexture", {{"index", 0}}}}}},
                     {{"pbrMetallicRoughness", {{"baseColorTexture", {{"index", 1}}}}}}}},
      {"meshes", {{{"primitives", {{{"attributes", {{"POSITION", 0}, {"TEXCOORD_0", 2}}}, {"indices", 4}, {"material", 0}},
                                   {{"attributes", {{"POSITION", 1}, {"TEXCOORD_0", 3}}}, {"indices", 5}, {"material", 1}}}}}}},
      {"nodes", {{{"mesh", 0}}}},
      {"scenes", {{{"nodes", {0}}}}},
      {"scene", 0}};
  if (mag_filter) j["samplers"] = {{{"magFilter", mag_filter}}};
  std::string js = j.dump();
  while (js.size() % 4) js.push_back(' ');
  std::string glb = "glTF";
  auto u32 = [&](uint32_t x) { glb.append(reinterpret_cast<const char*>(&x), 4); };
  u32(2);
  u32(uint32_t(12 + 8 + js.size() + 8 + bin.size()));
  u32(uint32_t(js.size()));
  u32(0x4E4F534Au);
  glb += js;
  u32(uint32_t(bin.size()));
  u32(0x004E4942u);
  glb += bin;
  return glb;
}
}  // namespace

TEST(ImportedTexture, PrimitivesWithDifferentImagesKeepThemAll) {
  const Rgba8 ca{200, 40, 40, 255}, cb{40, 60, 210, 255};
  LoadResult r = load_mesh_bytes(two_image_glb(ca, cb), "two.glb", "");
  ASSERT_TRUE(std::holds_alternative<Mesh>(r)) << std::get<MeshError>(r).message();
  Mesh m = std::get<Mesh>(std::move(r));
  ASSERT_TRUE(m.has_texture());
  ASSERT_EQ(m.extra_textures.size(), 1u);
  ASSERT_EQ(m.face_texture.size(), 4u);
  auto doc = open_document(std::move(m));
  const Camera cam = look_at_camera({0, 0, 3}, {0, 0, 0}, {0, 1, 0}, 45.0f, 640, 480, 0.1f, 100.0f);
  const Image live = doc->render(cam);
  // Left quad shows image A, right quad image B (away from their one white texel).
  EXPECT_TRUE(same_rgb(live.at(250, 300), ca, 12)) << int(live.at(250, 300).r) << "," << int(live.at(250, 300).b);
  EXPECT_TRUE(same_rgb(live.at(390, 300), cb, 12)) << int(live.at(390, 300).r) << "," << int(live.at(390, 300).b);
}

// A sampler that magnifies NEAREST (pixel art) shows its texels as sharp blocks, live, after a
// stroke elsewhere, and in the export; the default (LINEAR) blends them.
TEST(ImportedTexture, NearestMagnificationShowsBlocks) {
  const Rgba8 ca{200, 40, 40, 255}, cb{40, 60, 210, 255}, white{255, 255, 255, 255};
  const Camera cam = look_at_camera({0, 0, 3}, {0, 0, 0}, {0, 1, 0}, 45.0f, 640, 480, 0.1f, 100.0f);
  auto pixel = [&](glm::vec3 p) {
    const glm::vec4 c = cam.proj * cam.view * glm::vec4(p, 1.0f);
    return glm::ivec2(int((c.x / c.w * 0.5f + 0.5f) * 640.0f), int((0.5f - c.y / c.w * 0.5f) * 480.0f));
  };
  // Texel (0, 0) of the left image (white) is x in [-1, -0.75], y in [0.5, 1]; one texel is ~48 px.
  const glm::ivec2 inside = pixel({-0.8125f, 0.75f, 0.0f}), beside = pixel({-0.72f, 0.75f, 0.0f});
  for (int mag : {9728, 9729}) {
    // Unrefined: the stroke below re-projects the white texel's whole face from the enlarged
    // texture (refinement would leave that part of the face on the texture itself).
    DocumentOptions o;
    o.refine = false;
    auto doc = open_document(std::get<Mesh>(load_mesh_bytes(two_image_glb(ca, cb, mag), "two.glb", "")), o);
    for (int pass = 0; pass < 2; ++pass) {
      const Image live = doc->render(cam);
      const Rgba8 a = live.at(inside.x, inside.y), b = live.at(beside.x, beside.y);
      std::printf("magFilter %d%s: inside the white texel (%d,%d,%d), beside it (%d,%d,%d)\n", mag,
                  pass ? " after a stroke beside it" : "", a.r, a.g, a.b, b.r, b.g, b.b);
      if (mag == 9728) {
        EXPECT_TRUE(same_rgb(a, white, 12)) << pass;
        EXPECT_TRUE(same_rgb(b, ca, 12)) << pass;
      } else {
        EXPECT_FALSE(same_rgb(a, white, 24)) << "LINEAR blends the texel with its neighbours";
        EXPECT_FALSE(same_rgb(b, ca, 24));
      }
      // A stroke on the white texel's face (the upper-left triangle, below the texel) re-projects it.
      const PatchId before = doc->entries()[doc->pick_face(cam, glm::vec2(inside) + 0.5f)].patch;
      apply_ok(*doc, stroke(cam, {glm::vec2(pixel({-0.95f, -0.2f, 0.0f})), glm::vec2(pixel({-0.6f, 0.2f, 0.0f}))}, 6, kBlue));
      if (pass == 0) { ASSERT_NE(doc->entries()[doc->pick_face(cam, glm::vec2(inside) + 0.5f)].patch, before); }
    }
    if (mag != 9728) continue;
    // The exported GLB (its sampler is LINEAR), read back: the same blocks.
    auto atlas = build_atlas(export_input(*doc), {});
    ASSERT_TRUE(atlas.has_value()) << atlas.error().reason;
    const std::string glb = encode_glb(export_input(*doc), atlas.value(), {});
    LoadResult back = load_mesh_bytes(glb, "export.glb", "");
    ASSERT_TRUE(std::holds_alternative<Mesh>(back)) << std::get<MeshError>(back).message();
    const Image shown = open_document(std::get<Mesh>(std::move(back)))->render(cam);
    const Rgba8 a = shown.at(inside.x, inside.y), b = shown.at(beside.x, beside.y);
    std::printf("exported: inside (%d,%d,%d), beside (%d,%d,%d)\n", a.r, a.g, a.b, b.r, b.g, b.b);
    EXPECT_TRUE(same_rgb(a, white, 12));
    EXPECT_TRUE(same_rgb(b, ca, 12));
  }
}

// A target larger than the renderer's framebuffer (1024²) is drawn in tiles: the picture is the
// same as one pass would draw, with no seam or offset where the tiles meet.
TEST(Renderer, LargeTargetsAreDrawnInTiles) {
  auto p = std::make_shared<Patch>();
  p->image = Image(640, 320);
  for (int y = 0; y < 320; ++y)
    for (int x = 0; x < 640; ++x)
      p->image.at(x, y) = Rgba8{uint8_t((x * 37 + y * 11) & 255), uint8_t((x * 5 + y * 53) & 255), uint8_t((x ^ y) & 255), 255};
  RenderRequest req;
  req.width = 2600, req.height = 1300;  // 3 x 2 tiles
  req.depth_test = false;
  // A quad over the whole target (identity camera), v = 0 at the top.
  const float c[6][6] = {{-1, -1, 0, 0, 1, 1}, {1, -1, 0, 1, 1, 1}, {1, 1, 0, 1, 0, 1},
                         {-1, -1, 0, 0, 1, 1}, {1, 1, 0, 1, 0, 1}, {-1, 1, 0, 0, 0, 1}};
  RenderBatch b{p, {}};
  for (const auto& corner : c) b.corners.insert(b.corners.end(), corner, corner + 6);
  req.batches.push_back(b);
  const Image got = renderer().render(req);
  ASSERT_EQ(got.width, 2600);
  ASSERT_EQ(got.height, 1300);
  int worst = 0;
  glm::ivec2 at(0);
  for (int y = 0; y < got.height; ++y)
    for (int x = 0; x < got.width; ++x) {
      const glm::vec2 uv((x + 0.5f) / float(got.width), (y + 0.5f) / float(got.height));
      const int d = max_channel_diff(got.at(x, y), sample_wrapped(p->image, uv, Mesh::Wrap::clamp_to_edge, Mesh::Wrap::clamp_to_edge));
      if (d > worst) worst = d, at = {x, y};
    }
  std::printf("2600 x 1300 target in tiles: worst difference from a bilinear reference %d at (%d, %d)\n", worst, at.x, at.y);
  EXPECT_LE(worst, 3);
  renderer().forget_patch(p->texture_key);
}

// A drag across a huge face, sent in pieces: each piece refines the face where it paints, and a
// later piece's walk (which starts from what the last piece painted) still finds the surface
// when the faces it starts from are halved again.
TEST(Refinement, AGestureAcrossAHugeFacePaintsEveryPiece) {
  auto doc = open_document(cube_mesh());
  apply_ok(*doc, DunkOp{Rgba8{230, 230, 230, 255}});
  const int W = 800, H = 600;
  const Camera cam = look_at_camera({0.1f, 0.05f, 3.0f}, {0.1f, 0.05f, 0.0f}, {0, 1, 0}, 4.0f, W, H, 0.1f, 100.0f);
  std::vector<glm::vec2> all;
  for (int k = 0; k < 4; ++k) {
    const glm::vec2 a(150.0f + 130.0f * float(k), 300), b(150.0f + 130.0f * float(k + 1), 300);
    // The pen's pressure changes: a thin piece after a thick one halves the thick one's faces.
    StrokeOp op = stroke(cam, line_points(a, b, 10), k % 2 ? 1.5f : 10.0f, kRed);
    op.gesture = 1;
    op.gesture_end = k == 3;
    auto r = doc->apply(op);
    ASSERT_TRUE(std::holds_alternative<Delta>(r)) << "piece " << k << ": " << std::get<OpError>(r).reason;
    EXPECT_GT(std::get<Delta>(r).faces.size(), 0u) << k;
    for (const glm::vec2& p : op.points) all.push_back(p);
  }
  const Image im = doc->render(cam);
  int missing = 0;
  for (float x = 160; x <= 660; x += 4) missing += !same_rgb(im.at(int(x), 300), kRed, 24);
  EXPECT_EQ(missing, 0) << "points along the drag not painted";
}

// Painting in place (DocumentOptions::paint_in_place): a zoomed-out stroke over faces that carry
// finer detail keeps their texels (copied, not resampled) and draws the brush on them through
// each face's own mapping to the screen.
namespace {
struct InPlaceScene {
  std::unique_ptr<Document> doc;
  Camera far_cam, close_cam;
  std::vector<glm::vec2> far_line;
};

// Five thin close-up lines (6x zoom) across the middle of the far view, then nothing else.
InPlaceScene in_place_scene(bool in_place) {
  constexpr int SW = 800, SH = 600;
  DocumentOptions o;
  o.paint_in_place = in_place;
  InPlaceScene s;
  s.doc = open_document("beetle.obj", o);
  apply_ok(*s.doc, DunkOp{Rgba8{230, 230, 230, 255}});
  s.far_cam = view(*s.doc, "front", SW, SH, 1.0f);
  EXPECT_TRUE(zoomed_in(*s.doc, s.far_cam, 6.0f, s.close_cam));
  for (int k = -2; k <= 2; ++k) {
    std::vector<glm::vec2> line;
    for (int i = 0; i <= 40; ++i) {
      const glm::vec2 p(SW * 0.5f - 200.0f + 10.0f * float(i), SH * 0.5f + 14.0f * float(k));
      if (s.doc->pick_face(s.close_cam, p) != kNoFace) line.push_back(p);
    }
    EXPECT_GT(line.size(), 10u);
    apply_ok(*s.doc, stroke(s.close_cam, line, 1.5f, k % 2 ? kRed : kGreen));
  }
  s.far_line = line_points({SW * 0.5f - 25.0f, SH * 0.5f + 1.0f}, {SW * 0.5f + 25.0f, SH * 0.5f - 1.0f}, 20);
  return s;
}

// Faces of the delta that kept their texels: the same texel area under them before and after.
size_t kept_in_place(const Document& doc, const Delta& d) {
  size_t n = 0;
  for (const FaceChange& c : d.faces) {
    const Image& a = doc.patch(c.before.patch)->image;
    const Image& b = doc.patch(c.after.patch)->image;
    if (size_t(a.width) * size_t(a.height) <= 1 || c.before.patch == c.after.patch) continue;
    auto area = [](const FaceEntry& e, const Image& im) {
      const glm::vec2 sz(float(im.width), float(im.height));
      const glm::vec2 u = (e.uv[1] - e.uv[0]) * sz, v = (e.uv[2] - e.uv[0]) * sz;
      return 0.5 * std::abs(double(u.x) * v.y - double(u.y) * v.x);
    };
    const double before = area(c.before, a), after = area(c.after, b);
    n += before > 0.0 && std::abs(after - before) <= 1e-3 * before;
  }
  return n;
}
}  // namespace

TEST(InPlace, AStrokeOverFinerDetailPaintsWhereItWentAndNowhereElse) {
  InPlaceScene s = in_place_scene(true);
  InPlaceScene ref = in_place_scene(false);
  const float R = 4.0f;
  const Image before = s.doc->render(s.far_cam);
  const Image close_before = s.doc->render(s.close_cam);
  const Delta d = apply_ok(*s.doc, stroke(s.far_cam, s.far_line, R, kBlue));
  const Delta dr = apply_ok(*ref.doc, stroke(ref.far_cam, ref.far_line, R, kBlue));
  const size_t kept = kept_in_place(*s.doc, d);
  std::printf("in place: %zu of %zu faces kept their texels (re-projecting: %zu)\n", kept, d.faces.size(), kept_in_place(*ref.doc, dr));
  EXPECT_GT(kept, 5u) << "the lines' faces must be painted in place";
  EXPECT_EQ(kept_in_place(*ref.doc, dr), 0u);

  const Image after = s.doc->render(s.far_cam), ref_after = ref.doc->render(ref.far_cam);
  save(after, "in_place_far_after.png");
  size_t inside = 0, inside_wrong = 0, outside = 0, outside_changed = 0;
  for (int y = 0; y < after.height; ++y)
    for (int x = 0; x < after.width; ++x) {
      if (!before.at(x, y).a) continue;
      const double dist = distance_to_polyline({x + 0.5f, y + 0.5f}, s.far_line);
      if (dist <= R - 1.0) ++inside, inside_wrong += !same_rgb(after.at(x, y), kBlue, 24);
      if (dist >= R + 2.0) ++outside, outside_changed += max_channel_diff(after.at(x, y), before.at(x, y)) > 2;
    }
  std::printf("under the brush %zu px (%zu not blue); beyond it %zu px (%zu changed)\n", inside, inside_wrong, outside, outside_changed);
  EXPECT_GT(inside, 100u);
  EXPECT_EQ(inside_wrong, 0u);
  EXPECT_LE(double(outside_changed), 1e-3 * double(outside));
  // Both paths paint the same stroke.
  const double agree = psnr_covered(after, ref_after);
  std::printf("in place against re-projected: %.1f dB\n", agree);
  EXPECT_GE(agree, 35.0);
  // Close up, the lines are exactly what they were away from the brush.
  const Image close_after = s.doc->render(s.close_cam);
  size_t far_px = 0, far_changed = 0;
  const glm::mat4 to_far = s.far_cam.proj * s.far_cam.view;
  for (int y = 0; y < close_after.height; ++y)
    for (int x = 0; x < close_after.width; ++x) {
      if (!close_before.at(x, y).a) continue;
      // Where this close-up pixel lies in the far view: through the surface under it.
      const auto hit = s.doc->pick_face(s.close_cam, {x + 0.5f, y + 0.5f});
      if (hit == kNoFace || (x % 4) || (y % 4)) continue;
      const Ray ray = ray_through(s.close_cam, {x + 0.5f, y + 0.5f});
      const glm::uvec3 tri = s.doc->mesh().faces[hit];
      const glm::vec3 p0 = s.doc->mesh().positions[tri[0]];
      const glm::vec3 n = glm::cross(s.doc->mesh().positions[tri[1]] - p0, s.doc->mesh().positions[tri[2]] - p0);
      const glm::vec3 p = ray.origin + ray.dir * (glm::dot(p0 - ray.origin, n) / glm::dot(ray.dir, n));
      const glm::vec4 c = to_far * glm::vec4(p, 1.0f);
      const glm::vec2 f((c.x / c.w * 0.5f + 0.5f) * float(s.far_cam.width), (0.5f - c.y / c.w * 0.5f) * float(s.far_cam.height));
      if (distance_to_polyline(f, s.far_line) < R + 2.0) continue;
      ++far_px, far_changed += max_channel_diff(close_after.at(x, y), close_before.at(x, y)) > 2;
    }
  std::printf("close up, away from the brush: %zu px sampled, %zu changed\n", far_px, far_changed);
  EXPECT_GT(far_px, 1000u);
  EXPECT_LE(double(far_changed), 1e-3 * double(far_px));
  // Undo puts the faces back on their own patches: the look before the stroke, exactly.
  apply_ok(*s.doc, UndoOp{});
  EXPECT_EQ(s.doc->render(s.far_cam).pixels, before.pixels);
  EXPECT_EQ(s.doc->render(s.close_cam).pixels, close_before.pixels);
}

// A translucent drag over finer detail, sent in two pieces, composites once: it looks as the
// same drag sent whole does (no darker bead where the pieces meet).
TEST(InPlace, ATranslucentGestureOverFinerDetailCompositesOnce) {
  InPlaceScene whole = in_place_scene(true);
  InPlaceScene pieces = in_place_scene(true);
  StrokeOp one = stroke(whole.far_cam, whole.far_line, 4.0f, kBlue, false, 0.5f);
  const Delta dw = apply_ok(*whole.doc, one);
  EXPECT_GT(kept_in_place(*whole.doc, dw), 5u);
  const size_t half = pieces.far_line.size() / 2;
  for (int k = 0; k < 2; ++k) {
    std::vector<glm::vec2> part(pieces.far_line.begin() + (k ? ptrdiff_t(half) - 1 : 0),
                                k ? pieces.far_line.end() : pieces.far_line.begin() + ptrdiff_t(half));
    StrokeOp op = stroke(pieces.far_cam, part, 4.0f, kBlue, false, 0.5f);
    op.gesture = 7;
    op.gesture_end = k == 1;
    apply_ok(*pieces.doc, op);
  }
  const Image a = whole.doc->render(whole.far_cam), b = pieces.doc->render(pieces.far_cam);
  save(b, "in_place_gesture.png");
  const double db = psnr_covered(a, b);
  int worst = 0;
  for (size_t i = 0; i < a.pixels.size(); ++i) worst = std::max(worst, max_channel_diff(a.pixels[i], b.pixels[i]));
  std::printf("a translucent drag in two pieces against one: %.1f dB, worst %d levels\n", db, worst);
  EXPECT_GE(db, 45.0);
  EXPECT_LE(worst, 8);
}
// DamagedHelmet's texture maps the two halves of its dome onto the same texels, mirrored: painted
// in place, each half is painted on a copy of its own (one shared copy painted twice lost half
// the stroke and drew it mirrored on the other side). The stroke looks as re-projecting it does.
TEST(InPlace, AMirroredTextureIsPaintedOnEachHalf) {
  Image result[2];
  size_t kept[2] = {0, 0};
  const int SW = 876, SH = 732;
  for (int mode = 0; mode < 2; ++mode) {
    DocumentOptions o;
    o.paint_in_place = mode == 1;
    auto doc = open_document("gltf/DamagedHelmet.glb", o);
    const Camera cam = view(*doc, "front", SW, SH, 1.0f);
    const Delta d = apply_ok(*doc, stroke(cam, line_points({SW * 0.44f, SH * 0.36f}, {SW * 0.7f, SH * 0.47f}, 40), 6, kBlue));
    kept[mode] = kept_in_place(*doc, d);
    result[mode] = doc->render(cam);
  }
  save(result[1], "in_place_helmet.png");
  size_t blue[2] = {0, 0};
  for (int mode = 0; mode < 2; ++mode)
    for (const Rgba8& p : result[mode].pixels) blue[mode] += same_rgb(p, kBlue, 30);
  const double db = psnr_covered(result[0], result[1]);
  std::printf("helmet: %zu faces in place; blue pixels %zu in place, %zu re-projected; %.1f dB apart\n", kept[1], blue[1],
              blue[0], db);
  EXPECT_GT(kept[1], 20u);
  EXPECT_NEAR(double(blue[1]), double(blue[0]), 0.02 * double(blue[0]));
  EXPECT_GE(db, 35.0);
}

// A render does not depend on what the renderer drew before: where two surfaces tie in depth,
// the one later in the request wins, however the renderer's GL textures were made. (Draws were
// grouped by GL texture name, which follows the order textures were first uploaded: a session
// on igea-tris painted other bytes after the renderer had served armadillo-50k and Duck.)
TEST(Renderer, SurfacesThatTieInDepthDrawTheSameWhateverTheRendererDrewBefore) {
  // Patches too large for an atlas page, so that each has a GL texture of its own.
  auto patch = [](Rgba8 c) {
    auto p = std::make_shared<Patch>();
    p->id = 1;
    p->image = Image(300, 300, c);
    return PatchPtr(p);
  };
  auto quad = [](const PatchPtr& p) {
    RenderBatch b;
    b.patch = p;
    // Two triangles over the whole view at z = 0 (x y z, u q, v q, q).
    b.corners = {-1, -1, 0, 0, 1, 1, 1, -1, 0, 1, 1, 1, 1, 1, 0, 1, 0, 1,
                 -1, -1, 0, 0, 1, 1, 1, 1, 0, 1, 0, 1, -1, 1, 0, 0, 0, 1};
    return b;
  };
  auto request = [&](std::vector<PatchPtr> ps) {
    RenderRequest r;
    r.proj = glm::ortho(-1.0f, 1.0f, -1.0f, 1.0f, -1.0f, 1.0f);
    r.width = r.height = 32;
    r.depth_test = true;
    for (const PatchPtr& p : ps) r.batches.push_back(quad(p));
    return r;
  };
  const Rgba8 red{255, 0, 0, 255}, blue{0, 0, 255, 255};
  // Red uploaded before blue: red's texture is made first.
  const Image first = renderer().render(request({patch(red), patch(blue)}));
  // The same picture from new patches, blue's texture made first.
  const PatchPtr blue2 = patch(blue), red2 = patch(red);
  renderer().render(request({blue2}));
  const Image second = renderer().render(request({red2, blue2}));
  EXPECT_TRUE(same_rgb(first.at(16, 16), blue, 2)) << "the later surface in the request wins a tie";
  EXPECT_EQ(first, second) << "the picture changed with the order the renderer made its textures";
}
