// Atlas building: trim, pack, resample (over the size limit), fill gutters, remap UVs.
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <unordered_map>

#include "export.h"

namespace chameleon {

namespace {

// One rectangle of one patch, packed on its own: the inclusive texel box its faces can sample.
struct Source {
  PatchId id = 0;
  const Image* image = nullptr;
  const Patch* patch = nullptr;
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  int w() const { return x1 - x0 + 1; }
  int h() const { return y1 - y0 + 1; }
};

int floor_i(double v) { return int(std::floor(v)); }

// Inclusive texel box.
struct Box {
  int x0 = std::numeric_limits<int>::max(), y0 = std::numeric_limits<int>::max();
  int x1 = std::numeric_limits<int>::min(), y1 = std::numeric_limits<int>::min();
  bool empty() const { return x1 < x0; }
  void add(const Box& b) {
    x0 = std::min(x0, b.x0); y0 = std::min(y0, b.y0);
    x1 = std::max(x1, b.x1); y1 = std::max(y1, b.y1);
  }
  // Atlas texels the box takes with its gutter.
  double cost(int g) const { return empty() ? 0.0 : double(x1 - x0 + 1 + 2 * g) * double(y1 - y0 + 1 + 2 * g); }
};
Box unite(Box a, const Box& b) { a.add(b); return a; }
// True when the boxes, each grown by `pad`, touch or overlap.
bool near(const Box& a, const Box& b, int pad) {
  return a.x0 - pad <= b.x1 + pad && b.x0 - pad <= a.x1 + pad && a.y0 - pad <= b.y1 + pad && b.y0 - pad <= a.y1 + pad;
}

struct UnionFind {
  std::vector<uint32_t> p;
  explicit UnionFind(size_t n) : p(n) { std::iota(p.begin(), p.end(), 0u); }
  uint32_t find(uint32_t a) {
    while (p[a] != a) a = p[a] = p[p[a]];
    return a;
  }
  bool unite(uint32_t a, uint32_t b) {
    a = find(a); b = find(b);
    if (a == b) return false;
    p[std::max(a, b)] = std::min(a, b);
    return true;
  }
};

// Splitting a patch into rectangles. Splits must save at least this share of the parent's
// atlas texels (gutters included), and a patch never yields more than kMaxRectsPerPatch.
constexpr double kSplitGain = 0.08;
constexpr size_t kMaxRectsPerPatch = 64;
constexpr size_t kMaxRects = 4000;  // over all patches; past it the most split patches collapse

// Recursive bisection of one cluster (SAH-like): along x and along y, faces ordered by their
// box centres, the cut minimising the two halves' atlas texels. Splits while that saves at least
// kSplitGain of the parent's texels. The halves may overlap (faces straddling the cut keep their
// whole footprint), which only duplicates texels.
void bisect(const std::vector<Box>& fbox, std::vector<uint32_t>& faces, size_t lo, size_t hi, int g,
            std::vector<std::pair<size_t, size_t>>& out, size_t budget, int depth) {
  Box all;
  for (size_t i = lo; i < hi; ++i) all.add(fbox[faces[i]]);
  const size_t n = hi - lo;
  if (n < 2 || depth > 20 || out.size() + 2 > budget) { out.push_back({lo, hi}); return; }
  double best = all.cost(g) * (1.0 - kSplitGain);
  int best_axis = -1;
  size_t best_cut = 0;
  std::vector<double> prefix(n);
  for (int axis = 0; axis < 2; ++axis) {
    auto centre = [&](uint32_t f) { const Box& b = fbox[f]; return axis == 0 ? b.x0 + b.x1 : b.y0 + b.y1; };
    std::stable_sort(faces.begin() + long(lo), faces.begin() + long(hi),
                     [&](uint32_t a, uint32_t b) { return centre(a) < centre(b); });
    Box acc;
    for (size_t i = 0; i < n; ++i) { acc.add(fbox[faces[lo + i]]); prefix[i] = acc.cost(g); }
    acc = Box{};
    for (size_t i = n - 1; i >= 1; --i) {
      acc.add(fbox[faces[lo + i]]);
      double c = prefix[i - 1] + acc.cost(g);
      if (c < best) { best = c; best_axis = axis; best_cut = i; }
    }
  }
  if (best_axis < 0) { out.push_back({lo, hi}); return; }
  if (best_axis == 0) {  // the faces are sorted by y now: sort again by x
    std::stable_sort(faces.begin() + long(lo), faces.begin() + long(hi), [&](uint32_t a, uint32_t b) {
      return fbox[a].x0 + fbox[a].x1 < fbox[b].x0 + fbox[b].x1;
    });
  }
  bisect(fbox, faces, lo, lo + best_cut, g, out, budget, depth + 1);
  bisect(fbox, faces, lo + best_cut, hi, g, out, budget, depth + 1);
}

// Splits the faces of one patch (their footprint boxes fbox[faces[i]]) into rectangles: connected
// components of footprints that lie within 2 gutters of each other (so a split never pays a gutter
// it could share), clusters merged while their padded boxes overlap and merging costs no texels,
// then each cluster bisected where that saves texels. Returns, per face of `faces`, its group.
std::vector<std::vector<uint32_t>> split_patch(const std::vector<Box>& fbox, const std::vector<uint32_t>& faces,
                                               int g) {
  const size_t n = faces.size();
  if (n <= 1) return {faces};
  // Connected components over a grid of cells about one footprint in size.
  std::vector<int> sides;
  Box all;
  for (uint32_t f : faces) {
    const Box& b = fbox[f];
    all.add(b);
    sides.push_back(std::max(b.x1 - b.x0, b.y1 - b.y0) + 1 + 2 * g);
  }
  std::nth_element(sides.begin(), sides.begin() + long(n / 2), sides.end());
  const int cell = std::max(4, sides[n / 2]);
  const int cols = (all.x1 - all.x0 + 2 * g) / cell + 1, rows = (all.y1 - all.y0 + 2 * g) / cell + 1;
  UnionFind uf(n);
  std::unordered_map<uint64_t, std::vector<uint32_t>> grid;
  for (uint32_t i = 0; i < n; ++i) {
    const Box& b = fbox[faces[i]];
    const int cx0 = std::max(0, (b.x0 - g - all.x0 + g) / cell), cx1 = std::min(cols - 1, (b.x1 + g - all.x0 + g) / cell);
    const int cy0 = std::max(0, (b.y0 - g - all.y0 + g) / cell), cy1 = std::min(rows - 1, (b.y1 + g - all.y0 + g) / cell);
    for (int cy = cy0; cy <= cy1; ++cy)
      for (int cx = cx0; cx <= cx1; ++cx) {
        auto& list = grid[uint64_t(cy) * uint64_t(cols) + uint64_t(cx)];
        for (uint32_t j : list)
          if (uf.find(i) != uf.find(j) && near(b, fbox[faces[j]], g)) uf.unite(i, j);
        list.push_back(i);
      }
  }
  std::unordered_map<uint32_t, size_t> comp_of;
  std::vector<std::vector<uint32_t>> comps;
  std::vector<Box> cbox;
  for (uint32_t i = 0; i < n; ++i) {
    auto [it, fresh] = comp_of.emplace(uf.find(i), comps.size());
    if (fresh) { comps.emplace_back(); cbox.emplace_back(); }
    comps[it->second].push_back(faces[i]);
    cbox[it->second].add(fbox[faces[i]]);
  }
  // Merge clusters whose padded boxes overlap when the merged box costs no more than the two.
  if (comps.size() <= 512) {
    for (bool changed = true; changed;) {
      changed = false;
      for (size_t a = 0; a < comps.size(); ++a)
        for (size_t b = a + 1; b < comps.size(); ++b) {
          if (!near(cbox[a], cbox[b], g)) continue;
          if (unite(cbox[a], cbox[b]).cost(g) > cbox[a].cost(g) + cbox[b].cost(g)) continue;
          cbox[a].add(cbox[b]);
          comps[a].insert(comps[a].end(), comps[b].begin(), comps[b].end());
          comps.erase(comps.begin() + long(b));
          cbox.erase(cbox.begin() + long(b));
          changed = true;
          --b;
        }
    }
  }
  if (comps.size() > kMaxRectsPerPatch) return {faces};  // scattered: one box (explosion guard)
  // Bisect each cluster, within the per-patch budget.
  std::vector<std::vector<uint32_t>> out;
  for (size_t c = 0; c < comps.size(); ++c) {
    std::vector<std::pair<size_t, size_t>> parts;
    const size_t budget = kMaxRectsPerPatch - out.size() - (comps.size() - c - 1);
    bisect(fbox, comps[c], 0, comps[c].size(), g, parts, std::max<size_t>(1, budget), 0);
    for (auto [lo, hi] : parts) out.emplace_back(comps[c].begin() + long(lo), comps[c].begin() + long(hi));
  }
  return out;
}

// Area-average resampling of src's region (x0, y0, w, h) to dw x dh.
Image resample(const Image& src, int x0, int y0, int w, int h, int dw, int dh) {
  Image out(dw, dh);
  if (dw == w && dh == h) {
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) out.at(x, y) = src.at(x0 + x, y0 + y);
    return out;
  }
  struct Tap { int i; float wgt; };
  auto weights = [](int n, int dn) {
    std::vector<std::vector<Tap>> taps(static_cast<size_t>(dn));
    double step = double(n) / dn;
    for (int d = 0; d < dn; ++d) {
      double a = d * step, b = (d + 1) * step;
      for (int i = std::max(0, floor_i(a)); i < std::min(n, int(std::ceil(b))); ++i) {
        double ov = std::min(b, i + 1.0) - std::max(a, double(i));
        if (ov > 1e-9) taps[size_t(d)].push_back({i, float(ov / step)});
      }
    }
    return taps;
  };
  auto tx = weights(w, dw), ty = weights(h, dh);
  std::vector<float> row(size_t(dw) * 4 * size_t(h));  // horizontal pass
  for (int y = 0; y < h; ++y)
    for (int d = 0; d < dw; ++d) {
      float acc[4] = {0, 0, 0, 0};
      for (const Tap& t : tx[size_t(d)]) {
        const Rgba8& p = src.at(x0 + t.i, y0 + y);
        acc[0] += t.wgt * p.r; acc[1] += t.wgt * p.g; acc[2] += t.wgt * p.b; acc[3] += t.wgt * p.a;
      }
      for (int c = 0; c < 4; ++c) row[(size_t(y) * dw + d) * 4 + c] = acc[c];
    }
  auto q = [](float v) { return uint8_t(std::clamp(std::lround(v), 0l, 255l)); };
  for (int d = 0; d < dh; ++d)
    for (int x = 0; x < dw; ++x) {
      float acc[4] = {0, 0, 0, 0};
      for (const Tap& t : ty[size_t(d)])
        for (int c = 0; c < 4; ++c) acc[c] += t.wgt * row[(size_t(t.i) * dw + x) * 4 + c];
      out.at(x, d) = {q(acc[0]), q(acc[1]), q(acc[2]), q(acc[3])};
    }
  return out;
}

// Maps a point of an item's unrotated padded frame (pw x ph) to the atlas.
glm::dvec2 to_atlas(const pack::Placement& p, int ph, glm::dvec2 local) {
  if (!p.rotated) return {p.x + local.x, p.y + local.y};
  return {p.x + (ph - local.y), p.y + local.x};
}

}  // namespace

