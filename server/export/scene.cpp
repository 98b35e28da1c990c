// The export of a document made from a glTF file: the file's own scene with its paint
// (export.h; docs/painting.md "A glTF comes back as it came in").
//
// The loader flattened the scene into world space, one face group per primitive of each node
// that shows it (GltfSource). Here the file's JSON is taken as it was and only what the paint
// changed is written again:
//   - a primitive none of whose faces changed (same patch, same UVs, not refined) is the file's,
//     byte for byte, Draco included;
//   - of a painted primitive (written from the instance painted most, when several nodes show
//     it), the faces the paint left stay the file's primitive: its vertex accessors as they
//     were, a new index accessor with those triangles only;
//   - the painted faces become a primitive of their own in the same mesh: every attribute of
//     the file (normals, tangents, every UV set, colours, joints and weights, morph targets)
//     read at each corner's place in the loaded triangle it came from, plus one more UV set into
//     the paint's atlas, and a copy of the material whose base colour texture is the atlas (its
//     factor white: the atlas holds it; a transparent material's image alpha baked in); every
//     other channel, factor, extension and extra stays.
// Then what nothing references any more (the painted primitives' old indices, a replaced image)
// is dropped, and every buffer view is laid out in the one BIN chunk.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <optional>
#include <set>
#include <unordered_map>

#include <nlohmann/json.hpp>

#include "export.h"
#include "glb.h"
#include "gltf_file.h"
#include "mesh_io_detail.h"
#include "draco_codec.h"
#include "png_codec.h"

namespace chameleon {

ExportInput export_input(const Document& d) {
  ExportInput in;
  const Mesh& src = d.mesh();
  if (d.refinements().empty() && !src.gltf) return {&src, &d.entries(), &d.patches(), nullptr, nullptr};
  auto m = std::make_shared<Mesh>();
  auto e = std::make_shared<std::vector<FaceEntry>>();
  m->positions = src.positions;
  m->group_names = src.group_names;
  m->gltf = src.gltf;
  // A glTF document's faces keep where they came from: the loaded face and each corner's
  // barycentric weights in it (a refined half's, replayed from the refinement records).
  std::vector<ExportInput::Origin> origin;
  if (src.gltf) {
    origin.resize(src.faces.size());
    for (uint32_t f = 0; f < d.base_face_count() && f < origin.size(); ++f)
      origin[f] = {f, {glm::vec3(1, 0, 0), glm::vec3(0, 1, 0), glm::vec3(0, 0, 1)}};
    for (const Refinement& r : d.refinements()) {
      if (r.face >= origin.size() || size_t(r.first_child) + 1 >= origin.size()) continue;
      const ExportInput::Origin p = origin[r.face];
      const int k = r.edge, k1 = (k + 1) % 3, k2 = (k + 2) % 3;
      const glm::vec3 mid = (p.bary[size_t(k)] + p.bary[size_t(k1)]) * 0.5f;
      origin[r.first_child] = {p.face, {p.bary[size_t(k)], mid, p.bary[size_t(k2)]}};
      origin[r.first_child + 1] = {p.face, {mid, p.bary[size_t(k1)], p.bary[size_t(k2)]}};
    }
  }
  auto origins = std::make_shared<std::vector<ExportInput::Origin>>();
  auto imported = std::make_shared<std::vector<FaceEntry>>();
  for (uint32_t f = 0; f < src.faces.size(); ++f) {
    if (d.retired(f)) continue;
    m->faces.push_back(src.faces[f]);
    if (!src.face_group.empty()) m->face_group.push_back(src.face_group[f]);
    e->push_back(d.entries()[f]);
    if (src.gltf) {
      origins->push_back(origin[f]);
      imported->push_back(d.import_entries()[f]);
    }
  }
  in = {m.get(), e.get(), &d.patches(), m, e};
  if (src.gltf) {
    in.origins = origins;
    in.imported = imported;
    auto base = std::make_shared<std::vector<glm::uvec3>>(d.base_faces());
    in.base_faces = base;
  }
  return in;
}

namespace {

using nlohmann::json;
constexpr int kByte = 5120, kUByte = 5121, kShort = 5122, kUShort = 5123, kUInt = 5125, kFloat = 5126;
constexpr int kArrayBuffer = 34962, kElementArrayBuffer = 34963;

// A string member of an object, or `def` when it is absent or not a string (json::value throws
// on a wrong type, and a file may have one the loader never read).
std::string text(const nlohmann::json& o, const char* key, const std::string& def) {
  if (!o.is_object()) return def;
  auto it = o.find(key);
  return it != o.end() && it->is_string() ? it->get<std::string>() : def;
}

// A JSON index (written by us as a signed integer, read from the file as an unsigned one).
bool is_index(const nlohmann::json& v) { return v.is_number_integer() && v.get<int64_t>() >= 0; }

bool changed(const FaceEntry& a, const FaceEntry& b) {
  if (a.patch != b.patch) return true;
  for (size_t k = 0; k < 3; ++k)
    if (a.uv[k] != b.uv[k] || a.q[k] != b.q[k]) return true;
  return false;
}

bool identity(const ExportInput::Origin& o) {
  return o.bary[0] == glm::vec3(1, 0, 0) && o.bary[1] == glm::vec3(0, 1, 0) && o.bary[2] == glm::vec3(0, 0, 1);
}

const char* type_name(int ncomp) {
  switch (ncomp) {
    case 1: return "SCALAR";
    case 2: return "VEC2";
    case 3: return "VEC3";
    case 4: return "VEC4";
  }
  return "";
}

// Every textureInfo of a material (an object with an "index" under a key ending in "Texture",
// extensions included).
template <class F>
void for_each_texture_info(json& j, F&& f) {
  if (!j.is_object()) return;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& key = it.key();
    if (it->is_object()) {
      if (key.size() > 7 && key.compare(key.size() - 7, 7, "Texture") == 0 && it->contains("index"))
        f(*it);
      else
        for_each_texture_info(*it, f);
    }
  }
}

// The bytes of the BIN chunk under construction: views of the file (by reference) and new ones.
struct Views {
  std::vector<std::string_view> bytes;  // per buffer view of the output, in order
  std::vector<std::string> owned;       // new data (kept alive; reserve() keeps views valid)
};

// One attribute as the rewritten primitive has it, per output vertex.
struct OutAttribute {
  std::string name;
  const GltfAttribute* src = nullptr;
  bool interpolate = true;  // floats and normalized integers; others (joints) from the nearest corner
  bool unit = false;        // NORMAL: renormalised; TANGENT: xyz renormalised
  std::vector<double> values;
};

// Whether an attribute's values are interpolated at a corner's place in its triangle (and written
// as float), or taken from the nearest corner as the file had them: joints and weights go
// together, and integers of the file's own (`_ID`) are names, not quantities. The standard
// semantics are quantities whatever their storage (KHR_mesh_quantization's integer positions).
bool interpolated(const std::string& name, const GltfAttribute& a) {
  if (name.rfind("JOINTS_", 0) == 0 || name.rfind("WEIGHTS_", 0) == 0) return false;
  if (name == "POSITION" || name == "NORMAL" || name == "TANGENT" || name.rfind("TEXCOORD_", 0) == 0 ||
      name.rfind("COLOR_", 0) == 0)
    return true;
  return a.component_type == kFloat || a.normalized;
}

struct Rewrite {
  int mesh = 0, prim = 0, group = 0;
  std::vector<uint32_t> faces;  // the chosen instance's painted faces (export faces)
  std::vector<uint32_t> kept;   // its triangles the paint left as they were (the primitive's own order)
  std::vector<uint32_t> halves; // halves of faces refinement split, that the paint left as they were
  int atlas_set = 0;            // TEXCOORD_n the atlas is read through
  int out = -1;                 // the painted primitive's index in its mesh
};

class SceneWriter {
 public:
  SceneWriter(const ExportInput& in, const ExportOptions& opts, const GltfFile& file)
      : in_(in), opts_(opts), file_(file), src_(*in.mesh->gltf), doc_(file.json()) {}

