#include "camera.h"

#include <cmath>

#include <glm/gtc/matrix_transform.hpp>

namespace chameleon {

std::string camera_problem(const Camera& c) {
  if (c.width <= 0 || c.height <= 0 || c.width > kMaxViewport || c.height > kMaxViewport)
    return "viewport must be 1.." + std::to_string(kMaxViewport) + " pixels on each side";
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j)
      if (!std::isfinite(c.view[i][j]) || !std::isfinite(c.proj[i][j]))
        return "camera matrices must be finite";
  const glm::mat4 vp = c.proj * c.view;
  // Scale-free singularity test: compare the determinant with the product of column norms.
  double norms = 1.0;
  for (int i = 0; i < 4; ++i) norms *= double(glm::length(vp[i]));
  const double det = double(glm::determinant(vp));
  if (!(norms > 0.0) || !std::isfinite(det) || std::abs(det) <= 1e-9 * norms)
    return "camera matrix proj * view is singular";
  return {};
}

Ray ray_through(const Camera& c, glm::vec2 p) {
  const glm::mat4 inv = glm::inverse(c.proj * c.view);
  const float x = 2.0f * p.x / float(c.width) - 1.0f;
  const float y = 1.0f - 2.0f * p.y / float(c.height);
  glm::vec4 a = inv * glm::vec4(x, y, -1.0f, 1.0f);
  glm::vec4 b = inv * glm::vec4(x, y, 1.0f, 1.0f);
  a /= a.w;
  b /= b.w;
  return {glm::vec3(a), glm::vec3(b) - glm::vec3(a)};
}

Bounds mesh_bounds(const Mesh& mesh) {
  Bounds b;
  if (mesh.positions.empty()) return b;
  b.lo = b.hi = mesh.positions[0];
  for (const glm::vec3& p : mesh.positions) {
    b.lo = glm::min(b.lo, p);
    b.hi = glm::max(b.hi, p);
  }
  return b;
}

Camera look_at_camera(glm::vec3 eye, glm::vec3 target, glm::vec3 up, float fov_y_deg, int width,
                      int height, float near_plane, float far_plane) {
  Camera c;
  c.width = width;
  c.height = height;
  c.view = glm::lookAt(eye, target, up);
  c.proj = glm::perspective(glm::radians(fov_y_deg), float(width) / float(height), near_plane,
                            far_plane);
  return c;
}

std::optional<Camera> preset_view(std::string_view name, const Bounds& bounds, int width, int height,
                                  float zoom) {
  glm::vec3 dir, up;
  if (name == "front") dir = {0, 0, 1}, up = {0, 1, 0};
  else if (name == "back") dir = {0, 0, -1}, up = {0, 1, 0};
  else if (name == "left") dir = {-1, 0, 0}, up = {0, 1, 0};
  else if (name == "right") dir = {1, 0, 0}, up = {0, 1, 0};
  else if (name == "top") dir = {0, 1, 0}, up = {0, 0, -1};
  else if (name == "bottom") dir = {0, -1, 0}, up = {0, 0, 1};
  else return std::nullopt;
  const float fov = 35.0f;
  const float r = std::max(bounds.radius(), 1e-6f);
  const float aspect = float(width) / float(height);
  // Distance at which the bounding sphere fits both the vertical and horizontal field of view.
  const float half_v = glm::radians(fov) * 0.5f;
  const float half_h = std::atan(std::tan(half_v) * aspect);
  const float dist = r / std::sin(std::min(half_v, half_h)) / std::max(zoom, 1e-3f);
  const glm::vec3 eye = bounds.centre() + dir * dist;
  return look_at_camera(eye, bounds.centre(), up, fov, width, height,
                        std::max(dist - r * 1.5f, dist * 0.01f), dist + r * 1.5f);
}

}  // namespace chameleon
