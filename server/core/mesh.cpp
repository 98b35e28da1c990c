#include "mesh.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <unordered_map>

namespace chameleon {

char guess_up_axis(const Mesh& mesh) {
  if (mesh.gltf || mesh.positions.empty()) return 'y';
  glm::vec3 lo(std::numeric_limits<float>::max()), hi(-std::numeric_limits<float>::max());
  for (const glm::vec3& p : mesh.positions) lo = glm::min(lo, p), hi = glm::max(hi, p);
  double base[3] = {0, 0, 0}, total = 0;
  for (const glm::uvec3& f : mesh.faces) {
    if (f.x >= mesh.positions.size() || f.y >= mesh.positions.size() || f.z >= mesh.positions.size()) continue;
    const glm::vec3 a = mesh.positions[f.x], b = mesh.positions[f.y], c = mesh.positions[f.z];
    const glm::vec3 n = glm::cross(b - a, c - a);
    const double area2 = glm::length(n);
    if (!(area2 > 0)) continue;
    total += area2;
    const glm::vec3 centre = (a + b + c) / 3.0f;
    for (int k : {1, 2}) {
      const float h = hi[k] - lo[k];
      if (h > 0 && centre[k] <= lo[k] + 0.02f * h && -n[k] >= 0.7071 * area2) base[k] += area2;
    }
  }
  return base[2] > 2.0 * base[1] && base[2] > 0.002 * total ? 'z' : 'y';
}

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

namespace {
// Half-edges a (face a / 3, edge a % 3) and b of the same edge: do the two faces' UVs differ at
// either shared corner? (A seam of the imported UV layout.)
bool uv_seam(const Mesh& mesh, uint32_t a, uint32_t b) {
  const uint32_t fa = a / 3, fb = b / 3;
  const int ka = int(a % 3), kb = int(b % 3);
  // The edge runs (ka, ka + 1) in face a and, the other way, (kb + 1, kb) in face b.
  auto uv = [&](uint32_t f, int k) { return mesh.corner_uvs[size_t(f) * 3 + size_t(k % 3)]; };
  auto differ = [](glm::vec2 p, glm::vec2 q) { return std::abs(p.x - q.x) > 1e-6f || std::abs(p.y - q.y) > 1e-6f; };
  const glm::uvec3& A = mesh.faces[fa];
  const glm::uvec3& B = mesh.faces[fb];
  // Match corners by position (welding may join split vertices).
  const glm::vec3 pa0 = mesh.positions[A[size_t(ka)]];
  const bool same_dir = mesh.positions[B[size_t(kb)]] == pa0;
  const int b0 = same_dir ? kb : (kb + 1) % 3, b1 = same_dir ? (kb + 1) % 3 : kb;
  return differ(uv(fa, ka), uv(fb, b0)) || differ(uv(fa, ka + 1), uv(fb, b1));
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

  // A face over the same three vertices as an earlier one (a surface doubled in the file) takes
  // no part in adjacency: its edges would be shared by four faces, boundaries for every walk, so
  // a stroke would stop at its first face. The copy is painted with its original (Document's
  // twins, instances.cpp).
  std::vector<uint8_t> copy(nf, 0);
  for (const auto& group : coincident_faces(nf, [&](uint32_t f) { return std::array<uint32_t, 3>{wfaces_[f][0], wfaces_[f][1], wfaces_[f][2]}; }))
    for (size_t k = 1; k < group.size(); ++k) copy[group[k]] = 1;

  // Sort half-edges by undirected key; a key shared by exactly two faces is a manifold edge.
  std::vector<std::pair<uint64_t, uint32_t>> half;  // key, face*3+k
  half.reserve(nf * 3);
  for (size_t f = 0; f < nf; ++f) {
    const glm::uvec3& w = wfaces_[f];
    if (w[0] == w[1] || w[1] == w[2] || w[0] == w[2] || copy[f]) continue;  // degenerate or a copy: no adjacency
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
      if (options.uv_seam_boundaries && mesh.corner_uvs.size() == nf * 3 && uv_seam(mesh, a, b))
        group_edge_[a] = group_edge_[b] = 1;
    }
    i = j;
  }
}

namespace {
uint64_t pos_hash(const glm::vec3& p) {
  PosKey k{float_bits(p.x), float_bits(p.y), float_bits(p.z)};
  return uint64_t(PosHash{}(k));
}
}  // namespace

uint32_t Topology::weld_new(const Mesh& mesh, uint32_t vertex) {
  // A new midpoint welds to a vertex at exactly the same position (the twin's midpoint, or a
  // file vertex), found by position hash among all vertices (indexed on first use).
  if (vertex < weld_.size() && weld_[vertex] != ~0u) return weld_[vertex];
  if (by_pos_.empty())
    for (uint32_t i = 0; i < weld_.size(); ++i) by_pos_.emplace(pos_hash(mesh.positions[i]), i);
  if (weld_.size() < mesh.positions.size()) weld_.resize(mesh.positions.size(), ~0u);
  const glm::vec3& p = mesh.positions[vertex];
  const uint64_t h = pos_hash(p);
  uint32_t id = ~0u;
  auto range = by_pos_.equal_range(h);
  for (auto it = range.first; it != range.second && id == ~0u; ++it) {
    const glm::vec3& q = mesh.positions[it->second];
    if (float_bits(q.x) == float_bits(p.x) && float_bits(q.y) == float_bits(p.y) && float_bits(q.z) == float_bits(p.z))
      id = weld_[it->second];
  }
  if (id == ~0u) id = uint32_t(welded_count_++);
  weld_[vertex] = id;
  by_pos_.emplace(h, vertex);
  return id;
}

void Topology::bisect(const Mesh& mesh, uint32_t f, int k, uint32_t first, uint32_t twin, int twin_k,
                      uint32_t twin_first) {
  const size_t nf = mesh.faces.size();
  wfaces_.resize(nf, glm::uvec3(0));
  adj_.resize(nf * 3, kNoFace);
  group_edge_.resize(nf * 3, 0);
  // One side: the parent's outer edges go to its children; its split edge's halves pair with
  // the twin's children (the twin's edge runs the other way: its first child holds our second
  // half).
  auto side = [&](uint32_t p, int pk, uint32_t c0) {
    const uint32_t c1 = c0 + 1;
    for (uint32_t c : {c0, c1})
      wfaces_[c] = {weld_new(mesh, mesh.faces[c][0]), weld_new(mesh, mesh.faces[c][1]), weld_new(mesh, mesh.faces[c][2])};
    const size_t P = size_t(p) * 3;
    const int k1 = (pk + 1) % 3, k2 = (pk + 2) % 3;
    // child 0 = (v_k, m, v_k2): edge 1 (m, v_k2) is internal, edge 2 (v_k2, v_k) is the parent's edge k2.
    // child 1 = (m, v_k1, v_k2): edge 1 (v_k1, v_k2) is the parent's edge k1, edge 2 (v_k2, m) internal.
    adj_[size_t(c0) * 3 + 1] = c1, adj_[size_t(c1) * 3 + 2] = c0;
    auto hand_over = [&](int parent_edge, uint32_t child, int child_edge) {
      const uint32_t n = adj_[P + size_t(parent_edge)];
      adj_[size_t(child) * 3 + size_t(child_edge)] = n;
      group_edge_[size_t(child) * 3 + size_t(child_edge)] = group_edge_[P + size_t(parent_edge)];
      if (n != kNoFace)
        for (int j = 0; j < 3; ++j)
          if (adj_[size_t(n) * 3 + size_t(j)] == p) adj_[size_t(n) * 3 + size_t(j)] = child;
    };
    hand_over(k2, c0, 2);
    hand_over(k1, c1, 1);
    group_edge_[size_t(c0) * 3] = group_edge_[size_t(c1) * 3] = group_edge_[P + size_t(pk)];
    // A marked edge's halves are marked.
    const glm::uvec3& w = wfaces_[p];
    if (user_.count(edge_key(w[pk], w[k1]))) {
      user_.insert(edge_key(wfaces_[c0][0], wfaces_[c0][1]));
      user_.insert(edge_key(wfaces_[c1][0], wfaces_[c1][1]));
    }
  };
  const bool same_way = twin != kNoFace && wfaces_[twin][twin_k] == wfaces_[f][k];  // inconsistently oriented pair
  side(f, k, first);
  if (twin != kNoFace) {
    side(twin, twin_k, twin_first);
    const uint32_t a = same_way ? twin_first : twin_first + 1, b = same_way ? twin_first + 1 : twin_first;
    adj_[size_t(first) * 3] = a, adj_[size_t(a) * 3] = first;
    adj_[size_t(first + 1) * 3] = b, adj_[size_t(b) * 3] = first + 1;
  } else {
    adj_[size_t(first) * 3] = adj_[size_t(first + 1) * 3] = kNoFace;
  }
  for (uint32_t p : {f, twin}) {
    if (p == kNoFace) continue;
    for (int j = 0; j < 3; ++j) adj_[size_t(p) * 3 + size_t(j)] = kNoFace;
    const uint32_t w0 = wfaces_[p][0];
    wfaces_[p] = {w0, w0, w0};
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
