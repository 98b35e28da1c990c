#include "mesh.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <unordered_map>

namespace chameleon {

std::string validate_mesh(const Mesh& mesh) {
  if (mesh.faces.empty()) return "the mesh has no faces";
  for (size_t i = 0; i < mesh.positions.size(); ++i) {
    const glm::vec3& p = mesh.positions[i];
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
      return "vertex " + std::to_string(i) + " has a non-finite coordinate";
  }
  const size_t n = mesh.positions.size();
  for (size_t f = 0; f < mesh.faces.size(); ++f)
    for (int k = 0; k < 3; ++k)
      if (mesh.faces[f][k] >= n)
        return "face " + std::to_string(f) + " uses vertex " + std::to_string(mesh.faces[f][k]) +
               " but the mesh has " + std::to_string(n) + " vertices";
  if (!mesh.face_group.empty() && mesh.face_group.size() != mesh.faces.size())
    return "face_group has " + std::to_string(mesh.face_group.size()) + " entries for " +
           std::to_string(mesh.faces.size()) + " faces";
  if (!mesh.corner_uvs.empty() && mesh.corner_uvs.size() != mesh.faces.size() * 3)
    return "corner_uvs has " + std::to_string(mesh.corner_uvs.size()) + " entries, expected " +
           std::to_string(mesh.faces.size() * 3);
  return {};
}

namespace {
struct PosKey {
  uint32_t x, y, z;
  bool operator==(const PosKey&) const = default;
};
struct PosHash {
  size_t operator()(const PosKey& k) const {
    uint64_t h = k.x * 0x9E3779B97F4A7C15ull;
    h ^= (k.y + 0x7f4a7c15ull + (h << 6) + (h >> 2));
    h ^= (k.z * 0xC2B2AE3D27D4EB4Full + (h << 6) + (h >> 2));
    return size_t(h);
  }
};
uint32_t float_bits(float f) {
  if (f == 0.0f) f = 0.0f;  // -0 and +0 weld together
  uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}
}  // namespace

Topology::Topology(const Mesh& mesh, Options options) {
  // Weld exactly coincident positions: adjacency is a property of the surface, not of how the
  // file split its vertices (UV seams, normals).
  weld_.resize(mesh.positions.size());
  std::unordered_map<PosKey, uint32_t, PosHash> ids;
  ids.reserve(mesh.positions.size() * 2);
  for (size_t i = 0; i < mesh.positions.size(); ++i) {
    const glm::vec3& p = mesh.positions[i];
    auto [it, fresh] = ids.try_emplace(PosKey{float_bits(p.x), float_bits(p.y), float_bits(p.z)},
                                       uint32_t(ids.size()));
    weld_[i] = it->second;
  }
  welded_count_ = ids.size();

  const size_t nf = mesh.faces.size();
  wfaces_.resize(nf);
  for (size_t f = 0; f < nf; ++f)
    wfaces_[f] = {weld_[mesh.faces[f][0]], weld_[mesh.faces[f][1]], weld_[mesh.faces[f][2]]};

  // Sort half-edges by undirected key; a key shared by exactly two faces is a manifold edge.
  std::vector<std::pair<uint64_t, uint32_t>> half;  // key, face*3+k
  half.reserve(nf * 3);
  for (size_t f = 0; f < nf; ++f) {
    const glm::uvec3& w = wfaces_[f];
    if (w[0] == w[1] || w[1] == w[2] || w[0] == w[2]) continue;  // degenerate: no adjacency
    for (int k = 0; k < 3; ++k) half.emplace_back(edge_key(w[k], w[(k + 1) % 3]), uint32_t(f * 3 + k));
  }
  std::sort(half.begin(), half.end());
  adj_.assign(nf * 3, kNoFace);
  group_edge_.assign(nf * 3, 0);
  for (size_t i = 0; i < half.size();) {
    size_t j = i;
    while (j < half.size() && half[j].first == half[i].first) ++j;
    if (j - i == 2) {
      uint32_t a = half[i].second, b = half[i + 1].second;
      adj_[a] = b / 3;
      adj_[b] = a / 3;
      if (options.group_boundaries && !mesh.face_group.empty() &&
          mesh.face_group[a / 3] != mesh.face_group[b / 3]) {
        group_edge_[a] = group_edge_[b] = 1;
      }
    }
    i = j;
  }
}

uint32_t Topology::neighbour(uint32_t f, int k) const {
  const size_t i = size_t(f) * 3 + size_t(k);
  const uint32_t n = adj_[i];
  if (n == kNoFace || group_edge_[i]) return kNoFace;
  if (!user_.empty()) {
    const glm::uvec3& w = wfaces_[f];
    if (user_.count(edge_key(w[k], w[(k + 1) % 3]))) return kNoFace;
  }
  return n;
}

bool Topology::set_user_boundary(uint64_t key, bool on) {
  const bool was = user_.count(key) != 0;
  if (on)
    user_.insert(key);
  else
    user_.erase(key);
  return was;
}

}  // namespace chameleon
