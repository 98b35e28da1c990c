// The screen tools (PROTOCOL.md §4.1 "Screen tools"): blur, smudge and clone, strokes whose brush
// blends towards what the view shows (blurred, pulled along, or copied from an offset) and that
// are re-projected like any stroke. Checked as a painter sees them, in renders from the stroke's
// camera (EGL on llvmpipe) of the bunny from ../shared/meshes.
#include <gtest/gtest.h>

#include <cmath>

#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;

namespace {
constexpr int W = 640, H = 480;

// The green channel along the segment from a to b, one sample per pixel (red paint has none,
// the white bunny all of it).
std::vector<int> green_along(const Image& img, glm::vec2 a, glm::vec2 b) {
  std::vector<int> out;
  const int n = int(std::ceil(glm::length(b - a)));
  for (int i = 0; i <= n; ++i) {
    const glm::vec2 p = a + (b - a) * (float(i) / float(n));
    out.push_back(img.at(int(p.x), int(p.y)).g);
  }
  return out;
}
}  // namespace

// A blur stroke across a hard red edge: the edge becomes a ramp (monotonic, wider), and nothing
// outside the blur brush changes.
TEST(ScreenTools, BlurSoftensAnEdgeMonotonicallyAndLeavesTheRest) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  // A red band, its lower edge along y = 290.
  apply_ok(*doc, stroke(cam, line_points({250, 270}, {400, 270}, 30), 20, kRed));
  const Image before = doc->render(cam);
  StrokeOp blur = stroke(cam, line_points({300, 290}, {350, 290}, 20), 14, kRed);
  blur.tool = StrokeOp::Tool::blur;
  blur.blur = 4.0f;
  apply_ok(*doc, blur);
  const Image after = doc->render(cam);
  save(after, "screen_blur.png");
  // Across the edge at x = 325, from inside the red (y 276) down to the white (y 304).
  const std::vector<int> a = green_along(before, {325, 276}, {325, 304}), b = green_along(after, {325, 276}, {325, 304});
  auto ramp = [](const std::vector<int>& v) {
    int n = 0;
    for (int g : v) n += g > 30 && g < 225;
    return n;
  };
  bool monotonic = true;
  for (size_t i = 1; i < b.size(); ++i) monotonic = monotonic && b[i] >= b[i - 1] - 2;
  std::printf("blur: the edge's ramp %d px before, %d px after; monotonic %d\n", ramp(a), ramp(b), int(monotonic));
  EXPECT_LE(ramp(a), 3);
  EXPECT_GE(ramp(b), 6) << "the blur did not soften the edge";
  EXPECT_TRUE(monotonic) << "the blurred edge is not a ramp";
  EXPECT_GT(b.back(), 240) << "far from the edge the white stays white";
  // Outside the blur brush (and its one-pixel rim) nothing changed.
  const auto line = blur.points;
  size_t outside = 0, moved = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      if (distance_to_polyline({x + 0.5f, y + 0.5f}, line) <= blur.radius + 2.0f) continue;
      ++outside;
      moved += max_channel_diff(before.at(x, y), after.at(x, y)) > 2;
    }
  std::printf("blur: %zu of %zu pixels outside the brush changed\n", moved, outside);
  EXPECT_EQ(moved, 0u);
}

// Clone copies what the view shows at the offset: a blue dot and a red bar painted at the
// source come out the same at the brush, and the source is unchanged.
TEST(ScreenTools, CloneReproducesTheSourceAtTheOffset) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, stroke(cam, line_points({262, 300}, {282, 300}, 5), 4, kRed));
  apply_ok(*doc, stroke(cam, {{272, 292}}, 5, kBlue));
  const Image before = doc->render(cam);
  const glm::vec2 offset(-70, 0);  // the brush at x ~ 342, reading x ~ 272
  StrokeOp clone = stroke(cam, line_points({336, 296}, {348, 296}, 6), 16, kRed);
  clone.tool = StrokeOp::Tool::clone;
  clone.offset = offset;
  apply_ok(*doc, clone);
  const Image after = doc->render(cam);
  save(after, "screen_clone.png");
  double se = 0;
  size_t n = 0, source_moved = 0;
  for (int y = 284; y < 310; ++y)
    for (int x = 330; x < 354; ++x) {
      const Rgba8 got = after.at(x, y), want = before.at(x + int(offset.x), y + int(offset.y));
      for (int k = 0; k < 3; ++k) {
        const double d = double((&got.r)[k]) - double((&want.r)[k]);
        se += d * d;
      }
      ++n;
      source_moved += max_channel_diff(before.at(x + int(offset.x), y), after.at(x + int(offset.x), y)) > 2;
    }
  const double psnr = 10.0 * std::log10(255.0 * 255.0 * 3.0 * double(n) / std::max(se, 1e-9));
  std::printf("clone: the brush's core against the source %.1f dB over %zu px; %zu source px changed\n", psnr, n, source_moved);
  EXPECT_GE(psnr, 30.0);
  EXPECT_EQ(source_moved, 0u);
}

