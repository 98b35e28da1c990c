// Atlas building: trim, pack, resample (over the size limit), fill gutters, remap UVs.
#include <algorithm>
#include <cmath>
#include <map>
#include <unordered_map>

#include "export.h"

namespace chameleon {

namespace {

struct Source {
  PatchId id = 0;
  const Image* image = nullptr;
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // inclusive texel bbox its faces can sample
  int w() const { return x1 - x0 + 1; }
  int h() const { return y1 - y0 + 1; }
};

int floor_i(double v) { return int(std::floor(v)); }

// Area-average resampling of src's region (x0, y0, w, h) to dw x dh.
Image resample(const Image& src, int x0, int y0, int w, int h, int dw, int dh) {
  Image out(dw, dh);
  if (dw == w && dh == h) {
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) out.at(x, y) = src.at(x0 + x, y0 + y);
    return out;
  }
  struct Tap { int i; float wgt; };
  auto weights = [](int n, int dn) {
    std::vector<std::vector<Tap>> taps(static_cast<size_t>(dn));
    double step = double(n) / dn;
    for (int d = 0; d < dn; ++d) {
      double a = d * step, b = (d + 1) * step;
      for (int i = std::max(0, floor_i(a)); i < std::min(n, int(std::ceil(b))); ++i) {
        double ov = std::min(b, i + 1.0) - std::max(a, double(i));
        if (ov > 1e-9) taps[size_t(d)].push_back({i, float(ov / step)});
      }
    }
    return taps;
  };
  auto tx = weights(w, dw), ty = weights(h, dh);
  std::vector<float> row(size_t(dw) * 4 * size_t(h));  // horizontal pass
  for (int y = 0; y < h; ++y)
    for (int d = 0; d < dw; ++d) {
      float acc[4] = {0, 0, 0, 0};
      for (const Tap& t : tx[size_t(d)]) {
        const Rgba8& p = src.at(x0 + t.i, y0 + y);
        acc[0] += t.wgt * p.r; acc[1] += t.wgt * p.g; acc[2] += t.wgt * p.b; acc[3] += t.wgt * p.a;
      }
      for (int c = 0; c < 4; ++c) row[(size_t(y) * dw + d) * 4 + c] = acc[c];
    }
  auto q = [](float v) { return uint8_t(std::clamp(std::lround(v), 0l, 255l)); };
  for (int d = 0; d < dh; ++d)
    for (int x = 0; x < dw; ++x) {
      float acc[4] = {0, 0, 0, 0};
      for (const Tap& t : ty[size_t(d)])
        for (int c = 0; c < 4; ++c) acc[c] += t.wgt * row[(size_t(t.i) * dw + x) * 4 + c];
      out.at(x, d) = {q(acc[0]), q(acc[1]), q(acc[2]), q(acc[3])};
    }
  return out;
}

// Maps a point of an item's unrotated padded frame (pw x ph) to the atlas.
glm::dvec2 to_atlas(const pack::Placement& p, int ph, glm::dvec2 local) {
  if (!p.rotated) return {p.x + local.x, p.y + local.y};
  return {p.x + (ph - local.y), p.y + local.x};
}

}  // namespace

