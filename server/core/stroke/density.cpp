// Step 2b, density (detail.h; DESIGN.md "Texel density"; docs/painting.md "The density rule"): each face's detail
// requirement is raised by what this stroke paints on it (one texel per pixel; nothing for a face wholly under the
// opaque core, which is one colour afterwards, and nothing at opacity 0), and a new patch samples each face at least as
// densely as that requirement asks, along the patch frame's axes. The requirement, not the density a patch happened to
// get, is what later patches must keep, so nothing compounds.
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

// Whether a face wholly under the opaque core is one look afterwards (a 1x1 patch): the eraser
// always; else what the stroke leaves of it must be uniform: its colour when the stroke does
// not paint colour, and each channel's lanes it does not paint (uniform when the face's patch
// is one texel, or has no such channel: 0).
bool one_look_under(const Document& doc, const Setup& s, uint32_t face) {
  if (s.op->erase) return true;
  const Patch& old = *doc.patches().at(doc.entries()[face].patch);
  if (old.image.width * old.image.height == 1) return true;
  if (!s.colour) return false;
  for (int k = 0; k < kChannels; ++k)
    if (s.lanes[size_t(k)] != 15 && old.channel[size_t(k)]) return false;
  return true;
}

void set_detail(const Document& doc, const Setup& s, std::vector<PaintedFace>& painted) {
  const StrokeOp& op = *s.op;
  const std::span<const glm::vec2> line = s.line;
  const bool erase_imported = s.erase_imported;
  const float core = s.core;
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::vector<FaceEntry>& imported = doc.import_entries();
  for (PaintedFace& p : painted) {
    const glm::mat2 S = screen_edges(p.st);
    Detail k = entries[p.face].detail;
    if (op.opacity > 0.0f) {
      if (op.opacity >= 1.0f && core > 0.0f && inside_core(p.st, line, core) && one_look_under(doc, s, p.face)) {
        // One colour afterwards; the eraser's face is its imported entry again, at its density.
        k = erase_imported ? imported[p.face].detail : Detail{}, p.solid = true;
      } else {
        k = intersect(k, metric_of(S));
        // Erased texels show the imported texture: its density counts as painted there.
        if (erase_imported) k = intersect(k, imported[p.face].detail);
        // The document's texel-density floor: rho texels per unit of length along the surface,
        // in the face's parameter (E^T E, E its world edges, scaled by rho^2).
        if (const float rho = doc.floor_density(); rho > 0.0f) {
          const glm::uvec3& t = doc.mesh().faces[p.face];
          const glm::vec3 p0 = doc.mesh().positions[t[0]];
          const glm::vec3 e1 = doc.mesh().positions[t[1]] - p0, e2 = doc.mesh().positions[t[2]] - p0;
          const float r2 = rho * rho;
          k = intersect(k, Detail{r2 * glm::dot(e1, e1), r2 * glm::dot(e1, e2), r2 * glm::dot(e2, e2)});
        }
      }
    }
    p.detail = k;
    p.grazing = grazing(p.st);
  }
}

// Each patch is a box in a frame of its own: rotated on the screen to whichever of a few
// angles needs the fewest texels (a diagonal sliver, or faces foreshortened along a diagonal,
// would waste most of a screen-aligned box), then sampled along the frame's axes at the least
// density that keeps every member's detail (screen_density in that frame), never below one
// texel per pixel (the brush's own detail) and at most kMaxDensity.
glm::vec2 member_density(const PaintedFace& p, const glm::mat2& R) {
  if (p.grazing || p.detail.empty()) return glm::vec2(1.0f);
  const glm::vec2 dens = screen_density(p.detail, R * screen_edges(p.st));
  if (dens.x < 0.0f) return glm::vec2(1.0f);
  return glm::clamp(dens, glm::vec2(1.0f), glm::vec2(kMaxDensity));
}

}  // namespace chameleon::stroke_steps
