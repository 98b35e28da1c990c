#include "paint.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace chameleon {

bool project_face(const Mesh& mesh, uint32_t face, const glm::mat4& vp, int width, int height,
                  ScreenTri& out) {
  const glm::uvec3& f = mesh.faces[face];
  for (int k = 0; k < 3; ++k) {
    const glm::vec4 c = vp * glm::vec4(mesh.positions[f[k]], 1.0f);
    if (!(c.w > 1e-7f) || c.z < -c.w || c.z > c.w) return false;
    out.s[k] = {(c.x / c.w + 1.0f) * 0.5f * float(width), (1.0f - c.y / c.w) * 0.5f * float(height)};
    out.w[k] = c.w;
  }
  const glm::vec2 e1 = out.s[1] - out.s[0], e2 = out.s[2] - out.s[0];
  out.area2 = e1.x * e2.y - e1.y * e2.x;
  return std::isfinite(out.area2);
}

namespace {
float cross2(glm::vec2 a, glm::vec2 b) { return a.x * b.y - a.y * b.x; }

float point_segment_distance(glm::vec2 p, glm::vec2 a, glm::vec2 b) {
  const glm::vec2 ab = b - a;
  const float len2 = glm::dot(ab, ab);
  float t = len2 > 0.0f ? glm::dot(p - a, ab) / len2 : 0.0f;
  t = std::clamp(t, 0.0f, 1.0f);
  return glm::length(p - (a + ab * t));
}

bool point_in_triangle(glm::vec2 p, const glm::vec2 t[3]) {
  const float d0 = cross2(t[1] - t[0], p - t[0]);
  const float d1 = cross2(t[2] - t[1], p - t[1]);
  const float d2 = cross2(t[0] - t[2], p - t[2]);
  const bool neg = d0 < 0 || d1 < 0 || d2 < 0;
  const bool pos = d0 > 0 || d1 > 0 || d2 > 0;
  return !(neg && pos);
}

bool segments_intersect(glm::vec2 a, glm::vec2 b, glm::vec2 c, glm::vec2 d) {
  const float d1 = cross2(b - a, c - a), d2 = cross2(b - a, d - a);
  const float d3 = cross2(d - c, a - c), d4 = cross2(d - c, b - c);
  return ((d1 > 0) != (d2 > 0)) && ((d3 > 0) != (d4 > 0));
}
}  // namespace

float triangle_segment_distance(const glm::vec2 t[3], glm::vec2 a, glm::vec2 b) {
  if (point_in_triangle(a, t) || point_in_triangle(b, t)) return 0.0f;
  float best = std::numeric_limits<float>::max();
  for (int k = 0; k < 3; ++k) {
    const glm::vec2 p = t[k], q = t[(k + 1) % 3];
    if (segments_intersect(a, b, p, q)) return 0.0f;
    best = std::min({best, point_segment_distance(p, a, b), point_segment_distance(a, p, q),
                     point_segment_distance(b, p, q)});
  }
  return best;
}

bool triangle_within(const glm::vec2 t[3], std::span<const glm::vec2> line, float reach) {
  if (line.empty()) return false;
  if (line.size() == 1) return triangle_segment_distance(t, line[0], line[0]) <= reach;
  const glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]) - reach;
  const glm::vec2 hi = glm::max(glm::max(t[0], t[1]), t[2]) + reach;
  for (size_t i = 0; i + 1 < line.size(); ++i) {
    const glm::vec2 a = line[i], b = line[i + 1];
    if (std::max(a.x, b.x) < lo.x || std::min(a.x, b.x) > hi.x || std::max(a.y, b.y) < lo.y ||
        std::min(a.y, b.y) > hi.y)
      continue;
    if (triangle_segment_distance(t, a, b) <= reach) return true;
  }
  return false;
}

std::vector<glm::vec2> centre_samples(std::span<const glm::vec2> line, float radius) {
  std::vector<glm::vec2> out;
  if (line.empty()) return out;
  double total = 0.0;
  for (size_t i = 0; i + 1 < line.size(); ++i) total += double(glm::length(line[i + 1] - line[i]));
  const double step = std::max({1.0, double(radius) * 0.5, total / 4096.0});
  for (size_t i = 0; i < line.size(); ++i) {
    out.push_back(line[i]);
    if (i + 1 == line.size()) break;
    const glm::vec2 a = line[i], b = line[i + 1];
    const double len = double(glm::length(b - a));
    for (double t = step; t < len; t += step) out.push_back(a + (b - a) * float(t / len));
  }
  return out;
}

