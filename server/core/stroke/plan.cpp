// Step 2b, the patch plan (DESIGN.md "The patch camera"; docs/painting.md "Patches and re-projection"): which painted
// faces share a new patch, in which frame, at what size. Each patch is a box in a frame of its own, rotated on the
// screen to whichever of a few angles needs the fewest texels, sampled along the frame's axes at the least density that
// keeps every member's detail (never below one texel per pixel, at most kMaxDensity). Faces of one layer are grouped by
// density level (half powers of two), groups merge where that costs less, and each group is split into the boxes that
// cost least in all (a patch costs its texels plus a fixed price for being one more patch).
#include <algorithm>
#include <cmath>
#include <map>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

namespace {
struct Framed {
  PatchFrame frame;
  glm::vec2 s{1.0f};
  double texels = 0;
};
// What a patch costs: its texels, plus a fixed price for being one more patch (one more render,
// readback, PNG, upload and atlas slot; on llvmpipe a small render costs what ~2k texels do).
constexpr double kPatchCost = 1024.0;
double cost(const Framed& f) { return f.texels + kPatchCost; }
// Boxes: a group's faces are split into the boxes that cost least in all, by the cheapest
// tree of halvings (each box halved across its longer side, recursively, and a box kept whole
// wherever that costs less than the best of its halves), evaluated in the group's frame. A box
// over the size limit is always halved (rather than lowering the density). Every node of the
// tree is evaluated, not only while halving pays at once: a few dense faces scattered along a
// stroke (faces seen edge-on here that were painted face-on, closer) end in small boxes of
// their own instead of setting the density of one box over the whole stroke (that was a
// 2055 x 864 patch at 16 texels a pixel for 30 such faces late in a long session).
struct BoxSplit {
  double cost = 0;
  std::vector<std::vector<uint32_t>> leaves;
};
struct Group {
  std::vector<uint32_t> members;  // indices into painted
  float angle = 0;
  BoxSplit split;
};
float angle_of(const Framed& f) { return std::atan2(f.frame.ax.y, f.frame.ax.x); }

// The planner's state: the faces to place, the limits, and the members' densities in the frame
// a partition evaluates (scratch, indexed like painted).
struct Planner {
  const std::vector<PaintedFace>& painted;
  int max_size;
  float gutter;
  std::vector<glm::vec2> scratch_dens;
  // dens (indexed like painted), when given, holds each member's density in this frame already.
  Framed frame_at(const std::vector<uint32_t>& members, float angle, const glm::vec2* dens = nullptr) const;
  Framed best_frame(const std::vector<uint32_t>& members) const;
  BoxSplit partition(const std::vector<uint32_t>& members, float angle);
  Group make_group(std::vector<uint32_t> members);
};

Framed Planner::frame_at(const std::vector<uint32_t>& members, float angle, const glm::vec2* dens) const {
  Framed f;
  f.frame.ax = {std::cos(angle), std::sin(angle)};
  const glm::vec2 ay = f.frame.ay();
  const glm::mat2 R(f.frame.ax.x, ay.x, f.frame.ax.y, ay.y);  // rows ax, ay
  glm::vec2 lo(1e30f), hi(-1e30f);
  for (uint32_t i : members) {
    for (const glm::vec2& c : painted[i].st.s) {
      const glm::vec2 u = R * c;
      lo = glm::min(lo, u), hi = glm::max(hi, u);
    }
    f.s = glm::max(f.s, dens ? dens[i] : member_density(painted[i], R));
  }
  // Densities in steps of 1/8 and boxes on the lattice of texel centres (k + 1/2) / s of
  // their frame: patches of the same density from the same camera and frame angle share one
  // texel grid, so re-projecting a patch from the camera it was made from copies its texels
  // instead of resampling them (repeated strokes from one view lose nothing).
  f.s = glm::ceil(f.s * 8.0f - 1e-3f) / 8.0f;
  const glm::vec2 pad = gutter / f.s;
  f.frame.x0 = std::floor((lo.x - pad.x) * f.s.x) / f.s.x, f.frame.y0 = std::floor((lo.y - pad.y) * f.s.y) / f.s.y;
  f.frame.x1 = std::ceil((hi.x + pad.x) * f.s.x) / f.s.x, f.frame.y1 = std::ceil((hi.y + pad.y) * f.s.y) / f.s.y;
  f.texels = double(f.frame.x1 - f.frame.x0) * f.s.x * double(f.frame.y1 - f.frame.y0) * f.s.y;
  return f;
}

Framed Planner::best_frame(const std::vector<uint32_t>& members) const {
  Framed best = frame_at(members, 0.0f);
  std::vector<float> angles;
  if (members.size() <= 16) {
    for (int k = 1; k < 12; ++k) angles.push_back(float(k) * 3.14159265f / 24.0f);
    for (uint32_t i : members) {  // along the faces' own edges
      const ScreenTri& st = painted[i].st;
      for (int k = 0; k < 3 && members.size() <= 4; ++k) {
        const glm::vec2 e = st.s[(k + 1) % 3] - st.s[k];
        angles.push_back(std::atan2(e.y, e.x));
      }
    }
  } else {
    // Many faces: the stroke's own direction (principal axis of the face centres) and the
    // diagonals; the box of a curve of small faces follows the curve, not the faces.
    glm::vec2 mean(0.0f);
    for (uint32_t i : members) mean += (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f;
    mean /= float(members.size());
    float sxx = 0, sxy = 0, syy = 0;
    for (uint32_t i : members) {
      const glm::vec2 c = (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f - mean;
      sxx += c.x * c.x, sxy += c.x * c.y, syy += c.y * c.y;
    }
    const float axis = 0.5f * std::atan2(2.0f * sxy, sxx - syy);
    angles = {axis, 3.14159265f / 4.0f, -3.14159265f / 4.0f};
  }
  for (float ang : angles) {
    Framed f = frame_at(members, ang);
    // A rotated frame resamples the pixel grid: take it only for a real saving.
    if (f.texels < 0.85 * best.texels) best = f;
  }
  return best;
}

BoxSplit Planner::partition(const std::vector<uint32_t>& members, float angle) {
  PatchFrame probe;
  probe.ax = {std::cos(angle), std::sin(angle)};
  const glm::vec2 ay = probe.ay();
  const glm::mat2 R(probe.ax.x, ay.x, probe.ax.y, ay.y);
  for (uint32_t i : members) scratch_dens[i] = member_density(painted[i], R);
  BoxSplit out;
  auto node = [&](auto&& self, std::vector<uint32_t> m, int depth) -> double {
    const Framed f = frame_at(m, angle, scratch_dens.data());
    const float bw = f.frame.x1 - f.frame.x0, bh = f.frame.y1 - f.frame.y0;
    float face_area = 0;
    for (uint32_t i : m) face_area += std::abs(painted[i].st.area2) * 0.5f;
    const bool too_big = bw * f.s.x > float(max_size) || bh * f.s.y > float(max_size);
    const bool wasteful = bw * bh > kMaxBoxWaste * face_area;
    // Halves cost at least two patches' fixed price: a box cheaper than that stays whole.
    if (m.size() <= 1 || (!too_big && (!wasteful || cost(f) <= 2.0 * kPatchCost)) || depth >= 32) {
      out.leaves.push_back(std::move(m));
      return cost(f);
    }
    const glm::vec2 axis = bw >= bh ? f.frame.ax : f.frame.ay();
    auto key = [&](uint32_t i) {
      const ScreenTri& st = painted[i].st;
      return glm::dot(st.s[0] + st.s[1] + st.s[2], axis);
    };
    std::sort(m.begin(), m.end(), [&](uint32_t x, uint32_t y) { return key(x) < key(y); });
    const size_t at = out.leaves.size(), half = m.size() / 2;
    const double halves = self(self, std::vector<uint32_t>(m.begin(), m.begin() + ptrdiff_t(half)), depth + 1) +
                          self(self, std::vector<uint32_t>(m.begin() + ptrdiff_t(half), m.end()), depth + 1);
    if (too_big || halves < cost(f)) return halves;
    out.leaves.resize(at);  // whole is cheaper: drop what the halves added
    out.leaves.push_back(std::move(m));
    return cost(f);
  };
  out.cost = node(node, members, 0);
  return out;
}

Group Planner::make_group(std::vector<uint32_t> members) {
  Group g;
  g.members = std::move(members);
  g.angle = angle_of(best_frame(g.members));
  g.split = partition(g.members, g.angle);
  return g;
}

}  // namespace

std::vector<PatchPlan> plan_patches(const std::vector<PaintedFace>& painted, int max_size, float gutter) {
  Planner planner{painted, max_size, gutter, std::vector<glm::vec2>(painted.size())};
  auto make_group = [&](std::vector<uint32_t> members) { return planner.make_group(std::move(members)); };
  auto frame_at = [&](const std::vector<uint32_t>& members, float angle) { return planner.frame_at(members, angle); };
  auto best_frame = [&](const std::vector<uint32_t>& members) { return planner.best_frame(members); };
  // Layers first (faces that overlap on screen never share a patch), then density levels in
  // half powers of two (a patch samples all its faces at its densest member's density, so a
  // coarser member pays at most sqrt(2) per axis); neighbouring levels merge back together
  // whenever their boxes together cost less than apart.
  std::map<std::pair<int, int>, std::vector<uint32_t>> by_key;
  for (uint32_t i = 0; i < painted.size(); ++i) {
    if (painted[i].solid) continue;  // no texels of its own (below)
    const glm::vec2 d0 = member_density(painted[i], glm::mat2(1.0f));
    const int level = int(std::ceil(2.0f * std::log2(std::max(d0.x, d0.y)) - 1e-4f));
    by_key[{painted[i].layer, level}].push_back(i);
  }
  std::vector<std::pair<int, Group>> row;  // (layer, group) in key order
  for (auto& [key, members] : by_key) row.emplace_back(key.first, make_group(std::move(members)));
  // The leftmost pair that pays merges first; pairs left of it were weighed already and stay as
  // they are, so only the merged group's left neighbour is weighed again.
  for (size_t i = 0; i + 1 < row.size();) {
    if (row[i].first != row[i + 1].first) {
      ++i;
      continue;
    }
    std::vector<uint32_t> both = row[i].second.members;
    both.insert(both.end(), row[i + 1].second.members.begin(), row[i + 1].second.members.end());
    Group g = make_group(std::move(both));
    if (g.split.cost < row[i].second.split.cost + row[i + 1].second.split.cost) {
      row[i].second = std::move(g);
      row.erase(row.begin() + ptrdiff_t(i) + 1);
      if (i > 0) --i;
    } else {
      ++i;
    }
  }
  // Each box then takes whichever frame angle needs the fewest texels for its own faces.
  std::vector<PatchPlan> plans;
  for (auto& [layer, g] : row)
    for (std::vector<uint32_t>& leaf : g.split.leaves) {
      Framed f = frame_at(leaf, g.angle);
      const Framed b = best_frame(leaf);
      auto fits = [&](const Framed& x) {
        return (x.frame.x1 - x.frame.x0) * x.s.x <= float(max_size) &&
               (x.frame.y1 - x.frame.y0) * x.s.y <= float(max_size);
      };
      if (cost(b) < cost(f) && fits(b)) f = b;
      PatchFrame fr = f.frame;
      // A single face larger than the limit keeps the limit (it cannot be split without re-meshing).
      fr.width = std::clamp(int(std::lround((fr.x1 - fr.x0) * f.s.x)), 1, max_size);
      fr.height = std::clamp(int(std::lround((fr.y1 - fr.y0) * f.s.y)), 1, max_size);
      plans.push_back({std::move(leaf), fr});
    }
  return plans;
}

}  // namespace chameleon::stroke_steps
