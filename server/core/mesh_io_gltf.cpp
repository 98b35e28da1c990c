// glTF 2.0 / GLB (KHR_draco_mesh_compression decoded with Draco) and raw .drc.
//
// The glTF JSON is read with nlohmann::json rather than tinygltf: Debian's libdraco.so.7 exports
// its own embedded copy of tinygltf (different struct layouts), and when draco precedes tinygltf
// on the link line tinygltf's calls resolve into draco's copy and corrupt the Model (crash in
// ~Model). A small reader of our own also keeps every bounds check in one place.
#include <draco/compression/decode.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <list>
#include <map>
#include <set>
#include <unordered_set>

#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>

#include "mesh_io.h"
#include "file.h"
#include "gltf_file.h"
#include "mesh_io_detail.h"
#include "draco_guard.h"

namespace chameleon {

using namespace meshio_detail;

namespace {

// ---- Draco ---------------------------------------------------------------------------------

std::unique_ptr<draco::Mesh> decode_draco(const uint8_t* data, size_t size, const std::string& name,
                                          const std::string& what) {
  draco::DecoderBuffer buf;
  buf.Init(reinterpret_cast<const char*>(data), size);
  auto type = draco::Decoder::GetEncodedGeometryType(&buf);
  if (!type.ok()) fail(name, "", what + ": not a Draco bitstream (" + type.status().error_msg_string() + ")");
  if (type.value() != draco::TRIANGULAR_MESH)
    fail(name, "", what + ": Draco point cloud has no faces");
  if (std::string why = draco_size_problem({reinterpret_cast<const char*>(data), size}); !why.empty())
    fail(name, "", what + ": " + why);
  draco::Decoder dec;
  auto res = dec.DecodeMeshFromBuffer(&buf);
  if (!res.ok()) fail(name, "", what + ": Draco decoding failed: " + res.status().error_msg_string());
  std::unique_ptr<draco::Mesh> mesh = std::move(res).value();
  if (!mesh) fail(name, "", what + ": Draco decoding failed");
  return mesh;
}

// Per-point values of a Draco attribute, converted to float (N components).
template <int N>
std::vector<glm::vec<N, float>> draco_values(const draco::Mesh& mesh, const draco::PointAttribute* att,
                                             const std::string& name, const std::string& what) {
  if (!att || att->num_components() < N)
    fail(name, "", what + ": Draco attribute missing or with too few components");
  std::vector<glm::vec<N, float>> out(mesh.num_points());
  for (uint32_t i = 0; i < mesh.num_points(); ++i) {
    draco::AttributeValueIndex avi = att->mapped_index(draco::PointIndex(i));
    if (avi.value() >= att->size()) fail(name, "", what + ": Draco attribute index out of range");
    float v[4] = {0, 0, 0, 0};
    if (!att->ConvertValue<float>(avi, int8_t(N), v))
      fail(name, "", what + ": Draco attribute cannot be converted to float");
    for (int k = 0; k < N; ++k) out[i][k] = v[k];
  }
  return out;
}

std::vector<uint32_t> draco_indices(const draco::Mesh& mesh, const std::string& name,
                                    const std::string& what) {
  std::vector<uint32_t> idx;
  idx.reserve(size_t(mesh.num_faces()) * 3);
  for (uint32_t f = 0; f < mesh.num_faces(); ++f) {
    const draco::Mesh::Face& face = mesh.face(draco::FaceIndex(f));
    for (int k = 0; k < 3; ++k) {
      uint32_t v = face[k].value();
      if (v >= mesh.num_points())
        fail(name, "", what + ": Draco face index " + std::to_string(v) + " out of range (" +
                           std::to_string(mesh.num_points()) + " points)");
      idx.push_back(v);
    }
  }
  return idx;
}

// ---- glTF ----------------------------------------------------------------------------------

using json = nlohmann::json;

constexpr int kByte = 5120, kUByte = 5121, kShort = 5122, kUShort = 5123, kInt = 5124, kUInt = 5125,
              kFloat = 5126;

int component_size(int ct) {
  switch (ct) {
    case kByte:
    case kUByte: return 1;
    case kShort:
    case kUShort: return 2;
    case kInt:
    case kUInt:
    case kFloat: return 4;
  }
  return 0;
}

int type_components(const std::string& ty) {
  if (ty == "SCALAR") return 1;
  if (ty == "VEC2") return 2;
  if (ty == "VEC3") return 3;
  if (ty == "VEC4") return 4;
  if (ty == "MAT2") return 4;
  if (ty == "MAT3") return 9;
  if (ty == "MAT4") return 16;
  return 0;
}

double read_component(const unsigned char* p, int ct, bool normalized) {
  switch (ct) {
    case kByte: {
      int8_t v;
      std::memcpy(&v, p, 1);
      return normalized ? std::max(double(v) / 127.0, -1.0) : double(v);
    }
    case kUByte: return normalized ? double(*p) / 255.0 : double(*p);
    case kShort: {
      int16_t v;
      std::memcpy(&v, p, 2);
      return normalized ? std::max(double(v) / 32767.0, -1.0) : double(v);
    }
    case kUShort: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      return normalized ? double(v) / 65535.0 : double(v);
    }
    case kInt: {
      int32_t v;
      std::memcpy(&v, p, 4);
      return double(v);
    }
    case kUInt: {
      uint32_t v;
      std::memcpy(&v, p, 4);
      return double(v);
    }
    case kFloat: {
      float v;
      std::memcpy(&v, p, 4);
      return double(v);
    }
  }
  return 0;
}

uint32_t u32le(const char* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}

bool base64_decode(std::string_view in, std::string& out) {
  auto val = [](char c) -> int {
    if (c >= 'A' && c <= 'Z') return c - 'A';
    if (c >= 'a' && c <= 'z') return c - 'a' + 26;
    if (c >= '0' && c <= '9') return c - '0' + 52;
    if (c == '+' || c == '-') return 62;
    if (c == '/' || c == '_') return 63;
    return -1;
  };
  out.clear();
  out.reserve(in.size() / 4 * 3);
  uint32_t acc = 0;
  int bits = 0;
  for (char c : in) {
    if (c == '=') break;
    if (c == '\n' || c == '\r' || c == ' ') continue;
    int v = val(c);
    if (v < 0) return false;
    acc = (acc << 6) | uint32_t(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(char((acc >> bits) & 0xff));
    }
  }
  return true;
}

std::string percent_decode(const std::string& s) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '%' && i + 2 < s.size() && std::isxdigit(static_cast<unsigned char>(s[i + 1])) &&
        std::isxdigit(static_cast<unsigned char>(s[i + 2]))) {
      out.push_back(char(std::stoi(s.substr(i + 1, 2), nullptr, 16)));
      i += 2;
    } else {
      out.push_back(s[i]);
    }
  }
  return out;
}

