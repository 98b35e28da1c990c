// Symmetry (PROTOCOL.md §4.1 "mirror"): a stroke or fill, then its mirror image across the base
// mesh's centre plane, in one delta.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"

namespace chameleon {

// ---------------------------------------------------------------------------------------------
// Symmetry: the stroke, then its mirror image, in one delta.

// The reflection across the plane of `axis` ('x', 'y', 'z') through the bounding box's centre.
glm::mat4 Document::mirror_matrix(char mirror) {
  if (!mirror_centre_) {
    // Over the vertices faces use (a file's stray vertices do not move the plane), as a client
    // computes it from the mesh it draws.
    glm::vec3 lo(std::numeric_limits<float>::max()), hi(-std::numeric_limits<float>::max());
    for (const glm::uvec3& f : mesh_.faces)
      for (int k = 0; k < 3; ++k) lo = glm::min(lo, mesh_.positions[f[k]]), hi = glm::max(hi, mesh_.positions[f[k]]);
    if (mesh_.faces.empty()) lo = hi = glm::vec3(0.0f);
    mirror_centre_ = (lo + hi) * 0.5f;
  }
  const int axis = mirror == 'x' ? 0 : mirror == 'y' ? 1 : 2;
  glm::mat4 S(1.0f);
  S[axis][axis] = -1.0f;
  S[3][axis] = 2.0f * (*mirror_centre_)[axis];
  return S;
}

namespace {
// A face an operation changed twice (an operation and its mirror image): one change, from what
// it held before to what it holds now.
void fold_face_changes(Delta& d) {
  std::unordered_map<uint32_t, size_t> at;
  std::vector<FaceChange> folded;
  folded.reserve(d.faces.size());
  for (const FaceChange& c : d.faces) {
    auto [it, fresh] = at.try_emplace(c.face, folded.size());
    if (fresh) folded.push_back(c);
    else folded[it->second].after = c.after;
  }
  d.faces = std::move(folded);
}
}  // namespace

std::optional<OpError> Document::apply_mirrored_fill(const FillOp& op, Delta& d) {
  // The fill, then the same fill clicked in the mirrored world's camera (the mirror image of the
  // point). A mirror image the first fill already reached (a region that crosses the plane) is
  // not filled again: it would flood whatever touches the new colour.
  FillOp plain = op;
  plain.mirror = 0;
  FillOp image = plain;
  image.camera.view = op.camera.view * mirror_matrix(op.mirror);
  const std::optional<Rgba8> mirrored_before = pick_color(image.camera, image.point);
  std::optional<OpError> first = apply_fill(plain, d);
  if (first && first->code != "off_model") return first;
  if (!first && mirrored_before && pick_color(image.camera, image.point) != mirrored_before) {
    fold_face_changes(d);
    return std::nullopt;
  }
  std::optional<OpError> second = apply_fill(image, d);
  if (first && second) return first;
  fold_face_changes(d);
  return std::nullopt;
}

std::optional<OpError> Document::apply_mirrored(const StrokeOp& op, Delta& d) {
  // The mirror image of a stroke is the same stroke drawn in the camera of the mirrored world:
  // view' = view * S, S the reflection across the plane through the bounding box's centre.
  const glm::mat4 S = mirror_matrix(op.mirror);
  StrokeOp plain = op;
  plain.mirror = 0;
  std::optional<OpError> first = apply_stroke(plain, d);
  if (first && first->code != "off_model") return first;  // refused as it stands: nothing changed
  StrokeOp image = plain;
  image.camera.view = op.camera.view * S;
  if (image.gesture) image.gesture |= kMirrorGesture;  // its own walk and compositing
  std::optional<OpError> second = apply_stroke(image, d);
  if (first && second) return first;
  // The stroke and its mirror image are one gesture for undo: the seq of the first piece either
  // of them painted (one of them may have missed the model at first).
  if (plain.gesture) {
    auto a = gestures_.find(plain.gesture), b = gestures_.find(image.gesture);
    uint64_t g = 0;
    for (auto it : {a, b})
      if (it != gestures_.end()) g = g ? std::min(g, it->second.first_seq) : it->second.first_seq;
    for (auto it : {a, b})
      if (it != gestures_.end()) it->second.first_seq = g;
    if (g) d.gesture = g;
  }
  fold_face_changes(d);
  return std::nullopt;
}

}  // namespace chameleon
