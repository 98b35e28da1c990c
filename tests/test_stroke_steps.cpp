// The stroke's steps one at a time (server/core/stroke/steps.h; DESIGN.md steps 1-4): each step
// run alone on a real mesh, from the structs the step before it makes, and checked for what it
// promises: the search keeps the faces the brush reaches on the seed's side and no others, layers
// never put overlapping faces together, the plan places every face with texels exactly once
// within the size limit, re-projection makes one image of each planned size, and a face's new
// entry maps its corners into its patch.
#include <gtest/gtest.h>

#include <map>
#include <set>

#include "camera.h"
#include "raycast.h"
#include "paint.h"
#include "stroke/steps.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;
namespace steps = chameleon::stroke_steps;

namespace {

constexpr const char* kMesh = "bunny-npm-lowres.obj";

struct StepRun {
  std::unique_ptr<Document> doc;
  StrokeOp op;
  steps::Setup setup;
  FaceMarks marks;
};

StepRun prepare(StrokeOp op) {
  StepRun r;
  r.doc = open_document(kMesh);
  r.op = std::move(op);
  r.setup = steps::make_setup(r.op, *r.doc);
  r.marks.stamp.assign(r.doc->mesh().faces.size(), 0);
  return r;
}

StrokeOp across_the_front(const Document& doc, float radius, bool laser = false) {
  const Camera cam = view(doc, "front", 640, 480);
  StrokeOp op = stroke(cam, line_points({250, 240}, {390, 240}, 20), radius, {200, 30, 30, 255});
  op.laser = laser;
  return op;
}

bool point_in_triangle(const glm::vec2 t[3], glm::vec2 p) {
  auto edge = [&](int a, int b) { return (t[b].x - t[a].x) * (p.y - t[a].y) - (t[b].y - t[a].y) * (p.x - t[a].x); };
  const float e0 = edge(0, 1), e1 = edge(1, 2), e2 = edge(2, 0);
  return (e0 > 0 && e1 > 0 && e2 > 0) || (e0 < 0 && e1 < 0 && e2 < 0);
}

}  // namespace

TEST(StrokeSteps, CheckRefusesValuesOutOfRange) {
  auto doc = open_document(kMesh);
  StrokeOp op = across_the_front(*doc, 8.0f);
  EXPECT_FALSE(steps::check(op).has_value());
  op.opacity = 1.5f;
  ASSERT_TRUE(steps::check(op).has_value());
  EXPECT_EQ(steps::check(op)->code, "bad_value");
  op = across_the_front(*doc, 8.0f);
  op.points.clear();
  EXPECT_EQ(steps::check(op)->code, "bad_value");
}

TEST(StrokeSteps, SearchKeepsTheFacesTheBrushReachesOnTheSeedsSide) {
  auto doc = open_document(kMesh);
  StepRun r = prepare(across_the_front(*doc, 8.0f));
  const steps::Found found = steps::find_faces(*r.doc, r.marks, r.setup, {}, {});
  ASSERT_FALSE(found.seeds.empty());
  ASSERT_GT(found.painted.size(), 10u);
  std::set<uint32_t> seen;
  for (const steps::PaintedFace& p : found.painted) {
    EXPECT_TRUE(seen.insert(p.face).second) << "face " << p.face << " found twice";
    EXPECT_EQ(p.st.front(), found.walk_front) << "face " << p.face << " is on the other side";
    EXPECT_TRUE(triangle_within(p.st.s, r.setup.line, r.setup.reach)) << "face " << p.face << " is out of reach";
  }
  // The visible face under each point of the line is found: faces the line crosses join each
  // other across edges, all within reach.
  size_t under = 0;
  for (const glm::vec2& c : r.setup.line)
    if (auto hit = r.doc->rays().first_hit(ray_through(r.setup.cam, c))) {
      const uint32_t f = r.doc->leaf_of(*hit).face;
      ++under;
      EXPECT_TRUE(seen.count(f)) << "visible face " << f << " under the line was not found";
    }
  EXPECT_GT(under, 0u);
  // Off the model: no seed.
  StepRun off = prepare(stroke(r.setup.cam, line_points({5, 5}, {30, 5}, 5), 4.0f, {0, 0, 0, 255}));
  EXPECT_TRUE(steps::find_faces(*off.doc, off.marks, off.setup, {}, {}).seeds.empty());
}

