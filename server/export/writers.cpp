// GLB (written by hand: header, JSON chunk, BIN chunk), OBJ + MTL + PNG, zip, and atomic file writes.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <unordered_map>

#include <draco/compression/encode.h>
#include <draco/mesh/triangle_soup_mesh_builder.h>
#include <nlohmann/json.hpp>
#include <zlib.h>

#include "export.h"
#include "glb.h"
#include "png_codec.h"

namespace chameleon {

namespace {

// Per-corner normals: area-weighted face normals of the faces around a welded vertex whose
// normal is within 30 degrees of this face's; a degenerate face borrows its neighbours'.
std::vector<glm::vec3> corner_normals(const Mesh& m) {
  const size_t nf = m.faces.size();
  std::vector<glm::vec3> fn(nf);  // area-weighted (length = 2 * area)
  for (size_t f = 0; f < nf; ++f) {
    const glm::uvec3& t = m.faces[f];
    fn[f] = glm::cross(m.positions[t[1]] - m.positions[t[0]], m.positions[t[2]] - m.positions[t[0]]);
    if (!std::isfinite(fn[f].x + fn[f].y + fn[f].z)) fn[f] = glm::vec3(0.0f);
  }
  // Weld by exact position.
  struct Hash {
    size_t operator()(const glm::vec3& p) const {
      uint32_t b[3];
      std::memcpy(b, &p, sizeof b);
      return (size_t(b[0]) * 73856093u) ^ (size_t(b[1]) * 19349663u) ^ (size_t(b[2]) * 83492791u);
    }
  };
  std::unordered_map<glm::vec3, uint32_t, Hash> weld;
  std::vector<uint32_t> wid(m.positions.size());
  for (size_t v = 0; v < m.positions.size(); ++v) {
    glm::vec3 p = m.positions[v] + glm::vec3(0.0f);  // -0 -> +0
    wid[v] = weld.emplace(p, uint32_t(weld.size())).first->second;
  }
  std::vector<std::vector<uint32_t>> around(weld.size());
  for (size_t f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) around[wid[m.faces[f][k]]].push_back(uint32_t(f));
  const float cos_limit = std::cos(glm::radians(30.0f));
  std::vector<glm::vec3> out(nf * 3);
  for (size_t f = 0; f < nf; ++f) {
    float lf = glm::length(fn[f]);
    glm::vec3 nf_unit = lf > 0 ? fn[f] / lf : glm::vec3(0.0f);
    for (int k = 0; k < 3; ++k) {
      glm::vec3 sum(0.0f), any(0.0f);
      for (uint32_t o : around[wid[m.faces[f][k]]]) {
        float lo = glm::length(fn[o]);
        if (lo <= 0) continue;
        any += fn[o];
        if (lf > 0 && glm::dot(nf_unit, fn[o] / lo) >= cos_limit) sum += fn[o];
      }
      glm::vec3 n = lf > 0 ? sum : any;
      float ln = glm::length(n);
      out[f * 3 + size_t(k)] = ln > 1e-30f && std::isfinite(ln) ? n / ln : (lf > 0 ? nf_unit : glm::vec3(0, 0, 1));
    }
  }
  return out;
}

// Corners welded into vertices: equal position, normal and UV (compared bit for bit, so the
// export looks exactly as unwelded) become one vertex.
struct Welded {
  std::vector<glm::vec3> pos, nrm;
  std::vector<glm::vec2> uv;
  std::vector<uint32_t> index;  // per corner
};
Welded weld_corners(const std::vector<glm::vec3>& pos, const std::vector<glm::vec3>& nrm,
                    const std::vector<glm::vec2>& uv) {
  struct Key {
    uint32_t b[8];
    bool operator==(const Key& o) const { return std::memcmp(b, o.b, sizeof b) == 0; }
  };
  struct KeyHash {
    size_t operator()(const Key& k) const {
      uint64_t h = 0xcbf29ce484222325ull;
      for (uint32_t v : k.b) h = (h ^ v) * 0x100000001b3ull;
      return size_t(h);
    }
  };
  Welded w;
  std::unordered_map<Key, uint32_t, KeyHash> seen;
  seen.reserve(pos.size());
  w.index.resize(pos.size());
  for (size_t c = 0; c < pos.size(); ++c) {
    Key k;
    const glm::vec3 p = pos[c] + glm::vec3(0.0f), n = nrm[c] + glm::vec3(0.0f);  // -0 -> +0
    const glm::vec2 t = uv[c] + glm::vec2(0.0f);
    std::memcpy(k.b, &p, 12);
    std::memcpy(k.b + 3, &n, 12);
    std::memcpy(k.b + 6, &t, 8);
    auto [it, fresh] = seen.try_emplace(k, uint32_t(w.pos.size()));
    if (fresh) {
      w.pos.push_back(pos[c]);
      w.nrm.push_back(nrm[c]);
      w.uv.push_back(uv[c]);
    }
    w.index[c] = it->second;
  }
  return w;
}

// Indices of distinct values (bit for bit) in first-seen order, and each item's index.
template <class V>
std::vector<uint32_t> dedupe(const std::vector<V>& v, std::vector<V>& unique) {
  struct Hash {
    size_t operator()(const V& x) const {
      uint64_t h = 0xcbf29ce484222325ull;
      const auto* p = reinterpret_cast<const unsigned char*>(&x);
      for (size_t i = 0; i < sizeof(V); ++i) h = (h ^ p[i]) * 0x100000001b3ull;
      return size_t(h);
    }
  };
  struct Eq {
    bool operator()(const V& a, const V& b) const { return std::memcmp(&a, &b, sizeof(V)) == 0; }
  };
  std::unordered_map<V, uint32_t, Hash, Eq> seen;
  std::vector<uint32_t> idx(v.size());
  for (size_t i = 0; i < v.size(); ++i) {
    auto [it, fresh] = seen.try_emplace(v[i], uint32_t(unique.size()));
    if (fresh) unique.push_back(v[i]);
    idx[i] = it->second;
  }
  return idx;
}

template <class T>
void append(std::vector<unsigned char>& buf, const T* data, size_t count) {
  const auto* p = reinterpret_cast<const unsigned char*>(data);
  buf.insert(buf.end(), p, p + count * sizeof(T));
}

void pad4(std::vector<unsigned char>& buf) {
  while (buf.size() % 4) buf.push_back(0);
}

std::string lower_ext(const std::string& path) {
  std::string e = std::filesystem::path(path).extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return e;
}

std::string temp_name(const std::string& path) {
  static std::atomic<uint64_t> counter{0};
  return path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
}

std::optional<std::string> write_temp(const std::string& tmp, const std::string& bytes) {
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) return "cannot create " + tmp + ": " + std::strerror(errno);
  size_t done = 0;
  while (done < bytes.size()) {
    ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      std::string e = "cannot write " + tmp + ": " + std::strerror(errno);
      ::close(fd);
      ::unlink(tmp.c_str());
      return e;
    }
    done += size_t(n);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    std::string e = "cannot flush " + tmp + ": " + std::strerror(errno);
    ::unlink(tmp.c_str());
    return e;
  }
  return std::nullopt;
}

