// A bound on what a Draco bitstream may make the decoder allocate, checked before decoding.
// Draco trusts the face and vertex counts in its connectivity header: a 98-byte stream (found by
// tests/fuzz) claiming hundreds of millions of faces makes DecodeMeshFromBuffer allocate
// gigabytes. A real mesh needs bytes for its faces and positions, so counts far beyond the
// stream's size are refused before Draco sees them.
//
// Understands the mesh header of bitstream versions 1.x and 2.x (sequential and edgebreaker);
// streams with metadata are refused (nothing of ours makes them, and their counts come later).
#pragma once
#include <cstdint>
#include <string>
#include <string_view>

namespace chameleon {

// Empty when the stream's counts are plausible for its size, else the reason.
inline std::string draco_size_problem(std::string_view b, uint64_t per_byte = 64, uint64_t slack = 65536) {
  if (b.size() < 11 || b.substr(0, 5) != "DRACO") return "not a Draco bitstream";
  const unsigned major = uint8_t(b[5]), minor = uint8_t(b[6]);
  const unsigned type = uint8_t(b[7]), method = uint8_t(b[8]);
  const unsigned flags = uint8_t(b[9]) | unsigned(uint8_t(b[10])) << 8;
  if (type != 1) return "not a Draco triangle mesh";
  if (flags & 0x8000) return "Draco streams with metadata are not accepted";
  const bool varints = major > 2 || (major == 2 && minor >= 2);
  size_t pos = 11;
  bool ok = true;
  auto u32 = [&]() -> uint64_t {
    if (pos + 4 > b.size()) return ok = false, 0;
    uint64_t v = 0;
    for (int k = 0; k < 4; ++k) v |= uint64_t(uint8_t(b[pos + size_t(k)])) << (8 * k);
    pos += 4;
    return v;
  };
  auto varint = [&]() -> uint64_t {
    uint64_t v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
      if (pos >= b.size()) return ok = false, 0;
      const uint8_t c = uint8_t(b[pos++]);
      v |= uint64_t(c & 0x7f) << shift;
      if (!(c & 0x80)) return v;
    }
    return ok = false, 0;
  };
  auto count = [&]() { return varints ? varint() : u32(); };
  uint64_t faces = 0, vertices = 0;
  if (method == 0) {  // sequential: faces, points
    faces = count();
    vertices = count();
  } else if (method == 1) {  // edgebreaker: traversal type, [new vertices < 2.2], vertices, faces
    if (pos >= b.size()) return "truncated Draco header";
    ++pos;
    if (!varints) vertices = count();
    vertices += count();
    faces = count();
  } else {
    return "unknown Draco encoding method " + std::to_string(method);
  }
  if (!ok) return "truncated Draco header";
  const uint64_t bound = per_byte * uint64_t(b.size()) + slack;
  if (faces > bound || vertices > bound)
    return "Draco stream of " + std::to_string(b.size()) + " bytes claims " + std::to_string(faces) +
           " faces and " + std::to_string(vertices) + " vertices";
  return {};
}

}  // namespace chameleon