// Checks the GLB container; returns the JSON chunk and the BIN chunk (empty when absent).
void split_glb(std::string_view d, const std::string& name, std::string_view& json_chunk,
               std::string_view& bin_chunk) {
  if (d.size() < 12)
    fail(name, byte_pos(d.size()), "truncated GLB: " + std::to_string(d.size()) + " bytes, header is 12");
  if (d.substr(0, 4) != "glTF") fail(name, byte_pos(0), "not a GLB file (bad magic)");
  uint32_t version = u32le(d.data() + 4);
  if (version != 2) fail(name, byte_pos(4), "unsupported GLB version " + std::to_string(version));
  uint32_t length = u32le(d.data() + 8);
  if (length > d.size())
    fail(name, byte_pos(8), "truncated GLB: header says " + std::to_string(length) +
                                " bytes, file has " + std::to_string(d.size()));
  if (length < 20) fail(name, byte_pos(8), "GLB length " + std::to_string(length) + " too small");
  uint32_t json_len = u32le(d.data() + 12);
  uint32_t json_type = u32le(d.data() + 16);
  if (json_type != 0x4E4F534Au) fail(name, byte_pos(16), "GLB first chunk is not JSON");
  if (uint64_t(json_len) + 20 > length)
    fail(name, byte_pos(12), "truncated GLB: JSON chunk of " + std::to_string(json_len) +
                                 " bytes runs past the end (" + std::to_string(length) + " bytes)");
  json_chunk = d.substr(20, json_len);
  bin_chunk = {};
  uint64_t next = (20 + uint64_t(json_len) + 3) & ~uint64_t(3);
  while (next + 8 <= length) {
    uint32_t chunk_len = u32le(d.data() + next);
    uint32_t chunk_type = u32le(d.data() + next + 4);
    if (next + 8 + chunk_len > length)
      fail(name, byte_pos(size_t(next)), "truncated GLB: chunk of " + std::to_string(chunk_len) +
                                             " bytes runs past the end (" + std::to_string(length) + " bytes)");
    if (chunk_type == 0x004E4942u) {
      bin_chunk = d.substr(size_t(next + 8), chunk_len);
      break;
    }
    next = (next + 8 + chunk_len + 3) & ~uint64_t(3);
  }
}

class GltfReader {
 public:
  GltfReader(const json& doc, std::string_view bin, const std::string& name, const std::string& base_dir,
             const LoadOptions& opt)
      : doc_(doc), bin_(bin), name_(name), base_dir_(base_dir), opt_(opt) {}

  // The file's bytes go with the mesh (GltfSource) for the export.
  void keep_source(std::string_view bytes, bool binary) {
    source_->bytes = std::make_shared<const std::string>(bytes);
    source_->name = name_, source_->base_dir = base_dir_, source_->binary = binary;
  }

  // For GltfFile: the buffers resolved, then primitives read on request.
  void open_buffers() { load_buffers(); }
  std::string image_bytes(int image) const {
    const json& imgs = member(doc_, "images");
    if (!imgs.is_array() || image < 0 || size_t(image) >= imgs.size() || !imgs[size_t(image)].is_object()) return {};
    const json& img = imgs[size_t(image)];
    if (int bv = integer(img, "bufferView", -1); bv >= 0) return std::string(view_or_empty(bv));
    std::string out, why;
    if (!load_uri(str(img, "uri", ""), out, why)) return {};
    return out;
  }
  const std::vector<std::string_view>& buffers() const { return buffers_; }
  std::string_view view_or_empty(int bv) const {
    const json& a = member(doc_, "bufferViews");
    if (bv < 0 || !a.is_array() || size_t(bv) >= a.size()) return {};
    return view_bytes(bv, "buffer view " + std::to_string(bv));
  }
  GltfPrimitiveData read_primitive(int mi, int pi) const {
    GltfPrimitiveData out;
    const json& prims = member(element("meshes", mi, "mesh"), "primitives");
    const std::string what = "mesh " + std::to_string(mi) + " primitive " + std::to_string(pi);
    if (!prims.is_array() || pi < 0 || size_t(pi) >= prims.size()) error(what + " out of range");
    const json& prim = prims[size_t(pi)];
    auto read_set = [&](const json& attrs, std::map<std::string, GltfAttribute>& into) {
      if (!attrs.is_object()) return;
      for (const auto& [key, v] : attrs.items()) {
        GltfAttribute a;
        a.values = read_accessor(as_index(v, "attribute"), 1, opt_.max_vertices, a.ncomp, &a.component_type, what + " " + key);
        const json& acc = element("accessors", as_index(v, "attribute"), "accessor");
        a.normalized = member(acc, "normalized").is_boolean() && member(acc, "normalized").get<bool>();
        into[key] = std::move(a);
      }
    };
    const json& draco_ext = member(member(prim, "extensions"), "KHR_draco_mesh_compression");
    if (draco_ext.is_object()) {
      std::string_view data = view_bytes(integer(draco_ext, "bufferView", -1), what + " (Draco)");
      std::unique_ptr<draco::Mesh> dm = decode_draco(reinterpret_cast<const uint8_t*>(data.data()), data.size(), name_, what);
      const json& dattrs = member(draco_ext, "attributes");
      const json& attrs = member(prim, "attributes");
      for (const auto& [key, v] : dattrs.items()) {
        const draco::PointAttribute* att = v.is_number_unsigned() ? dm->GetAttributeByUniqueId(v.get<uint32_t>()) : nullptr;
        if (!att) error(what + ": Draco attribute " + key + " missing");
        GltfAttribute a;
        a.ncomp = att->num_components();
        if (a.ncomp < 1 || a.ncomp > 4) error(what + ": Draco attribute " + key + " has " + std::to_string(a.ncomp) + " components");
        a.component_type = kFloat;
        if (attrs.is_object() && attrs.contains(key) && attrs[key].is_number_unsigned()) {
          const json& acc = element("accessors", as_index(attrs[key], "attribute"), "accessor");
          a.component_type = integer(acc, "componentType", kFloat);
          a.normalized = member(acc, "normalized").is_boolean() && member(acc, "normalized").get<bool>();
        }
        a.values.resize(size_t(dm->num_points()) * size_t(a.ncomp));
        for (uint32_t i = 0; i < dm->num_points(); ++i) {
          draco::AttributeValueIndex avi = att->mapped_index(draco::PointIndex(i));
          if (avi.value() >= att->size()) error(what + ": Draco attribute index out of range");
          float val[4] = {0, 0, 0, 0};
          if (!att->ConvertValue<float>(avi, int8_t(a.ncomp), val)) error(what + ": Draco attribute " + key + " is not numeric");
          // Draco keeps normalized integers as integers: back to glTF's [0, 1] / [-1, 1].
          if (a.normalized && att->normalized() == false && a.component_type != kFloat) {
            const double scale = a.component_type == kUByte ? 255.0 : a.component_type == kUShort ? 65535.0
                               : a.component_type == kByte ? 127.0 : 32767.0;
            for (int k = 0; k < a.ncomp; ++k) val[k] = float(double(val[k]) / scale);
          }
          for (int k = 0; k < a.ncomp; ++k) a.values[size_t(i) * size_t(a.ncomp) + size_t(k)] = val[k];
        }
        out.attributes[key] = std::move(a);
      }
      // Attributes the Draco stream does not hold are plain accessors beside it.
      const json& plain = member(prim, "attributes");
      if (plain.is_object())
        for (const auto& [key, v] : plain.items()) {
          if (dattrs.contains(key)) continue;
          GltfAttribute a;
          a.values = read_accessor(as_index(v, "attribute"), 1, opt_.max_vertices, a.ncomp, &a.component_type, what + " " + key);
          const json& acc = element("accessors", as_index(v, "attribute"), "accessor");
          a.normalized = member(acc, "normalized").is_boolean() && member(acc, "normalized").get<bool>();
          out.attributes[key] = std::move(a);
        }
    } else {
      read_set(member(prim, "attributes"), out.attributes);
    }
    const json& targets = member(prim, "targets");
    if (targets.is_array())
      for (const json& t : targets) {
        out.targets.emplace_back();
        read_set(t, out.targets.back());
      }
    return out;
  }

