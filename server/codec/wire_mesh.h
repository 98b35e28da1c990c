// The mesh as the live wire sends it (PROTOCOL.md §9.3): MESH, a Draco bitstream of the loaded
// positions and, for a glTF, the vertex attributes its materials read (authored normals and
// tangents, every UV set, vertex colours, in world space as the loader flattened the scene); and
// LOOK, the file's materials as a GLB of their own (no meshes) that a browser's glTF loader turns
// into the materials it would show for the file, with the base colour left to the patches.
#pragma once
#include <memory>
#include <string>

#include "mesh.h"

namespace chameleon {

struct WireMesh {
  std::shared_ptr<const std::string> draco;  // MESH's body
  std::shared_ptr<const std::string> look;   // LOOK's body; empty: nothing to send (not a glTF)
  uint32_t materials = 0;                    // LOOK's material count
};

// Empty draco + *error when the mesh cannot be encoded. A glTF whose attributes cannot be read
// again goes without them and without LOOK (*error says why; the draco is still good).
// `max_pixels`: what LOOK's images may declare together (their headers' sizes; every browser
// decodes them): an image past it, or one whose size cannot be read (WebP), stays out, and the
// material slots reading it are dropped.
WireMesh encode_wire_mesh(const Mesh& mesh, std::string* error, uint64_t max_pixels = uint64_t(1) << 26);

}  // namespace chameleon
