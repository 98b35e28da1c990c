#include "document.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>

#include "camera.h"
#include "paint.h"
#include "raycast.h"

namespace chameleon {

const char* op_name(const Operation& op) {
  static const char* names[] = {"stroke", "fill", "dunk", "undo", "redo", "boundary"};
  return names[op.index()];
}

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

constexpr float kMaxDensity = 16.0f;  // texels per screen pixel a patch may reach
// A group whose box is this many times larger than its faces' projected area (a diagonal or
// curved stroke) is split, so that texels follow the painted area, not its bounding box.
constexpr float kMaxBoxWaste = 3.0f;
constexpr float kMinSplitTexels = 128.0f * 128.0f;
constexpr int kMaxLayers = 16;

// How many texels of its present patch the face spends per screen pixel (DESIGN.md "Texel
// density"), along the screen's x and y axes: the column lengths of the map A from screen pixels
// to patch texels. Each is at most A's largest singular value (the largest stretch), and a new
// patch sampled at least this densely along x and along y resamples nothing downwards; taking
// the two apart keeps foreshortened faces (stretched one way only) from costing s^2 texels.
glm::vec2 face_density(const ScreenTri& st, const FaceEntry& e, const Patch& p) {
  const glm::vec2 size(float(p.image.width), float(p.image.height));
  const glm::vec2 t0 = e.uv[0] * size, t1 = e.uv[1] * size, t2 = e.uv[2] * size;
  const glm::mat2 T(t1 - t0, t2 - t0);
  const glm::mat2 S(st.s[1] - st.s[0], st.s[2] - st.s[0]);
  const float det = glm::determinant(S);
  // Grazing faces (projected nearly to a line) would claim a huge density: they are clamped by
  // ignoring them here rather than letting one inflate the patch.
  const float scale = glm::length(S[0]) * glm::length(S[1]);
  if (!(std::abs(det) > 0.05f * scale) || std::abs(det) < 1e-6f) return glm::vec2(0.0f);
  const glm::mat2 A = T * glm::inverse(S);
  return {glm::length(A[0]), glm::length(A[1])};
}

uint64_t fnv(uint64_t h, const void* data, size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  return h;
}

void append_corners(std::vector<float>& out, const Mesh& m, uint32_t f, const FaceEntry& e) {
  for (int k = 0; k < 3; ++k) {
    const glm::vec3& p = m.positions[m.faces[f][k]];
    out.insert(out.end(), {p.x, p.y, p.z, e.uv[k].x * e.q[k], e.uv[k].y * e.q[k], e.q[k]});
  }
}

}  // namespace

Document::Document(Mesh mesh, DocumentOptions options, Renderer& renderer)
    : mesh_(std::move(mesh)), options_(options), renderer_(&renderer) {
  if (std::string why = validate_mesh(mesh_); !why.empty()) throw std::invalid_argument(why);
  if (mesh_.face_group.empty()) mesh_.face_group.assign(mesh_.faces.size(), 0);
  topology_ = Topology(mesh_, options_.topology);
  rays_ = std::make_unique<RayCaster>(mesh_);
  stamp_.assign(mesh_.faces.size(), 0);
  // A fresh model points every face at one 1x1 patch of the base colour, UV (0.5, 0.5) (paper 4.1).
  base_patch_ = add_patch(Image(1, 1, base_color_))->id;
  entries_.assign(mesh_.faces.size(), FaceEntry{base_patch_, {glm::vec2(0.5f), glm::vec2(0.5f), glm::vec2(0.5f)}});
  if (mesh_.has_texture()) {
    // The file's own texture starts out as a patch like any other. Paint is opaque, so its
    // alpha is dropped (a transparent texel would read as "not covered" in re-projection).
    Image tex = *mesh_.texture;
    for (Rgba8& p : tex.pixels) p.a = 255;
    texture_patch_ = add_patch(std::move(tex))->id;
    for (size_t f = 0; f < mesh_.faces.size(); ++f)
      entries_[f] = FaceEntry{texture_patch_, {mesh_.corner_uvs[f * 3], mesh_.corner_uvs[f * 3 + 1], mesh_.corner_uvs[f * 3 + 2]}};
    mesh_.texture.reset();  // the patch owns the pixels now
  }
}

