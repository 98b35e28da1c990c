// Shared by the mesh-loader harnesses: load from memory (no base directory, so no external file is
// ever read) and check the loaders' contract (mesh_io.h) on every mesh they return.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

#include "mesh_io.h"

namespace fuzz {

[[noreturn]] inline void die(const char* what, const std::string& detail) {
  std::fprintf(stderr, "mesh contract violated: %s: %s\n", what, detail.c_str());
  std::abort();
}

inline void check_mesh(const chameleon::Mesh& m) {
  const size_t nv = m.positions.size(), nf = m.faces.size();
  if (nf == 0) die("mesh without faces", "");
  for (size_t i = 0; i < nv; ++i)
    for (int k = 0; k < 3; ++k)
      if (!std::isfinite(m.positions[i][k])) die("non-finite coordinate", "vertex " + std::to_string(i));
  for (size_t f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k)
      if (m.faces[f][k] >= nv) die("index out of range", "face " + std::to_string(f));
  if (m.face_group.size() != nf) die("face_group size", std::to_string(m.face_group.size()));
  for (uint32_t g : m.face_group)
    if (g >= m.group_names.size()) die("face_group out of range", std::to_string(g));
  if (!m.corner_uvs.empty() && m.corner_uvs.size() != nf * 3) die("corner_uvs size", "");
  if (m.texture) {
    const auto& t = *m.texture;
    if (t.width <= 0 || t.height <= 0 || t.pixels.size() != size_t(t.width) * size_t(t.height))
      die("texture size", std::to_string(t.width) + "x" + std::to_string(t.height));
  }
  const std::string why = chameleon::validate_mesh(m);
  if (!why.empty()) die("validate_mesh refused a loaded mesh", why);
  // What a document builds next; also exercises mesh.cpp on hostile geometry.
  chameleon::Topology topo(m, {});
  if (topo.welded_vertex_count() > nv) die("welded more vertices than the file has", "");
}

inline void load_and_check(const uint8_t* data, size_t size, const std::string& name) {
  chameleon::LoadOptions opt;
  // Smaller than the server's limits so one input cannot exhaust the fuzzer's memory.
  opt.max_faces = 1u << 20;
  opt.max_vertices = 1u << 20;
  auto r = chameleon::load_mesh_bytes(std::string_view(reinterpret_cast<const char*>(data), size),
                                      name, std::string(), opt);
  static const bool verbose = std::getenv("FUZZ_VERBOSE") != nullptr;
  if (auto* e = std::get_if<chameleon::MeshError>(&r)) {
    if (e->reason.empty()) die("error without a reason", e->message());
    if (verbose) std::fprintf(stderr, "refused: %s\n", e->message().c_str());
    return;
  }
  const chameleon::Mesh& m = std::get<chameleon::Mesh>(r);
  if (verbose)
    std::fprintf(stderr, "loaded: %zu vertices, %zu faces, %zu groups, uvs %zu, texture %s\n",
                 m.positions.size(), m.faces.size(), m.group_names.size(), m.corner_uvs.size(),
                 m.texture ? "yes" : "no");
  check_mesh(m);
}

}  // namespace fuzz