// glTF and OBJ carry plain UVs: a viewer interpolates them perspective-correctly over the face in
// 3D, where the live document interpolates (u q, v q, q) (FaceEntry::q). So the atlas holds, at
// each texel inside a face's exported UV triangle, what the live document shows at the surface
// point those UVs name: the texel's barycentrics b in the exported triangle give the patch
// coordinate sum(b q uv) / sum(b q), sampled Catmull-Rom. Faces whose corners share one q are
// already exact and keep the copied texels. Two passes: first 1.5 texels past every baked
// face's edges (the texels a bilinear tap at the edge also reads), then the faces' insides, so
// a texel inside one face never keeps a neighbour's extrapolation.
template <class SourceOf>
void bake_perspective(const ExportInput& in, Atlas& atlas, const std::vector<int>& face_item, SourceOf source_of,
                      Image& target) {
  const auto& entries = *in.entries;
  const int W = target.width, H = target.height;
  for (int pass = 0; pass < 2; ++pass) {
    const double margin = pass == 0 ? 1.5 : 0.0;
    for (size_t f = 0; f < entries.size(); ++f) {
      if (face_item[f] < 0) continue;
      const FaceEntry& e = entries[f];
      const double qmin = std::min({e.q[0], e.q[1], e.q[2]}), qmax = std::max({e.q[0], e.q[1], e.q[2]});
      if (!(qmin > 0) || qmax / qmin - 1.0 < 1e-4) continue;
      const Image& src = *source_of(size_t(face_item[f]));
      glm::dvec2 A[3];
      for (int k = 0; k < 3; ++k) A[k] = glm::dvec2(double(atlas.uvs[f][size_t(k)].x) * W, double(atlas.uvs[f][size_t(k)].y) * H);
      const double area = (A[1].x - A[0].x) * (A[2].y - A[0].y) - (A[1].y - A[0].y) * (A[2].x - A[0].x);
      if (std::abs(area) < 1e-9) continue;
      // Altitudes: b_k * h_k is the distance to the edge opposite corner k.
      double h[3];
      for (int k = 0; k < 3; ++k) {
        const glm::dvec2 a = A[(k + 1) % 3], b = A[(k + 2) % 3];
        h[k] = std::abs(area) / std::max(1e-12, glm::length(b - a));
      }
      const int x0 = std::max(0, int(std::floor(std::min({A[0].x, A[1].x, A[2].x}) - margin))),
                x1 = std::min(W - 1, int(std::ceil(std::max({A[0].x, A[1].x, A[2].x}) + margin))),
                y0 = std::max(0, int(std::floor(std::min({A[0].y, A[1].y, A[2].y}) - margin))),
                y1 = std::min(H - 1, int(std::ceil(std::max({A[0].y, A[1].y, A[2].y}) + margin)));
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const glm::dvec2 t(x + 0.5, y + 0.5);
          double b[3];
          b[0] = ((A[1].x - t.x) * (A[2].y - t.y) - (A[1].y - t.y) * (A[2].x - t.x)) / area;
          b[1] = ((A[2].x - t.x) * (A[0].y - t.y) - (A[2].y - t.y) * (A[0].x - t.x)) / area;
          b[2] = 1.0 - b[0] - b[1];
          bool keep = true;
          for (int k = 0; k < 3; ++k) keep &= b[k] * h[k] >= -margin - 1e-9;
          if (!keep) continue;
          glm::dvec2 num(0.0);
          double den = 0;
          for (int k = 0; k < 3; ++k) {
            num += b[k] * double(e.q[k]) * glm::dvec2(e.uv[size_t(k)]);
            den += b[k] * double(e.q[k]);
          }
          if (!(den > 0)) continue;
          const glm::dvec2 p = num / den * glm::dvec2(src.width, src.height) - 0.5;
          const int px = int(std::floor(p.x)), py = int(std::floor(p.y));
          const double fx = p.x - px, fy = p.y - py;
          // Catmull-Rom, as re-projection samples: the viewer filters the baked texels once more,
          // and an interpolating cubic keeps the edges that a second bilinear pass would soften.
          auto cr = [](double u, double w[4]) {
            w[0] = u * (-0.5 + u * (1.0 - 0.5 * u));
            w[1] = 1.0 + u * u * (-2.5 + 1.5 * u);
            w[2] = u * (0.5 + u * (2.0 - 1.5 * u));
            w[3] = u * u * (-0.5 + 0.5 * u);
          };
          double wx[4], wy[4];
          cr(fx, wx);
          cr(fy, wy);
          glm::dvec4 acc(0.0);
          for (int j = 0; j < 4; ++j)
            for (int i = 0; i < 4; ++i) {
              const Rgba8 c = src.at(std::clamp(px - 1 + i, 0, src.width - 1), std::clamp(py - 1 + j, 0, src.height - 1));
              acc += glm::dvec4(c.r, c.g, c.b, c.a) * (wx[i] * wy[j]);
            }
          auto q8 = [](double v) { return uint8_t(std::clamp(std::lround(v), 0l, 255l)); };
          target.at(x, y) = Rgba8{q8(acc.r), q8(acc.g), q8(acc.b), q8(acc.a)};
        }
    }
  }
}

