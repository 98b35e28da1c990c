// The server's session messages as JSON text (PROTOCOL.md §7, §9.2, §9.5, §9.9). nlohmann's
// objects keep their keys sorted, so the order of the fields on the wire is the same whatever the
// order they are set in here.
#include "session_out.h"

#include <algorithm>
#include <cmath>

#include "ops_json.h"
#include "wire.h"

namespace chameleon::protocol {

using nlohmann::json;

// ---- request ids and close codes -----------------------------------------------------------

RequestId RequestId::from_json(const json& j) {
  RequestId id;
  if (j.is_number_unsigned()) id.v_ = j.get<uint64_t>();
  else if (j.is_number_integer()) id.v_ = j.get<int64_t>();
  else if (j.is_number_float()) id.v_ = j.get<double>();
  else if (j.is_string()) id.v_ = j.get<std::string>();
  return id;
}

json RequestId::to_json() const {
  return std::visit(
      [](const auto& v) -> json {
        if constexpr (std::is_same_v<std::decay_t<decltype(v)>, std::monostate>) return nullptr;
        else return json(v);
      },
      v_);
}

const char* close_reason(CloseCode c) {
  switch (c) {
    case CloseCode::normal: return "";
    case CloseCode::going_away: return "server shutting down";
    case CloseCode::protocol_error: return "protocol error";
    case CloseCode::invalid_payload: return "invalid UTF-8";
    case CloseCode::too_slow: return "too slow";
    case CloseCode::message_too_big: return "message too big";
    case CloseCode::damaged: return "document damaged";
    case CloseCode::try_again_later: return "try again later";
    case CloseCode::moved: return "document moved";
    case CloseCode::unknown_document: return "unknown document";
    case CloseCode::deleted: return "document deleted";
  }
  return "";
}

// ---- shared parts ----------------------------------------------------------------------------

namespace {

json settings_json(const DocumentSettings& s) { return json{{"up", s.up}, {"texel_floor", s.texel_floor}}; }

json eraser_json(const Eraser& e) { return e.colour ? json(color_to_hex(*e.colour)) : json("texture"); }

json limits_json(const SessionLimits& l) {
  return json{{"message_bytes", l.message_bytes},
              {"stroke_points", l.stroke_points},
              {"ops_per_second", l.ops_per_second},
              {"queue_bytes", l.queue_bytes},
              {"upload_bytes", l.upload_bytes},
              {"presence_per_second", l.presence_per_second},
              {"undo_bytes", l.undo_bytes},
              {"undo_steps", l.undo_steps},
              {"max_faces", l.max_faces},
              {"max_vertices", l.max_vertices},
              {"max_texture_pixels", l.max_texture_pixels},
              {"max_coordinate", l.max_coordinate},
              {"max_viewport_pixels", l.max_viewport_pixels},
              {"max_brush_pixels", l.max_brush_pixels},
              {"max_connections", l.max_connections},
              {"max_documents", l.max_documents}};
}

template <class T>
json array_of(std::span<const T> values) {
  json a = json::array();
  for (const T& v : values) a.push_back(v);
  return a;
}

double round_us(double ms) { return std::round(ms * 1000.0) / 1000.0; }

}  // namespace

std::string encode(const DocumentSettings& s) { return dump_json(settings_json(s)); }

DocumentSettings decode_settings(std::string_view text) {
  DocumentSettings s;
  const json j = json::parse(text, nullptr, false);
  if (j.is_object() && j.contains("up") && (j["up"] == "y" || j["up"] == "z")) s.up = j["up"].get<std::string>();
  if (j.is_object() && j.contains("texel_floor") && j["texel_floor"].is_number_integer()) {
    const int64_t f = j["texel_floor"].get<int64_t>();
    if (f == 0 || (f >= kMinTexelFloor && f <= kMaxTexelFloor)) s.texel_floor = int(f);
  }
  return s;
}

void PresenceState::merge(const PresenceState& newer) {
  if (newer.name) name = newer.name;
  if (newer.color) color = newer.color;
  if (newer.cursor) cursor = newer.cursor;
}

// ---- server -> client messages ---------------------------------------------------------------

std::string encode(const WelcomeMessage& m) {
  json j = {{"type", "welcome"},       {"v", kSessionVersion},  {"doc", m.doc},
            {"name", m.name},          {"client", m.client},    {"user", m.user},
            {"seq", m.seq},            {"faces", m.faces},      {"vertices", m.vertices},
            {"base", color_to_hex(m.base)}, {"limits", limits_json(m.limits)},
            {"settings", settings_json(m.settings)}, {"eraser", eraser_json(m.eraser)}};
  if (!m.server.empty()) j["server"] = m.server;
  if (!m.sample.empty()) j["sample"] = m.sample;
  return dump_json(j);
}

std::string encode(const RefineMessage& m) {
  json a = json::array();
  for (const Refinement& r : m.records)
    a.push_back(json::array({r.face, int(r.edge), r.vertex, r.position.x, r.position.y, r.position.z}));
  return dump_json(json{{"type", "refine"}, {"seq", m.seq}, {"records", std::move(a)}});
}

std::string encode(const SnapshotMessage& m) {
  return dump_json({{"type", "snapshot"}, {"seq", m.seq}, {"patches", m.patches}});
}

std::string encode(const DeltaMessage& m) {
  json j = {{"type", "delta"},    {"seq", m.seq},     {"op", op_name(m.op)},        {"user", m.user},
            {"client", m.client}, {"faces", m.faces}, {"patches", array_of(m.patches)}};
  j["apply_ms"] = round_us(m.apply_ms);
  j["queue_ms"] = round_us(m.queue_ms);
  if (m.target_seq) j["target_seq"] = *m.target_seq;
  if (!m.targets.empty()) j["targets"] = array_of(m.targets);
  if (m.gesture) j["gesture"] = m.gesture;
  if (m.base) j["base"] = color_to_hex(*m.base), j["eraser"] = eraser_json(m.eraser);
  if (!m.boundaries.empty()) {
    json b = json::array();
    for (const BoundaryChange& c : m.boundaries) b.push_back(json::array({c.a, c.b, c.after}));
    j["boundaries"] = std::move(b);
  }
  return dump_json(j);
}

std::string encode(const AckMessage& m) {
  json j = {{"type", "ack"}, {"id", m.id.to_json()}};
  if (m.seq) j["seq"] = *m.seq;
  return dump_json(j);
}

std::string encode(const PickReply& m) {
  json j = {{"type", "pick"}, {"id", m.id.to_json()}, {"hit", m.color.has_value()}};
  if (m.color) {
    j["color"] = color_to_hex(*m.color);
    if (m.face) j["face"] = *m.face;
    // Painted material there (cover at least a half): the values a stroke would paint again.
    json mat = json::object();
    const Rgba8 s = m.channels[0], e = m.channels[1];
    auto round2 = [](double v) { return std::round(v * 100.0) / 100.0; };
    if (s.g >= 128) mat["roughness"] = round2(std::min(1.0, double(s.r) / double(s.g)));
    if (s.a >= 128) mat["metalness"] = round2(std::min(1.0, double(s.b) / double(s.a)));
    if (e.a >= 128) {
      // rgb / cover is the sRGB encoding of the emitted linear colour x strength / 8.
      auto lin = [](double c) { return c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4); };
      auto enc = [](double c) { return c <= 0.0031308 ? c * 12.92 : 1.055 * std::pow(c, 1.0 / 2.4) - 0.055; };
      const double l[3] = {lin(std::min(1.0, e.r / double(e.a))), lin(std::min(1.0, e.g / double(e.a))), lin(std::min(1.0, e.b / double(e.a)))};
      const double top = std::max({l[0], l[1], l[2]});
      Rgba8 c{0, 0, 0, 255};
      if (top > 0) {
        uint8_t* lanes[3] = {&c.r, &c.g, &c.b};
        for (int k = 0; k < 3; ++k) *lanes[k] = uint8_t(std::lround(std::clamp(enc(l[k] / top), 0.0, 1.0) * 255.0));
      }
      mat["emission"] = color_to_hex(c);
      mat["emission_strength"] = std::round(top * 8.0 * 10.0) / 10.0;
    }
    if (!mat.empty()) j["material"] = std::move(mat);
  }
  return dump_json(j);
}

