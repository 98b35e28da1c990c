// The state hash (PROTOCOL.md §9.4): FNV-1a 64 over the refined mesh's records, every face entry
// that shows (in face order) and every patch those entries use (in id order). One definition for
// the engine (Document::state_hash) and for clients' copies (protocol::state_hash), which must
// agree byte for byte.
#pragma once
#include <array>
#include <cstddef>
#include <cstdint>

#include <glm/glm.hpp>

#include "image.h"
#include "render_api.h"

namespace chameleon {

class StateHasher {
 public:
  // 1. Each refinement record, in order.
  void refinement(uint32_t face, uint32_t edge, uint32_t vertex, const glm::vec3& position) {
    const uint32_t w[3] = {face, edge, vertex};
    add(w, sizeof w);
    add(&position, sizeof position);
  }
  // 2. Each face that shows (retired faces skipped), in face order: its patch, UVs and q.
  void face(PatchId patch, const std::array<glm::vec2, 3>& uv, const std::array<float, 3>& q) {
    const uint64_t id = patch;
    add(&id, sizeof id);
    add(uv.data(), sizeof uv);
    add(q.data(), sizeof q);
  }
  // 3. Each patch the faces use, in id order: id, size, pixels.
  void patch(PatchId patch, const Image& img) {
    const uint64_t id = patch;
    add(&id, sizeof id);
    const int32_t wh[2] = {img.width, img.height};
    add(wh, sizeof wh);
    add(img.pixels.data(), img.pixels.size() * sizeof(Rgba8));
  }
  uint64_t value() const { return h_; }

 private:
  void add(const void* data, size_t n) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < n; ++i) h_ = (h_ ^ p[i]) * 0x100000001b3ull;
  }
  uint64_t h_ = 0xcbf29ce484222325ull;
};

}  // namespace chameleon