// The colour block's layout: one texel per colour, each inside its own gutter.
struct ColourBlock {
  int cols = 0, rows = 0, cell = 1;
};

// Each face's UVs in the atlas: a one-colour face at its colour's texel, any other at its corners
// moved from its patch into its rectangle (scaled, rotated where packing rotated it).
static void set_atlas_uvs(const std::vector<FaceEntry>& entries, const std::vector<int>& face_colour,
                          const std::vector<int>& face_item, const std::vector<Source>& sources, const pack::Result& packed,
                          const std::vector<pack::Size>& content, ColourBlock cb, int g, Atlas& atlas) {
  const size_t nf = entries.size();
  const int W = atlas.width, H = atlas.height;
  atlas.uvs.resize(nf);
  for (size_t f = 0; f < nf; ++f) {
    std::array<glm::vec2, 3>& out = atlas.uvs[f];
    if (face_colour[f] >= 0) {
      const pack::Placement& p = packed.rects.back();
      int ci = face_colour[f];
      glm::dvec2 local{(ci % cb.cols) * cb.cell + g + 0.5, (ci / cb.cols) * cb.cell + g + 0.5};
      glm::dvec2 a = to_atlas(p, cb.rows * cb.cell, local);
      out.fill(glm::vec2(float(a.x / W), float(a.y / H)));
      continue;
    }
    if (face_item[f] < 0) continue;  // a paintable face: its own triangle (build_atlas)
    size_t i = size_t(face_item[f]);
    const Source& s = sources[i];
    const pack::Placement& p = packed.rects[i];
    const double sx = double(content[i].w) / s.w(), sy = double(content[i].h) / s.h();
    for (int k = 0; k < 3; ++k) {
      glm::vec2 uv = entries[f].uv[size_t(k)];
      double px = std::isfinite(uv.x) ? double(uv.x) * s.image->width : 0.5 * s.image->width;
      double py = std::isfinite(uv.y) ? double(uv.y) * s.image->height : 0.5 * s.image->height;
      glm::dvec2 local{(px - s.x0) * sx + g, (py - s.y0) * sy + g};
      glm::dvec2 a = to_atlas(p, content[i].h + 2 * g, local);
      out[size_t(k)] = glm::vec2(float(a.x / W), float(a.y / H));
    }
  }
}