  Mesh run() {
    if (!doc_.is_object()) error("glTF JSON is not an object");
    const json& asset = member(doc_, "asset");
    if (asset.is_object()) {
      std::string v = str(asset, "version", "");
      if (!v.empty() && v[0] != '2') error("unsupported glTF version '" + v + "'");
    }
    load_buffers();
    const json& scenes = member(doc_, "scenes");
    const json& nodes = member(doc_, "nodes");
    if (scenes.is_array() && !scenes.empty()) {
      int s = integer(doc_, "scene", 0);
      if (s < 0 || size_t(s) >= scenes.size()) s = 0;
      const json& roots = member(scenes[size_t(s)], "nodes");
      if (roots.is_array())
        for (const json& n : roots) visit(as_index(n, "scene node"), glm::dmat4(1.0), 0);
    } else if (nodes.is_array() && !nodes.empty()) {
      std::vector<bool> is_child(nodes.size(), false);
      for (const json& nd : nodes) {
        const json& ch = member(nd, "children");
        if (ch.is_array())
          for (const json& c : ch)
            if (c.is_number_unsigned() && c.get<uint64_t>() < is_child.size()) is_child[c.get<size_t>()] = true;
      }
      for (size_t n = 0; n < nodes.size(); ++n)
        if (!is_child[n]) visit(int(n), glm::dmat4(1.0), 0);
    } else {
      const json& meshes = member(doc_, "meshes");
      if (meshes.is_array())
        for (size_t mi = 0; mi < meshes.size(); ++mi)
          add_mesh(int(mi), glm::dmat4(1.0), "mesh " + std::to_string(mi));
    }
    if (mesh_.faces.empty()) fail(name_, "", "no faces (no triangle primitives in the scene)");
    // Every primitive's look is its image times its colour factor: one patch ("slot") per pair,
    // the first the mesh's texture and the others extra_textures; faces of a primitive without
    // an image show their face_colour.
    std::vector<std::pair<int, glm::vec3>> slots;
    std::vector<std::array<Mesh::Wrap, 2>> wraps;
    std::vector<uint16_t> slot_of_prim(prim_images_.size(), Mesh::kNoTexture);
    std::map<int, std::optional<Image>> decoded;
    for (size_t p = 0; p < prim_images_.size(); ++p) {
      const PrimLook& look = prim_images_[p];
      if (look.image < 0) continue;
      auto it = std::find(slots.begin(), slots.end(), std::make_pair(look.image, look.factor));
      if (it == slots.end()) {
        if (!decoded.count(look.image)) decoded[look.image] = decode_texture(look.image);
        if (!decoded[look.image] || slots.size() + 1 >= Mesh::kNoTexture) continue;
        slots.emplace_back(look.image, look.factor);
        wraps.push_back(look.wrap);
        it = slots.end() - 1;
      }
      slot_of_prim[p] = uint16_t(it - slots.begin());
    }
    for (size_t k = 0; k < slots.size(); ++k) {
      mesh_.texture_jpeg.push_back(jpeg_images_.count(slots[k].first) != 0);
      Image im = *decoded[slots[k].first];
      tint(im, slots[k].second);
      if (k == 0) {
        mesh_.texture = std::move(im);
        mesh_.wrap_u = wraps[0][0], mesh_.wrap_v = wraps[0][1];
      } else {
        mesh_.extra_textures.push_back(std::move(im));
        mesh_.extra_wraps.push_back(wraps[k]);
      }
    }
    if (slots.empty()) {
      mesh_.corner_uvs.clear();
    } else {
      mesh_.face_texture.resize(mesh_.faces.size());
      for (size_t f = 0; f < mesh_.faces.size(); ++f) mesh_.face_texture[f] = slot_of_prim[face_prim_[f]];
    }
    for (size_t p = 0; p < prim_images_.size(); ++p)
      if (slot_of_prim[p] == Mesh::kNoTexture) source_->prims[p].textured = false;
    mesh_.import_notes.assign(notes_.begin(), notes_.end());
    mesh_.gltf = source_;
    return std::move(mesh_);
  }

 private:
  [[noreturn]] void error(std::string reason) const { fail(name_, "", std::move(reason)); }

