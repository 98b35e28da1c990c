#include "draco_codec.h"

#include <draco/compression/decode.h>
#include <draco/compression/encode.h>
#include <draco/mesh/mesh.h>

#include "draco_guard.h"

namespace chameleon {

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