std::string encode(const HashReply& m) {
  return dump_json({{"type", "hash"}, {"id", m.id.to_json()}, {"seq", m.seq}, {"hash", hash_hex(m.hash)}});
}

std::string encode(const PongMessage& m) { return dump_json({{"type", "pong"}, {"id", m.id.to_json()}}); }

std::string encode(const ClosedMessage& m) {
  const char* why = m.reason == ClosedReason::moved ? "moved" : m.reason == ClosedReason::unavailable ? "unavailable" : "deleted";
  return dump_json({{"type", "closed"}, {"reason", why}});
}

std::string encode(const RenamedMessage& m) { return dump_json({{"type", "renamed"}, {"name", m.name}}); }

std::string encode(const SettingsChangedMessage& m) {
  json j = settings_json(m.settings);
  j["type"] = "settings";
  return dump_json(j);
}

std::string encode(const UndoDepthMessage& m) {
  return dump_json({{"type", "undo_depth"}, {"user", m.user}, {"depth", m.depth}, {"reason", "memory"}});
}

std::string encode(const PeerPresenceMessage& m) {
  json j = {{"type", "presence"}, {"client", m.client}, {"user", m.user}};
  const PresenceState& s = *m.state;
  if (s.name) j["name"] = *s.name;
  if (s.color) j["color"] = *s.color;
  if (s.cursor) j["cursor"] = *s.cursor ? json(**s.cursor) : json(nullptr);
  return dump_json(j);
}

std::string encode(const LeaveMessage& m) { return dump_json({{"type", "leave"}, {"client", m.client}}); }

std::string encode(const ErrorMessage& m) { return dump_json(error_json(m.error, m.id)); }

// ---- HTTP API bodies -------------------------------------------------------------------------

std::string encode(const DocumentInfo& d) {
  json j = {{"id", d.id},   {"name", d.name},       {"faces", d.faces},     {"vertices", d.vertices},
            {"seq", d.seq}, {"patches", d.patches}, {"clients", d.clients}};
  if (!d.notes.empty()) j["notes"] = d.notes;
  return dump_json(j);
}

std::string encode(const AtlasInfo& a) {
  return dump_json({{"width", a.width},       {"height", a.height},     {"max_size", a.max_size},
                    {"scale", a.scale},       {"patches", a.patches},   {"efficiency", a.efficiency}});
}

// ---- errors and JSON text --------------------------------------------------------------------

json error_json(const Error& e, const RequestId& id) {
  return json{{"type", "error"}, {"id", id.to_json()}, {"code", e.code}, {"reason", e.reason}};
}

std::string http_error_body(const Error& e) { return dump_json({{"code", e.code}, {"reason", e.reason}}); }

std::string dump_json(const json& j) { return j.dump(-1, ' ', false, json::error_handler_t::replace); }

}  // namespace chameleon::protocol