  // ---- JSON access that never throws on a wrong type ----
  static const json& null_json() {
    static const json n;
    return n;
  }
  static const json& member(const json& o, const char* key) {
    if (!o.is_object()) return null_json();
    auto it = o.find(key);
    return it == o.end() ? null_json() : *it;
  }
  int integer(const json& o, const char* key, int def) const {
    const json& v = member(o, key);
    if (v.is_null()) return def;
    if (!v.is_number_integer()) error(std::string("'") + key + "' is not an integer");
    int64_t x = v.get<int64_t>();
    if (x < -1 || x > std::numeric_limits<int32_t>::max()) error(std::string("'") + key + "' out of range");
    return int(x);
  }
  size_t size_value(const json& o, const char* key, size_t def) const {
    const json& v = member(o, key);
    if (v.is_null()) return def;
    if (!v.is_number_unsigned()) error(std::string("'") + key + "' is not a non-negative integer");
    uint64_t x = v.get<uint64_t>();
    if (x > (uint64_t(1) << 40)) error(std::string("'") + key + "' out of range");
    return size_t(x);
  }
  static std::string str(const json& o, const char* key, const std::string& def) {
    const json& v = member(o, key);
    return v.is_string() ? v.get<std::string>() : def;
  }
  int as_index(const json& v, const char* what) const {
    if (!v.is_number_unsigned() || v.get<uint64_t>() > uint64_t(std::numeric_limits<int32_t>::max()))
      error(std::string(what) + " is not a valid index");
    return int(v.get<uint64_t>());
  }
  const json& element(const char* array, int index, const char* what) const {
    const json& a = member(doc_, array);
    if (index < 0 || !a.is_array() || size_t(index) >= a.size())
      error(std::string(what) + " " + std::to_string(index) + " out of range");
    const json& e = a[size_t(index)];
    if (!e.is_object()) error(std::string(what) + " " + std::to_string(index) + " is not an object");
    return e;
  }
  std::vector<double> numbers(const json& o, const char* key) const {
    std::vector<double> out;
    const json& v = member(o, key);
    if (!v.is_array()) return out;
    for (const json& x : v) {
      if (!x.is_number()) error(std::string("'") + key + "' has a non-number");
      out.push_back(x.get<double>());
    }
    return out;
  }

  // ---- buffers ----
  bool load_uri(const std::string& uri, std::string& out, std::string& why) const {
    if (uri.rfind("data:", 0) == 0) {
      size_t comma = uri.find(',');
      if (comma == std::string::npos || uri.substr(0, comma).find(";base64") == std::string::npos) {
        why = "unsupported data URI";
        return false;
      }
      if (!base64_decode(std::string_view(uri).substr(comma + 1), out)) {
        why = "bad base64 in data URI";
        return false;
      }
      return true;
    }
    if (base_dir_.empty()) {
      why = "external file '" + uri + "' not read (no base directory)";
      return false;
    }
    std::filesystem::path rel(percent_decode(uri));
    std::filesystem::path full = rel.is_absolute() ? rel : std::filesystem::path(base_dir_) / rel;
    if (!read_file(full.string(), out)) {
      why = "cannot read '" + full.string() + "'";
      return false;
    }
    return true;
  }

  void load_buffers() {
    const json& bufs = member(doc_, "buffers");
    if (!bufs.is_array()) return;
    buffers_.resize(bufs.size());
    for (size_t i = 0; i < bufs.size(); ++i) {
      const json& b = bufs[i];
      size_t len = size_value(b, "byteLength", 0);
      std::string uri = str(b, "uri", "");
      std::string_view data;
      if (uri.empty()) {
        if (i != 0 || bin_.data() == nullptr)
          error("buffer " + std::to_string(i) + " has no uri and there is no GLB BIN chunk");
        data = bin_;
      } else {
        std::string why;
        owned_.emplace_back();
        if (!load_uri(uri, owned_.back(), why)) error("buffer " + std::to_string(i) + ": " + why);
        data = owned_.back();
      }
      if (data.size() < len)
        error("buffer " + std::to_string(i) + " has " + std::to_string(data.size()) +
              " bytes, byteLength says " + std::to_string(len));
      buffers_[i] = data.substr(0, len);
    }
  }

  // Bytes of a buffer view (bounds-checked) and its stride.
  std::string_view view_bytes(int bv, const std::string& label, size_t* stride = nullptr) const {
    const json& view = element("bufferViews", bv, (label + ": buffer view").c_str());
    int buffer = integer(view, "buffer", -1);
    if (buffer < 0 || size_t(buffer) >= buffers_.size())
      error(label + ": buffer " + std::to_string(buffer) + " out of range");
    std::string_view data = buffers_[size_t(buffer)];
    size_t off = size_value(view, "byteOffset", 0);
    size_t len = size_value(view, "byteLength", 0);
    if (off > data.size() || len > data.size() - off)
      error(label + ": buffer view " + std::to_string(bv) + " runs past the end of buffer " +
            std::to_string(buffer) + " (" + std::to_string(data.size()) + " bytes)");
    if (stride) *stride = size_value(view, "byteStride", 0);
    return data.substr(off, len);
  }

  // Reads an accessor as doubles (count x ncomp), bounds-checked, sparse applied.
  std::vector<double> read_accessor(int index, int want_min_comp, size_t max_count, int& ncomp,
                                    int* comp_type, const std::string& what) const {
    const std::string label = what + " accessor " + std::to_string(index);
    const json& acc = element("accessors", index, (what + " accessor").c_str());
    int ct = integer(acc, "componentType", 0);
    int cs = component_size(ct);
    ncomp = type_components(str(acc, "type", ""));
    if (cs == 0 || ncomp == 0) error(label + ": bad componentType or type");
    if (ncomp < want_min_comp) error(label + ": too few components");
    if (comp_type) *comp_type = ct;
    const bool normalized = member(acc, "normalized").is_boolean() && member(acc, "normalized").get<bool>();
    const size_t count = size_value(acc, "count", 0);
    if (count > max_count)
      error(over_limit(label + ": count " + std::to_string(count) + " is over the limit of " + std::to_string(max_count)));
    const size_t elem = size_t(cs) * size_t(ncomp);
    const int bv = integer(acc, "bufferView", -1);
    const json& sparse = member(acc, "sparse");
    // An accessor without a buffer view is zeros (plus its sparse values): its count is checked
    // against the bytes that are really there before anything is allocated, so that a few bytes
    // of JSON cannot ask for gigabytes. Zeros beyond that describe no surface anyway.
    if (bv < 0) {
      const uint64_t sc = sparse.is_object() ? size_value(sparse, "count", 0) : 0;
      const uint64_t present = std::max<uint64_t>(kZeroAccessorElements, 64 * sc);
      if (count > present)
        error(over_limit(label + ": count " + std::to_string(count) + " without a buffer view (at most " +
                         std::to_string(present) + " for the data present)"));
    }
    std::vector<double> out(count * size_t(ncomp), 0.0);
    if (bv >= 0) {
      size_t stride = 0;
      std::string_view data = view_bytes(bv, label, &stride);
      if (stride == 0) stride = elem;
      const size_t off = size_value(acc, "byteOffset", 0);
      if (count > 0) {
        uint64_t need = uint64_t(off) + uint64_t(stride) * (count - 1) + elem;
        if (off > data.size() || need > data.size())
          error(label + ": runs past the end of buffer view " + std::to_string(bv));
      }
      const auto* base = reinterpret_cast<const unsigned char*>(data.data()) + off;
      for (size_t i = 0; i < count; ++i)
        for (int k = 0; k < ncomp; ++k)
          out[i * size_t(ncomp) + size_t(k)] = read_component(base + i * stride + size_t(k) * size_t(cs), ct, normalized);
    }
    if (sparse.is_object()) {
      size_t sc = size_value(sparse, "count", 0);
      const json& si = member(sparse, "indices");
      const json& sv = member(sparse, "values");
      int ict = integer(si, "componentType", 0);
      int ics = component_size(ict);
      if (ics == 0 || ics > 4 || ict == kFloat) error(label + ": bad sparse index type");
      std::string_view ib = view_bytes(integer(si, "bufferView", -1), label + " sparse indices");
      std::string_view vb = view_bytes(integer(sv, "bufferView", -1), label + " sparse values");
      size_t io = size_value(si, "byteOffset", 0), vo = size_value(sv, "byteOffset", 0);
      if (io > ib.size() || (ib.size() - io) / size_t(ics) < sc || vo > vb.size() || (vb.size() - vo) / elem < sc)
        error(label + ": sparse data runs past its buffer view");
      const auto* ip = reinterpret_cast<const unsigned char*>(ib.data()) + io;
      const auto* vp = reinterpret_cast<const unsigned char*>(vb.data()) + vo;
      for (size_t s = 0; s < sc; ++s) {
        double t = read_component(ip + s * size_t(ics), ict, false);
        if (t < 0 || t >= double(count)) error(label + ": sparse index out of range");
        size_t i = size_t(t);
        for (int k = 0; k < ncomp; ++k)
          out[i * size_t(ncomp) + size_t(k)] = read_component(vp + s * elem + size_t(k) * size_t(cs), ct, normalized);
      }
    }
    return out;
  }

