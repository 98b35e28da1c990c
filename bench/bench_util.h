// Shared by the paint benchmarks: order statistics as JSON, and the mesh argument convention
// (a path ending in "+texture" loads the spot_texture.png beside it). Header-only.
#pragma once
#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "mesh_io.h"

namespace chameleon::bench {

// The p-quantile (nearest rank) of v; 0 for an empty v.
inline double quantile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(std::max(1.0, std::ceil(p * double(v.size())))) - 1)];
}

inline nlohmann::json summary(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x;
  return {{"median", quantile(v, 0.5)}, {"p99", quantile(v, 0.99)},
          {"max", v.empty() ? 0.0 : *std::max_element(v.begin(), v.end())},
          {"mean", v.empty() ? 0.0 : sum / double(v.size())}};
}

struct BenchMesh {
  Mesh mesh;
  std::string label;  // file name, "(textured)" for "+texture"
};
// Loads MESH or MESH+texture; nullopt after printing the loader's error with `who`.
inline std::optional<BenchMesh> load_bench_mesh(std::string path, const char* who) {
  LoadOptions lo;
  const bool textured = path.size() > 8 && path.ends_with("+texture");
  if (textured) {
    path.resize(path.size() - 8);
    lo.texture_path = path.substr(0, path.find_last_of('/')) + "/spot_texture.png";
  }
  LoadResult r = load_mesh_file(path, lo);
  if (auto* e = std::get_if<MeshError>(&r)) {
    std::fprintf(stderr, "%s: %s\n", who, e->message().c_str());
    return std::nullopt;
  }
  return BenchMesh{std::move(std::get<Mesh>(r)), path.substr(path.find_last_of('/') + 1) + (textured ? " (textured)" : "")};
}

}  // namespace chameleon::bench