Document::~Document() = default;

uint32_t Document::next_stamp() const {
  if (++stamp_counter_ == 0) {  // wrapped: start over from a clean slate
    std::fill(stamp_.begin(), stamp_.end(), 0);
    stamp_counter_ = 1;
  }
  return stamp_counter_;
}

PatchPtr Document::patch(PatchId id) const {
  auto it = patches_.find(id);
  return it == patches_.end() ? nullptr : it->second;
}

PatchPtr Document::add_patch(Image image) {
  auto p = std::make_shared<Patch>();
  p->id = next_patch_++;
  p->image = std::move(image);
  PatchPtr cp = p;
  patches_.emplace(cp->id, cp);
  return cp;
}

void Document::set_entry(Delta& d, uint32_t face, const FaceEntry& e) {
  d.faces.push_back({face, entries_[face], e});
  entries_[face] = e;
}

void Document::commit(Delta& d) {
  std::sort(d.faces.begin(), d.faces.end(), [](const FaceChange& a, const FaceChange& b) { return a.face < b.face; });
  d.seq = ++seq_;
  history_.push_back(std::move(d));
}

std::variant<Delta, OpError> Document::apply(const Operation& op, UserId user) {
  const auto t0 = Clock::now();
  Delta d;
  d.op = op_name(op);
  d.user = user;
  std::optional<OpError> err = std::visit(
      [&](const auto& o) -> std::optional<OpError> {
        using T = std::decay_t<decltype(o)>;
        if constexpr (std::is_same_v<T, StrokeOp>) return apply_stroke(o, d);
        else if constexpr (std::is_same_v<T, FillOp>) return apply_fill(o, d);
        else if constexpr (std::is_same_v<T, DunkOp>) return apply_dunk(o, d);
        else if constexpr (std::is_same_v<T, UndoOp>) return apply_undo(user, d);
        else if constexpr (std::is_same_v<T, RedoOp>) return apply_redo(user, d);
        else return apply_boundary(o, d);
      },
      op);
  if (err) return *err;
  commit(d);
  update_stacks(history_.back());
  history_.back().times.total = ms_since(t0);
  Delta out = history_.back();
  return out;
}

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

  const Camera& cam = op.camera;
  const glm::mat4 vp = cam.proj * cam.view;
  const std::span<const glm::vec2> line(op.points);
  auto t = Clock::now();

  // 1. Painted faces: walk the adjacency from the seed face(s), keeping faces whose projection
  //    comes within the radius of the stroke, never crossing a boundary edge.
  std::vector<uint32_t> seeds;
  if (!op.laser) {
    for (const glm::vec2& p : op.points)
      if (auto hit = rays_->first_hit(ray_through(cam, p))) {
        seeds.push_back(hit->face);
        break;
      }
  } else {
    // Laser: every surface the rays through the stroke's points cross seeds the walk.
    std::unordered_set<uint32_t> seen;
    const size_t step = std::max<size_t>(1, op.points.size() / 256);
    for (size_t i = 0; i < op.points.size(); i += step)
      for (const RayCaster::Hit& h : rays_->all_hits(ray_through(cam, op.points[i])))
        if (seen.insert(h.face).second) seeds.push_back(h.face);
  }
  if (seeds.empty()) return OpError{"off_model", "the stroke does not touch the model"};

  struct Painted {
    uint32_t face;
    ScreenTri st;
    glm::vec2 density{0.0f};
    int layer = 0;
  };
  std::vector<Painted> painted;
  const uint32_t cur = next_stamp();
  std::deque<uint32_t> queue;
  for (uint32_t s : seeds)
    if (stamp_[s] != cur) stamp_[s] = cur, queue.push_back(s);
  // Normal mode keeps faces facing the viewer the way the seed does (front-facing on a closed
  // model; the visible inside of an open one, such as a cup's, works the same way).
  bool seed_front = true;
  if (!op.laser) {
    ScreenTri st;
    if (project_face(mesh_, seeds[0], vp, cam.width, cam.height, st)) seed_front = st.front();
  }
  const float reach = op.radius + 1.0f;  // the brush's anti-aliased rim reaches one pixel out
  while (!queue.empty()) {
    const uint32_t f = queue.front();
    queue.pop_front();
    ScreenTri st;
    if (!project_face(mesh_, f, vp, cam.width, cam.height, st)) continue;
    if (std::abs(st.area2) < 1e-6f) continue;  // edge-on or degenerate: nothing to paint
    if (!op.laser && st.front() != seed_front) continue;
    if (!triangle_within(st.s, line, reach)) continue;
    painted.push_back({f, st});
    for (int k = 0; k < 3; ++k) {
      const uint32_t n = topology_.neighbour(f, k);
      if (n != kNoFace && stamp_[n] != cur) stamp_[n] = cur, queue.push_back(n);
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

  // 2b. Density: a new patch is never coarser than what its faces had (DESIGN.md "Texel
  //     density"); faces of very different density go to different patches (by power of two).
  for (Painted& p : painted) {
    const FaceEntry& e = entries_[p.face];
    p.density = glm::min(glm::vec2(kMaxDensity), face_density(p.st, e, *patches_.at(e.patch)));
  }
  struct Group {
    std::vector<uint32_t> members;  // indices into painted
    glm::vec2 s{1.0f};              // texels per screen pixel along x and y
  };
  std::map<std::pair<int, int>, Group> by_key;
  for (uint32_t i = 0; i < painted.size(); ++i) {
    const glm::vec2 dens = glm::max(glm::vec2(1.0f), painted[i].density);
    const int level = int(std::ceil(std::log2(std::max(dens.x, dens.y)) - 1e-4f));
    Group& g = by_key[{painted[i].layer, level}];
    g.members.push_back(i);
    g.s = glm::max(g.s, dens);
  }
  // Boxes: the group's screen box plus the gutter, rounded out to whole pixels; a box over the
  // size limit is split in two along its longer side rather than lowering the density.
  struct Planned {
    std::vector<uint32_t> members;
    PatchFrame frame;
  };
  std::vector<Planned> plans;
  const float gutter = float(options_.gutter);
  const int max_size = options_.max_patch_size;
  std::vector<Group> work;
  for (auto& [key, g] : by_key) work.push_back(std::move(g));
  while (!work.empty()) {
    Group g = std::move(work.back());
    work.pop_back();
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (uint32_t i : g.members)
      for (const glm::vec2& s : painted[i].st.s) lo = glm::min(lo, s), hi = glm::max(hi, s);
    const glm::vec2 pad = gutter / g.s;
    PatchFrame fr;
    fr.x0 = std::floor(lo.x - pad.x), fr.y0 = std::floor(lo.y - pad.y);
    fr.x1 = std::ceil(hi.x + pad.x), fr.y1 = std::ceil(hi.y + pad.y);
    const float bw = fr.x1 - fr.x0, bh = fr.y1 - fr.y0;
    float face_area = 0;
    for (uint32_t i : g.members) face_area += std::abs(painted[i].st.area2) * 0.5f;
    const bool too_big = bw * g.s.x > float(max_size) || bh * g.s.y > float(max_size);
    const bool wasteful = bw * bh * g.s.x * g.s.y > kMinSplitTexels && bw * bh > kMaxBoxWaste * face_area;
    if ((too_big || wasteful) && g.members.size() > 1) {
      const int axis = bw >= bh ? 0 : 1;
      std::sort(g.members.begin(), g.members.end(), [&](uint32_t a, uint32_t b) {
        const ScreenTri &sa = painted[a].st, &sb = painted[b].st;
        return sa.s[0][axis] + sa.s[1][axis] + sa.s[2][axis] < sb.s[0][axis] + sb.s[1][axis] + sb.s[2][axis];
      });
      Group a, b;
      a.s = b.s = g.s;
      const size_t half = g.members.size() / 2;
      a.members.assign(g.members.begin(), g.members.begin() + ptrdiff_t(half));
      b.members.assign(g.members.begin() + ptrdiff_t(half), g.members.end());
      work.push_back(std::move(a));
      work.push_back(std::move(b));
      continue;
    }
    // A single face larger than the limit keeps the limit (it cannot be split without re-meshing).
    fr.width = std::clamp(int(std::lround(bw * g.s.x)), 1, max_size);
    fr.height = std::clamp(int(std::lround(bh * g.s.y)), 1, max_size);
    plans.push_back({std::move(g.members), fr});
  }
  d.times.patch_allocation = ms_since(t);

  // 2c. Re-projection: render what the faces look like now, unlit, from the stroke's camera into
  //     each patch (paper 4.1 "bright light rendering"), with one ring of neighbours underneath
  //     so that the gutter holds real colour.
  std::vector<Image> images(plans.size());
  double brush_ms = 0;
  t = Clock::now();
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const Planned& plan = plans[pi];
    const PatchFrame& fr = plan.frame;
    glm::mat4 M(1.0f);
    const float cx = (fr.x0 + fr.x1) * 0.5f, cy = (fr.y0 + fr.y1) * 0.5f;
    M[0][0] = float(cam.width) / (fr.x1 - fr.x0);
    M[1][1] = float(cam.height) / (fr.y1 - fr.y0);
    M[3][0] = -(2.0f * cx / float(cam.width) - 1.0f) * M[0][0];
    M[3][1] = (2.0f * cy / float(cam.height) - 1.0f) * M[1][1];
    RenderRequest req;
    req.view = cam.view;
    req.proj = M * cam.proj;
    req.width = fr.width;
    req.height = fr.height;
    req.depth_test = false;
    std::unordered_map<PatchId, size_t> ring_batch, face_batch;
    std::vector<RenderBatch> ring, own;
    auto add = [&](std::unordered_map<PatchId, size_t>& idx, std::vector<RenderBatch>& list, uint32_t f) {
      const FaceEntry& e = entries_[f];
      auto [it, fresh] = idx.try_emplace(e.patch, list.size());
      if (fresh) list.push_back({patches_.at(e.patch), {}});
      append_corners(list[it->second].corners, mesh_, f, e);
    };
    const uint32_t ring_stamp = next_stamp();
    for (uint32_t i : plan.members) stamp_[painted[i].face] = ring_stamp;
    for (uint32_t i : plan.members) {
      const uint32_t f = painted[i].face;
      add(face_batch, own, f);
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.raw_neighbour(f, k);
        if (n == kNoFace || stamp_[n] == ring_stamp) continue;
        stamp_[n] = ring_stamp;
        ScreenTri st;
        if (project_face(mesh_, n, vp, cam.width, cam.height, st)) add(ring_batch, ring, n);
      }
    }
    req.batches = std::move(ring);
    for (RenderBatch& b : own) req.batches.push_back(std::move(b));
    images[pi] = renderer_->render(req);
    dilate_uncovered(images[pi], 4);
  }
  d.times.reprojection = ms_since(t);

  // 3. The stroke, drawn with an ordinary anti-aliased 2D brush into every new patch.
  t = Clock::now();
  for (size_t pi = 0; pi < plans.size(); ++pi)
    paint_capsule(images[pi], plans[pi].frame, line, op.radius, op.color, op.opacity);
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
      const float wmax = std::max({st.w[0], st.w[1], st.w[2]});
      for (int k = 0; k < 3; ++k) {
        e.uv[k] = {(st.s[k].x - fr.x0) / (fr.x1 - fr.x0), (st.s[k].y - fr.y0) / (fr.y1 - fr.y0)};
        e.q[k] = st.w[k] / wmax;
      }
      set_entry(d, painted[i].face, e);
    }
  }
  d.times.uv_update = ms_since(t);
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Picking, fill, dunk.