  // ---- scene graph ----
  glm::dmat4 local_matrix(const json& nd) const {
    std::vector<double> m = numbers(nd, "matrix");
    if (m.size() == 16) {
      glm::dmat4 r;
      for (int c = 0; c < 4; ++c)
        for (int k = 0; k < 4; ++k) r[c][k] = m[size_t(c * 4 + k)];
      return r;
    }
    glm::dmat4 r(1.0);
    std::vector<double> t = numbers(nd, "translation"), q = numbers(nd, "rotation"), s = numbers(nd, "scale");
    if (t.size() == 3) r = glm::translate(r, glm::dvec3(t[0], t[1], t[2]));
    if (q.size() == 4) {
      glm::dquat qq(q[3], q[0], q[1], q[2]);  // glTF stores x, y, z, w
      double len = glm::length(qq);
      if (len > 0 && std::isfinite(len)) r = r * glm::mat4_cast(qq / len);
    }
    if (s.size() == 3) r = glm::scale(r, glm::dvec3(s[0], s[1], s[2]));
    return r;
  }

  void visit(int n, const glm::dmat4& parent, int depth) {
    const json& nd = element("nodes", n, "node");
    if (depth > 256) error("node hierarchy deeper than 256");
    if (on_stack_.count(n)) error("node " + std::to_string(n) + " is its own ancestor (cycle)");
    if (++visits_ > 1000000) error("too many node instances");
    on_stack_.insert(n);
    glm::dmat4 world = parent * local_matrix(nd);
    int mesh = integer(nd, "mesh", -1);
    if (mesh >= 0) add_mesh(mesh, world, str(nd, "name", "node " + std::to_string(n)), n);
    const json& ch = member(nd, "children");
    if (ch.is_array())
      for (const json& c : ch) visit(as_index(c, "child node"), world, depth + 1);
    on_stack_.erase(n);
  }

  int base_color_image(int material, int& texcoord) const {
    Mesh::Wrap u, v;
    return base_color_image(material, texcoord, u, v);
  }

  static Mesh::Wrap wrap_mode(int gl) {
    return gl == 33071 ? Mesh::Wrap::clamp_to_edge : gl == 33648 ? Mesh::Wrap::mirrored_repeat : Mesh::Wrap::repeat;
  }

  // The material's base colour factor (linear RGBA; white without one).
  glm::vec4 base_color_factor(int material) const {
    if (material < 0) return glm::vec4(1.0f);
    std::vector<double> f = numbers(member(element("materials", material, "material"), "pbrMetallicRoughness"), "baseColorFactor");
    if (f.size() != 4) return glm::vec4(1.0f);
    glm::vec4 out;
    for (int k = 0; k < 4; ++k) out[k] = std::isfinite(f[size_t(k)]) ? float(std::clamp(f[size_t(k)], 0.0, 1.0)) : 1.0f;
    return out;
  }

  // The base colour texture's KHR_texture_transform (offset, rotation, scale) as a 2x3 affine map
  // of UVs, and its texCoord override. Identity without one.
  glm::dmat3 base_color_transform(int material, int& texcoord) const {
    glm::dmat3 m(1.0);
    if (material < 0) return m;
    const json& tex = member(member(element("materials", material, "material"), "pbrMetallicRoughness"), "baseColorTexture");
    const json& tt = member(member(tex, "extensions"), "KHR_texture_transform");
    if (!tt.is_object()) return m;
    std::vector<double> off = numbers(tt, "offset"), sc = numbers(tt, "scale");
    const json& rot = member(tt, "rotation");
    const double r = rot.is_number() ? rot.get<double>() : 0.0;
    if (member(tt, "texCoord").is_number_unsigned()) texcoord = std::max(integer(tt, "texCoord", texcoord), 0);
    // The extension's own order: translation * rotation * scale (column-major, as its GLSL).
    glm::dmat3 T(1.0), R(1.0), S(1.0);
    if (off.size() == 2) T[2] = glm::dvec3(off[0], off[1], 1.0);
    R[0] = glm::dvec3(std::cos(r), std::sin(r), 0.0);
    R[1] = glm::dvec3(-std::sin(r), std::cos(r), 0.0);
    if (sc.size() == 2) S[0][0] = sc[0], S[1][1] = sc[1];
    m = T * R * S;
    for (int c = 0; c < 3; ++c)
      for (int k = 0; k < 3; ++k)
        if (!std::isfinite(m[c][k])) return glm::dmat3(1.0);
    return m;
  }

  int base_color_image(int material, int& texcoord, Mesh::Wrap& wrap_u, Mesh::Wrap& wrap_v) const {
    texcoord = 0;
    wrap_u = wrap_v = Mesh::Wrap::repeat;
    if (material < 0) return -1;
    const json& mat = element("materials", material, "material");
    const json& tex = member(member(mat, "pbrMetallicRoughness"), "baseColorTexture");
    if (!tex.is_object()) return -1;
    int ti = integer(tex, "index", -1);
    texcoord = std::max(integer(tex, "texCoord", 0), 0);
    base_color_transform(material, texcoord);
    if (ti < 0) return -1;
    const json& t = element("textures", ti, "texture");
    if (int si = integer(t, "sampler", -1); si >= 0) {
      const json& sm = element("samplers", si, "sampler");
      wrap_u = wrap_mode(integer(sm, "wrapS", 10497));
      wrap_v = wrap_mode(integer(sm, "wrapT", 10497));
      if (integer(sm, "magFilter", 9729) == 9728) nearest_images_.insert(integer(t, "source", -1));
    }
    int src = integer(t, "source", -1);
    if (src < 0) return -1;
    element("images", src, "image");
    return src;
  }

