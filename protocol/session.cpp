#include "session.h"

#include <array>
#include <cmath>

namespace chameleon::protocol {

using nlohmann::json;

namespace {

DecodeError fail(std::string code, std::string reason) { return DecodeError{std::move(code), std::move(reason)}; }

std::variant<ClientMessage, DecodeError> decode_presence(const json& j) {
  PresenceMessage m;
  PresenceState& state = m.state;
  if (auto it = j.find("name"); it != j.end()) {
    if (!it->is_string()) return fail("bad_type", "presence name must be a string");
    if (it->get_ref<const std::string&>().size() > 64) return fail("bad_value", "presence name may be at most 64 bytes");
    state.name = it->get<std::string>();
  }
  if (auto it = j.find("color"); it != j.end()) {
    if (!it->is_string()) return fail("bad_type", "presence color must be a string \"#rrggbb\"");
    auto c = color_from_hex(it->get_ref<const std::string&>());
    if (!c) return fail("bad_value", "presence color must be \"#rrggbb\"");
    state.color = color_to_hex(*c);
  }
  if (auto it = j.find("cursor"); it != j.end()) {
    if (it->is_null()) {
      state.cursor.emplace(std::nullopt);
    } else {
      if (!it->is_array() || it->size() != 3) return fail("bad_type", "presence cursor must be [x,y,z] or null");
      std::array<double, 3> c{};
      for (size_t k = 0; k < 3; ++k) {
        const json& v = (*it)[k];
        if (!v.is_number()) return fail("bad_type", "presence cursor must hold numbers");
        const double d = v.get<double>();
        if (!std::isfinite(d) || std::fabs(d) > 3.0e38) return fail("bad_value", "presence cursor must be finite");
        c[k] = d;
      }
      state.cursor.emplace(c);
    }
  }
  return ClientMessage{std::move(m)};
}

std::variant<ClientMessage, DecodeError> decode_settings_message(const json& j) {
  SettingsMessage m;
  if (auto u = j.find("up"); u != j.end()) {
    if (!u->is_string()) return fail("bad_type", "up must be a string");
    const std::string& up = u->get_ref<const std::string&>();
    if (up != "y" && up != "z") return fail("bad_value", "up must be \"y\" or \"z\"");
    m.up = up;
  }
  if (auto f = j.find("texel_floor"); f != j.end()) {
    if (!f->is_number()) return fail("bad_type", "texel_floor must be a number (an atlas side in texels, or 0)");
    const double v = f->get<double>();
    if (!(v == 0.0 || (v >= kMinTexelFloor && v <= kMaxTexelFloor)) || v != std::floor(v))
      return fail("bad_value", "texel_floor must be 0 (as painted) or an integer in " + std::to_string(kMinTexelFloor) +
                                   ".." + std::to_string(kMaxTexelFloor));
    m.texel_floor = int(v);
  }
  if (!m.up && !m.texel_floor) return fail("missing_field", "a settings message names \"up\" or \"texel_floor\"");
  return ClientMessage{std::move(m)};
}

}  // namespace

std::variant<std::string, DecodeError> decode_rename_body(std::string_view body) {
  auto parsed = parse_json(body);
  const json* j = std::get_if<json>(&parsed);
  if (!j || !j->is_object() || !j->contains("name") || !(*j)["name"].is_string())
    return fail("bad_request", "body must be {\"name\":...}");
  std::string name = (*j)["name"].get<std::string>();
  if (name.empty() || name.size() > 200) return fail("bad_request", "name must be 1..200 bytes");
  return name;
}

DecodedMessage decode_client_message(std::string_view text, size_t max_stroke_points) {
  DecodedMessage out;
  auto parsed = parse_json(text);
  if (auto* e = std::get_if<DecodeError>(&parsed)) {
    out.body = *e;
    return out;
  }
  const json& j = std::get<json>(parsed);
  if (!j.is_object()) {
    out.body = fail("bad_type", "a message must be a JSON object, got " + std::string(j.type_name()));
    return out;
  }
  if (auto it = j.find("id"); it != j.end()) out.id = RequestId::from_json(*it);
  auto t = j.find("type");
  if (t == j.end()) {
    out.body = fail("missing_field", "missing field \"type\"");
    return out;
  }
  if (!t->is_string()) {
    out.body = fail("bad_type", "type must be a string");
    return out;
  }
  out.type = t->get<std::string>();
  const std::string& type = out.type;
  if (type == "op") {
    auto o = j.find("op");
    if (o == j.end()) {
      out.body = fail("missing_field", "missing field \"op\" (the operation)");
      return out;
    }
    auto op = decode_operation(*o);
    if (auto* e = std::get_if<DecodeError>(&op)) {
      out.body = *e;
      return out;
    }
    Operation& opv = std::get<Operation>(op);
    if (auto* s = std::get_if<StrokeOp>(&opv); s && s->points.size() > max_stroke_points) {
      out.body = fail("too_many_points", "a stroke may have at most " + std::to_string(max_stroke_points) + " points");
      return out;
    }
    out.body = ClientMessage{OpMessage{std::move(opv)}};
  } else if (type == "pick") {
    auto q = decode_pick(j);
    if (auto* e = std::get_if<DecodeError>(&q)) out.body = *e;
    else out.body = ClientMessage{PickMessage{std::get<PickQuery>(q)}};
  } else if (type == "hash") {
    out.body = ClientMessage{HashMessage{}};
  } else if (type == "ping") {
    out.body = ClientMessage{PingMessage{}};
  } else if (type == "rename") {
    auto n = j.find("name");
    if (n == j.end()) out.body = fail("missing_field", "missing field \"name\"");
    else if (!n->is_string()) out.body = fail("bad_type", "name must be a string");
    else if (const std::string& name = n->get_ref<const std::string&>(); name.empty() || name.size() > 200)
      out.body = fail("bad_value", "name must be 1..200 bytes");
    else out.body = ClientMessage{RenameMessage{name}};
  } else if (type == "settings") {
    out.body = decode_settings_message(j);
  } else if (type == "presence") {
    out.body = decode_presence(j);
  } else {
    out.body = fail("unknown_type", "unknown message type \"" + type.substr(0, 40) + "\"");
  }
  return out;
}

}  // namespace chameleon::protocol
