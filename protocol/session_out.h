// Server -> client session messages (PROTOCOL.md §9.2, §9.5, §9.9), the session's close codes
// (§9.6) and the one error envelope (§7): one struct per text message and one encode() per
// struct, so that the service fills typed values and never writes JSON itself. Every JSON text
// the server sends (WebSocket messages and HTTP API bodies) is written by dump_json() here.
// The binary messages (MESH, PATCH, FACES, EDGES) are wire.h's.
#pragma once
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <variant>
#include <vector>

#include <nlohmann/json.hpp>

#include "document.h"
#include "error.h"

namespace chameleon::protocol {

// ---- request ids and close codes -----------------------------------------------------------

// The "id" of a request (§9.4): a number or a string the client chose, echoed in its answer;
// absent (null in the answer) when the request had none or could not be parsed that far.
// Numbers keep their JSON kind (unsigned, negative, fractional), so the echo is byte-exact.
class RequestId {
 public:
  RequestId() = default;
  RequestId(std::nullptr_t) {}  // null: no id
  template <class T, std::enable_if_t<std::is_integral_v<T> && !std::is_same_v<T, bool>, int> = 0>
  RequestId(T n) {
    // As the JSON parser keeps them: a non-negative integer is unsigned.
    if constexpr (std::is_signed_v<T>) {
      if (n < 0) v_ = int64_t(n);
      else v_ = uint64_t(n);
    } else {
      v_ = uint64_t(n);
    }
  }
  RequestId(double d) : v_(d) {}
  RequestId(std::string s) : v_(std::move(s)) {}
  RequestId(const char* s) { if (s) v_ = std::string(s); }
  // The id of a decoded message's "id" field: a number or a string; anything else is absent.
  static RequestId from_json(const nlohmann::json& j);
  bool has_value() const { return v_.index() != 0; }
  nlohmann::json to_json() const;  // null when absent
  friend bool operator==(const RequestId&, const RequestId&) = default;