uint32_t Document::pick_face(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return kNoFace;
  auto hit = rays_->first_hit(ray_through(camera, point));
  return hit ? hit->face : kNoFace;
}

namespace {
Rgba8 sample_nearest(const Patch& p, glm::vec2 uv) {
  const int x = std::clamp(int(std::floor(uv.x * float(p.image.width))), 0, p.image.width - 1);
  const int y = std::clamp(int(std::floor(uv.y * float(p.image.height))), 0, p.image.height - 1);
  return p.image.at(x, y);
}
bool close(Rgba8 a, Rgba8 b, int tol) {
  return std::abs(int(a.r) - int(b.r)) <= tol && std::abs(int(a.g) - int(b.g)) <= tol &&
         std::abs(int(a.b) - int(b.b)) <= tol;
}
}  // namespace

std::optional<Rgba8> Document::pick_color(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return std::nullopt;
  auto hit = rays_->first_hit(ray_through(camera, point));
  if (!hit) return std::nullopt;
  const FaceEntry& e = entries_[hit->face];
  return sample_nearest(*patches_.at(e.patch), e.uv_at(hit->bary));
}

bool Document::face_is_colour(uint32_t f, Rgba8 colour) const {
  const FaceEntry& e = entries_[f];
  const Patch& p = *patches_.at(e.patch);
  const glm::vec2 size(float(p.image.width), float(p.image.height));
  const glm::vec2 t[3] = {e.uv[0] * size, e.uv[1] * size, e.uv[2] * size};
  const glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]), hi = glm::max(glm::max(t[0], t[1]), t[2]);
  const int x0 = std::max(0, int(std::floor(lo.x))), x1 = std::min(p.image.width - 1, int(std::ceil(hi.x)));
  const int y0 = std::max(0, int(std::floor(lo.y))), y1 = std::min(p.image.height - 1, int(std::ceil(hi.y)));
  const float area = (t[1].x - t[0].x) * (t[2].y - t[0].y) - (t[1].y - t[0].y) * (t[2].x - t[0].x);
  bool any = false;
  if (std::abs(area) > 1e-9f) {
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        const glm::vec2 q(float(x) + 0.5f, float(y) + 0.5f);
        auto edge = [&](int a, int b) {
          const glm::vec2 u = t[b] - t[a], v = q - t[a];
          return (u.x * v.y - u.y * v.x) / area;
        };
        if (edge(1, 2) < -1e-4f || edge(2, 0) < -1e-4f || edge(0, 1) < -1e-4f) continue;
        any = true;
        if (!close(p.image.at(x, y), colour, options_.fill_tolerance)) return false;
      }
  }
  // A face smaller than a texel: its centroid's texel decides.
  if (!any) return close(sample_nearest(p, (e.uv[0] + e.uv[1] + e.uv[2]) / 3.0f), colour, options_.fill_tolerance);
  return true;
}