  void add_mesh(int mi, const glm::dmat4& world, const std::string& node_label, int node = -1) {
    const json& gm = element("meshes", mi, "mesh");
    const json& prims = member(gm, "primitives");
    if (!prims.is_array()) return;
    const std::string mname = str(gm, "name", "mesh " + std::to_string(mi));
    for (size_t pi = 0; pi < prims.size(); ++pi) {
      const json& prim = prims[pi];
      const std::string what = "mesh " + std::to_string(mi) + " primitive " + std::to_string(pi);
      if (!prim.is_object()) error(what + " is not an object");
      int mode = integer(prim, "mode", 4);
      if (mode != 4 && mode != 5 && mode != 6) continue;  // points and lines carry no surface
      int texcoord = 0;
      Mesh::Wrap wrap_u, wrap_v;
      const int material = integer(prim, "material", -1);
      int image = base_color_image(material, texcoord, wrap_u, wrap_v);
      int transform_set = texcoord;
      const glm::dmat3 uv_transform = base_color_transform(material, transform_set);
      const std::string uv_name = "TEXCOORD_" + std::to_string(texcoord);
      const json& attrs = member(prim, "attributes");

      std::vector<glm::dvec3> pos;
      std::vector<glm::vec2> uv;
      std::vector<uint32_t> idx;
      bool have_idx = false;
      const json& draco_ext = member(member(prim, "extensions"), "KHR_draco_mesh_compression");
      if (!draco_ext.is_null()) {
        const json& dattrs = member(draco_ext, "attributes");
        if (!draco_ext.is_object() || !dattrs.is_object())
          error(what + ": bad KHR_draco_mesh_compression extension");
        std::string_view data = view_bytes(integer(draco_ext, "bufferView", -1), what + " (Draco)");
        std::unique_ptr<draco::Mesh> dm =
            decode_draco(reinterpret_cast<const uint8_t*>(data.data()), data.size(), name_, what);
        if (dm->num_points() > opt_.max_vertices)
          error(over_limit(what + ": more than " + std::to_string(opt_.max_vertices) + " vertices"));
        if (dm->num_faces() > opt_.max_faces)
          error(over_limit(what + ": more than " + std::to_string(opt_.max_faces) + " faces"));
        auto att_of = [&](const char* key) -> const draco::PointAttribute* {
          int id = integer(dattrs, key, -1);
          return id < 0 ? nullptr : dm->GetAttributeByUniqueId(uint32_t(id));
        };
        if (integer(dattrs, "POSITION", -1) < 0) error(what + ": Draco extension has no POSITION attribute");
        auto p3 = draco_values<3>(*dm, att_of("POSITION"), name_, what + " POSITION");
        pos.assign(p3.begin(), p3.end());
        if (integer(dattrs, uv_name.c_str(), -1) >= 0) {
          auto t2 = draco_values<2>(*dm, att_of(uv_name.c_str()), name_, what + " " + uv_name);
          uv.assign(t2.begin(), t2.end());
        }
        idx = draco_indices(*dm, name_, what);
        have_idx = true;
        mode = 4;  // Draco meshes decode to triangle lists
      } else {
        int pa = integer(attrs, "POSITION", -1);
        if (pa < 0) continue;  // nothing to draw
        int nc = 0;
        std::vector<double> raw = read_accessor(pa, 3, opt_.max_vertices, nc, nullptr, what + " POSITION");
        pos.resize(raw.size() / size_t(nc));
        for (size_t i = 0; i < pos.size(); ++i)
          pos[i] = glm::dvec3(raw[i * size_t(nc)], raw[i * size_t(nc) + 1], raw[i * size_t(nc) + 2]);
        int ta = integer(attrs, uv_name.c_str(), -1);
        if (ta >= 0) {
          std::vector<double> rawuv = read_accessor(ta, 2, opt_.max_vertices, nc, nullptr, what + " " + uv_name);
          size_t n = rawuv.size() / size_t(nc);
          if (n != pos.size()) error(what + ": " + uv_name + " count differs from POSITION count");
          uv.resize(n);
          for (size_t i = 0; i < n; ++i)
            uv[i] = glm::vec2(float(rawuv[i * size_t(nc)]), float(rawuv[i * size_t(nc) + 1]));
        }
        int ia = integer(prim, "indices", -1);
        if (ia >= 0) {
          int ct = 0;
          std::vector<double> rawi = read_accessor(ia, 1, opt_.max_faces * 3 + 2, nc, &ct, what + " indices");
          if (nc != 1) error(what + ": index accessor is not SCALAR");
          if (ct != kUByte && ct != kUShort && ct != kUInt) error(what + ": index accessor has a non-integer type");
          idx.resize(rawi.size());
          for (size_t i = 0; i < rawi.size(); ++i) {
            if (rawi[i] >= double(pos.size()))
              error(what + ": index " + std::to_string(uint64_t(rawi[i])) + " out of range (" +
                    std::to_string(pos.size()) + " vertices)");
            idx[i] = uint32_t(rawi[i]);
          }
          have_idx = true;
        }
      }
      if (!have_idx) {
        idx.resize(pos.size());
        for (size_t i = 0; i < idx.size(); ++i) idx[i] = uint32_t(i);
      }
      std::vector<glm::uvec3> tris;
      if (mode == 4) {
        for (size_t i = 0; i + 2 < idx.size(); i += 3) tris.emplace_back(idx[i], idx[i + 1], idx[i + 2]);
      } else if (mode == 5) {  // strip: glTF's p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}
        for (size_t i = 0; i + 2 < idx.size(); ++i) {
          if (i % 2 == 0)
            tris.emplace_back(idx[i], idx[i + 1], idx[i + 2]);
          else
            tris.emplace_back(idx[i], idx[i + 2], idx[i + 1]);
        }
      } else {  // fan: p_i = {v_{i+1}, v_{i+2}, v_0}
        for (size_t i = 1; i + 1 < idx.size(); ++i) tris.emplace_back(idx[i], idx[i + 1], idx[0]);
      }
      if (tris.empty()) continue;
      if (mesh_.faces.size() + tris.size() > opt_.max_faces)
        error(over_limit("more than " + std::to_string(opt_.max_faces) + " faces"));
      if (mesh_.positions.size() + pos.size() > opt_.max_vertices)
        error(over_limit("more than " + std::to_string(opt_.max_vertices) + " vertices"));

      const bool flip = glm::determinant(world) < 0;  // mirrored instance: keep outward winding
      const uint32_t base = uint32_t(mesh_.positions.size());
      for (const glm::dvec3& p : pos) mesh_.positions.push_back(glm::vec3(world * glm::dvec4(p, 1.0)));
      const uint32_t group = uint32_t(mesh_.group_names.size());
      mesh_.group_names.push_back(node_label + "/" + mname + "#" + std::to_string(pi));
      // A primitive without the UVs its texture asks for shows its material's colour factor;
      // the others keep their images.
      if (image >= 0 && (uv.empty() || uv.size() != pos.size())) {
        notes_.insert("a primitive without the UV set its base colour texture uses shows its colour factor");
        image = -1;
      }
      if (image >= 0 && uv_transform != glm::dmat3(1.0))
        for (glm::vec2& c : uv) c = glm::vec2(glm::dvec2(uv_transform * glm::dvec3(glm::dvec2(c), 1.0)));
      const glm::vec4 factor = base_color_factor(material);
      prim_images_.push_back({image, {wrap_u, wrap_v}, glm::vec3(factor)});
      face_prim_.insert(face_prim_.end(), tris.size(), uint32_t(prim_images_.size() - 1));
      GltfSource::Primitive sp;
      sp.node = node, sp.mesh = mi, sp.prim = int(pi), sp.material = material;
      sp.first_face = uint32_t(mesh_.faces.size()), sp.face_count = uint32_t(tris.size());
      sp.first_vertex = base, sp.vertex_count = uint32_t(pos.size());
      sp.flipped = flip, sp.textured = image >= 0;
      sp.world = glm::mat4(world);
      source_->prims.push_back(sp);
      const Rgba8 colour = linear_to_srgb8(factor);
      for (glm::uvec3 t : tris) {
        if (flip) std::swap(t.y, t.z);
        mesh_.faces.emplace_back(t.x + base, t.y + base, t.z + base);
        mesh_.face_group.push_back(group);
        mesh_.face_colour.push_back(colour);
        for (int k = 0; k < 3; ++k) mesh_.corner_uvs.push_back(image >= 0 ? uv[t[k]] : glm::vec2(0.0f));
      }
      note_unshown(prim, material);
    }
  }