// Paintable UVs (ExportOptions::paintable_uvs): each one-colour face laid out flat, its shape
// kept, in a cell of its colour with a texel of margin, cells shelf-packed into one block.
struct PaintableBlock {
  int width = 0, height = 0;
  std::vector<uint32_t> faces;
  std::vector<std::array<glm::dvec2, 3>> tri;  // per face: its corners in the block, texels
  std::vector<std::array<int, 4>> cell;        // per face: x, y, w, h of its cell
};

static PaintableBlock layout_paintable(const Mesh& mesh, const std::vector<uint32_t>& faces, double density, int max_side) {
  PaintableBlock b;
  b.faces = faces;
  if (faces.empty()) return b;
  std::vector<std::array<glm::dvec2, 3>> flat(faces.size());  // per face, in units of length
  double area = 0;
  for (size_t i = 0; i < faces.size(); ++i) {
    const glm::uvec3 t = mesh.faces[faces[i]];
    const glm::dvec3 p0(mesh.positions[t[0]]), p1(mesh.positions[t[1]]), p2(mesh.positions[t[2]]);
    const double l01 = glm::length(p1 - p0);
    const glm::dvec3 e02 = p2 - p0;
    const double cx = l01 > 0 ? glm::dot(e02, p1 - p0) / l01 : 0.0;
    const double cy = l01 > 0 ? glm::length(glm::cross(p1 - p0, e02)) / l01 : glm::length(e02);
    flat[i] = {glm::dvec2(0, 0), glm::dvec2(l01, 0), glm::dvec2(cx, cy)};
    area += 0.5 * l01 * cy;
  }
  if (!(density > 0)) density = std::sqrt(0.25 * double(max_side) * double(max_side) / std::max(2.0 * area, 1e-30));
  for (int attempt = 0; attempt < 40; ++attempt, density *= 0.8) {
    b.tri.assign(faces.size(), {});
    b.cell.assign(faces.size(), {});
    std::vector<size_t> order(faces.size());
    double total = 0;
    for (size_t i = 0; i < faces.size(); ++i) {
      order[i] = i;
      glm::dvec2 lo(1e300), hi(-1e300);
      for (const glm::dvec2& c : flat[i]) lo = glm::min(lo, c * density), hi = glm::max(hi, c * density);
      const int w = std::max(3, int(std::ceil(hi.x - lo.x)) + 2), h = std::max(3, int(std::ceil(hi.y - lo.y)) + 2);
      b.cell[i] = {0, 0, w, h};
      for (int k = 0; k < 3; ++k) b.tri[i][size_t(k)] = flat[i][size_t(k)] * density - lo + glm::dvec2(1.0);
      total += double(w) * h;
    }
    std::sort(order.begin(), order.end(), [&](size_t a, size_t c) { return b.cell[a][3] > b.cell[c][3]; });
    int width = int(std::ceil(std::sqrt(total) * 1.1));
    for (const auto& c : b.cell) width = std::max(width, c[2]);
    int x = 0, y = 0, row = 0;
    for (size_t i : order) {
      if (x + b.cell[i][2] > width) x = 0, y += row, row = 0;
      b.cell[i][0] = x, b.cell[i][1] = y;
      x += b.cell[i][2];
      row = std::max(row, b.cell[i][3]);
    }
    b.width = width, b.height = y + row;
    if (b.width <= max_side / 2 && b.height <= max_side / 2) return b;
  }
  // Too many faces for a cell of 3 x 3 texels each in half the atlas: they share colour texels.
  return PaintableBlock{};
}

