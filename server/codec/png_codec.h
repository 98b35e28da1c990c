// PNG encoding and decoding (libpng). Safe on untrusted input: decode returns an error string.
#pragma once
#include <mutex>
#include <string>
#include <string_view>
#include <variant>

#include "image.h"

namespace chameleon {

// RGBA8 PNG. level: zlib level 0..9 (1 is fast, for streaming patches; 6 for files).
std::string encode_png(const Image& image, int level = 1);
// Decodes any PNG (palette, grey, 16-bit ... all expanded) to RGBA8.
std::variant<Image, std::string> decode_png(std::string_view bytes);

// One PNG of an image, encoded by whichever of several threads asks first (the wire's encoder
// and the store's append of a new patch): the others wait for it and read the same bytes.
class PngOnce {
 public:
  const std::string& get(const Image& image, int level) {
    std::lock_guard lock(mu_);
    if (!done_) png_ = encode_png(image, level), done_ = true;
    return png_;
  }

 private:
  std::mutex mu_;
  bool done_ = false;
  std::string png_;
};

bool write_file(const std::string& path, std::string_view bytes, std::string* error = nullptr);
bool read_file(const std::string& path, std::string& out, std::string* error = nullptr);

}  // namespace chameleon
