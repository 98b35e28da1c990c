// The density rule: what texel density a face must keep (docs/painting.md "The density rule", DESIGN.md
// "Texel density").
//
// A face's *detail* is the finest detail that was actually put on it: a symmetric 2x2 metric K in
// the face's own affine parameter (b1, b2), where a surface point is p0 + b1 (p1 - p0) + b2 (p2 - p0).
// Along a parameter direction t, the face's look holds sqrt(t^T K t) texels of real detail. It is
// raised only by what paints detail, never by what an allocation happened to spend:
//   - a brush stroke paints at one texel per screen pixel: K' = K ∩ (S^T S), S the face's screen
//     edge matrix [s1 - s0, s2 - s0] in the stroke's camera (S^T S is that camera's pixel metric);
//     a face wholly inside the brush's opaque core is one colour afterwards: K' = 0;
//   - an imported texture counts as painted at its own density: K = T^T T, T = [t1 - t0, t2 - t0]
//     in texels;
//   - fill and dunk make a face one colour: K = 0;
//   - re-projection (a face that only moves to a new patch) and undo / redo carry K unchanged.
// "∩" is metric intersection by simultaneous reduction (as in anisotropic mesh adaptation): the
// smallest metric of the common eigenbasis that is at least both, so detail painted finely along
// one direction from one view and along another from another view is both kept, and a direction
// that was never painted finely never becomes a requirement.
// A new patch made from a camera samples along screen x and y at (sx, sy) texels per pixel, the
// smallest axis-aligned density whose metric diag(sx², sy²) dominates K in screen terms
// (S^{-T} K S^{-1}); see screen_density.
#pragma once
#include <array>

#include <glm/glm.hpp>

namespace chameleon {

// Symmetric 2x2 metric [[xx, xy], [xy, yy]].
struct Detail {
  float xx = 0, xy = 0, yy = 0;
  bool empty() const { return xx <= 0.0f && yy <= 0.0f; }
  friend bool operator==(const Detail&, const Detail&) = default;
};

// Metric of the linear map M (columns: images of the two parameter directions): M^T M.
Detail metric_of(const glm::mat2& m);
// The smallest metric (in the common eigenbasis) that is at least a and at least b.
Detail intersect(const Detail& a, const Detail& b);
// Texels per screen pixel along x and y that a patch needs so that a face with detail k, whose
// screen edge matrix is s, keeps it. Zero when k is empty; nullopt-like (-1) when s is singular.
glm::vec2 screen_density(const Detail& k, const glm::mat2& s);

}  // namespace chameleon
