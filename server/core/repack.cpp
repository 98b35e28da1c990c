// Repacking (docs/painting.md "The density rule"; the rule is below): the texels a patch's
// remaining faces use, copied into one compact patch when most of the patch is dead, and the
// texel-box helpers that painting in place and fill share.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"

namespace chameleon {

namespace {
int wrap_index(int i, int n, Mesh::Wrap w) {
  switch (w) {
    case Mesh::Wrap::repeat:
      return ((i % n) + n) % n;
    case Mesh::Wrap::mirrored_repeat: {
      const int m = ((i % (2 * n)) + 2 * n) % (2 * n);
      return m < n ? m : 2 * n - 1 - m;
    }
    case Mesh::Wrap::clamp_to_edge:
      break;
  }
  return std::clamp(i, 0, n - 1);
}
}  // namespace

// Repacking (what keeps live texels following the painted surface, not the history): a stroke
// or fill that takes faces off a patch leaves the rest of that patch in place, and a patch stays
// whole while any face shows it, so over a session patches turn into mostly-dead boxes. When
// what is left of a patch would fit in under kRepackRatio of its texels, the same operation
// copies the texels of the remaining faces (each face's texel box plus the gutter, boxes that
// overlap merged) into one new compact patch and moves those faces there. The copy is texel for
// texel at integer offsets: the faces look exactly as before (no resampling), their q and detail
// are unchanged, and undoing the operation puts them back on the old patch.
namespace {
constexpr double kRepackRatio = 0.6;
constexpr size_t kMinRepackTexels = 64 * 64;
constexpr size_t kMaxRepackFaces = 4096;
}  // namespace

void Document::repack_sources(Delta& d) {
  std::vector<PatchId> sources;
  for (const FaceChange& c : d.faces)
    if (c.before.patch != c.after.patch && c.before.patch != base_patch_ && c.before.patch != texture_patch_)
      sources.push_back(c.before.patch);
  std::sort(sources.begin(), sources.end());
  sources.erase(std::unique(sources.begin(), sources.end()), sources.end());
  const int m = std::max(1, options_.gutter);
  for (PatchId pid : sources) {
    auto pf = patch_faces_.find(pid);
    auto pp = patches_.find(pid);
    if (pf == patch_faces_.end() || pp == patches_.end()) continue;
    const Image& src = pp->second->image;
    const size_t total = size_t(src.width) * size_t(src.height);
    if (total < kMinRepackTexels) continue;
    std::vector<uint32_t> rest;
    for (uint32_t f : pf->second)
      if (entries_[f].patch == pid && !retired(f)) rest.push_back(f);  // a retired face shows nothing
    std::sort(rest.begin(), rest.end());
    rest.erase(std::unique(rest.begin(), rest.end()), rest.end());
    if (rest.empty() || rest.size() > kMaxRepackFaces) continue;
    // Texel boxes [x0, x1) x [y0, y1) of each face (or connected piece), plus the gutter.
    using Box = TexelBox;
    std::vector<Box> boxes;
    const glm::vec2 size(float(src.width), float(src.height));
    // No repack can keep fewer texels than the faces cover: most patches stop here, cheaply.
    double covered = 0;
    for (uint32_t f : rest) {
      const FaceEntry& e = entries_[f];
      const glm::vec2 a = (e.uv[1] - e.uv[0]) * size, b = (e.uv[2] - e.uv[0]) * size;
      covered += 0.5 * std::abs(double(a.x) * b.y - double(a.y) * b.x);
    }
    if (covered > kRepackRatio * double(total)) continue;
    auto face_box = [&](uint32_t f) { return face_texel_box(entries_[f], src, f, m); };
    if (rest.size() <= 32) {
      for (uint32_t f : rest) boxes.push_back(face_box(f));
    } else {
      // Many faces: one box per connected piece (faces that share an edge share texels).
      std::unordered_map<uint32_t, uint32_t> parent;
      for (uint32_t f : rest) parent[f] = f;
      std::function<uint32_t(uint32_t)> root = [&](uint32_t f) {
        while (parent[f] != f) f = parent[f] = parent[parent[f]];
        return f;
      };
      for (uint32_t f : rest)
        for (int k = 0; k < 3; ++k) {
          const uint32_t n = topology_.raw_neighbour(f, k);
          if (n != kNoFace && parent.count(n)) parent[root(f)] = root(n);
        }
      std::unordered_map<uint32_t, size_t> piece;
      for (uint32_t f : rest) grow_piece(boxes, piece, root(f), face_box(f));
    }
    if (boxes.size() <= 64) merge_free_boxes(boxes);
    size_t kept = 0;
    for (const Box& b : boxes) kept += size_t(b.x1 - b.x0) * size_t(b.y1 - b.y0);
    if (double(kept) > kRepackRatio * double(total)) continue;
    std::vector<glm::ivec2> at;
    Image packed = pack_texel_boxes(boxes, at);
    const glm::ivec2 psize(packed.width, packed.height);
    const Patch* from = pp->second.get();
    PatchPtr np = add_patch(std::move(packed),
                            pack_channel_boxes(boxes, at, psize, [from](const TexelBox&) { return from; }));
    d.new_patches.push_back(np);
    remap_to_packed(d, boxes, at, *np);
  }
}

TexelBox face_texel_box(const FaceEntry& e, const Image& src, uint32_t face, int margin) {
  const glm::vec2 size(float(src.width), float(src.height));
  glm::vec2 lo(1e30f), hi(-1e30f);
  for (const glm::vec2& uv : e.uv) lo = glm::min(lo, uv * size), hi = glm::max(hi, uv * size);
  // Not clipped to the image: past its edge the copy repeats the edge texels, as the source's
  // clamp-to-edge sampling did.
  return TexelBox{&src, int(std::floor(lo.x)) - margin, int(std::floor(lo.y)) - margin, int(std::ceil(hi.x)) + margin,
                  int(std::ceil(hi.y)) + margin, {face}};
}

void grow_piece(std::vector<TexelBox>& boxes, std::unordered_map<uint32_t, size_t>& piece, uint32_t root,
                          const TexelBox& fb) {
  auto [it, fresh] = piece.try_emplace(root, boxes.size());
  if (fresh) {
    boxes.push_back(fb);
    return;
  }
  TexelBox& b = boxes[it->second];
  b.x0 = std::min(b.x0, fb.x0), b.y0 = std::min(b.y0, fb.y0);
  b.x1 = std::max(b.x1, fb.x1), b.y1 = std::max(b.y1, fb.y1);
  b.faces.insert(b.faces.end(), fb.faces.begin(), fb.faces.end());
}

void merge_free_boxes(std::vector<TexelBox>& boxes) {
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t i = 0; i < boxes.size() && !merged; ++i)
      for (size_t j = i + 1; j < boxes.size(); ++j) {
        TexelBox &a = boxes[i], &b = boxes[j];
        // Merge only where it costs nothing: the union is no bigger than the two apart (faces
        // that share texels get one copy; a chain of faces does not become its bounding box).
        if (a.src != b.src) continue;
        auto area = [](int x0, int y0, int x1, int y1) { return int64_t(x1 - x0) * int64_t(y1 - y0); };
        if (area(std::min(a.x0, b.x0), std::min(a.y0, b.y0), std::max(a.x1, b.x1), std::max(a.y1, b.y1)) >
            area(a.x0, a.y0, a.x1, a.y1) + area(b.x0, b.y0, b.x1, b.y1))
          continue;
        a.x0 = std::min(a.x0, b.x0), a.y0 = std::min(a.y0, b.y0);
        a.x1 = std::max(a.x1, b.x1), a.y1 = std::max(a.y1, b.y1);
        a.faces.insert(a.faces.end(), b.faces.begin(), b.faces.end());
        boxes.erase(boxes.begin() + ptrdiff_t(j));
        merged = true;
        break;
      }
  }
}

