// Import unwrap: a document made from a textured mesh shows the file's own texture, face by face
// (docs/painting.md "Imported textures are read as the file says"); faces whose UVs cross a tile of a repeating sampler get copies of the
// texture unwrapped so that every face samples one patch with clamped UVs.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"
#include "png_codec.h"

namespace chameleon {

// The file's sampler says how UVs outside [0, 1] read the texture (glTF: REPEAT unless it says
// otherwise); every patch of the document is read clamped, inside [0, 1]. So, once, from the
// mesh alone: a face inside one tile of a repeating axis has its UVs moved into [0, 1] (a shift,
// or a reflection in a mirrored tile: exact), and a face that crosses tiles gets a copy of its
// texels as the sampler addresses them (one patch for all such faces, shelf-packed, two texels
// of margin for the filters). Detail is unchanged: the texture's own density.
void Document::unwrap_imported_texture() {
  std::vector<TexelBox> boxes;
  for (uint32_t f = 0; f < entries_.size(); ++f) {
    FaceEntry& e = entries_[f];
    const auto slot = std::find(texture_slots_.begin(), texture_slots_.end(), e.patch);
    if (slot == texture_slots_.end()) continue;  // not textured
    const size_t k = size_t(slot - texture_slots_.begin());
    const Image& timg = patches_.at(e.patch)->image;
    const glm::vec2 size(float(timg.width), float(timg.height));
    const bool own = k == 0 || k - 1 >= mesh_.extra_wraps.size();
    const Mesh::Wrap wrap[2] = {own ? mesh_.wrap_u : mesh_.extra_wraps[k - 1][0], own ? mesh_.wrap_v : mesh_.extra_wraps[k - 1][1]};
    std::array<glm::vec2, 3> uv = e.uv;
    bool cross = false;
    for (int a = 0; a < 2; ++a) {
      if (wrap[a] == Mesh::Wrap::clamp_to_edge) continue;
      const float lo = std::min({uv[0][a], uv[1][a], uv[2][a]}), hi = std::max({uv[0][a], uv[1][a], uv[2][a]});
      if (!std::isfinite(lo) || !std::isfinite(hi)) continue;
      // A face whose UVs end exactly on a tile's edge (hi == tile + 1) is inside that tile.
      const float tile = hi == std::floor(hi) && hi > lo ? hi - 1.0f : std::floor(lo);
      // Only a face that really crosses a tile gets a copy. One inside a tile but within a texel
      // of its edge is clamped there, where REPEAT's filter would blend in the opposite edge's
      // texels: half a texel of difference along the seam, where copying every face that
      // touches 0 or 1 grew a lantern's document and export 17 times.
      if (lo < tile || hi > tile + 1.0f) {
        cross = true;
        continue;
      }
      const bool reflect = wrap[a] == Mesh::Wrap::mirrored_repeat && std::fmod(std::abs(tile), 2.0f) == 1.0f;
      for (glm::vec2& c : uv) c[a] = reflect ? (tile + 1.0f) - c[a] : c[a] - tile;
    }
    if (!cross) {
      e.uv = uv;
      continue;
    }
    glm::vec2 lo = glm::min(glm::min(e.uv[0], e.uv[1]), e.uv[2]) * size, hi = glm::max(glm::max(e.uv[0], e.uv[1]), e.uv[2]) * size;
    TexelBox b;
    b.src = &timg;
    b.x0 = int(std::floor(lo.x)) - 2, b.y0 = int(std::floor(lo.y)) - 2;
    b.x1 = int(std::ceil(hi.x)) + 2, b.y1 = int(std::ceil(hi.y)) + 2;
    // A face spanning more than a patch may hold stays clamped (a limitation: docs/painting.md "Known limits").
    if (b.x1 - b.x0 > options_.max_patch_size || b.y1 - b.y0 > options_.max_patch_size) continue;
    b.faces = {f};
    b.wrap_x = wrap[0], b.wrap_y = wrap[1];
    boxes.push_back(std::move(b));
  }
  // Packed in patches of at most 8 M texels each.
  std::sort(boxes.begin(), boxes.end(), [](const TexelBox& a, const TexelBox& b) { return a.faces[0] < b.faces[0]; });
  for (size_t i = 0; i < boxes.size();) {
    std::vector<TexelBox> chunk;
    size_t area = 0;
    while (i < boxes.size()) {
      const size_t a = size_t(boxes[i].x1 - boxes[i].x0) * size_t(boxes[i].y1 - boxes[i].y0);
      if (!chunk.empty() && area + a > (size_t(8) << 20)) break;
      area += a;
      chunk.push_back(std::move(boxes[i++]));
    }
    std::vector<glm::ivec2> at;
    PatchPtr np = add_patch(pack_texel_boxes(chunk, at));
    import_patches_.push_back(np->id);
    const glm::vec2 nsize(float(np->image.width), float(np->image.height));
    for (size_t k = 0; k < chunk.size(); ++k) {
      const glm::vec2 shift(float(at[k].x - chunk[k].x0), float(at[k].y - chunk[k].y0));
      const glm::vec2 size(float(chunk[k].src->width), float(chunk[k].src->height));
      for (uint32_t f : chunk[k].faces) {
        FaceEntry& e = entries_[f];
        e.patch = np->id;
        for (glm::vec2& uv : e.uv) uv = (uv * size + shift) / nsize;
      }
    }
  }
  pad_repeating_textures();
}

// A texture the file holds as a JPEG travels as one (Patch::encoded): the live wire would
// otherwise send the helmet's 2048² JPEG as a 6 MB PNG. Quality 92 (stb_image_write), encoded
// once when the document is made, on the thread that makes it.
void Document::encode_imported_jpegs() {
  for (size_t k = 0; k < texture_slots_.size() && k < mesh_.texture_jpeg.size(); ++k) {
    if (!mesh_.texture_jpeg[k]) continue;
    auto it = patches_.find(texture_slots_[k]);
    if (it == patches_.end() || it->second->encoded) continue;
    std::string jpeg = encode_jpeg(it->second->image, 92);
    if (jpeg.empty()) continue;
    // Never shown yet: the patch is replaced by one that carries its bytes, same id and pixels.
    auto p = std::make_shared<Patch>(*it->second);
    p->encoded = std::make_shared<const std::string>(std::move(jpeg));
    it->second = p;
  }
}

// Along a REPEAT axis the file's sampler blends a texture's last texels with its first ones.
// Every patch is read clamped, so each imported texture that repeats gets a border of
// kRepeatBorder texels taken from its opposite edge, and its faces' UVs move inside it: a face
// that ends on the tile's edge samples there as the file's viewer does, without a copy of its
// texels (which grew a lantern whose UVs touch 0 and 1 seventeen times).
void Document::pad_repeating_textures() {
  constexpr int kRepeatBorder = 2;
  for (size_t k = 0; k < texture_slots_.size(); ++k) {
    const bool own = k == 0 || k - 1 >= mesh_.extra_wraps.size();
    const Mesh::Wrap wu = own ? mesh_.wrap_u : mesh_.extra_wraps[k - 1][0], wv = own ? mesh_.wrap_v : mesh_.extra_wraps[k - 1][1];
    const int px = wu == Mesh::Wrap::repeat ? kRepeatBorder : 0, py = wv == Mesh::Wrap::repeat ? kRepeatBorder : 0;
    if (px == 0 && py == 0) continue;
    const PatchId old = texture_slots_[k];
    auto it = patches_.find(old);
    if (it == patches_.end()) continue;
    const Image& src = it->second->image;
    const int w = src.width, h = src.height;
    if (w < 2 * px || h < 2 * py) continue;
    Image padded(w + 2 * px, h + 2 * py);
    for (int y = 0; y < padded.height; ++y)
      for (int x = 0; x < padded.width; ++x) padded.at(x, y) = src.at(((x - px) % w + w) % w, ((y - py) % h + h) % h);
    const PatchId id = add_patch(std::move(padded))->id;
    const glm::vec2 size{float(w), float(h)}, shift{float(px), float(py)}, nsize{float(w + 2 * px), float(h + 2 * py)};
    for (FaceEntry& e : entries_)
      if (e.patch == old) {
        e.patch = id;
        for (glm::vec2& uv : e.uv) uv = (uv * size + shift) / nsize;
      }
    texture_slots_[k] = id;
    if (texture_patch_ == old) texture_patch_ = id;
    std::replace(import_patches_.begin(), import_patches_.end(), old, id);
    // Never shown yet: no texture of it in the renderer to forget.
    resident_bytes_ -= patch_bytes(*it->second);
    channel_patches_ -= it->second->has_channels();
    patches_.erase(it);
  }
}

}  // namespace chameleon
