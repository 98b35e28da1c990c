// Faces that show one surface twice (docs/painting.md "A glTF comes back as it came in"):
// - instancing: a glTF mesh that several nodes show is one primitive in the file, so painting
//   one instance paints them all, as the export writes them. The loader flattened each instance
//   into faces of its own (one face group per instance, GltfSource), in the file's order;
// - coincident duplicates: faces over the same three (welded) vertices, common in exported
//   assets (a surface doubled for its back side, a copy left behind). The brush sees only the
//   one in front, so the others take what it is painted.
// A face's twins take its entry after a stroke, fill or dunk, their corners matched to its own.
#include <algorithm>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"

namespace chameleon {

void Document::find_twins() {
  auto add = [&](uint32_t from, uint32_t to, std::array<uint8_t, 3> perm) { twins_[from].push_back({to, perm}); };
  // Instances: per face group, the other groups that show the same primitive (a face's twin
  // there is found by its offset: no list per face, which would grow with the square of the
  // instances).
  if (mesh_.gltf) {
    const auto& prims = mesh_.gltf->prims;
    std::map<std::pair<int, int>, std::vector<uint32_t>> shown;  // (mesh, primitive) -> its groups
    for (uint32_t g = 0; g < prims.size(); ++g) shown[{prims[g].mesh, prims[g].prim}].push_back(g);
    for (const auto& [key, groups] : shown) {
      if (groups.size() < 2) continue;
      if (instances_.empty()) instances_.resize(prims.size());
      for (uint32_t g : groups)
        for (uint32_t s : groups)
          if (s != g && prims[s].face_count == prims[g].face_count) instances_[g].push_back(s);
    }
  }
  // Coincident faces: the same welded vertices, in any order.
  const auto groups = coincident_faces(base_faces_, [&](uint32_t f) {
    const glm::uvec3 w = topology_.welded_face(f);
    return std::array<uint32_t, 3>{w.x, w.y, w.z};
  });
  for (const auto& faces : groups) {
    if (faces.size() < 2 || faces.size() > 8) continue;
    for (uint32_t a : faces)
      for (uint32_t b : faces) {
        if (a == b) continue;
        const glm::uvec3 wa = topology_.welded_face(a), wb = topology_.welded_face(b);
        std::array<uint8_t, 3> perm{};
        bool ok = true;
        for (int j = 0; j < 3 && ok; ++j) {
          int k = 0;
          while (k < 3 && wa[k] != wb[j]) ++k;
          ok = k < 3;
          perm[size_t(j)] = uint8_t(k);
        }
        if (ok) add(a, b, perm);
      }
  }
}

namespace {
// `e` (a face's entry) as its twin shows it: twin corner j is the face's corner perm[j]. Detail is
// a metric in the face's own parameter (detail.h): the twin's parameter maps into the face's by
// A (columns: the twin's edges in the face's parameter), so K' = A^T K A.
FaceEntry for_twin(const FaceEntry& e, const std::array<uint8_t, 3>& perm) {
  if (perm == std::array<uint8_t, 3>{0, 1, 2}) return e;
  FaceEntry out = e;
  for (size_t j = 0; j < 3; ++j) out.uv[j] = e.uv[perm[j]], out.q[j] = e.q[perm[j]];
  const glm::vec2 par[3] = {{0, 0}, {1, 0}, {0, 1}};
  const glm::mat2 A(par[perm[1]] - par[perm[0]], par[perm[2]] - par[perm[0]]);
  const glm::mat2 K(e.detail.xx, e.detail.xy, e.detail.xy, e.detail.yy);
  const glm::mat2 R = glm::transpose(A) * K * A;
  out.detail = Detail{R[0][0], 0.5f * (R[0][1] + R[1][0]), R[1][1]};
  return out;
}
}  // namespace

// Faces refinement split are left as they are (their twins no longer correspond), as are twins
// the operation changed itself.
void Document::echo_twins(Delta& d) {
  if (twins_.empty() && instances_.empty()) return;
  std::unordered_set<uint32_t> touched;
  for (const FaceChange& c : d.faces) touched.insert(c.face);
  const size_t n = d.faces.size();
  auto echo = [&](size_t i, uint32_t twin, const std::array<uint8_t, 3>& perm) {
    if (twin >= base_faces_ || retired(twin) || !touched.insert(twin).second) return;
    set_entry(d, twin, for_twin(d.faces[i].after, perm));
  };
  for (size_t i = 0; i < n; ++i) {
    const uint32_t f = d.faces[i].face;
    if (f >= base_faces_ || retired(f)) continue;
    if (auto it = twins_.find(f); it != twins_.end())
      for (const Twin& t : it->second) echo(i, t.face, t.perm);
    const uint32_t g = mesh_.face_group[f];
    if (g >= instances_.size() || instances_[g].empty()) continue;
    const auto& prims = mesh_.gltf->prims;
    for (uint32_t s : instances_[g]) {
      // A mirrored instance's corners 1 and 2 were swapped by the loader.
      const std::array<uint8_t, 3> perm = prims[s].flipped == prims[g].flipped ? std::array<uint8_t, 3>{0, 1, 2}
                                                                                 : std::array<uint8_t, 3>{0, 2, 1};
      echo(i, prims[s].first_face + (f - prims[g].first_face), perm);
    }
  }
}

}  // namespace chameleon