glm::mat4 frame_projection(const PatchFrame& fr, int view_width, int view_height) {
  // Camera NDC -> screen pixels -> frame coordinates -> patch NDC, all affine in (x, y):
  // [X, Y] = L [x, y] + t, applied to clip coordinates as X_c = L00 x_c + L01 y_c + t0 w_c.
  const float W = float(view_width), H = float(view_height);
  const glm::vec2 ax = fr.ax, ay = fr.ay();
  const float kx = 2.0f / (fr.x1 - fr.x0), ky = -2.0f / (fr.y1 - fr.y0);
  // screen = (W/2 (x + 1), H/2 (1 - y)); frame = (ax . screen, ay . screen).
  const float l00 = kx * ax.x * W * 0.5f, l01 = kx * ax.y * -H * 0.5f;
  const float l10 = ky * ay.x * W * 0.5f, l11 = ky * ay.y * -H * 0.5f;
  const float t0 = kx * (ax.x * W * 0.5f + ax.y * H * 0.5f - fr.x0) - 1.0f;
  const float t1 = ky * (ay.x * W * 0.5f + ay.y * H * 0.5f - fr.y0) + 1.0f;
  glm::mat4 M(1.0f);
  M[0][0] = l00, M[1][0] = l01, M[3][0] = t0;
  M[0][1] = l10, M[1][1] = l11, M[3][1] = t1;
  return M;
}

namespace {
// Coverage of the brush piece (its points mapped into frame coordinates: `line`) over the texel
// rectangle [ri0, ri0 + rw) x [rj0, rj0 + rh), maxed into `cover`.
void cover_capsule(std::vector<float>& cover, const PatchFrame& fr, std::span<const glm::vec2> line,
                   const BrushPiece& piece, float ramp, int ri0, int rj0, int rw, int rh) {
  const float sx = fr.sx(), sy = fr.sy();
  const int ri1 = ri0 + rw - 1, rj1 = rj0 + rh - 1;
  const size_t nseg = line.size() == 1 ? 1 : line.size() - 1;
  const bool rs = piece.rscale.size() == line.size(), os = piece.oscale.size() == line.size();
  for (size_t i = 0; i < nseg; ++i) {
    const size_t ib = line.size() == 1 ? 0 : i + 1;
    const glm::vec2 a = line[i], b = line[ib];
    const float ra = piece.radius * (rs ? piece.rscale[i] : 1.0f), rb = piece.radius * (rs ? piece.rscale[ib] : 1.0f);
    const float oa = os ? piece.oscale[i] : 1.0f, ob = os ? piece.oscale[ib] : 1.0f;
    if (std::max(ra, rb) <= 0.0f || std::max(oa, ob) <= 0.0f) continue;
    const float reach = std::max(ra, rb) + ramp;
    const glm::vec2 lo = glm::min(a, b) - reach, hi = glm::max(a, b) + reach;
    const int i0 = std::max(ri0, int(std::floor((lo.x - fr.x0) * sx)));
    const int i1 = std::min(ri1, int(std::ceil((hi.x - fr.x0) * sx)));
    const int j0 = std::max(rj0, int(std::floor((lo.y - fr.y0) * sy)));
    const int j1 = std::min(rj1, int(std::ceil((hi.y - fr.y0) * sy)));
    if (i0 > i1 || j0 > j1) continue;
    const glm::vec2 ab = b - a;
    const float len2 = glm::dot(ab, ab);
    const float inv_len2 = len2 > 0.0f ? 1.0f / len2 : 0.0f;
    const float reach2 = reach * reach;
    const bool even = ra == rb && oa == ob;
    for (int j = j0; j <= j1; ++j) {
      const float y = fr.y0 + (float(j) + 0.5f) / sy;
      float* row = &cover[size_t(j - rj0) * size_t(rw)];
      for (int ii = i0; ii <= i1; ++ii) {
        float& cv = row[ii - ri0];
        if (cv >= 1.0f) continue;  // consecutive segments overlap: most texels are done already
        const glm::vec2 ap = glm::vec2(fr.x0 + (float(ii) + 0.5f) / sx, y) - a;
        const float t = std::clamp(glm::dot(ap, ab) * inv_len2, 0.0f, 1.0f);
        const glm::vec2 off = ap - ab * t;
        const float d2 = glm::dot(off, off);
        if (d2 >= reach2) continue;
        if (even) {
          cv = std::max(cv, oa * brush_coverage(std::sqrt(d2), ra, ramp, piece.hardness));
        } else {
          const float r = ra + (rb - ra) * t, o = oa + (ob - oa) * t;
          if (r > 0.0f) cv = std::max(cv, o * brush_coverage(std::sqrt(d2), r, ramp, piece.hardness));
        }
      }
    }
  }
}

float max_scale(const std::vector<float>& s) {
  float m = s.empty() ? 1.0f : 0.0f;
  for (float v : s) m = std::max(m, v);
  return m;
}
}  // namespace

bool ScreenSource::sample(glm::vec2 p, Rgba8& out) const {
  if (!image || image->empty()) return false;
  const glm::vec2 q = p + shift - origin - 0.5f;
  const float fx = std::floor(q.x), fy = std::floor(q.y), ax = q.x - fx, ay = q.y - fy;
  const int x0 = int(fx), y0 = int(fy);
  if (x0 < -1 || y0 < -1 || x0 >= image->width || y0 >= image->height) return false;
  // Straight alpha: the colour is the alpha-weighted mean of the model's pixels among the four.
  float r = 0, g = 0, b = 0, w = 0;
  for (int k = 0; k < 4; ++k) {
    const int x = std::clamp(x0 + (k & 1), 0, image->width - 1), y = std::clamp(y0 + (k >> 1), 0, image->height - 1);
    const Rgba8 c = image->at(x, y);
    const float wk = ((k & 1) ? ax : 1.0f - ax) * ((k >> 1) ? ay : 1.0f - ay) * float(c.a);
    r += wk * float(c.r), g += wk * float(c.g), b += wk * float(c.b), w += wk;
  }
  if (w <= 0.0f) return false;
  out = Rgba8{uint8_t(std::clamp(r / w + 0.5f, 0.0f, 255.0f)), uint8_t(std::clamp(g / w + 0.5f, 0.0f, 255.0f)),
              uint8_t(std::clamp(b / w + 0.5f, 0.0f, 255.0f)), 255};
  return true;
}

