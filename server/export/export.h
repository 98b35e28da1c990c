// Export (the paper's section 4.3): pack the patches that faces still use into one atlas,
// remap the UVs, and write a standard textured model (GLB, or OBJ + MTL + PNG).
//
//   ExportInput in = export_input(doc);
//   auto atlas = build_atlas(in, opts);                 // or its Error
//   std::string glb = encode_glb(in, std::get<Atlas>(atlas), opts);
//   auto err = export_to_file(in, "out.glb", opts);     // atomic; nullopt on success
//
// Atlas layout: every used patch is trimmed to the texels its faces' UV triangles can sample
// (bilinear taps included). A patch is a screen rectangle of which its faces often use a thin,
// bent band or scattered islands, so it is cut into several rectangles: its faces are clustered
// (connected components of their texel footprints grown by the gutter, then clusters merged
// while their boxes overlap at no cost), and each cluster is bisected while a cut saves at least
// 8 % of its texels, gutters included (at most 64 rectangles a patch, 4000 in all; past that a
// patch keeps one box). Each rectangle is surrounded by `gutter` texels that repeat its border
// texels (so bilinear filtering and the first mip levels never pull in a neighbour), and all are
// packed with MaxRects (pack.h); a face's UVs are remapped into its own rectangle. Faces on 1x1
// colour patches share one block: one texel per distinct colour, each in its own gutter. The
// atlas's outer gutter is cut away (clamp-to-edge repeats the edge anyway). Over max_size the
// patches are resampled at a lower scale, re-packed and re-dilated (never the finished atlas
// shrunk), so seams stay clean. UVs use glTF's convention: v = 0 at the top row.
// Exports carry plain per-corner uv: FaceEntry::q (perspective-correct interpolation in the live
// render) has no glTF / OBJ equivalent, so the texels inside each face with varying q are baked
// in its exported parametrisation (the atlas holds what the live document shows there).
#pragma once
#include <array>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <variant>
#include <vector>

#include <glm/glm.hpp>

#include "document.h"
#include "image.h"
#include "mesh.h"
#include "pack.h"
#include "render_api.h"

