#include "wire.h"

#include <array>
#include <cassert>
#include <cstdio>
#include <utility>
#include <cstring>

#include <zlib.h>

#include "png_codec.h"
#include "state_hash.h"

namespace chameleon::protocol {
namespace {

void put_u32(std::string& out, uint32_t v) {
  char b[4] = {char(v & 0xff), char((v >> 8) & 0xff), char((v >> 16) & 0xff), char((v >> 24) & 0xff)};
  out.append(b, 4);
}
uint32_t get_u32(const unsigned char* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}
void put_f32(std::string& out, float f) {
  uint32_t v;
  std::memcpy(&v, &f, 4);
  put_u32(out, v);
}
float get_f32(const unsigned char* p) {
  uint32_t v = get_u32(p);
  float f;
  std::memcpy(&f, &v, 4);
  return f;
}


}  // namespace

void put_header(std::string& out, const Header& h) {
  out.push_back('C');
  out.push_back('H');
  out.push_back(char(kBinaryVersion));
  out.push_back(char(h.kind));
  put_u32(out, h.seq);
  put_u32(out, h.a);
  put_u32(out, h.b);
}

std::optional<Header> parse_header(std::string_view bytes) {
  if (bytes.size() < kHeaderBytes) return std::nullopt;
  const auto* p = reinterpret_cast<const unsigned char*>(bytes.data());
  if (p[0] != 'C' || p[1] != 'H' || p[2] != kBinaryVersion) return std::nullopt;
  if (p[3] < 1 || p[3] > 5) return std::nullopt;
  return Header{Kind(p[3]), get_u32(p + 4), get_u32(p + 8), get_u32(p + 12)};
}

std::string mesh_message(uint32_t seq, uint32_t faces, uint32_t points, const std::string& draco) {
  std::string out;
  out.reserve(kHeaderBytes + draco.size());
  put_header(out, {Kind::Mesh, seq, faces, points});
  out += draco;
  return out;
}

std::string look_message(uint32_t seq, uint32_t materials, const std::string& glb) {
  std::string out;
  out.reserve(kHeaderBytes + glb.size());
  put_header(out, {Kind::Look, seq, materials, 0});
  out += glb;
  return out;
}

std::string patch_message(const Patch& patch, uint32_t seq, int png_level) {
  return patch_message(patch, seq, patch.encoded ? *patch.encoded : encode_patch_png(patch, png_level));
}

std::string patch_message(const Patch& patch, uint32_t seq, const std::string& png) {
  assert(patch.id <= 0xffffffffu && "patch_message(): patch id over 32 bits");
  std::string out;
  out.reserve(kHeaderBytes + png.size());
  put_header(out, {Kind::Patch, seq, uint32_t(patch.id),
                   (uint32_t(patch.image.width) & 0xffff) | (uint32_t(patch.image.height) << 16)});
  out += png;
  return out;
}

namespace {

// The plain FACES body (44 n bytes): face[n], patch[n], uv[6n], q[3n].
std::string faces_body(size_t n, const auto& face_of, const auto& entry_of) {
  std::string out;
  out.reserve(n * kFaceBytes);
  for (size_t i = 0; i < n; ++i) put_u32(out, face_of(i));
  for (size_t i = 0; i < n; ++i) put_u32(out, uint32_t(entry_of(i).patch));
  for (size_t i = 0; i < n; ++i)
    for (const glm::vec2& uv : entry_of(i).uv) put_f32(out, uv.x), put_f32(out, uv.y);
  for (size_t i = 0; i < n; ++i)
    for (float q : entry_of(i).q) put_f32(out, q);
  return out;
}

// Packed FACES (flag bit 1, PROTOCOL.md §9.3): the plain body rearranged, losslessly, so that
// deflate finds its repetitions: face and patch ids as differences from the previous one (u32,
// wrapping), the uv and q floats as four byte planes each (every float's byte 0, then every
// byte 1, ...); then zlib (RFC 1950). Unpacking gives back the plain body byte for byte.
std::string pack_faces(std::string_view plain, size_t n, int level) {
  std::string t(plain.size(), '\0');
  const auto* p = reinterpret_cast<const unsigned char*>(plain.data());
  auto* o = reinterpret_cast<unsigned char*>(t.data());
  for (size_t a = 0; a < 2; ++a) {  // face, patch
    uint32_t prev = 0;
    for (size_t i = 0; i < n; ++i) {
      const uint32_t v = get_u32(p + 4 * (a * n + i)), d = v - prev;
      prev = v;
      std::memcpy(o + 4 * (a * n + i), &d, 4);  // little-endian hosts (x86, ARM)
    }
  }
  auto planes = [&](size_t offset, size_t floats) {
    for (size_t i = 0; i < floats; ++i)
      for (size_t b = 0; b < 4; ++b) o[offset + b * floats + i] = p[offset + 4 * i + b];
  };
  planes(8 * n, 6 * n);
  planes(32 * n, 3 * n);
  uLongf cap = compressBound(uLong(t.size()));
  std::string z(cap, '\0');
  if (compress2(reinterpret_cast<Bytef*>(z.data()), &cap, reinterpret_cast<const Bytef*>(t.data()), uLong(t.size()),
                level) != Z_OK)
    return {};
  z.resize(cap);
  return z;
}

std::optional<std::string> unpack_faces(std::string_view packed, size_t n) {
  // Deflate expands at most ~1032:1; a count beyond that (or beyond 16 M faces) is a lie, refused
  // before anything is allocated for it.
  if (n > (size_t(1) << 24) || n * kFaceBytes > packed.size() * 1032 + 64) return std::nullopt;
  std::string t(n * kFaceBytes, '\0');
  uLongf len = uLongf(t.size());
  if (uncompress(reinterpret_cast<Bytef*>(t.data()), &len, reinterpret_cast<const Bytef*>(packed.data()),
                 uLong(packed.size())) != Z_OK ||
      len != t.size())
    return std::nullopt;
  std::string plain(t.size(), '\0');
  const auto* p = reinterpret_cast<const unsigned char*>(t.data());
  auto* o = reinterpret_cast<unsigned char*>(plain.data());
  for (size_t a = 0; a < 2; ++a) {
    uint32_t prev = 0;
    for (size_t i = 0; i < n; ++i) {
      prev += get_u32(p + 4 * (a * n + i));
      std::memcpy(o + 4 * (a * n + i), &prev, 4);
    }
  }
  auto planes = [&](size_t offset, size_t floats) {
    for (size_t i = 0; i < floats; ++i)
      for (size_t b = 0; b < 4; ++b) o[offset + 4 * i + b] = p[offset + b * floats + i];
  };
  planes(8 * n, 6 * n);
  planes(32 * n, 3 * n);
  return plain;
}

std::string faces_frame(uint32_t seq, size_t n, bool snapshot, const std::string& body) {
  std::string out;
  out.reserve(kHeaderBytes + body.size());
  put_header(out, {Kind::Faces, seq, uint32_t(n), snapshot ? 1u : 0u});
  out += body;
  return out;
}

}  // namespace

std::string faces_message(uint32_t seq, bool snapshot, const std::vector<uint32_t>& faces,
                          const std::vector<FaceEntry>& entries) {
  return faces_frame(seq, faces.size(), snapshot,
                     faces_body(faces.size(), [&](size_t i) { return faces[i]; },
                                [&](size_t i) -> const FaceEntry& { return entries[faces[i]]; }));
}

std::string faces_message(uint32_t seq, const std::vector<FaceChange>& changes) {
  return faces_frame(seq, changes.size(), false,
                     faces_body(changes.size(), [&](size_t i) { return changes[i].face; },
                                [&](size_t i) -> const FaceEntry& { return changes[i].after; }));
}

std::string pack_faces_message(std::string message, int level, size_t min_faces) {
  auto h = parse_header(message);
  if (!h || h->kind != Kind::Faces || (h->b & 2u) || h->a < min_faces || level <= 0 ||
      message.size() != kHeaderBytes + size_t(h->a) * kFaceBytes)
    return message;
  std::string z = pack_faces(std::string_view(message).substr(kHeaderBytes), h->a, level);
  if (z.empty() || z.size() >= message.size() - kHeaderBytes) return message;
  std::string out;
  out.reserve(kHeaderBytes + z.size());
  put_header(out, {Kind::Faces, h->seq, h->a, h->b | 2u});
  out += z;
  return out;
}

std::string edges_message(uint32_t seq, const std::vector<uint8_t>& masks) {
  uLongf cap = compressBound(uLong(masks.size()));
  std::string z(cap, '\0');
  const int rc = compress2(reinterpret_cast<Bytef*>(z.data()), &cap, masks.data(), uLong(masks.size()), 6);
  assert(rc == Z_OK);
  (void)rc;
  z.resize(cap);
  std::string out;
  put_header(out, {Kind::Edges, seq, uint32_t(masks.size()), 2u});
  out += z;
  return out;
}

std::optional<std::vector<uint8_t>> decode_edges(std::string_view message) {
  auto h = parse_header(message);
  if (!h || h->kind != Kind::Edges || h->b != 2u) return std::nullopt;
  const std::string_view z = message.substr(kHeaderBytes);
  if (h->a > (1u << 26) || size_t(h->a) > z.size() * 1032 + 64) return std::nullopt;
  std::vector<uint8_t> masks(h->a);
  uLongf len = uLongf(masks.size());
  if (uncompress(masks.data(), &len, reinterpret_cast<const Bytef*>(z.data()), uLong(z.size())) != Z_OK ||
      len != masks.size())
    return std::nullopt;
  for (uint8_t m : masks)
    if (m > 63) return std::nullopt;
  return masks;
}

std::optional<DecodedFaces> decode_faces(std::string_view message) {
  auto h = parse_header(message);
  if (!h || h->kind != Kind::Faces) return std::nullopt;
  const uint64_t n = h->a;
  std::optional<std::string> plain;
  if (h->b & 2u) {
    plain = unpack_faces(message.substr(kHeaderBytes), size_t(n));
    if (!plain) return std::nullopt;
  } else if (message.size() != kHeaderBytes + n * kFaceBytes) {
    return std::nullopt;
  }
  const auto* p = plain ? reinterpret_cast<const unsigned char*>(plain->data())
                        : reinterpret_cast<const unsigned char*>(message.data()) + kHeaderBytes;
  DecodedFaces out;
  out.seq = h->seq;
  out.snapshot = (h->b & 1u) != 0;
  out.faces.resize(n);
  out.entries.resize(n);
  for (size_t i = 0; i < n; ++i) out.faces[i] = get_u32(p + 4 * i);
  for (size_t i = 0; i < n; ++i) out.entries[i].patch = get_u32(p + 4 * n + 4 * i);
  for (size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) {
      const unsigned char* q = p + 8 * n + 24 * i + 8 * size_t(k);
      out.entries[i].uv[size_t(k)] = glm::vec2(get_f32(q), get_f32(q + 4));
    }
  for (size_t i = 0; i < n; ++i) {
    const unsigned char* q = p + 32 * n + 12 * i;
    out.entries[i].q = {get_f32(q), get_f32(q + 4), get_f32(q + 8)};
  }
  return out;
}

uint64_t state_hash(const std::vector<FaceEntry>& entries,
                    const std::vector<std::pair<PatchId, const Image*>>& used,
                    const std::vector<RefineRecord>& records, const std::vector<uint8_t>& retired) {
  StateHasher h;  // the engine's own (server/core/state_hash.h)
  for (const RefineRecord& r : records) h.refinement(r.face, r.edge, r.vertex, r.position);
  for (size_t f = 0; f < entries.size(); ++f)
    if (!(f < retired.size() && retired[f])) h.face(entries[f].patch, entries[f].uv, entries[f].q);
  for (const auto& [id, img] : used) h.patch(id, *img);
  return h.value();
}

std::string hash_hex(uint64_t h) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

}  // namespace chameleon::protocol
