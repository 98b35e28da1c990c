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


// A glTF primitive for KHR_draco_mesh_compression (export/scene.cpp): named attributes over
// `points` points (values as doubles, ncomp per point; `integer`: JOINTS_n, kept exact as
// unsigned 16-bit) and triangles. Edgebreaker; positions and UVs quantised to 16 bits, normals
// to 12, colours to 10, other floats (tangents, weights) to 12. Returns the bitstream and, in
// `ids`, each attribute's unique id in it, and in `decoded_points` the points a decoder gets
// (edgebreaker may split a non-manifold vertex: glTF's accessor counts are those); empty +
// *error on failure.
struct DracoAttribute {
  std::string name;  // glTF semantic: POSITION, NORMAL, TEXCOORD_n, COLOR_n, others generic
  int ncomp = 0;
  bool integer = false;
  const std::vector<double>* values = nullptr;
};
std::string encode_draco_primitive(const std::vector<DracoAttribute>& attrs, size_t points,
                                   const std::vector<uint32_t>& index, std::vector<int>& ids, size_t& decoded_points, size_t& decoded_faces,
                                   std::string* error);

// Empty string + *error on failure. `sequential` false: edgebreaker (reorders faces and points).
// `extra`: more per-vertex attributes (one value set per mesh vertex; the MESH message's look
// attributes, codec/wire_mesh.h), quantised as encode_draco_primitive's; their unique ids in
// `extra_ids`.
std::string encode_draco(const Mesh& mesh, int quantization_bits, std::string* error, bool sequential = true,
                         const std::vector<DracoAttribute>& extra = {}, std::vector<int>* extra_ids = nullptr);

struct DecodedMesh {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> faces;
};
// Safe on untrusted bytes (draco_guard.h checks the sizes a header announces first).
std::optional<DecodedMesh> decode_draco(std::string_view bytes, std::string* error);

}  // namespace chameleon
