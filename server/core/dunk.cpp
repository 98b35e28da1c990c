// Dunk fill (the paper's section 4.1): the whole model one colour, an imported texture included.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"
#include "paint.h"

namespace chameleon {

std::optional<OpError> Document::apply_dunk(const DunkOp& op, Delta& d) {
  // Dunk fill (paper 4.1): every face, an imported texture's included, back to one 1x1 patch.
  const Rgba8 c{op.color.r, op.color.g, op.color.b, 255};
  if (!op.material.color) return OpError{"bad_value", "a dunk paints the colour"};
  if (std::string why = op.material.problem(); !why.empty()) return OpError{"bad_value", why};
  // With material: every channel named, one texel of it (paint.h set_channels).
  bool colour = true;
  std::array<uint8_t, kChannels> lanes{};
  std::array<Rgba8, kChannels> value{};
  set_channels(op.material, false, colour, lanes, value);
  std::array<Image, kChannels> channels;
  for (int k = 0; k < kChannels; ++k) {
    Rgba8 t{};
    mix_lanes(t, value[size_t(k)], 1.0f, lanes[size_t(k)]);
    channels[size_t(k)] = Image(1, 1, t);
  }
  PatchPtr p = add_patch(Image(1, 1, c), std::move(channels));
  d.new_patches.push_back(p);
  d.base_before = base_color_;
  d.base_after = c;
  base_color_ = c;
  const FaceEntry e = flat_entry(p->id);
  d.faces.reserve(entries_.size());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) set_entry(d, f, e);
  return std::nullopt;
}

}  // namespace chameleon