// The colour block placed at p: one texel per colour inside its own gutter, which repeats it.
static void draw_colours(const std::vector<Rgba8>& colours, ColourBlock cb, const pack::Placement& p, Atlas& atlas,
                         Image& target, bool record) {
  const int bw = cb.cols * cb.cell, bh = cb.rows * cb.cell;
  for (int j = 0; j < bh; ++j)
    for (int k = 0; k < bw; ++k) {
      const size_t ci = size_t(j / cb.cell) * size_t(cb.cols) + size_t(k / cb.cell);
      const Rgba8 v = colours[std::min(ci, colours.size() - 1)];
      const int x = p.rotated ? p.x + bh - 1 - j : p.x + k, y = p.rotated ? p.y + k : p.y + j;
      if (x >= 0 && y >= 0 && x < target.width && y < target.height) target.at(x, y) = v;
    }
  if (!record) return;
  AtlasItem item;
  item.rotated = p.rotated;
  item.x = p.x; item.y = p.y; item.w = bw; item.h = bh;
  atlas.items.push_back(item);
  atlas.content_texels += colours.size();
}

// The paintable block placed at p: each cell filled with its face's colour (gutter included).
static void draw_paintable(const PaintableBlock& pb, const std::vector<Rgba8>& colour, const pack::Placement& p, int g, Atlas& atlas,
                           Image& target, bool record) {
  const int bw = pb.width + 2 * g, bh = pb.height + 2 * g;
  std::vector<int> owner(size_t(pb.width) * size_t(pb.height), -1);
  for (size_t i = 0; i < pb.faces.size(); ++i)
    for (int y = 0; y < pb.cell[i][3]; ++y)
      for (int x = 0; x < pb.cell[i][2]; ++x) owner[size_t(pb.cell[i][1] + y) * size_t(pb.width) + size_t(pb.cell[i][0] + x)] = int(i);
  auto put = [&](int x, int y, Rgba8 c) {
    if (x >= 0 && y >= 0 && x < target.width && y < target.height) target.at(x, y) = c;
  };
  for (int j = 0; j < bh; ++j)
    for (int k = 0; k < bw; ++k) {
      const int o = owner[size_t(std::clamp(j - g, 0, pb.height - 1)) * size_t(pb.width) + size_t(std::clamp(k - g, 0, pb.width - 1))];
      if (o < 0) continue;
      if (!p.rotated) put(p.x + k, p.y + j, colour[size_t(o)]);
      else put(p.x + bh - 1 - j, p.y + k, colour[size_t(o)]);
    }
  if (record) atlas.content_texels += size_t(pb.width) * size_t(pb.height);
}

static void paintable_atlas_uvs(const PaintableBlock& pb, const pack::Placement& p, int g, Atlas& atlas) {
  for (size_t i = 0; i < pb.faces.size(); ++i)
    for (int k = 0; k < 3; ++k) {
      const glm::dvec2 local = glm::dvec2(pb.cell[i][0], pb.cell[i][1]) + pb.tri[i][size_t(k)] + glm::dvec2(g);
      const glm::dvec2 a = to_atlas(p, pb.height + 2 * g, local);
      atlas.uvs[pb.faces[i]][size_t(k)] = glm::vec2(float(a.x / atlas.width), float(a.y / atlas.height));
    }
}

// Every texel no rectangle covers takes the colour of the nearest covered one (breadth first,
// 4-neighbours): a viewer's mip levels then average a rectangle with its own colours out to
// where its neighbour's gutter begins, not with the atlas's empty black.
static void fill_empty(Image& im) {
  const int W = im.width, H = im.height;
  std::vector<uint32_t> queue;
  queue.reserve(size_t(W) * size_t(H));
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      if (im.at(x, y).a != 0) queue.push_back(uint32_t(y) * uint32_t(W) + uint32_t(x));
  if (queue.empty()) return;
  for (size_t head = 0; head < queue.size(); ++head) {
    const int x = int(queue[head] % uint32_t(W)), y = int(queue[head] / uint32_t(W));
    const Rgba8 c = im.at(x, y);
    const int nx[4] = {x - 1, x + 1, x, x}, ny[4] = {y, y, y - 1, y + 1};
    for (int k = 0; k < 4; ++k) {
      if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H) continue;
      Rgba8& n = im.at(nx[k], ny[k]);
      if (n.a != 0) continue;
      n = c;
      n.a = c.a ? c.a : 255;
      queue.push_back(uint32_t(ny[k]) * uint32_t(W) + uint32_t(nx[k]));
    }
  }
}

// A one-texel patch's look: its colour and each channel's pair (0: none), and a key for it.
using Look = std::array<Rgba8, 1 + kChannels>;
static Look look_of(const Patch& p) {
  Look l{p.image.pixels[0]};
  for (int k = 0; k < kChannels; ++k)
    if (p.channel[size_t(k)]) l[size_t(k) + 1] = p.channel[size_t(k)]->image.pixels[0];
  return l;
}
static std::array<uint32_t, 1 + kChannels> look_key(const Look& l) {
  std::array<uint32_t, 1 + kChannels> k{};
  for (size_t i = 0; i < l.size(); ++i) k[i] = uint32_t(l[i].r) | uint32_t(l[i].g) << 8 | uint32_t(l[i].b) << 16 | uint32_t(l[i].a) << 24;
  return k;
}

