// The history fold: the rule is in history_fold.h.
#include "history_fold.h"

#include <algorithm>

namespace chameleon {

std::vector<std::vector<uint32_t>> fold_history(const std::vector<Delta>& history, const std::vector<uint64_t>& held,
                                                size_t face_count) {
  auto is_held = [&](uint64_t seq) { return std::binary_search(held.begin(), held.end(), seq); };
  std::vector<std::vector<uint32_t>> kept(history.size());
  std::vector<uint64_t> next(face_count, 0);  // per face: the seq of the next operation that sets it
  for (size_t i = history.size(); i-- > 0;) {
    const Delta& d = history[i];
    const bool whole = is_held(d.seq);
    for (uint32_t r = 0; r < d.faces.size(); ++r) {
      const FaceChange& c = d.faces[r];
      if (c.face >= face_count) continue;
      const uint64_t ns = next[c.face];
      next[c.face] = d.seq;
      if (!whole && (ns == 0 || is_held(ns))) kept[i].push_back(r);
    }
  }
  return kept;
}

}  // namespace chameleon
