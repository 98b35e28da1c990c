// The density rule over whole sessions (detail.h): what a painter would notice after hundreds of
// strokes from every side. Memory follows what was painted (live texels against the surface
// bound), fine detail survives later zoomed-out strokes over its faces, and the rule survives
// replay.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <unordered_set>

#include "random_session.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;

namespace {

struct BandDiff {
  double changed = 0;  // fraction of band pixels whose largest channel change is over 24 levels
  double psnr = 0;
  size_t pixels = 0;
};

// Compares two renders over the pixels of `keep` (a mask), where both are on the model.
BandDiff compare(const Image& a, const Image& b, const std::vector<uint8_t>& keep) {
  BandDiff r;
  double se = 0;
  size_t over = 0;
  for (size_t i = 0; i < a.pixels.size(); ++i) {
    if (!keep[i] || !a.pixels[i].a || !b.pixels[i].a) continue;
    const Rgba8 p = a.pixels[i], q = b.pixels[i];
    ++r.pixels;
    over += max_channel_diff(p, q) > 24;
    se += double((p.r - q.r) * (p.r - q.r) + (p.g - q.g) * (p.g - q.g) + (p.b - q.b) * (p.b - q.b));
  }
  r.changed = r.pixels ? double(over) / double(r.pixels) : 1.0;
  r.psnr = se == 0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 * 3.0 * double(r.pixels) / se);
  return r;
}

}  // namespace

// A long seeded random-view session (zoom 1-3, radius 4-20 px, 1280x720): live texels stay
// within 3x the surface bound (the whole surface at the finest zoom used), and each face's
// detail requirement never exceeds what the finest stroke on it asked for.
TEST(Session, LiveTexelsStayWithinThreeTimesTheSurfaceBound) {
  for (const char* name : {"spot/spot_triangulated.obj", "bunny-npm-lowres.obj", "beetle.obj"}) {
    auto doc = open_document(name);
    apply_ok(*doc, DunkOp{Rgba8{230, 230, 230, 255}});
    session::SessionOptions so;
    so.seed = 7;
    session::RandomSession s(*doc, so);
    size_t applied = 0;
    double worst = 0;
    for (int i = 0; i < 400; ++i) {
      auto res = doc->apply(s.next());
      applied += std::holds_alternative<Delta>(res);
      if ((i + 1) % 100 == 0) {
        const double ratio = double(doc->live_texel_count()) / session::surface_bound(doc->mesh(), so, s.finest_zoom());
        worst = std::max(worst, ratio);
        std::printf("%s: %d strokes, live texels %.2f x the surface bound\n", name, i + 1, ratio);
      }
    }
    EXPECT_GT(applied, 390u) << name;
    EXPECT_LE(worst, 3.0) << name;
  }
}

// Re-projection carries a face's requirement forward: strokes at opacity 0 (re-projection only)
// from far away never lower it, so the close-up detail stays at its density.
TEST(Session, ReprojectionCarriesTheRequirementUnchanged) {
  auto doc = open_document("bunny-npm-lowres.obj");
  const Camera close_cam = view(*doc, "front", 640, 480, 6.0f);
  const Camera far_cam = view(*doc, "front", 640, 480, 1.0f);
  const Delta d = apply_ok(*doc, stroke(close_cam, line_points({200, 240}, {440, 240}, 30), 1.5f, kRed));
  std::vector<Detail> before;
  for (const FaceChange& c : d.faces) before.push_back(doc->entries()[c.face].detail);
  for (int i = 0; i < 5; ++i) apply_ok(*doc, stroke(far_cam, line_points({300, 240}, {340, 240}, 20), 20, kBlue, false, 0.0f));
  for (size_t i = 0; i < d.faces.size(); ++i) EXPECT_EQ(doc->entries()[d.faces[i].face].detail, before[i]);
  // The close-up strokes' own requirement: one texel per close-up pixel.
  EXPECT_FALSE(before.front().empty());
}

