// Draco for the MESH message (PROTOCOL.md §9.3): the document's positions and faces, encoded with
// MESH_SEQUENTIAL_ENCODING so that decoded face i and point j keep their indices, positions
// quantised to `quantization_bits`; and the decoder a client would use (tests, tools).
#pragma once
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <glm/glm.hpp>

#include "mesh.h"

namespace chameleon {

// Empty string + *error on failure. `sequential` false: edgebreaker (reorders faces and points).
std::string encode_draco(const Mesh& mesh, int quantization_bits, std::string* error, bool sequential = true);

struct DecodedMesh {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> faces;
};
// Safe on untrusted bytes (draco_guard.h checks the sizes a header announces first).
std::optional<DecodedMesh> decode_draco(std::string_view bytes, std::string* error);

}  // namespace chameleon
