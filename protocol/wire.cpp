#include "wire.h"

#include "draco_guard.h"

#include <array>
#include <cassert>
#include <cstdio>
#include <utility>
#include <cstring>

#include <draco/compression/decode.h>
#include <draco/compression/encode.h>
#include <draco/mesh/mesh.h>

#include "png_codec.h"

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

uint64_t fnv(uint64_t h, const void* data, size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  return h;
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
  if (p[3] < 1 || p[3] > 3) return std::nullopt;
  return Header{Kind(p[3]), get_u32(p + 4), get_u32(p + 8), get_u32(p + 12)};
}

std::string encode_draco(const Mesh& mesh, int quantization_bits, std::string* error, bool sequential) {
  draco::Mesh dm;
  const uint32_t n = uint32_t(mesh.positions.size());
  dm.set_num_points(n);
  draco::GeometryAttribute ga;
  ga.Init(draco::GeometryAttribute::POSITION, nullptr, 3, draco::DT_FLOAT32, false, sizeof(float) * 3, 0);
  const int att = dm.AddAttribute(ga, /*identity_mapping=*/true, n);
  draco::PointAttribute* pa = dm.attribute(att);
  for (uint32_t i = 0; i < n; ++i) pa->SetAttributeValue(draco::AttributeValueIndex(i), &mesh.positions[i][0]);
  dm.SetNumFaces(mesh.faces.size());
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const glm::uvec3& t = mesh.faces[f];
    dm.SetFace(draco::FaceIndex(uint32_t(f)),
               {draco::PointIndex(t.x), draco::PointIndex(t.y), draco::PointIndex(t.z)});
  }
  draco::Encoder enc;
  if (quantization_bits > 0) enc.SetAttributeQuantization(draco::GeometryAttribute::POSITION, quantization_bits);
  enc.SetEncodingMethod(sequential ? draco::MESH_SEQUENTIAL_ENCODING : draco::MESH_EDGEBREAKER_ENCODING);
  enc.SetSpeedOptions(5, 5);
  draco::EncoderBuffer buf;
  const draco::Status st = enc.EncodeMeshToBuffer(dm, &buf);
  if (!st.ok()) {
    if (error) *error = std::string("draco: ") + st.error_msg();
    return {};
  }
  return std::string(buf.data(), buf.size());
}

std::string mesh_message(uint32_t seq, uint32_t faces, uint32_t points, const std::string& draco) {
  std::string out;
  out.reserve(kHeaderBytes + draco.size());
  put_header(out, {Kind::Mesh, seq, faces, points});
  out += draco;
  return out;
}

std::string patch_message(const Patch& patch, uint32_t seq, int png_level) {
  assert(patch.id <= 0xffffffffu && "patch_message(): patch id over 32 bits");
  std::string png = encode_png(patch.image, png_level);
  std::string out;
  out.reserve(kHeaderBytes + png.size());
  put_header(out, {Kind::Patch, seq, uint32_t(patch.id),
                   (uint32_t(patch.image.width) & 0xffff) | (uint32_t(patch.image.height) << 16)});
  out += png;
  return out;
}

std::string faces_message(uint32_t seq, bool snapshot, const std::vector<uint32_t>& faces,
                          const std::vector<FaceEntry>& entries) {
  std::string out;
  out.reserve(kHeaderBytes + faces.size() * kFaceBytes);
  put_header(out, {Kind::Faces, seq, uint32_t(faces.size()), snapshot ? 1u : 0u});
  for (uint32_t f : faces) put_u32(out, f);
  for (uint32_t f : faces) put_u32(out, uint32_t(entries[f].patch));
  for (uint32_t f : faces)
    for (const glm::vec2& uv : entries[f].uv) {
      put_f32(out, uv.x);
      put_f32(out, uv.y);
    }
  for (uint32_t f : faces)
    for (float q : entries[f].q) put_f32(out, q);
  return out;
}

std::string faces_message(uint32_t seq, const std::vector<FaceChange>& changes) {
  std::string out;
  out.reserve(kHeaderBytes + changes.size() * kFaceBytes);
  put_header(out, {Kind::Faces, seq, uint32_t(changes.size()), 0u});
  for (const FaceChange& c : changes) put_u32(out, c.face);
  for (const FaceChange& c : changes) put_u32(out, uint32_t(c.after.patch));
  for (const FaceChange& c : changes)
    for (const glm::vec2& uv : c.after.uv) {
      put_f32(out, uv.x);
      put_f32(out, uv.y);
    }
  for (const FaceChange& c : changes)
    for (float q : c.after.q) put_f32(out, q);
  return out;
}

std::optional<DecodedMesh> decode_draco(std::string_view bytes, std::string* error) {
  if (std::string why = draco_size_problem(bytes); !why.empty()) {
    if (error) *error = "draco: " + why;
    return std::nullopt;
  }
  draco::DecoderBuffer buf;
  buf.Init(bytes.data(), bytes.size());
  draco::Decoder dec;
  auto res = dec.DecodeMeshFromBuffer(&buf);
  if (!res.ok()) {
    if (error) *error = std::string("draco: ") + res.status().error_msg();
    return std::nullopt;
  }
  const std::unique_ptr<draco::Mesh> m = std::move(res).value();
  const draco::PointAttribute* pa = m->GetNamedAttribute(draco::GeometryAttribute::POSITION);
  if (!pa) {
    if (error) *error = "draco: no POSITION attribute";
    return std::nullopt;
  }
  DecodedMesh out;
  out.positions.resize(m->num_points());
  for (uint32_t i = 0; i < m->num_points(); ++i) {
    float v[3] = {0, 0, 0};
    pa->ConvertValue<float, 3>(pa->mapped_index(draco::PointIndex(i)), v);
    out.positions[i] = glm::vec3(v[0], v[1], v[2]);
  }
  out.faces.resize(m->num_faces());
  for (uint32_t f = 0; f < m->num_faces(); ++f) {
    const auto& t = m->face(draco::FaceIndex(f));
    out.faces[f] = glm::uvec3(t[0].value(), t[1].value(), t[2].value());
  }
  return out;
}

std::optional<DecodedFaces> decode_faces(std::string_view message) {
  auto h = parse_header(message);
  if (!h || h->kind != Kind::Faces) return std::nullopt;
  const uint64_t n = h->a;
  if (message.size() != kHeaderBytes + n * kFaceBytes) return std::nullopt;
  const auto* p = reinterpret_cast<const unsigned char*>(message.data()) + kHeaderBytes;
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
  uint64_t h = 0xcbf29ce484222325ull;
  for (const RefineRecord& r : records) {
    const uint32_t w[3] = {r.face, r.edge, r.vertex};
    h = fnv(h, w, sizeof w);
    h = fnv(h, &r.position, sizeof r.position);
  }
  for (size_t f = 0; f < entries.size(); ++f) {
    if (f < retired.size() && retired[f]) continue;
    const FaceEntry& e = entries[f];
    const uint64_t id = e.patch;
    h = fnv(h, &id, sizeof id);
    h = fnv(h, e.uv.data(), sizeof e.uv);
    h = fnv(h, e.q.data(), sizeof e.q);
  }
  for (const auto& [id, img] : used) {
    const uint64_t id64 = id;
    h = fnv(h, &id64, sizeof id64);
    const int32_t wh[2] = {img->width, img->height};
    h = fnv(h, wh, sizeof wh);
    h = fnv(h, img->pixels.data(), img->pixels.size() * sizeof(Rgba8));
  }
  return h;
}

std::string hash_hex(uint64_t h) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

}  // namespace chameleon::protocol