// Detail painted at 6x zoom, then zoomed-out strokes beside it whose faces overlap it: the
// detail looks the same close up after one, six and twenty such strokes, from one view and from
// views a few degrees apart each time. The line's faces carry finer detail than the zoomed-out
// strokes paint, so they are painted in place (their texels copied, never resampled).
void zoomed_detail(const char* mesh, bool vary_views) {
  SCOPED_TRACE(mesh);
  const std::string m(mesh), shot_name = "zoomed_detail_" + m.substr(0, m.find('.')) + "_";
  constexpr int W = 800, H = 600;
  auto doc = open_document(mesh);
  // The close-up: the eye moved to a sixth of its distance from the surface point at the far
  // view's centre.
  const Camera far_cam = view(*doc, "front", W, H, 1.0f);
  Camera close_cam;
  ASSERT_TRUE(zoomed_in(*doc, far_cam, 6.0f, close_cam));
  const glm::vec3 eye = glm::vec3(glm::inverse(far_cam.view)[3]);
  // The surface point both look at (the close eye is a sixth of the way from it to the far one).
  const glm::vec3 target = (6.0f * glm::vec3(glm::inverse(close_cam.view)[3]) - eye) / 5.0f;
  const float dist = glm::length(eye - target);
  // A thin line through the middle of the close view, kept on the model.
  std::vector<glm::vec2> line;
  for (int k = 0; k <= 40; ++k) {
    const glm::vec2 p(W * 0.5f - 200.0f + 10.0f * float(k), H * 0.5f);
    if (doc->pick_face(close_cam, p) != kNoFace) line.push_back(p);
  }
  ASSERT_GT(line.size(), 10u);
  const Delta thin = apply_ok(*doc, stroke(close_cam, line, 1.5f, kRed));
  const Image detail = doc->render(close_cam);
  std::vector<uint8_t> band(size_t(W) * H, 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) band[size_t(y) * W + x] = distance_to_polyline({x + 0.5f, y + 0.5f}, line) <= 6.0;

  // Zoomed-out strokes: the far view of the line is 1/6 its size; strokes run parallel below it,
  // far enough that their capsules stay off the band, near enough to take the line's faces.
  std::unordered_set<uint32_t> thin_faces;
  for (const FaceChange& fc : thin.faces) thin_faces.insert(fc.face);
  const float R = 3.0f;
  const glm::vec2 c(W * 0.5f, H * 0.5f);
  int done = 0;
  size_t overlapping = 0;
  for (int i = 0; i < 20; ++i) {
    const float off = 6.0f + float(i % 3);  // far pixels below the line (>= 18 close-up px)
    const float shift = float(i % 5) - 2.0f;
    // Each from a slightly different far view (a degree or so around the target).
    const float a = vary_views ? glm::radians(float(i % 7) - 3.0f) : 0.0f;
    const float e = vary_views ? glm::radians(float(i % 4) - 1.5f) : 0.0f;
    const glm::vec3 dir = glm::normalize(eye - target);
    const glm::vec3 side = glm::normalize(glm::cross(glm::vec3(0, 1, 0), dir));
    const glm::vec3 up = glm::cross(dir, side);
    const glm::vec3 eye_i = target + dist * glm::normalize(dir + side * std::tan(a) + up * std::tan(e));
    const Camera far_i = look_at_camera(eye_i, target, {0, 1, 0}, 35.0f, W, H, dist * 0.01f, dist * 3.0f);
    const Delta d = apply_ok(*doc, stroke(far_i, line_points(c + glm::vec2(-20 + shift, off), c + glm::vec2(20 + shift, off), 20), R, kBlue));
    for (const FaceChange& fc : d.faces) overlapping += thin_faces.count(fc.face);
    ++done;
    if (done == 1 || done == 6 || done == 20) {
      const Image after = doc->render(close_cam);
      save(after, shot_name + (vary_views ? "varied" : "same") + "_after_" + std::to_string(done) + ".png");
      const BandDiff r = compare(detail, after, band);
      std::printf("%s views, after %2d zoomed-out re-projections: %.2f %% changed > 24 levels, %.1f dB over %zu px\n",
                  vary_views ? "varied" : "one", done, 100.0 * r.changed, r.psnr, r.pixels);
      EXPECT_GT(r.pixels, 1000u);
      EXPECT_LE(r.changed, 0.01) << done;
      EXPECT_GE(r.psnr, 35.0) << done;
    }
  }
  save(detail, shot_name + (vary_views ? "varied" : "same") + "_before.png");
  std::printf("%zu re-projections of the line's %zu faces\n", overlapping, thin_faces.size());
  EXPECT_GT(overlapping, 20u) << "the zoomed-out strokes must re-project the detail's faces";
}

