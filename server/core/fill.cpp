// Eye dropper and flood fill (the paper's section 4.1; PROTOCOL.md §4.2): the fill is
// texel-exact, across faces and patches, within boundary edges.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "camera.h"
#include "document.h"
#include "face_geometry.h"
#include "raycast.h"

namespace chameleon {

// ---------------------------------------------------------------------------------------------
// Picking, fill, dunk.

uint32_t Document::pick_face(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return kNoFace;
  auto hit = rays_->first_hit(ray_through(camera, point));
  return hit ? leaf_of(*hit).face : kNoFace;
}

namespace {
// Cells of a w x h grid whose value is `from` and that touch (8-connected) a cell of value 2.
std::vector<uint32_t> touching_filled(const std::vector<uint8_t>& m, int w, int h, uint8_t from) {
  std::vector<uint32_t> out;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      if (m[size_t(y) * size_t(w) + size_t(x)] != from) continue;
      bool next = false;
      for (int dy = -1; dy <= 1 && !next; ++dy)
        for (int dx = -1; dx <= 1 && !next; ++dx) {
          const int xx = x + dx, yy = y + dy;
          next = xx >= 0 && yy >= 0 && xx < w && yy < h && m[size_t(yy) * size_t(w) + size_t(xx)] == 2;
        }
      if (next) out.push_back(uint32_t(y) * uint32_t(w) + uint32_t(x));
    }
  return out;
}

// Bilinear, texel centres at half integers, edges clamped (how a view samples a patch).
Rgba8 sample_bilinear(const Image& im, glm::vec2 uv) {
  const float x = uv.x * float(im.width) - 0.5f, y = uv.y * float(im.height) - 0.5f;
  const float fx = std::floor(x), fy = std::floor(y), ax = x - fx, ay = y - fy;
  auto px = [&](int i, int j) { return im.at(std::clamp(i, 0, im.width - 1), std::clamp(j, 0, im.height - 1)); };
  const int i = int(fx), j = int(fy);
  const Rgba8 a = px(i, j), b = px(i + 1, j), c = px(i, j + 1), e = px(i + 1, j + 1);
  auto mix = [&](uint8_t p00, uint8_t p10, uint8_t p01, uint8_t p11) {
    const float top = float(p00) + (float(p10) - float(p00)) * ax, bottom = float(p01) + (float(p11) - float(p01)) * ax;
    return uint8_t(std::clamp(top + (bottom - top) * ay + 0.5f, 0.0f, 255.0f));
  };
  return {mix(a.r, b.r, c.r, e.r), mix(a.g, b.g, c.g, e.g), mix(a.b, b.b, c.b, e.b), 255};
}

Rgba8 sample_nearest(const Patch& p, glm::vec2 uv) {
  const int x = std::clamp(int(std::floor(uv.x * float(p.image.width))), 0, p.image.width - 1);
  const int y = std::clamp(int(std::floor(uv.y * float(p.image.height))), 0, p.image.height - 1);
  return p.image.at(x, y);
}
bool close(Rgba8 a, Rgba8 b, int tol) {
  return std::abs(int(a.r) - int(b.r)) <= tol && std::abs(int(a.g) - int(b.g)) <= tol &&
         std::abs(int(a.b) - int(b.b)) <= tol;
}
struct FaceFill {
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // texel box [x0, x1) x [y0, y1) in its patch
  std::vector<uint8_t> state;          // 0 outside the footprint, 1 unfilled, 2 filled, 3 mixed
  size_t footprint = 0, filled = 0, mixed = 0;
  std::vector<uint32_t> slot;          // mixed texels' places in Flood::mixes (made at the first)
  bool dirty = false;                  // gained texels since its edges were last swept
  const Patch* patch = nullptr;
  int w() const { return x1 - x0; }
};

glm::ivec2 texel_of(const Patch& p, glm::vec2 uv) {
  return glm::ivec2(std::clamp(int(std::floor(uv.x * float(p.image.width))), 0, p.image.width - 1),
                    std::clamp(int(std::floor(uv.y * float(p.image.height))), 0, p.image.height - 1));
}

// The flood (PROTOCOL.md §4.2): the clicked colour's connected texels, 4-connected inside each
// face's footprint, crossing to a neighbour along their shared edge. Faces on a 1x1 patch are one
// texel: filled or not, tracked by mark (no per-face state), so a fill over a large plain region
// costs what the per-face rule did.
//
// A colour fill (`soft`) also takes the soft edge of the paint it meets: a texel beside the
// region that is not of the clicked colour S is **mixed**, and from a mixed texel P the flood
// goes on to a neighbour Q further from S on the same line (Q - S along P - S), so it walks up
// a brush's falloff, however wide, to the paint's core and stops there. Each mixed texel is
// taken to be S mixed with the farthest colour reachable up its slope (`far`, its distance from
// S), in the share t = 1 - |P - S| / far, and gets the fill colour in place of that share.
struct Flood {
  static constexpr uint32_t kNone = ~0u;
  struct From {  // the texel the flood reached a texel from
    uint32_t slot = kNone;  // in mixes, when mixed
    uint8_t state = 2;
    glm::vec3 colour{0.0f};
    float d = 0.0f;  // |colour - S|
  };
  struct Mix {
    float d = 0.0f, far = 0.0f;
  };
  struct Up {  // mixed texel `from` lies below mixed texel `to` on one slope (slots in mixes)
    uint32_t from, to;
    float d;
  };
  const std::vector<FaceEntry>& entries;
  const std::unordered_map<PatchId, PatchPtr>& patches;
  const Topology& topology;
  FaceMarks& marks;
  int tol;
  Rgba8 clicked;
  uint32_t flat_stamp;
  bool soft = false;
  std::unordered_map<uint32_t, FaceFill> fills;
  std::vector<std::pair<uint32_t, uint32_t>> work;  // (face, texel index in its box)
  std::vector<uint32_t> grew;                         // faces that gained texels: sweep their edges
  std::vector<uint32_t> flat_filled;
  std::vector<Mix> mixes;                             // the mixed texels
  std::vector<Up> ups;