 private:
  std::variant<std::monostate, int64_t, uint64_t, double, std::string> v_;
};

// WebSocket close codes the server sends (PROTOCOL.md §9.6, the table "Close codes").
enum class CloseCode : uint16_t {
  normal = 1000,
  going_away = 1001,        // the server is shutting down
  protocol_error = 1002,    // a malformed frame (Beast sends it)
  invalid_payload = 1007,   // a text message that is not UTF-8 (Beast sends it)
  too_slow = 1008,          // the client's send queue overflowed
  message_too_big = 1009,   // a message over 64 times the message limit (Beast's read limit)
  damaged = 1011,           // the stored document is damaged
  try_again_later = 1013,   // the document cannot be loaded or stored just now
  moved = 4307,             // another server holds the document (§9.10)
  unknown_document = 4404,
  deleted = 4410,
};
constexpr uint16_t close_value(CloseCode c) { return uint16_t(c); }
// The reason the server puts in a close frame with that code ("document moved", ...).
const char* close_reason(CloseCode c);

// ---- shared parts ----------------------------------------------------------------------------

// Document settings (§9.4), the same for every client and stored: "up", the axis the preset
// views keep up; "texel_floor", the texel density under which no stroke paints, as the side of
// an atlas spread over the whole surface (0: as painted). The stored text is encode()'s;
// decode_settings() reads it (bad values: the defaults).
struct DocumentSettings {
  std::string up = "y";  // "y" or "z"
  int texel_floor = 0;   // 0, or kMinTexelFloor..kMaxTexelFloor
};
constexpr int kMinTexelFloor = 256, kMaxTexelFloor = 16384;
std::string encode(const DocumentSettings& s);
DocumentSettings decode_settings(std::string_view text);

// What the eraser paints back (welcome.eraser, delta.eraser): one colour, or the imported
// texture (nullopt, written "texture").
struct Eraser {
  std::optional<Rgba8> colour;
};

// welcome.limits: the §9.6 values in force.
struct SessionLimits {
  size_t message_bytes = 0, stroke_points = 0;
  double ops_per_second = 0;
  size_t queue_bytes = 0, upload_bytes = 0;
  double presence_per_second = 0;
  size_t undo_bytes = 0, undo_steps = 0;  // undo_bytes 0: no limit
  size_t max_faces = 0, max_vertices = 0;
  uint64_t max_texture_pixels = 0;
  double max_coordinate = 0;
  uint64_t max_viewport_pixels = 0, max_brush_pixels = 0;
  size_t max_connections = 0, max_documents = 0;
};

// A client's presence (§9.4): the fields it has set. `cursor` set to nullopt inside: off the model.
struct PresenceState {
  std::optional<std::string> name;
  std::optional<std::string> color;  // "#rrggbb", lower case
  std::optional<std::optional<std::array<double, 3>>> cursor;
  // Takes the fields `newer` sets (a field it does not set keeps its value).
  void merge(const PresenceState& newer);
};

// ---- server -> client messages (§9.5 unless noted) ------------------------------------------

struct WelcomeMessage {  // §9.2
  std::string doc, name;
  uint32_t client = 0, user = 0, seq = 0, faces = 0, vertices = 0;
  Rgba8 base{};
  SessionLimits limits;
  DocumentSettings settings;
  Eraser eraser;
  std::string server;  // empty: not written
  // The sample only: "stored" (its paint is kept like any document's) or "memory" (each server's
  // own, gone at a restart); empty: not written.
  std::string sample;
};
// The refinement records of an operation, or all of them in a snapshot (§9.9).
struct RefineMessage {
  uint32_t seq = 0;
  std::span<const Refinement> records;
};
struct SnapshotMessage {  // §9.2
  uint32_t seq = 0;
  size_t patches = 0;
};
struct DeltaMessage {
  uint32_t seq = 0;
  OpKind op = OpKind::stroke;
  uint32_t user = 0, client = 0;
  size_t faces = 0;
  std::span<const PatchId> patches;
  double apply_ms = 0, queue_ms = 0;  // written rounded to microseconds
  std::optional<uint64_t> target_seq;
  std::span<const uint64_t> targets;       // empty: not written
  uint64_t gesture = 0;                    // 0: not written
  std::optional<Rgba8> base;               // with it, `eraser`
  Eraser eraser;
  std::span<const BoundaryChange> boundaries;  // empty: not written
};
struct AckMessage {
  RequestId id;
  std::optional<uint32_t> seq;  // an operation's; a rename's or settings change's has none
};
struct PickReply {  // §5
  RequestId id;
  std::optional<Rgba8> color;    // nullopt: "hit":false
  std::optional<uint32_t> face;  // with a colour, when a face is under the point
  // The material channels' texels there (surface, emission: premultiplied pairs, §4.1
  // "Material"); the reply names a channel's value where it is mostly painted (cover >= 1/2).
  std::array<Rgba8, 2> channels{};
};
struct HashReply {  // §9.4
  RequestId id;
  uint64_t seq = 0, hash = 0;
};
struct PongMessage {
  RequestId id;
};
enum class ClosedReason { deleted, moved, unavailable };
struct ClosedMessage {
  ClosedReason reason = ClosedReason::deleted;
};
struct RenamedMessage {
  std::string name;
};
struct SettingsChangedMessage {
  DocumentSettings settings;
};
struct UndoDepthMessage {  // §9.7: user's undo depth shrank to keep history within memory
  uint32_t user = 0;
  size_t depth = 0;
};
struct PeerPresenceMessage {
  uint32_t client = 0, user = 0;
  const PresenceState* state = nullptr;  // not null
};
struct LeaveMessage {
  uint32_t client = 0;
};
// The one error envelope (§7): {"type":"error","id":…,"code":…,"reason":…}.
struct ErrorMessage {
  RequestId id;
  Error error;
};

std::string encode(const WelcomeMessage& m);
std::string encode(const RefineMessage& m);
std::string encode(const SnapshotMessage& m);
std::string encode(const DeltaMessage& m);
std::string encode(const AckMessage& m);
std::string encode(const PickReply& m);
std::string encode(const HashReply& m);
std::string encode(const PongMessage& m);
std::string encode(const ClosedMessage& m);
std::string encode(const RenamedMessage& m);
std::string encode(const SettingsChangedMessage& m);
std::string encode(const UndoDepthMessage& m);
std::string encode(const PeerPresenceMessage& m);
std::string encode(const LeaveMessage& m);
std::string encode(const ErrorMessage& m);

// ---- HTTP API bodies (§9.1) -------------------------------------------------------------------

// A document: POST /api/documents (201), GET and PATCH /api/documents/ID.
struct DocumentInfo {
  std::string id, name;
  size_t faces = 0, vertices = 0, patches = 0, clients = 0;
  uint64_t seq = 0;
  // The upload's answer only: what the file holds that painting does not change ("normal maps:
  // shown in the lit view and kept in the export; paint is colour only"); written when there is any.
  std::vector<std::string> notes;
};
std::string encode(const DocumentInfo& d);

// GET /api/documents/ID/atlas: what an export at this size gets.
struct AtlasInfo {
  int width = 0, height = 0, max_size = 0;
  double scale = 0;
  size_t patches = 0;
  double efficiency = 0;
};
std::string encode(const AtlasInfo& a);

// ---- errors and JSON text --------------------------------------------------------------------

// The error envelope as JSON ({"type":"error","id":…,"code":…,"reason":…}); encode(ErrorMessage)
// is its text.
nlohmann::json error_json(const Error& e, const RequestId& id = {});
// The body of an HTTP API error (§9.1): {"code":…,"reason":…}.
std::string http_error_body(const Error& e);

// The one way JSON becomes text here: compact, UTF-8 as is, invalid UTF-8 replaced (U+FFFD)
// rather than thrown on.
std::string dump_json(const nlohmann::json& j);

}  // namespace chameleon::protocol
