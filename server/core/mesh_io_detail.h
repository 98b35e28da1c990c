// Internals shared by the mesh loaders' translation units (mesh_io.cpp, mesh_io_gltf.cpp).
// Not part of the library's interface.
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "mesh_io.h"

namespace chameleon::meshio_detail {

// Throws the MeshError that load_mesh_* turn into their error value (mesh_io.cpp).
[[noreturn]] void fail(const std::string& file, std::string position, std::string reason);
std::string byte_pos(size_t byte);
// "too large: " + what: the reason of a MeshError over one of LoadOptions' limits.
std::string over_limit(const std::string& what);
// PNG or JPEG bytes to RGBA8; false and a reason when they cannot be read. An image of more
// than `max_pixels` (read from its header, before any pixel is decoded) throws an over-limit
// MeshError for `file`.
bool decode_image(std::string_view bytes, Image& out, std::string& why, uint64_t max_pixels,
                  const std::string& file);

// glTF 2.0 (JSON or GLB, incl. KHR_draco_mesh_compression) and raw Draco (mesh_io_gltf.cpp).
Mesh load_gltf(std::string_view bytes, const std::string& name, const std::string& base_dir,
               const LoadOptions& opt, bool binary);
Mesh load_drc(std::string_view bytes, const std::string& name, const LoadOptions& opt);

}  // namespace chameleon::meshio_detail
