// The stroke's first step: its values checked (PROTOCOL.md §4.1 lists the ranges) and what every
// later step derives from them (Setup in steps.h): the view, the centre line's box, the brush
// as painted (pen pressure), the eraser's base and the opaque core.
#include <algorithm>
#include <cmath>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

std::optional<OpError> check(const StrokeOp& op) {
  if (std::string why = camera_problem(op.camera); !why.empty()) return OpError{"bad_camera", why};
  if (op.points.empty() || op.points.size() > kMaxStrokePoints)
    return OpError{"bad_value", "a stroke needs 1.." + std::to_string(kMaxStrokePoints) + " points"};
  if (!(op.radius > 0.0f) || op.radius > kMaxRadius) return OpError{"bad_value", "radius must be > 0 and <= 4096"};
  if (!(op.opacity >= 0.0f && op.opacity <= 1.0f)) return OpError{"bad_value", "opacity must be in 0..1"};
  for (const glm::vec2& p : op.points)
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) return OpError{"bad_value", "stroke points must be finite"};
  if (!op.pressure.empty() && op.pressure.size() != op.points.size())
    return OpError{"bad_value", "pressure needs one value per point"};
  for (float v : op.pressure)
    if (!(v >= 0.0f && v <= 1.0f)) return OpError{"bad_value", "pressure must be in 0..1"};
  const MaterialPaint& m = op.material;
  if (!m.color && !m.channels()) return OpError{"bad_value", "the stroke paints no channel (colour off and no material value)"};
  if (std::string why = m.problem(); !why.empty()) return OpError{"bad_value", why};
  if (op.tool != StrokeOp::Tool::paint) {
    if (!m.plain()) return OpError{"bad_value", "blur, smudge and clone act on the colour only"};
    if (op.erase || op.laser) return OpError{"bad_value", "blur, smudge and clone paint neither as the eraser nor as the laser"};
    if (!(op.blur >= 0.5f && op.blur <= 64.0f)) return OpError{"bad_value", "blur must be in 0.5..64 px"};
    if (!std::isfinite(op.offset.x) || !std::isfinite(op.offset.y) || std::abs(op.offset.x) > 1e5f || std::abs(op.offset.y) > 1e5f)
      return OpError{"bad_value", "offset must be finite"};
  }
  return std::nullopt;
}

Setup make_setup(const StrokeOp& op, const Document& doc) {
  Setup s;
  s.op = &op;
  s.brush = BrushPiece{op.points, op.radius, op.hardness, {}, {}};
  if (!op.pressure.empty()) {
    if (op.pressure_drives & StrokeOp::kPressureSize) s.brush.rscale = op.pressure;
    if (op.pressure_drives & StrokeOp::kPressureOpacity) s.brush.oscale = op.pressure;
  }
  const bool dunked = doc.dunked();
  s.erase_flat = op.erase && dunked;
  s.erase_imported = op.erase && !dunked;
  s.cam = op.camera;
  s.vp = s.cam.proj * s.cam.view;
  s.line = std::span<const glm::vec2>(op.points);
  s.reach = op.radius + 1.0f;
  s.line_lo = glm::vec2(1e30f), s.line_hi = glm::vec2(-1e30f);
  for (const glm::vec2& p : op.points)
    s.line_lo = glm::min(s.line_lo, p - s.reach), s.line_hi = glm::max(s.line_hi, p + s.reach);
  s.paint_colour = s.erase_flat ? doc.base_color() : op.color;
  s.core = op.pressure.empty() && op.tool == StrokeOp::Tool::paint ? std::min(op.radius - 1.0f, op.hardness * op.radius) : 0.0f;
  set_channels(op.material, op.erase, s.colour, s.lanes, s.channel_value);
  return s;
}

}  // namespace chameleon::stroke_steps