// One source rectangle drawn at its placement: content resampled at the atlas's scale, the
// gutter repeating its border.
static void draw_source(Image& target, const Source& s, const pack::Placement& p, pack::Size content, int g,
                        const Image& src) {
  const int cw = content.w, ch = content.h, pw = cw + 2 * g, ph = ch + 2 * g;
  auto put = [&](int x, int y, Rgba8 c) {
    if (x >= 0 && y >= 0 && x < target.width && y < target.height) target.at(x, y) = c;
  };
  Image c = resample(src, s.x0, s.y0, s.w(), s.h(), cw, ch);
  for (int j = 0; j < ph; ++j)
    for (int k = 0; k < pw; ++k) {
      Rgba8 v = c.at(std::clamp(k - g, 0, cw - 1), std::clamp(j - g, 0, ch - 1));
      if (!p.rotated) put(p.x + k, p.y + j, v);
      else put(p.x + ph - 1 - j, p.y + k, v);
    }
}

// Where build_atlas placed everything.
struct Layout {
  const std::vector<Source>& sources;
  const pack::Result& packed;
  const std::vector<pack::Size>& content;
  int g;
  ColourBlock cb;
  const pack::Placement* colour_at;  // null: no colour block
  const PaintableBlock& pb;
  const pack::Placement* paintable_at;
};

static void fill_empty_like(Image& im, const Image& covered);

// Material channel k of every face, in the atlas's layout (Atlas::channels): each patch's
// channel (0 where it has none), the one-texel looks' values, and the perspective bake.
static void draw_channel(const ExportInput& in, Atlas& atlas, const Layout& lay, const std::vector<int>& face_item, int k,
                         const std::vector<Rgba8>& colour_values, const std::vector<Rgba8>& paintable_values,
                         const Image* covered) {
  static const Image none(1, 1, Rgba8{0, 0, 0, 0});
  Image& ci = atlas.channels[size_t(k)];
  ci = Image(atlas.width, atlas.height, Rgba8{0, 0, 0, 0});
  auto channel_of = [&](size_t i) -> const Image* {
    const Patch* p = lay.sources[i].patch;
    return p && p->channel[size_t(k)] ? &p->channel[size_t(k)]->image : nullptr;
  };
  for (size_t i = 0; i < lay.sources.size(); ++i)
    if (const Image* src = channel_of(i)) draw_source(ci, lay.sources[i], lay.packed.rects[i], lay.content[i], lay.g, *src);
  if (lay.colour_at) draw_colours(colour_values, lay.cb, *lay.colour_at, atlas, ci, false);
  if (lay.paintable_at) draw_paintable(lay.pb, paintable_values, *lay.paintable_at, lay.g, atlas, ci, false);
  if (covered) fill_empty_like(ci, *covered);
  bake_perspective(in, atlas, face_item, [&](size_t i) { const Image* c = channel_of(i); return c ? c : &none; }, ci);
}

// fill_empty for a channel image, whose alpha is a value: the texels `covered` (the colour
// atlas before fill_empty) leaves empty take the nearest covered texel's value.
static void fill_empty_like(Image& im, const Image& covered) {
  const int W = im.width, H = im.height;
  if (covered.width != W || covered.height != H) return;
  std::vector<uint8_t> known(size_t(W) * size_t(H));
  std::vector<uint32_t> queue;
  for (uint32_t i = 0; i < known.size(); ++i)
    if (covered.pixels[i].a != 0) known[i] = 1, queue.push_back(i);
  for (size_t head = 0; head < queue.size(); ++head) {
    const int x = int(queue[head] % uint32_t(W)), y = int(queue[head] / uint32_t(W));
    const int nx[4] = {x - 1, x + 1, x, x}, ny[4] = {y, y, y - 1, y + 1};
    for (int k = 0; k < 4; ++k) {
      if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H) continue;
      const uint32_t j = uint32_t(ny[k]) * uint32_t(W) + uint32_t(nx[k]);
      if (known[j]) continue;
      known[j] = 1;
      im.pixels[j] = im.pixels[queue[head]];
      queue.push_back(j);
    }
  }
}