  // What painting does not change of a primitive and its material (the lit view shows it, the
  // export keeps it).
  void note_unshown(const json& prim, int material) {
    const json& attrs = member(prim, "attributes");
    if (attrs.is_object() && attrs.contains("COLOR_0"))
      notes_.insert("vertex colours (COLOR_0): shown in the lit view and kept in the export; they tint the paint");
    if (member(prim, "targets").is_array()) notes_.insert("morph targets: kept in the export, painted in the rest pose");
    if (attrs.is_object() && attrs.contains("JOINTS_0")) notes_.insert("skins: kept in the export, painted in the bind pose");
    if (material < 0) return;
    const json& mat = element("materials", material, "material");
    const json& pbr = member(mat, "pbrMetallicRoughness");
    if (member(mat, "normalTexture").is_object()) notes_.insert("normal maps: shown in the lit view and kept in the export; paint is colour only");
    if (member(pbr, "metallicRoughnessTexture").is_object() || member(mat, "occlusionTexture").is_object())
      notes_.insert("metallic-roughness and occlusion maps: shown in the lit view and kept in the export; paint is colour only");
    if (member(mat, "emissiveTexture").is_object() || !numbers(mat, "emissiveFactor").empty())
      notes_.insert("emission: shown in the lit view and kept in the export; paint is colour only");
    if (str(mat, "alphaMode", "OPAQUE") != "OPAQUE")
      notes_.insert("transparency (alphaMode " + str(mat, "alphaMode", "") + "): kept in the export, painted opaque");
  }

  static uint8_t to_srgb8(float linear) {
    const float c = std::clamp(linear, 0.0f, 1.0f);
    const float s = c <= 0.0031308f ? 12.92f * c : 1.055f * std::pow(c, 1.0f / 2.4f) - 0.055f;
    return uint8_t(std::lround(std::clamp(s, 0.0f, 1.0f) * 255.0f));
  }
  static Rgba8 linear_to_srgb8(glm::vec4 f) { return Rgba8{to_srgb8(f.r), to_srgb8(f.g), to_srgb8(f.b), 255}; }
  // An sRGB texel times a linear factor, back in sRGB (as a viewer's shader multiplies them).
  static void tint(Image& im, glm::vec3 factor) {
    if (factor == glm::vec3(1.0f)) return;
    uint8_t lut[3][256];
    for (int c = 0; c < 3; ++c)
      for (int v = 0; v < 256; ++v) {
        const float s = float(v) / 255.0f;
        const float l = s <= 0.04045f ? s / 12.92f : std::pow((s + 0.055f) / 1.055f, 2.4f);
        lut[c][v] = to_srgb8(l * factor[c]);
      }
    for (Rgba8& p : im.pixels) p.r = lut[0][p.r], p.g = lut[1][p.g], p.b = lut[2][p.b];
  }

  // The base-colour image (PNG or JPEG, in a buffer view, a data URI or a file beside the model).
  // One that cannot be read or decoded leaves its primitives with their colour factor.
  std::optional<Image> decode_texture(int image) {
    const json& img = element("images", image, "image");
    std::string owned;
    std::string_view bytes;
    int bv = integer(img, "bufferView", -1);
    if (bv >= 0) {
      bytes = view_bytes(bv, "image " + std::to_string(image));
    } else {
      std::string uri = str(img, "uri", ""), why;
      if (uri.empty() || !load_uri(uri, owned, why)) return std::nullopt;
      bytes = owned;
    }
    Image decoded;
    std::string why;
    if (bytes.size() >= 3 && uint8_t(bytes[0]) == 0xFF && uint8_t(bytes[1]) == 0xD8 && uint8_t(bytes[2]) == 0xFF)
      jpeg_images_.insert(image);
    // The pixel budget is the file's: every image decoded so far counts against it.
    if (!decode_image(bytes, decoded, why, opt_.max_texture_pixels - std::min(opt_.max_texture_pixels, texture_pixels_), name_))
      return std::nullopt;
    texture_pixels_ += uint64_t(decoded.width) * uint64_t(decoded.height);
    if (nearest_images_.count(image)) return magnify_nearest(decoded);
    return decoded;
  }

