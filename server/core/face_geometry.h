// Small geometry helpers the engine's steps share (internal to server/core): a face's screen
// edges and whether it is seen edge-on, the brush's opaque core, render corners, and the part of a
// face inside the view volume when it crosses the near or far plane.
#pragma once
#include <algorithm>
#include <chrono>
#include <cmath>
#include <glm/glm.hpp>
#include <span>
#include <vector>

#include "document.h"
#include "paint.h"

namespace chameleon {

using Clock = std::chrono::steady_clock;
inline double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

constexpr float kMaxDensity = 16.0f;  // texels per screen pixel a patch may reach
// A group whose box is this many times larger than its faces' projected area (a diagonal or
// curved stroke) is considered for a split (taken when the halves cost less), so that texels
// follow the painted area, not its bounding box.
constexpr float kMaxBoxWaste = 1.5f;
constexpr int kMaxLayers = 16;

// Bytes of a patch's pixels.
inline size_t patch_bytes(const Patch& p) {
  size_t n = 1;
  for (const PatchPtr& c : p.channel) n += c ? 1 : 0;
  return n * size_t(p.image.width) * size_t(p.image.height) * sizeof(Rgba8);
}

// A face on a 1x1 patch (one colour: no detail).
inline FaceEntry flat_entry(PatchId patch) {
  FaceEntry e;
  e.patch = patch;
  e.uv = {glm::vec2(0.5f), glm::vec2(0.5f), glm::vec2(0.5f)};
  return e;
}

// A face's screen edge matrix [s1 - s0, s2 - s0] (pixels per unit of its affine parameter).
inline glm::mat2 screen_edges(const ScreenTri& st) { return glm::mat2(st.s[1] - st.s[0], st.s[2] - st.s[0]); }

// A face seen exactly edge-on has no screen area to sample it by. Any other face, however
// foreshortened or thin, keeps its detail up to kMaxDensity: it goes to a density level (and so a
// patch) of its own instead of inflating its neighbours' (a thin face that lost its detail here
// showed as a notch in fine lines).
inline bool grazing(const ScreenTri& st) { return !(std::abs(glm::determinant(screen_edges(st))) > 1e-4f); }

// Every point of the triangle gets the brush's full coverage: all corners within the opaque core
// of one segment's capsule (a capsule is convex, so the triangle is inside it).
inline bool inside_core(const ScreenTri& st, std::span<const glm::vec2> line, float core) {
  const size_t nseg = line.size() == 1 ? 1 : line.size() - 1;
  for (size_t i = 0; i < nseg; ++i) {
    const glm::vec2 a = line[i], b = line.size() == 1 ? line[0] : line[i + 1];
    bool all = true;
    for (int k = 0; k < 3 && all; ++k) {
      const glm::vec2 ab = b - a, ap = st.s[k] - a;
      const float len2 = glm::dot(ab, ab);
      const float t = len2 > 0.0f ? std::clamp(glm::dot(ap, ab) / len2, 0.0f, 1.0f) : 0.0f;
      all = glm::length(ap - ab * t) <= core;
    }
    if (all) return true;
  }
  return false;
}

inline void append_corners(std::vector<float>& out, const Mesh& m, uint32_t f, const FaceEntry& e) {
  for (int k = 0; k < 3; ++k) {
    const glm::vec3& p = m.positions[m.faces[f][k]];
    out.insert(out.end(), {p.x, p.y, p.z, e.uv[k].x * e.q[k], e.uv[k].y * e.q[k], e.q[k]});
  }
}

// Faces that cross the near or far plane: the part inside the view volume, on the screen.
// The face clipped to the depth range (z between -w and w, w > 0) in clip space, projected.
inline std::vector<glm::vec2> clipped_polygon(const Mesh& m, uint32_t f, const glm::mat4& vp, int width, int height) {
  std::vector<glm::vec4> poly;
  for (int k = 0; k < 3; ++k) poly.push_back(vp * glm::vec4(m.positions[m.faces[f][k]], 1.0f));
  auto clip = [&](auto dist) {
    std::vector<glm::vec4> out;
    for (size_t i = 0; i < poly.size(); ++i) {
      const glm::vec4 a = poly[i], b = poly[(i + 1) % poly.size()];
      const float da = dist(a), db = dist(b);
      if (da >= 0) out.push_back(a);
      if ((da >= 0) != (db >= 0)) out.push_back(a + (b - a) * (da / (da - db)));
    }
    poly.swap(out);
  };
  clip([](const glm::vec4& c) { return c.z + c.w; });    // near
  clip([](const glm::vec4& c) { return c.w - c.z; });    // far
  clip([](const glm::vec4& c) { return c.w - 1e-6f; });  // in front of the eye
  std::vector<glm::vec2> s;
  for (const glm::vec4& c : poly)
    s.push_back({(c.x / c.w + 1.0f) * 0.5f * float(width), (1.0f - c.y / c.w) * 0.5f * float(height)});
  return s;
}

inline bool clipped_box(const Mesh& m, uint32_t f, const glm::mat4& vp, int width, int height, glm::vec2& lo,
                        glm::vec2& hi) {
  const std::vector<glm::vec2> s = clipped_polygon(m, f, vp, width, height);
  if (s.size() < 3) return false;
  lo = glm::vec2(1e30f), hi = glm::vec2(-1e30f);
  for (const glm::vec2& p : s) lo = glm::min(lo, p), hi = glm::max(hi, p);
  return std::isfinite(lo.x) && std::isfinite(hi.x) && std::isfinite(lo.y) && std::isfinite(hi.y);
}

// Front-facing as ScreenTri::front() decides it, from the visible part.
inline bool clip_facing(const Mesh& m, uint32_t f, const glm::mat4& vp) {
  const std::vector<glm::vec2> s = clipped_polygon(m, f, vp, 2, 2);
  double a = 0;
  for (size_t i = 0; i < s.size(); ++i) {
    const glm::vec2 p = s[i], q = s[(i + 1) % s.size()];
    a += double(p.x) * q.y - double(p.y) * q.x;
  }
  return a < 0;
}

}  // namespace chameleon
