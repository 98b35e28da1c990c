// libFuzzer harness: the OBJ loader (server/core/mesh_io.cpp) through load_mesh_bytes.
#include "mesh_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::load_and_check(data, size, "fuzz.obj");
  return 0;
}