bool ScreenSource::sample_lanes(glm::vec2 p, Rgba8& out) const {
  if (!image || !mask || image->empty() || mask->width != image->width || mask->height != image->height) return false;
  const glm::vec2 q = p + shift - origin - 0.5f;
  const float fx = std::floor(q.x), fy = std::floor(q.y), ax = q.x - fx, ay = q.y - fy;
  const int x0 = int(fx), y0 = int(fy);
  if (x0 < -1 || y0 < -1 || x0 >= image->width || y0 >= image->height) return false;
  float v[4] = {0, 0, 0, 0}, w = 0;
  for (int k = 0; k < 4; ++k) {
    const int x = std::clamp(x0 + (k & 1), 0, image->width - 1), y = std::clamp(y0 + (k >> 1), 0, image->height - 1);
    const Rgba8 c = image->at(x, y);
    const float wk = ((k & 1) ? ax : 1.0f - ax) * ((k >> 1) ? ay : 1.0f - ay) * float(mask->at(x, y).a);
    v[0] += wk * float(c.r), v[1] += wk * float(c.g), v[2] += wk * float(c.b), v[3] += wk * float(c.a), w += wk;
  }
  if (w <= 0.0f) return false;
  auto q8 = [&](float t) { return uint8_t(std::clamp(t / w + 0.5f, 0.0f, 255.0f)); };
  out = Rgba8{q8(v[0]), q8(v[1]), q8(v[2]), q8(v[3])};
  return true;
}

void paint_capsule(Image& img, const PatchFrame& fr, const BrushPiece& piece, Rgba8 colour, float opacity,
                   std::span<const PriorPiece> prior, const Image* source, const ScreenSource* screen, uint8_t lanes,
                   std::span<const LaneTarget> also) {
  if (img.empty() || piece.points.empty() || opacity <= 0.0f) return;
  // Work in frame coordinates (a rotation of the screen: distances are unchanged).
  std::vector<glm::vec2> frame_line(piece.points.size());
  for (size_t i = 0; i < piece.points.size(); ++i) frame_line[i] = fr.to_frame(piece.points[i]);
  const std::span<const glm::vec2> line(frame_line);
  const float sx = fr.sx(), sy = fr.sy();
  // Coverage ramps over one texel (in the denser direction) around the radius.
  const float ramp = 1.0f / std::max(sx, sy);
  const float reach = piece.radius * max_scale(piece.rscale) + ramp;
  // Coverage is kept only over the stroke's own rectangle of texels, not the whole patch.
  glm::vec2 slo(1e30f), shi(-1e30f);
  for (const glm::vec2& p : line) slo = glm::min(slo, p), shi = glm::max(shi, p);
  const int ri0 = std::max(0, int(std::floor((slo.x - reach - fr.x0) * sx)));
  const int ri1 = std::min(img.width - 1, int(std::ceil((shi.x + reach - fr.x0) * sx)));
  const int rj0 = std::max(0, int(std::floor((slo.y - reach - fr.y0) * sy)));
  const int rj1 = std::min(img.height - 1, int(std::ceil((shi.y + reach - fr.y0) * sy)));
  if (ri0 > ri1 || rj0 > rj1) return;
  const int rw = ri1 - ri0 + 1, rh = rj1 - rj0 + 1;
  std::vector<float> cover(size_t(rw) * size_t(rh), 0.0f);
  cover_capsule(cover, fr, line, piece, ramp, ri0, rj0, rw, rh);
  // Earlier pieces of the gesture, where they reach this rectangle.
  std::vector<float> before;
  for (const PriorPiece& pp : prior) {
    std::vector<glm::vec2> fl;
    fl.reserve(pp.points.size());
    for (const glm::vec2& q : pp.points) fl.push_back(fr.to_frame(q));
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (const glm::vec2& q : fl) lo = glm::min(lo, q), hi = glm::max(hi, q);
    const float r = pp.radius * max_scale(pp.rscale) + ramp;
    if (fl.empty() || (hi.x + r - fr.x0) * sx < float(ri0) || (lo.x - r - fr.x0) * sx > float(ri1 + 1) ||
        (hi.y + r - fr.y0) * sy < float(rj0) || (lo.y - r - fr.y0) * sy > float(rj1 + 1))
      continue;
    if (before.empty()) before.assign(cover.size(), 0.0f);
    cover_capsule(before, fr, fl, pp, ramp, ri0, rj0, rw, rh);
  }
  if (!before.empty())
    for (size_t i = 0; i < cover.size(); ++i) {
      const float a0 = opacity * before[i], a1 = opacity * std::max(before[i], cover[i]);
      // cover[] becomes the blend weight itself, opacity folded in below as 1.
      cover[i] = a0 >= 1.0f ? 0.0f : (a1 - a0) / (1.0f - a0);
    }
  if (!before.empty()) opacity = 1.0f;
  auto mix = [](uint8_t d, uint8_t s, float a) {
    return uint8_t(float(d) + (float(s) - float(d)) * a + 0.5f);
  };
  const bool from_source = source && source->width == img.width && source->height == img.height;
  for (int j = 0; j < rh; ++j)
    for (int ii = 0; ii < rw; ++ii) {
      float a = cover[size_t(j) * size_t(rw) + size_t(ii)] * opacity;
      if (a <= 0.0f) continue;
      for (const LaneTarget& t : also) {
        Rgba8 v = t.value;
        if (t.screen) {
          const glm::vec2 f(fr.x0 + (float(ri0 + ii) + 0.5f) / sx, fr.y0 + (float(rj0 + j) + 0.5f) / sy);
          if (!t.screen->sample_lanes(f.x * fr.ax + f.y * fr.ay(), v)) continue;
        }
        mix_lanes(t.image->at(ri0 + ii, rj0 + j), v, a, t.lanes);
      }
      Rgba8& p = img.at(ri0 + ii, rj0 + j);
      Rgba8 c = from_source ? source->at(ri0 + ii, rj0 + j) : colour;
      if (screen) {
        // The texel's centre on the screen (frame coordinates rotated back).
        const glm::vec2 f(fr.x0 + (float(ri0 + ii) + 0.5f) / sx, fr.y0 + (float(rj0 + j) + 0.5f) / sy);
        if (!screen->sample(f.x * fr.ax + f.y * fr.ay(), c)) continue;
        if (screen->weighted) a = 1.0f;
      }
      if (lanes) {
        mix_lanes(p, c, a, lanes);
        continue;
      }
      p.r = mix(p.r, c.r, a);
      p.g = mix(p.g, c.g, a);
      p.b = mix(p.b, c.b, a);
      p.a = 255;
    }
}