Result<Atlas> build_atlas(const ExportInput& in, const ExportOptions& opts) {
  if (!in.mesh || !in.entries || !in.patches) return Error{"export_failed", "export input incomplete"};
  const Mesh& mesh = *in.mesh;
  const auto& entries = *in.entries;
  const size_t nf = mesh.faces.size();
  if (nf == 0) return Error{"export_failed", "mesh has no faces"};
  if (entries.size() != nf) return Error{"export_failed", "face entries do not match the faces"};
  const int g = std::max(opts.mipmaps ? kMipGutter : 0, opts.gutter);
  const int max_size = opts.max_size > 0 ? opts.max_size : 4096;

  // Used patches, colours, and each face's sampled texel box.
  struct Used {
    PatchId id = 0;
    const Image* image = nullptr;
    const Patch* patch = nullptr;
    std::vector<uint32_t> faces;
  };
  std::vector<Used> used;
  std::unordered_map<PatchId, size_t> used_of;
  std::vector<Box> fbox(nf);
  std::vector<Rgba8> colours;
  std::vector<int> face_item(nf, -1), face_colour(nf, -1);
  std::vector<uint32_t> paintable_faces;  // ExportOptions::paintable_uvs: one-colour faces
  std::vector<Rgba8> paintable_colour;
  std::map<std::array<uint32_t, 1 + kChannels>, int> colour_index;
  auto key = look_key;
  std::vector<Look> colour_looks, paintable_looks;  // beside colours and paintable_colour
  bool with_channel[kChannels] = {};
  for (size_t f = 0; f < nf; ++f) {
    auto it = in.patches->find(entries[f].patch);
    if (it == in.patches->end() || !it->second || it->second->image.empty())
      return Error{"export_failed", "face " + std::to_string(f) + " uses missing patch " + std::to_string(entries[f].patch)};
    const Image& im = it->second->image;
    for (int k = 0; k < kChannels; ++k) with_channel[k] |= it->second->channel[size_t(k)] != nullptr;
    if (im.width == 1 && im.height == 1 && opts.paintable_uvs) {
      paintable_faces.push_back(uint32_t(f));
      paintable_colour.push_back(im.pixels[0]);
      paintable_looks.push_back(look_of(*it->second));
      continue;
    }
    if (im.width == 1 && im.height == 1) {
      const Look l = look_of(*it->second);
      auto [ci, fresh] = colour_index.emplace(key(l), int(colours.size()));
      if (fresh) colours.push_back(im.pixels[0]), colour_looks.push_back(l);
      face_colour[f] = ci->second;
      continue;
    }
    auto [ui, fresh] = used_of.emplace(entries[f].patch, used.size());
    if (fresh) used.push_back({entries[f].patch, &im, it->second.get(), {}});
    used[ui->second].faces.push_back(uint32_t(f));
    Box& b = fbox[f];
    for (const glm::vec2& uv : entries[f].uv) {
      double px = std::isfinite(uv.x) ? double(uv.x) * im.width : 0.5 * im.width;
      double py = std::isfinite(uv.y) ? double(uv.y) * im.height : 0.5 * im.height;
      // Bilinear taps at p are floor(p - 0.5) and the next texel (clamped to the image).
      b.x0 = std::min(b.x0, std::clamp(floor_i(px - 0.5), 0, im.width - 1));
      b.x1 = std::max(b.x1, std::clamp(floor_i(px - 0.5) + 1, 0, im.width - 1));
      b.y0 = std::min(b.y0, std::clamp(floor_i(py - 0.5), 0, im.height - 1));
      b.y1 = std::max(b.y1, std::clamp(floor_i(py - 0.5) + 1, 0, im.height - 1));
    }
  }

  // Each patch trimmed into one or more rectangles (split_patch); past kMaxRects in all, the
  // patches split into the most rectangles fall back to one box each.
  std::vector<std::vector<std::vector<uint32_t>>> groups(used.size());
  size_t total_rects = 0;
  for (size_t u = 0; u < used.size(); ++u) {
    groups[u] = opts.split_patches ? split_patch(fbox, used[u].faces, g)
                                   : std::vector<std::vector<uint32_t>>{used[u].faces};
    total_rects += groups[u].size();
  }
  if (total_rects > kMaxRects) {
    std::vector<size_t> order(used.size());
    std::iota(order.begin(), order.end(), size_t(0));
    std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return groups[a].size() > groups[b].size(); });
    for (size_t u : order) {
      if (total_rects <= kMaxRects || groups[u].size() <= 1) break;
      total_rects -= groups[u].size() - 1;
      groups[u] = {used[u].faces};
    }
  }
  std::vector<Source> sources;
  for (size_t u = 0; u < used.size(); ++u)
    for (const auto& grp : groups[u]) {
      Source s;
      s.id = used[u].id;
      s.image = used[u].image;
      s.patch = used[u].patch;
      Box b;
      for (uint32_t f : grp) {
        b.add(fbox[f]);
        face_item[f] = int(sources.size());
      }
      s.x0 = b.x0; s.y0 = b.y0; s.x1 = b.x1; s.y1 = b.y1;
      sources.push_back(s);
    }

  const PaintableBlock pb = layout_paintable(mesh, paintable_faces, opts.paintable_density, max_size);
  if (pb.faces.empty())
    for (size_t i = 0; i < paintable_faces.size(); ++i) {
      auto [ci, fresh] = colour_index.emplace(key(paintable_looks[i]), int(colours.size()));
      if (fresh) colours.push_back(paintable_colour[i]), colour_looks.push_back(paintable_looks[i]);
      face_colour[paintable_faces[i]] = ci->second;
    }

  // The colour block: one texel per colour, each inside its own gutter.
  const int cell = 1 + 2 * g;
  const int ccols = colours.empty() ? 0 : int(std::ceil(std::sqrt(double(colours.size()))));
  const int crows = colours.empty() ? 0 : int((colours.size() + size_t(ccols) - 1) / size_t(ccols));

  double scale = 1.0;
  pack::Result packed;
  std::vector<pack::Size> sizes, content;
  for (int attempt = 0;; ++attempt) {
    sizes.clear();
    content.clear();
    for (const Source& s : sources) {
      int w = std::max(1, int(std::ceil(s.w() * scale - 1e-9)));
      int h = std::max(1, int(std::ceil(s.h() * scale - 1e-9)));
      content.push_back({w, h});
      sizes.push_back({w + 2 * g, h + 2 * g});
    }
    if (!pb.faces.empty()) {  // before the colour block, which stays the last rectangle
      content.push_back({0, 0});
      sizes.push_back({pb.width + 2 * g, pb.height + 2 * g});
    }
    if (!colours.empty()) {
      content.push_back({0, 0});
      sizes.push_back({ccols * cell, crows * cell});
    }
    pack::Options po;
    po.method = opts.method;
    po.power_of_two = opts.power_of_two;
    po.max_side = max_size;
    po.trim = g;
    packed = pack::pack(sizes, po);
    if (packed.ok) break;
    if (attempt >= 40 || scale < 1e-3)
      return Error{"export_failed", "patches do not fit in " + std::to_string(max_size) + "x" + std::to_string(max_size)};
    // Estimate the scale that fits at ~80 % packing density, then creep down.
    double area = 0;
    for (const auto& s : sizes) area += double(s.w) * s.h;
    double target = double(max_size) * max_size * 0.8;
    double f = attempt == 0 ? std::sqrt(target / std::max(area, 1.0)) : 0.95;
    scale *= std::clamp(f, 0.1, 0.97);
  }

  Atlas atlas;
  atlas.scale = scale;
  atlas.patch_count = used.size();
  atlas.rect_count = sources.size();
  atlas.colour_count = colours.size();
  const int W = std::max(1, packed.width), H = std::max(1, packed.height);
  atlas.width = W, atlas.height = H;
  if (opts.layout_only) {
    for (const auto& c : content) atlas.content_texels += size_t(c.w) * size_t(c.h);
    atlas.content_texels += colours.size() + size_t(pb.width) * size_t(pb.height);
    atlas.efficiency = double(atlas.content_texels) / (double(W) * H);
    return atlas;
  }
  atlas.image = Image(W, H, Rgba8{0, 0, 0, 0});
  for (size_t i = 0; i < sources.size(); ++i) {
    const Source& s = sources[i];
    const pack::Placement& p = packed.rects[i];
    const int cw = content[i].w, ch = content[i].h;
    draw_source(atlas.image, s, p, content[i], g, *s.image);
    AtlasItem item;
    item.patch = s.id;
    item.rotated = p.rotated;
    item.w = cw; item.h = ch;
    item.x = p.x + g; item.y = p.y + g;
    item.src_x = s.x0; item.src_y = s.y0; item.src_w = s.w(); item.src_h = s.h();
    atlas.items.push_back(item);
    atlas.content_texels += size_t(cw) * size_t(ch);
  }
  if (!colours.empty()) draw_colours(colours, {ccols, crows, cell}, packed.rects.back(), atlas, atlas.image, true);
  const pack::Placement* pbp = pb.faces.empty() ? nullptr : &packed.rects[sources.size()];
  if (pbp) draw_paintable(pb, paintable_colour, *pbp, g, atlas, atlas.image, true);
  atlas.efficiency = double(atlas.content_texels) / (double(W) * H);
  const Image covered = opts.mipmaps ? atlas.image : Image();  // before fill_empty
  if (opts.mipmaps) fill_empty(atlas.image);

  set_atlas_uvs(entries, face_colour, face_item, sources, packed, content, {ccols, crows, cell}, g, atlas);
  if (pbp) paintable_atlas_uvs(pb, *pbp, g, atlas);
  bake_perspective(in, atlas, face_item, [&](size_t i) { return sources[i].image; }, atlas.image);

  // Material channels in the same layout (a patch without one draws 0: nothing painted there).
  for (int k = 0; k < kChannels; ++k) {
    if (!with_channel[k]) continue;
    std::vector<Rgba8> cv, pv;
    for (const auto& l : colour_looks) cv.push_back(l[size_t(k) + 1]);
    for (const auto& l : paintable_looks) pv.push_back(l[size_t(k) + 1]);
    Layout lay{sources, packed, content, g, {ccols, crows, cell}, colours.empty() ? nullptr : &packed.rects.back(), pb, pbp};
    draw_channel(in, atlas, lay, face_item, k, cv, pv, opts.mipmaps ? &covered : nullptr);
  }
  return atlas;
}