  glm::vec3 s() const { return glm::vec3(clicked.r, clicked.g, clicked.b); }
  FaceFill& fill_of(uint32_t f);
  bool is_flat(uint32_t f) const;
  From from_texel(uint32_t f, uint32_t i);
  // `across`: from a texel of the neighbour face at the same point of their shared edge.
  void try_fill(uint32_t f, glm::ivec2 texel, const From* from, bool across = false);
  // Each mixed texel's `far`: the farthest along the slopes above it (after run()); then the
  // mixed texels the fill colour F would not change (a share of S under half a level of F - S,
  // the paint's core) are left alone, and faces with nothing else are not copied.
  void settle_mixes(Rgba8 f);
  // The share of S in mixed texel i of face f (0..1).
  float share(const FaceFill& ff, uint32_t i) const {
    const Mix& m = mixes[ff.slot[i]];
    return m.far > 0.0f ? std::clamp(1.0f - m.d / m.far, 0.0f, 1.0f) : 0.0f;
  }
  // The surface point at parameter m along edge (a, b) of face f, as a UV of f (perspective-correct).
  glm::vec2 edge_uv(uint32_t f, int a, int b, float m) const;
  float edge_texels(uint32_t g, int a, int b) const;
  void sweep_edges(uint32_t f);
  // From the clicked texel of the seed face until nothing more fills.
  void run(uint32_t seed, glm::ivec2 clicked_texel);
};

FaceFill& Flood::fill_of(uint32_t f) {
  auto [it, fresh] = fills.try_emplace(f);
  FaceFill& ff = it->second;
  if (!fresh) return ff;
  const FaceEntry& e = entries[f];
  ff.patch = patches.at(e.patch).get();
  const Image& im = ff.patch->image;
  const glm::vec2 size(float(im.width), float(im.height));
  const glm::vec2 t[3] = {e.uv[0] * size, e.uv[1] * size, e.uv[2] * size};
  const glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]), hi = glm::max(glm::max(t[0], t[1]), t[2]);
  ff.x0 = std::clamp(int(std::floor(lo.x - 0.5f)), 0, im.width - 1);
  ff.y0 = std::clamp(int(std::floor(lo.y - 0.5f)), 0, im.height - 1);
  ff.x1 = std::clamp(int(std::ceil(hi.x + 0.5f)), ff.x0 + 1, im.width);
  ff.y1 = std::clamp(int(std::ceil(hi.y + 0.5f)), ff.y0 + 1, im.height);
  ff.state.assign(size_t(ff.w()) * size_t(ff.y1 - ff.y0), 0);
  for (int y = ff.y0; y < ff.y1; ++y)
    for (int x = ff.x0; x < ff.x1; ++x) {
      const glm::vec2 c(float(x) + 0.5f, float(y) + 0.5f);
      if (triangle_segment_distance(t, c, c) <= 0.75f)
        ff.state[size_t(y - ff.y0) * size_t(ff.w()) + size_t(x - ff.x0)] = 1, ++ff.footprint;
    }
  if (ff.footprint == 0) {  // smaller than a texel: the texel at its centroid
    const glm::ivec2 c = texel_of(*ff.patch, (e.uv[0] + e.uv[1] + e.uv[2]) / 3.0f);
    ff.state[size_t(c.y - ff.y0) * size_t(ff.w()) + size_t(c.x - ff.x0)] = 1, ff.footprint = 1;
  }
  return ff;
}