  // A sampler whose magFilter is NEAREST shows texels as sharp blocks (pixel art); every patch
  // of the document, live and exported, is sampled bilinear. The image is enlarged by a whole
  // factor, each texel repeated (blocks of k x k, up to 16 and at most 2048 texels a side), so that
  // bilinear sampling shows the same blocks: blurred over one k-th of a block at its edges
  // instead of across it. The texture's density (its detail, kept like painted detail) is the
  // enlarged one. UVs are unchanged: they are normalised.
  static Image magnify_nearest(const Image& im) {
    const int side = std::max(im.width, im.height);
    int k = 1;
    while (k < 16 && side * k * 2 <= 2048) k *= 2;
    if (k == 1) return im;
    Image out(im.width * k, im.height * k);
    for (int y = 0; y < out.height; ++y)
      for (int x = 0; x < out.width; ++x) out.at(x, y) = im.at(x / k, y / k);
    return out;
  }

  const json& doc_;
  std::string_view bin_;
  const std::string& name_;
  const std::string& base_dir_;
  const LoadOptions& opt_;
  std::vector<std::string_view> buffers_;
  std::list<std::string> owned_;
  Mesh mesh_;
  std::unordered_set<int> on_stack_;
  mutable std::unordered_set<int> nearest_images_;
  std::unordered_set<int> jpeg_images_;  // images the file holds as JPEG  // images a NEAREST-magnifying sampler reads
  uint64_t texture_pixels_ = 0;                      // decoded so far (LoadOptions::max_texture_pixels)
  // Elements an accessor without a buffer view (all zeros) may have, beyond 64 per sparse value.
  static constexpr uint64_t kZeroAccessorElements = 65536;
  size_t visits_ = 0;
  struct PrimLook {
    int image = -1;  // its base colour image, -1 for none
    std::array<Mesh::Wrap, 2> wrap{};
    glm::vec3 factor{1.0f};  // the material's base colour factor (linear)
  };
  std::vector<PrimLook> prim_images_;  // per primitive added
  std::shared_ptr<GltfSource> source_ = std::make_shared<GltfSource>();
  std::set<std::string> notes_;
  std::vector<uint32_t> face_prim_;                                    // per face: its primitive
};

// "line N" for a .gltf, "byte N" (file offset) for a GLB's JSON chunk.
std::string json_position(std::string_view text, size_t byte, bool binary) {
  if (binary) return byte_pos(20 + byte);
  size_t line = 1;
  for (size_t i = 0; i < byte && i < text.size(); ++i)
    if (text[i] == '\n') ++line;
  return "line " + std::to_string(line);
}

}  // namespace

namespace meshio_detail {

Mesh load_gltf(std::string_view bytes, const std::string& name, const std::string& base_dir,
               const LoadOptions& opt, bool binary) {
  std::string_view text = bytes, bin;
  if (binary) split_glb(bytes, name, text, bin);
  json doc;
  try {
    doc = json::parse(text.begin(), text.end());
  } catch (const json::parse_error& e) {
    std::string what = e.what();
    size_t p = what.find("] ");
    fail(name, json_position(text, e.byte > 0 ? e.byte - 1 : 0, binary),
         "invalid glTF JSON: " + (p == std::string::npos ? what : what.substr(p + 2)));
  }
  GltfReader reader(doc, bin, name, base_dir, opt);
  reader.keep_source(bytes, binary);
  return reader.run();
}

Mesh load_drc(std::string_view bytes, const std::string& name, const LoadOptions& opt) {
  std::unique_ptr<draco::Mesh> dm =
      decode_draco(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), name, "Draco");
  if (dm->num_points() > opt.max_vertices)
    fail(name, "", over_limit("more than " + std::to_string(opt.max_vertices) + " vertices"));
  if (dm->num_faces() > opt.max_faces)
    fail(name, "", over_limit("more than " + std::to_string(opt.max_faces) + " faces"));
  Mesh m;
  const draco::PointAttribute* pa = dm->GetNamedAttribute(draco::GeometryAttribute::POSITION);
  if (!pa) fail(name, "", "Draco mesh has no POSITION attribute");
  auto p3 = draco_values<3>(*dm, pa, name, "Draco POSITION");
  m.positions.assign(p3.begin(), p3.end());
  std::vector<uint32_t> idx = draco_indices(*dm, name, "Draco");
  m.faces.resize(idx.size() / 3);
  for (size_t f = 0; f < m.faces.size(); ++f) m.faces[f] = glm::uvec3(idx[f * 3], idx[f * 3 + 1], idx[f * 3 + 2]);
  m.face_group.assign(m.faces.size(), 0);
  m.group_names = {"default"};
  return m;
}

}  // namespace meshio_detail

struct GltfFile::Impl {
  std::string name, base_dir;
  std::shared_ptr<const std::string> bytes;
  nlohmann::json doc;
  LoadOptions opt;
  std::unique_ptr<GltfReader> reader;
};

GltfFile::GltfFile() : impl_(std::make_unique<Impl>()) {}
GltfFile::~GltfFile() = default;

Result<std::shared_ptr<GltfFile>> GltfFile::open(const GltfSource& source) {
  std::shared_ptr<GltfFile> f(new GltfFile());
  Impl& m = *f->impl_;
  m.name = source.name, m.base_dir = source.base_dir, m.bytes = source.bytes;
  if (!m.bytes) return Error{"export_failed", source.name + ": the file's bytes were not kept"};
  // The file was read once under the server's limits: reading it again is not bounded by the
  // defaults (a store's restore reads with wider ones).
  m.opt.max_vertices = m.opt.max_faces = size_t(1) << 28;
  m.opt.max_texture_pixels = uint64_t(1) << 28;
  try {
    std::string_view text = *m.bytes, bin;
    if (source.binary) split_glb(*m.bytes, m.name, text, bin);
    m.doc = nlohmann::json::parse(text.begin(), text.end());
    m.reader = std::make_unique<GltfReader>(m.doc, bin, m.name, m.base_dir, m.opt);
    m.reader->open_buffers();
  } catch (const MeshError& e) {
    return Error{"export_failed", e.message()};
  } catch (const std::exception& e) {
    return Error{"export_failed", source.name + ": " + e.what()};
  }
  return f;
}

const nlohmann::json& GltfFile::json() const { return impl_->doc; }
size_t GltfFile::buffer_count() const { return impl_->reader->buffers().size(); }
std::string_view GltfFile::buffer(size_t i) const { return impl_->reader->buffers().at(i); }
std::string_view GltfFile::view(int bv) const {
  try {
    return impl_->reader->view_or_empty(bv);
  } catch (const MeshError&) {
    return {};
  }
}

std::string GltfFile::image_bytes(int image) const {
  try {
    return impl_->reader->image_bytes(image);
  } catch (const std::exception&) {
    return {};
  }
}

Result<GltfPrimitiveData> GltfFile::primitive(int mesh, int prim) const {
  try {
    return impl_->reader->read_primitive(mesh, prim);
  } catch (const MeshError& e) {
    return Error{"export_failed", e.message()};
  } catch (const std::exception& e) {
    return Error{"export_failed", impl_->name + ": " + e.what()};
  }
}

}  // namespace chameleon
