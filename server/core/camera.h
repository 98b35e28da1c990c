// Camera helpers shared by the engine, the CLI and (through PROTOCOL.md) the browser client.
#pragma once
#include <optional>
#include <string>
#include <string_view>

#include <glm/glm.hpp>

#include "mesh.h"
#include "ops.h"

namespace chameleon {

// Empty when the camera can be used; otherwise why not (non-finite, singular, bad viewport).
std::string camera_problem(const Camera& camera);

// Screen point (CSS pixels, y down) of a clip-space position; only meaningful for w > 0.
inline glm::vec2 clip_to_screen(const glm::vec4& c, int width, int height) {
  return {(c.x / c.w + 1.0f) * 0.5f * float(width), (1.0f - c.y / c.w) * 0.5f * float(height)};
}

// The segment of the ray through screen point p between the near and far planes (world space).
struct Ray {
  glm::vec3 origin;
  glm::vec3 dir;  // origin + dir is on the far plane
};
Ray ray_through(const Camera& camera, glm::vec2 p);

struct Bounds {
  glm::vec3 lo{0.0f}, hi{0.0f};
  glm::vec3 centre() const { return (lo + hi) * 0.5f; }
  float radius() const { return glm::length(hi - lo) * 0.5f; }
};
Bounds mesh_bounds(const Mesh& mesh);

// Preset views (PROTOCOL.md, "Preset views"): "front" looks from +Z towards -Z with +Y up,
// "back" from -Z, "left" from -X, "right" from +X, "top" from +Y (up -Z), "bottom" from -Y
// (up +Z). Perspective, 35 degree vertical field of view, framing the bounding sphere.
// `zoom` > 1 moves the camera closer (the view shows 1/zoom of the framed extent).
std::optional<Camera> preset_view(std::string_view name, const Bounds& bounds, int width, int height,
                                  float zoom = 1.0f);
constexpr const char* kPresetViews[] = {"front", "back", "left", "right", "top", "bottom"};

// A perspective camera looking from `eye` at `target`, as three.js's PerspectiveCamera would.
Camera look_at_camera(glm::vec3 eye, glm::vec3 target, glm::vec3 up, float fov_y_deg, int width,
                      int height, float near_plane, float far_plane);

}  // namespace chameleon