bool Flood::is_flat(uint32_t f) const {
  const Image& im = patches.at(entries[f].patch)->image;
  return size_t(im.width) * size_t(im.height) <= 1;
}

Flood::From Flood::from_texel(uint32_t f, uint32_t i) {
  From from;
  if (is_flat(f)) {
    const Rgba8 p = patches.at(entries[f].patch)->image.pixels[0];
    from.colour = glm::vec3(p.r, p.g, p.b);
    return from;
  }
  const FaceFill& ff = fill_of(f);
  from.state = ff.state[i];
  const Rgba8 p = ff.patch->image.at(ff.x0 + int(i % uint32_t(ff.w())), ff.y0 + int(i / uint32_t(ff.w())));
  from.colour = glm::vec3(p.r, p.g, p.b);
  if (from.state == 3) from.slot = ff.slot[i], from.d = mixes[from.slot].d;
  return from;
}

void Flood::try_fill(uint32_t f, glm::ivec2 texel, const From* from, bool across) {
  // Only filled texels spread the fill: a mixed one leads up its slope, never across a line of
  // faint paint to the clicked colour beyond it.
  const bool from_mixed = from && from->state == 3;
  if (is_flat(f)) {
    if (from_mixed) return;
    if (marks.stamp[f] == flat_stamp || !close(patches.at(entries[f].patch)->image.pixels[0], clicked, tol)) return;
    marks.stamp[f] = flat_stamp;
    flat_filled.push_back(f);
    grew.push_back(f);
    return;
  }
  FaceFill& ff = fill_of(f);
  if (texel.x < ff.x0 || texel.y < ff.y0 || texel.x >= ff.x1 || texel.y >= ff.y1) return;
  const uint32_t i = uint32_t(texel.y - ff.y0) * uint32_t(ff.w()) + uint32_t(texel.x - ff.x0);
  const uint8_t state = ff.state[i];
  if (state == 0 || state == 2) return;
  const Rgba8 c = ff.patch->image.at(texel.x, texel.y);
  if (state == 1 && close(c, clicked, tol)) {
    if (from_mixed) return;
    ff.state[i] = 2;
    ++ff.filled;
    if (!ff.dirty) ff.dirty = true, grew.push_back(f);
    work.emplace_back(f, i);
    return;
  }
  if (!soft || !from) return;
  const glm::vec3 S = s(), P(c.r, c.g, c.b);
  const float d = glm::length(P - S);
  if (from_mixed) {
    // Up the slope: further from S, on the line from S through the texel it came from. Across
    // a face's edge the two texels are one point of the surface, so one slope, whichever is
    // further (the two patches' texels sit at different places along it).
    if (!across && d < from->d + 0.5f) return;
    const glm::vec3 u = (from->colour - S) / std::max(from->d, 1e-3f);
    const glm::vec3 off = (P - S) - glm::dot(P - S, u) * u;
    const float slack = std::max(4.0f, 0.2f * std::max(d, from->d));
    if (glm::dot(off, off) > slack * slack || glm::dot(P - S, u) <= 0.0f) return;
  }
  if (state == 1) {
    if (ff.slot.empty()) ff.slot.assign(ff.state.size(), kNone);
    ff.slot[i] = uint32_t(mixes.size());
    mixes.push_back(Mix{d, d});
  }
  const uint32_t k = ff.slot[i];
  if (from_mixed) {
    ups.push_back({from->slot, k, from->d});
    if (across) ups.push_back({k, from->slot, d});
  }
  if (state == 3) return;
  ff.state[i] = 3;
  ++ff.mixed;
  if (!ff.dirty) ff.dirty = true, grew.push_back(f);
  work.emplace_back(f, i);
}