// Smudge pulls the colour along the stroke: started on a red band and dragged out over the
// white, red is carried out, less and less, and the white past the drag's end is untouched.
TEST(ScreenTools, SmudgePullsColourAlongTheStroke) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  apply_ok(*doc, stroke(cam, line_points({300, 250}, {300, 330}, 20), 10, kRed));  // a vertical red band at x 290..310
  const Image before = doc->render(cam);
  StrokeOp smudge = stroke(cam, line_points({300, 290}, {370, 290}, 40), 8, kRed, false, 0.85f);
  smudge.tool = StrokeOp::Tool::smudge;
  apply_ok(*doc, smudge);
  const Image after = doc->render(cam);
  save(after, "screen_smudge.png");
  // Along the drag, right of the band: green drops from the white's 255 (red pulled in), the
  // more so nearer the band.
  const int g1 = after.at(318, 290).g, g2 = after.at(335, 290).g, g3 = after.at(355, 290).g, past = after.at(392, 290).g;
  std::printf("smudge: green along the drag %d, %d, %d (white 255), past its end %d\n", g1, g2, g3, past);
  EXPECT_EQ(before.at(318, 290).g, 255);
  EXPECT_LT(g1, 180);
  EXPECT_LT(g1, g2);
  EXPECT_LE(g2, g3);
  EXPECT_LT(g3, 252);
  EXPECT_EQ(past, 255);
  // Off the drag's path, the band is as it was.
  EXPECT_EQ(max_channel_diff(before.at(300, 320), after.at(300, 320)), 0);
}

// Malformed screen-tool strokes are refused with the reason, and the document is unchanged.
TEST(ScreenTools, BadValuesAreRefused) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera cam = view(*doc, "front", W, H);
  const uint64_t h = doc->state_hash();
  StrokeOp s = stroke(cam, line_points({300, 290}, {350, 290}, 5), 8, kRed);
  s.tool = StrokeOp::Tool::blur;
  s.blur = 0.1f;
  auto r = doc->apply(s);
  ASSERT_TRUE(std::holds_alternative<OpError>(r));
  EXPECT_EQ(std::get<OpError>(r).code, "bad_value");
  s.blur = 3.0f;
  s.erase = true;
  r = doc->apply(s);
  ASSERT_TRUE(std::holds_alternative<OpError>(r));
  EXPECT_EQ(doc->state_hash(), h);
}

// A smudge sent as a gesture of two pieces (the client sends one at a pause) smears as the same
// drag in one piece does: the second piece goes on with what the brush carried.
TEST(ScreenTools, ASmudgeInPiecesSmearsAsInOne) {
  auto paint = [](bool pieces) {
    auto doc = open_document("bunny-npm-lowres.obj");
    const Camera cam = view(*doc, "front", W, H);
    apply_ok(*doc, stroke(cam, line_points({300, 250}, {300, 330}, 20), 10, kRed));
    const std::vector<glm::vec2> drag = line_points({300, 290}, {380, 290}, 41);
    StrokeOp s = stroke(cam, drag, 8, kRed, false, 0.9f);
    s.tool = StrokeOp::Tool::smudge;
    if (!pieces) {
      apply_ok(*doc, s);
    } else {
      s.gesture = 7;
      StrokeOp a = s, b = s;
      a.points.assign(drag.begin(), drag.begin() + 11);  // up to x = 320, just past the band
      b.points.assign(drag.begin() + 10, drag.end());    // from the joint on
      b.gesture_end = true;
      apply_ok(*doc, a);
      apply_ok(*doc, b);
    }
    return doc->render(cam);
  };
  const Image one = paint(false), two = paint(true);
  double se = 0;
  size_t n = 0;
  for (int y = 270; y < 310; ++y)
    for (int x = 300; x < 400; ++x) {
      const Rgba8 p = one.at(x, y), q = two.at(x, y);
      se += double((p.r - q.r) * (p.r - q.r) + (p.g - q.g) * (p.g - q.g) + (p.b - q.b) * (p.b - q.b));
      ++n;
    }
  const double psnr = se == 0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 * 3.0 * double(n) / se);
  std::printf("smudge in two pieces against one: %.1f dB over the smear; green at x 340: %d in one, %d in two\n", psnr,
              one.at(340, 290).g, two.at(340, 290).g);
  // (Starting the second piece afresh, picking up at the joint, gave 47 dB.)
  EXPECT_GE(psnr, 60.0);
  EXPECT_LT(two.at(340, 290).g, 250) << "the second piece carried no red on";
}