namespace {
// The segments of brush pieces, binned on a grid of screen cells so that a texel tests only the
// few that can reach it.
struct SegmentGrid {
  struct Seg {
    glm::vec2 a, ab;
    float inv_len2, ra, rb, oa, ob, hardness;
    bool even;
  };
  std::vector<Seg> segs;
  glm::vec2 origin{0.0f};
  float cell = 8.0f;
  int nx = 0, ny = 0;
  // Segment ids by cell, compressed: cell c's are ids[start[c] .. start[c + 1]) once finish()ed.
  std::vector<std::pair<uint32_t, uint32_t>> pairs;  // (cell, segment) while adding
  std::vector<uint32_t> start, ids;
  std::vector<uint8_t> solid;  // cells the brush covers wholly at full strength

  void layout(glm::vec2 lo, glm::vec2 hi, float reach) {
    cell = std::max(4.0f, 0.5f * reach);
    // At most 256 cells a side: a huge stroke takes coarser cells.
    cell = std::max(cell, std::max(hi.x - lo.x, hi.y - lo.y) / 256.0f);
    origin = lo;
    nx = std::max(1, int(std::ceil((hi.x - lo.x) / cell)));
    ny = std::max(1, int(std::ceil((hi.y - lo.y) / cell)));
  }
  // Drops the segments that cannot reach any point of their cell and marks the cells some
  // segment covers wholly at full strength (the distance to a segment is convex, so its largest
  // value over a cell is at a corner).
  void finish(float ramp_max) {
    const float half_diag = cell * 0.70710678f;
    auto dist = [](glm::vec2 q, const Seg& g) {
      const glm::vec2 ap = q - g.a;
      const float t = std::clamp(glm::dot(ap, g.ab) * g.inv_len2, 0.0f, 1.0f);
      return glm::length(ap - g.ab * t);
    };
    solid.assign(size_t(nx) * size_t(ny), 0);
    std::vector<std::pair<uint32_t, uint32_t>> kept;
    kept.reserve(pairs.size());
    for (const auto& [c, id] : pairs) {
      const Seg& g = segs[id];
      const glm::vec2 lo = origin + cell * glm::vec2(float(c % uint32_t(nx)), float(c / uint32_t(nx)));
      if (dist(lo + 0.5f * cell, g) - half_diag >= std::max(g.ra, g.rb) + ramp_max) continue;
      kept.push_back({c, id});
      if (!g.even || g.oa < 1.0f) continue;
      const float fr = std::min(g.ra - 0.5f * ramp_max, g.hardness < 1.0f ? g.hardness * g.ra : g.ra);
      if (fr > 0.0f && dist(lo, g) <= fr && dist(lo + glm::vec2(cell, 0.0f), g) <= fr &&
          dist(lo + glm::vec2(0.0f, cell), g) <= fr && dist(lo + glm::vec2(cell), g) <= fr)
        solid[c] = 1;
    }
    pairs.swap(kept);
    start.assign(size_t(nx) * size_t(ny) + 1, 0);
    for (const auto& [c, id] : pairs) ++start[c + 1];
    for (size_t c = 1; c < start.size(); ++c) start[c] += start[c - 1];
    ids.resize(pairs.size());
    std::vector<uint32_t> at(start.begin(), start.end() - 1);
    for (const auto& [c, id] : pairs) ids[at[c]++] = id;  // segments stay in order within a cell
    pairs.clear();
  }
  void add(const BrushPiece& piece, float ramp_max) {
    const std::vector<glm::vec2>& line = piece.points;
    const size_t nseg = line.size() == 1 ? 1 : line.size() - 1;
    const bool rs = piece.rscale.size() == line.size(), os = piece.oscale.size() == line.size();
    for (size_t i = 0; i < nseg; ++i) {
      const size_t ib = line.size() == 1 ? 0 : i + 1;
      Seg g;
      g.a = line[i];
      g.ab = line[ib] - line[i];
      const float len2 = glm::dot(g.ab, g.ab);
      g.inv_len2 = len2 > 0.0f ? 1.0f / len2 : 0.0f;
      g.ra = piece.radius * (rs ? piece.rscale[i] : 1.0f), g.rb = piece.radius * (rs ? piece.rscale[ib] : 1.0f);
      g.oa = os ? piece.oscale[i] : 1.0f, g.ob = os ? piece.oscale[ib] : 1.0f;
      g.hardness = piece.hardness;
      g.even = g.ra == g.rb && g.oa == g.ob;
      if (std::max(g.ra, g.rb) <= 0.0f || std::max(g.oa, g.ob) <= 0.0f) continue;
      const float reach = std::max(g.ra, g.rb) + ramp_max;
      const glm::vec2 lo = glm::min(line[i], line[ib]) - reach, hi = glm::max(line[i], line[ib]) + reach;
      const int cx0 = std::max(0, int(std::floor((lo.x - origin.x) / cell))), cx1 = std::min(nx - 1, int(std::floor((hi.x - origin.x) / cell)));
      const int cy0 = std::max(0, int(std::floor((lo.y - origin.y) / cell))), cy1 = std::min(ny - 1, int(std::floor((hi.y - origin.y) / cell)));
      if (cx0 > cx1 || cy0 > cy1) continue;
      const uint32_t id = uint32_t(segs.size());
      segs.push_back(g);
      for (int cy = cy0; cy <= cy1; ++cy)
        for (int cx = cx0; cx <= cx1; ++cx) pairs.push_back({uint32_t(cy * nx + cx), id});
    }
  }
  // The brush's coverage at screen point q (the maximum over segments), as cover_capsule has it.
  float coverage(glm::vec2 q, float ramp) const {
    const int cx = int(std::floor((q.x - origin.x) / cell)), cy = int(std::floor((q.y - origin.y) / cell));
    if (cx < 0 || cy < 0 || cx >= nx || cy >= ny) return 0.0f;
    float cv = 0.0f;
    const size_t c = size_t(cy) * size_t(nx) + size_t(cx);
    if (solid[c]) return 1.0f;
    for (uint32_t k = start[c]; k < start[c + 1]; ++k) {
      const Seg& g = segs[ids[k]];
      const glm::vec2 ap = q - g.a;
      const float t = std::clamp(glm::dot(ap, g.ab) * g.inv_len2, 0.0f, 1.0f);
      const glm::vec2 off = ap - g.ab * t;
      const float d2 = glm::dot(off, off);
      if (g.even) {
        const float out = g.ra + ramp;
        if (d2 >= out * out) continue;
        // Wholly inside (past the anti-aliased edge and the hardness falloff): no square root.
        const float full = std::min(g.ra - 0.5f * ramp, g.hardness < 1.0f ? g.hardness * g.ra : g.ra);
        if (full > 0.0f && d2 <= full * full) {
          cv = std::max(cv, g.oa);
        } else {
          cv = std::max(cv, g.oa * brush_coverage(std::sqrt(d2), g.ra, ramp, g.hardness));
        }
      } else {
        const float d = std::sqrt(d2);
        const float r = g.ra + (g.rb - g.ra) * t, o = g.oa + (g.ob - g.oa) * t;
        if (r > 0.0f && d < r + ramp) cv = std::max(cv, o * brush_coverage(d, r, ramp, g.hardness));
      }
      if (cv >= 1.0f) break;
    }
    return cv;
  }
};
}  // namespace