void Flood::settle_mixes(Rgba8 f) {
  // A slope's texels in falling order of distance: each takes the farthest of those above it.
  // Links across faces' edges go both ways, so passes repeat until nothing changes (one more,
  // mostly).
  std::sort(ups.begin(), ups.end(), [](const Up& a, const Up& b) { return a.d > b.d; });
  for (int pass = 0; pass < 64; ++pass) {
    bool changed = false;
    for (const Up& u : ups) {
      Mix& below = mixes[u.from];
      const float far = mixes[u.to].far;
      if (far > below.far) below.far = far, changed = true;
    }
    if (!changed) break;
  }
  const glm::vec3 fs = glm::vec3(f.r, f.g, f.b) - s();
  const float step = std::max(std::abs(fs.x), std::max(std::abs(fs.y), std::abs(fs.z)));
  for (auto& [face, ff] : fills) {
    if (!ff.mixed) continue;
    for (size_t i = 0; i < ff.state.size(); ++i)
      if (ff.state[i] == 3 && share(ff, uint32_t(i)) * step < 0.5f) ff.state[i] = 1, --ff.mixed;
  }
}

glm::vec2 Flood::edge_uv(uint32_t f, int a, int b, float m) const {
  const FaceEntry& e = entries[f];
  const float wa = (1.0f - m) * e.q[size_t(a)], wb = m * e.q[size_t(b)];
  return (e.uv[size_t(a)] * wa + e.uv[size_t(b)] * wb) / (wa + wb);
}

float Flood::edge_texels(uint32_t g, int a, int b) const {
  const Image& im = patches.at(entries[g].patch)->image;
  const glm::vec2 size(float(im.width), float(im.height));
  return glm::length((entries[g].uv[size_t(b)] - entries[g].uv[size_t(a)]) * size);
}

void Flood::sweep_edges(uint32_t f) {
  const bool f_flat = is_flat(f);
  const glm::uvec3 wf = topology.welded_face(f);
  for (int k = 0; k < 3; ++k) {
    const uint32_t n = topology.neighbour(f, k);
    if (n == kNoFace) continue;
    const bool n_flat = is_flat(n);
    if (n_flat && marks.stamp[n] == flat_stamp) continue;
    const glm::uvec3 wn = topology.welded_face(n);
    int na = -1, nb = -1;
    for (int j = 0; j < 3; ++j) {
      if (wn[j] == wf[k]) na = j;
      if (wn[j] == wf[(k + 1) % 3]) nb = j;
    }
    if (na < 0 || nb < 0) continue;
    if (f_flat && n_flat) {
      const From from = from_texel(f, 0);
      try_fill(n, {0, 0}, &from);
      continue;
    }
    // Enough samples for a texel step in either face.
    const float len = std::max(f_flat ? 0.0f : edge_texels(f, k, (k + 1) % 3), n_flat ? 0.0f : edge_texels(n, na, nb));
    // Samples are even in the surface parameter; under perspective (q) their UV spacing varies
    // by up to the ratio of the corners' q, so take that many more.
    auto q_ratio = [&](uint32_t g, int a, int b) {
      const float qa = entries[g].q[size_t(a)], qb = entries[g].q[size_t(b)];
      return std::max(qa, qb) / std::max(1e-6f, std::min(qa, qb));
    };
    const float stretch = std::max(q_ratio(f, k, (k + 1) % 3), q_ratio(n, na, nb));
    const int steps = std::clamp(int(std::ceil(2.0f * len * std::min(stretch, 64.0f))) + 1, 2, 1 << 16);
    const FaceFill* ff = f_flat ? nullptr : &fill_of(f);
    From from = f_flat ? from_texel(f, 0) : From{};
    for (int i = 0; i <= steps; ++i) {
      const float m = float(i) / float(steps);
      if (ff) {
        const glm::ivec2 tf = texel_of(*ff->patch, edge_uv(f, k, (k + 1) % 3, m));
        if (tf.x < ff->x0 || tf.y < ff->y0 || tf.x >= ff->x1 || tf.y >= ff->y1) continue;
        const uint32_t ti = uint32_t(tf.y - ff->y0) * uint32_t(ff->w()) + uint32_t(tf.x - ff->x0);
        if (ff->state[ti] != 2 && ff->state[ti] != 3) continue;
        from = from_texel(f, ti);
      }
      if (n_flat) {
        try_fill(n, {0, 0}, &from);
        if (from.state == 2) break;
        continue;
      }
      try_fill(n, texel_of(*fill_of(n).patch, edge_uv(n, na, nb, m)), &from, true);
    }
  }
}

