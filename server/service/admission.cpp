#include "admission.h"

#include <algorithm>
#include <cmath>

namespace chameleon::service {

double brush_pixels(const StrokeOp& s) {
  double reach = s.radius;  // pressure scales the radius down from `radius`, never up
  // A blur reads 3 sigma further and filters every pixel it reads with 6 sigma + 1 taps a pass:
  // it counts as that many strokes of its reach (one for sigma 2).
  const bool blur = s.tool == StrokeOp::Tool::blur;
  if (blur) reach += 3.0 * double(s.blur);
  double length = 0;
  for (size_t i = 1; i < s.points.size(); ++i) length += double(glm::length(s.points[i] - s.points[i - 1]));
  const double caps = s.points.empty() ? 0.0 : 2.0 * 3.14159265358979 * reach * reach;
  const double taps = blur ? std::max(1.0, (6.0 * double(s.blur) + 1.0) / 13.0) : 1.0;
  return (2.0 * reach * length + caps) * (s.mirror ? 2.0 : 1.0) * taps;
}

std::optional<std::string> over_cost(const Camera& camera, const Limits& limits) {
  const uint64_t px = uint64_t(std::max(camera.width, 0)) * uint64_t(std::max(camera.height, 0));
  if (px > limits.max_viewport_pixels)
    return "the camera's viewport is " + std::to_string(camera.width) + "x" + std::to_string(camera.height) + " = " +
           std::to_string(px) + " pixels; the limit is " + std::to_string(limits.max_viewport_pixels) +
           " (welcome.limits.max_viewport_pixels)";
  return std::nullopt;
}

std::optional<std::string> over_cost(const Operation& op, const Limits& limits) {
  if (const auto* s = std::get_if<StrokeOp>(&op)) {
    if (auto e = over_cost(s->camera, limits)) return e;
    const double px = brush_pixels(*s);
    if (px > double(limits.max_brush_pixels))
      return "the stroke's brush sweeps about " + std::to_string(uint64_t(px)) + " screen pixels (radius " +
             std::to_string(int(s->radius)) + "); the limit is " + std::to_string(limits.max_brush_pixels) +
             " (welcome.limits.max_brush_pixels): send a long stroke as a gesture of several pieces";
  }
  if (const auto* f = std::get_if<FillOp>(&op)) return over_cost(f->camera, limits);
  return std::nullopt;
}

}  // namespace chameleon::service