TEST(StrokeSteps, LayersNeverPutOverlappingFacesTogether) {
  auto doc = open_document(kMesh);
  // The laser takes every surface under the line: the front and the back overlap on screen.
  StepRun r = prepare(across_the_front(*doc, 6.0f, true));
  steps::Found found = steps::find_faces(*r.doc, r.marks, r.setup, {}, {});
  ASSERT_GT(found.painted.size(), 10u);
  std::vector<int32_t> owner;
  std::vector<float> depth;
  steps::assign_layers(found.painted, r.setup.cam, owner, depth);
  std::set<int> layers;
  for (const steps::PaintedFace& p : found.painted) layers.insert(p.layer);
  EXPECT_GE(layers.size(), 2u) << "front and back of the model share a layer";
  // Two faces of one layer never both cover a pixel centre (interpenetrating faces aside, which
  // a closed mesh does not have).
  std::map<std::pair<int, std::pair<int, int>>, uint32_t> covered;
  size_t clashes = 0;
  for (const steps::PaintedFace& p : found.painted)
    for (int y = 0; y < r.setup.cam.height; y += 2)
      for (int x = 220; x < 420; x += 2) {
        const glm::vec2 c(float(x) + 0.5f, float(y) + 0.5f);
        if (!point_in_triangle(p.st.s, c)) continue;
        auto [it, fresh] = covered.emplace(std::make_pair(p.layer, std::make_pair(x, y)), p.face);
        if (!fresh) ++clashes;
      }
  EXPECT_EQ(clashes, 0u);
}

TEST(StrokeSteps, PlanPlacesEveryFaceWithTexelsOnceWithinTheLimit) {
  auto doc = open_document(kMesh);
  StepRun r = prepare(across_the_front(*doc, 12.0f, true));
  steps::Found found = steps::find_faces(*r.doc, r.marks, r.setup, {}, {});
  std::vector<int32_t> owner;
  std::vector<float> depth;
  steps::assign_layers(found.painted, r.setup.cam, owner, depth);
  steps::set_detail(*r.doc, r.setup, found.painted);
  const int max_size = 64;  // small, so that the plan must split
  const std::vector<steps::PatchPlan> plans = steps::plan_patches(found.painted, max_size, 2.0f);
  std::vector<int> placed(found.painted.size(), 0);
  for (const steps::PatchPlan& plan : plans) {
    EXPECT_LE(plan.frame.width, max_size);
    EXPECT_LE(plan.frame.height, max_size);
    ASSERT_FALSE(plan.members.empty());
    const int layer = found.painted[plan.members[0]].layer;
    for (uint32_t i : plan.members) {
      ++placed[i];
      EXPECT_EQ(found.painted[i].layer, layer) << "faces of two layers share a patch";
    }
  }
  size_t solid = 0;
  for (size_t i = 0; i < placed.size(); ++i) {
    if (found.painted[i].solid) {
      ++solid;
      EXPECT_EQ(placed[i], 0) << "a solid face got texels";
    } else {
      EXPECT_EQ(placed[i], 1) << "face " << found.painted[i].face;
    }
  }
  EXPECT_GT(plans.size(), 1u);
  EXPECT_LT(solid, placed.size());
}

TEST(StrokeSteps, ReprojectionMakesOneImageOfEachPlannedSizeAndEntriesMapIntoThem) {
  auto doc = open_document(kMesh);
  StepRun r = prepare(across_the_front(*doc, 10.0f));
  steps::Found found = steps::find_faces(*r.doc, r.marks, r.setup, {}, {});
  std::vector<int32_t> owner;
  std::vector<float> depth;
  steps::assign_layers(found.painted, r.setup.cam, owner, depth);
  steps::set_detail(*r.doc, r.setup, found.painted);
  const std::vector<steps::PatchPlan> plans = steps::plan_patches(found.painted, 4096, 2.0f);
  ASSERT_FALSE(plans.empty());
  steps::Reprojected images = steps::reproject(*r.doc, r.marks, renderer(), r.setup, found.painted, plans);
  ASSERT_EQ(images.images.size(), plans.size());
  EXPECT_TRUE(images.base_images.empty());  // not the eraser
  for (size_t i = 0; i < plans.size(); ++i) {
    EXPECT_EQ(images.images[i].width, plans[i].frame.width);
    EXPECT_EQ(images.images[i].height, plans[i].frame.height);
    for (uint32_t m : plans[i].members) {
      const FaceEntry e = steps::projected_entry(7, plans[i].frame, found.painted[m]);
      EXPECT_EQ(e.patch, 7u);
      for (int k = 0; k < 3; ++k) {
        EXPECT_GE(e.uv[k].x, 0.0f);
        EXPECT_LE(e.uv[k].x, 1.0f);
        EXPECT_GE(e.uv[k].y, 0.0f);
        EXPECT_LE(e.uv[k].y, 1.0f);
        EXPECT_GT(e.q[k], 0.0f);
        EXPECT_LE(e.q[k], 1.0f);
      }
    }
  }
  // The brush step paints the stroke's colour into the patches (a stroke over the model's middle
  // leaves some texel of it in some patch).
  steps::paint_brush(images, plans, r.setup, {});
  size_t red = 0;
  for (const Image& im : images.images)
    for (const Rgba8& p : im.pixels) red += p.r == 200 && p.g == 30 && p.b == 30;
  EXPECT_GT(red, 0u);
}