void Flood::run(uint32_t seed, glm::ivec2 clicked_texel) {
  if (!is_flat(seed)) {
    // The clicked texel belongs to the face even where it lies just past the footprint's
    // half-texel margin (at a sharp corner).
    FaceFill& ff = fill_of(seed);
    if (clicked_texel.x >= ff.x0 && clicked_texel.y >= ff.y0 && clicked_texel.x < ff.x1 && clicked_texel.y < ff.y1) {
      uint8_t& st = ff.state[size_t(clicked_texel.y - ff.y0) * size_t(ff.w()) + size_t(clicked_texel.x - ff.x0)];
      if (st == 0) st = 1, ++ff.footprint;
    }
  }
  try_fill(seed, clicked_texel, nullptr);
  while (!work.empty() || !grew.empty()) {
    while (!work.empty()) {
      const auto [f, i] = work.back();
      work.pop_back();
      const From from = from_texel(f, i);
      const FaceFill& ff = fills.at(f);
      const int x = ff.x0 + int(i % uint32_t(ff.w())), y = ff.y0 + int(i / uint32_t(ff.w()));
      try_fill(f, {x + 1, y}, &from);
      try_fill(f, {x - 1, y}, &from);
      try_fill(f, {x, y + 1}, &from);
      try_fill(f, {x, y - 1}, &from);
    }
    std::vector<uint32_t> faces;
    faces.swap(grew);
    for (uint32_t f : faces)
      if (auto it = fills.find(f); it != fills.end()) it->second.dirty = false;
    for (uint32_t f : faces) sweep_edges(f);
  }
}

// Every new patch is made before any face changes (an allocation that fails leaves the document
// as it was): faces whose whole footprint filled (`whole`: one 1x1 patch), and boxes of the faces
// filled in part, in chunks of at most max_patch_size² texels (a patch each).
struct Chunks {
  std::vector<uint32_t> order, whole;
  std::vector<std::vector<TexelBox>> chunks;
};
// A face whose whole footprint filled becomes one 1x1 patch (`whole`) only when nothing of it
// stays as it was: it keeps its texels when the fill leaves its colour (`colour_on` false) or
// its patch holds material channels, unless `whole_anyway` (the eraser takes everything back).
Chunks chunk_partial_faces(const Flood& flood, const DocumentOptions& options, bool colour_on, bool whole_anyway) {
  const std::unordered_map<uint32_t, FaceFill>& fills = flood.fills;
  Chunks out;
  std::vector<uint32_t>& order = out.order;
  std::vector<uint32_t>& whole = out.whole;
  std::vector<std::vector<TexelBox>>& chunks = out.chunks;
  order = flood.flat_filled;
  for (const auto& [f, ff] : fills)
    if (ff.filled || ff.mixed) order.push_back(f);
  std::sort(order.begin(), order.end());
  const int m = std::max(1, options.gutter);
  chunks.resize(1);
  double chunk_texels = 0;
  const double chunk_limit = double(options.max_patch_size) * double(options.max_patch_size);
  for (uint32_t f : order) {
    auto fit = fills.find(f);
    if (fit == fills.end() || (fit->second.filled == fit->second.footprint &&
                               (whole_anyway || (colour_on && !fit->second.patch->has_channels())))) {
      whole.push_back(f);
      continue;
    }
    const FaceFill& ff = fit->second;
    TexelBox b;
    b.src = &ff.patch->image;
    b.x0 = ff.x0 - m, b.y0 = ff.y0 - m, b.x1 = ff.x1 + m, b.y1 = ff.y1 + m;  // edge texels repeat past the image
    b.faces = {f};
    const double texels = double(b.x1 - b.x0) * double(b.y1 - b.y0);
    if (!chunks.back().empty() && chunk_texels + texels > chunk_limit) chunks.emplace_back(), chunk_texels = 0;
    chunk_texels += texels;
    chunks.back().push_back(std::move(b));
  }
  return out;
}