std::optional<OpError> Document::apply_fill(const FillOp& op, Delta& d) {
  if (std::string why = camera_problem(op.camera); !why.empty()) return OpError{"bad_camera", why};
  if (!std::isfinite(op.point.x) || !std::isfinite(op.point.y)) return OpError{"bad_value", "point must be finite"};
  auto hit = rays_->first_hit(ray_through(op.camera, op.point));
  if (!hit) return OpError{"off_model", "nothing of the model under the fill point"};
  const uint32_t seed = hit->face;
  const FaceEntry& se = entries_[seed];
  const Rgba8 clicked = sample_nearest(*patches_.at(se.patch), se.uv_at(hit->bary));

  // The paper's rule (section 3): the contiguous faces enclosed by boundary edges, or those of
  // the clicked colour, whichever is smaller. Both are found over the mesh, so the fill is
  // consistent across patches (the limit the paper's section 6 names). Colour regions never
  // cross boundary edges either, so the colour region, when the clicked face is uniform, is
  // the smaller one; a clicked face of mixed colour fills its whole bounded region.
  auto region = [&](bool by_colour) {
    std::vector<uint32_t> out;
    const uint32_t cur = next_stamp();
    std::vector<uint32_t> stack{seed};
    stamp_[seed] = cur;
    while (!stack.empty()) {
      const uint32_t f = stack.back();
      stack.pop_back();
      out.push_back(f);
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.neighbour(f, k);
        if (n == kNoFace || stamp_[n] == cur) continue;
        stamp_[n] = cur;
        if (by_colour && !face_is_colour(n, clicked)) continue;
        stack.push_back(n);
      }
    }
    return out;
  };
  std::vector<uint32_t> faces = face_is_colour(seed, clicked) ? region(true) : region(false);
  PatchPtr p = add_patch(Image(1, 1, op.color));
  d.new_patches.push_back(p);
  const FaceEntry e{p->id, {glm::vec2(0.5f), glm::vec2(0.5f), glm::vec2(0.5f)}};
  for (uint32_t f : faces) set_entry(d, f, e);
  return std::nullopt;
}

