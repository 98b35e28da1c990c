// Patches as the store and the wire carry them: the colour stacked over its material channels
// (render_api.h). Kept apart from the painting code so that the wire's decoders link it alone.
#include <algorithm>

#include "png_codec.h"
#include "render_api.h"

namespace chameleon {

std::string encode_patch_png(const Patch& p, int level) {
  return p.has_channels() ? encode_png(stacked_image(p), level) : encode_png(p.image, level);  // no copy of a plain one
}

Image stacked_image(const Patch& p) {
  if (!p.has_channels()) return p.image;
  const size_t n = p.image.pixels.size();
  Image out(p.image.width, p.image.height * (kChannels + 1));
  std::copy(p.image.pixels.begin(), p.image.pixels.end(), out.pixels.begin());
  for (int k = 0; k < kChannels; ++k)
    if (p.channel[size_t(k)] && p.channel[size_t(k)]->image.pixels.size() == n)
      std::copy(p.channel[size_t(k)]->image.pixels.begin(), p.channel[size_t(k)]->image.pixels.end(),
                out.pixels.begin() + std::ptrdiff_t(n * size_t(k + 1)));
  return out;
}

bool unstack_image(Image stacked, int width, int height, Patch& p) {
  if (stacked.width != width) return false;
  if (stacked.height == height) {
    p.image = std::move(stacked);
    return true;
  }
  if (int64_t(stacked.height) != int64_t(height) * (kChannels + 1)) return false;
  const size_t n = size_t(width) * size_t(height);
  for (int k = 0; k < kChannels; ++k) {
    Image c(width, height);
    std::copy(stacked.pixels.begin() + std::ptrdiff_t(n * size_t(k + 1)),
              stacked.pixels.begin() + std::ptrdiff_t(n * size_t(k + 2)), c.pixels.begin());
    p.channel[size_t(k)] = channel_patch(std::move(c));
  }
  stacked.height = height;
  stacked.pixels.resize(n);
  p.image = std::move(stacked);
  return true;
}

PatchPtr channel_patch(Image image) {
  bool any = false;
  for (const Rgba8& t : image.pixels)
    if (t.r | t.g | t.b | t.a) {
      any = true;
      break;
    }
  if (!any) return nullptr;
  auto c = std::make_shared<Patch>();
  c->image = std::move(image);
  return c;
}

}  // namespace chameleon
