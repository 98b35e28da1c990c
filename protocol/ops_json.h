// JSON encodings of the engine's operations, cameras and the eye-dropper query (protocol v1).
// The written spec is protocol/PROTOCOL.md; keep the two in step.
//
// Every decoder here is total: it never throws and never crashes, whatever the input. A bad input
// gives a DecodeError with a stable machine code and a human reason naming the field.
#pragma once
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>

#include <glm/glm.hpp>
#include <nlohmann/json.hpp>

#include "error.h"
#include "ops.h"

namespace chameleon::protocol {

// The session's version ("v" of welcome) is kSessionVersion in wire.h: one constant for the wire.

// Limits of the wire format (the engine's own limits, kMaxRadius, kMaxStrokePoints and
// kMaxViewport, live in ops.h).
constexpr size_t kMaxJsonDepth = 512;              // nesting of arrays/objects in one text
constexpr size_t kMaxMessageBytes = 4u << 20;      // one WebSocket text message (server enforces)
constexpr size_t kMaxBoundaryEdges = 1u << 17;     // edges in one boundary operation (fits one message)
constexpr double kMaxScreenCoordinate = 1e6;       // |x|, |y| of a screen point, in pixels

// Error codes (DecodeError::code).
namespace code {
inline constexpr const char* kBadJson = "bad_json";           // not JSON, or nests too deep
inline constexpr const char* kBadType = "bad_type";           // a field has the wrong JSON type
inline constexpr const char* kBadValue = "bad_value";         // right type, value out of range
inline constexpr const char* kMissingField = "missing_field"; // a required field is absent
inline constexpr const char* kUnknownOp = "unknown_op";       // "op" names no operation
inline constexpr const char* kTooManyPoints = "too_many_points";
inline constexpr const char* kTooManyEdges = "too_many_edges";
inline constexpr const char* kBadCamera = "bad_camera";       // matrices malformed or singular
}  // namespace code

using DecodeError = Error;

// Eye dropper: {"op":"pick","camera":…,"point":[x,y]} -> the colour under the point.
struct PickQuery {
  Camera camera;
  glm::vec2 point{0.0f};
};

// Parses one JSON text safely: never throws; rejects nesting deeper than kMaxJsonDepth before
// parsing, and reports nlohmann's message (with line and column) as the reason. A number too
// large for a double ("1e999") gives code "bad_value"; every other failure "bad_json".
std::variant<nlohmann::json, DecodeError> parse_json(std::string_view text);

// Operations.
std::variant<Operation, DecodeError> decode_operation(const nlohmann::json& j);
std::variant<Operation, DecodeError> decode_operation(std::string_view text);
nlohmann::json encode_operation(const Operation& op);

// Cameras: {"view":[16],"proj":[16],"width":W,"height":H}, column-major.
std::variant<Camera, DecodeError> decode_camera(const nlohmann::json& j);
nlohmann::json encode_camera(const Camera& camera);

// Eye-dropper query. "op" may be absent; if present it must be "pick".
std::variant<PickQuery, DecodeError> decode_pick(const nlohmann::json& j);
std::variant<PickQuery, DecodeError> decode_pick(std::string_view text);
nlohmann::json encode_pick(const PickQuery& q);

// Colours: "#rrggbb" (hex digits in either case) <-> Rgba8 with a = 255.
std::optional<Rgba8> color_from_hex(std::string_view s);
std::string color_to_hex(Rgba8 c);  // lower-case "#rrggbb"; alpha is not written

// True when the camera would be rejected as singular (non-finite entries, or
// |det(proj*view)| below 1e-9 of the product of its column lengths).
bool camera_is_singular(const glm::mat4& view, const glm::mat4& proj);

}  // namespace chameleon::protocol
