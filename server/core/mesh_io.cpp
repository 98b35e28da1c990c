// Mesh loaders: dispatch, shared checks, image decoding, OBJ (+MTL), PLY, STL.
// glTF / GLB and raw Draco live in mesh_io_gltf.cpp.
//
// Every parser throws a MeshError (caught in load_mesh_bytes); reads are bounds-checked against
// the input, allocations are bounded by what the input can actually hold.
#include "mesh_io.h"
#include "file.h"
#include "png_codec.h"
#include "mesh_io_detail.h"

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <new>
#include <unordered_map>
#include <unordered_set>

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wsign-compare"
#define STB_IMAGE_STATIC
#define STB_IMAGE_IMPLEMENTATION
#define STBI_ONLY_JPEG
#define STBI_ONLY_BMP
#define STBI_ONLY_TGA
#define STBI_NO_STDIO
#include <stb/stb_image.h>
#pragma GCC diagnostic pop

namespace chameleon {

std::string MeshError::message() const {
  std::string s = file.empty() ? std::string("<mesh>") : file;
  if (!position.empty()) s += ": " + position;
  s += ": " + reason;
  return s;
}

// Shared with mesh_io_gltf.cpp through mesh_io_detail.h.
namespace meshio_detail {

[[noreturn]] void fail(const std::string& file, std::string position, std::string reason) {
  throw MeshError{file, std::move(position), std::move(reason)};
}
std::string line_pos(size_t line) { return "line " + std::to_string(line); }
std::string byte_pos(size_t byte) { return "byte " + std::to_string(byte); }

bool read_whole_file(const std::string& path, std::string& out, std::string* why) {
  Result<std::string> r = read_file(path);
  if (!r) {
    if (why) *why = r.error().reason;
    return false;
  }
  out = std::move(*r);
  return true;
}

std::string over_limit(const std::string& what) { return MeshError::kOverLimit + what; }

namespace {
// The refusal of an image over the pixel limit, from its header's size.
[[noreturn]] void image_over_limit(const std::string& file, uint64_t w, uint64_t h, uint64_t max_pixels) {
  fail(file, "", over_limit("a " + std::to_string(w) + "x" + std::to_string(h) + " texture is " +
                            std::to_string(w * h) + " pixels; the limit is " + std::to_string(max_pixels) +
                            " decoded texture pixels per model"));
}
}  // namespace

// Decodes PNG (libpng) or JPEG / BMP / TGA (stb_image) into RGBA8, top row first.
bool decode_image(std::string_view bytes, Image& out, std::string& why, uint64_t max_pixels, const std::string& file) {
  constexpr int kMaxSide = int(kMaxImageSide);
  static const unsigned char kPngSig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() >= 8 && std::memcmp(bytes.data(), kPngSig, 8) == 0) {
    if (const std::optional<ImageSize> size = png_size(bytes); size && size->width * size->height > max_pixels)
      image_over_limit(file, size->width, size->height, max_pixels);
    std::variant<Image, std::string> r = decode_png(bytes, max_pixels);
    if (auto* e = std::get_if<std::string>(&r)) {
      why = *e;
      return false;
    }
    out = std::move(std::get<Image>(r));
    return true;
  }
  if (bytes.empty() || bytes.size() > size_t(std::numeric_limits<int>::max())) {
    why = bytes.empty() ? "empty image" : "image too large";
    return false;
  }
  auto* data = reinterpret_cast<const stbi_uc*>(bytes.data());
  int w = 0, h = 0, comp = 0;
  if (!stbi_info_from_memory(data, int(bytes.size()), &w, &h, &comp)) {
    why = std::string("unsupported or bad image: ") + stbi_failure_reason();
    return false;
  }
  if (w > 0 && h > 0 && uint64_t(w) * uint64_t(h) > max_pixels) image_over_limit(file, uint64_t(w), uint64_t(h), max_pixels);
  if (w <= 0 || h <= 0 || w > kMaxSide || h > kMaxSide) {
    why = "image too large (" + std::to_string(w) + "x" + std::to_string(h) + ")";
    return false;
  }
  stbi_uc* px = stbi_load_from_memory(data, int(bytes.size()), &w, &h, &comp, 4);
  if (!px) {
    why = std::string("bad image: ") + stbi_failure_reason();
    return false;
  }
  Image result(w, h);
  std::memcpy(result.pixels.data(), px, size_t(w) * size_t(h) * 4);
  stbi_image_free(px);
  out = std::move(result);
  return true;
}

bool load_image_file(const std::string& path, Image& out, std::string& why, uint64_t max_pixels) {
  std::string bytes;
  if (!read_whole_file(path, bytes, &why)) return false;
  return decode_image(bytes, out, why, max_pixels, path);
}

// Final checks shared by every loader: a returned mesh is always safe to use.
void finish_mesh(Mesh& m, const std::string& file, const LoadOptions& opt) {
  if (m.faces.empty()) fail(file, "", "no faces");
  if (m.faces.size() > opt.max_faces)
    fail(file, "", over_limit("more than " + std::to_string(opt.max_faces) + " faces (" +
                              std::to_string(m.faces.size()) + ")"));
  if (m.positions.size() > opt.max_vertices)
    fail(file, "", over_limit("more than " + std::to_string(opt.max_vertices) + " vertices (" +
                              std::to_string(m.positions.size()) + ")"));
  for (size_t i = 0; i < m.positions.size(); ++i) {
    const glm::vec3& p = m.positions[i];
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
      fail(file, "", "vertex " + std::to_string(i) + " has a non-finite coordinate");
    const double a = std::max({std::fabs(double(p.x)), std::fabs(double(p.y)), std::fabs(double(p.z))});
    if (a > opt.max_coordinate) {
      char buf[160];
      std::snprintf(buf, sizeof buf, "vertex %zu has a coordinate of magnitude %.3g; the limit is %.3g", i, a,
                    opt.max_coordinate);
      fail(file, "", over_limit(buf));
    }
  }
  const size_t nv = m.positions.size();
  for (size_t f = 0; f < m.faces.size(); ++f)
    for (int k = 0; k < 3; ++k)
      if (m.faces[f][k] >= nv)
        fail(file, "", "face " + std::to_string(f) + " index " + std::to_string(m.faces[f][k]) +
                           " out of range (file has " + std::to_string(nv) + " vertices)");
  // A mesh whose every triangle is degenerate has nothing to paint or to show.
  bool any_area = false;
  for (size_t f = 0; f < m.faces.size() && !any_area; ++f) {
    const glm::dvec3 a(m.positions[m.faces[f][0]]), b(m.positions[m.faces[f][1]]), c(m.positions[m.faces[f][2]]);
    any_area = glm::length(glm::cross(b - a, c - a)) > 0.0;
  }
  if (!any_area) fail(file, "", "no face has any area (all " + std::to_string(m.faces.size()) + " are degenerate)");
  if (m.face_group.size() != m.faces.size()) m.face_group.assign(m.faces.size(), 0);
  uint32_t max_group = 0;
  for (uint32_t g : m.face_group) max_group = std::max(max_group, g);
  if (m.group_names.size() <= max_group) {
    size_t old = m.group_names.size();
    m.group_names.resize(size_t(max_group) + 1);
    for (size_t i = old; i < m.group_names.size(); ++i)
      m.group_names[i] = i == 0 ? "default" : "group " + std::to_string(i);
  }
  if (m.corner_uvs.size() != m.faces.size() * 3) m.corner_uvs.clear();
  for (size_t i = 0; i < m.corner_uvs.size(); ++i)
    if (!std::isfinite(m.corner_uvs[i].x) || !std::isfinite(m.corner_uvs[i].y))
      fail(file, "", "face " + std::to_string(i / 3) + " has a non-finite texture coordinate");
  if (m.corner_uvs.empty()) {
    m.texture.reset();
    return;
  }
  if (m.texture && m.texture->empty()) m.texture.reset();
  if (!m.texture && opt.texture_path) {
    Image img;
    std::string why;
    if (!load_image_file(*opt.texture_path, img, why, opt.max_texture_pixels))
      fail(file, "", "texture '" + *opt.texture_path + "': " + why);
    m.texture = std::move(img);
  }
}

}  // namespace meshio_detail

