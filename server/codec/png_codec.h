// PNG encoding and decoding (libpng). Safe on untrusted input: decode returns an error string.
#pragma once
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <variant>

#include "file.h"  // PNG files are read and written whole (read_file, write_file)
#include "image.h"

namespace chameleon {

// RGBA8 PNG. level: zlib level 0..9 (1 is fast, for streaming patches; 6 for files).
std::string encode_png(const Image& image, int level = 1);
// RGB JPEG (alpha dropped) at quality 1..100 (stb_image_write); empty on failure.
std::string encode_jpeg(const Image& image, int quality);
// The one PNG decoder (patches from the store and the wire, textures of uploaded models): any PNG
// (palette, grey, 16-bit ... all expanded) to RGBA8. Its limit: at most kMaxImageSide texels per
// side and `max_pixels` in all, read from the header before any pixel is decoded (a small file
// can announce gigabytes). Uploads pass their own, lower, pixel limit (LoadOptions).
constexpr uint64_t kMaxImageSide = 16384;
std::variant<Image, std::string> decode_png(std::string_view bytes, uint64_t max_pixels = kMaxImageSide * kMaxImageSide);
// A PNG's size from its header (nullopt: not a PNG, or a bad header).
struct ImageSize {
  uint64_t width = 0, height = 0;
};
std::optional<ImageSize> png_size(std::string_view bytes);

// One PNG of an image, encoded by whichever of several threads asks first (the wire's encoder
// and the store's append of a new patch): the others wait for it and read the same bytes.
class PngOnce {
 public:
  const std::string& get(const Image& image, int level) {
    std::lock_guard lock(mu_);
    if (!done_) png_ = encode_png(image, level), done_ = true;
    return png_;
  }
  // The same with the encoding given (a patch's encode_patch_png), run only by the first to ask.
  template <class Encode>
  const std::string& get_encoded(Encode&& encode) {
    std::lock_guard lock(mu_);
    if (!done_) png_ = encode(), done_ = true;
    return png_;
  }

 private:
  std::mutex mu_;
  bool done_ = false;
  std::string png_;
};


}  // namespace chameleon
