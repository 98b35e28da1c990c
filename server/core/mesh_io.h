// Mesh loaders: OBJ (+MTL map_Kd), PLY (ASCII / binary, faces or tristrips), glTF 2.0 / GLB
// (incl. KHR_draco_mesh_compression), STL (ASCII / binary), raw Draco (.drc).
//
// Contract: safe on untrusted input. A broken or unsupported file is refused with a MeshError
// naming the file, the position (line for text formats, byte offset for binary ones) and the
// reason; loaders never crash, never read out of bounds, and never return a mesh with an index
// out of range or a non-finite coordinate. Polygons are fan-triangulated; faces keep file order.
#pragma once
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>

#include "error.h"
#include "mesh.h"

namespace chameleon {

struct MeshError {
  std::string file;      // as given by the caller
  std::string position;  // "line 12", "byte 4096", or "" when the whole file is at fault
  std::string reason;    // "face index 7 out of range (file has 5 vertices)"
  std::string message() const;  // "FILE: POSITION: REASON"
  // As the server's one error shape (error.h): code "too_large" past a limit, else "bad_mesh".
  Error error() const { return Error{over_limit() ? "too_large" : "bad_mesh", message()}; }
  // The file is well formed but over one of LoadOptions' limits (HTTP 413 rather than 400):
  // its reason starts with kOverLimit.
  bool over_limit() const { return reason.rfind(kOverLimit, 0) == 0; }
  static constexpr const char* kOverLimit = "too large: ";
};

struct LoadOptions {
  // Base-colour texture for a mesh whose file names none (for instance an OBJ without MTL).
  std::optional<std::string> texture_path;
  // Hostile-input guards, each checked before what it bounds is allocated (accessor and
  // element counts against the bytes really present, image sizes from their headers). The
  // defaults fit a 2-core, 24 GiB server (`chameleon serve --max-faces` etc. set them there).
  size_t max_faces = 2'000'000;
  size_t max_vertices = 2'000'000;
  // Decoded texture pixels per file (every image it holds together): 4096 x 4096. Measured on
  // llvmpipe: an 8192 x 8192 texture took ~600 ms to hand to GL (on its document's worker, so
  // every document sharing it waited), ~440 MiB of RSS, and overflowed the renderer's 128 MiB
  // texture budget, so each render uploaded it again.
  uint64_t max_texture_pixels = uint64_t(1) << 24;
  // Every coordinate's magnitude, after the file's transforms: Draco's quantisation, the GL
  // camera and the packer work in float, and an extent near FLT_MAX overflows there.
  double max_coordinate = 1e9;
};

using LoadResult = std::variant<Mesh, MeshError>;

// Picks the format from the extension (case-insensitive), falling back to the content's magic.
LoadResult load_mesh_file(const std::string& path, const LoadOptions& options = {});

// Loads from memory: `name` is used in errors and its extension picks the format; `base_dir`
// resolves relative texture / MTL / buffer files (empty: external files are not read).
LoadResult load_mesh_bytes(std::string_view bytes, const std::string& name,
                           const std::string& base_dir, const LoadOptions& options = {});

}  // namespace chameleon
