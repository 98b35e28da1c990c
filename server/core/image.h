// RGBA8 images: the pixel type of every patch, render and texture in the engine.
#pragma once
#include <cstdint>
#include <vector>

namespace chameleon {

struct Rgba8 {
  uint8_t r = 0, g = 0, b = 0, a = 0;
  friend bool operator==(const Rgba8&, const Rgba8&) = default;
};

// Row-major, top row first (as PNG and as glTF's v axis), straight alpha.
struct Image {
  int width = 0;
  int height = 0;
  std::vector<Rgba8> pixels;

  Image() = default;
  Image(int w, int h, Rgba8 fill = {}) : width(w), height(h), pixels(size_t(w) * size_t(h), fill) {}
  Rgba8& at(int x, int y) { return pixels[size_t(y) * size_t(width) + size_t(x)]; }
  const Rgba8& at(int x, int y) const { return pixels[size_t(y) * size_t(width) + size_t(x)]; }
  bool empty() const { return width <= 0 || height <= 0; }
  friend bool operator==(const Image&, const Image&) = default;
};

}  // namespace chameleon
