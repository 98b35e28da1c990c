#include "draco_codec.h"

#include <cmath>

#include <draco/compression/decode.h>
#include <draco/compression/encode.h>
#include <draco/mesh/mesh.h>

#include "draco_guard.h"

namespace chameleon {

namespace {
// The bitstream of `dm`, or empty + *error.
std::string encode_with(draco::Encoder& enc, const draco::Mesh& dm, std::string* error) {
  draco::EncoderBuffer buf;
  const draco::Status st = enc.EncodeMeshToBuffer(dm, &buf);
  if (!st.ok()) {
    if (error) *error = std::string("draco: ") + st.error_msg();
    return {};
  }
  return std::string(buf.data(), buf.size());
}

// Adds `a` to `dm` (identity mapping over its points); its unique id, or -1 + *error.
int add_attribute(draco::Mesh& dm, const DracoAttribute& a, std::string* error) {
  using GA = draco::GeometryAttribute;
  const uint32_t n = uint32_t(dm.num_points());
  const GA::Type type = a.name == "POSITION"                 ? GA::POSITION
                        : a.name == "NORMAL"                 ? GA::NORMAL
                        : a.name.rfind("TEXCOORD_", 0) == 0  ? GA::TEX_COORD
                        : a.name.rfind("COLOR_", 0) == 0     ? GA::COLOR
                                                             : GA::GENERIC;
  if (a.ncomp < 1 || a.ncomp > 4 || !a.values || a.values->size() != size_t(n) * size_t(a.ncomp)) {
    if (error) *error = "draco: attribute " + a.name + " has the wrong size";
    return -1;
  }
  GA ga;
  if (a.integer)
    ga.Init(type, nullptr, int8_t(a.ncomp), draco::DT_UINT16, false, sizeof(uint16_t) * size_t(a.ncomp), 0);
  else
    ga.Init(type, nullptr, int8_t(a.ncomp), draco::DT_FLOAT32, false, sizeof(float) * size_t(a.ncomp), 0);
  const int att = dm.AddAttribute(ga, /*identity_mapping=*/true, n);
  draco::PointAttribute* pa = dm.attribute(att);
  std::vector<float> f(size_t(a.ncomp));
  std::vector<uint16_t> u(size_t(a.ncomp));
  for (uint32_t i = 0; i < n; ++i) {
    const double* v = a.values->data() + size_t(i) * size_t(a.ncomp);
    if (a.integer) {
      for (int k = 0; k < a.ncomp; ++k) u[size_t(k)] = uint16_t(std::lround(v[k]));
      pa->SetAttributeValue(draco::AttributeValueIndex(i), u.data());
    } else {
      for (int k = 0; k < a.ncomp; ++k) f[size_t(k)] = float(v[k]);
      pa->SetAttributeValue(draco::AttributeValueIndex(i), f.data());
    }
  }
  return int(pa->unique_id());
}

void set_quantization(draco::Encoder& enc, int position_bits) {
  if (position_bits > 0) enc.SetAttributeQuantization(draco::GeometryAttribute::POSITION, position_bits);
  enc.SetAttributeQuantization(draco::GeometryAttribute::NORMAL, 12);
  enc.SetAttributeQuantization(draco::GeometryAttribute::TEX_COORD, 16);
  enc.SetAttributeQuantization(draco::GeometryAttribute::COLOR, 10);
  enc.SetAttributeQuantization(draco::GeometryAttribute::GENERIC, 12);
}
}  // namespace

std::string encode_draco(const Mesh& mesh, int quantization_bits, std::string* error, bool sequential,
                         const std::vector<DracoAttribute>& extra, std::vector<int>* extra_ids) {
  draco::Mesh dm;
  const uint32_t n = uint32_t(mesh.positions.size());
  dm.set_num_points(n);
  draco::GeometryAttribute ga;
  ga.Init(draco::GeometryAttribute::POSITION, nullptr, 3, draco::DT_FLOAT32, false, sizeof(float) * 3, 0);
  const int att = dm.AddAttribute(ga, /*identity_mapping=*/true, n);
  draco::PointAttribute* pa = dm.attribute(att);
  for (uint32_t i = 0; i < n; ++i) pa->SetAttributeValue(draco::AttributeValueIndex(i), &mesh.positions[i][0]);
  if (extra_ids) extra_ids->clear();
  for (const DracoAttribute& a : extra) {
    const int id = add_attribute(dm, a, error);
    if (id < 0) return {};
    if (extra_ids) extra_ids->push_back(id);
  }
  dm.SetNumFaces(mesh.faces.size());
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    const glm::uvec3& t = mesh.faces[f];
    dm.SetFace(draco::FaceIndex(uint32_t(f)),
               {draco::PointIndex(t.x), draco::PointIndex(t.y), draco::PointIndex(t.z)});
  }
  draco::Encoder enc;
  set_quantization(enc, quantization_bits);
  enc.SetEncodingMethod(sequential ? draco::MESH_SEQUENTIAL_ENCODING : draco::MESH_EDGEBREAKER_ENCODING);
  enc.SetSpeedOptions(5, 5);
  return encode_with(enc, dm, error);
}


std::string encode_draco_primitive(const std::vector<DracoAttribute>& attrs, size_t points,
                                   const std::vector<uint32_t>& index, std::vector<int>& ids, size_t& decoded_points, size_t& decoded_faces,
                                   std::string* error) {
  draco::Mesh dm;
  const uint32_t n = uint32_t(points);
  dm.set_num_points(n);
  ids.clear();
  for (const DracoAttribute& a : attrs) {
    const int id = add_attribute(dm, a, error);
    if (id < 0) return {};
    ids.push_back(id);
  }
  dm.SetNumFaces(index.size() / 3);
  for (size_t t = 0; t + 2 < index.size(); t += 3)
    dm.SetFace(draco::FaceIndex(uint32_t(t / 3)),
               {draco::PointIndex(index[t]), draco::PointIndex(index[t + 1]), draco::PointIndex(index[t + 2])});
  draco::Encoder enc;
  set_quantization(enc, 16);
  enc.SetSpeedOptions(5, 5);
  std::string bytes = encode_with(enc, dm, error);
  if (bytes.empty()) return {};
  draco::DecoderBuffer back;
  back.Init(bytes.data(), bytes.size());
  draco::Decoder dec;
  auto decoded = dec.DecodeMeshFromBuffer(&back);
  if (!decoded.ok() || !decoded.value()) {
    if (error) *error = "draco: the encoded primitive does not decode";
    return {};
  }
  decoded_points = decoded.value()->num_points();
  decoded_faces = decoded.value()->num_faces();
  return bytes;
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

}  // namespace chameleon
