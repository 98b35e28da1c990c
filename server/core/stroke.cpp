// The stroke (the paper's section 4.1; DESIGN.md steps 1-4).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"
#include <deque>
#include "camera.h"
#include "raycast.h"

namespace chameleon {

namespace {
// Painting in place (DocumentOptions::paint_in_place): a face keeps its texels while its patch
// samples it at least one texel per pixel here and at most this many times the texels its
// detail needs (more would hold surplus the detail rule does not ask for: re-projection sheds it).
constexpr double kInPlaceSurplus = 2.0;
// Only faces whose detail asks for at least this many texels per square pixel here (twice the
// stroke's own density along each axis): finer detail than the stroke paints, which
// re-projection would have to resample at that density. Others are re-projected at the
// stroke's density, where they share boxes and gutters with their neighbours.
constexpr double kInPlaceDetail = 4.0;
// Re-projection's gutter: a neighbour whose detail asks for more than this many times the
// patch's density along either of its axes is not drawn into it (see `finer` in step 2c).
constexpr float kFinerNeighbour = 2.0f;

// The projective map from a face's texels in its patch (texel units; centres at i + 0.5) to the
// screen of a camera that sees it as `st`: (u q, v q, q) and (x w, y w, w) are both linear over
// the face, so texel (x, y, 1) -> screen (homogeneous) is one 3x3 matrix, S U^-1.
bool texel_to_screen(const FaceEntry& e, glm::vec2 size, const ScreenTri& st, glm::dmat3& H) {
  glm::dmat3 U(1.0), S(1.0);
  for (int k = 0; k < 3; ++k) {
    if (!(e.q[k] > 0.0f) || !(st.w[k] > 0.0f)) return false;
    const glm::dvec2 t = glm::dvec2(e.uv[k]) * glm::dvec2(size);
    U[k] = glm::dvec3(t * double(e.q[k]), double(e.q[k]));
    S[k] = glm::dvec3(glm::dvec2(st.s[k]) * double(st.w[k]), double(st.w[k]));
  }
  const double det = glm::determinant(U);
  if (!std::isfinite(det) || std::abs(det) < 1e-12) return false;
  H = S * glm::inverse(U);
  return true;
}

// How the texels stretch under the face on the screen: over its corners, the least and the
// most texels per pixel along any direction, and the most texels per square pixel.
struct Stretch {
  double least = 1e30, most = 0, area = 0;
};
bool texel_stretch(const glm::dmat3& H, const ScreenTri& st, Stretch& out) {
  const glm::dmat3 T = glm::inverse(H);  // screen -> texel
  for (int k = 0; k < 3; ++k) {
    const glm::dvec3 h = T * glm::dvec3(glm::dvec2(st.s[k]), 1.0);
    if (!(h.z > 0.0) || !std::isfinite(h.z)) return false;
    const glm::dvec2 t(h.x / h.z, h.y / h.z);
    const glm::dvec2 jx = (glm::dvec2(T[0].x, T[0].y) - t * T[0].z) / h.z;
    const glm::dvec2 jy = (glm::dvec2(T[1].x, T[1].y) - t * T[1].z) / h.z;
    const double a = glm::dot(jx, jx), b = glm::dot(jx, jy), c = glm::dot(jy, jy);
    const double mid = 0.5 * (a + c), r = std::sqrt(0.25 * (a - c) * (a - c) + b * b);
    out.least = std::min(out.least, std::sqrt(std::max(0.0, mid - r)));
    out.most = std::max(out.most, std::sqrt(mid + r));
    out.area = std::max(out.area, std::abs(jx.x * jy.y - jx.y * jy.x));
  }
  return std::isfinite(out.most) && out.most > 0.0;
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// Stroke (paper 4.1; DESIGN.md steps 1-4).

std::optional<OpError> Document::apply_stroke(const StrokeOp& op, Delta& d) {
  if (std::string why = camera_problem(op.camera); !why.empty()) return OpError{"bad_camera", why};
  if (op.points.empty() || op.points.size() > kMaxStrokePoints)
    return OpError{"bad_value", "a stroke needs 1.." + std::to_string(kMaxStrokePoints) + " points"};
  if (!(op.radius > 0.0f) || op.radius > kMaxRadius)
    return OpError{"bad_value", "radius must be > 0 and <= 4096"};
  if (!(op.opacity >= 0.0f && op.opacity <= 1.0f)) return OpError{"bad_value", "opacity must be in 0..1"};
  for (const glm::vec2& p : op.points)
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) return OpError{"bad_value", "stroke points must be finite"};
  if (!op.pressure.empty() && op.pressure.size() != op.points.size())
    return OpError{"bad_value", "pressure needs one value per point"};
  for (float v : op.pressure)
    if (!(v >= 0.0f && v <= 1.0f)) return OpError{"bad_value", "pressure must be in 0..1"};
  // The brush as painted (pen pressure scales radius and / or opacity per point).
  BrushPiece brush{op.points, op.radius, op.hardness, {}, {}};
  if (!op.pressure.empty()) {
    if (op.pressure_drives & StrokeOp::kPressureSize) brush.rscale = op.pressure;
    if (op.pressure_drives & StrokeOp::kPressureOpacity) brush.oscale = op.pressure;
  }
  // The eraser's base (StrokeOp::erase): the imported look face by face, or one colour.
  const bool erase_flat = op.erase && dunked();
  const bool erase_imported = op.erase && !dunked();

  const Camera& cam = op.camera;
  const glm::mat4 vp = cam.proj * cam.view;
  const std::span<const glm::vec2> line(op.points);
  auto t = Clock::now();

  // 1. Painted faces: walk the adjacency from the seed face(s), keeping faces whose projection
  //    comes within the radius of the stroke, never crossing a boundary edge.
  struct Painted {
    uint32_t face;
    ScreenTri st;
    Detail detail{};
    bool grazing = false;
    bool solid = false;  // wholly under the opaque core: one colour, a 1x1 patch
    int layer = 0;
  };
  std::vector<Painted> painted;
  std::vector<uint32_t> seeds, clipped;  // clipped: faces near the stroke crossing the near or far plane
  bool walk_front = true;  // which side the walk kept (a gesture's later pieces keep it too)
  const float reach = op.radius + 1.0f;  // the brush's anti-aliased rim reaches one pixel out
  glm::vec2 line_lo(1e30f), line_hi(-1e30f);
  for (const glm::vec2& p : op.points) line_lo = glm::min(line_lo, p - reach), line_hi = glm::max(line_hi, p + reach);
  // A later piece of a gesture from the same view continues the surface the gesture is on: its
  // walk starts from what the last piece painted (the faces under the point where that piece
  // ended and this one begins), not from whatever its own first point hits.
  Gesture* gesture = nullptr;
  if (op.gesture) {
    auto it = gestures_.find(op.gesture);
    if (it != gestures_.end() && it->second.user == d.user) gesture = &it->second;
  }
  const bool same_view = gesture && gesture->laser == op.laser && gesture->camera.view == cam.view &&
                         gesture->camera.proj == cam.proj && gesture->camera.width == cam.width &&
                         gesture->camera.height == cam.height;
  const bool continues = same_view && !gesture->faces.empty() && !op.laser && !op.under;
  auto search = [&]() {
    seeds.clear();
    painted.clear();
    clipped.clear();
    std::vector<uint32_t> back_seeds;  // "under": seeds facing away, walked on their own side
    if (continues) {
      // The last piece's faces, or their halves where this piece has refined them (a retired
      // face is no seed; records come in order, so halves of halves follow).
      std::unordered_set<uint32_t> from(gesture->faces.begin(), gesture->faces.end());
      for (const Refinement& r : d.refinements)
        if (from.count(r.face)) from.insert(r.first_child), from.insert(r.first_child + 1);
      for (uint32_t f : from)
        if (f < mesh_.faces.size() && !retired(f)) seeds.push_back(f);
      std::sort(seeds.begin(), seeds.end());  // the walk's order must not depend on the set's
    } else if (op.under) {
      // Everything under the brush: the surface under every sample of the centre line seeds
      // the walk, each on the side it shows (a cup's inside and outside alike).
      std::unordered_set<uint32_t> seen;
      for (const glm::vec2& p : centre_samples(line, op.radius))
        if (auto hit = rays_->first_hit(ray_through(cam, p)))
          if (const uint32_t f = leaf_of(*hit).face; seen.insert(f).second) {
            ScreenTri st;
            const bool front = project_face(mesh_, f, vp, cam.width, cam.height, st)
                                   ? st.front()
                                   : (!options_.refine || clip_facing(mesh_, f, vp));
            (front ? seeds : back_seeds).push_back(f);
          }
      if (seeds.empty()) seeds.swap(back_seeds);
    } else if (!op.laser) {
      // The smart brush starts from the first point of the centre line over the model, sampled
      // along it as "under" does: a quick flick across the model sends only points off it.
      for (const glm::vec2& p : centre_samples(line, op.radius))
        if (auto hit = rays_->first_hit(ray_through(cam, p))) {
          seeds.push_back(leaf_of(*hit).face);
          break;
        }
    } else {
      // Laser: every surface the rays through the stroke's points cross seeds the walk.
      std::unordered_set<uint32_t> seen;
      const size_t step = std::max<size_t>(1, op.points.size() / 256);
      for (size_t i = 0; i < op.points.size(); i += step)
        for (const RayCaster::Hit& h : rays_->all_hits(ray_through(cam, op.points[i])))
          if (const uint32_t f = leaf_of(h).face; seen.insert(f).second) seeds.push_back(f);
    }
    if (seeds.empty()) return;
    // Normal mode keeps faces facing the viewer the way the seed does (front-facing on a closed
    // model; the visible inside of an open one, such as a cup's, works the same way).
    bool seed_front = true;
    if (continues) {
      seed_front = gesture->seed_front;
    } else if (op.under) {
      ScreenTri st;
      seed_front = project_face(mesh_, seeds[0], vp, cam.width, cam.height, st)
                       ? st.front()
                       : (!options_.refine || clip_facing(mesh_, seeds[0], vp));
    } else if (!op.laser) {
      ScreenTri st;
      if (project_face(mesh_, seeds[0], vp, cam.width, cam.height, st)) seed_front = st.front();
      else if (options_.refine) seed_front = clip_facing(mesh_, seeds[0], vp);
    }
    auto walk = [&](const std::vector<uint32_t>& from, bool front) {
      const uint32_t cur = next_stamp();
      std::deque<uint32_t> queue;
      for (uint32_t s : from)
        if (stamp_[s] != cur) stamp_[s] = cur, queue.push_back(s);
      while (!queue.empty()) {
        const uint32_t f = queue.front();
        queue.pop_front();
        ScreenTri st;
        if (!project_face(mesh_, f, vp, cam.width, cam.height, st)) {
          // Reaching behind the eye (or past the far plane): its part inside the view may be
          // under the brush; refinement splits it there.
          glm::vec2 lo, hi;
          if (options_.refine && clipped_box(mesh_, f, vp, cam.width, cam.height, lo, hi) &&
              lo.x <= line_hi.x && hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y &&
              (op.laser || clip_facing(mesh_, f, vp) == front))
            clipped.push_back(f);
          continue;
        }
        if (std::abs(st.area2) < 1e-6f) continue;  // edge-on or degenerate: nothing to paint
        if (!op.laser && st.front() != front) continue;
        if (!triangle_within(st.s, line, reach)) continue;
        if (painted.empty()) walk_front = front;
        painted.push_back({f, st});
        for (int k = 0; k < 3; ++k) {
          const uint32_t n = topology_.neighbour(f, k);
          if (n != kNoFace && stamp_[n] != cur) stamp_[n] = cur, queue.push_back(n);
        }
      }
    };
    walk(seeds, seed_front);
    if (!back_seeds.empty()) walk(back_seeds, !seed_front);
  };
  search();
  if (seeds.empty()) return OpError{"off_model", "the stroke's centre line does not pass over the model"};
  // 1b. Refinement (the paper's future work, "subdividing big faces"): a face much larger on the
  //     screen than the part of it the stroke needs, or one crossing the near or far plane, is
  //     halved (longest edge first) and the search runs again on the halves, until every face
  //     painted is about the stroke's size or the budget is spent. The new patch then covers what
  //     the stroke paints, not the whole face.
  if (options_.refine) {
    size_t budget = options_.refine_budget;
    // The brush's footprint on the screen, px²: the capsule swept along the line.
    double footprint = 3.14159265 * double(reach) * double(reach);
    for (size_t i = 1; i < op.points.size(); ++i)
      footprint += 2.0 * double(reach) * double(glm::length(op.points[i] - op.points[i - 1]));
    for (int round = 0; round < 40; ++round) {
      std::vector<uint32_t> big = clipped;
      for (const Painted& p : painted) {
        // Most faces are small on the screen: too small to need refining at any density.
        const double px = 0.5 * std::abs(double(p.st.area2));
        if (px * double(kMaxDensity) * double(kMaxDensity) <= options_.refine_min_texels) continue;
        // Texels a patch of the face needs at its detail in this view (one per pixel at least).
        glm::vec2 dens(1.0f);
        // The eraser's patch keeps the imported texture's detail too (below).
        const Detail kept = erase_imported ? intersect(entries_[p.face].detail, import_entries_[p.face].detail)
                                           : entries_[p.face].detail;
        if (!kept.empty()) {
          const glm::vec2 sd = screen_density(kept, screen_edges(p.st));
          if (sd.x > 0.0f) dens = glm::clamp(sd, glm::vec2(1.0f), glm::vec2(kMaxDensity));
        }
        const double per_px = double(dens.x) * double(dens.y);
        const double texels = px * per_px;
        if (texels <= options_.refine_min_texels) continue;
        glm::vec2 lo = glm::min(glm::min(p.st.s[0], p.st.s[1]), p.st.s[2]), hi = glm::max(glm::max(p.st.s[0], p.st.s[1]), p.st.s[2]);
        lo = glm::max(lo, line_lo), hi = glm::min(hi, line_hi);
        // What the stroke can paint of it: its part of the stroke's box, and no more than the
        // brush's whole footprint (a capsule along the line).
        const double part = double(std::max(0.0f, hi.x - lo.x)) * double(std::max(0.0f, hi.y - lo.y));
        const double need = std::max(16.0 * 16.0, std::min(part, footprint)) * per_px;
        if (texels > options_.refine_ratio * need) big.push_back(p.face);
      }
      if (big.empty()) break;
      const size_t before = d.refinements.size();
      for (uint32_t f : big)
        if (!retired(f) && !bisect_lepp(f, d, budget, 0)) break;
      if (d.refinements.size() == before) break;
      search();
    }
  }
  if (painted.empty()) return OpError{"off_model", "the stroke does not touch any paintable face"};
  d.times.face_search = ms_since(t);
  t = Clock::now();

  // 2a. Layers: faces whose projections overlap may not share texels (DESIGN.md "Overlap").
  //     Peel by depth at pixel centres: a face joins the current layer only if no other remaining
  //     face is nearer at any pixel it covers.
  {
    std::vector<uint32_t> remaining(painted.size());
    for (uint32_t i = 0; i < remaining.size(); ++i) remaining[i] = i;
    int layer = 0;
    // Scratch kept across operations: a fresh full-view buffer per stroke costs page faults.
    std::vector<int32_t>& owner = layer_owner_;
    std::vector<float>& depth = layer_depth_;
    std::vector<uint8_t> loses(painted.size(), 0);
    while (!remaining.empty()) {
      glm::vec2 lo(1e30f), hi(-1e30f);
      for (uint32_t i : remaining)
        for (const glm::vec2& s : painted[i].st.s) lo = glm::min(lo, s), hi = glm::max(hi, s);
      const int bx0 = std::max(0, int(std::floor(lo.x))), by0 = std::max(0, int(std::floor(lo.y)));
      const int bx1 = std::min(cam.width, int(std::ceil(hi.x))), by1 = std::min(cam.height, int(std::ceil(hi.y)));
      const int bw = std::max(0, bx1 - bx0), bh = std::max(0, by1 - by0);
      if (layer == kMaxLayers - 1 || bw == 0 || bh == 0) {
        for (uint32_t i : remaining) painted[i].layer = layer;
        break;
      }
      owner.assign(size_t(bw) * size_t(bh), -1);
      depth.assign(size_t(bw) * size_t(bh), 0.0f);
      for (uint32_t i : remaining) loses[i] = 0;
      for (uint32_t i : remaining) {
        const ScreenTri& st = painted[i].st;
        const glm::vec2 tlo = glm::min(glm::min(st.s[0], st.s[1]), st.s[2]);
        const glm::vec2 thi = glm::max(glm::max(st.s[0], st.s[1]), st.s[2]);
        const int x0 = std::max(bx0, int(std::floor(tlo.x))), x1 = std::min(bx1 - 1, int(std::ceil(thi.x)));
        const int y0 = std::max(by0, int(std::floor(tlo.y))), y1 = std::min(by1 - 1, int(std::ceil(thi.y)));
        const float inv_area = 1.0f / st.area2;
        for (int y = y0; y <= y1; ++y)
          for (int x = x0; x <= x1; ++x) {
            const glm::vec2 p(float(x) + 0.5f, float(y) + 0.5f);
            auto edge = [&](int a, int b) {
              const glm::vec2 u = st.s[b] - st.s[a], v = p - st.s[a];
              return (u.x * v.y - u.y * v.x) * inv_area;
            };
            const float b0 = edge(1, 2), b1 = edge(2, 0), b2 = edge(0, 1);
            if (b0 < 0 || b1 < 0 || b2 < 0) continue;
            // View depth at the pixel: 1/w interpolates linearly on the screen.
            const float w = 1.0f / (b0 / st.w[0] + b1 / st.w[1] + b2 / st.w[2]);
            const size_t k = size_t(y - by0) * size_t(bw) + size_t(x - bx0);
            if (owner[k] < 0) {
              owner[k] = int32_t(i), depth[k] = w;
            } else if (w < depth[k] * (1.0f - 1e-3f)) {
              loses[uint32_t(owner[k])] = 1;
              owner[k] = int32_t(i), depth[k] = w;
            } else if (w > depth[k] * (1.0f + 1e-3f)) {
              loses[i] = 1;
            }
          }
      }
      std::vector<uint32_t> next;
      bool progress = false;
      for (uint32_t i : remaining) {
        if (loses[i]) next.push_back(i);
        else painted[i].layer = layer, progress = true;
      }
      if (!progress) {  // faces that interpenetrate: give one its own layer and go on
        painted[next.front()].layer = layer;
        next.erase(next.begin());
      }
      remaining.swap(next);
      ++layer;
    }
  }

  // 2b. Density (detail.h): each face's detail requirement is raised by what this stroke paints
  //     on it (one texel per pixel; nothing for a face wholly under the opaque core, which is one
  //     colour afterwards, and nothing at opacity 0), and a new patch samples each face at least
  //     as densely as that requirement asks, along screen x and y. The requirement, not the
  //     density a patch happened to get, is what later patches must keep, so nothing compounds.
  //     Faces of very different density go to different patches (by power of two).
  // The opaque core: full coverage (inside the hardness falloff and the anti-aliased edge).
  // With pen pressure the radius and opacity vary along the stroke: no face is taken as solid.
  const float core = op.pressure.empty() ? std::min(op.radius - 1.0f, op.hardness * op.radius) : 0.0f;
  for (Painted& p : painted) {
    const glm::mat2 S = screen_edges(p.st);
    Detail k = entries_[p.face].detail;
    if (op.opacity > 0.0f) {
      if (op.opacity >= 1.0f && core > 0.0f && inside_core(p.st, line, core)) {
        // One colour afterwards; the eraser's face is its imported entry again, at its density.
        k = erase_imported ? import_entries_[p.face].detail : Detail{}, p.solid = true;
      } else {
        k = intersect(k, metric_of(S));
        // Erased texels show the imported texture: its density counts as painted there.
        if (erase_imported) k = intersect(k, import_entries_[p.face].detail);
      }
    }
    p.detail = k;
    p.grazing = grazing(p.st);
  }
  // Each patch is a box in a frame of its own: rotated on the screen to whichever of a few
  // angles needs the fewest texels (a diagonal sliver, or faces foreshortened along a diagonal,
  // would waste most of a screen-aligned box), then sampled along the frame's axes at the least
  // density that keeps every member's detail (screen_density in that frame), never below one
  // texel per pixel (the brush's own detail) and at most kMaxDensity.
  auto member_density = [&](const Painted& p, const glm::mat2& R) {
    if (p.grazing || p.detail.empty()) return glm::vec2(1.0f);
    const glm::vec2 dens = screen_density(p.detail, R * screen_edges(p.st));
    if (dens.x < 0.0f) return glm::vec2(1.0f);
    return glm::clamp(dens, glm::vec2(1.0f), glm::vec2(kMaxDensity));
  };
  // 2b'. Painting in place (DocumentOptions::paint_in_place): a face whose patch already samples
  //      it densely enough in this view (at least one texel per pixel in every direction, so
  //      the brush keeps its detail) and not wastefully (at most kInPlaceSurplus times the
  //      texels its detail needs) keeps its own texels: they are copied, exactly, into the
  //      stroke's new patch and the brush is drawn on them through the face's own mapping (step
  //      3). Nothing is resampled, so detail painted closer survives any number of later strokes
  //      over it; copying costs a fraction of rendering and resampling. The other faces are
  //      re-projected. The eraser of an imported texture re-renders its base, so it is always
  //      re-projected.
  const int max_size = options_.max_patch_size;
  auto keeps_own_texels = [&](const Painted& p) {
    if (p.grazing || p.solid) return false;
    const FaceEntry& e = entries_[p.face];
    const auto it = patches_.find(e.patch);
    if (it == patches_.end() || !it->second) return false;
    const Image& im = it->second->image;
    if (size_t(im.width) * size_t(im.height) <= 1) return false;  // one colour: nothing to keep
    const glm::vec2 size(float(im.width), float(im.height));
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (const glm::vec2& uv : e.uv) lo = glm::min(lo, uv * size), hi = glm::max(hi, uv * size);
    if (hi.x - lo.x > float(max_size / 2) || hi.y - lo.y > float(max_size / 2)) return false;
    glm::dmat3 H;
    Stretch sg;
    if (!texel_to_screen(e, size, p.st, H) || !texel_stretch(H, p.st, sg)) return false;
    const glm::vec2 need = member_density(p, glm::mat2(1.0f));
    const double needed = double(need.x) * double(need.y);
    return needed >= kInPlaceDetail && sg.least >= 0.999 && sg.area <= kInPlaceSurplus * needed;
  };
  std::vector<Painted> in_place;
  if (options_.paint_in_place && !erase_imported) {
    std::vector<Painted> rest;
    rest.reserve(painted.size());
    for (Painted& p : painted) (keeps_own_texels(p) ? in_place : rest).push_back(std::move(p));
    painted.swap(rest);
  }
  const float gutter = float(options_.gutter);
  struct Framed {
    PatchFrame frame;
    glm::vec2 s{1.0f};
    double texels = 0;
  };
  // dens (indexed like painted), when given, holds each member's density in this frame already.
  auto frame_at = [&](const std::vector<uint32_t>& members, float angle, const glm::vec2* dens = nullptr) {
    Framed f;
    f.frame.ax = {std::cos(angle), std::sin(angle)};
    const glm::vec2 ay = f.frame.ay();
    const glm::mat2 R(f.frame.ax.x, ay.x, f.frame.ax.y, ay.y);  // rows ax, ay
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (uint32_t i : members) {
      for (const glm::vec2& c : painted[i].st.s) {
        const glm::vec2 u = R * c;
        lo = glm::min(lo, u), hi = glm::max(hi, u);
      }
      f.s = glm::max(f.s, dens ? dens[i] : member_density(painted[i], R));
    }
    // Densities in steps of 1/8 and boxes on the lattice of texel centres (k + 1/2) / s of
    // their frame: patches of the same density from the same camera and frame angle share one
    // texel grid, so re-projecting a patch from the camera it was made from copies its texels
    // instead of resampling them (repeated strokes from one view lose nothing).
    f.s = glm::ceil(f.s * 8.0f - 1e-3f) / 8.0f;
    const glm::vec2 pad = gutter / f.s;
    f.frame.x0 = std::floor((lo.x - pad.x) * f.s.x) / f.s.x, f.frame.y0 = std::floor((lo.y - pad.y) * f.s.y) / f.s.y;
    f.frame.x1 = std::ceil((hi.x + pad.x) * f.s.x) / f.s.x, f.frame.y1 = std::ceil((hi.y + pad.y) * f.s.y) / f.s.y;
    f.texels = double(f.frame.x1 - f.frame.x0) * f.s.x * double(f.frame.y1 - f.frame.y0) * f.s.y;
    return f;
  };
  auto best_frame = [&](const std::vector<uint32_t>& members) {
    Framed best = frame_at(members, 0.0f);
    std::vector<float> angles;
    if (members.size() <= 16) {
      for (int k = 1; k < 12; ++k) angles.push_back(float(k) * 3.14159265f / 24.0f);
      for (uint32_t i : members) {  // along the faces' own edges
        const ScreenTri& st = painted[i].st;
        for (int k = 0; k < 3 && members.size() <= 4; ++k) {
          const glm::vec2 e = st.s[(k + 1) % 3] - st.s[k];
          angles.push_back(std::atan2(e.y, e.x));
        }
      }
    } else {
      // Many faces: the stroke's own direction (principal axis of the face centres) and the
      // diagonals; the box of a curve of small faces follows the curve, not the faces.
      glm::vec2 mean(0.0f);
      for (uint32_t i : members) mean += (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f;
      mean /= float(members.size());
      float sxx = 0, sxy = 0, syy = 0;
      for (uint32_t i : members) {
        const glm::vec2 c = (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f - mean;
        sxx += c.x * c.x, sxy += c.x * c.y, syy += c.y * c.y;
      }
      const float axis = 0.5f * std::atan2(2.0f * sxy, sxx - syy);
      angles = {axis, 3.14159265f / 4.0f, -3.14159265f / 4.0f};
    }
    for (float ang : angles) {
      Framed f = frame_at(members, ang);
      // A rotated frame resamples the pixel grid: take it only for a real saving.
      if (f.texels < 0.85 * best.texels) best = f;
    }
    return best;
  };
  // What a patch costs: its texels, plus a fixed price for being one more patch (one more render,
  // readback, PNG, upload and atlas slot; on llvmpipe a small render costs what ~2k texels do).
  constexpr double kPatchCost = 1024.0;
  auto cost = [&](const Framed& f) { return f.texels + kPatchCost; };
  // Boxes: a group's faces are split into the boxes that cost least in all, by the cheapest
  // tree of halvings (each box halved across its longer side, recursively, and a box kept whole
  // wherever that costs less than the best of its halves), evaluated in the group's frame. A box
  // over the size limit is always halved (rather than lowering the density). Every node of the
  // tree is evaluated, not only while halving pays at once: a few dense faces scattered along a
  // stroke (faces seen edge-on here that were painted face-on, closer) end in small boxes of
  // their own instead of setting the density of one box over the whole stroke (that was a
  // 2055 x 864 patch at 16 texels a pixel for 30 such faces late in a long session).
  struct BoxSplit {
    double cost = 0;
    std::vector<std::vector<uint32_t>> leaves;
  };
  std::vector<glm::vec2> dens(painted.size());
  auto partition = [&](const std::vector<uint32_t>& members, float angle) {
    PatchFrame probe;
    probe.ax = {std::cos(angle), std::sin(angle)};
    const glm::vec2 ay = probe.ay();
    const glm::mat2 R(probe.ax.x, ay.x, probe.ax.y, ay.y);
    for (uint32_t i : members) dens[i] = member_density(painted[i], R);
    BoxSplit out;
    auto node = [&](auto&& self, std::vector<uint32_t> m, int depth) -> double {
      const Framed f = frame_at(m, angle, dens.data());
      const float bw = f.frame.x1 - f.frame.x0, bh = f.frame.y1 - f.frame.y0;
      float face_area = 0;
      for (uint32_t i : m) face_area += std::abs(painted[i].st.area2) * 0.5f;
      const bool too_big = bw * f.s.x > float(max_size) || bh * f.s.y > float(max_size);
      const bool wasteful = bw * bh > kMaxBoxWaste * face_area;
      // Halves cost at least two patches' fixed price: a box cheaper than that stays whole.
      if (m.size() <= 1 || (!too_big && (!wasteful || cost(f) <= 2.0 * kPatchCost)) || depth >= 32) {
        out.leaves.push_back(std::move(m));
        return cost(f);
      }
      const glm::vec2 axis = bw >= bh ? f.frame.ax : f.frame.ay();
      auto key = [&](uint32_t i) {
        const ScreenTri& st = painted[i].st;
        return glm::dot(st.s[0] + st.s[1] + st.s[2], axis);
      };
      std::sort(m.begin(), m.end(), [&](uint32_t x, uint32_t y) { return key(x) < key(y); });
      const size_t at = out.leaves.size(), half = m.size() / 2;
      const double halves = self(self, std::vector<uint32_t>(m.begin(), m.begin() + ptrdiff_t(half)), depth + 1) +
                            self(self, std::vector<uint32_t>(m.begin() + ptrdiff_t(half), m.end()), depth + 1);
      if (too_big || halves < cost(f)) return halves;
      out.leaves.resize(at);  // whole is cheaper: drop what the halves added
      out.leaves.push_back(std::move(m));
      return cost(f);
    };
    out.cost = node(node, members, 0);
    return out;
  };
  auto angle_of = [](const Framed& f) { return std::atan2(f.frame.ax.y, f.frame.ax.x); };
  struct Group {
    std::vector<uint32_t> members;  // indices into painted
    float angle = 0;
    BoxSplit split;
  };
  auto make_group = [&](std::vector<uint32_t> members) {
    Group g;
    g.members = std::move(members);
    g.angle = angle_of(best_frame(g.members));
    g.split = partition(g.members, g.angle);
    return g;
  };
  // Layers first (faces that overlap on screen never share a patch), then density levels in
  // half powers of two (a patch samples all its faces at its densest member's density, so a
  // coarser member pays at most sqrt(2) per axis); neighbouring levels merge back together
  // whenever their boxes together cost less than apart.
  std::map<std::pair<int, int>, std::vector<uint32_t>> by_key;
  for (uint32_t i = 0; i < painted.size(); ++i) {
    if (painted[i].solid) continue;  // no texels of its own (below)
    const glm::vec2 d0 = member_density(painted[i], glm::mat2(1.0f));
    const int level = int(std::ceil(2.0f * std::log2(std::max(d0.x, d0.y)) - 1e-4f));
    by_key[{painted[i].layer, level}].push_back(i);
  }
  std::vector<std::pair<int, Group>> row;  // (layer, group) in key order
  for (auto& [key, members] : by_key) row.emplace_back(key.first, make_group(std::move(members)));
  // The leftmost pair that pays merges first; pairs left of it were weighed already and stay as
  // they are, so only the merged group's left neighbour is weighed again.
  for (size_t i = 0; i + 1 < row.size();) {
    if (row[i].first != row[i + 1].first) {
      ++i;
      continue;
    }
    std::vector<uint32_t> both = row[i].second.members;
    both.insert(both.end(), row[i + 1].second.members.begin(), row[i + 1].second.members.end());
    Group g = make_group(std::move(both));
    if (g.split.cost < row[i].second.split.cost + row[i + 1].second.split.cost) {
      row[i].second = std::move(g);
      row.erase(row.begin() + ptrdiff_t(i) + 1);
      if (i > 0) --i;
    } else {
      ++i;
    }
  }
  // Each box then takes whichever frame angle needs the fewest texels for its own faces.
  struct Planned {
    std::vector<uint32_t> members;
    PatchFrame frame;
  };
  std::vector<Planned> plans;
  for (auto& [layer, g] : row)
    for (std::vector<uint32_t>& leaf : g.split.leaves) {
      Framed f = frame_at(leaf, g.angle);
      const Framed b = best_frame(leaf);
      auto fits = [&](const Framed& x) {
        return (x.frame.x1 - x.frame.x0) * x.s.x <= float(max_size) && (x.frame.y1 - x.frame.y0) * x.s.y <= float(max_size);
      };
      if (cost(b) < cost(f) && fits(b)) f = b;
      PatchFrame fr = f.frame;
      // A single face larger than the limit keeps the limit (it cannot be split without re-meshing).
      fr.width = std::clamp(int(std::lround((fr.x1 - fr.x0) * f.s.x)), 1, max_size);
      fr.height = std::clamp(int(std::lround((fr.y1 - fr.y0) * f.s.y)), 1, max_size);
      plans.push_back({std::move(leaf), fr});
    }
  d.times.patch_allocation = ms_since(t);

  // A neighbour across a seam of one texture (the same patch, other UVs along the shared edge:
  // an imported texture's island border) shows other texels there: in the gutter they would
  // bleed into the face's edge pixels, which showed the face's own island before. Such gutters
  // are dilated from the face's own texels.
  auto uv_seam = [&](uint32_t f, int k, uint32_t n) {
    const FaceEntry& a = entries_[f];
    const FaceEntry& b = entries_[n];
    if (a.patch != b.patch) return false;
    const glm::uvec3& wf = topology_.welded_face(f);
    const glm::uvec3& wn = topology_.welded_face(n);
    for (int c : {k, (k + 1) % 3}) {
      int m = -1;
      for (int j = 0; j < 3; ++j)
        if (wn[j] == wf[c]) m = j;
      if (m < 0) return true;
      if (glm::any(glm::greaterThan(glm::abs(a.uv[size_t(c)] - b.uv[size_t(m)]), glm::vec2(1e-5f))))
        return true;
    }
    return false;
  };

  // 2c. Re-projection: render what the faces look like now, unlit, from the stroke's camera into
  //     each patch (paper 4.1 "bright light rendering"), with one ring of neighbours underneath
  //     so that the gutter holds real colour.
  double brush_ms = 0;
  t = Clock::now();
  std::vector<RenderRequest> reqs(plans.size());
  // The eraser renders the same boxes a second time from the faces' imported entries.
  std::vector<RenderRequest> base_reqs(erase_imported ? plans.size() : 0);
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const Planned& plan = plans[pi];
    const PatchFrame& fr = plan.frame;
    const glm::mat4 M = frame_projection(fr, cam.width, cam.height);
    RenderRequest& req = reqs[pi];
    req.view = cam.view;
    req.proj = M * cam.proj;
    req.width = fr.width;
    req.height = fr.height;
    req.depth_test = false;
    req.resample = true;
    std::unordered_map<PatchId, size_t> ring_batch, face_batch, base_ring_batch, base_face_batch;
    std::vector<RenderBatch> ring, own, base_ring, base_own;
    auto add_entry = [&](std::unordered_map<PatchId, size_t>& idx, std::vector<RenderBatch>& list, uint32_t f,
                         const FaceEntry& e) {
      auto [it, fresh] = idx.try_emplace(e.patch, list.size());
      if (fresh) list.push_back({patches_.at(e.patch), {}});
      append_corners(list[it->second].corners, mesh_, f, e);
    };
    // A face (or, ring = true, a neighbour for the gutter), from its entry now and, for the
    // eraser, from its imported entry.
    auto add = [&](bool is_ring, uint32_t f) {
      add_entry(is_ring ? ring_batch : face_batch, is_ring ? ring : own, f, entries_[f]);
      if (erase_imported)
        add_entry(is_ring ? base_ring_batch : base_face_batch, is_ring ? base_ring : base_own, f, import_entries_[f]);
    };
    const uint32_t ring_stamp = next_stamp();
    for (uint32_t i : plan.members) stamp_[painted[i].face] = ring_stamp;
    const glm::vec2 fay = fr.ay();
    const glm::mat2 R(fr.ax.x, fay.x, fr.ax.y, fay.y);  // rows ax, ay: screen -> this frame
    // A neighbour whose detail is finer than this patch samples (a thin line painted close up,
    // beside faces painted from far away) would be averaged into the gutter's coarse texels,
    // and the face's filtering would pull that average over its own edge: a faded copy of the
    // detail, a texel wide, beside it (and compounding with every re-projection from a new
    // view). Such gutters are dilated from the face's own texels too.
    auto finer = [&](uint32_t n, const ScreenTri& st) {
      const Detail& k = entries_[n].detail;
      if (k.empty()) return false;
      const glm::vec2 need = screen_density(k, R * screen_edges(st));
      return need.x > kFinerNeighbour * fr.sx() || need.y > kFinerNeighbour * fr.sy();
    };
    for (uint32_t i : plan.members) {
      const uint32_t f = painted[i].face;
      add(false, f);
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.raw_neighbour(f, k);
        if (n == kNoFace || stamp_[n] == ring_stamp) continue;
        stamp_[n] = ring_stamp;
        // A neighbour turned the other way (across a silhouette) would put the far side's colour
        // into the gutter, and the face's silhouette pixels would change where nothing was
        // painted: such gutters are dilated from the face's own texels instead.
        ScreenTri st;
        if (project_face(mesh_, n, vp, cam.width, cam.height, st) && st.front() == painted[i].st.front() &&
            !uv_seam(f, k, n) && !finer(n, st))
          add(true, n);
      }
    }
    if (erase_imported) {
      RenderRequest& br = base_reqs[pi];
      br = req;
      br.underlay = base_ring.size();
      br.batches = std::move(base_ring);
      for (RenderBatch& b : base_own) br.batches.push_back(std::move(b));
    }
    req.underlay = ring.size();
    req.batches = std::move(ring);
    for (RenderBatch& b : own) req.batches.push_back(std::move(b));
  }
  std::vector<Image> images = renderer_->render_all(reqs);
  for (Image& im : images) dilate_uncovered(im, 4);
  std::vector<Image> base_images;
  if (erase_imported) {
    base_images = renderer_->render_all(base_reqs);
    for (Image& im : base_images) dilate_uncovered(im, 4);
  }
  d.times.reprojection = ms_since(t);

  // 3. The stroke, drawn with an ordinary anti-aliased 2D brush into every new patch.
  t = Clock::now();
  // A gesture composites once: the earlier pieces from this view in the same colour and opacity.
  // Only pieces that come near this one matter (a long drag has many).
  std::vector<PriorPiece> prior;
  if (same_view && gesture->color == op.color && gesture->opacity == op.opacity && gesture->erase == op.erase)
    for (const PriorPiece& pp : gesture->pieces) {  // (pieces of another hardness composite as theirs)
      glm::vec2 lo(1e30f), hi(-1e30f);
      for (const glm::vec2& q : pp.points) lo = glm::min(lo, q - pp.radius - 1.0f), hi = glm::max(hi, q + pp.radius + 1.0f);
      if (lo.x <= line_hi.x && hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y) prior.push_back(pp);
    }
  const Rgba8 paint_colour = erase_flat ? base_color() : op.color;
  for (size_t pi = 0; pi < plans.size(); ++pi)
    paint_capsule(images[pi], plans[pi].frame, brush, paint_colour, op.opacity, prior,
                  erase_imported ? &base_images[pi] : nullptr);
  // The faces painted in place: their texels (with a gutter of the margin their filtering
  // reads) copied from their patches into new patches, in boxes that never mix pieces (faces
  // of one patch joined across edges along which the patch is continuous: the same UVs on both
  // sides, and no fold: both faces wound the same way in texel space); then the brush, texel by
  // texel, through each face's mapping to the screen. Two pieces may share texels (an imported
  // texture that maps mirrored parts onto the same texels): each is painted on a copy of its own.
  std::vector<std::pair<uint32_t, FaceEntry>> kept_entries;
  if (!in_place.empty()) {
    const int m = std::max(2, options_.gutter);
    std::unordered_map<uint32_t, size_t> which;  // face -> index in in_place
    std::unordered_map<uint32_t, uint32_t> parent;
    for (size_t i = 0; i < in_place.size(); ++i) which[in_place[i].face] = i, parent[in_place[i].face] = in_place[i].face;
    // A mirrored texture maps the two halves of a symmetric part onto the same texels, wound
    // opposite ways: such neighbours are different pieces (each painted on its own copy).
    auto uv_winding = [](const FaceEntry& e) {
      const glm::vec2 a = e.uv[1] - e.uv[0], b = e.uv[2] - e.uv[0];
      return a.x * b.y - a.y * b.x;
    };
    auto root = [&](uint32_t f) {
      while (parent[f] != f) f = parent[f] = parent[parent[f]];
      return f;
    };
    for (const Painted& p : in_place)
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.raw_neighbour(p.face, k);
        if (n == kNoFace || !parent.count(n) || entries_[n].patch != entries_[p.face].patch || uv_seam(p.face, k, n) ||
            (uv_winding(entries_[n]) > 0.0f) != (uv_winding(entries_[p.face]) > 0.0f))
          continue;
        const uint32_t ra = root(p.face), rb = root(n);
        if (ra != rb) parent[std::max(ra, rb)] = std::min(ra, rb);  // the smallest face is the root
      }
    // Within a piece, each face's own box, merged with another where the union costs no more
    // texels than the two apart (as repacking does; a piece's bounding box can be mostly waste:
    // a strip of faces along a curved stroke). A large piece takes its bounding box.
    std::map<uint32_t, std::vector<TexelBox>> by_piece;  // root -> its faces' boxes
    for (const Painted& p : in_place) {
      const FaceEntry& e = entries_[p.face];
      by_piece[root(p.face)].push_back(face_texel_box(e, patches_.at(e.patch)->image, p.face, m));
    }
    std::vector<TexelBox> merged;
    for (auto& [r, boxes] : by_piece) {
      if (boxes.size() > 64) {
        std::unordered_map<uint32_t, size_t> one;
        std::vector<TexelBox> whole;
        for (const TexelBox& b : boxes) grow_piece(whole, one, r, b);
        boxes.swap(whole);
      } else {
        merge_free_boxes(boxes);
      }
      for (TexelBox& b : boxes) merged.push_back(std::move(b));
    }
    // A patch per box, as re-projection makes a patch per plan (one packed image would add its
    // shelves' waste to every copy).
    for (TexelBox& box : merged) {
      std::vector<TexelBox> one{box};
      std::vector<glm::ivec2> at;
      Image img = pack_texel_boxes(one, at);  // the box itself, at (0, 0)
      const glm::vec2 size(float(box.src->width), float(box.src->height));
      const glm::vec2 nsize(float(img.width), float(img.height));
      const glm::vec2 shift(float(-box.x0), float(-box.y0));
      MappedBox mb;
      mb.box = {0, 0, img.width, img.height};
      const size_t first = kept_entries.size();
      for (uint32_t f : box.faces) {
        const Painted& p = in_place[which.at(f)];
        FaceEntry e = entries_[f];
        MappedFace mf;
        for (int k = 0; k < 3; ++k) {
          mf.corner[k] = e.uv[size_t(k)] * size + shift;  // a whole number of texels: exact
          e.uv[size_t(k)] = mf.corner[k] / nsize;
        }
        e.detail = p.detail;
        Stretch sg;  // as when the face was chosen (the copy only moved its texels by whole texels)
        if (texel_to_screen(e, nsize, p.st, mf.to_screen) && texel_stretch(mf.to_screen, p.st, sg)) {
          mf.ramp = float(1.0 / sg.most);
          mb.faces.push_back(mf);
        }
        kept_entries.push_back({f, e});
      }
      paint_mapped(img, std::span<const MappedBox>(&mb, 1), m, brush, paint_colour, op.opacity, prior);
      PatchPtr patch = add_patch(std::move(img));
      d.new_patches.push_back(patch);
      for (size_t k = first; k < kept_entries.size(); ++k) kept_entries[k].second.patch = patch->id;
    }
  }
  brush_ms = ms_since(t);
  d.times.brush = brush_ms;

