#include "wire_mesh.h"

#include <limits>
#include <map>
#include <set>

#include <nlohmann/json.hpp>

#include <stb/stb_image.h>

#include "draco_codec.h"
#include "glb.h"
#include "gltf_file.h"
#include "png_codec.h"

namespace chameleon {

namespace {
using json = nlohmann::json;

// Texture slots of a material (objects with an "index" under a key ending in "Texture",
// extensions included), as the export finds them (export/scene.cpp).
template <class F>
void for_each_texture_info(json& j, F&& f) {
  if (!j.is_object()) return;
  for (auto it = j.begin(); it != j.end();) {
    const std::string& key = it.key();
    if (it->is_object() && key.size() > 7 && key.compare(key.size() - 7, 7, "Texture") == 0 && it->contains("index")) {
      if (!f(*it)) {
        it = j.erase(it);
        continue;
      }
    } else if (it->is_object()) {
      for_each_texture_info(*it, f);
    }
    ++it;
  }
}

const char* image_mime(std::string_view b) {
  if (b.size() >= 8 && b.substr(0, 8) == std::string_view("\x89PNG\r\n\x1a\n", 8)) return "image/png";
  if (b.size() >= 3 && uint8_t(b[0]) == 0xFF && uint8_t(b[1]) == 0xD8 && uint8_t(b[2]) == 0xFF) return "image/jpeg";
  return nullptr;
}

// The pixels an image's header declares (0: not read).
uint64_t declared_pixels(std::string_view b) {
  if (const std::optional<ImageSize> s = png_size(b)) return s->width * s->height;
  int w = 0, h = 0, comp = 0;
  if (b.size() > size_t(std::numeric_limits<int>::max()) ||
      !stbi_info_from_memory(reinterpret_cast<const stbi_uc*>(b.data()), int(b.size()), &w, &h, &comp) || w <= 0 || h <= 0)
    return 0;
  return uint64_t(w) * uint64_t(h);
}

bool index_of(const json& o, const char* key, size_t& out) {
  auto it = o.find(key);
  if (it == o.end() || !it->is_number_unsigned()) return false;
  out = it->get<size_t>();
  return true;
}

// The per-vertex attributes a glTF's materials read, in world space, over the loaded vertices.
struct LookAttributes {
  std::vector<std::string> names;            // NORMAL, TANGENT, TEXCOORD_n, COLOR_0 (those present)
  std::vector<std::vector<double>> values;   // per name, ncomp per vertex
  std::vector<int> ncomp;
  json prims = json::array();                // per face group: material, faces, what it has
};

std::string read_attributes(const Mesh& mesh, const GltfFile& file, LookAttributes& out) {
  const GltfSource& src = *mesh.gltf;
  const size_t n = mesh.positions.size();
  // Which attributes some primitive has.
  std::vector<std::pair<std::string, int>> wanted = {{"NORMAL", 3}, {"TANGENT", 4}};
  for (int s = 0; s < 4; ++s) wanted.push_back({"TEXCOORD_" + std::to_string(s), 2});
  wanted.push_back({"COLOR_0", 4});
  std::vector<GltfPrimitiveData> datas;
  std::set<std::string> present;
  for (const GltfSource::Primitive& sp : src.prims) {
    Result<GltfPrimitiveData> d = file.primitive(sp.mesh, sp.prim);
    if (!d) return d.error().reason;
    for (const auto& [name, a] : d->attributes) {
      if (a.count() != sp.vertex_count) return name + " of mesh " + std::to_string(sp.mesh) + " has the wrong count";
      present.insert(name);
    }
    if (size_t(sp.first_vertex) + sp.vertex_count > n) return "a primitive's vertices are out of range";
    datas.push_back(std::move(*d));
  }
  for (const auto& [name, nc] : wanted) {
    if (!present.count(name)) continue;
    out.names.push_back(name);
    out.ncomp.push_back(nc);
    // Defaults where a primitive lacks it: white vertex colours, w = 1 tangents (unused).
    std::vector<double> v(n * size_t(nc), 0.0);
    if (name == "COLOR_0") std::fill(v.begin(), v.end(), 1.0);
    out.values.push_back(std::move(v));
  }
  for (size_t g = 0; g < src.prims.size(); ++g) {
    const GltfSource::Primitive& sp = src.prims[g];
    const GltfPrimitiveData& d = datas[g];
    const glm::dmat3 m(sp.world);
    const glm::dmat3 nm = glm::transpose(glm::inverse(m));
    const double mirror = glm::determinant(m) < 0 ? -1.0 : 1.0;
    json has = json::object();
    for (size_t k = 0; k < out.names.size(); ++k) {
      const std::string& name = out.names[k];
      auto it = d.attributes.find(name);
      has[name] = it != d.attributes.end();
      if (it == d.attributes.end()) continue;
      const GltfAttribute& a = it->second;
      const int nc = out.ncomp[k];
      std::vector<double>& dst = out.values[k];
      for (uint32_t i = 0; i < sp.vertex_count; ++i) {
        const double* s = a.values.data() + size_t(i) * size_t(a.ncomp);
        double* o = dst.data() + (size_t(sp.first_vertex) + i) * size_t(nc);
        if (name == "NORMAL" || name == "TANGENT") {
          glm::dvec3 v = (name == "NORMAL" ? nm : m) * glm::dvec3(s[0], a.ncomp > 1 ? s[1] : 0, a.ncomp > 2 ? s[2] : 0);
          const double l = glm::length(v);
          if (l > 0) v /= l;
          o[0] = v.x, o[1] = v.y, o[2] = v.z;
          if (nc == 4) o[3] = (a.ncomp > 3 ? s[3] : 1.0) * mirror;
        } else {
          for (int c = 0; c < nc; ++c) o[c] = c < a.ncomp ? s[c] : 1.0;
        }
      }
    }
    out.prims.push_back({{"material", sp.material},
                         {"faces", {sp.first_face, sp.face_count}},
                         {"attributes", std::move(has)}});
  }
  return {};
}

// The LOOK GLB: the file's materials with the base colour image taken out (the patches show it,
// its factor's colour included), the textures they still read and those images, and the
// attribute ids of MESH and the primitives in extras.
std::string look_glb(const GltfFile& file, const LookAttributes& la, const std::vector<int>& ids, uint32_t& count,
                     uint64_t max_pixels) {
  const json& doc = file.json();
  json materials = doc.contains("materials") && doc["materials"].is_array() ? doc["materials"] : json::array();
  const json no = json::array();
  const json& textures = doc.contains("textures") && doc["textures"].is_array() ? doc["textures"] : no;
  const json& images = doc.contains("images") && doc["images"].is_array() ? doc["images"] : no;
  json out_textures = json::array(), out_images = json::array(), views = json::array();
  std::string bin;
  std::map<size_t, int> tex_map, img_map;
  auto image = [&](size_t i) -> int {
    if (auto it = img_map.find(i); it != img_map.end()) return it->second;
    int r = -1;
    const std::string bytes = i < images.size() ? file.image_bytes(int(i)) : std::string();
    const uint64_t pixels = declared_pixels(bytes);
    const char* mime = image_mime(bytes);
    if (mime && pixels > 0 && pixels <= max_pixels) {
      max_pixels -= pixels;
      while (bin.size() % 4) bin += '\0';
      views.push_back({{"buffer", 0}, {"byteOffset", bin.size()}, {"byteLength", bytes.size()}});
      bin += bytes;
      out_images.push_back({{"bufferView", views.size() - 1}, {"mimeType", mime}});
      r = int(out_images.size() - 1);
    }
    return img_map[i] = r;
  };
  auto texture = [&](size_t t) -> int {
    if (auto it = tex_map.find(t); it != tex_map.end()) return it->second;
    int r = -1;
    size_t src = 0;
    if (t < textures.size() && textures[t].is_object() && index_of(textures[t], "source", src)) {
      const int im = image(src);
      if (im >= 0) {
        json tj = {{"source", im}};
        if (size_t s = 0; index_of(textures[t], "sampler", s)) tj["sampler"] = s;
        out_textures.push_back(std::move(tj));
        r = int(out_textures.size() - 1);
      }
    }
    return tex_map[t] = r;
  };
  for (json& mat : materials) {
    if (!mat.is_object()) {
      mat = json::object();
      continue;
    }
    if (mat.contains("pbrMetallicRoughness") && mat["pbrMetallicRoughness"].is_object()) {
      json& pbr = mat["pbrMetallicRoughness"];
      pbr.erase("baseColorTexture");
      double alpha = 1.0;
      if (pbr.contains("baseColorFactor") && pbr["baseColorFactor"].is_array() && pbr["baseColorFactor"].size() == 4 &&
          pbr["baseColorFactor"][3].is_number())
        alpha = pbr["baseColorFactor"][3].get<double>();
      pbr["baseColorFactor"] = {1.0, 1.0, 1.0, alpha};
    }
    for_each_texture_info(mat, [&](json& info) {
      size_t t = 0;
      if (!index_of(info, "index", t)) return false;
      const int r = texture(t);
      if (r < 0) return false;
      info["index"] = r;
      return true;
    });
  }
  count = uint32_t(materials.size());
  json root = {{"asset", {{"version", "2.0"}, {"generator", "Chameleon look"}}}};
  if (!materials.empty()) root["materials"] = std::move(materials);
  if (!out_textures.empty()) root["textures"] = std::move(out_textures);
  if (!out_images.empty()) root["images"] = std::move(out_images);
  if (doc.contains("samplers") && doc["samplers"].is_array() && !doc["samplers"].empty()) root["samplers"] = doc["samplers"];
  if (!views.empty()) {
    root["bufferViews"] = std::move(views);
    root["buffers"] = json::array({{{"byteLength", bin.size()}}});
  }
  // Material and texture extensions only: a viewer need not know the file's mesh compression.
  json used = json::array();
  if (doc.contains("extensionsUsed") && doc["extensionsUsed"].is_array())
    for (const json& e : doc["extensionsUsed"])
      if (e.is_string() && (e.get<std::string>().rfind("KHR_materials_", 0) == 0 || e == "KHR_texture_transform"))
        used.push_back(e);
  if (!used.empty()) root["extensionsUsed"] = std::move(used);
  json attrs = json::object();
  for (size_t k = 0; k < la.names.size(); ++k) attrs[la.names[k]] = ids[k];
  root["extras"] = {{"chameleon", {{"attributes", std::move(attrs)}, {"prims", la.prims}}}};
  return glb_container(root.dump(), bin);
}
}  // namespace

WireMesh encode_wire_mesh(const Mesh& mesh, std::string* error, uint64_t max_pixels) {
  WireMesh w;
  std::string why;
  if (mesh.gltf) {
    Result<std::shared_ptr<GltfFile>> file = GltfFile::open(*mesh.gltf);
    LookAttributes la;
    if (file) why = read_attributes(mesh, **file, la);
    else why = file.error().reason;
    if (why.empty()) {
      std::vector<DracoAttribute> extra;
      for (size_t k = 0; k < la.names.size(); ++k) extra.push_back({la.names[k], la.ncomp[k], false, &la.values[k]});
      std::vector<int> ids;
      std::string draco = encode_draco(mesh, 16, &why, true, extra, &ids);
      if (!draco.empty()) {
        w.draco = std::make_shared<const std::string>(std::move(draco));
        w.look = std::make_shared<const std::string>(look_glb(**file, la, ids, w.materials, max_pixels));
        return w;
      }
    }
  }
  w.draco = std::make_shared<const std::string>(encode_draco(mesh, 16, error));
  w.look = std::make_shared<const std::string>();
  if (error && !why.empty() && !w.draco->empty()) *error = "the material's attributes were left out: " + why;
  return w;
}

}  // namespace chameleon