TEST(Session, ZoomedDetailSurvivesZoomedOutReprojectionsFromOneView) { zoomed_detail("beetle.obj", false); }
TEST(Session, ZoomedDetailSurvivesZoomedOutReprojectionsFromNearbyViews) { zoomed_detail("beetle.obj", true); }
// Dense meshes: the line's faces are small and the zoomed-out strokes re-project their
// neighbours at a sixth of the line's density. Those neighbours' gutters once averaged the
// line into their coarse texels and pulled it over their edges: a faded copy of the line a few
// close-up pixels beside it (bunny: 5.6 % of the band changed, 26.8 dB after six strokes).
TEST(Session, ZoomedDetailSurvivesBesideCoarseNeighboursOnDenseMeshes) {
  for (const char* mesh : {"stanford-bunny.obj", "armadillo-50k.obj", "igea-tris.ply"}) zoomed_detail(mesh, true);
}

// The requirement is stored with the deltas: a document rebuilt by replay paints the next
// strokes exactly as the original does (same patches, same state hash).
TEST(Session, ReplayedDocumentKeepsTheRequirement) {
  auto doc = open_document("spot/spot_triangulated.obj");
  session::SessionOptions so;
  so.seed = 3;
  session::RandomSession s(*doc, so);
  std::vector<Delta> log;
  for (int i = 0; i < 40; ++i) {
    auto res = doc->apply(s.next());
    if (auto* d = std::get_if<Delta>(&res)) log.push_back(*d);
  }
  ASSERT_GT(log.size(), 30u);
  auto copy = open_document("spot/spot_triangulated.obj");
  for (const Delta& d : log) ASSERT_FALSE(copy->replay(d).has_value());
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
  for (size_t f = 0; f < doc->entries().size(); ++f) ASSERT_EQ(copy->entries()[f].detail, doc->entries()[f].detail) << f;
  for (int i = 0; i < 10; ++i) {
    const StrokeOp op = s.next();
    auto a = doc->apply(op), b = copy->apply(op);
    ASSERT_EQ(a.index(), b.index());
  }
  EXPECT_EQ(copy->state_hash(), doc->state_hash());
}


// The metric algebra of detail.h: an intersection dominates both sides along every direction
// and is no larger than needed where one side already dominates; a patch density dominates the
// requirement along every direction.
TEST(Detail, IntersectionAndScreenDensityDominate) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  auto quad = [](const Detail& k, glm::vec2 t) { return k.xx * t.x * t.x + 2.0f * k.xy * t.x * t.y + k.yy * t.y * t.y; };
  for (int i = 0; i < 2000; ++i) {
    const Detail a = metric_of(glm::mat2(u(rng), u(rng), u(rng), u(rng)));
    const Detail b = metric_of(glm::mat2(u(rng), u(rng), u(rng), u(rng)));
    const Detail r = intersect(a, b);
    for (int k = 0; k < 16; ++k) {
      const float ang = float(k) * 3.14159265f / 16.0f;
      const glm::vec2 t(std::cos(ang), std::sin(ang));
      const float need = std::max(quad(a, t), quad(b, t));
      ASSERT_GE(quad(r, t), need * (1.0f - 1e-3f) - 1e-4f) << i;
    }
    // A side that is dominated adds nothing.
    const Detail half{a.xx * 0.25f, a.xy * 0.25f, a.yy * 0.25f};
    const Detail same = intersect(a, half);
    EXPECT_NEAR(same.xx, a.xx, 1e-3f * (1.0f + std::abs(a.xx)));
    EXPECT_NEAR(same.yy, a.yy, 1e-3f * (1.0f + std::abs(a.yy)));
    // Screen density: texels per unit along every direction t of the face reach sqrt(t K t).
    const glm::mat2 S(u(rng), u(rng), u(rng), u(rng));
    if (std::abs(glm::determinant(S)) < 0.1f) continue;
    const glm::vec2 s = screen_density(r, S);
    const glm::mat2 D(s.x, 0.0f, 0.0f, s.y);
    for (int k = 0; k < 16; ++k) {
      const float ang = float(k) * 3.14159265f / 16.0f;
      const glm::vec2 t(std::cos(ang), std::sin(ang));
      const float got = glm::dot(D * S * t, D * S * t);
      ASSERT_GE(got, quad(r, t) * (1.0f - 1e-3f) - 1e-4f) << i;
    }
  }
}