using namespace meshio_detail;

namespace {

inline bool is_blank(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }
inline bool is_ws(char c) { return is_blank(c) || c == '\n'; }

std::string show_token(const char* p, const char* e) {
  const char* q = p;
  while (q < e && !is_ws(q[0]) && q - p < 24) ++q;
  std::string s(p, q);
  for (char& c : s)
    if (static_cast<unsigned char>(c) < 32 || static_cast<unsigned char>(c) > 126) c = '?';
  if (s.empty()) return "end of line";
  return "'" + s + "'";
}

std::string lower(std::string s) {
  for (char& c : s) c = char(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(std::string_view s) {
  size_t a = 0, b = s.size();
  while (a < b && is_ws(s[a])) ++a;
  while (b > a && is_ws(s[b - 1])) --b;
  return std::string(s.substr(a, b - a));
}

// Parses a float token at p (after blanks); false with p unchanged at the token on failure.
enum class NumResult { ok, missing, bad, range };
inline NumResult parse_float(const char*& p, const char* e, float& out) {
  while (p < e && is_blank(*p)) ++p;
  if (p == e) return NumResult::missing;
  const char* q = p;
  if (*q == '+') ++q;
  auto r = std::from_chars(q, e, out, std::chars_format::general);
  if (r.ec == std::errc::result_out_of_range) return NumResult::range;
  if (r.ec != std::errc() || (r.ptr < e && !is_ws(*r.ptr))) return NumResult::bad;
  p = r.ptr;
  return NumResult::ok;
}

std::string join_path(const std::string& dir, std::string rel) {
  std::replace(rel.begin(), rel.end(), '\\', '/');
  std::filesystem::path p(rel);
  if (p.is_absolute() || dir.empty()) return p.string();
  return (std::filesystem::path(dir) / p).lexically_normal().string();
}

// ------------------------------------------------------------------------------------------------
// OBJ

class ObjParser {
 public:
  ObjParser(std::string_view text, const std::string& name, const std::string& base_dir,
            const LoadOptions& opt)
      : text_(text), name_(name), base_dir_(base_dir), opt_(opt) {}

  Mesh run() {
    const char* p = text_.data();
    const char* end = p + text_.size();
    size_t line = 0;
    while (p < end) {
      ++line;
      const char* eol = static_cast<const char*>(std::memchr(p, '\n', size_t(end - p)));
      if (!eol) eol = end;
      parse_line(p, eol, line);
      if (eol == end) break;
      p = eol + 1;
    }
    return finish();
  }

 private:
  struct Pending {
    size_t line;
    int64_t raw;
    bool uv;
  };

  [[noreturn]] void error(size_t line, std::string reason) const {
    fail(name_, line_pos(line), std::move(reason));
  }

  void number_error(NumResult r, const char* p, const char* e, size_t line, const char* what) const {
    if (r == NumResult::missing) error(line, std::string("missing ") + what);
    if (r == NumResult::range) error(line, std::string(what) + " out of range: " + show_token(p, e));
    error(line, std::string("bad number for ") + what + ": " + show_token(p, e));
  }

  void parse_line(const char* p, const char* e, size_t line) {
    while (p < e && is_blank(*p)) ++p;
    if (p == e || *p == '#') return;
    const char* k = p;
    while (p < e && !is_blank(*p)) ++p;
    std::string_view key(k, size_t(p - k));
    if (key == "v") {
      glm::vec3 v;
      for (int i = 0; i < 3; ++i) {
        NumResult r = parse_float(p, e, v[i]);
        if (r != NumResult::ok) number_error(r, p, e, line, "vertex coordinate");
        if (!std::isfinite(v[i]))
          error(line, std::string(std::isnan(v[i]) ? "NaN" : "infinite") + " coordinate");
      }
      if (positions_.size() >= opt_.max_vertices)
        error(line, over_limit("more than " + std::to_string(opt_.max_vertices) + " vertices"));
      positions_.push_back(v);
    } else if (key == "vt") {
      glm::vec2 t(0.0f);
      NumResult r = parse_float(p, e, t.x);
      if (r != NumResult::ok) number_error(r, p, e, line, "texture coordinate");
      r = parse_float(p, e, t.y);
      if (r != NumResult::ok && r != NumResult::missing)
        number_error(r, p, e, line, "texture coordinate");
      if (!std::isfinite(t.x) || !std::isfinite(t.y)) error(line, "non-finite texture coordinate");
      if (uvs_.size() >= opt_.max_vertices)
        error(line, over_limit("more than " + std::to_string(opt_.max_vertices) + " texture coordinates"));
      uvs_.push_back(t);
    } else if (key == "vn") {
      ++normals_;
    } else if (key == "f") {
      parse_face(p, e, line);
    } else if (key == "o") {
      object_ = trim(std::string_view(p, size_t(e - p)));
      group_dirty_ = true;
    } else if (key == "g") {
      group_ = trim(std::string_view(p, size_t(e - p)));
      group_dirty_ = true;
    } else if (key == "usemtl") {
      material_ = trim(std::string_view(p, size_t(e - p)));
      group_dirty_ = true;
    } else if (key == "mtllib") {
      std::string lib = trim(std::string_view(p, size_t(e - p)));
      if (!lib.empty()) mtllibs_.push_back(lib);
    }
    // Everything else (s, l, p, vp, cstype, ...) carries nothing a painted mesh needs.
  }

  // Parses "a", "a/b", "a//c" or "a/b/c" index tokens.
  bool parse_index(const char*& p, const char* e, int64_t& out) {
    const char* q = p;
    if (q < e && *q == '+') ++q;
    auto r = std::from_chars(q, e, out);
    if (r.ec != std::errc()) return false;
    p = r.ptr;
    return true;
  }

  uint32_t resolve(int64_t raw, size_t count, bool uv, size_t line) {
    const char* what = uv ? "texture coordinate" : "vertex";
    if (raw == 0) error(line, std::string(what) + " index 0 is invalid (OBJ indices start at 1)");
    if (raw < 0) {
      if (-raw > int64_t(count))
        error(line, std::string("relative ") + what + " index " + std::to_string(raw) +
                        " out of range (" + std::to_string(count) + " " + what +
                        (uv ? "s" : "s") + " so far)");
      return uint32_t(int64_t(count) + raw);
    }
    if (raw > int64_t(std::numeric_limits<uint32_t>::max()))
      error(line, std::string(what) + " index " + std::to_string(raw) + " out of range");
    if (uint64_t(raw) > count) pending_.push_back({line, raw, uv});  // forward reference
    return uint32_t(raw - 1);
  }

  void parse_face(const char* p, const char* e, size_t line) {
    corner_v_.clear();
    corner_t_.clear();
    bool all_uv = true;
    while (true) {
      while (p < e && is_blank(*p)) ++p;
      if (p == e) break;
      int64_t v = 0, t = 0, n = 0;
      bool has_t = false;
      if (!parse_index(p, e, v)) error(line, "bad face vertex " + show_token(p, e));
      if (p < e && *p == '/') {
        ++p;
        if (p < e && *p != '/' && !is_blank(*p)) {
          if (!parse_index(p, e, t)) error(line, "bad texture coordinate index " + show_token(p, e));
          has_t = true;
        }
        if (p < e && *p == '/') {
          ++p;
          if (p < e && !is_blank(*p) && !parse_index(p, e, n))
            error(line, "bad normal index " + show_token(p, e));
        }
      }
      if (p < e && !is_blank(*p)) error(line, "bad face vertex " + show_token(p, e));
      corner_v_.push_back(resolve(v, positions_.size(), false, line));
      if (has_t)
        corner_t_.push_back(resolve(t, uvs_.size(), true, line));
      else
        all_uv = false;
    }
    const size_t n = corner_v_.size();
    if (n < 3) error(line, "face with " + std::to_string(n) + " vertices (needs at least 3)");
    if (faces_.size() + (n - 2) > opt_.max_faces)
      error(line, over_limit("more than " + std::to_string(opt_.max_faces) + " faces"));
    if (group_dirty_) {
      std::string key = object_ + '\x1f' + group_ + '\x1f' + material_;
      auto it = group_ids_.find(key);
      if (it == group_ids_.end()) {
        it = group_ids_.emplace(key, uint32_t(group_names_.size())).first;
        std::string label;
        for (const std::string* s : {&object_, &group_, &material_})
          if (!s->empty()) label += (label.empty() ? "" : "/") + *s;
        group_names_.push_back(label.empty() ? "default" : label);
        used_materials_.push_back(material_);
      }
      current_group_ = it->second;
      group_dirty_ = false;
    }
    if (!all_uv) uv_complete_ = false;
    for (size_t i = 1; i + 1 < n; ++i) {
      faces_.emplace_back(corner_v_[0], corner_v_[i], corner_v_[i + 1]);
      face_group_.push_back(current_group_);
      if (uv_complete_) {
        corner_tidx_.push_back(corner_t_[0]);
        corner_tidx_.push_back(corner_t_[i]);
        corner_tidx_.push_back(corner_t_[i + 1]);
      }
    }
    if (!uv_complete_) corner_tidx_.clear();
  }

  // Reads the MTL libraries; returns material -> map_Kd path and the first map_Kd seen.
  void read_mtl(std::unordered_map<std::string, std::string>& kd, std::string& first_kd) {
    // "mtllib a.mtl b.mtl" names several files, but a single name may contain blanks too.
    std::vector<std::string> libs;
    for (const std::string& lib : mtllibs_) {
      std::error_code ec;
      if (std::filesystem::is_regular_file(join_path(base_dir_, lib), ec)) {
        libs.push_back(lib);
        continue;
      }
      size_t i = 0;
      while (i < lib.size()) {
        while (i < lib.size() && is_blank(lib[i])) ++i;
        size_t j = i;
        while (j < lib.size() && !is_blank(lib[j])) ++j;
        if (j > i) libs.push_back(lib.substr(i, j - i));
        i = j;
      }
    }
    for (const std::string& lib : libs) {
      std::string bytes;
      std::string path = join_path(base_dir_, lib);
      if (!read_whole_file(path, bytes, nullptr)) continue;
      std::string mtl_dir = std::filesystem::path(path).parent_path().string();
      std::string current;
      size_t pos = 0;
      while (pos < bytes.size()) {
        size_t eol = bytes.find('\n', pos);
        if (eol == std::string::npos) eol = bytes.size();
        std::string_view ln(bytes.data() + pos, eol - pos);
        pos = eol + 1;
        size_t a = 0;
        while (a < ln.size() && is_blank(ln[a])) ++a;
        size_t b = a;
        while (b < ln.size() && !is_blank(ln[b])) ++b;
        std::string_view key = ln.substr(a, b - a);
        std::string rest = trim(ln.substr(b));
        if (key == "newmtl") {
          current = rest;
        } else if (key == "map_Kd" || key == "map_kd") {
          // Skip options (-o u v w, -s u v w, -bm 1, -clamp on, ...): the file name comes last.
          std::vector<std::string> toks;
          size_t i = 0;
          while (i < rest.size()) {
            while (i < rest.size() && is_blank(rest[i])) ++i;
            size_t j = i;
            while (j < rest.size() && !is_blank(rest[j])) ++j;
            if (j > i) toks.emplace_back(rest.substr(i, j - i));
            i = j;
          }
          size_t t = 0;
          auto is_num = [](const std::string& s) {
            float f;
            const char* q = s.data();
            if (*q == '+') ++q;
            auto r = std::from_chars(q, s.data() + s.size(), f);
            return r.ec == std::errc() && r.ptr == s.data() + s.size();
          };
          bool clamp_on = false;
          while (t < toks.size() && toks[t].size() > 1 && toks[t][0] == '-') {
            std::string opt = toks[t++];
            if (opt == "-clamp" && t + 1 < toks.size()) {
              clamp_on = toks[t++] == "on";
            } else if (opt == "-o" || opt == "-s" || opt == "-t" || opt == "-mm") {
              int maxn = opt == "-mm" ? 2 : 3;
              for (int c = 0; c < maxn && t + 1 < toks.size() && is_num(toks[t]); ++c) ++t;
            } else if (t + 1 < toks.size()) {
              ++t;
            }
          }
          std::string file;
          for (size_t u = t; u < toks.size(); ++u) file += (file.empty() ? "" : " ") + toks[u];
          if (file.empty()) continue;
          std::string full = join_path(mtl_dir, file);
          if (first_kd.empty()) first_kd = full;
          if (!current.empty() && !kd.count(current)) kd[current] = full;
          if (clamp_on) clamped_maps_.insert(full);
        }
      }
    }
  }

  Mesh finish() {
    for (const Pending& pd : pending_) {
      size_t count = pd.uv ? uvs_.size() : positions_.size();
      if (uint64_t(pd.raw) > count)
        error(pd.line, std::string(pd.uv ? "texture coordinate" : "face") + " index " +
                           std::to_string(pd.raw) + " out of range (file has " +
                           std::to_string(count) + (pd.uv ? " texture coordinates)" : " vertices)"));
    }
    Mesh m;
    if (faces_.empty()) fail(name_, "", "no faces");
    m.positions = std::move(positions_);
    m.faces = std::move(faces_);
    m.face_group = std::move(face_group_);
    m.group_names = std::move(group_names_);
    if (uv_complete_ && corner_tidx_.size() == m.faces.size() * 3) {
      m.corner_uvs.resize(corner_tidx_.size());
      for (size_t i = 0; i < corner_tidx_.size(); ++i) {
        glm::vec2 t = uvs_[corner_tidx_[i]];
        m.corner_uvs[i] = glm::vec2(t.x, 1.0f - t.y);  // OBJ v is up; glTF / image v is down
      }
      if (!base_dir_.empty() && !mtllibs_.empty()) {
        std::unordered_map<std::string, std::string> kd;
        std::string first_kd;
        read_mtl(kd, first_kd);
        // One texture for the mesh: every face's material must name the same map_Kd (a file
        // without usemtl takes the first map_Kd of its MTL).
        std::string tex;
        bool any_material = false;
        for (const std::string& mat : used_materials_) any_material |= !mat.empty();
        if (!any_material) {
          tex = first_kd;
        } else {
          bool same = true;
          for (size_t i = 0; i < used_materials_.size(); ++i) {
            auto it = kd.find(used_materials_[i]);
            std::string t = it == kd.end() ? std::string() : it->second;
            if (i == 0)
              tex = t;
            else if (t != tex)
              same = false;
          }
          if (!same) tex.clear();
        }
        if (!tex.empty()) {
          Image img;
          std::string why;
          if (load_image_file(tex, img, why, opt_.max_texture_pixels)) m.texture = std::move(img);
          // MTL maps repeat unless "-clamp on".
          if (clamped_maps_.count(tex)) m.wrap_u = m.wrap_v = Mesh::Wrap::clamp_to_edge;
          // An unreadable map_Kd leaves the mesh untextured (or uses options.texture_path).
        }
      }
    }
    return m;
  }

  std::string_view text_;
  const std::string& name_;
  const std::string& base_dir_;
  const LoadOptions& opt_;

  std::vector<glm::vec3> positions_;
  std::vector<glm::vec2> uvs_;
  std::unordered_set<std::string> clamped_maps_;
  size_t normals_ = 0;
  std::vector<glm::uvec3> faces_;
  std::vector<uint32_t> face_group_;
  std::vector<uint32_t> corner_tidx_;
  bool uv_complete_ = true;
  std::vector<Pending> pending_;
  std::vector<uint32_t> corner_v_, corner_t_;

  std::string object_, group_, material_;
  bool group_dirty_ = true;
  uint32_t current_group_ = 0;
  std::unordered_map<std::string, uint32_t> group_ids_;
  std::vector<std::string> group_names_;
  std::vector<std::string> used_materials_;
  std::vector<std::string> mtllibs_;
};

// ------------------------------------------------------------------------------------------------
// PLY

enum class PType : uint8_t { i8, u8, i16, u16, i32, u32, f32, f64 };

int type_size(PType t) {
  switch (t) {
    case PType::i8:
    case PType::u8: return 1;
    case PType::i16:
    case PType::u16: return 2;
    case PType::i32:
    case PType::u32:
    case PType::f32: return 4;
    case PType::f64: return 8;
  }
  return 1;
}

bool parse_ptype(std::string_view s, PType& t) {
  static const std::pair<const char*, PType> kTypes[] = {
      {"char", PType::i8},    {"int8", PType::i8},     {"uchar", PType::u8},
      {"uint8", PType::u8},   {"short", PType::i16},   {"int16", PType::i16},
      {"ushort", PType::u16}, {"uint16", PType::u16},  {"int", PType::i32},
      {"int32", PType::i32},  {"uint", PType::u32},    {"uint32", PType::u32},
      {"float", PType::f32},  {"float32", PType::f32}, {"double", PType::f64},
      {"float64", PType::f64}};
  for (const auto& [n, ty] : kTypes)
    if (s == n) {
      t = ty;
      return true;
    }
  return false;
}

struct PlyProp {
  std::string name;
  bool list = false;
  PType count_type = PType::u8;
  PType type = PType::f32;
};

struct PlyElement {
  std::string name;
  uint64_t count = 0;
  std::vector<PlyProp> props;
};

enum class PlyFormat { ascii, le, be };

class PlyParser {
 public:
  PlyParser(std::string_view bytes, const std::string& name, const LoadOptions& opt)
      : d_(bytes), name_(name), opt_(opt) {}

  Mesh run() {
    parse_header();
    // Declared vertex count (indices are checked against it while faces are read).
    for (const PlyElement& el : elements_)
      if (el.name == "vertex") {
        if (have_vertex_) fail(name_, "", "more than one vertex element");
        have_vertex_ = true;
        if (el.count > opt_.max_vertices)
          fail(name_, "", over_limit("more than " + std::to_string(opt_.max_vertices) + " vertices (" +
                                     std::to_string(el.count) + ")"));
        vertex_count_ = el.count;
      }
    if (!have_vertex_) fail(name_, "", "no vertex element");
    for (const PlyElement& el : elements_) {
      if (el.name == "face" || el.name == "tristrips") {
        int idx = find_list(el);
        if (idx < 0)
          fail(name_, "", "element '" + el.name + "' has no list property vertex_indices");
      }
    }
    pos_ = body_;
    line_ = body_line_;
    for (const PlyElement& el : elements_) read_element(el);
    Mesh m;
    m.positions = std::move(positions_);
    m.faces = std::move(faces_);
    m.face_group.assign(m.faces.size(), 0);
    m.group_names = {"default"};
    return m;
  }

 private:
  [[noreturn]] void error_here(std::string reason) const {
    fail(name_, format_ == PlyFormat::ascii ? line_pos(line_) : byte_pos(pos_), std::move(reason));
  }

  static int find_list(const PlyElement& el) {
    for (size_t i = 0; i < el.props.size(); ++i)
      if (el.props[i].list && (el.props[i].name == "vertex_indices" || el.props[i].name == "vertex_index"))
        return int(i);
    return -1;
  }

  void parse_header() {
    size_t pos = 0, line = 0;
    bool first = true, have_format = false;
    while (true) {
      if (pos >= d_.size()) fail(name_, line_pos(line), "PLY header has no end_header");
      size_t eol = d_.find('\n', pos);
      if (eol == std::string_view::npos) fail(name_, line_pos(line + 1), "PLY header has no end_header");
      ++line;
      std::string_view ln = d_.substr(pos, eol - pos);
      pos = eol + 1;
      if (!ln.empty() && ln.back() == '\r') ln.remove_suffix(1);
      std::vector<std::string_view> tok;
      size_t i = 0;
      while (i < ln.size()) {
        while (i < ln.size() && is_blank(ln[i])) ++i;
        size_t j = i;
        while (j < ln.size() && !is_blank(ln[j])) ++j;
        if (j > i) tok.push_back(ln.substr(i, j - i));
        i = j;
      }
      if (first) {
        if (tok.size() != 1 || tok[0] != "ply") fail(name_, line_pos(line), "not a PLY file (no 'ply' magic)");
        first = false;
        continue;
      }
      if (tok.empty()) continue;
      if (tok[0] == "comment" || tok[0] == "obj_info") continue;
      if (tok[0] == "format") {
        if (tok.size() < 2) fail(name_, line_pos(line), "bad format line");
        if (tok[1] == "ascii") format_ = PlyFormat::ascii;
        else if (tok[1] == "binary_little_endian") format_ = PlyFormat::le;
        else if (tok[1] == "binary_big_endian") format_ = PlyFormat::be;
        else fail(name_, line_pos(line), "unknown PLY format '" + std::string(tok[1]) + "'");
        have_format = true;
      } else if (tok[0] == "element") {
        if (tok.size() != 3) fail(name_, line_pos(line), "bad element line");
        PlyElement el;
        el.name = std::string(tok[1]);
        auto r = std::from_chars(tok[2].data(), tok[2].data() + tok[2].size(), el.count);
        if (r.ec != std::errc() || r.ptr != tok[2].data() + tok[2].size())
          fail(name_, line_pos(line), "bad element count '" + std::string(tok[2]) + "'");
        elements_.push_back(std::move(el));
      } else if (tok[0] == "property") {
        if (elements_.empty()) fail(name_, line_pos(line), "property before any element");
        PlyProp pr;
        if (tok.size() == 5 && tok[1] == "list") {
          pr.list = true;
          if (!parse_ptype(tok[2], pr.count_type) || !parse_ptype(tok[3], pr.type))
            fail(name_, line_pos(line), "unknown property type in list");
          if (pr.count_type == PType::f32 || pr.count_type == PType::f64)
            fail(name_, line_pos(line), "list count of floating-point type");
          pr.name = std::string(tok[4]);
        } else if (tok.size() == 3) {
          if (!parse_ptype(tok[1], pr.type))
            fail(name_, line_pos(line), "unknown property type '" + std::string(tok[1]) + "'");
          pr.name = std::string(tok[2]);
        } else {
          fail(name_, line_pos(line), "bad property line");
        }
        elements_.back().props.push_back(std::move(pr));
      } else if (tok[0] == "end_header") {
        if (!have_format) fail(name_, line_pos(line), "PLY header has no format line");
        body_ = pos;
        body_line_ = line + 1;
        return;
      } else {
        fail(name_, line_pos(line), "unknown PLY header keyword '" + std::string(tok[0]) + "'");
      }
    }
  }

  // ---- value readers: binary ----
  template <typename T>
  T load_raw() {
    T v;
    std::memcpy(&v, d_.data() + pos_, sizeof(T));
    if (format_ == PlyFormat::be) {
      unsigned char* b = reinterpret_cast<unsigned char*>(&v);
      std::reverse(b, b + sizeof(T));
    }
    pos_ += sizeof(T);
    return v;
  }

  void need(size_t n, const char* what) {
    if (d_.size() - pos_ < n)
      error_here(std::string("truncated: file ends while reading ") + what + " (file has " +
                 std::to_string(d_.size()) + " bytes)");
  }

  // Reads one scalar as double (binary or ascii).
  double read_number(PType t, const char* what) {
    if (format_ != PlyFormat::ascii) {
      need(size_t(type_size(t)), what);
      switch (t) {
        case PType::i8: return load_raw<int8_t>();
        case PType::u8: return load_raw<uint8_t>();
        case PType::i16: return load_raw<int16_t>();
        case PType::u16: return load_raw<uint16_t>();
        case PType::i32: return load_raw<int32_t>();
        case PType::u32: return load_raw<uint32_t>();
        case PType::f32: return load_raw<float>();
        case PType::f64: return load_raw<double>();
      }
      return 0;
    }
    const char* e = d_.data() + d_.size();
    const char* p = ascii_token(what);
    double v = 0;
    const char* q = p;
    if (q < e && *q == '+') ++q;
    auto r = std::from_chars(q, e, v);
    if (r.ec != std::errc() || (r.ptr < e && !is_ws(*r.ptr)))
      error_here(std::string("bad number for ") + what + ": " + show_token(p, e));
    pos_ = size_t(r.ptr - d_.data());
    return v;
  }

  // Reads an integer (list count / index). Binary float types are refused by the header check for
  // counts; float index lists are accepted when integral.
  int64_t read_integer(PType t, const char* what) {
    size_t at, at_line;
    mark(at, at_line);
    double v = read_number(t, what);
    if (!(v == std::floor(v)) || v < -9.0e18 || v > 9.0e18) {
      pos_ = at;
      error_here(std::string("non-integer ") + what);
    }
    return int64_t(v);
  }

  // Positions a record / value starts at (after the blanks before it in ASCII).
  void mark(size_t& at, size_t& at_line) {
    if (format_ == PlyFormat::ascii)
      while (pos_ < d_.size() && is_ws(d_[pos_])) {
        if (d_[pos_] == '\n') ++line_;
        ++pos_;
      }
    at = pos_;
    at_line = line_;
  }

  const char* ascii_token(const char* what) {
    while (pos_ < d_.size() && is_ws(d_[pos_])) {
      if (d_[pos_] == '\n') ++line_;
      ++pos_;
    }
    if (pos_ >= d_.size())
      error_here(std::string("truncated: file ends while reading ") + what);
    return d_.data() + pos_;
  }

  void skip_value(PType t, const char* what) {
    if (format_ != PlyFormat::ascii) {
      need(size_t(type_size(t)), what);
      pos_ += size_t(type_size(t));
      return;
    }
    ascii_token(what);
    while (pos_ < d_.size() && !is_ws(d_[pos_])) ++pos_;
  }

  size_t min_record_size(const PlyElement& el) const {
    size_t s = 0;
    for (const PlyProp& p : el.props) s += size_t(type_size(p.list ? p.count_type : p.type));
    return format_ == PlyFormat::ascii ? std::max<size_t>(el.props.size() * 2, 1) - 1 : s;
  }

  void read_element(const PlyElement& el) {
    if (el.props.empty()) return;  // no data at all, whatever the count
    const size_t remaining = d_.size() - std::min(pos_, d_.size());
    const size_t rec = min_record_size(el);
    if (rec > 0 && el.count > remaining / rec) {
      if (format_ != PlyFormat::ascii)
        error_here("truncated: element '" + el.name + "' declares " + std::to_string(el.count) +
                   " records of at least " + std::to_string(rec) + " bytes, only " +
                   std::to_string(remaining) + " bytes left");
      error_here("truncated: element '" + el.name + "' declares " + std::to_string(el.count) +
                 " records, the file is too short");
    }
    const std::string what = "element '" + el.name + "'";
    if (el.name == "vertex") {
      int slot[3] = {-1, -1, -1};
      for (size_t i = 0; i < el.props.size(); ++i) {
        const PlyProp& p = el.props[i];
        int s = p.name == "x" ? 0 : p.name == "y" ? 1 : p.name == "z" ? 2 : -1;
        if (s >= 0 && !p.list) slot[s] = int(i);
      }
      if (slot[0] < 0 || slot[1] < 0 || slot[2] < 0)
        fail(name_, "", "vertex element has no x, y and z properties");
      positions_.resize(size_t(el.count));
      for (uint64_t v = 0; v < el.count; ++v) {
        size_t start_pos, start_line;
        mark(start_pos, start_line);
        glm::vec3 xyz(0.0f);
        for (size_t i = 0; i < el.props.size(); ++i) {
          const PlyProp& p = el.props[i];
          if (p.list) {
            skip_list(p, what.c_str());
            continue;
          }
          int s = int(i) == slot[0] ? 0 : int(i) == slot[1] ? 1 : int(i) == slot[2] ? 2 : -1;
          if (s < 0) {
            skip_value(p.type, "vertex property");
          } else {
            xyz[s] = float(read_number(p.type, "vertex coordinate"));
          }
        }
        if (!std::isfinite(xyz.x) || !std::isfinite(xyz.y) || !std::isfinite(xyz.z)) {
          pos_ = start_pos;
          line_ = start_line;
          bool nan = std::isnan(xyz.x) || std::isnan(xyz.y) || std::isnan(xyz.z);
          error_here("vertex " + std::to_string(v) + " has a" + (nan ? " NaN" : "n infinite") +
                     " coordinate");
        }
        positions_[size_t(v)] = xyz;
      }
      return;
    }
    const bool is_face = el.name == "face";
    const bool is_strips = el.name == "tristrips";
    const int list = (is_face || is_strips) ? find_list(el) : -1;
    if (is_face) faces_.reserve(faces_.size() + size_t(el.count));
    for (uint64_t r = 0; r < el.count; ++r) {
      for (size_t i = 0; i < el.props.size(); ++i) {
        const PlyProp& p = el.props[i];
        if (int(i) == list) {
          if (is_face)
            read_face(p);
          else
            read_strip(p);
        } else if (p.list) {
          skip_list(p, what.c_str());
        } else {
          skip_value(p.type, what.c_str());
        }
      }
    }
  }

  int64_t read_count(const PlyProp& p, const char* what) {
    size_t at, at_line;
    mark(at, at_line);
    int64_t n = read_integer(p.count_type, what);
    if (n < 0) {
      pos_ = at;
      error_here("negative list length " + std::to_string(n));
    }
    if (format_ != PlyFormat::ascii && uint64_t(n) > (d_.size() - pos_) / size_t(type_size(p.type))) {
      pos_ = at;
      error_here("truncated: list of " + std::to_string(n) + " items runs past the end of the file");
    }
    return n;
  }

  void skip_list(const PlyProp& p, const char* what) {
    int64_t n = read_count(p, what);
    if (format_ != PlyFormat::ascii) {
      pos_ += size_t(n) * size_t(type_size(p.type));
      return;
    }
    for (int64_t k = 0; k < n; ++k) skip_value(p.type, what);
  }

  uint32_t read_vertex_index(PType t) {
    size_t at, at_line;
    mark(at, at_line);
    int64_t v = read_integer(t, "face index");
    if (v < 0 || uint64_t(v) >= vertex_count_) {
      pos_ = at;
      line_ = at_line;
      error_here("face index " + std::to_string(v) + " out of range (file has " +
                 std::to_string(vertex_count_) + " vertices)");
    }
    return uint32_t(v);
  }

  void add_face(uint32_t a, uint32_t b, uint32_t c) {
    if (faces_.size() >= opt_.max_faces)
      error_here(over_limit("more than " + std::to_string(opt_.max_faces) + " faces"));
    faces_.emplace_back(a, b, c);
  }

  void read_face(const PlyProp& p) {
    size_t at, at_line;
    mark(at, at_line);
    int64_t n = read_count(p, "face");
    if (n < 3) {
      pos_ = at;
      line_ = at_line;
      error_here("face with " + std::to_string(n) + " vertices (needs at least 3)");
    }
    uint32_t first = read_vertex_index(p.type);
    uint32_t prev = read_vertex_index(p.type);
    for (int64_t k = 2; k < n; ++k) {
      uint32_t cur = read_vertex_index(p.type);
      add_face(first, prev, cur);
      prev = cur;
    }
  }

  // A strip lists vertices; -1 restarts. Triangle j of a strip (vertices s[j], s[j+1], s[j+2]) is
  // wound (s[j], s[j+1], s[j+2]) for even j and (s[j+1], s[j], s[j+2]) for odd j, so that every
  // triangle keeps the strip's orientation. Triangles repeating a vertex are the zero-area
  // "stitches" strip encoders insert to join strips; they are not faces and are dropped.
  void read_strip(const PlyProp& p) {
    int64_t n = read_count(p, "tristrips");
    int64_t len = 0;
    uint32_t a = 0, b = 0;
    for (int64_t k = 0; k < n; ++k) {
      size_t at, at_line;
      mark(at, at_line);
      int64_t v = read_integer(p.type, "strip index");
      if (v == -1 || (p.type == PType::u32 && v == 0xffffffffLL)) {
        len = 0;
        continue;
      }
      if (v < 0 || uint64_t(v) >= vertex_count_) {
        pos_ = at;
        line_ = at_line;
        error_here("strip index " + std::to_string(v) + " out of range (file has " +
                   std::to_string(vertex_count_) + " vertices)");
      }
      uint32_t c = uint32_t(v);
      if (len >= 2 && a != b && b != c && a != c) {
        if ((len - 2) % 2 == 0)
          add_face(a, b, c);
        else
          add_face(b, a, c);
      }
      a = b;
      b = c;
      ++len;
    }
  }

  std::string_view d_;
  const std::string& name_;
  const LoadOptions& opt_;
  PlyFormat format_ = PlyFormat::ascii;
  std::vector<PlyElement> elements_;
  size_t body_ = 0, body_line_ = 0;
  size_t pos_ = 0, line_ = 0;
  bool have_vertex_ = false;
  uint64_t vertex_count_ = 0;
  std::vector<glm::vec3> positions_;
  std::vector<glm::uvec3> faces_;
};

// ------------------------------------------------------------------------------------------------
// STL

bool stl_binary_size_matches(std::string_view d) {
  if (d.size() < 84) return false;
  uint32_t n;
  std::memcpy(&n, d.data() + 80, 4);
  return uint64_t(d.size()) == 84 + 50 * uint64_t(n);
}

bool looks_like_ascii_stl(std::string_view d) {
  size_t i = 0;
  while (i < d.size() && is_ws(d[i])) ++i;
  if (d.substr(i, 5) != "solid") return false;
  // A binary STL whose 80-byte header starts with "solid" has NUL / control bytes early on.
  std::string_view head = d.substr(0, std::min<size_t>(d.size(), 512));
  for (char c : head) {
    unsigned char u = static_cast<unsigned char>(c);
    if (u == 0 || (u < 32 && !is_ws(c))) return false;
  }
  return true;
}

float read_f32_le(const char* p) {
  float f;
  std::memcpy(&f, p, 4);
  return f;  // x86 / ARM little-endian hosts
}

Mesh load_stl_binary(std::string_view d, const std::string& name, const LoadOptions& opt) {
  if (d.size() < 84)
    fail(name, byte_pos(d.size()), "truncated binary STL: " + std::to_string(d.size()) +
                                       " bytes, the header alone is 84");
  uint32_t n;
  std::memcpy(&n, d.data() + 80, 4);
  uint64_t need = 84 + 50 * uint64_t(n);
  if (d.size() < need) {
    uint64_t have = (d.size() - 84) / 50;
    fail(name, byte_pos(84 + 50 * have),
         "truncated binary STL: header says " + std::to_string(n) + " triangles (" +
             std::to_string(need) + " bytes), file has " + std::to_string(d.size()) + " bytes");
  }
  if (n == 0) fail(name, "", "no faces");
  if (n > opt.max_faces) fail(name, byte_pos(80), over_limit("more than " + std::to_string(opt.max_faces) + " faces"));
  if (uint64_t(n) * 3 > opt.max_vertices)
    fail(name, byte_pos(80), over_limit("more than " + std::to_string(opt.max_vertices) + " vertices"));
  Mesh m;
  m.positions.resize(size_t(n) * 3);
  m.faces.resize(n);
  for (uint32_t t = 0; t < n; ++t) {
    const char* rec = d.data() + 84 + size_t(t) * 50;
    for (int k = 0; k < 3; ++k) {
      const char* vp = rec + 12 + k * 12;
      glm::vec3 v(read_f32_le(vp), read_f32_le(vp + 4), read_f32_le(vp + 8));
      if (!std::isfinite(v.x) || !std::isfinite(v.y) || !std::isfinite(v.z))
        fail(name, byte_pos(size_t(vp - d.data())),
             "triangle " + std::to_string(t) + " has a non-finite (NaN or infinite) coordinate");
      m.positions[size_t(t) * 3 + size_t(k)] = v;
    }
    m.faces[t] = glm::uvec3(t * 3, t * 3 + 1, t * 3 + 2);
  }
  m.face_group.assign(n, 0);
  m.group_names = {"default"};
  return m;
}

Mesh load_stl_ascii(std::string_view d, const std::string& name, const LoadOptions& opt) {
  Mesh m;
  std::vector<glm::vec3> poly;
  std::unordered_map<std::string, uint32_t> solids;
  uint32_t group = 0;
  bool in_facet = false;
  size_t line = 0, pos = 0, facet_line = 0;
  const char* base = d.data();
  while (pos < d.size()) {
    ++line;
    size_t eol = d.find('\n', pos);
    if (eol == std::string_view::npos) eol = d.size();
    const char* p = base + pos;
    const char* e = base + eol;
    pos = eol + 1;
    while (p < e && is_blank(*p)) ++p;
    const char* k = p;
    while (p < e && !is_blank(*p)) ++p;
    std::string_view key(k, size_t(p - k));
    if (key.empty()) continue;
    if (key == "solid") {
      std::string sname = trim(std::string_view(p, size_t(e - p)));
      auto it = solids.find(sname);
      if (it == solids.end()) {
        it = solids.emplace(sname, uint32_t(m.group_names.size())).first;
        m.group_names.push_back(sname.empty() ? "default" : sname);
      }
      group = it->second;
    } else if (key == "facet") {
      if (in_facet) fail(name, line_pos(line), "facet inside facet");
      in_facet = true;
      facet_line = line;
      poly.clear();
    } else if (key == "vertex") {
      if (!in_facet) fail(name, line_pos(line), "vertex outside a facet");
      glm::vec3 v;
      for (int i = 0; i < 3; ++i) {
        NumResult r = parse_float(p, e, v[i]);
        if (r == NumResult::missing) fail(name, line_pos(line), "missing vertex coordinate");
        if (r != NumResult::ok) fail(name, line_pos(line), "bad number for vertex coordinate: " + show_token(p, e));
        if (!std::isfinite(v[i]))
          fail(name, line_pos(line), std::string(std::isnan(v[i]) ? "NaN" : "infinite") + " coordinate");
      }
      if (poly.size() > 1000000) fail(name, line_pos(line), "facet with too many vertices");
      poly.push_back(v);
    } else if (key == "endfacet") {
      if (!in_facet) fail(name, line_pos(line), "endfacet without facet");
      in_facet = false;
      if (poly.size() < 3)
        fail(name, line_pos(facet_line), "facet with " + std::to_string(poly.size()) + " vertices (needs 3)");
      if (m.faces.size() + poly.size() - 2 > opt.max_faces)
        fail(name, line_pos(line), over_limit("more than " + std::to_string(opt.max_faces) + " faces"));
      if (m.positions.size() + poly.size() > opt.max_vertices)
        fail(name, line_pos(line), over_limit("more than " + std::to_string(opt.max_vertices) + " vertices"));
      uint32_t b = uint32_t(m.positions.size());
      m.positions.insert(m.positions.end(), poly.begin(), poly.end());
      for (uint32_t i = 1; i + 1 < poly.size(); ++i) {
        m.faces.emplace_back(b, b + i, b + i + 1);
        m.face_group.push_back(group);
      }
    } else if (key == "outer" || key == "endloop" || key == "endsolid") {
      // structure only
    } else {
      fail(name, line_pos(line), "unexpected " + show_token(k, e) + " in ASCII STL");
    }
  }
  if (in_facet) fail(name, line_pos(line), "truncated: file ends inside a facet");
  if (m.group_names.empty()) m.group_names = {"default"};
  return m;
}

Mesh load_stl(std::string_view d, const std::string& name, const LoadOptions& opt) {
  if (stl_binary_size_matches(d)) return load_stl_binary(d, name, opt);
  if (looks_like_ascii_stl(d)) return load_stl_ascii(d, name, opt);
  return load_stl_binary(d, name, opt);
}

// ------------------------------------------------------------------------------------------------

enum class Format { unknown, obj, ply, stl, gltf, glb, drc };

Format format_from_extension(const std::string& name) {
  std::string ext = lower(std::filesystem::path(name).extension().string());
  if (ext == ".obj") return Format::obj;
  if (ext == ".ply") return Format::ply;
  if (ext == ".stl") return Format::stl;
  if (ext == ".gltf") return Format::gltf;
  if (ext == ".glb") return Format::glb;
  if (ext == ".drc") return Format::drc;
  return Format::unknown;
}

Format format_from_magic(std::string_view d) {
  if (d.substr(0, 4) == "glTF") return Format::glb;
  if (d.substr(0, 3) == "ply" && d.size() > 3 && (d[3] == '\n' || d[3] == '\r')) return Format::ply;
  if (d.substr(0, 5) == "DRACO") return Format::drc;
  if (stl_binary_size_matches(d)) return Format::stl;
  size_t i = 0;
  while (i < d.size() && is_ws(d[i])) ++i;
  std::string_view rest = d.substr(i);
  if (rest.substr(0, 5) == "solid" && looks_like_ascii_stl(d)) return Format::stl;
  if (rest.substr(0, 1) == "{") return Format::gltf;
  // OBJ: the first meaningful line is a comment or an OBJ statement.
  for (std::string_view kw : {"#", "v ", "vt ", "vn ", "f ", "o ", "g ", "mtllib ", "usemtl ", "s "})
    if (rest.substr(0, kw.size()) == kw) return Format::obj;
  return Format::unknown;
}

}  // namespace

LoadResult load_mesh_bytes(std::string_view bytes, const std::string& name,
                           const std::string& base_dir, const LoadOptions& options) {
  try {
    // A binary format's magic names the content whatever the file is called (a GLB saved as
    // .obj); otherwise the extension decides, and the content when there is none.
    Format f = format_from_extension(name);
    const Format magic = format_from_magic(bytes);
    if (magic == Format::glb || magic == Format::drc || magic == Format::ply || f == Format::unknown) f = magic;
    if (bytes.empty()) fail(name, "", "empty file (no faces)");
    Mesh m;
    switch (f) {
      case Format::obj: m = ObjParser(bytes, name, base_dir, options).run(); break;
      case Format::ply: m = PlyParser(bytes, name, options).run(); break;
      case Format::stl: m = load_stl(bytes, name, options); break;
      case Format::gltf: m = load_gltf(bytes, name, base_dir, options, false); break;
      case Format::glb: m = load_gltf(bytes, name, base_dir, options, true); break;
      case Format::drc: m = load_drc(bytes, name, options); break;
      case Format::unknown:
        fail(name, "", "unknown mesh format (extension '" +
                           std::filesystem::path(name).extension().string() +
                           "', no recognised magic)");
    }
    finish_mesh(m, name, options);
    return m;
  } catch (MeshError& e) {
    return std::move(e);
  } catch (const std::bad_alloc&) {
    return MeshError{name, "", "out of memory"};
  } catch (const std::exception& e) {
    return MeshError{name, "", std::string("cannot load: ") + e.what()};
  }
}

LoadResult load_mesh_file(const std::string& path, const LoadOptions& options) {
  std::string bytes, why;
  try {
    if (std::filesystem::is_directory(path)) return MeshError{path, "", "is a directory"};
    if (!read_whole_file(path, bytes, &why)) return MeshError{path, "", "cannot read: " + why};
  } catch (const std::exception& e) {
    return MeshError{path, "", std::string("cannot read: ") + e.what()};
  }
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  return load_mesh_bytes(bytes, path, dir, options);
}

}  // namespace chameleon
