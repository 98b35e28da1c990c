// Client -> server session messages (PROTOCOL.md §9.4): one decoder into a variant of message
// types, so the transport only routes them. Safe on any input: never throws; every problem is a
// DecodeError with the code and reason PROTOCOL.md names (the first problem found).
#pragma once
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <variant>

#include "ops_json.h"
#include "session_out.h"

namespace chameleon::protocol {

struct OpMessage {
  Operation op;
};
struct PickMessage {
  PickQuery query;
};
struct HashMessage {};
struct PingMessage {};
struct RenameMessage {
  std::string name;  // 1..200 bytes
};
// Document settings, the same for every client and stored (PROTOCOL.md §9.4): "up", the axis
// the preset views keep up ("y" or "z"), and "texel_floor" (0, or 256..16384); a message
// changes the ones it names (at least one).
struct SettingsMessage {
  std::optional<std::string> up;
  std::optional<int> texel_floor;
};
// Presence: the fields it sets, validated ("name" <= 64 bytes, "color" as "#rrggbb" lower-case,
// "cursor" [x,y,z] finite or null); fields it does not name are absent.
struct PresenceMessage {
  PresenceState state;
};
using ClientMessage =
    std::variant<OpMessage, PickMessage, HashMessage, PingMessage, RenameMessage, SettingsMessage, PresenceMessage>;

struct DecodedMessage {
  RequestId id;                 // the request id (number or string) when the message has one
  std::string type;             // "type", when it is a string ("" otherwise)
  std::variant<ClientMessage, DecodeError> body;
};

// The body of PATCH /api/documents/ID (§9.1), {"name":…}: the new name (1..200 bytes), or
// a bad_request error.
std::variant<std::string, DecodeError> decode_rename_body(std::string_view body);

// One text message. `max_stroke_points`: the server's limit on a stroke's points
// (too_many_points past it).
DecodedMessage decode_client_message(std::string_view text, size_t max_stroke_points);

}  // namespace chameleon::protocol
