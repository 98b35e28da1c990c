// Step 4, new entries (DESIGN.md step 4): each re-projected face's projected corners inside its
// patch's box (v from the top row), with q from the corners' clip w so that the mapping is exact
// under the patch's camera (FaceEntry, DESIGN.md "Perspective").
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

FaceEntry projected_entry(PatchId patch, const PatchFrame& fr, const PaintedFace& p) {
  const ScreenTri& st = p.st;
  FaceEntry e;
  e.patch = patch;
  e.detail = p.detail;
  const float wmax = std::max({st.w[0], st.w[1], st.w[2]});
  for (int k = 0; k < 3; ++k) {
    e.uv[k] = fr.uv(st.s[k]);
    e.q[k] = st.w[k] / wmax;
  }
  return e;
}

}  // namespace chameleon::stroke_steps
