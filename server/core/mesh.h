// The triangle mesh a document paints on, and its topology (welded adjacency, boundary edges).
#pragma once
#include <algorithm>
#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include <glm/glm.hpp>

#include "image.h"

namespace chameleon {

constexpr uint32_t kNoFace = 0xffffffffu;

// A mesh as read from a file: the file's own vertices (in file order) and its triangles.
// Polygons are fan-triangulated by the loaders; nothing is welded here (see Topology).
struct Mesh {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> faces;        // indices into positions
  std::vector<uint32_t> face_group;     // per face: source group / object / material / primitive id
  std::vector<std::string> group_names; // indexed by face_group
  // Optional per-corner texture coordinates (3 per face, glTF convention: v = 0 at the image's top
  // row) and the base-colour texture they address. Empty when the file has none.
  std::vector<glm::vec2> corner_uvs;
  std::optional<Image> texture;
  // How the texture is addressed outside [0, 1] along u and v (glTF sampler wrapS / wrapT,
  // REPEAT by default; OBJ's map_Kd repeats unless "-clamp on").
  enum class Wrap : uint8_t { repeat, mirrored_repeat, clamp_to_edge };
  Wrap wrap_u = Wrap::repeat, wrap_v = Wrap::repeat;
  // A glTF whose primitives use different base-colour images keeps them all: face f uses image
  // face_texture[f] (0: `texture`, k > 0: extra_textures[k - 1] with extra_wraps[k - 1],
  // kNoTexture: none). Empty face_texture: every face uses `texture`.
  static constexpr uint16_t kNoTexture = 0xffff;
  std::vector<Image> extra_textures;
  std::vector<std::array<Wrap, 2>> extra_wraps;
  std::vector<uint16_t> face_texture;
  // Per image (0: `texture`, k: extra_textures[k - 1]): the file had it as a JPEG, so the live
  // wire sends it as one (Patch::encoded).
  std::vector<bool> texture_jpeg;

  // Faces without an image (a primitive with no base-colour texture or no UVs for it) show this
  // colour when it is set: the material's base-colour factor. Empty: the document's base colour.
  std::vector<Rgba8> face_colour;
  // A glTF's own scene, kept so that an export writes the file back with its paint (GltfSource).
  std::shared_ptr<const struct GltfSource> gltf;
  // What the file holds that painting does not change (named in the upload's answer): "normal
  // maps: shown in the lit view and kept in the export; paint is colour only".
  std::vector<std::string> import_notes;

  size_t face_count() const { return faces.size(); }
  bool has_texture() const { return texture.has_value() && corner_uvs.size() == faces.size() * 3; }
};

// Where a glTF's faces came from. The loader flattens the scene into world space, one face group
// per primitive of each node that shows it, in file order; the export (export/scene.cpp) maps
// the paint back onto the file's own nodes, meshes and materials.
struct GltfSource {
  std::shared_ptr<const std::string> bytes;  // the file as loaded (GLB or .gltf JSON)
  std::string name, base_dir;                 // as given to the loader
  bool binary = false;
  struct Primitive {
    int node = -1;  // the node that shows it (-1: a file without nodes)
    int mesh = 0, prim = 0, material = -1;
    uint32_t first_face = 0, face_count = 0;      // its faces in the loaded mesh
    uint32_t first_vertex = 0, vertex_count = 0;  // its vertices there (the primitive's own, in order)
    bool flipped = false;  // the node mirrors it: corners 1 and 2 of its faces are swapped
    bool textured = false; // its faces show the base-colour image through the file's UVs
    glm::mat4 world{1.0f}; // the node's world transform (the loaded positions are world * file's)
  };
  std::vector<Primitive> prims;  // indexed by Mesh::face_group
};

// Result of checking a mesh for use by a document: faces that are unusable (an index out of range,
// a NaN/inf coordinate) make the mesh invalid; degenerate faces (zero area) are kept but never
// painted. Returns an empty string when the mesh is usable, else the reason.
std::string validate_mesh(const Mesh& mesh);

// Which axis a model stands up along, guessed from how it rests: 'z' when the faces that face
// down (normal within 45° of -Z) in the lowest 2 % of its Z extent have at least twice the area of
// those facing down at the bottom of its Y extent (and some area at all), else 'y'. A glTF is
// Y-up by its specification: its files are never guessed Z-up.
char guess_up_axis(const Mesh& mesh);

// Faces over the same three vertices (in any order) as an earlier face, in groups: for each group,
// its faces in ascending order (the first is the original). `corners` gives a face's (welded)
// vertices; degenerate faces are never grouped. Sorting, not hashing: 16 bytes a face.
template <class Corners>
std::vector<std::vector<uint32_t>> coincident_faces(size_t face_count, Corners corners) {
  std::vector<std::pair<std::array<uint32_t, 3>, uint32_t>> keyed;
  keyed.reserve(face_count);
  for (size_t f = 0; f < face_count; ++f) {
    std::array<uint32_t, 3> t = corners(uint32_t(f));
    if (t[0] == t[1] || t[1] == t[2] || t[0] == t[2]) continue;
    if (t[0] > t[1]) std::swap(t[0], t[1]);
    if (t[1] > t[2]) std::swap(t[1], t[2]);
    if (t[0] > t[1]) std::swap(t[0], t[1]);
    keyed.push_back({t, uint32_t(f)});
  }
  std::sort(keyed.begin(), keyed.end());
  std::vector<std::vector<uint32_t>> groups;
  for (size_t i = 0; i < keyed.size();) {
    size_t j = i + 1;
    while (j < keyed.size() && keyed[j].first == keyed[i].first) ++j;
    if (j - i > 1) {
      groups.emplace_back();
      for (size_t k = i; k < j; ++k) groups.back().push_back(keyed[k].second);
    }
    i = j;
  }
  return groups;
}

// Canonical undirected edge between two welded vertices, as a 64-bit key (min << 32 | max).
inline uint64_t edge_key(uint32_t a, uint32_t b) {
  if (a > b) std::swap(a, b);
  return (uint64_t(a) << 32) | b;
}

// Adjacency over welded vertices: coincident positions are one vertex for adjacency while the
// file's geometry (and vertex indices) stay as they were.
class Topology {
 public:
  struct Options {
    bool group_boundaries = true;  // edges between different face_group values are boundaries
    // Edges along the imported UV layout's seams (the faces on either side have different UVs at
    // the shared corners) are boundaries too: the islands the file's author unwrapped.
    bool uv_seam_boundaries = false;
  };
  Topology() = default;
  Topology(const Mesh& mesh, Options options);

