// Refinement (the paper's future work, "subdividing big faces"; PROTOCOL.md §4.6): longest-edge
// bisection of faces a stroke needs smaller, the records clients replay, and the look-ups from
// the loaded mesh's faces to the halves that show them now.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"

namespace chameleon {

// ---------------------------------------------------------------------------------------------
// Refinement (Refinement in document.h; PROTOCOL.md §4.6).

// A half of a face's entry: the same patch, UVs and q at the half's corners. (u q, v q, q) is
// linear over the face in 3D, so the midpoint's values are the mean of the edge's ends, and the
// half shows exactly what the face showed.
FaceEntry refined_half(const FaceEntry& e, int k, int which) {
  auto P = [&](int i) { return glm::vec3(e.uv[size_t(i)] * e.q[size_t(i)], e.q[size_t(i)]); };
  const int k1 = (k + 1) % 3, k2 = (k + 2) % 3;
  const glm::vec3 mid = (P(k) + P(k1)) * 0.5f;
  const glm::vec3 c[3] = {which == 0 ? P(k) : mid, which == 0 ? mid : P(k1), P(k2)};
  FaceEntry out = e;
  for (size_t j = 0; j < 3; ++j) {
    out.q[j] = c[j].z;
    out.uv[j] = glm::vec2(c[j].x, c[j].y) / c[j].z;
  }
  // Detail is a metric in the face's own parameter (detail.h): the half's parameter maps into
  // the face's by A (columns: the half's edges in the face's parameter), so K' = A^T K A.
  const glm::vec2 par[3] = {{0, 0}, {1, 0}, {0, 1}};
  const glm::vec2 pm = (par[k] + par[k1]) * 0.5f;
  const glm::vec2 h0 = which == 0 ? par[k] : pm, h1 = which == 0 ? pm : par[k1], h2 = par[k2];
  const glm::mat2 A(h1 - h0, h2 - h0);
  const glm::mat2 K(e.detail.xx, e.detail.xy, e.detail.xy, e.detail.yy);
  const glm::mat2 R = glm::transpose(A) * K * A;
  out.detail = Detail{R[0][0], 0.5f * (R[0][1] + R[1][0]), R[1][1]};
  return out;
}

namespace {

double edge_len2(const Mesh& m, uint32_t f, int k) {
  const glm::dvec3 a(m.positions[m.faces[f][k]]), b(m.positions[m.faces[f][(k + 1) % 3]]);
  const glm::dvec3 d = b - a;
  return glm::dot(d, d);
}

int longest_edge(const Mesh& m, uint32_t f) {
  int best = 0;
  double l = edge_len2(m, f, 0);
  for (int k = 1; k < 3; ++k)
    if (const double lk = edge_len2(m, f, k); lk > l * (1.0 + 1e-9)) best = k, l = lk;
  return best;
}
}  // namespace

void Document::apply_refinement(const Refinement& r) {
  const glm::uvec3 F = mesh_.faces[r.face];
  const int k = r.edge, k1 = (k + 1) % 3, k2 = (k + 2) % 3;
  if (r.vertex == mesh_.positions.size()) mesh_.positions.push_back(r.position);
  const uint32_t m = r.vertex;
  mesh_.faces.push_back({F[k], m, F[k2]});
  mesh_.faces.push_back({m, F[k1], F[k2]});
  const uint32_t g = mesh_.face_group[r.face];
  mesh_.face_group.push_back(g);
  mesh_.face_group.push_back(g);
  if (mesh_.corner_uvs.size() == size_t(r.first_child) * 3) {
    const size_t o = size_t(r.face) * 3;
    const glm::vec2 ua = mesh_.corner_uvs[o + k], ub = mesh_.corner_uvs[o + k1], uc = mesh_.corner_uvs[o + k2];
    const glm::vec2 um = (ua + ub) * 0.5f;
    mesh_.corner_uvs.insert(mesh_.corner_uvs.end(), {ua, um, uc, um, ub, uc});
  }
  const FaceEntry parent = entries_[r.face];
  entries_.push_back(refined_half(parent, k, 0));
  entries_.push_back(refined_half(parent, k, 1));
  const FaceEntry imported = import_entries_[r.face];
  import_entries_.push_back(refined_half(imported, k, 0));
  import_entries_.push_back(refined_half(imported, k, 1));
  marks_.stamp.push_back(0);
  marks_.stamp.push_back(0);
  if (auto it = patch_faces_.find(parent.patch); it != patch_faces_.end()) {
    it->second.push_back(r.first_child);
    it->second.push_back(r.first_child + 1);
  }
  retired_[r.face] = {r.first_child, uint8_t(k), F};
  mesh_.faces[r.face] = {F[k], F[k], F[k]};
  refinement_log_.push_back(r);
}

std::vector<glm::uvec3> Document::base_faces() const {
  std::vector<glm::uvec3> faces(mesh_.faces.begin(), mesh_.faces.begin() + ptrdiff_t(base_faces_));
  for (const auto& [f, s] : retired_)
    if (f < base_faces_) faces[f] = s.triangle;
  return faces;
}

Mesh Document::base_mesh() const {
  Mesh m;
  m.positions.assign(mesh_.positions.begin(), mesh_.positions.begin() + ptrdiff_t(base_vertices_));
  m.faces = base_faces();
  m.face_group.assign(mesh_.face_group.begin(), mesh_.face_group.begin() + ptrdiff_t(base_faces_));
  m.group_names = mesh_.group_names;
  if (mesh_.corner_uvs.size() >= base_faces_ * 3)
    m.corner_uvs.assign(mesh_.corner_uvs.begin(), mesh_.corner_uvs.begin() + ptrdiff_t(base_faces_ * 3));
  m.wrap_u = mesh_.wrap_u, m.wrap_v = mesh_.wrap_v;
  return m;
}

void Document::apply_refinements(const std::vector<Refinement>& rs) {
  for (size_t i = 0; i < rs.size();) {
    const Refinement& r = rs[i];
    apply_refinement(r);
    if (r.twin != kNoFace && i + 1 < rs.size()) {
      const Refinement& t = rs[i + 1];
      apply_refinement(t);
      topology_.bisect(mesh_, r.face, r.edge, r.first_child, t.face, t.edge, t.first_child);
      i += 2;
    } else {
      topology_.bisect(mesh_, r.face, r.edge, r.first_child, kNoFace, 0, 0);
      i += 1;
    }
  }
}

// Rivara's longest-edge bisection: a face is halved across its longest edge together with the
// face across that edge, once that edge is the neighbour's longest too (else the neighbour is
// refined first). The mesh stays conforming (no T-junctions: the surface walk, flood fill and
// boundary edges see the halves as ordinary faces) and the angles stay bounded.
bool Document::bisect_lepp(uint32_t f, Delta& d, size_t& budget, int depth) {
  for (int guard = 0; !retired(f); ++guard) {
    if (budget < 4 || depth > 64 || guard > 64) return false;
    const int e = longest_edge(mesh_, f);
    const uint32_t n = topology_.raw_neighbour(f, e);
    int en = -1;
    if (n != kNoFace)
      for (int j = 0; j < 3; ++j)
        if (topology_.raw_neighbour(n, j) == f) en = j;
    if (n != kNoFace && en >= 0 && longest_edge(mesh_, n) != en) {
      if (!bisect_lepp(n, d, budget, depth + 1)) return false;
      continue;
    }
    const glm::uvec3 F = mesh_.faces[f];
    const glm::vec3 mid = (mesh_.positions[F[e]] + mesh_.positions[F[(e + 1) % 3]]) * 0.5f;
    std::vector<Refinement> rs;
    Refinement r;
    r.face = f, r.edge = uint8_t(e), r.position = mid;
    r.vertex = uint32_t(mesh_.positions.size());
    r.first_child = uint32_t(mesh_.faces.size());
    r.twin = (n != kNoFace && en >= 0) ? n : kNoFace;
    rs.push_back(r);
    if (r.twin != kNoFace) {
      const glm::uvec3 N = mesh_.faces[n];
      Refinement t;
      t.face = n, t.edge = uint8_t(en), t.position = mid;
      // The twin shares the midpoint when it uses the same two vertices; a seam (the file split
      // its vertices there) gets a second vertex at the same position.
      const bool shared = (N[en] == F[(e + 1) % 3] && N[(en + 1) % 3] == F[e]) || (N[en] == F[e] && N[(en + 1) % 3] == F[(e + 1) % 3]);
      t.vertex = shared ? r.vertex : r.vertex + 1;
      t.first_child = r.first_child + 2;
      rs.push_back(t);
    }
    apply_refinements(rs);
    d.refinements.insert(d.refinements.end(), rs.begin(), rs.end());
    budget -= 2 * rs.size();
  }
  return true;
}

RayCaster::Hit Document::leaf_of(RayCaster::Hit h) const {
  for (auto it = retired_.find(h.face); it != retired_.end(); it = retired_.find(h.face)) {
    const int k = it->second.edge, k1 = (k + 1) % 3, k2 = (k + 2) % 3;
    const float la = h.bary[k], lb = h.bary[k1], lc = h.bary[k2];
    if (la >= lb) {
      h.face = it->second.first_child;
      h.bary = {la - lb, 2.0f * lb, lc};
    } else {
      h.face = it->second.first_child + 1;
      h.bary = {2.0f * la, lb - la, lc};
    }
  }
  return h;
}

void Document::restore_where(Delta& d, uint32_t f, const FaceEntry& expect, const FaceEntry& value, bool dry,
                             PatchId* need) {
  if (auto it = retired_.find(f); it != retired_.end()) {
    for (int which = 0; which < 2; ++which)
      restore_where(d, it->second.first_child + uint32_t(which), refined_half(expect, it->second.edge, which),
                    refined_half(value, it->second.edge, which), dry, need);
    return;
  }
  if (!(entries_[f] == expect)) return;
  if (dry) {
    if (need) *need = value.patch;
    return;
  }
  set_entry(d, f, value);
}

}  // namespace chameleon
