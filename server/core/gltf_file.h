// A glTF file opened again for its export (export/scene.cpp): its JSON, its buffers, and every
// attribute of a primitive, read with the loader's own checks (mesh_io_gltf.cpp).
#pragma once
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "error.h"
#include "mesh.h"

namespace chameleon {

// One vertex attribute of a primitive as doubles (count x ncomp), normalized integers already
// mapped to [0, 1] / [-1, 1], and how the file stored it.
struct GltfAttribute {
  int ncomp = 0;
  int component_type = 0;  // 5120..5126
  bool normalized = false;
  std::vector<double> values;
  size_t count() const { return ncomp ? values.size() / size_t(ncomp) : 0; }
};

struct GltfPrimitiveData {
  std::map<std::string, GltfAttribute> attributes;               // POSITION, NORMAL, TEXCOORD_1 ...
  std::vector<std::map<std::string, GltfAttribute>> targets;    // morph targets
};

class GltfFile {
 public:
  // Parses the source's JSON and resolves its buffers; Error{"export_failed", ...} when it
  // cannot (the file was read once already, so this is not expected).
  static Result<std::shared_ptr<GltfFile>> open(const GltfSource& source);
  ~GltfFile();
  const nlohmann::json& json() const;
  size_t buffer_count() const;
  std::string_view buffer(size_t i) const;
  // The bytes of buffer view `bv` (empty when it is out of range).
  std::string_view view(int bv) const;
  // The encoded bytes (PNG, JPEG ...) of image `image`: its buffer view, data URI or file
  // beside the glTF; empty when it has none that can be read.
  std::string image_bytes(int image) const;
  // Every attribute of mesh `mesh`'s primitive `prim`, in the order of its vertices (a Draco
  // primitive's decoded points, as the loader read it).
  Result<GltfPrimitiveData> primitive(int mesh, int prim) const;

 private:
  GltfFile();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace chameleon
