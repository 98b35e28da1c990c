// Step 2a, layers (DESIGN.md "Overlap"): faces whose projections overlap may not share texels.
// Peeled by depth at pixel centres: a face joins the current layer only if no other remaining
// face is nearer at any pixel it covers; at most kMaxLayers. The depth buffers are scratch kept
// across strokes (a fresh full-view buffer per stroke costs page faults).
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

void assign_layers(std::vector<PaintedFace>& painted, const Camera& cam, std::vector<int32_t>& owner,
                   std::vector<float>& depth) {
  std::vector<uint32_t> remaining(painted.size());
  for (uint32_t i = 0; i < remaining.size(); ++i) remaining[i] = i;
  int layer = 0;
  std::vector<uint8_t> loses(painted.size(), 0);
  while (!remaining.empty()) {
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (uint32_t i : remaining)
      for (const glm::vec2& s : painted[i].st.s) lo = glm::min(lo, s), hi = glm::max(hi, s);
    const int bx0 = std::max(0, int(std::floor(lo.x))), by0 = std::max(0, int(std::floor(lo.y)));
    const int bx1 = std::min(cam.width, int(std::ceil(hi.x))), by1 = std::min(cam.height, int(std::ceil(hi.y)));
    const int bw = std::max(0, bx1 - bx0), bh = std::max(0, by1 - by0);
    if (layer == kMaxLayers - 1 || bw == 0 || bh == 0) {
      for (uint32_t i : remaining) painted[i].layer = layer;
      break;
    }
    owner.assign(size_t(bw) * size_t(bh), -1);
    depth.assign(size_t(bw) * size_t(bh), 0.0f);
    for (uint32_t i : remaining) loses[i] = 0;
    for (uint32_t i : remaining) {
      const ScreenTri& st = painted[i].st;
      const glm::vec2 tlo = glm::min(glm::min(st.s[0], st.s[1]), st.s[2]);
      const glm::vec2 thi = glm::max(glm::max(st.s[0], st.s[1]), st.s[2]);
      const int x0 = std::max(bx0, int(std::floor(tlo.x))), x1 = std::min(bx1 - 1, int(std::ceil(thi.x)));
      const int y0 = std::max(by0, int(std::floor(tlo.y))), y1 = std::min(by1 - 1, int(std::ceil(thi.y)));
      const float inv_area = 1.0f / st.area2;
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const glm::vec2 p(float(x) + 0.5f, float(y) + 0.5f);
          auto edge = [&](int a, int b) {
            const glm::vec2 u = st.s[b] - st.s[a], v = p - st.s[a];
            return (u.x * v.y - u.y * v.x) * inv_area;
          };
          const float b0 = edge(1, 2), b1 = edge(2, 0), b2 = edge(0, 1);
          if (b0 < 0 || b1 < 0 || b2 < 0) continue;
          // View depth at the pixel: 1/w interpolates linearly on the screen.
          const float w = 1.0f / (b0 / st.w[0] + b1 / st.w[1] + b2 / st.w[2]);
          const size_t k = size_t(y - by0) * size_t(bw) + size_t(x - bx0);
          if (owner[k] < 0) {
            owner[k] = int32_t(i), depth[k] = w;
          } else if (w < depth[k] * (1.0f - 1e-3f)) {
            loses[uint32_t(owner[k])] = 1;
            owner[k] = int32_t(i), depth[k] = w;
          } else if (w > depth[k] * (1.0f + 1e-3f)) {
            loses[i] = 1;
          }
        }
    }
    std::vector<uint32_t> next;
    bool progress = false;
    for (uint32_t i : remaining) {
      if (loses[i])
        next.push_back(i);
      else
        painted[i].layer = layer, progress = true;
    }
    if (!progress) {  // faces that interpenetrate: give one its own layer and go on
      painted[next.front()].layer = layer;
      next.erase(next.begin());
    }
    remaining.swap(next);
    ++layer;
  }
}

}  // namespace chameleon::stroke_steps