void paint_mapped(Image& img, std::span<const MappedBox> boxes, int margin, const BrushPiece& piece, Rgba8 colour,
                  float opacity, std::span<const PriorPiece> prior, const ScreenSource* screen, uint8_t lanes,
                  std::span<const LaneTarget> also) {
  if (img.empty() || boxes.empty() || piece.points.empty() || opacity <= 0.0f) return;
  float ramp_max = 0.0f;
  for (const MappedBox& mb : boxes)
    for (const MappedFace& f : mb.faces) ramp_max = std::max(ramp_max, f.ramp);
  glm::vec2 slo(1e30f), shi(-1e30f);
  for (const glm::vec2& p : piece.points) slo = glm::min(slo, p), shi = glm::max(shi, p);
  const float reach = piece.radius * max_scale(piece.rscale) + ramp_max;
  const glm::dvec2 reach_lo(glm::vec2(slo - reach)), reach_hi(glm::vec2(shi + reach));
  // The brush and the gesture's earlier pieces, binned over the stroke's part of the screen.
  SegmentGrid now, before;
  now.layout(slo - reach, shi + reach, reach);
  now.add(piece, ramp_max);
  before.layout(slo - reach, shi + reach, reach);
  for (const PriorPiece& pp : prior) before.add(pp, ramp_max);
  now.finish(ramp_max), before.finish(ramp_max);
  const bool composite = !before.segs.empty();
  auto mix = [](uint8_t d, uint8_t s, float a) { return uint8_t(float(d) + (float(s) - float(d)) * a + 0.5f); };
  std::vector<float> best;
  std::vector<int32_t> owner;
  for (const MappedBox& mb : boxes) {
    const std::span<const MappedFace> faces(mb.faces);
    const int bx0 = std::max(0, mb.box.x), by0 = std::max(0, mb.box.y);
    const int bx1 = std::min(img.width, mb.box.z), by1 = std::min(img.height, mb.box.w);
    if (bx0 >= bx1 || by0 >= by1 || faces.empty()) continue;
    // Which face each texel belongs to: the one it lies inside, else the nearest within the margin
    // (distance outside a triangle taken as the largest distance past one of its edge lines).
    // First each face's texels the brush can reach: its box with the margin, cut to the stroke's
    // box on the screen mapped into the patch (the box of its four corners bounds the image of
    // the rectangle while none of them is past the face plane's horizon).
    struct FaceRect {
      glm::vec3 edge[3];
      int x0, y0, x1, y1;
    };
    std::vector<FaceRect> rects(faces.size());
    glm::ivec2 ulo(bx1, by1), uhi(bx0 - 1, by0 - 1);
    for (size_t fi = 0; fi < faces.size(); ++fi) {
      FaceRect& fr = rects[fi];
      fr.x0 = 0, fr.x1 = -1, fr.y0 = 0, fr.y1 = -1;
      const glm::vec2* c = faces[fi].corner;
      const float area2 = (c[1].x - c[0].x) * (c[2].y - c[0].y) - (c[1].y - c[0].y) * (c[2].x - c[0].x);
      if (std::abs(area2) < 1e-12f) continue;
      const float sgn = area2 > 0.0f ? 1.0f : -1.0f;
      // Edge k runs from corner k to k + 1; (nx, ny, off): signed distance, positive inside.
      for (int k = 0; k < 3; ++k) {
        const glm::vec2 a = c[k], b = c[(k + 1) % 3];
        glm::vec2 n(-(b.y - a.y), b.x - a.x);
        const float len = glm::length(n);
        fr.edge[k] = glm::vec3(0.0f);
        if (len <= 0.0f) continue;
        n *= sgn / len;
        fr.edge[k] = {n.x, n.y, -glm::dot(n, a)};
      }
      glm::vec2 lo = glm::min(glm::min(c[0], c[1]), c[2]) - float(margin), hi = glm::max(glm::max(c[0], c[1]), c[2]) + float(margin);
      const glm::dmat3 T = glm::inverse(faces[fi].to_screen);
      glm::vec2 rlo(1e30f), rhi(-1e30f);
      bool ok = true;
      for (int k = 0; k < 4 && ok; ++k) {
        const glm::dvec3 h = T * glm::dvec3(k & 1 ? reach_hi.x : reach_lo.x, k & 2 ? reach_hi.y : reach_lo.y, 1.0);
        ok = h.z > 0.0 && std::isfinite(h.x / h.z) && std::isfinite(h.y / h.z);
        if (ok) {
          const glm::vec2 t(float(h.x / h.z), float(h.y / h.z));
          rlo = glm::min(rlo, t), rhi = glm::max(rhi, t);
        }
      }
      if (ok) lo = glm::max(lo, rlo - 1.0f), hi = glm::min(hi, rhi + 1.0f);
      fr.x0 = std::max(bx0, int(std::floor(lo.x))), fr.x1 = std::min(bx1 - 1, int(std::ceil(hi.x)));
      fr.y0 = std::max(by0, int(std::floor(lo.y))), fr.y1 = std::min(by1 - 1, int(std::ceil(hi.y)));
      if (fr.x0 > fr.x1 || fr.y0 > fr.y1) continue;
      ulo = glm::min(ulo, glm::ivec2(fr.x0, fr.y0)), uhi = glm::max(uhi, glm::ivec2(fr.x1, fr.y1));
    }
    if (ulo.x > uhi.x || ulo.y > uhi.y) continue;
    const int ux0 = ulo.x, uy0 = ulo.y, uw = uhi.x - ulo.x + 1, uh = uhi.y - ulo.y + 1;
    best.assign(size_t(uw) * size_t(uh), float(margin) + 1e-3f);
    owner.assign(best.size(), -1);
    for (size_t fi = 0; fi < faces.size(); ++fi) {
      const FaceRect& fr = rects[fi];
      for (int y = fr.y0; y <= fr.y1; ++y) {
        const float py = float(y) + 0.5f;
        for (int x = fr.x0; x <= fr.x1; ++x) {
          const float px = float(x) + 0.5f;
          float out = 0.0f;
          for (const glm::vec3& e : fr.edge) out = std::max(out, -(e.x * px + e.y * py + e.z));
          const size_t k = size_t(y - uy0) * size_t(uw) + size_t(x - ux0);
          if (out < best[k]) best[k] = out, owner[k] = int32_t(fi);
        }
      }
    }
    for (int y = uy0; y < uy0 + uh; ++y)
      for (int x = ux0; x < ux0 + uw; ++x) {
        const int32_t o = owner[size_t(y - uy0) * size_t(uw) + size_t(x - ux0)];
        if (o < 0) continue;
        const MappedFace& f = faces[size_t(o)];
        const glm::dvec3 h = f.to_screen * glm::dvec3(double(x) + 0.5, double(y) + 0.5, 1.0);
        if (!(h.z > 0.0)) continue;
        const glm::vec2 q(float(h.x / h.z), float(h.y / h.z));
        const float c1 = now.coverage(q, f.ramp);
        if (c1 <= 0.0f) continue;
        float a = c1 * opacity;
        if (composite) {
          const float c0 = before.coverage(q, f.ramp);
          const float a0 = opacity * c0, a1 = opacity * std::max(c0, c1);
          a = a0 >= 1.0f ? 0.0f : (a1 - a0) / (1.0f - a0);
        }
        if (a <= 0.0f) continue;
        for (const LaneTarget& t : also) {
          Rgba8 v = t.value;
          if (t.screen && !t.screen->sample_lanes(q, v)) continue;
          mix_lanes(t.image->at(x, y), v, a, t.lanes);
        }
        Rgba8 c = colour;
        if (screen) {
          if (!screen->sample(q, c)) continue;
          if (screen->weighted) a = 1.0f;
        }
        Rgba8& p = img.at(x, y);
        if (lanes) {
          mix_lanes(p, c, a, lanes);
          continue;
        }
        p.r = mix(p.r, c.r, a);
        p.g = mix(p.g, c.g, a);
        p.b = mix(p.b, c.b, a);
        p.a = 255;
      }
  }
}

