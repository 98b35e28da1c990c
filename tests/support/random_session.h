// A painter's session, seeded: strokes from random directions around the model at random zooms,
// as someone rotating, zooming and painting would. Shared by tests (the surface bound) and
// bench_session (cost over the session). Header-only so that benches need no test library.
#pragma once
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <glm/glm.hpp>

#include "camera.h"
#include "document.h"

namespace chameleon::session {

struct SessionOptions {
  uint32_t seed = 1;
  int width = 1280, height = 720;
  float zoom_min = 1.0f, zoom_max = 3.0f;  // times the framing distance is divided by
  float radius_min = 4.0f, radius_max = 20.0f;
  int points = 30;
  float step_px = 3.0f;  // between consecutive points (a gentle curve ~90 px long)
  float fov_deg = 35.0f;
};

// Framing distance of the preset views (the bounding sphere fits the view at zoom 1).
inline float framing_distance(const Bounds& b, const SessionOptions& o) {
  const float half_v = glm::radians(o.fov_deg) * 0.5f;
  const float half_h = std::atan(std::tan(half_v) * float(o.width) / float(o.height));
  return std::max(b.radius(), 1e-6f) / std::sin(std::min(half_v, half_h));
}

// Surface bound (docs/painting.md "Known limits", long sessions): the texels that cover the whole
// surface at the finest zoom used, i.e. area x (pixels per world unit of that camera at its target
// distance)².
inline double surface_area(const Mesh& m) {
  double a = 0;
  for (const glm::uvec3& f : m.faces)
    a += 0.5 * double(glm::length(glm::cross(m.positions[f[1]] - m.positions[f[0]], m.positions[f[2]] - m.positions[f[0]])));
  return a;
}
inline double surface_bound(const Mesh& m, const SessionOptions& o, float finest_zoom) {
  const double d = framing_distance(mesh_bounds(m), o) / finest_zoom;
  const double px_per_unit = double(o.height) / (2.0 * d * std::tan(glm::radians(double(o.fov_deg)) * 0.5));
  return surface_area(m) * px_per_unit * px_per_unit;
}

// Generates the strokes one at a time. Each stroke's camera looks at the model's centre from a
// uniformly random direction at a random zoom; the stroke starts on the model at a random
// screen point and curves gently.
class RandomSession {
 public:
  RandomSession(const Document& doc, SessionOptions o) : doc_(doc), o_(o), rng_(o.seed) {
    bounds_ = mesh_bounds(doc.mesh());
    dist_ = framing_distance(bounds_, o_);
  }
  float finest_zoom() const { return finest_; }
  const SessionOptions& options() const { return o_; }

  StrokeOp next() {
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    for (;;) {
      const float z = o_.zoom_min + (o_.zoom_max - o_.zoom_min) * u(rng_);
      const float cz = 2.0f * u(rng_) - 1.0f, phi = 6.2831853f * u(rng_);
      const float sr = std::sqrt(std::max(0.0f, 1.0f - cz * cz));
      const glm::vec3 dir(sr * std::cos(phi), cz, sr * std::sin(phi));
      const glm::vec3 up = std::abs(dir.y) > 0.95f ? glm::vec3(0, 0, 1) : glm::vec3(0, 1, 0);
      const float d = dist_ / z;
      const float r = std::max(bounds_.radius(), 1e-6f);
      const Camera cam = look_at_camera(bounds_.centre() + dir * d, bounds_.centre(), up, o_.fov_deg, o_.width,
                                        o_.height, std::max(d - r * 1.5f, d * 0.01f), d + r * 1.5f);
      StrokeOp op;
      op.camera = cam;
      op.radius = o_.radius_min + (o_.radius_max - o_.radius_min) * u(rng_);
      op.color = {uint8_t(rng_() & 255), uint8_t(rng_() & 255), uint8_t(rng_() & 255), 255};
      glm::vec2 start;
      int tries = 0;
      do start = {u(rng_) * float(o_.width), u(rng_) * float(o_.height)};
      while (doc_.pick_face(cam, start) == kNoFace && ++tries < 64);
      if (tries >= 64) continue;  // the model is off screen from here: another view
      const float a = 6.2831853f * u(rng_), bend = 0.02f * (u(rng_) - 0.5f);
      for (int k = 0; k < o_.points; ++k)
        op.points.push_back(start + o_.step_px * float(k) *
                                        glm::vec2(std::cos(a + bend * float(k)), std::sin(a + bend * float(k))));
      finest_ = std::max(finest_, z);
      return op;
    }
  }

 private:
  const Document& doc_;
  SessionOptions o_;
  std::mt19937 rng_;
  Bounds bounds_;
  float dist_ = 1.0f;
  float finest_ = 0.0f;
};

}  // namespace chameleon::session