namespace chameleon {

// What an export reads: plain data, so tests and tools need no Document.
struct ExportInput {
  ExportInput(const Mesh* m = nullptr, const std::vector<FaceEntry>* e = nullptr,
              const std::unordered_map<PatchId, PatchPtr>* p = nullptr, std::shared_ptr<const Mesh> om = {},
              std::shared_ptr<const std::vector<FaceEntry>> oe = {})
      : mesh(m), entries(e), patches(p), owned_mesh(std::move(om)), owned_entries(std::move(oe)) {}
  const Mesh* mesh = nullptr;
  const std::vector<FaceEntry>* entries = nullptr;                   // one per face
  const std::unordered_map<PatchId, PatchPtr>* patches = nullptr;
  // Set when the input is a refined document's faces without the retired ones (export_input).
  std::shared_ptr<const Mesh> owned_mesh;
  std::shared_ptr<const std::vector<FaceEntry>> owned_entries;
  // A glTF document's faces (mesh->gltf set): where each came from, for the scene export.
  struct Origin {
    uint32_t face = 0;                  // the loaded face it is (part of)
    std::array<glm::vec3, 3> bary{};    // its corners' barycentric weights in that face
  };
  std::shared_ptr<const std::vector<Origin>> origins;         // per face
  std::shared_ptr<const std::vector<FaceEntry>> imported;     // per face: its entry as imported
  std::shared_ptr<const std::vector<glm::uvec3>> base_faces;  // the loaded mesh's faces
};
// A document's faces as exported: the refined mesh (refinements kept), without the faces that
// refinement retired (their halves are exported in their place); a glTF document's with their
// origins (export/scene.cpp).
ExportInput export_input(const Document& d);

constexpr int kMipGutter = 8;  // texels: neighbours stay apart through mip level 3 (16 texels)

struct ExportOptions {
  int max_size = 4096;        // atlas width and height limit, texels
  bool power_of_two = false;  // round atlas sides up to powers of two
  int gutter = 2;             // texels around every patch, filled with its own border
  bool draco = false;         // GLB only: KHR_draco_mesh_compression (16-bit positions and
                              // UVs, 12-bit normals)
  pack::Method method = pack::Method::MaxRects;
  int png_level = 6;          // zlib level of the atlas PNG
  bool split_patches = true;  // trim each patch into several rectangles (false: one box per patch)
  // Only the layout's size and figures (width, height, scale, counts, efficiency): no pixels, no
  // items, no UVs. What an export at these options would get, for a fraction of its work.
  bool layout_only = false;
  // Padded for a viewer's mip levels: gutters of at least kMipGutter texels and every empty
  // texel filled from its nearest rectangle, so the sampler can ask for mipmaps.
  bool mipmaps = false;
  // Paintable UVs (`?uv=paintable`, `--paintable-uvs`): a face of one colour gets a triangle of
  // its own in the atlas, its shape kept, at paintable_density texels per unit of length (0:
  // chosen so that those faces take about a quarter of max_size²; at least 3 texels a side),
  // instead of sharing one texel with every face of its colour: no zero-area UVs, so other tools
  // have texture space to paint or bake into.
  bool paintable_uvs = false;
  double paintable_density = 0;
  int jpeg_quality = 90;      // a glTF export whose painted base colour was a JPEG writes a JPEG atlas
  // A glTF document's GLB keeps the file's scene (encode_scene_glb); false: one flattened mesh.
  bool keep_scene = true;
};

// Where one rectangle of a patch (or the colour block) went.
struct AtlasItem {
  PatchId patch = 0;          // 0 for the colour block; a patch split in several rects repeats
  int x = 0, y = 0;           // top-left of the content (no gutter) in the atlas, as placed
  int w = 0, h = 0;           // content size in the atlas before rotation
  bool rotated = false;       // turned 90 degrees clockwise
  int src_x = 0, src_y = 0, src_w = 0, src_h = 0;  // the trimmed region of the patch
};

struct Atlas {
  Image image;               // empty with ExportOptions::layout_only
  // The material channels in the same layout (render_api.h MaterialChannel: premultiplied pairs over the
  // material's own); empty where no face has the channel.
  std::array<Image, kChannels> channels;
  int width = 0, height = 0;  // the atlas's size (the image's, when it has one)
  std::vector<std::array<glm::vec2, 3>> uvs;  // per face, into image, v = 0 at the top row
  double efficiency = 0;     // content texels / (width * height)
  double scale = 1;          // texel scale applied to the patches (< 1 when over max_size)
  size_t content_texels = 0;
  size_t patch_count = 0;    // textured patches packed (the colour block not counted)
  size_t rect_count = 0;     // rectangles they were trimmed into (>= patch_count)
  size_t colour_count = 0;   // distinct colours of 1x1 patches
  std::vector<AtlasItem> items;
};

// A painted surface channel (Atlas::channels[kSurface]) over a material's own roughness and
// metalness: glTF's metallic-roughness texture (g roughness, b metalness, r 255), to be used with
// both factors 1.
Image bake_surface(const Image& surface, float base_roughness, float base_metalness);
// A painted emission channel over the material's own emitted colour (sRGB bytes / 255 of the
// texture that kEmissionRange as the strength and a white factor reproduce).
Image bake_emission(const Image& emission, glm::vec3 base);

// The atlas, or Error{"export_failed", reason}.
Result<Atlas> build_atlas(const ExportInput& in, const ExportOptions& opts);

// GLB bytes: one mesh, one indexed primitive (corners with the same position, normal and UV
// welded into one vertex; 16-bit indices below 65536 vertices), one material whose
// baseColorTexture is the atlas as an embedded PNG; POSITION (min/max), NORMAL (area-weighted
// within welded vertices whose faces bend less than 30 degrees), TEXCOORD_0. With opts.draco the
// attributes are Draco-compressed (KHR_draco_mesh_compression, listed as required). Written by
// hand (12-byte header, JSON chunk padded with spaces, BIN chunk padded with zeros), not through
// tinygltf, whose symbols Debian's libdraco also exports. Empty on failure.
std::string encode_glb(const ExportInput& in, const Atlas& atlas, const ExportOptions& opts);

// A glTF document's GLB (export_input(d).mesh->gltf set): the file's own scene, nodes, meshes,
// materials, animations, skins, cameras, extras and images, with the primitives the paint
// changed written again from their faces and their base colour read from one atlas
// (export/scene.cpp says how). Error{"export_failed", ...} when the file cannot be read again.
Result<std::string> encode_scene_glb(const ExportInput& in, const ExportOptions& opts);

// OBJ + MTL + PNG (OBJ's vt has v = 0 at the bottom: written as 1 - v; one vt per distinct UV,
// one vn per distinct normal). basename names the
// mtllib and map_Kd files ("model" -> model.mtl, model.png).
struct ObjFiles {
  std::string obj, mtl, png;
  // Painted material channels as MTL's PBR maps (map_Pr roughness, map_Pm metalness, grey; map_Ke
  // emission): (file name, PNG bytes), each named in the MTL.
  std::vector<std::pair<std::string, std::string>> maps;
};
ObjFiles encode_obj(const ExportInput& in, const Atlas& atlas, const std::string& basename,
                    const ExportOptions& opts = {});

// The three OBJ files in one zip archive (deflated where that helps, CRC-32), for downloads.
std::string encode_obj_zip(const ObjFiles& files, const std::string& basename);
// A zip of entries (name, bytes): deflated (method 8) where smaller, else stored.
std::string zip_archive(const std::vector<std::pair<std::string, std::string>>& entries, bool deflate);
// A zip of stored entries (name, bytes).
std::string zip_store(const std::vector<std::pair<std::string, std::string>>& entries);
uint32_t crc32(const std::string& bytes);

// Builds the atlas and writes `path` by its extension: .glb, .obj (with .mtl and .png beside
// it) or .zip (OBJ + MTL + PNG). Atomic: every file goes to a temporary beside it, is fsynced, then
// renamed; on any failure nothing new is left. Returns nullopt on success, else the error.
std::optional<std::string> export_to_file(const ExportInput& in, const std::string& path,
                                          const ExportOptions& opts);
inline std::optional<std::string> export_to_file(const Document& d, const std::string& path,
                                                 const ExportOptions& opts) {
  return export_to_file(export_input(d), path, opts);
}

// Writes bytes to path atomically (temp + fsync + rename + fsync of the directory).
std::optional<std::string> write_file_atomic(const std::string& path, const std::string& bytes);

}  // namespace chameleon
