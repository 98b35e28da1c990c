// Rectangles of texels (TexelBox): a face's box in its patch, merging boxes that cost no more
// together, and packing boxes into one new image (shelf-packed). Repacking, painting in place
// and fill copy texels with them, texel for texel at integer offsets (no resampling).
#pragma once
#include <array>
#include <functional>
#include <glm/glm.hpp>
#include <unordered_map>
#include <vector>

#include "image.h"
#include "mesh.h"

namespace chameleon {

struct FaceEntry;

// A rectangle of texels [x0, x1) x [y0, y1) of a patch image, and the faces that sample it.
struct TexelBox {
  const Image* src = nullptr;
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  std::vector<uint32_t> faces;
  // How texels outside src are read (edge texels repeated, unless the src is a texture the
  // file samples with a repeating sampler).
  Mesh::Wrap wrap_x = Mesh::Wrap::clamp_to_edge, wrap_y = Mesh::Wrap::clamp_to_edge;
};
// Copies the boxes into one new image (shelf-packed; `at` receives each box's corner, in the
// order the boxes are left in) and points their faces at the patch made of it.
Image pack_texel_boxes(std::vector<TexelBox>& boxes, std::vector<glm::ivec2>& at);
// The material channels of boxes just packed by pack_texel_boxes (the same order and corners,
// into an image of size `size`): channel k of each box's source patch (`patch_of`), 0 where it
// has none; an empty image for a channel no source holds and `force` does not ask for.
std::array<Image, kChannels> pack_channel_boxes(const std::vector<TexelBox>& boxes, const std::vector<glm::ivec2>& at,
                                                glm::ivec2 size, const std::function<const Patch*(const TexelBox&)>& patch_of,
                                                std::array<bool, kChannels> force = {});
// A face's texel box in its patch image, with a margin of texels around it.
TexelBox face_texel_box(const FaceEntry& e, const Image& src, uint32_t face, int margin);
// Grows the box of the piece `root` (one box per piece, in `boxes`) by a face's box.
void grow_piece(std::vector<TexelBox>& boxes, std::unordered_map<uint32_t, size_t>& piece, uint32_t root,
                const TexelBox& fb);
// Merges boxes of one source where the union costs no more texels than the two apart.
void merge_free_boxes(std::vector<TexelBox>& boxes);

}  // namespace chameleon