void fsync_dir(const std::string& path) {
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

// Writes every (path, bytes) to temporaries, then renames them all; on failure removes what it
// made (files already renamed are removed too, so a partial set is never left).
std::optional<std::string> write_all_atomic(const std::vector<std::pair<std::string, std::string>>& files) {
  std::vector<std::string> temps;
  for (const auto& [path, bytes] : files) {
    std::string tmp = temp_name(path);
    if (auto e = write_temp(tmp, bytes)) {
      for (const auto& t : temps) ::unlink(t.c_str());
      return e;
    }
    temps.push_back(tmp);
  }
  for (size_t i = 0; i < files.size(); ++i) {
    if (::rename(temps[i].c_str(), files[i].first.c_str()) != 0) {
      std::string e = "cannot rename to " + files[i].first + ": " + std::strerror(errno);
      for (size_t j = 0; j < files.size(); ++j) {
        if (j < i) ::unlink(files[j].first.c_str());
        else ::unlink(temps[j].c_str());
      }
      return e;
    }
  }
  for (const auto& f : files) fsync_dir(f.first);
  return std::nullopt;
}

}  // namespace

std::string encode_glb(const ExportInput& in, const Atlas& atlas, const ExportOptions& opts) {
  // Written by hand (nlohmann::json for the JSON chunk), not through tinygltf: Debian's
  // libdraco.so exports its own embedded tinygltf with different struct layouts, and depending on
  // link order calls could bind to it.
  using nlohmann::json;
  constexpr int kFloat = 5126, kUShort = 5123, kUInt = 5125;
  constexpr int kArrayBuffer = 34962, kElementArrayBuffer = 34963;
  const Mesh& m = *in.mesh;
  const size_t nf = m.faces.size();
  if (atlas.uvs.size() != nf) return {};
  std::vector<glm::vec3> pos(nf * 3);
  for (size_t f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) pos[f * 3 + size_t(k)] = m.positions[m.faces[f][k]];
  std::vector<glm::vec3> nrm = corner_normals(m);
  std::vector<glm::vec2> uv(nf * 3);
  for (size_t f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) uv[f * 3 + size_t(k)] = atlas.uvs[f][size_t(k)];
  // Indexed: corners with the same position, normal and UV (bit for bit) share one vertex.
  const Welded w = weld_corners(pos, nrm, uv);
  glm::vec3 lo(std::numeric_limits<float>::max()), hi(-std::numeric_limits<float>::max());
  for (const glm::vec3& p : pos) { lo = glm::min(lo, p); hi = glm::max(hi, p); }
  const std::string png = encode_png(atlas.image, opts.png_level);
  if (png.empty()) return {};

  std::vector<unsigned char> bin;
  json views = json::array(), accessors = json::array();
  // A bufferView over bytes appended to the BIN chunk (4-byte aligned); stride and target only
  // for vertex attributes.
  auto view = [&](const void* data, size_t bytes, int stride, int target) {
    pad4(bin);
    json v = {{"buffer", 0}, {"byteOffset", bin.size()}, {"byteLength", bytes}};
    if (stride > 0) v["byteStride"] = stride;
    if (target > 0) v["target"] = target;
    append(bin, static_cast<const unsigned char*>(data), bytes);
    views.push_back(std::move(v));
    return int(views.size() - 1);
  };
  auto accessor = [&](int bv, int component, size_t count, const char* type) {
    json a = {{"componentType", component}, {"count", count}, {"type", type}};
    if (bv >= 0) {
      a["bufferView"] = bv;
      a["byteOffset"] = 0;
    }
    accessors.push_back(std::move(a));
    return int(accessors.size() - 1);
  };
  const json pmin = {double(lo.x), double(lo.y), double(lo.z)}, pmax = {double(hi.x), double(hi.y), double(hi.z)};
  json prim = {{"mode", 4}, {"material", 0}, {"attributes", json::object()}};
  json root = {{"asset", {{"version", "2.0"}, {"generator", "Chameleon export"}}}};
  if (!opts.draco) {
    const size_t nv = w.pos.size();
    int a = accessor(view(w.pos.data(), nv * 12, 12, kArrayBuffer), kFloat, nv, "VEC3");
    accessors[size_t(a)]["min"] = pmin;
    accessors[size_t(a)]["max"] = pmax;
    prim["attributes"]["POSITION"] = a;
    prim["attributes"]["NORMAL"] = accessor(view(w.nrm.data(), nv * 12, 12, kArrayBuffer), kFloat, nv, "VEC3");
    prim["attributes"]["TEXCOORD_0"] = accessor(view(w.uv.data(), nv * 8, 8, kArrayBuffer), kFloat, nv, "VEC2");
    if (nv < 65536) {
      std::vector<uint16_t> idx(w.index.begin(), w.index.end());
      prim["indices"] = accessor(view(idx.data(), idx.size() * 2, 0, kElementArrayBuffer), kUShort, idx.size(), "SCALAR");
    } else {
      prim["indices"] = accessor(view(w.index.data(), w.index.size() * 4, 0, kElementArrayBuffer), kUInt, w.index.size(), "SCALAR");
    }
  } else {
    // KHR_draco_mesh_compression: the attributes live in one Draco bufferView; the accessors keep
    // count, type and (for POSITION) min/max, without a bufferView of their own.
    draco::TriangleSoupMeshBuilder b;
    b.Start(int(nf));
    const int pa = b.AddAttribute(draco::GeometryAttribute::POSITION, 3, draco::DT_FLOAT32);
    const int na = b.AddAttribute(draco::GeometryAttribute::NORMAL, 3, draco::DT_FLOAT32);
    const int ta = b.AddAttribute(draco::GeometryAttribute::TEX_COORD, 2, draco::DT_FLOAT32);
    for (size_t f = 0; f < nf; ++f) {
      draco::FaceIndex fi(static_cast<uint32_t>(f));
      b.SetAttributeValuesForFace(pa, fi, &pos[f * 3], &pos[f * 3 + 1], &pos[f * 3 + 2]);
      b.SetAttributeValuesForFace(na, fi, &nrm[f * 3], &nrm[f * 3 + 1], &nrm[f * 3 + 2]);
      b.SetAttributeValuesForFace(ta, fi, &uv[f * 3], &uv[f * 3 + 1], &uv[f * 3 + 2]);
    }
    std::unique_ptr<draco::Mesh> dm = b.Finalize();
    draco::Encoder enc;
    enc.SetAttributeQuantization(draco::GeometryAttribute::POSITION, 16);
    enc.SetAttributeQuantization(draco::GeometryAttribute::NORMAL, 12);
    // 16 bits over [0,1]: 1/16 texel on a 4096 atlas.
    enc.SetAttributeQuantization(draco::GeometryAttribute::TEX_COORD, 16);
    enc.SetSpeedOptions(5, 5);
    draco::EncoderBuffer eb;
    if (!dm || !enc.EncodeMeshToBuffer(*dm, &eb).ok()) return {};
    const int dv = view(eb.data(), eb.size(), 0, 0);
    const size_t np = dm->num_points();
    int a = accessor(-1, kFloat, np, "VEC3");
    accessors[size_t(a)]["min"] = pmin;
    accessors[size_t(a)]["max"] = pmax;
    prim["attributes"]["POSITION"] = a;
    prim["attributes"]["NORMAL"] = accessor(-1, kFloat, np, "VEC3");
    prim["attributes"]["TEXCOORD_0"] = accessor(-1, kFloat, np, "VEC2");
    prim["indices"] = accessor(-1, np < 65536 ? kUShort : kUInt, size_t(dm->num_faces()) * 3, "SCALAR");
    prim["extensions"]["KHR_draco_mesh_compression"] = {
        {"bufferView", dv},
        {"attributes",
         {{"POSITION", int(dm->attribute(pa)->unique_id())},
          {"NORMAL", int(dm->attribute(na)->unique_id())},
          {"TEXCOORD_0", int(dm->attribute(ta)->unique_id())}}}};
    root["extensionsUsed"] = json::array({"KHR_draco_mesh_compression"});
    root["extensionsRequired"] = json::array({"KHR_draco_mesh_compression"});
  }
  const int png_view = view(png.data(), png.size(), 0, 0);
  // Painted material channels: a metallic-roughness and an emissive texture in the atlas's
  // layout, over the painted look's own (fully rough, no metal, no emission).
  std::string surface_png, emission_png;
  if (!atlas.channels[kSurface].empty())
    surface_png = encode_png(bake_surface(atlas.channels[kSurface], 1.0f, 0.0f), opts.png_level);
  if (!atlas.channels[kEmission].empty())
    emission_png = encode_png(bake_emission(atlas.channels[kEmission], glm::vec3(0.0f)), opts.png_level);
  const int surface_view = surface_png.empty() ? -1 : view(surface_png.data(), surface_png.size(), 0, 0);
  const int emission_view = emission_png.empty() ? -1 : view(emission_png.data(), emission_png.size(), 0, 0);
  const size_t bin_length = bin.size();
  pad4(bin);  // the BIN chunk is padded with zeros

  root["buffers"] = json::array({{{"byteLength", bin_length}}});
  root["bufferViews"] = std::move(views);
  root["accessors"] = std::move(accessors);
  root["images"] = json::array({{{"bufferView", png_view}, {"mimeType", "image/png"}}});
  // No mipmaps: the atlas packs unrelated patches edge to edge, and a viewer's mip levels
  // would average them together (seams that bleed when zoomed out); the live document samples
  // without mipmaps too, so this keeps the export looking as it did while painting.
  root["samplers"] = json::array({{{"magFilter", 9729},     // LINEAR
                                   {"minFilter", 9729},     // LINEAR (no mipmaps)
                                   {"wrapS", 33071},        // CLAMP_TO_EDGE
                                   {"wrapT", 33071}}});
  root["textures"] = json::array({{{"source", 0}, {"sampler", 0}}});
  // A painted look: no metal, fully rough (unless painted otherwise).
  json material = {{"name", "painted"},
                   {"pbrMetallicRoughness", {{"baseColorTexture", {{"index", 0}}}, {"metallicFactor", 0.0}, {"roughnessFactor", 1.0}}},
                   {"doubleSided", true}};
  auto add_texture = [&](int view_index) {
    root["images"].push_back({{"bufferView", view_index}, {"mimeType", "image/png"}});
    root["textures"].push_back({{"source", int(root["images"].size()) - 1}, {"sampler", 0}});
    return int(root["textures"].size()) - 1;
  };
  if (surface_view >= 0) {
    material["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {{"index", add_texture(surface_view)}};
    material["pbrMetallicRoughness"]["metallicFactor"] = 1.0;
  }
  if (emission_view >= 0) {
    material["emissiveTexture"] = {{"index", add_texture(emission_view)}};
    material["emissiveFactor"] = json::array({1.0, 1.0, 1.0});
    material["extensions"]["KHR_materials_emissive_strength"] = {{"emissiveStrength", double(kEmissionRange)}};
    if (!root.contains("extensionsUsed")) root["extensionsUsed"] = json::array();
    root["extensionsUsed"].push_back("KHR_materials_emissive_strength");
  }
  root["materials"] = json::array({std::move(material)});
  root["meshes"] = json::array({{{"name", "painted"}, {"primitives", json::array({std::move(prim)})}}});
  root["nodes"] = json::array({{{"mesh", 0}}});
  root["scenes"] = json::array({{{"nodes", json::array({0})}}});
  root["scene"] = 0;

  return glb_container(root.dump(), std::string_view(reinterpret_cast<const char*>(bin.data()), bin.size()));
}

ObjFiles encode_obj(const ExportInput& in, const Atlas& atlas, const std::string& basename,
                    const ExportOptions& opts) {
  const Mesh& m = *in.mesh;
  const size_t nf = m.faces.size();
  std::vector<glm::vec3> nrm = corner_normals(m);
  ObjFiles out;
  std::string& s = out.obj;
  s.reserve(nf * 120);
  char line[160];
  s += "# Chameleon export\nmtllib " + basename + ".mtl\no painted\n";
  for (const glm::vec3& p : m.positions) {
    std::snprintf(line, sizeof line, "v %.9g %.9g %.9g\n", p.x, p.y, p.z);
    s += line;
  }
  // One vt per distinct UV and one vn per distinct normal (corners share them, as they share v).
  std::vector<glm::vec2> corner_uv(nf * 3), vts;
  for (size_t f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) corner_uv[f * 3 + size_t(k)] = atlas.uvs[f][size_t(k)] + glm::vec2(0.0f);
  for (glm::vec3& n : nrm) n += glm::vec3(0.0f);
  std::vector<glm::vec3> vns;
  const std::vector<uint32_t> ti = dedupe(corner_uv, vts), ni = dedupe(nrm, vns);
  for (const glm::vec2& t : vts) {
    std::snprintf(line, sizeof line, "vt %.9g %.9g\n", t.x, 1.0 - double(t.y));
    s += line;
  }
  for (const glm::vec3& n : vns) {
    std::snprintf(line, sizeof line, "vn %.7g %.7g %.7g\n", n.x, n.y, n.z);
    s += line;
  }
  s += "usemtl painted\ns off\n";
  for (size_t f = 0; f < nf; ++f) {
    const size_t c = f * 3;
    std::snprintf(line, sizeof line, "f %u/%u/%u %u/%u/%u %u/%u/%u\n", m.faces[f][0] + 1, ti[c] + 1, ni[c] + 1,
                  m.faces[f][1] + 1, ti[c + 1] + 1, ni[c + 1] + 1, m.faces[f][2] + 1, ti[c + 2] + 1, ni[c + 2] + 1);
    s += line;
  }
  out.mtl = "# Chameleon export\nnewmtl painted\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd " + basename +
            ".png\n";  // no "-clamp on": three.js's MTLLoader reads options as the file name, and the atlas's UVs stay inside it
  out.png = encode_png(atlas.image, opts.png_level);
  // Painted material (the PBR extension of MTL, read by Blender's OBJ importer): roughness and
  // metalness over the painted look's own (rough 1, metal 0), and emission with its strength in Ke.
  if (!atlas.channels[kSurface].empty()) {
    const Image mr = bake_surface(atlas.channels[kSurface], 1.0f, 0.0f);
    Image rough(mr.width, mr.height), metal(mr.width, mr.height);
    for (size_t i = 0; i < mr.pixels.size(); ++i) {
      const uint8_t r = mr.pixels[i].g, mt = mr.pixels[i].b;
      rough.pixels[i] = Rgba8{r, r, r, 255};
      metal.pixels[i] = Rgba8{mt, mt, mt, 255};
    }
    out.maps.push_back({basename + "_roughness.png", encode_png(rough, opts.png_level)});
    out.maps.push_back({basename + "_metallic.png", encode_png(metal, opts.png_level)});
    out.mtl += "Pr 1\nPm 1\nmap_Pr " + basename + "_roughness.png\nmap_Pm " + basename + "_metallic.png\n";
  }
  if (!atlas.channels[kEmission].empty()) {
    out.maps.push_back({basename + "_emission.png", encode_png(bake_emission(atlas.channels[kEmission], glm::vec3(0.0f)), opts.png_level)});
    char ke[64];
    std::snprintf(ke, sizeof ke, "Ke %g %g %g\n", double(kEmissionRange), double(kEmissionRange), double(kEmissionRange));
    out.mtl += std::string(ke) + "map_Ke " + basename + "_emission.png\n";
  }
  return out;
}

uint32_t crc32(const std::string& bytes) {
  static uint32_t table[256];
  static bool init = [] {
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      table[i] = c;
    }
    return true;
  }();
  (void)init;
  uint32_t c = 0xFFFFFFFFu;
  for (unsigned char b : bytes) c = table[(c ^ b) & 0xFF] ^ (c >> 8);
  return c ^ 0xFFFFFFFFu;
}