Image pack_texel_boxes(std::vector<TexelBox>& boxes, std::vector<glm::ivec2>& at) {
  // Shelves, tallest first; each box copied texel for texel.
  std::sort(boxes.begin(), boxes.end(), [](const TexelBox& a, const TexelBox& b) {
    return a.y1 - a.y0 != b.y1 - b.y0 ? a.y1 - a.y0 > b.y1 - b.y0 : a.faces.front() < b.faces.front();
  });
  size_t kept = 0;
  int widest = 0;
  for (const TexelBox& b : boxes) kept += size_t(b.x1 - b.x0) * size_t(b.y1 - b.y0), widest = std::max(widest, b.x1 - b.x0);
  const int shelf = std::max(widest, int(std::ceil(std::sqrt(double(kept)) * 1.15)));
  at.assign(boxes.size(), glm::ivec2(0));
  int x = 0, y = 0, row_h = 0, used_w = 0;
  for (size_t i = 0; i < boxes.size(); ++i) {
    const int w = boxes[i].x1 - boxes[i].x0, h = boxes[i].y1 - boxes[i].y0;
    if (x + w > shelf) x = 0, y += row_h, row_h = 0;
    at[i] = {x, y};
    x += w, row_h = std::max(row_h, h), used_w = std::max(used_w, x);
  }
  // The space between boxes is never sampled (each box carries the margin its faces' filtering
  // reads): one opaque grey.
  Image img(used_w, y + row_h, Rgba8{128, 128, 128, 255});
  for (size_t i = 0; i < boxes.size(); ++i) {
    const TexelBox& b = boxes[i];
    const Image& src = *b.src;
    for (int yy = b.y0; yy < b.y1; ++yy) {
      const int sy = wrap_index(yy, src.height, b.wrap_y);
      Rgba8* out = &img.at(at[i].x, at[i].y + yy - b.y0);
      if (b.x0 >= 0 && b.x1 <= src.width) {
        std::copy(&src.at(b.x0, sy), &src.at(b.x0, sy) + (b.x1 - b.x0), out);
        continue;
      }
      for (int xx = b.x0; xx < b.x1; ++xx) out[xx - b.x0] = src.at(wrap_index(xx, src.width, b.wrap_x), sy);
    }
  }
  return img;
}

