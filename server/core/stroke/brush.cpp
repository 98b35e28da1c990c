// Step 3, the brush (the paper's section 4.1): the stroke drawn with an ordinary anti-aliased 2D
// brush (paint.h) into every re-projected patch, in the patch's frame. A gesture composites once:
// its earlier pieces from this view in the same colour and opacity that come near this one are
// drawn as one stroke with it.
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

std::vector<PriorPiece> nearby_pieces(const std::vector<PriorPiece>& pieces, const Setup& s) {
  const glm::vec2 line_lo = s.line_lo, line_hi = s.line_hi;
  std::vector<PriorPiece> prior;
  for (const PriorPiece& pp : pieces) {  // (pieces of another hardness composite as theirs)
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (const glm::vec2& q : pp.points)
      lo = glm::min(lo, q - pp.radius - 1.0f), hi = glm::max(hi, q + pp.radius + 1.0f);
    if (lo.x <= line_hi.x && hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y) prior.push_back(pp);
  }
  return prior;
}

std::vector<LaneTarget> channel_targets(const Setup& s, std::array<Image, kChannels>& channels) {
  std::vector<LaneTarget> out;
  for (int k = 0; k < kChannels; ++k) {
    if (channels[size_t(k)].empty()) continue;
    if (s.lanes[size_t(k)]) out.push_back({&channels[size_t(k)], s.channel_value[size_t(k)], s.lanes[size_t(k)], nullptr});
    else if (s.screen_channels[size_t(k)].image)  // a screen tool over painted material
      out.push_back({&channels[size_t(k)], Rgba8{}, 15, &s.screen_channels[size_t(k)]});
  }
  return out;
}

void paint_brush(Reprojected& r, const std::vector<PatchPlan>& plans, const Setup& s,
                 const std::vector<PriorPiece>& prior) {
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    // The material channels painted with the colour's coverage, in the same pass.
    std::vector<LaneTarget> also = channel_targets(s, r.channels[pi]);
    if (s.colour)
      paint_capsule(r.images[pi], plans[pi].frame, s.brush, s.paint_colour, s.op->opacity, prior,
                    s.erase_imported ? &r.base_images[pi] : nullptr, s.screen.image ? &s.screen : nullptr, 0, also);
    else if (!also.empty())
      paint_capsule(*also[0].image, plans[pi].frame, s.brush, also[0].value, s.op->opacity, prior, nullptr, nullptr,
                    also[0].lanes, std::span<const LaneTarget>(also).subspan(1));
  }
}

}  // namespace chameleon::stroke_steps
