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

float triangle_polyline_distance(const glm::vec2 t[3], std::span<const glm::vec2> line) {
  if (line.empty()) return std::numeric_limits<float>::max();
  if (line.size() == 1) return triangle_segment_distance(t, line[0], line[0]);
  // Cheap rejection per segment with the triangle's box before the exact distance.
  glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]), hi = glm::max(glm::max(t[0], t[1]), t[2]);
  float best = std::numeric_limits<float>::max();
  for (size_t i = 0; i + 1 < line.size(); ++i) {
    const glm::vec2 a = line[i], b = line[i + 1];
    const glm::vec2 slo = glm::min(a, b), shi = glm::max(a, b);
    const float gap = std::max({slo.x - hi.x, lo.x - shi.x, slo.y - hi.y, lo.y - shi.y, 0.0f});
    if (gap >= best) continue;
    best = std::min(best, triangle_segment_distance(t, a, b));
    if (best == 0.0f) break;
  }
  return best;
}

void paint_capsule(Image& img, const PatchFrame& fr, std::span<const glm::vec2> line, float radius,
                   Rgba8 colour, float opacity) {
  if (img.empty() || line.empty() || opacity <= 0.0f) return;
  const float sx = fr.sx(), sy = fr.sy();
  // Coverage ramps over one texel (in the denser direction) around the radius.
  const float ramp = 1.0f / std::max(sx, sy);
  const float reach = radius + ramp;
  std::vector<float> cover(size_t(img.width) * size_t(img.height), 0.0f);
  const size_t nseg = line.size() == 1 ? 1 : line.size() - 1;
  for (size_t i = 0; i < nseg; ++i) {
    const glm::vec2 a = line[i], b = line.size() == 1 ? line[0] : line[i + 1];
    const glm::vec2 lo = glm::min(a, b) - reach, hi = glm::max(a, b) + reach;
    const int i0 = std::max(0, int(std::floor((lo.x - fr.x0) * sx)));
    const int i1 = std::min(img.width - 1, int(std::ceil((hi.x - fr.x0) * sx)));
    const int j0 = std::max(0, int(std::floor((lo.y - fr.y0) * sy)));
    const int j1 = std::min(img.height - 1, int(std::ceil((hi.y - fr.y0) * sy)));
    for (int j = j0; j <= j1; ++j) {
      const float y = fr.y0 + (float(j) + 0.5f) / sy;
      for (int ii = i0; ii <= i1; ++ii) {
        const float x = fr.x0 + (float(ii) + 0.5f) / sx;
        const float d = point_segment_distance({x, y}, a, b);
        const float c = std::clamp((radius - d) / ramp + 0.5f, 0.0f, 1.0f);
        float& cv = cover[size_t(j) * size_t(img.width) + size_t(ii)];
        cv = std::max(cv, c);
      }
    }
  }
  for (size_t k = 0; k < cover.size(); ++k) {
    const float a = cover[k] * opacity;
    if (a <= 0.0f) continue;
    Rgba8& p = img.pixels[k];
    auto mix = [a](uint8_t d, uint8_t s) {
      return uint8_t(std::lround(float(d) + (float(s) - float(d)) * a));
    };
    p.r = mix(p.r, colour.r);
    p.g = mix(p.g, colour.g);
    p.b = mix(p.b, colour.b);
    p.a = 255;
  }
}

void dilate_uncovered(Image& img, int rings) {
  const int w = img.width, h = img.height;
  if (img.empty()) return;
  std::vector<Rgba8> next;
  for (int ring = 0; ring < rings; ++ring) {
    bool any_empty = false;
    next = img.pixels;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        if (img.at(x, y).a != 0) continue;
        int r = 0, g = 0, b = 0, n = 0;
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            const int xx = x + dx, yy = y + dy;
            if (xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
            const Rgba8& q = img.at(xx, yy);
            if (q.a == 0) continue;
            r += q.r, g += q.g, b += q.b, ++n;
          }
        if (n) next[size_t(y) * size_t(w) + size_t(x)] = {uint8_t(r / n), uint8_t(g / n), uint8_t(b / n), 255};
        else any_empty = true;
      }
    img.pixels.swap(next);
    if (!any_empty) return;
  }
  uint64_t r = 0, g = 0, b = 0, n = 0;
  for (const Rgba8& p : img.pixels)
    if (p.a) r += p.r, g += p.g, b += p.b, ++n;
  const Rgba8 mean = n ? Rgba8{uint8_t(r / n), uint8_t(g / n), uint8_t(b / n), 255} : Rgba8{255, 255, 255, 255};
  for (Rgba8& p : img.pixels)
    if (p.a == 0) p = mean;
}

}  // namespace chameleon
