// Client -> server session messages (PROTOCOL.md §9.4): one decoder into a variant of message
// types, so the transport only routes them. Safe on any input: never throws; every problem is a
// DecodeError with the code and reason PROTOCOL.md names (the first problem found).
#pragma once
#include <cstddef>
#include <string>
#include <string_view>
#include <variant>

#include <nlohmann/json.hpp>

#include "ops_json.h"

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
// Document settings, the same for every client and stored (PROTOCOL.md §9.4): today "up", the
// axis the preset views keep up ("y" or "z").
struct SettingsMessage {
  std::string up;  // "y" or "z"
};
// Presence: the fields it sets, validated ("name" <= 64 bytes, "color" as "#rrggbb" lower-case,
// "cursor" [x,y,z] finite or null); fields it does not name are absent.
struct PresenceMessage {
  nlohmann::json state = nlohmann::json::object();
};
using ClientMessage =
    std::variant<OpMessage, PickMessage, HashMessage, PingMessage, RenameMessage, SettingsMessage, PresenceMessage>;

struct DecodedMessage {
  nlohmann::json id = nullptr;  // the request id (number or string) when the message has one
  std::string type;             // "type", when it is a string ("" otherwise)
  std::variant<ClientMessage, DecodeError> body;
};

// One text message. `max_stroke_points`: the server's limit on a stroke's points
// (too_many_points past it).
DecodedMessage decode_client_message(std::string_view text, size_t max_stroke_points);

// {"type":"error","id":…,"code":…,"reason":…}
nlohmann::json error_json(const nlohmann::json& id, const std::string& code, const std::string& reason);

}  // namespace chameleon::protocol