  // Welded id of a file vertex.
  uint32_t weld(uint32_t vertex) const { return weld_[vertex]; }
  // Neighbour across edge k (corners k, k+1) of face f, or kNoFace when that edge is a boundary
  // (open border, non-manifold, group change, or marked by the user).
  uint32_t neighbour(uint32_t f, int k) const;
  // True when edge k of face f is a boundary edge for painting.
  bool is_boundary(uint32_t f, int k) const { return neighbour(f, k) == kNoFace; }
  // Raw manifold neighbour ignoring user marks and group boundaries (kNoFace on open/non-manifold).
  uint32_t raw_neighbour(uint32_t f, int k) const { return adj_[size_t(f) * 3 + size_t(k)]; }

  // User-marked boundary edges, keyed by edge_key over welded ids.
  bool set_user_boundary(uint64_t key, bool on);  // returns the previous state
  bool user_boundary(uint64_t key) const { return user_.count(key) != 0; }
  const std::unordered_set<uint64_t>& user_boundaries() const { return user_; }

  size_t welded_vertex_count() const { return welded_count_; }
  const glm::uvec3& welded_face(uint32_t f) const { return wfaces_[f]; }

  // Face refinement (Document::refine): `mesh` has just had face f split across its edge k
  // (corners k, k+1) at vertex m into the faces `first` = (v_k, m, v_k+2) and `first + 1` =
  // (m, v_k+1, v_k+2), and, when twin != kNoFace, the face across that edge split the same way
  // (across its edge twin_k, into twin_first and twin_first + 1). Updates welding, adjacency,
  // group edges and user marks (a marked edge's halves are marked) for the new faces; f and twin
  // lose all adjacency (they are retired).
  void bisect(const Mesh& mesh, uint32_t f, int k, uint32_t first, uint32_t twin, int twin_k, uint32_t twin_first);

 private:
  uint32_t weld_new(const Mesh& mesh, uint32_t vertex);
  std::unordered_multimap<uint64_t, uint32_t> by_pos_;  // position hash -> a vertex there (new vertices)
  std::vector<uint32_t> weld_;
  std::vector<glm::uvec3> wfaces_;    // faces over welded ids
  std::vector<uint32_t> adj_;         // 3 per face; kNoFace for open / non-manifold
  std::vector<uint8_t> group_edge_;   // 3 per face; 1 when the edge separates groups (if enabled)
  std::unordered_set<uint64_t> user_;
  size_t welded_count_ = 0;
};

}  // namespace chameleon
