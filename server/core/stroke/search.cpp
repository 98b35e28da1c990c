// Step 1, which faces (the paper's section 4.1 "smart brush"; DESIGN.md step 1): the seed faces
// under the centre line (the first one over the model; every surface under it for "under"; every
// surface the rays cross for the laser; a gesture's last faces when it continues), then a walk
// over the adjacency keeping faces on the seed's side whose projection comes within the brush's
// reach, never crossing a boundary edge. Faces crossing the near or far plane near the stroke are
// listed for refinement.
#include <algorithm>
#include <cmath>
#include <deque>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

Found find_faces(const Document& doc, FaceMarks& marks, const Setup& s, const Continuation& c,
                 const std::vector<Refinement>& refinements) {
  const StrokeOp& op = *s.op;
  const Camera& cam = s.cam;
  const glm::mat4& vp = s.vp;
  const std::span<const glm::vec2> line = s.line;
  const float reach = s.reach;
  const glm::vec2 line_lo = s.line_lo, line_hi = s.line_hi;
  const Mesh& mesh = doc.mesh();
  const Topology& topology = doc.topology();
  const DocumentOptions& options = doc.options();
  Found found;
  std::vector<PaintedFace>& painted = found.painted;
  std::vector<uint32_t>& seeds = found.seeds;
  std::vector<uint32_t>& clipped = found.clipped;
  bool& walk_front = found.walk_front;
  std::vector<uint32_t> back_seeds;  // "under": seeds facing away, walked on their own side
  if (c.continues) {
    // The last piece's faces, or their halves where this piece has refined them (a retired
    // face is no seed; records come in order, so halves of halves follow).
    std::unordered_set<uint32_t> from(c.faces->begin(), c.faces->end());
    for (const Refinement& r : refinements)
      if (from.count(r.face)) from.insert(r.first_child), from.insert(r.first_child + 1);
    for (uint32_t f : from)
      if (f < mesh.faces.size() && !doc.retired(f)) seeds.push_back(f);
    std::sort(seeds.begin(), seeds.end());  // the walk's order must not depend on the set's
  } else if (op.under) {
    // Everything under the brush: the surface under every sample of the centre line seeds
    // the walk, each on the side it shows (a cup's inside and outside alike).
    std::unordered_set<uint32_t> seen;
    for (const glm::vec2& p : centre_samples(line, op.radius))
      if (auto hit = doc.rays().first_hit(ray_through(cam, p)))
        if (const uint32_t f = doc.leaf_of(*hit).face; seen.insert(f).second) {
          ScreenTri st;
          const bool front = project_face(mesh, f, vp, cam.width, cam.height, st)
                                 ? st.front()
                                 : (!options.refine || clip_facing(mesh, f, vp));
          (front ? seeds : back_seeds).push_back(f);
        }
    if (seeds.empty()) seeds.swap(back_seeds);
  } else if (!op.laser) {
    // The smart brush starts from the first point of the centre line over the model, sampled
    // along it as "under" does: a quick flick across the model sends only points off it.
    for (const glm::vec2& p : centre_samples(line, op.radius))
      if (auto hit = doc.rays().first_hit(ray_through(cam, p))) {
        seeds.push_back(doc.leaf_of(*hit).face);
        break;
      }
  } else {
    // Laser: every surface the rays through the stroke's points cross seeds the walk.
    std::unordered_set<uint32_t> seen;
    const size_t step = std::max<size_t>(1, op.points.size() / 256);
    for (size_t i = 0; i < op.points.size(); i += step)
      for (const RayCaster::Hit& h : doc.rays().all_hits(ray_through(cam, op.points[i])))
        if (const uint32_t f = doc.leaf_of(h).face; seen.insert(f).second) seeds.push_back(f);
  }
  if (seeds.empty()) return found;
  // Normal mode keeps faces facing the viewer the way the seed does (front-facing on a closed
  // model; the visible inside of an open one, such as a cup's, works the same way).
  bool seed_front = true;
  if (c.continues) {
    seed_front = c.seed_front;
  } else if (op.under) {
    ScreenTri st;
    seed_front = project_face(mesh, seeds[0], vp, cam.width, cam.height, st)
                     ? st.front()
                     : (!options.refine || clip_facing(mesh, seeds[0], vp));
  } else if (!op.laser) {
    ScreenTri st;
    if (project_face(mesh, seeds[0], vp, cam.width, cam.height, st))
      seed_front = st.front();
    else if (options.refine)
      seed_front = clip_facing(mesh, seeds[0], vp);
  }
  auto walk = [&](const std::vector<uint32_t>& from, bool front) {
    const uint32_t cur = marks.next();
    std::deque<uint32_t> queue;
    for (uint32_t seed : from)
      if (marks.stamp[seed] != cur) marks.stamp[seed] = cur, queue.push_back(seed);
    while (!queue.empty()) {
      const uint32_t f = queue.front();
      queue.pop_front();
      ScreenTri st;
      if (!project_face(mesh, f, vp, cam.width, cam.height, st)) {
        // Reaching behind the eye (or past the far plane): its part inside the view may be
        // under the brush; refinement splits it there.
        glm::vec2 lo, hi;
        if (options.refine && clipped_box(mesh, f, vp, cam.width, cam.height, lo, hi) && lo.x <= line_hi.x &&
            hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y &&
            (op.laser || clip_facing(mesh, f, vp) == front))
          clipped.push_back(f);
        continue;
      }
      if (std::abs(st.area2) < 1e-6f) continue;  // edge-on or degenerate: nothing to paint
      if (!op.laser && st.front() != front) continue;
      if (!triangle_within(st.s, line, reach)) continue;
      if (painted.empty()) walk_front = front;
      painted.push_back({f, st});
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology.neighbour(f, k);
        if (n != kNoFace && marks.stamp[n] != cur) marks.stamp[n] = cur, queue.push_back(n);
      }
    }
  };
  walk(seeds, seed_front);
  if (!back_seeds.empty()) walk(back_seeds, !seed_front);
  return found;
}

}  // namespace chameleon::stroke_steps