  // 4. New UVs: each face's projected corners inside its patch's box (v from the top row).
  t = Clock::now();
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const PatchFrame& fr = plans[pi].frame;
    PatchPtr patch = add_patch(std::move(images[pi]));
    d.new_patches.push_back(patch);
    for (uint32_t i : plans[pi].members) {
      const ScreenTri& st = painted[i].st;
      FaceEntry e;
      e.patch = patch->id;
      e.detail = painted[i].detail;
      const float wmax = std::max({st.w[0], st.w[1], st.w[2]});
      for (int k = 0; k < 3; ++k) {
        e.uv[k] = fr.uv(st.s[k]);
        e.q[k] = st.w[k] / wmax;
      }
      set_entry(d, painted[i].face, e);
    }
  }
  for (const auto& [f, e] : kept_entries) set_entry(d, f, e);
  // Faces wholly under the opaque core are the brush colour everywhere: they share one 1x1
  // patch, as a fill's faces do, and hold no texels of the stroke's boxes.
  PatchPtr solid;
  for (const Painted& p : painted) {
    if (!p.solid) continue;
    if (erase_imported) {  // erased whole: the face shows exactly what it showed when imported
      set_entry(d, p.face, import_entries_[p.face]);
      continue;
    }
    if (!solid) {
      solid = add_patch(Image(1, 1, Rgba8{paint_colour.r, paint_colour.g, paint_colour.b, 255}));
      d.new_patches.push_back(solid);
    }
    set_entry(d, p.face, flat_entry(solid->id));
  }
  repack_sources(d);
  if (op.gesture) {
    // What the next piece of this gesture continues from.
    Gesture& g = gesture ? *gesture : gestures_[op.gesture];
    if (!gesture) g.user = d.user, g.first_seq = seq_ + 1;  // this operation's seq (commit follows)
    if (!same_view || g.color != op.color || g.opacity != op.opacity || g.erase != op.erase) g.pieces.clear();
    g.erase = op.erase;
    g.camera = cam;
    g.laser = op.laser;
    g.color = op.color;
    g.opacity = op.opacity;
    g.seed_front = walk_front;
    g.faces.clear();
    for (const Painted& p : painted) g.faces.push_back(p.face);
    for (const Painted& p : in_place) g.faces.push_back(p.face);
    g.pieces.push_back(std::move(brush));
    // A very long drag keeps its last few thousand points for compositing (a drag that crosses
    // itself further back than that composites twice there).
    size_t points = 0;
    for (const PriorPiece& pp : g.pieces) points += pp.points.size();
    while (g.pieces.size() > 1 && points > 8192) points -= g.pieces.front().points.size(), g.pieces.erase(g.pieces.begin());
    d.gesture = g.first_seq;
    if (op.gesture_end) gestures_.erase(op.gesture);
  }
  d.times.uv_update = ms_since(t);
  return std::nullopt;
}

void Document::end_gestures_of(UserId user) {
  for (auto it = gestures_.begin(); it != gestures_.end();)
    it = it->second.user == user ? gestures_.erase(it) : std::next(it);
}

}  // namespace chameleon