  Result<std::string> run() {
    if (!doc_.is_object()) return fail("the file's JSON is not an object");
    choose();
    if (!rewrites_.empty()) {
      if (auto e = paint(); !e.empty()) return fail(e);
    }
    compact();
    return glb();
  }

 private:
  static Error fail(const std::string& why) { return Error{"export_failed", why}; }

  // Which primitives the paint changed, and from which instance each is written.
  void choose() {
    const Mesh& m = *in_.mesh;
    std::vector<size_t> touched(src_.prims.size(), 0);
    for (size_t f = 0; f < m.faces.size(); ++f) {
      const uint32_t g = m.face_group[f];
      if (g >= touched.size()) continue;
      if (changed((*in_.entries)[f], (*in_.imported)[f]) || !identity((*in_.origins)[f])) ++touched[g];
    }
    std::map<std::pair<int, int>, int> best;  // (mesh, prim) -> group
    for (size_t g = 0; g < touched.size(); ++g) {
      if (!touched[g]) continue;
      const auto key = std::make_pair(src_.prims[g].mesh, src_.prims[g].prim);
      auto it = best.find(key);
      if (it == best.end() || touched[size_t(it->second)] < touched[g]) best[key] = int(g);
    }
    std::unordered_map<int, size_t> slot;
    for (const auto& [key, g] : best) {
      slot[g] = rewrites_.size();
      Rewrite r;
      r.mesh = key.first, r.prim = key.second, r.group = g;
      rewrites_.push_back(std::move(r));
    }
    // A face the paint changed (or refinement split) goes to the painted primitive; the others
    // stay triangles of the file's, over its own vertices.
    for (uint32_t f = 0; f < m.faces.size(); ++f) {
      auto it = slot.find(int(m.face_group[f]));
      if (it == slot.end()) continue;
      Rewrite& r = rewrites_[it->second];
      const ExportInput::Origin& o = (*in_.origins)[f];
      if (changed((*in_.entries)[f], (*in_.imported)[f]))
        r.faces.push_back(f);
      else if (!identity(o))
        r.halves.push_back(f);
      else
        r.kept.push_back(o.face - src_.prims[size_t(r.group)].first_face);
    }
  }

  std::string paint() {
    // The atlas of the painted primitives' faces.
    const Mesh& m = *in_.mesh;
    auto sub_mesh = std::make_shared<Mesh>();
    auto sub_entries = std::make_shared<std::vector<FaceEntry>>();
    sub_mesh->positions = m.positions;
    for (const Rewrite& r : rewrites_)
      for (uint32_t f : r.faces) {
        sub_mesh->faces.push_back(m.faces[f]);
        sub_mesh->face_group.push_back(m.face_group[f]);
        sub_entries->push_back((*in_.entries)[f]);
      }
    // Nothing painted (refinement halves only, after an undo): no atlas.
    const bool painted = !sub_mesh->faces.empty();
    if (painted) {
      ExportInput sub{sub_mesh.get(), sub_entries.get(), in_.patches, sub_mesh, sub_entries};
      Result<Atlas> built = build_atlas(sub, opts_);
      if (!built) return built.error().reason;
      atlas_ = std::move(*built);
    }

    size_t first = 0;
    for (Rewrite& r : rewrites_) {
      if (auto e = write_primitive(r, first); !e.empty()) return e;
      first += r.faces.size();
    }
    if (!painted) return finish_extensions();
    bake_alpha();

    // The atlas image, in the format of the base colour it replaces (JPEG stays JPEG).
    const bool jpeg = replaced_is_jpeg() && alpha_faces_.empty();
    std::string image = jpeg ? encode_jpeg(atlas_.image, opts_.jpeg_quality) : encode_png(atlas_.image, opts_.png_level);
    if (image.empty()) return "the atlas image could not be encoded";
    const int image_view = add_view(std::move(image), 0);
    json& images = array("images");
    images.push_back({{"bufferView", image_view}, {"mimeType", jpeg ? "image/jpeg" : "image/png"}, {"name", "paint"}});
    json& samplers = array("samplers");
    // Mipmapped (LINEAR_MIPMAP_LINEAR), as the atlas is padded for it (ExportOptions::mipmaps):
    // a zoomed-out viewer averages texels instead of aliasing.
    // The magnification filter of the sampler the replaced base colour had (NEAREST for pixel
    // art); minification is always trilinear (measured: Duck's NEAREST_MIPMAP_LINEAR copied
    // gave 33.6 dB lit against the original, trilinear 35.8 dB).
    json sampler = {{"magFilter", 9729}, {"minFilter", 9987}, {"wrapS", 33071}, {"wrapT", 33071}};
    if (const json* was = replaced_sampler())
      if (was->contains("magFilter") && (*was)["magFilter"].is_number_integer()) sampler["magFilter"] = (*was)["magFilter"];
    samplers.push_back(std::move(sampler));
    json& textures = array("textures");
    textures.push_back({{"source", int(images.size() - 1)}, {"sampler", int(samplers.size() - 1)}});
    atlas_texture_ = int(textures.size() - 1);


    bake_channels(int(samplers.size() - 1));
    assign_materials();
    return finish_extensions();
  }

  struct AlphaFace {
    glm::vec2 atlas[3];  // the face's corners in the atlas
    glm::vec2 src[3];    // and in its material's base colour image (or channel's image)
    int image = -1;
    std::array<int, 2> wrap{};
    int material = -1;
  };

  // The painted material channels as the file's own kind of map, in the atlas's layout through
  // the atlas's UV set: each painted face's texels hold its material's own value (factor x its
  // image there, read through the file's UVs) with the paint over it (bake_surface's and
  // bake_emission's mix), the gutters the nearest texel's. Only materials with paint in a
  // channel read its map (paint_material); the others keep theirs, byte for byte.
  void bake_channels(int sampler) {
    for (int k = 0; k < kChannels; ++k) {
      const Image& P = atlas_.channels[size_t(k)];
      if (P.empty() || channel_faces_[size_t(k)].empty()) continue;
      const int W = P.width, H = P.height;
      Image out(W, H, Rgba8{0, 0, 0, 0});
      std::vector<uint8_t> covered(size_t(W) * size_t(H), 0);
      std::map<int, std::optional<Image>> decoded;
      for (const AlphaFace& af : channel_faces_[size_t(k)]) {
        const Image* im = nullptr;
        if (af.image >= 0) {
          auto it = decoded.find(af.image);
          if (it == decoded.end()) it = decoded.emplace(af.image, decode_file_image(af.image)).first;
          if (it->second) im = &*it->second;
        }
        const json* mat = material_json(af.material);
        const json pbr = mat && mat->contains("pbrMetallicRoughness") ? (*mat)["pbrMetallicRoughness"] : json::object();
        const double rf = number(pbr, "roughnessFactor", 1.0), mf = number(pbr, "metallicFactor", 1.0);
        glm::dvec3 ef(0.0);
        if (mat && mat->contains("emissiveFactor") && (*mat)["emissiveFactor"].is_array() && (*mat)["emissiveFactor"].size() == 3)
          for (int c = 0; c < 3; ++c) ef[c] = (*mat)["emissiveFactor"][size_t(c)].is_number() ? (*mat)["emissiveFactor"][size_t(c)].get<double>() : 0.0;
        if (mat && mat->contains("extensions") && (*mat)["extensions"].contains("KHR_materials_emissive_strength"))
          ef *= number((*mat)["extensions"]["KHR_materials_emissive_strength"], "emissiveStrength", 1.0);
        raster(af, W, H, [&](int x, int y, glm::dvec2 uv) {
          const glm::dvec4 t = im ? sample_rgba(*im, uv, af.wrap) : glm::dvec4(255.0);
          const Rgba8 p = P.at(x, y);
          auto q = [](double v) { return uint8_t(std::clamp(std::lround(v), 0L, 255L)); };
          if (k == kSurface) {
            const double own_r = rf * t.g, own_m = mf * t.b;
            out.at(x, y) = Rgba8{255, q(own_r * (1.0 - p.g / 255.0) + p.r), q(own_m * (1.0 - p.a / 255.0) + p.b), 255};
          } else {
            Rgba8 o{0, 0, 0, 255};
            uint8_t* lanes[3] = {&o.r, &o.g, &o.b};
            for (int c = 0; c < 3; ++c) {
              const double lin = ef[c] * srgb_linear(t[c] / 255.0) / double(kEmissionRange);
              *lanes[c] = q(linear_srgb(std::min(1.0, lin)) * 255.0 * (1.0 - p.a / 255.0) + (c == 0 ? p.r : c == 1 ? p.g : p.b));
            }
            out.at(x, y) = o;
          }
          covered[size_t(y) * size_t(W) + size_t(x)] = 1;
        });
      }
      grow_gutters(out, covered, false);
      std::string png = encode_png(out, opts_.png_level);
      if (png.empty()) continue;
      const int view = add_view(std::move(png), 0);
      json& images = array("images");
      images.push_back({{"bufferView", view}, {"mimeType", "image/png"}, {"name", k == kSurface ? "paint metallic-roughness" : "paint emission"}});
      json& textures = array("textures");
      textures.push_back({{"source", int(images.size() - 1)}, {"sampler", sampler}});
      channel_texture_[size_t(k)] = int(textures.size() - 1);
    }
  }