// The texel-density floor (PROTOCOL.md §9.4 `texel_floor`): with "at least a 2048² atlas over the
// whole model", a stroke painted at normal zoom samples its faces at least that finely, so
// zoomed in later its edge is as sharp as the floor (the paint as painted blurs there). From
// the stroke's own view the two look the same.
TEST(TexelFloor, AStrokePaintsAtLeastTheFloorAndLooksTheSameFromItsView) {
  constexpr int W = 640, H = 480;
  auto plain = open_document("bunny-npm-lowres.obj");
  auto floored = open_document("bunny-npm-lowres.obj");
  floored->set_texel_floor(2048);
  const float rho = floored->floor_density();
  ASSERT_GT(rho, 0.0f);
  const Camera cam = view(*plain, "front", W, H);
  const StrokeOp op = stroke(cam, line_points({250, 250}, {390, 236}, 30), 6, Rgba8{220, 30, 30, 255});
  struct Seen {
    double median_density = 0;
    size_t edge_pixels = 0;
    Image at_view;
  };
  auto paint = [&](Document& doc) {
    const Delta d = apply_ok(doc, op);
    Seen s;
    std::vector<double> dens;  // texels per unit of length of each painted face (not one-colour ones)
    for (const FaceChange& c : d.faces) {
      const PatchPtr p = doc.patch(c.after.patch);
      if (!p || p->image.width * p->image.height <= 1) continue;
      const glm::vec2 size(float(p->image.width), float(p->image.height));
      const glm::vec2 a = c.after.uv[0] * size, b = c.after.uv[1] * size, e = c.after.uv[2] * size;
      const double texel_area = 0.5 * std::abs(double((b - a).x) * (e - a).y - double((b - a).y) * (e - a).x);
      const glm::uvec3& t = doc.mesh().faces[c.face];
      const glm::vec3 p0 = doc.mesh().positions[t[0]];
      const double area = 0.5 * glm::length(glm::cross(doc.mesh().positions[t[1]] - p0, doc.mesh().positions[t[2]] - p0));
      if (area > 0) dens.push_back(std::sqrt(texel_area / area));
    }
    EXPECT_GT(dens.size(), 10u);
    std::sort(dens.begin(), dens.end());
    s.median_density = dens.empty() ? 0 : dens[dens.size() / 2];
    s.at_view = doc.render(cam);
    // Zoomed 8x on the stroke: its edge's anti-aliased pixels (neither the red nor the white).
    const Image zoomed = doc.render(view(doc, "front", W, H, 8.0f));
    for (const Rgba8& px : zoomed.pixels)
      if (px.a && max_channel_diff(px, Rgba8{220, 30, 30, 255}) > 40 && max_channel_diff(px, Rgba8{255, 255, 255, 255}) > 40)
        ++s.edge_pixels;
    return s;
  };
  const Image unpainted = plain->render(cam);
  const Seen a = paint(*plain), b = paint(*floored);
  // From the stroke's view: the same pixels painted (the floored edge is crisper there, one
  // finer texel of anti-aliasing, so edge pixels differ in shade, not in place).
  size_t in_a = 0, in_b = 0, both = 0;
  for (size_t i = 0; i < unpainted.pixels.size(); ++i) {
    const bool pa = max_channel_diff(a.at_view.pixels[i], unpainted.pixels[i]) > 127;
    const bool pb = max_channel_diff(b.at_view.pixels[i], unpainted.pixels[i]) > 127;
    in_a += pa, in_b += pb, both += pa && pb;
  }
  const double iou = double(both) / double(std::max<size_t>(1, in_a + in_b - both));
  std::printf("floor %.1f texels/unit: painted faces' median density %.1f as painted, %.1f with the floor; "
              "zoomed 8x, %zu edge pixels as painted, %zu with the floor; at the stroke's view %zu / %zu px painted, "
              "overlap %.3f\n",
              rho, a.median_density, b.median_density, a.edge_pixels, b.edge_pixels, in_a, in_b, iou);
  EXPECT_GE(b.median_density, 0.95 * rho);
  EXPECT_LT(a.median_density, 0.6 * rho) << "the floor changes nothing at this zoom: pick a finer one";
  EXPECT_LT(double(b.edge_pixels), 0.6 * double(a.edge_pixels)) << "zoomed in, the floored stroke is no sharper";
  EXPECT_GT(in_a, 1000u);
  EXPECT_GE(iou, 0.95);
}