std::optional<OpError> Document::apply_dunk(const DunkOp& op, Delta& d) {
  // Dunk fill (paper 4.1): every face, an imported texture's included, back to one 1x1 patch.
  const Rgba8 c{op.color.r, op.color.g, op.color.b, 255};
  PatchPtr p = add_patch(Image(1, 1, c));
  d.new_patches.push_back(p);
  d.base_before = base_color_;
  d.base_after = c;
  base_color_ = c;
  const FaceEntry e{p->id, {glm::vec2(0.5f), glm::vec2(0.5f), glm::vec2(0.5f)}};
  d.faces.reserve(entries_.size());
  for (uint32_t f = 0; f < entries_.size(); ++f) set_entry(d, f, e);
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Undo / redo (per user) and boundary edges.

void Document::update_stacks(const Delta& d) {
  auto& undo = undo_[d.user];
  auto& redo = redo_[d.user];
  if (d.op == "undo") {
    undo.pop_back();
    redo.push_back(*d.target_seq);
  } else if (d.op == "redo") {
    redo.pop_back();
    undo.push_back(*d.target_seq);
  } else {
    undo.push_back(d.seq);
    redo.clear();
    if (options_.max_undo_steps && undo.size() > options_.max_undo_steps) undo.erase(undo.begin());
  }
}

std::optional<OpError> Document::replay(const Delta& d) {
  auto bad = [](std::string why) { return OpError{"bad_delta", std::move(why)}; };
  if (d.seq != seq_ + 1) return bad("delta " + std::to_string(d.seq) + " does not follow " + std::to_string(seq_));
  static const char* kOps[] = {"stroke", "fill", "dunk", "undo", "redo", "boundary"};
  if (std::find_if(std::begin(kOps), std::end(kOps), [&](const char* o) { return d.op == o; }) == std::end(kOps))
    return bad("unknown operation '" + d.op + "'");
  if (d.op == "undo" || d.op == "redo") {
    const auto& stack = d.op == "undo" ? undo_[d.user] : redo_[d.user];
    if (!d.target_seq || stack.empty() || stack.back() != *d.target_seq)
      return bad(d.op + " of seq " + (d.target_seq ? std::to_string(*d.target_seq) : "?") + " does not match the user's history");
  }
  for (const PatchPtr& p : d.new_patches)
    if (!p || p->id == 0 || patches_.count(p->id) || p->image.empty())
      return bad("delta " + std::to_string(d.seq) + " brings an invalid or duplicate patch");
  auto known = [&](PatchId id) {
    return patches_.count(id) || std::any_of(d.new_patches.begin(), d.new_patches.end(), [&](const PatchPtr& p) { return p->id == id; });
  };
  for (const FaceChange& c : d.faces)
    if (c.face >= entries_.size() || !known(c.after.patch))
      return bad("delta " + std::to_string(d.seq) + " sets face " + std::to_string(c.face) + " to an unknown patch or past the last face");
  for (const BoundaryChange& b : d.boundaries)
    if (b.a >= mesh_.positions.size() || b.b >= mesh_.positions.size())
      return bad("delta " + std::to_string(d.seq) + " names a vertex past the last");
  for (const PatchPtr& p : d.new_patches) {
    patches_.emplace(p->id, p);
    next_patch_ = std::max(next_patch_, p->id + 1);
  }
  for (const FaceChange& c : d.faces) entries_[c.face] = c.after;
  for (const BoundaryChange& b : d.boundaries)
    topology_.set_user_boundary(edge_key(topology_.weld(b.a), topology_.weld(b.b)), b.after);
  if (d.base_after) base_color_ = *d.base_after;
  seq_ = d.seq;
  history_.push_back(d);
  update_stacks(d);
  return std::nullopt;
}

std::vector<uint64_t> Document::held_seqs() const {
  std::vector<uint64_t> out;
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks) out.insert(out.end(), stack.begin(), stack.end());
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<PatchId> Document::reachable_patches() const {
  std::unordered_set<PatchId> live{base_patch_};
  if (texture_patch_) live.insert(texture_patch_);
  for (const FaceEntry& e : entries_) live.insert(e.patch);
  // An operation on an undo or redo stack can be toggled any number of times (undo, redo, undo
  // ...), each bringing back its `before` or its `after`: both stay alive while it is held.
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks)
      for (uint64_t seq : stack)
        for (const FaceChange& c : history_[seq - 1].faces) {
          live.insert(c.before.patch);
          live.insert(c.after.patch);
        }
  std::vector<PatchId> out(live.begin(), live.end());
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<PatchId> Document::collect_garbage() {
  const std::vector<PatchId> live = reachable_patches();
  std::vector<PatchId> dead;
  for (auto it = patches_.begin(); it != patches_.end();) {
    if (!std::binary_search(live.begin(), live.end(), it->first)) {
      dead.push_back(it->first);
      renderer_->forget_patch(it->second->texture_key);
      it = patches_.erase(it);
    } else {
      ++it;
    }
  }
  // History keeps its record of what changed, but no longer holds dead patches' pixels.
  if (!dead.empty()) {
    std::sort(dead.begin(), dead.end());
    for (Delta& d : history_)
      std::erase_if(d.new_patches, [&](const PatchPtr& p) { return std::binary_search(dead.begin(), dead.end(), p->id); });
  }
  trim_history();
  return dead;
}

void Document::trim_history() {
  // An operation no stack holds is never undone or redone again (it cannot return to a stack),
  // so its face changes matter only as the record of the current state: keep the change of face
  // f only where the next operation that sets f is held (its `before` must stay exact) or there
  // is none. The store folds its deltas by the same rule (Store::compact), so memory stays
  // bounded by the undo depth, not by the length of the painting.
  const std::vector<uint64_t> held = held_seqs();
  auto is_held = [&](uint64_t seq) { return std::binary_search(held.begin(), held.end(), seq); };
  std::vector<uint64_t> next(entries_.size(), 0);
  for (size_t i = history_.size(); i-- > 0;) {
    Delta& d = history_[i];
    const bool keep_all = is_held(d.seq);
    size_t w = 0;
    for (size_t r = 0; r < d.faces.size(); ++r) {
      const FaceChange& c = d.faces[r];
      const uint64_t ns = next[c.face];
      next[c.face] = d.seq;
      if (keep_all || ns == 0 || is_held(ns)) d.faces[w++] = c;
    }
    if (w != d.faces.size()) {
      d.faces.resize(w);
      d.faces.shrink_to_fit();
    }
  }
}

std::optional<OpError> Document::apply_undo(UserId user, Delta& d) {
  auto& stack = undo_[user];
  if (stack.empty()) return OpError{"nothing_to_undo", "there is no operation of yours to undo"};
  const uint64_t target = stack.back();
  const Delta& t = history_[target - 1];
  d.target_seq = target;
  // Only faces still as the undone operation left them go back: paint laid since, by anyone,
  // is never damaged. Nothing is re-rendered; the earlier entries and patches still exist.
  for (const FaceChange& c : t.faces)
    if (entries_[c.face] == c.after) set_entry(d, c.face, c.before);
  for (const BoundaryChange& b : t.boundaries) {
    const uint64_t key = edge_key(topology_.weld(b.a), topology_.weld(b.b));
    if (topology_.user_boundary(key) == b.after) {
      topology_.set_user_boundary(key, b.before);
      d.boundaries.push_back({b.a, b.b, b.after, b.before});
    }
  }
  if (t.base_before && base_color_ == *t.base_after) {
    d.base_before = base_color_;
    d.base_after = *t.base_before;
    base_color_ = *t.base_before;
  }
  return std::nullopt;
}

std::optional<OpError> Document::apply_redo(UserId user, Delta& d) {
  auto& stack = redo_[user];
  if (stack.empty()) return OpError{"nothing_to_redo", "there is no undone operation of yours to redo"};
  const uint64_t target = stack.back();
  const Delta& t = history_[target - 1];
  d.target_seq = target;
  for (const FaceChange& c : t.faces)
    if (entries_[c.face] == c.before) set_entry(d, c.face, c.after);
  for (const BoundaryChange& b : t.boundaries) {
    const uint64_t key = edge_key(topology_.weld(b.a), topology_.weld(b.b));
    if (topology_.user_boundary(key) == b.before) {
      topology_.set_user_boundary(key, b.after);
      d.boundaries.push_back(b);
    }
  }
  if (t.base_after && base_color_ == *t.base_before) {
    d.base_before = base_color_;
    d.base_after = *t.base_after;
    base_color_ = *t.base_after;
  }
  return std::nullopt;
}

std::optional<OpError> Document::apply_boundary(const BoundaryOp& op, Delta& d) {
  const size_t n = mesh_.positions.size();
  for (size_t i = 0; i < op.edges.size(); ++i) {
    const auto [a, b] = op.edges[i];
    if (a >= n || b >= n)
      return OpError{"bad_value", "edges[" + std::to_string(i) + "] names a vertex past the last (" +
                                      std::to_string(n) + " vertices)"};
    if (topology_.weld(a) == topology_.weld(b))
      return OpError{"bad_value", "edges[" + std::to_string(i) + "] joins a vertex to itself"};
  }
  for (const auto& [a, b] : op.edges) {
    const bool before = topology_.set_user_boundary(edge_key(topology_.weld(a), topology_.weld(b)), op.on);
    if (before != op.on) d.boundaries.push_back({a, b, before, op.on});
  }
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Queries.

Image Document::render(const Camera& camera) const {
  RenderRequest req;
  req.view = camera.view;
  req.proj = camera.proj;
  req.width = camera.width;
  req.height = camera.height;
  req.depth_test = true;
  std::unordered_map<PatchId, size_t> idx;
  for (uint32_t f = 0; f < entries_.size(); ++f) {
    const FaceEntry& e = entries_[f];
    auto [it, fresh] = idx.try_emplace(e.patch, req.batches.size());
    if (fresh) req.batches.push_back({patches_.at(e.patch), {}});
    append_corners(req.batches[it->second].corners, mesh_, f, e);
  }
  return renderer_->render(req);
}

uint64_t Document::state_hash() const {
  uint64_t h = 0xcbf29ce484222325ull;
  std::vector<PatchId> used;
  for (const FaceEntry& e : entries_) {
    h = fnv(h, &e.patch, sizeof e.patch);
    h = fnv(h, e.uv.data(), sizeof e.uv);
    h = fnv(h, e.q.data(), sizeof e.q);
    used.push_back(e.patch);
  }
  std::sort(used.begin(), used.end());
  used.erase(std::unique(used.begin(), used.end()), used.end());
  for (PatchId id : used) {
    const Image& img = patches_.at(id)->image;
    h = fnv(h, &id, sizeof id);
    const int32_t wh[2] = {img.width, img.height};
    h = fnv(h, wh, sizeof wh);
    h = fnv(h, img.pixels.data(), img.pixels.size() * sizeof(Rgba8));
  }
  return h;
}

size_t Document::painted_face_count() const {
  size_t n = 0;
  for (const FaceEntry& e : entries_) n += (e.patch != base_patch_ && e.patch != texture_patch_);
  return n;
}

size_t Document::live_patch_count() const {
  std::unordered_set<PatchId> used;
  for (const FaceEntry& e : entries_) used.insert(e.patch);
  return used.size();
}

size_t Document::live_texel_count() const {
  std::unordered_set<PatchId> used;
  for (const FaceEntry& e : entries_) used.insert(e.patch);
  size_t n = 0;
  for (PatchId id : used) {
    const Image& img = patches_.at(id)->image;
    n += size_t(img.width) * size_t(img.height);
  }
  return n;
}

}  // namespace chameleon