  const json* material_json(int material) const {
    const json& mats = list("materials");
    return material >= 0 && size_t(material) < mats.size() && mats[size_t(material)].is_object() ? &mats[size_t(material)] : nullptr;
  }
  static double number(const json& o, const char* key, double def) {
    return o.is_object() && o.contains(key) && o[key].is_number() ? o[key].get<double>() : def;
  }
  static double srgb_linear(double c) { return c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4); }
  static double linear_srgb(double c) { return c <= 0.0031308 ? c * 12.92 : 1.055 * std::pow(c, 1.0 / 2.4) - 0.055; }

  // Every texel centre inside a face's atlas triangle, with the face's point there in its image.
  template <class F>
  static void raster(const AlphaFace& af, int W, int H, F&& f) {
    glm::dvec2 p[3];
    for (int k = 0; k < 3; ++k) p[k] = glm::dvec2(af.atlas[k]) * glm::dvec2(W, H);
    const double area = (p[1].x - p[0].x) * (p[2].y - p[0].y) - (p[2].x - p[0].x) * (p[1].y - p[0].y);
    if (!(std::abs(area) > 1e-12)) return;
    const int x0 = std::max(0, int(std::floor(std::min({p[0].x, p[1].x, p[2].x})))),
              x1 = std::min(W - 1, int(std::ceil(std::max({p[0].x, p[1].x, p[2].x})))),
              y0 = std::max(0, int(std::floor(std::min({p[0].y, p[1].y, p[2].y})))),
              y1 = std::min(H - 1, int(std::ceil(std::max({p[0].y, p[1].y, p[2].y}))));
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        const glm::dvec2 c(x + 0.5, y + 0.5);
        double l[3];
        for (int k = 0; k < 3; ++k) {
          const glm::dvec2 a = p[(k + 1) % 3], b = p[(k + 2) % 3];
          l[k] = ((b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y)) / area;
        }
        if (l[0] < -1e-9 || l[1] < -1e-9 || l[2] < -1e-9) continue;
        f(x, y, l[0] * glm::dvec2(af.src[0]) + l[1] * glm::dvec2(af.src[1]) + l[2] * glm::dvec2(af.src[2]));
      }
  }

  // The texels `covered` leaves out take the nearest covered texel's value (whole, or only its
  // alpha), out to the mip gutter's width.
  static void grow_gutters(Image& A, std::vector<uint8_t>& covered, bool alpha_only) {
    const int W = A.width, H = A.height;
    std::vector<uint32_t> ring;
    for (size_t i = 0; i < covered.size(); ++i)
      if (covered[i]) ring.push_back(uint32_t(i));
    for (int step = 0; step < kMipGutter + 1 && !ring.empty(); ++step) {
      std::vector<uint32_t> next;
      for (uint32_t i : ring) {
        const int x = int(i % uint32_t(W)), y = int(i / uint32_t(W));
        const int nx[4] = {x - 1, x + 1, x, x}, ny[4] = {y, y, y - 1, y + 1};
        for (int k = 0; k < 4; ++k) {
          if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H) continue;
          const size_t j = size_t(ny[k]) * size_t(W) + size_t(nx[k]);
          if (covered[j]) continue;
          covered[j] = 1;
          if (alpha_only) A.pixels[j].a = A.pixels[i].a;
          else A.pixels[j] = A.pixels[i];
          next.push_back(uint32_t(j));
        }
      }
      ring = std::move(next);
    }
  }

  // Draco stays declared only while a primitive still uses it.
  std::string finish_extensions() {
    bool draco = false;
    for (const json& mesh : array("meshes"))
      for (const json& p : mesh.value("primitives", json::array()))
        if (p.contains("extensions") && p["extensions"].contains("KHR_draco_mesh_compression")) draco = true;
    if (!draco) drop_extension("KHR_draco_mesh_compression");
    return {};
  }

  // doc_[key] when it is an array, else an empty one (never a copy: pointers into it are kept).
  const json& list(const char* key) const {
    static const json empty = json::array();
    auto it = doc_.find(key);
    return it != doc_.end() && it->is_array() ? *it : empty;
  }

  // The base colour texture a painted primitive's material had (its textures[] entry), if any.
  const json* replaced_texture() const {
    const json& mats = list("materials");
    const json& texs = list("textures");
    for (const Rewrite& r : rewrites_) {
      const int mat = src_.prims[size_t(r.group)].material;
      if (mat < 0 || size_t(mat) >= mats.size()) continue;
      const json* t = &mats[size_t(mat)];
      for (const char* k : {"pbrMetallicRoughness", "baseColorTexture"}) t = t->is_object() && t->contains(k) ? &(*t)[k] : nullptr;
      if (!t || !t->is_object() || !t->contains("index") || !is_index((*t)["index"])) continue;
      const size_t ti = (*t)["index"].get<size_t>();
      if (ti < texs.size() && texs[ti].is_object()) return &texs[ti];
    }
    return nullptr;
  }
  const json* replaced_sampler() const {
    const json* t = replaced_texture();
    const json& samplers = list("samplers");
    if (!t || !t->contains("sampler") || !is_index((*t)["sampler"]) || (*t)["sampler"].get<size_t>() >= samplers.size()) return nullptr;
    return &samplers[(*t)["sampler"].get<size_t>()];
  }

  bool replaced_is_jpeg() const {
    const json* t = replaced_texture();
    const json& imgs = list("images");
    if (!t || !t->contains("source") || !is_index((*t)["source"]) || (*t)["source"].get<size_t>() >= imgs.size()) return false;
    return text(imgs[(*t)["source"].get<size_t>()], "mimeType", "") == "image/jpeg";
  }

  json& array(const char* key) {
    if (!doc_.contains(key) || !doc_[key].is_array()) doc_[key] = json::array();
    return doc_[key];
  }

  void drop_extension(const std::string& name) {
    for (const char* key : {"extensionsUsed", "extensionsRequired"}) {
      if (!doc_.contains(key) || !doc_[key].is_array()) continue;
      json keep = json::array();
      for (const json& e : doc_[key])
        if (!(e.is_string() && e.get<std::string>() == name)) keep.push_back(e);
      if (keep.empty())
        doc_.erase(key);
      else
        doc_[key] = std::move(keep);
    }
  }

  // A new buffer view over bytes of our own; returns its index in the output's numbering
  // (appended after the file's views).
  int add_view(std::string bytes, int target, int stride = 0) {
    json& views = array("bufferViews");
    json v = {{"buffer", 0}, {"byteLength", bytes.size()}};
    if (target) v["target"] = target;
    if (stride) v["byteStride"] = stride;
    new_views_.emplace_back(int(views.size()), std::move(bytes));
    views.push_back(std::move(v));
    return int(views.size() - 1);
  }

  template <class T>
  int add_accessor(const std::vector<T>& data, int component, int ncomp, size_t count, int target, bool normalized = false) {
    std::string bytes(reinterpret_cast<const char*>(data.data()), data.size() * sizeof(T));
    const int bv = add_view(std::move(bytes), target);
    json a = {{"bufferView", bv}, {"componentType", component}, {"count", count}, {"type", type_name(ncomp)}};
    if (normalized) a["normalized"] = true;
    json& accessors = array("accessors");
    accessors.push_back(std::move(a));
    return int(accessors.size() - 1);
  }

  // Where a material's base colour alpha comes from, when its alphaMode is MASK or BLEND and it
  // reads an image: that image, its sampler's wrap, its UV set and KHR_texture_transform.
  struct AlphaSource {
    int image = -1;
    int set = 0;
    std::array<int, 2> wrap{10497, 10497};
    glm::dmat3 transform{1.0};
  };
  // A painted primitive's material and its images for alpha, metallic-roughness and emission,
  // with the UV set each is read through (null: none).
  struct Sources {
    int material = -1;
    std::array<AlphaSource, 3> tex{};
    std::array<const GltfAttribute*, 3> uv{};
  };
  std::string write_primitive(Rewrite& r, size_t first) {
    const GltfSource::Primitive& sp = src_.prims[size_t(r.group)];
    // Draco in, Draco out (or Draco for every painted primitive with ExportOptions::draco).
    const json& file_prim = doc_["meshes"][size_t(r.mesh)]["primitives"][size_t(r.prim)];
    const bool draco = opts_.draco || (file_prim.contains("extensions") && file_prim["extensions"].contains("KHR_draco_mesh_compression"));
    Result<GltfPrimitiveData> read = file_.primitive(r.mesh, r.prim);
    if (!read) return read.error().reason;
    const GltfPrimitiveData& data = *read;
    for (const auto& [name, a] : data.attributes)
      if (a.count() != sp.vertex_count)
        return "mesh " + std::to_string(r.mesh) + " primitive " + std::to_string(r.prim) + ": " + name + " has " +
               std::to_string(a.count()) + " values for " + std::to_string(sp.vertex_count) + " vertices";
    // The UV set the atlas is read through: the first the primitive does not have.
    int sets = 0;
    while (data.attributes.count("TEXCOORD_" + std::to_string(sets))) ++sets;
    r.atlas_set = sets;

    std::vector<OutAttribute> attrs;
    for (const auto& [name, a] : data.attributes) {
      OutAttribute o;
      o.name = name, o.src = &a;
      o.interpolate = interpolated(name, a);
      o.unit = name == "NORMAL" || name == "TANGENT";
      attrs.push_back(std::move(o));
    }
    std::vector<std::vector<OutAttribute>> targets(data.targets.size());
    for (size_t t = 0; t < data.targets.size(); ++t)
      for (const auto& [name, a] : data.targets[t]) {
        if (a.count() != sp.vertex_count) return "morph target " + std::to_string(t) + " " + name + " has the wrong count";
        OutAttribute o;
        o.name = name, o.src = &a;
        targets[t].push_back(std::move(o));
      }

    // A material with transparency keeps its image's alpha where it is painted (bake_alpha).
    // And painted material channels mix over the material's own maps (bake_channels).
    Sources srcs;
    srcs.material = sp.material;
    srcs.tex[0] = alpha_source(sp.material);
    srcs.tex[1] = texture_source(sp.material, Purpose::surface);
    srcs.tex[2] = texture_source(sp.material, Purpose::emission);
    for (int t = 0; t < 3; ++t)
      if (srcs.tex[t].image >= 0) {
        auto it = data.attributes.find("TEXCOORD_" + std::to_string(srcs.tex[t].set));
        if (it != data.attributes.end() && it->second.ncomp >= 2) srcs.uv[t] = &it->second;
      }

    // The painted faces are a primitive of their own, after the mesh's others, and so are the
    // halves of faces refinement split that the paint left as they were (they read the file's
    // own material and images through the file's UVs). The faces the paint left whole keep the
    // file's primitive: its vertices as they were, only its triangles fewer. When none are left,
    // the first new primitive takes the file's primitive's place.
    json& prims = doc_["meshes"][size_t(r.mesh)]["primitives"];
    const json original = prims[size_t(r.prim)];
    if (!r.kept.empty())
      if (auto e = keep_triangles(r, data, draco); !e.empty()) return e;
    bool slot_free = r.kept.empty();
    auto place = [&]() -> size_t {
      if (slot_free) {
        slot_free = false;
        prims[size_t(r.prim)] = original;
        return size_t(r.prim);
      }
      prims.push_back(original);
      return prims.size() - 1;
    };
    r.out = -1;
    if (!r.faces.empty()) {
      Built painted = build(sp, attrs, targets, r.faces, first, srcs);
      if (!painted.error.empty()) return painted.error;
      const size_t at = place();
      r.out = int(at);
      if (auto e = emit(prims[at], painted, draco, r.atlas_set); !e.empty()) return e;
    }
    if (!r.halves.empty()) {
      Built halves = build(sp, attrs, targets, r.halves, std::string::npos, Sources{});
      if (!halves.error.empty()) return halves.error;
      const size_t at = place();
      if (auto e = emit(prims[at], halves, draco, -1); !e.empty()) return e;
    }
    if (slot_free) prims[size_t(r.prim)] = original;  // not expected: a rewrite changes some face
    return {};
  }

  // A new primitive's vertices: every corner of `faces` with every attribute of the file read at
  // its place in the loaded triangle it came from, welded where every value is the same bit for
  // bit; with the atlas's UVs when `first` (the faces' place among the atlas's) is not npos.
  struct Built {
    std::vector<OutAttribute> attrs;
    std::vector<std::vector<OutAttribute>> targets;
    std::vector<float> atlas_uv;
    std::vector<uint32_t> index;
    uint32_t vertices = 0;
    std::string error;
  };
  Built build(const GltfSource::Primitive& sp, const std::vector<OutAttribute>& attrs,
              const std::vector<std::vector<OutAttribute>>& targets, const std::vector<uint32_t>& faces, size_t first,
              const Sources& srcs) {
    Built out;
    out.attrs = attrs;
    out.targets = targets;
    const bool with_atlas = first != std::string::npos;
    std::unordered_map<std::string, uint32_t> weld;
    std::string key;
    std::vector<double> corner;
    const glm::uvec3 none(0);
    for (size_t i = 0; i < faces.size(); ++i) {
      const uint32_t f = faces[i];
      const ExportInput::Origin& o = (*in_.origins)[f];
      const glm::uvec3 base = o.face < in_.base_faces->size() ? (*in_.base_faces)[o.face] : none;
      uint32_t lv[3];
      for (int j = 0; j < 3; ++j) {
        if (base[j] < sp.first_vertex || base[j] - sp.first_vertex >= sp.vertex_count) {
          out.error = "a painted face is outside its primitive";
          return out;
        }
        lv[j] = base[j] - sp.first_vertex;
      }
      uint32_t tri[3];
      for (int k = 0; k < 3; ++k) {
        const glm::vec3 b = o.bary[size_t(k)];
        const int near = b[0] >= b[1] && b[0] >= b[2] ? 0 : b[1] >= b[2] ? 1 : 2;
        corner.clear();
        auto sample = [&](const OutAttribute& a, bool interpolate) {
          const int n = a.src->ncomp;
          const size_t at = corner.size();
          for (int c = 0; c < n; ++c) {
            double v = 0;
            if (interpolate) {
              for (int j = 0; j < 3; ++j)
                if (b[j] != 0.0f) v += double(b[j]) * a.src->values[size_t(lv[j]) * size_t(n) + size_t(c)];
            } else {
              v = a.src->values[size_t(lv[near]) * size_t(n) + size_t(c)];
            }
            corner.push_back(v);
          }
          if (a.unit && interpolate) {
            double len = 0;
            for (int c = 0; c < 3 && c < n; ++c) len += corner[at + size_t(c)] * corner[at + size_t(c)];
            len = std::sqrt(len);
            if (len > 1e-12)
              for (int c = 0; c < 3 && c < n; ++c) corner[at + size_t(c)] /= len;
            if (n == 4) corner[at + 3] = a.src->values[size_t(lv[near]) * 4 + 3];  // the tangent's handedness
          }
        };
        for (const OutAttribute& a : out.attrs) sample(a, a.interpolate);
        for (const auto& t : out.targets)
          for (const OutAttribute& a : t) sample(a, true);
        glm::vec2 uv(0.0f);
        if (with_atlas) {
          uv = atlas_.uvs[first + i][size_t(k)];
          corner.push_back(double(uv.x));
          corner.push_back(double(uv.y));
        }
        key.assign(reinterpret_cast<const char*>(corner.data()), corner.size() * sizeof(double));
        auto [it, fresh] = weld.emplace(key, out.vertices);
        if (fresh) {
          ++out.vertices;
          size_t at = 0;
          for (OutAttribute& a : out.attrs)
            for (int c = 0; c < a.src->ncomp; ++c) a.values.push_back(corner[at++]);
          for (auto& t : out.targets)
            for (OutAttribute& a : t)
              for (int c = 0; c < a.src->ncomp; ++c) a.values.push_back(corner[at++]);
          if (with_atlas) out.atlas_uv.insert(out.atlas_uv.end(), {uv.x, uv.y});
        }
        tri[k] = it->second;
      }
      if (with_atlas) {
        const auto pit = in_.patches->find((*in_.entries)[f].patch);
        if (pit != in_.patches->end())
          for (int k = 0; k < kChannels; ++k)
            if (pit->second->channel[size_t(k)]) channel_materials_[size_t(k)].insert(srcs.material);
      }
      // The face in the atlas and in each of its material's images that it keeps (bake_alpha,
      // bake_channels): a channel's faces are kept whenever the atlas has it (own values from
      // the factors alone where the material has no image for it).
      for (int t = 0; t < 3 && with_atlas; ++t) {
        if (t == 0 ? !srcs.uv[0] : atlas_.channels[size_t(t - 1)].empty()) continue;
        AlphaFace af;
        af.image = srcs.uv[t] ? srcs.tex[t].image : -1, af.wrap = srcs.tex[t].wrap, af.material = srcs.material;
        for (int k = 0; k < 3; ++k) {
          const glm::vec3 b = o.bary[size_t(k)];
          glm::dvec2 uv(0.0);
          if (const GltfAttribute* a = srcs.uv[t])
            for (int j = 0; j < 3; ++j)
              uv += double(b[j]) * glm::dvec2(a->values[size_t(lv[j]) * size_t(a->ncomp)], a->values[size_t(lv[j]) * size_t(a->ncomp) + 1]);
          af.src[k] = glm::vec2(glm::dvec2(srcs.tex[t].transform * glm::dvec3(uv, 1.0)));
          af.atlas[k] = atlas_.uvs[first + i][size_t(k)];
        }
        (t == 0 ? alpha_faces_ : channel_faces_[size_t(t - 1)]).push_back(af);
      }
      // The loader swapped corners 1 and 2 of a mirrored instance's faces: back to the file's winding.
      if (sp.flipped) std::swap(tri[1], tri[2]);
      out.index.insert(out.index.end(), {tri[0], tri[1], tri[2]});
    }
    return out;
  }

  // Writes a built primitive into `prim` (a copy of the file's): its attributes, morph targets
  // and triangles, plain or as Draco; with the atlas's UVs as TEXCOORD_atlas_set when >= 0.
  std::string emit(json& prim, const Built& b, bool draco, int atlas_set) {
    if (prim.contains("extensions")) {
      prim["extensions"].erase("KHR_draco_mesh_compression");
      if (prim["extensions"].empty()) prim.erase("extensions");
    }
    const std::vector<double> uv(b.atlas_uv.begin(), b.atlas_uv.end());
    if (draco && b.targets.empty()) {
      std::vector<DracoAttribute> list;
      for (const OutAttribute& a : b.attrs)
        list.push_back({a.name, a.src->ncomp, !a.interpolate && a.src->component_type != kFloat && !a.src->normalized, &a.values});
      if (atlas_set >= 0) list.push_back({"TEXCOORD_" + std::to_string(atlas_set), 2, false, &uv});
      return write_draco(prim, list, b.vertices, b.index);
    }
    json attributes = json::object();
    for (const OutAttribute& a : b.attrs) attributes[a.name] = write_attribute(a, b.vertices);
    if (atlas_set >= 0) attributes["TEXCOORD_" + std::to_string(atlas_set)] = add_accessor(b.atlas_uv, kFloat, 2, b.vertices, kArrayBuffer);
    prim["attributes"] = std::move(attributes);
    if (!b.targets.empty()) {
      json ts = json::array();
      for (const auto& t : b.targets) {
        json o = json::object();
        for (const OutAttribute& a : t) o[a.name] = write_attribute(a, b.vertices);
        ts.push_back(std::move(o));
      }
      prim["targets"] = std::move(ts);
    }
    if (b.vertices < 65536) {
      std::vector<uint16_t> idx16(b.index.begin(), b.index.end());
      prim["indices"] = add_accessor(idx16, kUShort, 1, idx16.size(), kElementArrayBuffer);
    } else {
      prim["indices"] = add_accessor(b.index, kUInt, 1, b.index.size(), kElementArrayBuffer);
    }
    prim["mode"] = 4;
    return {};
  }

  // The primitive's attributes and triangles as one KHR_draco_mesh_compression bitstream; its
  // accessors keep type, count (what a decoder gets) and POSITION's bounds, without views.
  std::string write_draco(json& prim, const std::vector<DracoAttribute>& list, size_t points, const std::vector<uint32_t>& index) {
    std::vector<int> ids;
    size_t decoded_points = 0, decoded_faces = 0;
    std::string why;
    std::string bytes = encode_draco_primitive(list, points, index, ids, decoded_points, decoded_faces, &why);
    if (bytes.empty()) return why;
    json attributes = json::object(), ext_attributes = json::object();
    json& accessors = array("accessors");
    for (size_t i = 0; i < list.size(); ++i) {
      json a = {{"componentType", list[i].integer ? kUShort : kFloat}, {"count", decoded_points}, {"type", type_name(list[i].ncomp)}};
      if (list[i].name == "POSITION") {
        std::vector<double> lo(3, 1e300), hi(3, -1e300);
        for (size_t v = 0; v < list[i].values->size(); ++v) {
          lo[v % 3] = std::min(lo[v % 3], double(float((*list[i].values)[v])));
          hi[v % 3] = std::max(hi[v % 3], double(float((*list[i].values)[v])));
        }
        a["min"] = lo, a["max"] = hi;
      }
      accessors.push_back(std::move(a));
      attributes[list[i].name] = int(accessors.size() - 1);
      ext_attributes[list[i].name] = ids[i];
    }
    accessors.push_back({{"componentType", decoded_points < 65536 ? kUShort : kUInt}, {"count", decoded_faces * 3}, {"type", "SCALAR"}});
    prim["indices"] = int(accessors.size() - 1);
    prim["attributes"] = std::move(attributes);
    prim["mode"] = 4;
    prim["extensions"]["KHR_draco_mesh_compression"] = {{"bufferView", add_view(std::move(bytes), 0)}, {"attributes", std::move(ext_attributes)}};
    for (const char* key : {"extensionsUsed", "extensionsRequired"}) {
      json& used = array(key);
      if (std::find(used.begin(), used.end(), json("KHR_draco_mesh_compression")) == used.end()) used.push_back("KHR_draco_mesh_compression");
    }
    return {};
  }

  // The file's primitive with only the triangles the paint left: a new index accessor over its
  // own vertex accessors (a Draco primitive's decoded attributes are written out plain).
  std::string keep_triangles(const Rewrite& r, const GltfPrimitiveData& data, bool draco_out) {
    const GltfSource::Primitive& sp = src_.prims[size_t(r.group)];
    json& prim = doc_["meshes"][size_t(r.mesh)]["primitives"][size_t(r.prim)];
    std::vector<uint32_t> index;
    index.reserve(r.kept.size() * 3);
    for (uint32_t k : r.kept) {
      const uint32_t f = sp.first_face + k;
      if (f >= in_.base_faces->size()) return "a kept face is outside the loaded mesh";
      glm::uvec3 t = (*in_.base_faces)[f] - glm::uvec3(sp.first_vertex);
      if (sp.flipped) std::swap(t.y, t.z);  // the file's winding
      index.insert(index.end(), {t.x, t.y, t.z});
    }
    const bool draco = prim.contains("extensions") && prim["extensions"].contains("KHR_draco_mesh_compression");
    if (draco && draco_out && !prim.contains("targets")) {
      // Draco in, Draco out: the decoded attributes with the kept triangles, encoded again.
      std::vector<DracoAttribute> list;
      for (const auto& [name, a] : data.attributes) {
        list.push_back({name, a.ncomp, !interpolated(name, a) && a.component_type != kFloat && !a.normalized, &a.values});
      }
      prim["extensions"].erase("KHR_draco_mesh_compression");
      return write_draco(prim, list, sp.vertex_count, index);
    }
    if (draco) {
      json attributes = json::object();
      for (const auto& [name, a] : data.attributes) {
        OutAttribute o;
        o.name = name, o.src = &a, o.values = a.values;
        o.interpolate = interpolated(name, a);
        attributes[name] = write_attribute(o, uint32_t(a.count()));
      }
      prim["attributes"] = std::move(attributes);
      prim["extensions"].erase("KHR_draco_mesh_compression");
      if (prim["extensions"].empty()) prim.erase("extensions");
    }
    if (sp.vertex_count < 65536) {  // 65535 would read as a primitive restart
      std::vector<uint16_t> idx16(index.begin(), index.end());
      prim["indices"] = add_accessor(idx16, kUShort, 1, idx16.size(), kElementArrayBuffer);
    } else {
      prim["indices"] = add_accessor(index, kUInt, 1, index.size(), kElementArrayBuffer);
    }
    prim["mode"] = 4;
    return {};
  }

  AlphaSource alpha_source(int material) const {
    const json& mats = list("materials");
    if (material < 0 || size_t(material) >= mats.size()) return {};
    const json& mat = mats[size_t(material)];
    if (!mat.is_object() || text(mat, "alphaMode", "OPAQUE") == "OPAQUE") return {};
    return texture_source(material, Purpose::base);
  }

  // A material's texture for a purpose, as AlphaSource describes it (image -1: none).
  enum class Purpose { base, surface, emission };
  AlphaSource texture_source(int material, Purpose purpose) const {
    AlphaSource a;
    const json& mats = list("materials");
    if (material < 0 || size_t(material) >= mats.size() || !mats[size_t(material)].is_object()) return a;
    const json& mat = mats[size_t(material)];
    const json* holder = &mat;
    const char* key = "emissiveTexture";
    if (purpose != Purpose::emission) {
      auto pbr = mat.find("pbrMetallicRoughness");
      if (pbr == mat.end() || !pbr->is_object()) return a;
      holder = &*pbr;
      key = purpose == Purpose::base ? "baseColorTexture" : "metallicRoughnessTexture";
    }
    if (!holder->contains(key)) return a;
    const json& info = (*holder)[key];
    if (!info.is_object() || !info.contains("index") || !is_index(info["index"])) return a;
    const json& texs = list("textures");
    const size_t ti = info["index"].get<size_t>();
    if (ti >= texs.size() || !texs[ti].is_object() || !texs[ti].contains("source") || !is_index(texs[ti]["source"])) return a;
    a.set = info.contains("texCoord") && is_index(info["texCoord"]) ? info["texCoord"].get<int>() : 0;
    if (texs[ti].contains("sampler") && is_index(texs[ti]["sampler"])) {
      const json& sams = list("samplers");
      const size_t si = texs[ti]["sampler"].get<size_t>();
      if (si < sams.size() && sams[si].is_object()) {
        if (sams[si].contains("wrapS") && sams[si]["wrapS"].is_number_integer()) a.wrap[0] = sams[si]["wrapS"].get<int>();
        if (sams[si].contains("wrapT") && sams[si]["wrapT"].is_number_integer()) a.wrap[1] = sams[si]["wrapT"].get<int>();
      }
    }
    if (info.contains("extensions") && info["extensions"].contains("KHR_texture_transform")) {
      const json& tt = info["extensions"]["KHR_texture_transform"];
      auto nums = [&](const char* k) {
        std::vector<double> v;
        if (tt.contains(k) && tt[k].is_array())
          for (const json& x : tt[k]) v.push_back(x.is_number() ? x.get<double>() : 0.0);
        return v;
      };
      const std::vector<double> off = nums("offset"), sc = nums("scale");
      const double r = tt.contains("rotation") && tt["rotation"].is_number() ? tt["rotation"].get<double>() : 0.0;
      if (tt.contains("texCoord") && is_index(tt["texCoord"])) a.set = tt["texCoord"].get<int>();
      glm::dmat3 T(1.0), R(1.0), S(1.0);
      if (off.size() == 2) T[2] = glm::dvec3(off[0], off[1], 1.0);
      R[0] = glm::dvec3(std::cos(r), std::sin(r), 0.0);
      R[1] = glm::dvec3(-std::sin(r), std::cos(r), 0.0);
      if (sc.size() == 2) S[0][0] = sc[0], S[1][1] = sc[1];
      a.transform = T * R * S;
    }
    a.image = texs[ti]["source"].get<int>();
    return a;
  }

  // The painted atlas is opaque (paint is); a transparent material's faces get their image's
  // alpha back: each face's atlas triangle is rasterised and every texel reads the alpha of the
  // file's image where that texel's point of the face lies. The gutters then take the alpha of
  // their rectangle's nearest texel.
  void bake_alpha() {
    if (alpha_faces_.empty()) return;
    Image& A = atlas_.image;
    const int W = A.width, H = A.height;
    std::map<int, std::optional<Image>> decoded;
    std::vector<uint8_t> covered(size_t(W) * size_t(H), 0);
    for (const AlphaFace& af : alpha_faces_) {
      auto it = decoded.find(af.image);
      if (it == decoded.end()) it = decoded.emplace(af.image, decode_file_image(af.image)).first;
      if (!it->second) continue;
      const Image& im = *it->second;
      raster(af, W, H, [&](int x, int y, glm::dvec2 uv) {
        A.at(x, y).a = uint8_t(std::clamp(std::lround(sample_rgba(im, uv, af.wrap).a), 0L, 255L));
        covered[size_t(y) * size_t(W) + size_t(x)] = 1;
      });
    }
    // The gutters (and texels between triangles): the alpha of the nearest covered texel, out to
    // the gutter's width (not into a neighbour's rectangle).
    grow_gutters(A, covered, true);
  }

  // Bilinear, addressed as the sampler's wraps say (10497 REPEAT, 33071 CLAMP, 33648 MIRRORED).
  static glm::dvec4 sample_rgba(const Image& im, glm::dvec2 uv, const std::array<int, 2>& wrap) {
    auto wrapped = [](int i, int n, int mode) {
      if (mode == 33071) return std::clamp(i, 0, n - 1);
      if (mode == 33648) {
        int m = ((i % (2 * n)) + 2 * n) % (2 * n);
        return m < n ? m : 2 * n - 1 - m;
      }
      return ((i % n) + n) % n;
    };
    if (!std::isfinite(uv.x) || !std::isfinite(uv.y)) return glm::dvec4(255.0);
    // Far outside the image a repeating sampler is periodic anyway: keep the integers small.
    const double fx = std::clamp(uv.x, -1e6, 1e6) * im.width - 0.5, fy = std::clamp(uv.y, -1e6, 1e6) * im.height - 0.5;
    const int ix = int(std::floor(fx)), iy = int(std::floor(fy));
    const double tx = fx - ix, ty = fy - iy;
    glm::dvec4 a(0.0);
    for (int dy = 0; dy < 2; ++dy)
      for (int dx = 0; dx < 2; ++dx) {
        const Rgba8 t = im.at(wrapped(ix + dx, im.width, wrap[0]), wrapped(iy + dy, im.height, wrap[1]));
        a += (dx ? tx : 1 - tx) * (dy ? ty : 1 - ty) * glm::dvec4(t.r, t.g, t.b, t.a);
      }
    return a;
  }

  std::optional<Image> decode_file_image(int index) const {
    const json& imgs = list("images");
    if (index < 0 || size_t(index) >= imgs.size() || !imgs[size_t(index)].contains("bufferView")) return std::nullopt;
    const json& bv = imgs[size_t(index)]["bufferView"];
    if (!is_index(bv)) return std::nullopt;
    const std::string_view bytes = file_.view(bv.get<int>());
    Image out;
    std::string why;
    try {
      if (!meshio_detail::decode_image(bytes, out, why, uint64_t(1) << 26, src_.name)) return std::nullopt;
    } catch (...) {
      return std::nullopt;
    }
    return out;
  }

  // An attribute's values in its file's component type where glTF allows that for it, else float.
  int write_attribute(const OutAttribute& a, uint32_t count) {
    const int n = a.src->ncomp, ct = a.src->component_type;
    const bool position = a.name == "POSITION";
    int id;
    if (!a.interpolate && ct != kFloat && !a.src->normalized) {
      // Integers (joints, custom ids): as the file had them, each element padded to 4 bytes
      // (glTF's alignment for vertex attributes) with a byteStride when it is shorter.
      const size_t cs = ct == kUByte || ct == kByte ? 1 : ct == kUShort || ct == kShort ? 2 : 4;
      const size_t elem = cs * size_t(n), stride = (elem + 3) & ~size_t(3);
      std::string bytes(stride * count, '\0');
      for (size_t v = 0; v < count; ++v)
        for (int c = 0; c < n; ++c) {
          const int64_t x = std::llround(a.values[v * size_t(n) + size_t(c)]);
          std::memcpy(&bytes[v * stride + size_t(c) * cs], &x, cs);  // little-endian: the low bytes
        }
      const int bv = add_view(std::move(bytes), kArrayBuffer, stride != elem ? int(stride) : 0);
      json acc = {{"bufferView", bv}, {"componentType", ct}, {"count", count}, {"type", type_name(n)}};
      json& accessors = array("accessors");
      accessors.push_back(std::move(acc));
      id = int(accessors.size() - 1);
    } else {
      std::vector<float> v(a.values.begin(), a.values.end());
      id = add_accessor(v, kFloat, n, count, kArrayBuffer);
    }
    if (position || !a.interpolate || a.name.rfind("POSITION", 0) == 0) {
      // POSITION must carry its bounds (morph target positions too).
      std::vector<double> lo(size_t(n), 1e300), hi(size_t(n), -1e300);
      for (size_t i = 0; i < a.values.size(); ++i) {
        const size_t c = i % size_t(n);
        lo[c] = std::min(lo[c], double(float(a.values[i])));
        hi[c] = std::max(hi[c], double(float(a.values[i])));
      }
      if (position && count > 0) {
        doc_["accessors"][size_t(id)]["min"] = lo;
        doc_["accessors"][size_t(id)]["max"] = hi;
      }
    }
    return id;
  }

  // Every painted primitive's material reads its base colour from the atlas, through the
  // primitive's atlas UV set; a material some unpainted primitive uses too is copied first.
  void assign_materials() {
    json& materials = array("materials");
    std::set<std::pair<int, int>> rewritten;  // painted primitives
    for (const Rewrite& r : rewrites_)
      if (r.out >= 0) rewritten.insert({r.mesh, r.out});
    std::set<int> shared;  // materials an unpainted primitive uses
    json& meshes = array("meshes");
    for (size_t mi = 0; mi < meshes.size(); ++mi) {
      const json& prims = meshes[mi].value("primitives", json::array());
      for (size_t pi = 0; pi < prims.size(); ++pi)
        if (!rewritten.count({int(mi), int(pi)}) && prims[pi].contains("material") && is_index(prims[pi]["material"]))
          shared.insert(prims[pi]["material"].get<int>());
    }
    std::map<std::pair<int, int>, int> made;  // (material, atlas set) -> material written
    std::set<int> in_place;
    for (const Rewrite& r : rewrites_) {
      if (r.out < 0) continue;
      json& prim = meshes[size_t(r.mesh)]["primitives"][size_t(r.out)];
      const int mat = prim.contains("material") && is_index(prim["material"]) ? prim["material"].get<int>() : -1;
      const auto key = std::make_pair(mat, r.atlas_set);
      auto it = made.find(key);
      if (it == made.end()) {
        int target;
        if (mat >= 0 && size_t(mat) < materials.size() && !shared.count(mat) && !in_place.count(mat)) {
          target = mat;
          in_place.insert(mat);
        } else {
          json copy = mat >= 0 && size_t(mat) < materials.size() ? materials[size_t(mat)] : json{{"name", "painted"}};
          materials.push_back(std::move(copy));
          target = int(materials.size() - 1);
        }
        paint_material(materials[size_t(target)], r.atlas_set, mat);
        it = made.emplace(key, target).first;
      }
      prim["material"] = it->second;
    }
  }

  void paint_material(json& mat, int set, int source) {
    json& pbr = mat["pbrMetallicRoughness"];
    if (!pbr.is_object()) pbr = json::object();
    json info = {{"index", atlas_texture_}};
    if (set) info["texCoord"] = set;
    pbr["baseColorTexture"] = info;
    // Painted channels: the baked maps (which hold the factors) through the same UV set.
    if (channel_texture_[kSurface] >= 0 && channel_materials_[kSurface].count(source)) {
      json mr = info;
      mr["index"] = channel_texture_[kSurface];
      pbr["metallicRoughnessTexture"] = std::move(mr);
      pbr["metallicFactor"] = 1.0;
      pbr["roughnessFactor"] = 1.0;
    }
    if (channel_texture_[kEmission] >= 0 && channel_materials_[kEmission].count(source)) {
      json em = info;
      em["index"] = channel_texture_[kEmission];
      mat["emissiveTexture"] = std::move(em);
      mat["emissiveFactor"] = json::array({1.0, 1.0, 1.0});
      mat["extensions"]["KHR_materials_emissive_strength"] = {{"emissiveStrength", double(kEmissionRange)}};
      json& used = doc_["extensionsUsed"];
      if (!used.is_array()) used = json::array();
      if (std::find(used.begin(), used.end(), json("KHR_materials_emissive_strength")) == used.end())
        used.push_back("KHR_materials_emissive_strength");
    }
    // The atlas holds the factor's colour already (the loader multiplied it in); its alpha stays.
    double alpha = 1.0;
    if (pbr.contains("baseColorFactor") && pbr["baseColorFactor"].is_array() && pbr["baseColorFactor"].size() == 4 &&
        pbr["baseColorFactor"][3].is_number())
      alpha = pbr["baseColorFactor"][3].get<double>();
    if (alpha == 1.0)
      pbr.erase("baseColorFactor");
    else
      pbr["baseColorFactor"] = {1.0, 1.0, 1.0, alpha};
  }

  // Drops the accessors, buffer views, textures and images nothing references any more, and
  // renumbers the references. Only where every extension in use is one whose references are
  // known here; otherwise all is kept.
  void compact() {
    static const std::set<std::string> known = {
        "KHR_draco_mesh_compression", "KHR_materials_emissive_strength", "KHR_materials_transmission",
        "KHR_materials_volume", "KHR_materials_ior", "KHR_materials_specular", "KHR_materials_clearcoat",
        "KHR_materials_sheen", "KHR_materials_unlit", "KHR_materials_iridescence", "KHR_materials_anisotropy",
        "KHR_materials_dispersion", "KHR_materials_variants", "KHR_texture_transform", "KHR_lights_punctual",
        "KHR_mesh_quantization", "KHR_materials_pbrSpecularGlossiness", "EXT_mesh_gpu_instancing"};
    safe_ = true;
    if (doc_.contains("extensionsUsed") && doc_["extensionsUsed"].is_array())
      for (const json& e : doc_["extensionsUsed"])
        if (!e.is_string() || !known.count(e.get<std::string>())) safe_ = false;
    if (!safe_) return;

    // Textures and images.
    json& textures = array("textures");
    json& images = array("images");
    std::vector<int> tex_map(textures.size(), -1), img_map(images.size(), -1);
    for (json& mat : array("materials"))
      for_each_texture_info(mat, [&](json& info) {
        if (is_index(info["index"]) && info["index"].get<size_t>() < textures.size()) tex_map[info["index"].get<size_t>()] = 0;
      });
    json kept_textures = json::array();
    for (size_t t = 0; t < textures.size(); ++t) {
      if (tex_map[t] < 0) continue;
      tex_map[t] = int(kept_textures.size());
      kept_textures.push_back(textures[t]);
    }
    for (json& mat : array("materials"))
      for_each_texture_info(mat, [&](json& info) {
        if (is_index(info["index"]) && info["index"].get<size_t>() < tex_map.size()) info["index"] = tex_map[info["index"].get<size_t>()];
      });
    auto image_refs = [&](json& tex, auto&& f) {
      if (tex.contains("source")) f(tex["source"]);
      if (tex.contains("extensions") && tex["extensions"].is_object())
        for (auto& [k, e] : tex["extensions"].items())
          if (e.is_object() && e.contains("source")) f(e["source"]);
    };
    for (json& t : kept_textures)
      image_refs(t, [&](json& s) { if (is_index(s) && s.get<size_t>() < images.size()) img_map[s.get<size_t>()] = 0; });
    json kept_images = json::array();
    for (size_t i = 0; i < images.size(); ++i) {
      if (img_map[i] < 0) continue;
      img_map[i] = int(kept_images.size());
      kept_images.push_back(images[i]);
    }
    for (json& t : kept_textures)
      image_refs(t, [&](json& s) { if (is_index(s) && s.get<size_t>() < img_map.size()) s = img_map[s.get<size_t>()]; });
    doc_["textures"] = std::move(kept_textures);
    doc_["images"] = std::move(kept_images);

    // Accessors: every reference site glTF and the known extensions have.
    json& accessors = array("accessors");
    std::vector<int> acc_map(accessors.size(), -1);
    auto acc_refs = [&](auto&& f) {
      for (json& mesh : array("meshes"))
        for (json& p : mesh["primitives"]) {
          if (p.contains("indices")) f(p["indices"]);
          if (p.contains("attributes"))
            for (auto& [k, v] : p["attributes"].items()) f(v);
          if (p.contains("targets"))
            for (json& t : p["targets"])
              for (auto& [k, v] : t.items()) f(v);
        }
      for (json& s : array("skins"))
        if (s.contains("inverseBindMatrices")) f(s["inverseBindMatrices"]);
      for (json& a : array("animations"))
        if (a.contains("samplers"))
          for (json& s : a["samplers"]) {
            if (s.contains("input")) f(s["input"]);
            if (s.contains("output")) f(s["output"]);
          }
      for (json& n : array("nodes")) {
        json* inst = n.contains("extensions") && n["extensions"].contains("EXT_mesh_gpu_instancing")
                         ? &n["extensions"]["EXT_mesh_gpu_instancing"] : nullptr;
        if (inst && inst->contains("attributes"))
          for (auto& [k, v] : (*inst)["attributes"].items()) f(v);
      }
    };
    acc_refs([&](json& v) { if (is_index(v) && v.get<size_t>() < acc_map.size()) acc_map[v.get<size_t>()] = 0; });
    json kept_acc = json::array();
    for (size_t a = 0; a < accessors.size(); ++a) {
      if (acc_map[a] < 0) continue;
      acc_map[a] = int(kept_acc.size());
      kept_acc.push_back(accessors[a]);
    }
    acc_refs([&](json& v) { if (is_index(v) && v.get<size_t>() < acc_map.size()) v = acc_map[v.get<size_t>()]; });
    doc_["accessors"] = std::move(kept_acc);
  }

  // The GLB: every buffer view still referenced, laid out in one BIN chunk.
  Result<std::string> glb() {
    json& views = array("bufferViews");
    std::vector<int> view_map(views.size(), -1);
    auto view_refs = [&](auto&& f) {
      for (json& a : array("accessors")) {
        if (a.contains("bufferView")) f(a["bufferView"]);
        if (a.contains("sparse")) {
          if (a["sparse"].contains("indices")) f(a["sparse"]["indices"]["bufferView"]);
          if (a["sparse"].contains("values")) f(a["sparse"]["values"]["bufferView"]);
        }
      }
      for (json& i : array("images"))
        if (i.contains("bufferView")) f(i["bufferView"]);
      for (json& mesh : array("meshes"))
        for (json& p : mesh["primitives"])
          if (p.contains("extensions") && p["extensions"].contains("KHR_draco_mesh_compression"))
            f(p["extensions"]["KHR_draco_mesh_compression"]["bufferView"]);
    };
    if (safe_) {
      view_refs([&](json& v) { if (is_index(v) && v.get<size_t>() < view_map.size()) view_map[v.get<size_t>()] = 0; });
    } else {
      std::fill(view_map.begin(), view_map.end(), 0);
    }
    std::unordered_map<int, const std::string*> fresh;
    for (const auto& [i, bytes] : new_views_) fresh[i] = &bytes;
    std::string bin;
    json kept = json::array();
    for (size_t v = 0; v < views.size(); ++v) {
      if (view_map[v] < 0) continue;
      std::string_view bytes;
      if (auto it = fresh.find(int(v)); it != fresh.end())
        bytes = *it->second;
      else
        bytes = file_.view(int(v));
      json out = views[v];
      const size_t declared = out.value("byteLength", size_t(0));
      if (bytes.size() < declared) return fail("buffer view " + std::to_string(v) + " is shorter than it says");
      while (bin.size() % 8) bin += '\0';  // 8: any component type and stride keep their alignment
      out["buffer"] = 0;
      out["byteOffset"] = bin.size();
      bin.append(bytes.data(), declared);
      view_map[v] = int(kept.size());
      kept.push_back(std::move(out));
    }
    view_refs([&](json& v) { if (is_index(v) && v.get<size_t>() < view_map.size()) v = view_map[v.get<size_t>()]; });
    doc_["bufferViews"] = std::move(kept);
    if (bin.empty())
      doc_.erase("buffers");
    else
      doc_["buffers"] = json::array({{{"byteLength", bin.size()}}});
    if (doc_.contains("asset") && doc_["asset"].is_object()) doc_["asset"]["generator"] = "Chameleon export";
    // glTF has no empty top-level arrays (the look-ups above made some).
    for (auto it = doc_.begin(); it != doc_.end();)
      if (it->is_array() && it->empty())
        it = doc_.erase(it);
      else
        ++it;
    std::string out = glb_container(doc_.dump(), bin);
    if (out.empty()) return fail("the GLB would be over 4 GiB");
    return out;
  }

  const ExportInput& in_;
  const ExportOptions& opts_;
  const GltfFile& file_;
  const GltfSource& src_;
  json doc_;
  std::vector<Rewrite> rewrites_;
  Atlas atlas_;
  int atlas_texture_ = -1;
  bool safe_ = true;
  std::vector<std::pair<int, std::string>> new_views_;  // output view index -> its bytes
  std::vector<AlphaFace> alpha_faces_;  // painted faces whose material has transparency
  std::array<std::vector<AlphaFace>, kChannels> channel_faces_;  // painted faces, for each channel the atlas has
  std::array<int, kChannels> channel_texture_{-1, -1};        // the baked channel maps' textures
  std::array<std::set<int>, kChannels> channel_materials_;     // materials with paint in each channel
};

}  // namespace

Result<std::string> encode_scene_glb(const ExportInput& in, const ExportOptions& opts) {
  if (!in.mesh || !in.mesh->gltf || !in.origins || !in.imported || !in.base_faces)
    return Error{"export_failed", "not a glTF document"};
  Result<std::shared_ptr<GltfFile>> file = GltfFile::open(*in.mesh->gltf);
  if (!file) return file.error();
  ExportOptions o = opts;
  o.layout_only = false;
  o.mipmaps = true;
  try {
    return SceneWriter(in, o, **file).run();
  } catch (const std::exception& e) {  // a field of the wrong JSON type the loader never read
    return Error{"export_failed", in.mesh->gltf->name + ": " + e.what()};
  }
}

}  // namespace chameleon