namespace {
// Raw deflate (RFC 1951) of bytes, as zip's method 8 wants; empty when zlib fails.
std::string raw_deflate(const std::string& in) {
  z_stream z{};
  if (deflateInit2(&z, 6, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY) != Z_OK) return {};
  std::string out(deflateBound(&z, uLong(in.size())), '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  z.avail_in = uInt(in.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = uInt(out.size());
  const int rc = deflate(&z, Z_FINISH);
  const size_t n = z.total_out;
  deflateEnd(&z);
  if (rc != Z_STREAM_END) return {};
  out.resize(n);
  return out;
}
}  // namespace

std::string zip_store(const std::vector<std::pair<std::string, std::string>>& entries) { return zip_archive(entries, false); }

std::string zip_archive(const std::vector<std::pair<std::string, std::string>>& entries, bool deflate) {
  std::string out, central;
  auto u16 = [](std::string& s, uint32_t v) { s += char(v & 0xFF); s += char((v >> 8) & 0xFF); };
  auto u32 = [&](std::string& s, uint32_t v) { u16(s, v & 0xFFFF); u16(s, v >> 16); };
  const uint32_t dos_time = 0, dos_date = (1 << 5) | 1 | ((2020 - 1980) << 9);  // 2020-01-01
  for (const auto& [name, data] : entries) {
    uint32_t crc = crc32(data), off = uint32_t(out.size()), size = uint32_t(data.size());
    // Deflated where that is smaller (the OBJ text), stored otherwise (the PNG is compressed).
    std::string packed = deflate ? raw_deflate(data) : std::string();
    const bool deflated = deflate && !packed.empty() && packed.size() < data.size();
    const std::string& body = deflated ? packed : data;
    const uint32_t method = deflated ? 8 : 0, csize = uint32_t(body.size());
    u32(out, 0x04034b50); u16(out, 20); u16(out, 0); u16(out, method); u16(out, dos_time); u16(out, dos_date);
    u32(out, crc); u32(out, csize); u32(out, size); u16(out, uint32_t(name.size())); u16(out, 0);
    out += name;
    out += body;
    u32(central, 0x02014b50); u16(central, 20); u16(central, 20); u16(central, 0); u16(central, method);
    u16(central, dos_time); u16(central, dos_date); u32(central, crc); u32(central, csize); u32(central, size);
    u16(central, uint32_t(name.size())); u16(central, 0); u16(central, 0); u16(central, 0); u16(central, 0);
    u32(central, 0); u32(central, off);
    central += name;
  }
  uint32_t cd_off = uint32_t(out.size());
  out += central;
  u32(out, 0x06054b50); u16(out, 0); u16(out, 0); u16(out, uint32_t(entries.size()));
  u16(out, uint32_t(entries.size())); u32(out, uint32_t(central.size())); u32(out, cd_off); u16(out, 0);
  return out;
}

std::string encode_obj_zip(const ObjFiles& files, const std::string& basename) {
  std::vector<std::pair<std::string, std::string>> entries{
      {basename + ".obj", files.obj}, {basename + ".mtl", files.mtl}, {basename + ".png", files.png}};
  for (const auto& m : files.maps) entries.push_back(m);
  return zip_archive(entries, true);
}

std::optional<std::string> write_file_atomic(const std::string& path, const std::string& bytes) {
  return write_all_atomic({{path, bytes}});
}

std::optional<std::string> export_to_file(const ExportInput& in, const std::string& path,
                                          const ExportOptions& opts) {
  const std::string ext = lower_ext(path);
  if (ext != ".glb" && ext != ".obj" && ext != ".zip")
    return "unknown export format '" + ext + "' (use .glb, .obj or .zip)";
  if (opts.draco && ext != ".glb") return std::string("Draco compression applies to .glb exports only");
  if (ext == ".glb" && opts.keep_scene && in.mesh && in.mesh->gltf) {
    Result<std::string> glb = encode_scene_glb(in, opts);
    if (!glb) return glb.error().reason;
    return write_file_atomic(path, *glb);
  }
  const Result<Atlas> built = build_atlas(in, opts);
  if (!built) return built.error().reason;
  const Atlas& atlas = *built;
  if (ext == ".glb") {
    std::string glb = encode_glb(in, atlas, opts);
    if (glb.empty()) return std::string("GLB encoding failed");
    return write_file_atomic(path, glb);
  }
  std::filesystem::path p(path);
  const std::string base = p.stem().string();
  ObjFiles files = encode_obj(in, atlas, base, opts);
  if (ext == ".zip") return write_file_atomic(path, encode_obj_zip(files, base));
  std::filesystem::path dir = p.parent_path();
  std::vector<std::pair<std::string, std::string>> all{
      {path, files.obj}, {(dir / (base + ".mtl")).string(), files.mtl}, {(dir / (base + ".png")).string(), files.png}};
  for (const auto& [name, bytes] : files.maps) all.push_back({(dir / name).string(), bytes});
  return write_all_atomic(all);
}

}  // namespace chameleon
