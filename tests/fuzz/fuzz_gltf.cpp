// libFuzzer harness: the glTF 2.0 loader (server/core/mesh_io_gltf.cpp): GLB (incl.
// KHR_draco_mesh_compression and embedded PNG/JPEG images), .gltf JSON with data: URIs, and raw
// Draco (.drc). The format is picked from the input's magic, as a server upload's name would.
#include <cstring>

#include "mesh_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const char* name = "fuzz.gltf";
  if (size >= 4 && std::memcmp(data, "glTF", 4) == 0) name = "fuzz.glb";
  else if (size >= 5 && std::memcmp(data, "DRACO", 5) == 0) name = "fuzz.drc";
  fuzz::load_and_check(data, size, name);
  return 0;
}
