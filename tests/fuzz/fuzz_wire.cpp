// libFuzzer harness: the binary wire decoders (protocol/wire.h, PROTOCOL.md §9.3) and the PNG
// codec behind PATCH messages (server/codec/png_codec.h). The input is one binary WebSocket
// message as a client receives it: parse_header, then by kind decode_draco (MESH payload),
// decode_png (PATCH payload) or decode_faces (FACES). Also each decoder on the raw bytes.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

#include "png_codec.h"
#include "draco_codec.h"
#include "wire.h"

using namespace chameleon;
using namespace chameleon::protocol;

namespace {

[[noreturn]] void die(const char* what, const std::string& detail) {
  std::fprintf(stderr, "fuzz_wire: %s: %s\n", what, detail.c_str());
  std::abort();
}

void check_png(std::string_view bytes) {
  auto r = decode_png(bytes);
  if (auto* img = std::get_if<Image>(&r)) {
    if (img->width <= 0 || img->height <= 0 ||
        img->pixels.size() != size_t(img->width) * size_t(img->height))
      die("decode_png returned a malformed image", std::to_string(img->width) + "x" + std::to_string(img->height));
  } else if (std::get<std::string>(r).empty()) {
    die("decode_png failed without a reason", "");
  }
}

void check_draco(std::string_view bytes) {
  std::string error;
  auto m = decode_draco(bytes, &error);
  if (!m && error.empty()) die("decode_draco failed without a reason", "");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view msg(reinterpret_cast<const char*>(data), size);
  auto h = parse_header(msg);
  if (auto f = decode_faces(msg)) {
    if (!h || h->kind != Kind::Faces) die("decode_faces accepted a non-FACES message", "");
    if (f->faces.size() != f->entries.size() || f->faces.size() != h->a) die("FACES counts differ", "");
    if (size != kHeaderBytes + f->faces.size() * kFaceBytes) die("FACES size", std::to_string(size));
  }
  if (!h) {
    // Not a wire message: feed the raw bytes to the payload decoders (both check their magic).
    if (size >= 5 && msg.substr(0, 5) == "DRACO") check_draco(msg);
    else check_png(msg);
    return 0;
  }
  const std::string_view payload = msg.substr(kHeaderBytes);
  if (h->kind == Kind::Mesh) check_draco(payload);
  if (h->kind == Kind::Patch) check_png(payload);
  // Re-encoding a header must give back the same 16 bytes.
  std::string again;
  put_header(again, *h);
  if (again != msg.substr(0, kHeaderBytes)) die("header round trip", "");
  return 0;
}