// Each chunk's boxes copied into one image, each face's filled texels recoloured in its copy.
// What the fill paints: the colour (unless off) and the material channels' lanes (paint.h
// set_channels).
struct FillPaint {
  bool colour = true;
  std::array<uint8_t, kChannels> lanes{};
  std::array<Rgba8, kChannels> value{};
};
struct Made {
  Image image;
  std::array<Image, kChannels> channels;
  std::vector<glm::ivec2> at;
};
std::vector<Made> recolour(const Document& doc, const Flood& flood, std::vector<std::vector<TexelBox>>& chunks,
                           const FillOp& op, Rgba8 colour, bool erase_imported, const FillPaint& fp) {
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::vector<FaceEntry>& imported = doc.import_entries();
  const std::unordered_map<PatchId, PatchPtr>& patches = doc.patches();
  const std::unordered_map<uint32_t, FaceFill>& fills = flood.fills;
  const glm::vec3 S = flood.s(), F(colour.r, colour.g, colour.b);
  // What a filled texel (x, y) of face f's current patch becomes: the colour, or for the eraser
  // the imported texture at the centre of that texel on the surface (bilinear). Set up per face.
  auto fill_of_face = [&](uint32_t f) {
    const FaceEntry& e = entries[f];
    const FaceEntry& be = imported[f];
    const Image& im = patches.at(e.patch)->image;
    const Image* base = erase_imported ? &patches.at(be.patch)->image : nullptr;
    const glm::vec2 size(float(im.width), float(im.height));
    const glm::vec2 t0 = e.uv[0] * size, e1 = e.uv[1] * size - t0, e2 = e.uv[2] * size - t0;
    const float den = e1.x * e2.y - e2.x * e1.y;
    return [=, &e, &be](int x, int y) {
      if (!base) return colour;
      if (std::abs(den) < 1e-12f) return sample_bilinear(*base, be.uv[0]);
      const glm::vec2 p = glm::vec2(float(x) + 0.5f, float(y) + 0.5f) - t0;
      const float l1 = (p.x * e2.y - e2.x * p.y) / den, l2 = (e1.x * p.y - p.x * e1.y) / den;
      // Affine in the patch is perspective on the surface (FaceEntry::q): b_k ~ l_k / q_k.
      glm::vec3 b(std::clamp(1.0f - l1 - l2, 0.0f, 1.0f) / e.q[0], std::clamp(l1, 0.0f, 1.0f) / e.q[1],
                  std::clamp(l2, 0.0f, 1.0f) / e.q[2]);
      b /= std::max(1e-12f, b.x + b.y + b.z);
      return sample_bilinear(*base, be.uv_at(b));
    };
  };
  std::vector<Made> made;  // per chunk: image, channels, box corners
  for (std::vector<TexelBox>& partial : chunks) {
    if (partial.empty()) continue;
    std::vector<glm::ivec2> at;
    Image img = pack_texel_boxes(partial, at);
    std::array<bool, kChannels> force{};
    for (int k = 0; k < kChannels; ++k) force[size_t(k)] = fp.lanes[size_t(k)] && !op.erase;
    std::array<Image, kChannels> ch = pack_channel_boxes(
        partial, at, {img.width, img.height}, [&](const TexelBox& b) { return fills.at(b.faces[0]).patch; }, force);
    auto channels_at = [&](int x, int y, float t) {
      for (int k = 0; k < kChannels; ++k)
        if (fp.lanes[size_t(k)] && !ch[size_t(k)].empty())
          mix_lanes(ch[size_t(k)].at(x, y), fp.value[size_t(k)], t, fp.lanes[size_t(k)]);
    };
    // Recolour each face's filled texels in its copy. Texels just outside the footprint (and the
    // copy's margin) are read only by filtering at the face's edge, by a client's wider
    // minification footprint most: next to filled texels they get the fill too (two rings), or a
    // line of the old colour would show along the face's edges.
    for (size_t i = 0; i < partial.size(); ++i) {
      const uint32_t f = partial[i].faces[0];
      const FaceFill& ff = fills.at(f);
      const auto fill_at = fill_of_face(f);
      const int bx0 = partial[i].x0, by0 = partial[i].y0, bw = partial[i].x1 - bx0, bh = partial[i].y1 - by0;
      std::vector<uint8_t> mask(size_t(bw) * size_t(bh), 0);  // the copy's box: FaceFill::state's values
      for (int y = ff.y0; y < ff.y1; ++y)
        for (int x = ff.x0; x < ff.x1; ++x)
          mask[size_t(y - by0) * size_t(bw) + size_t(x - bx0)] = ff.state[size_t(y - ff.y0) * size_t(ff.w()) + size_t(x - ff.x0)];
      auto paint = [&](uint32_t cell) {
        const int cx = int(cell % uint32_t(bw)), cy = int(cell / uint32_t(bw));
        if (fp.colour) img.at(at[i].x + cx, at[i].y + cy) = fill_at(bx0 + cx, by0 + cy);
        channels_at(at[i].x + cx, at[i].y + cy, 1.0f);
      };
      // A mixed texel P takes the fill in place of its share t of S: P + t (F - S).
      std::vector<float> shares(mask.size(), -1.0f);
      auto unmix = [&](uint32_t cell, float t) {
        const int cx = int(cell % uint32_t(bw)), cy = int(cell / uint32_t(bw));
        const Rgba8& p = ff.patch->image.at(std::clamp(bx0 + cx, 0, ff.patch->image.width - 1),
                                            std::clamp(by0 + cy, 0, ff.patch->image.height - 1));
        const glm::vec3 r = glm::clamp(glm::vec3(p.r, p.g, p.b) + t * (F - S), glm::vec3(0.0f), glm::vec3(255.0f));
        Rgba8& o = img.at(at[i].x + cx, at[i].y + cy);
        if (fp.colour) o = Rgba8{uint8_t(r.x + 0.5f), uint8_t(r.y + 0.5f), uint8_t(r.z + 0.5f), o.a};
        if (shares[cell] < 0.0f) channels_at(at[i].x + cx, at[i].y + cy, t);  // once per texel
        shares[cell] = t;
      };
      for (uint32_t cell = 0; cell < mask.size(); ++cell) {
        if (mask[cell] == 2) paint(cell);
        if (mask[cell] == 3) {
          const int cx = int(cell % uint32_t(bw)), cy = int(cell / uint32_t(bw));
          unmix(cell, flood.share(ff, uint32_t(by0 + cy - ff.y0) * uint32_t(ff.w()) + uint32_t(bx0 + cx - ff.x0)));
        }
      }
      for (int ring = 0; ring < 2; ++ring)
        for (uint32_t cell : touching_filled(mask, bw, bh, 0)) mask[cell] = 2, paint(cell);
      // Outside the footprint next to mixed texels (only filtering reads there): the mean share
      // of the mixed texels beside, two rings.
      for (int ring = 0; ring < 2 && ff.mixed; ++ring) {
        std::vector<std::pair<uint32_t, float>> next;
        for (uint32_t cell = 0; cell < mask.size(); ++cell) {
          if (mask[cell] != 0) continue;
          const int cx = int(cell % uint32_t(bw)), cy = int(cell / uint32_t(bw));
          float sum = 0.0f;
          int n = 0;
          for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
              const int xx = cx + dx, yy = cy + dy;
              if (xx < 0 || yy < 0 || xx >= bw || yy >= bh) continue;
              const float t = shares[size_t(yy) * size_t(bw) + size_t(xx)];
              if (t >= 0.0f) sum += t, ++n;
            }
          if (n) next.emplace_back(cell, sum / float(n));
        }
        for (auto [cell, t] : next) mask[cell] = 3, unmix(cell, t);
      }
    }
    made.push_back({std::move(img), std::move(ch), std::move(at)});
  }
  return made;
}

}  // namespace