void dilate_uncovered(Image& img, int rings) {
  const int w = img.width, h = img.height;
  if (img.empty()) return;
  // Grow colour out of the covered texels ring by ring, visiting only the frontier (a texel
  // takes the mean of its covered 8-neighbours as they were before this ring); whatever no
  // ring reaches is never sampled and takes the mean colour. A padded byte mask (0 empty,
  // 1 covered, 2 queued) keeps the neighbour tests free of bounds checks, and rows with no
  // covered texel near them are skipped whole.
  const int pw = w + 2;
  std::vector<uint8_t> mask(size_t(pw) * size_t(h + 2), 0);
  std::vector<int> row_covered(size_t(h) + 2, 0);
  uint64_t sr = 0, sg = 0, sb = 0, sn = 0;
  for (int y = 0; y < h; ++y) {
    const Rgba8* row = &img.at(0, y);
    uint8_t* m = &mask[size_t(y + 1) * size_t(pw) + 1];
    int n = 0;
    for (int x = 0; x < w; ++x)
      if (row[x].a) {
        m[x] = 1, ++n;
        sr += row[x].r, sg += row[x].g, sb += row[x].b;
      }
    row_covered[size_t(y) + 1] = n;
    sn += uint64_t(n);
  }
  if (sn == size_t(w) * size_t(h)) return;
  auto at = [&](int x, int y) -> uint8_t& { return mask[size_t(y + 1) * size_t(pw) + size_t(x + 1)]; };
  std::vector<uint32_t> frontier;
  for (int y = 0; y < h && rings > 0; ++y) {
    if (!row_covered[size_t(y)] && !row_covered[size_t(y) + 1] && !row_covered[size_t(y) + 2]) continue;
    const uint8_t* up = &mask[size_t(y) * size_t(pw) + 1];
    const uint8_t* mid = up + pw;
    const uint8_t* dn = mid + pw;
    for (int x = 0; x < w; ++x) {
      if (mid[x]) continue;
      if (up[x - 1] | up[x] | up[x + 1] | mid[x - 1] | mid[x + 1] | dn[x - 1] | dn[x] | dn[x + 1])
        frontier.push_back(uint32_t(y) * uint32_t(w) + uint32_t(x));
    }
  }
  for (uint32_t i : frontier) at(int(i % uint32_t(w)), int(i / uint32_t(w))) = 2;
  std::vector<std::pair<uint32_t, Rgba8>> filled;
  for (int ring = 0; ring < rings && !frontier.empty(); ++ring) {
    filled.clear();
    for (uint32_t i : frontier) {
      const int x = int(i % uint32_t(w)), y = int(i / uint32_t(w));
      int r = 0, g = 0, b = 0, n = 0;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
          if (at(x + dx, y + dy) == 1) {
            const Rgba8& q = img.at(x + dx, y + dy);
            r += q.r, g += q.g, b += q.b, ++n;
          }
      if (n) filled.push_back({i, Rgba8{uint8_t(r / n), uint8_t(g / n), uint8_t(b / n), 255}});
    }
    for (const auto& [i, c] : filled) {
      img.pixels[i] = c;
      at(int(i % uint32_t(w)), int(i / uint32_t(w))) = 1;
    }
    frontier.clear();
    for (const auto& [i, c] : filled) {
      const int x = int(i % uint32_t(w)), y = int(i / uint32_t(w));
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int xx = x + dx, yy = y + dy;
          if (xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
          uint8_t& m = at(xx, yy);
          if (m == 0) m = 2, frontier.push_back(uint32_t(yy) * uint32_t(w) + uint32_t(xx));
        }
    }
  }
  const Rgba8 mean = sn ? Rgba8{uint8_t(sr / sn), uint8_t(sg / sn), uint8_t(sb / sn), 255} : Rgba8{255, 255, 255, 255};
  for (Rgba8& p : img.pixels)
    if (p.a == 0) p = mean;
}

