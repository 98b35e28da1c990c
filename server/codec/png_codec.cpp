#include "png_codec.h"

#define STB_IMAGE_WRITE_IMPLEMENTATION
#define STBI_WRITE_NO_STDIO
#include <stb/stb_image_write.h>

#include <png.h>

#include <algorithm>
#include <cerrno>
#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <vector>

namespace chameleon {

namespace {
void write_cb(png_structp png, png_bytep data, png_size_t len) {
  auto* out = static_cast<std::string*>(png_get_io_ptr(png));
  out->append(reinterpret_cast<const char*>(data), len);
}
void flush_cb(png_structp) {}

void error_cb(png_structp png, png_const_charp msg) {
  auto* err = static_cast<std::string*>(png_get_error_ptr(png));
  if (err) *err = msg;
  png_longjmp(png, 1);
}
void warn_cb(png_structp, png_const_charp) {}
}  // namespace

std::string encode_png(const Image& image, int level) {
  std::string out;
  if (image.empty()) return out;
  std::string err;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &err, error_cb, warn_cb);
  png_infop info = png_create_info_struct(png);
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return {};
  }
  png_set_write_fn(png, &out, write_cb, flush_cb);
  png_set_compression_level(png, level);
  // Patches are small and mostly flat: the Up/Sub filters win over adaptive at low levels.
  png_set_filter(png, 0, level <= 3 ? PNG_FILTER_SUB : PNG_ALL_FILTERS);
  png_set_IHDR(png, info, png_uint_32(image.width), png_uint_32(image.height), 8,
               PNG_COLOR_TYPE_RGBA, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  for (int y = 0; y < image.height; ++y)
    png_write_row(png, reinterpret_cast<png_const_bytep>(&image.pixels[size_t(y) * size_t(image.width)]));
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return out;
}

std::optional<ImageSize> png_size(std::string_view bytes) {
  if (bytes.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(bytes.data()), 0, 8) != 0) return std::nullopt;
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&image, bytes.data(), bytes.size())) return std::nullopt;
  const ImageSize size{image.width, image.height};
  png_image_free(&image);
  return size;
}

std::variant<Image, std::string> decode_png(std::string_view bytes, uint64_t max_pixels) {
  if (bytes.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(bytes.data()), 0, 8) != 0)
    return std::string("not a PNG file (bad signature)");
  // libpng's simplified API: no setjmp in our frames (a longjmp past C++ objects would skip
  // their destructors), every format expanded to RGBA8, errors reported in image.message.
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&image, bytes.data(), bytes.size()))
    return std::string("bad PNG: ") + image.message;
  const uint64_t w = image.width, h = image.height;
  if (w == 0 || h == 0 || w > kMaxImageSide || h > kMaxImageSide || w * h > max_pixels) {
    png_image_free(&image);
    return "PNG too large (" + std::to_string(w) + "x" + std::to_string(h) + "; at most " +
           std::to_string(kMaxImageSide) + " per side and " + std::to_string(max_pixels) + " pixels)";
  }
  image.format = PNG_FORMAT_RGBA;
  Image img(int(image.width), int(image.height));
  if (!png_image_finish_read(&image, nullptr, img.pixels.data(), 0, nullptr)) {
    std::string why = std::string("bad PNG: ") + image.message;
    png_image_free(&image);
    return why;
  }
  png_image_free(&image);
  return img;
}


std::string encode_jpeg(const Image& im, int quality) {
  std::string out;
  if (im.width <= 0 || im.height <= 0) return out;
  std::vector<uint8_t> rgb(size_t(im.width) * size_t(im.height) * 3);
  for (size_t i = 0; i < im.pixels.size(); ++i) {
    rgb[i * 3] = im.pixels[i].r, rgb[i * 3 + 1] = im.pixels[i].g, rgb[i * 3 + 2] = im.pixels[i].b;
  }
  auto sink = [](void* ctx, void* data, int size) { static_cast<std::string*>(ctx)->append(static_cast<const char*>(data), size_t(size)); };
  if (!stbi_write_jpg_to_func(sink, &out, im.width, im.height, 3, rgb.data(), std::clamp(quality, 1, 100))) return {};
  return out;
}

}  // namespace chameleon