std::variant<Atlas, std::string> build_atlas(const ExportInput& in, const ExportOptions& opts) {
  if (!in.mesh || !in.entries || !in.patches) return std::string("export input incomplete");
  const Mesh& mesh = *in.mesh;
  const auto& entries = *in.entries;
  const size_t nf = mesh.faces.size();
  if (nf == 0) return std::string("mesh has no faces");
  if (entries.size() != nf) return std::string("face entries do not match the faces");
  const int g = std::max(0, opts.gutter);
  const int max_size = opts.max_size > 0 ? opts.max_size : 4096;

  // Used patches, colours, and each patch's sampled bbox.
  std::vector<Source> sources;
  std::unordered_map<PatchId, size_t> source_of;
  std::vector<Rgba8> colours;
  std::vector<int> face_item(nf, -1), face_colour(nf, -1);
  std::map<uint32_t, int> colour_index;
  auto key = [](Rgba8 c) { return uint32_t(c.r) | uint32_t(c.g) << 8 | uint32_t(c.b) << 16 | uint32_t(c.a) << 24; };
  for (size_t f = 0; f < nf; ++f) {
    auto it = in.patches->find(entries[f].patch);
    if (it == in.patches->end() || !it->second || it->second->image.empty())
      return "face " + std::to_string(f) + " uses missing patch " + std::to_string(entries[f].patch);
    const Image& im = it->second->image;
    if (im.width == 1 && im.height == 1) {
      auto [ci, fresh] = colour_index.emplace(key(im.pixels[0]), int(colours.size()));
      if (fresh) colours.push_back(im.pixels[0]);
      face_colour[f] = ci->second;
      continue;
    }
    auto [si, fresh] = source_of.emplace(entries[f].patch, sources.size());
    if (fresh) {
      Source s;
      s.id = entries[f].patch;
      s.image = &im;
      s.x0 = im.width; s.y0 = im.height; s.x1 = -1; s.y1 = -1;
      sources.push_back(s);
    }
    Source& s = sources[si->second];
    face_item[f] = int(si->second);
    for (const glm::vec2& uv : entries[f].uv) {
      double px = std::isfinite(uv.x) ? double(uv.x) * im.width : 0.5 * im.width;
      double py = std::isfinite(uv.y) ? double(uv.y) * im.height : 0.5 * im.height;
      // Bilinear taps at p are floor(p - 0.5) and the next texel (clamped to the image).
      s.x0 = std::min(s.x0, std::clamp(floor_i(px - 0.5), 0, im.width - 1));
      s.x1 = std::max(s.x1, std::clamp(floor_i(px - 0.5) + 1, 0, im.width - 1));
      s.y0 = std::min(s.y0, std::clamp(floor_i(py - 0.5), 0, im.height - 1));
      s.y1 = std::max(s.y1, std::clamp(floor_i(py - 0.5) + 1, 0, im.height - 1));
    }
  }

  // The colour block: one texel per colour, each inside its own gutter.
  const int cell = 1 + 2 * g;
  const int ccols = colours.empty() ? 0 : int(std::ceil(std::sqrt(double(colours.size()))));
  const int crows = colours.empty() ? 0 : int((colours.size() + size_t(ccols) - 1) / size_t(ccols));

  double scale = 1.0;
  pack::Result packed;
  std::vector<pack::Size> sizes, content;
  for (int attempt = 0;; ++attempt) {
    sizes.clear();
    content.clear();
    for (const Source& s : sources) {
      int w = std::max(1, int(std::ceil(s.w() * scale - 1e-9)));
      int h = std::max(1, int(std::ceil(s.h() * scale - 1e-9)));
      content.push_back({w, h});
      sizes.push_back({w + 2 * g, h + 2 * g});
    }
    if (!colours.empty()) {
      content.push_back({0, 0});
      sizes.push_back({ccols * cell, crows * cell});
    }
    pack::Options po;
    po.method = opts.method;
    po.power_of_two = opts.power_of_two;
    po.max_side = max_size;
    po.trim = g;
    packed = pack::pack(sizes, po);
    if (packed.ok) break;
    if (attempt >= 40 || scale < 1e-3)
      return "patches do not fit in " + std::to_string(max_size) + "x" + std::to_string(max_size);
    // Estimate the scale that fits at ~80 % packing density, then creep down.
    double area = 0;
    for (const auto& s : sizes) area += double(s.w) * s.h;
    double target = double(max_size) * max_size * 0.8;
    double f = attempt == 0 ? std::sqrt(target / std::max(area, 1.0)) : 0.95;
    scale *= std::clamp(f, 0.1, 0.97);
  }

  Atlas atlas;
  atlas.scale = scale;
  atlas.patch_count = sources.size();
  atlas.colour_count = colours.size();
  const int W = std::max(1, packed.width), H = std::max(1, packed.height);
  atlas.image = Image(W, H, Rgba8{0, 0, 0, 0});
  auto put = [&](int x, int y, Rgba8 c) {
    if (x >= 0 && y >= 0 && x < W && y < H) atlas.image.at(x, y) = c;
  };

  // Patches: content resampled at the scale, gutter repeating the border.
  for (size_t i = 0; i < sources.size(); ++i) {
    const Source& s = sources[i];
    const pack::Placement& p = packed.rects[i];
    const int cw = content[i].w, ch = content[i].h, pw = cw + 2 * g, ph = ch + 2 * g;
    Image c = resample(*s.image, s.x0, s.y0, s.w(), s.h(), cw, ch);
    for (int j = 0; j < ph; ++j)
      for (int k = 0; k < pw; ++k) {
        Rgba8 v = c.at(std::clamp(k - g, 0, cw - 1), std::clamp(j - g, 0, ch - 1));
        if (!p.rotated) put(p.x + k, p.y + j, v);
        else put(p.x + ph - 1 - j, p.y + k, v);
      }
    AtlasItem item;
    item.patch = s.id;
    item.rotated = p.rotated;
    item.w = cw; item.h = ch;
    item.x = p.x + g; item.y = p.y + g;
    item.src_x = s.x0; item.src_y = s.y0; item.src_w = s.w(); item.src_h = s.h();
    atlas.items.push_back(item);
    atlas.content_texels += size_t(cw) * size_t(ch);
  }
  if (!colours.empty()) {
    const pack::Placement& p = packed.rects.back();
    const int bw = ccols * cell, bh = crows * cell;
    for (int j = 0; j < bh; ++j)
      for (int k = 0; k < bw; ++k) {
        size_t ci = size_t(j / cell) * size_t(ccols) + size_t(k / cell);
        Rgba8 v = colours[std::min(ci, colours.size() - 1)];
        if (!p.rotated) put(p.x + k, p.y + j, v);
        else put(p.x + bh - 1 - j, p.y + k, v);
      }
    AtlasItem item;
    item.rotated = p.rotated;
    item.x = p.x; item.y = p.y; item.w = bw; item.h = bh;
    atlas.items.push_back(item);
    atlas.content_texels += colours.size();
  }
  atlas.efficiency = double(atlas.content_texels) / (double(W) * H);

  // UVs.
  atlas.uvs.resize(nf);
  for (size_t f = 0; f < nf; ++f) {
    std::array<glm::vec2, 3>& out = atlas.uvs[f];
    if (face_colour[f] >= 0) {
      const pack::Placement& p = packed.rects.back();
      int ci = face_colour[f];
      glm::dvec2 local{(ci % ccols) * cell + g + 0.5, (ci / ccols) * cell + g + 0.5};
      glm::dvec2 a = to_atlas(p, crows * cell, local);
      out.fill(glm::vec2(float(a.x / W), float(a.y / H)));
      continue;
    }
    size_t i = size_t(face_item[f]);
    const Source& s = sources[i];
    const pack::Placement& p = packed.rects[i];
    const double sx = double(content[i].w) / s.w(), sy = double(content[i].h) / s.h();
    for (int k = 0; k < 3; ++k) {
      glm::vec2 uv = entries[f].uv[size_t(k)];
      double px = std::isfinite(uv.x) ? double(uv.x) * s.image->width : 0.5 * s.image->width;
      double py = std::isfinite(uv.y) ? double(uv.y) * s.image->height : 0.5 * s.image->height;
      glm::dvec2 local{(px - s.x0) * sx + g, (py - s.y0) * sy + g};
      glm::dvec2 a = to_atlas(p, content[i].h + 2 * g, local);
      out[size_t(k)] = glm::vec2(float(a.x / W), float(a.y / H));
    }
  }
  return atlas;
}

}  // namespace chameleon