std::array<Image, kChannels> pack_channel_boxes(const std::vector<TexelBox>& boxes, const std::vector<glm::ivec2>& at,
                                                glm::ivec2 size, const std::function<const Patch*(const TexelBox&)>& patch_of,
                                                std::array<bool, kChannels> force) {
  std::array<Image, kChannels> out;
  static const Image none(1, 1, Rgba8{0, 0, 0, 0});  // read clamped: 0 everywhere
  std::vector<const Patch*> src(boxes.size());
  for (size_t i = 0; i < boxes.size(); ++i) src[i] = patch_of(boxes[i]);
  for (int k = 0; k < kChannels; ++k) {
    bool any = force[size_t(k)];
    for (const Patch* p : src) any = any || (p && p->channel[size_t(k)]);
    if (!any) continue;
    std::vector<TexelBox> copy = boxes;
    for (size_t i = 0; i < copy.size(); ++i)
      copy[i].src = src[i] && src[i]->channel[size_t(k)] ? &src[i]->channel[size_t(k)]->image : &none;
    Image img(size.x, size.y, Rgba8{0, 0, 0, 0});
    for (size_t i = 0; i < copy.size(); ++i) {
      const TexelBox& b = copy[i];
      if (b.src == &none) continue;  // zeros already
      for (int yy = b.y0; yy < b.y1; ++yy) {
        const int sy = wrap_index(yy, b.src->height, b.wrap_y);
        Rgba8* row = &img.at(at[i].x, at[i].y + yy - b.y0);
        if (b.x0 >= 0 && b.x1 <= b.src->width) {
          std::copy(&b.src->at(b.x0, sy), &b.src->at(b.x0, sy) + (b.x1 - b.x0), row);
          continue;
        }
        for (int xx = b.x0; xx < b.x1; ++xx) row[xx - b.x0] = b.src->at(wrap_index(xx, b.src->width, b.wrap_x), sy);
      }
    }
    out[size_t(k)] = std::move(img);
  }
  return out;
}

void Document::remap_to_packed(Delta& d, const std::vector<TexelBox>& boxes, const std::vector<glm::ivec2>& at,
                               const Patch& packed) {
  // The copy is at integer offsets: each face's UVs move by a whole number of texels (exact;
  // q and detail unchanged: an affine change of UV commutes with the perspective divide).
  const glm::vec2 nsize(float(packed.image.width), float(packed.image.height));
  for (size_t i = 0; i < boxes.size(); ++i) {
    const glm::vec2 size(float(boxes[i].src->width), float(boxes[i].src->height));
    const glm::vec2 shift(float(at[i].x - boxes[i].x0), float(at[i].y - boxes[i].y0));
    for (uint32_t f : boxes[i].faces) {
      FaceEntry e = entries_[f];
      e.patch = packed.id;
      for (glm::vec2& uv : e.uv) uv = (uv * size + shift) / nsize;
      set_entry(d, f, e);
    }
  }
}

}  // namespace chameleon