void dilate_channel(Image& img, const Image& colour, int rings) {
  const int w = img.width, h = img.height;
  if (img.empty() || colour.width != w || colour.height != h) return;
  // 0: no face drew here, 1: known (a face's texel or an earlier ring's), 2: queued. Only the
  // frontier is visited, ring by ring (as dilate_uncovered does).
  std::vector<uint8_t> known(size_t(w) * size_t(h));
  for (size_t i = 0; i < known.size(); ++i) known[i] = colour.pixels[i].a ? 1 : 0;
  std::vector<uint32_t> frontier;
  auto queue_around = [&](int x, int y) {
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int xx = x + dx, yy = y + dy;
        if (xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
        uint8_t& m = known[size_t(yy) * size_t(w) + size_t(xx)];
        if (m == 0) m = 2, frontier.push_back(uint32_t(yy) * uint32_t(w) + uint32_t(xx));
      }
  };
  // The first ring: the texels no face drew with one that a face drew beside them.
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      if (known[size_t(y) * size_t(w) + size_t(x)] != 0) continue;
      bool near = false;
      for (int dy = -1; dy <= 1 && !near; ++dy)
        for (int dx = -1; dx <= 1 && !near; ++dx) {
          const int xx = x + dx, yy = y + dy;
          near = xx >= 0 && yy >= 0 && xx < w && yy < h && known[size_t(yy) * size_t(w) + size_t(xx)] == 1;
        }
      if (near) frontier.push_back(uint32_t(y) * uint32_t(w) + uint32_t(x));
    }
  for (uint32_t i : frontier) known[i] = 2;
  std::vector<std::pair<uint32_t, Rgba8>> filled;
  for (int ring = 0; ring < rings && !frontier.empty(); ++ring) {
    filled.clear();
    for (uint32_t i : frontier) {
      const int x = int(i % uint32_t(w)), y = int(i / uint32_t(w));
      int s[4] = {0, 0, 0, 0}, n = 0;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int xx = x + dx, yy = y + dy;
          if (xx < 0 || yy < 0 || xx >= w || yy >= h || known[size_t(yy) * size_t(w) + size_t(xx)] != 1) continue;
          const Rgba8& q = img.pixels[size_t(yy) * size_t(w) + size_t(xx)];
          s[0] += q.r, s[1] += q.g, s[2] += q.b, s[3] += q.a, ++n;
        }
      if (n) filled.push_back({i, Rgba8{uint8_t(s[0] / n), uint8_t(s[1] / n), uint8_t(s[2] / n), uint8_t(s[3] / n)}});
    }
    for (const auto& [i, c] : filled) img.pixels[i] = c, known[i] = 1;
    frontier.clear();
    for (const auto& [i, c] : filled) queue_around(int(i % uint32_t(w)), int(i / uint32_t(w)));
  }
}