Image bake_surface(const Image& surface, float base_roughness, float base_metalness) {
  Image out(surface.width, surface.height);
  const float r0 = std::clamp(base_roughness, 0.0f, 1.0f) * 255.0f, m0 = std::clamp(base_metalness, 0.0f, 1.0f) * 255.0f;
  auto q = [](float v) { return uint8_t(std::clamp(v, 0.0f, 255.0f) + 0.5f); };
  for (size_t i = 0; i < surface.pixels.size(); ++i) {
    const Rgba8 c = surface.pixels[i];
    // value = own x (1 - cover) + premultiplied painted value
    out.pixels[i] = Rgba8{255, q(r0 * (1.0f - float(c.g) / 255.0f) + float(c.r)), q(m0 * (1.0f - float(c.a) / 255.0f) + float(c.b)), 255};
  }
  return out;
}

Image bake_emission(const Image& emission, glm::vec3 base) {
  Image out(emission.width, emission.height);
  auto q = [](float v) { return uint8_t(std::clamp(v, 0.0f, 255.0f) + 0.5f); };
  const glm::vec3 b = glm::clamp(base, glm::vec3(0.0f), glm::vec3(1.0f)) * 255.0f;
  for (size_t i = 0; i < emission.pixels.size(); ++i) {
    const Rgba8 c = emission.pixels[i];
    const float keep = 1.0f - float(c.a) / 255.0f;
    out.pixels[i] = Rgba8{q(b.x * keep + float(c.r)), q(b.y * keep + float(c.g)), q(b.z * keep + float(c.b)), 255};
  }
  return out;
}

}  // namespace chameleon
