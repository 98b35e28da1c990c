// Step 1b, refinement (the paper's future work, "subdividing big faces"; PROTOCOL.md §4.6): a face
// much larger on the screen than the part of it the stroke needs (over refine_min_texels texels
// at its detail, and over refine_ratio times what the stroke can paint of it: its part of the
// stroke's box, at most the brush's footprint), or one crossing the near or far plane, is halved
// (longest edge first) and the search runs again on the halves (Document::refine_for_stroke),
// until every face painted is about the stroke's size or the budget is spent.
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

double brush_footprint(const Setup& s) {
  const StrokeOp& op = *s.op;
  const float reach = s.reach;
  // The brush's footprint on the screen, px²: the capsule swept along the line.
  double footprint = 3.14159265 * double(reach) * double(reach);
  for (size_t i = 1; i < op.points.size(); ++i)
    footprint += 2.0 * double(reach) * double(glm::length(op.points[i] - op.points[i - 1]));
  return footprint;
}

std::vector<uint32_t> faces_to_refine(const Document& doc, const Setup& s, const Found& found, double footprint) {
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::vector<FaceEntry>& imported = doc.import_entries();
  const DocumentOptions& options = doc.options();
  const bool erase_imported = s.erase_imported;
  const glm::vec2 line_lo = s.line_lo, line_hi = s.line_hi;
  const std::vector<PaintedFace>& painted = found.painted;
  const std::vector<uint32_t>& clipped = found.clipped;
  std::vector<uint32_t> big = clipped;
  for (const PaintedFace& p : painted) {
    // Most faces are small on the screen: too small to need refining at any density.
    const double px = 0.5 * std::abs(double(p.st.area2));
    if (px * double(kMaxDensity) * double(kMaxDensity) <= options.refine_min_texels) continue;
    // Texels a patch of the face needs at its detail in this view (one per pixel at least).
    glm::vec2 dens(1.0f);
    // The eraser's patch keeps the imported texture's detail too (below).
    const Detail kept =
        erase_imported ? intersect(entries[p.face].detail, imported[p.face].detail) : entries[p.face].detail;
    if (!kept.empty()) {
      const glm::vec2 sd = screen_density(kept, screen_edges(p.st));
      if (sd.x > 0.0f) dens = glm::clamp(sd, glm::vec2(1.0f), glm::vec2(kMaxDensity));
    }
    const double per_px = double(dens.x) * double(dens.y);
    const double texels = px * per_px;
    if (texels <= options.refine_min_texels) continue;
    glm::vec2 lo = glm::min(glm::min(p.st.s[0], p.st.s[1]), p.st.s[2]),
              hi = glm::max(glm::max(p.st.s[0], p.st.s[1]), p.st.s[2]);
    lo = glm::max(lo, line_lo), hi = glm::min(hi, line_hi);
    // What the stroke can paint of it: its part of the stroke's box, and no more than the
    // brush's whole footprint (a capsule along the line).
    const double part = double(std::max(0.0f, hi.x - lo.x)) * double(std::max(0.0f, hi.y - lo.y));
    const double need = std::max(16.0 * 16.0, std::min(part, footprint)) * per_px;
    if (texels > options.refine_ratio * need) big.push_back(p.face);
  }
  return big;
}

}  // namespace chameleon::stroke_steps