std::optional<Rgba8> Document::pick_color(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return std::nullopt;
  auto hit = rays_->first_hit(ray_through(camera, point));
  if (!hit) return std::nullopt;
  hit = leaf_of(*hit);
  const FaceEntry& e = entries_[hit->face];
  return sample_nearest(*patches_.at(e.patch), e.uv_at(hit->bary));
}

std::optional<std::array<Rgba8, kChannels>> Document::pick_channels(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return std::nullopt;
  auto hit = rays_->first_hit(ray_through(camera, point));
  if (!hit) return std::nullopt;
  hit = leaf_of(*hit);
  const FaceEntry& e = entries_[hit->face];
  const Patch& p = *patches_.at(e.patch);
  std::array<Rgba8, kChannels> out{};
  for (int k = 0; k < kChannels; ++k)
    if (p.channel[size_t(k)]) out[size_t(k)] = sample_nearest(*p.channel[size_t(k)], e.uv_at(hit->bary));
  return out;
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
  {
    const MaterialPaint& m = op.material;
    if (!m.color && !m.channels() && !op.erase) return OpError{"bad_value", "the fill paints no channel (colour off and no material value)"};
    if (std::string why = m.problem(); !why.empty()) return OpError{"bad_value", why};
  }
  auto hit = rays_->first_hit(ray_through(op.camera, op.point));
  if (!hit) return OpError{"off_model", "nothing of the model under the fill point"};
  hit = leaf_of(*hit);
  const uint32_t seed = hit->face;
  const FaceEntry& se = entries_[seed];
  const Rgba8 clicked = sample_nearest(*patches_.at(se.patch), se.uv_at(hit->bary));

  // Texel-exact (beyond the paper's per-face rule, PROTOCOL.md §4.2): the filled region is the
  // clicked colour's connected texels, within the region bounded by boundary edges, across faces
  // and patches. Each face's footprint is the texels of its patch within 3/4 of a texel of its UV
  // triangle (every texel bilinear filtering reads for a point of the face); the flood runs 4-connected inside a footprint and crosses to a neighbour face
  // along their shared edge (sampled perspective-correctly in both faces' UVs). A face whose
  // whole footprint filled becomes one 1x1 patch of the colour; a face filled in part gets a
  // copy of its texels with the filled ones recoloured (one new patch for all such faces).
  const int tolerance = op.tolerance >= 0 ? op.tolerance : options_.fill_tolerance;
  Flood flood{entries_, patches_, topology_, marks_, tolerance, clicked, marks_.next(), !op.erase, {}, {}, {}, {}, {}, {}};
  flood.run(seed, texel_of(*patches_.at(se.patch), se.uv_at(hit->bary)));
  if (!op.erase) flood.settle_mixes(op.color);
  // The eraser also takes the stroke's anti-aliased rim: a texel of a face's footprint next to
  // (8-connected) a filled one and not of the clicked colour is filled too, once; painted edges
  // are one texel soft, so no fringe of the old paint is left around the region.
  if (op.erase)
    for (auto& [f, ff] : flood.fills)
      if (ff.filled)
        for (uint32_t i : touching_filled(ff.state, ff.w(), ff.y1 - ff.y0, 1)) ff.state[i] = 2, ++ff.filled;
  FillPaint fp;
  set_channels(op.material, op.erase, fp.colour, fp.lanes, fp.value);
  Chunks c = chunk_partial_faces(flood, options_, fp.colour, op.erase);
  // The eraser (FillOp::erase): the base colour after a dunk, else the imported look: a whole
  // face takes its imported entry back, a part of one the imported texture at each texel.
  const bool erase_imported = op.erase && !dunked();
  const Rgba8 colour = op.erase ? base_color() : Rgba8{op.color.r, op.color.g, op.color.b, 255};
  std::vector<Made> made = recolour(*this, flood, c.chunks, op, colour, erase_imported, fp);
  d.faces.reserve(d.faces.size() + c.order.size());
  if (!c.whole.empty() && erase_imported) {
    for (uint32_t f : c.whole) set_entry(d, f, import_entries_[f]);
  } else if (!c.whole.empty()) {
    // One 1x1 patch per look: the colour (a one-texel face's own when the fill leaves the colour)
    // and each channel's pair (a one-texel face's own, with the fill's lanes over it).
    std::map<LookKey, PatchPtr> flats;
    for (uint32_t f : c.whole) {
      const PatchPtr flat = one_texel_patch(d, flats, *patches_.at(entries_[f].patch), fp.colour, colour, fp.lanes, fp.value);
      set_entry(d, f, flat_entry(flat->id));
    }
  }
  size_t ci = 0;
  for (std::vector<TexelBox>& partial : c.chunks) {
    if (partial.empty()) continue;
    Made& mk = made[ci++];
    auto& at = mk.at;
    PatchPtr np = add_patch(std::move(mk.image), std::move(mk.channels));
    d.new_patches.push_back(np);
    remap_to_packed(d, partial, at, *np);
  }
  if (d.faces.empty()) return OpError{"off_model", "nothing of the clicked colour to fill"};
  echo_twins(d);  // before the repack, which would otherwise move a twin's old entry first
  repack_sources(d);
  return std::nullopt;
}

}  // namespace chameleon