namespace {
float srgb_to_linear(float c) { return c <= 0.04045f ? c / 12.92f : std::pow((c + 0.055f) / 1.055f, 2.4f); }
float linear_to_srgb(float c) { return c <= 0.0031308f ? c * 12.92f : 1.055f * std::pow(c, 1.0f / 2.4f) - 0.055f; }
uint8_t unit8(float v) { return uint8_t(std::clamp(v, 0.0f, 1.0f) * 255.0f + 0.5f); }
}  // namespace

Rgba8 emission_texel(Rgba8 c, float strength) {
  const float k = std::clamp(strength, 0.0f, kEmissionRange) / kEmissionRange;
  auto lane = [k](uint8_t v) { return unit8(linear_to_srgb(srgb_to_linear(float(v) / 255.0f) * k)); };
  return Rgba8{lane(c.r), lane(c.g), lane(c.b), 255};
}

void set_channels(const MaterialPaint& m, bool erase, bool& colour, std::array<uint8_t, kChannels>& lanes,
                  std::array<Rgba8, kChannels>& value) {
  lanes.fill(0);
  value.fill(Rgba8{});
  if (erase) {
    colour = true;
    lanes.fill(15);
    return;
  }
  colour = m.color;
  if (m.roughness) lanes[kSurface] |= 1 | 2, value[kSurface].r = unit8(*m.roughness), value[kSurface].g = 255;
  if (m.metalness) lanes[kSurface] |= 4 | 8, value[kSurface].b = unit8(*m.metalness), value[kSurface].a = 255;
  if (m.emission) lanes[kEmission] = 15, value[kEmission] = emission_texel(*m.emission, m.emission_strength);
}

}  // namespace chameleon
