#include "ops_json.h"

#include <charconv>
#include <cmath>
#include <exception>
#include <limits>
#include <new>

#include <glm/gtc/type_ptr.hpp>

namespace chameleon::protocol {
namespace {

using nlohmann::json;

// ---------------------------------------------------------------------------------------------
// Small helpers

// Shortest decimal that round-trips: "3", "-0.5", "1e+30", "inf".
std::string fmt_num(double v) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, res.ptr);
}

// A float as the double with the shortest decimal form, so that encoded JSON reads "0.1", not
// "0.10000000149011612"; converting it back to float gives the same float.
double nice_double(float f) {
  if (!std::isfinite(f)) return double(f);
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof buf, f);
  double d = 0.0;
  auto back = std::from_chars(buf, res.ptr, d);
  if (back.ec != std::errc()) return double(f);
  return d;
}

// A short, printable rendering of a JSON value for error reasons.
std::string show(const json& v) {
  std::string s;
  try {
    s = v.dump(-1, ' ', true, json::error_handler_t::replace);
  } catch (...) {
    s = v.type_name();
  }
  if (s.size() > 40) s = s.substr(0, 37) + "...";
  return s;
}

DecodeError err(const char* code, std::string reason) { return DecodeError{code, std::move(reason)}; }

const json* field(const json& obj, const char* name) {
  auto it = obj.find(name);
  return it == obj.end() ? nullptr : &*it;
}

std::string type_of(const json& v) { return v.type_name(); }

// Reads an integer (3 and 3.0 both count; 3.5 does not) within [lo, hi].
std::optional<DecodeError> read_int(const json& v, const std::string& what, int64_t lo, int64_t hi,
                                    int64_t& out) {
  if (!v.is_number()) return err(code::kBadType, what + " must be an integer, got " + type_of(v));
  auto range_err = [&](const std::string& got) {
    return err(code::kBadValue, what + " must be an integer in " + std::to_string(lo) + ".." +
                                    std::to_string(hi) + ", got " + got);
  };
  if (v.is_number_unsigned()) {
    uint64_t u = v.get<uint64_t>();
    if (u > uint64_t(hi)) return range_err(std::to_string(u));
    out = int64_t(u);
  } else if (v.is_number_integer()) {
    int64_t i = v.get<int64_t>();
    if (i < lo || i > hi) return range_err(std::to_string(i));
    out = i;
  } else {
    double d = v.get<double>();
    if (!std::isfinite(d) || d != std::floor(d)) return range_err(fmt_num(d));
    if (d < double(lo) || d > double(hi)) return range_err(fmt_num(d));
    out = int64_t(d);
  }
  if (out < lo || out > hi) return range_err(std::to_string(out));
  return std::nullopt;
}

// A screen point [x, y]: exactly two finite numbers within +-kMaxScreenCoordinate.
std::optional<DecodeError> read_point(const json& v, const std::string& what, glm::vec2& out) {
  if (!v.is_array() || v.size() != 2 || !v[0].is_number() || !v[1].is_number())
    return err(code::kBadType, what + " is not an array of 2 numbers (got " + show(v) + ")");
  for (int k = 0; k < 2; ++k) {
    double d = v[size_t(k)].get<double>();
    if (!std::isfinite(d) || std::fabs(d) > kMaxScreenCoordinate)
      return err(code::kBadValue, what + " must hold finite coordinates within +-" +
                                      fmt_num(kMaxScreenCoordinate) + " px, got " + fmt_num(d));
    out[k] = float(d);
  }
  return std::nullopt;
}

std::optional<DecodeError> read_color(const json& obj, Rgba8& out) {
  const json* c = field(obj, "color");
  if (!c) return err(code::kMissingField, "missing field \"color\" (\"#rrggbb\")");
  if (!c->is_string())
    return err(code::kBadType, "color must be a string \"#rrggbb\", got " + type_of(*c));
  auto rgba = color_from_hex(c->get_ref<const std::string&>());
  if (!rgba) return err(code::kBadValue, "color must be \"#rrggbb\" (6 hex digits), got " + show(*c));
  out = *rgba;
  return std::nullopt;
}

std::optional<DecodeError> read_optional_bool(const json& obj, const char* name, bool& out) {
  const json* v = field(obj, name);
  if (!v) return std::nullopt;
  if (!v->is_boolean())
    return err(code::kBadType, std::string(name) + " must be true or false, got " + type_of(*v));
  out = v->get<bool>();
  return std::nullopt;
}

std::optional<DecodeError> read_matrix(const json& cam, const char* name, glm::mat4& out) {
  const json* m = field(cam, name);
  std::string what = std::string("camera.") + name;
  if (!m) return err(code::kMissingField, "missing field \"" + what + "\" (16 numbers, column-major)");
  if (!m->is_array())
    return err(code::kBadType, what + " must be an array of 16 numbers, got " + type_of(*m));
  if (m->size() != 16)
    return err(code::kBadCamera,
               what + " must have 16 numbers (column-major 4x4), got " + std::to_string(m->size()));
  float e[16];
  for (size_t i = 0; i < 16; ++i) {
    const json& v = (*m)[i];
    std::string wi = what + "[" + std::to_string(i) + "]";
    if (!v.is_number()) return err(code::kBadType, wi + " must be a number, got " + type_of(v));
    double d = v.get<double>();
    if (!std::isfinite(d) || std::fabs(d) > double(std::numeric_limits<float>::max()))
      return err(code::kBadCamera, wi + " must be a finite number, got " + fmt_num(d));
    e[i] = float(d);
  }
  out = glm::make_mat4(e);
  return std::nullopt;
}

std::optional<DecodeError> read_camera_field(const json& obj, Camera& out) {
  const json* c = field(obj, "camera");
  if (!c) return err(code::kMissingField, "missing field \"camera\"");
  auto cam = decode_camera(*c);
  if (auto* e = std::get_if<DecodeError>(&cam)) return *e;
  out = std::get<Camera>(cam);
  return std::nullopt;
}

std::optional<DecodeError> read_mirror(const json& obj, char& out) {
  const json* m = field(obj, "mirror");
  if (!m) return std::nullopt;
  if (!m->is_string()) return err(code::kBadType, "mirror must be a string, got " + type_of(*m));
  const std::string& a = m->get_ref<const std::string&>();
  if (a != "x" && a != "y" && a != "z") return err(code::kBadValue, "mirror must be \"x\", \"y\" or \"z\"");
  out = a[0];
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Operations

// The material channels a stroke or fill paints (PROTOCOL.md §4.1 "Material"):
// "material": {"color": bool, "roughness": 0..1, "metalness": 0..1, "emission": "#rrggbb",
// "emission_strength": 0..8}, every member optional.
std::optional<DecodeError> read_material(const json& j, MaterialPaint& m) {
  const json* mj = field(j, "material");
  if (!mj) return std::nullopt;
  if (!mj->is_object()) return err(code::kBadType, "material must be an object, got " + type_of(*mj));
  for (const auto& [k, v] : mj->items())
    if (k != "color" && k != "roughness" && k != "metalness" && k != "emission" && k != "emission_strength")
      return err(code::kBadValue, "material has no member \"" + k + "\" (color, roughness, metalness, emission, emission_strength)");
  if (auto e = read_optional_bool(*mj, "color", m.color)) return *e;
  auto unit = [&](const char* name, std::optional<float>& out) -> std::optional<DecodeError> {
    const json* v = field(*mj, name);
    if (!v) return std::nullopt;
    if (!v->is_number()) return err(code::kBadType, std::string("material.") + name + " must be a number, got " + type_of(*v));
    const double d = v->get<double>();
    if (!(std::isfinite(d) && d >= 0.0 && d <= 1.0))
      return err(code::kBadValue, std::string("material.") + name + " must be in 0..1, got " + fmt_num(d));
    out = float(d);
    return std::nullopt;
  };
  if (auto e = unit("roughness", m.roughness)) return *e;
  if (auto e = unit("metalness", m.metalness)) return *e;
  if (const json* c = field(*mj, "emission")) {
    if (!c->is_string()) return err(code::kBadType, "material.emission must be a string \"#rrggbb\", got " + type_of(*c));
    auto rgba = color_from_hex(c->get_ref<const std::string&>());
    if (!rgba) return err(code::kBadValue, "material.emission must be \"#rrggbb\", got " + show(*c));
    m.emission = *rgba;
  }
  if (const json* v = field(*mj, "emission_strength")) {
    if (!v->is_number()) return err(code::kBadType, "material.emission_strength must be a number, got " + type_of(*v));
    const double d = v->get<double>();
    if (!(std::isfinite(d) && d >= 0.0 && d <= double(kEmissionRange)))
      return err(code::kBadValue, "material.emission_strength must be in 0..8, got " + fmt_num(d));
    if (!m.emission) return err(code::kBadValue, "material.emission_strength goes with material.emission");
    m.emission_strength = float(d);
  }
  if (!m.color && !m.channels())
    return err(code::kBadValue, "material paints nothing: colour off and no roughness, metalness or emission");
  return std::nullopt;
}

json material_json(const MaterialPaint& m) {
  json j = json::object();
  if (!m.color) j["color"] = false;
  if (m.roughness) j["roughness"] = nice_double(*m.roughness);
  if (m.metalness) j["metalness"] = nice_double(*m.metalness);
  if (m.emission) j["emission"] = color_to_hex(*m.emission), j["emission_strength"] = nice_double(m.emission_strength);
  return j;
}

// A stroke's screen tool (PROTOCOL.md §4.1): "tool" with its "blur" or "offset".
std::optional<DecodeError> read_tool(const json& j, StrokeOp& op) {
  if (const json* t = field(j, "tool")) {
    if (!t->is_string()) return err(code::kBadType, "tool must be a string, got " + type_of(*t));
    const std::string& name = t->get_ref<const std::string&>();
    if (name == "paint") op.tool = StrokeOp::Tool::paint;
    else if (name == "blur") op.tool = StrokeOp::Tool::blur;
    else if (name == "smudge") op.tool = StrokeOp::Tool::smudge;
    else if (name == "clone") op.tool = StrokeOp::Tool::clone;
    else return err(code::kBadValue, "tool must be \"paint\", \"blur\", \"smudge\" or \"clone\"");
  }
  if (const json* b = field(j, "blur")) {
    if (op.tool != StrokeOp::Tool::blur) return err(code::kBadValue, "\"blur\" goes with \"tool\":\"blur\"");
    if (!b->is_number()) return err(code::kBadType, "blur must be a number (px), got " + type_of(*b));
    const double v = b->get<double>();
    if (!(std::isfinite(v) && v >= 0.5 && v <= 64.0)) return err(code::kBadValue, "blur must be in 0.5..64 px, got " + fmt_num(v));
    op.blur = float(v);
  }
  if (const json* o = field(j, "offset")) {
    if (op.tool != StrokeOp::Tool::clone) return err(code::kBadValue, "\"offset\" goes with \"tool\":\"clone\"");
    if (auto e = read_point(*o, "offset", op.offset)) return *e;
  } else if (op.tool == StrokeOp::Tool::clone) {
    return err(code::kMissingField, "a clone needs \"offset\" ([dx,dy] px: where its source is)");
  }
  return std::nullopt;
}

std::variant<Operation, DecodeError> decode_stroke(const json& j) {
  StrokeOp op;
  if (auto e = read_camera_field(j, op.camera)) return *e;

  const json* pts = field(j, "points");
  if (!pts) return err(code::kMissingField, "missing field \"points\" ([[x,y],...])");
  if (!pts->is_array())
    return err(code::kBadType, "points must be an array of [x,y] pairs, got " + type_of(*pts));
  if (pts->empty()) return err(code::kBadValue, "points must hold at least 1 point, got 0");
  if (pts->size() > kMaxStrokePoints)
    return err(code::kTooManyPoints, "points must hold at most " + std::to_string(kMaxStrokePoints) +
                                         " points, got " + std::to_string(pts->size()));
  op.points.resize(pts->size());
  // A point is [x, y], or [x, y, pressure] from a pen (pressure 0..1), or with further numbers
  // (a pen's tilt), which are ignored. Points without pressure in a stroke with some count as 1.
  bool any_pressure = false;
  std::vector<float> pressure(pts->size(), 1.0f);
  for (size_t i = 0; i < pts->size(); ++i) {
    const json& v = (*pts)[i];
    const std::string what = "points[" + std::to_string(i) + "]";
    if (v.is_array() && v.size() >= 3 && v.size() <= 5) {
      for (size_t k = 2; k < v.size(); ++k)
        if (!v[k].is_number())
          return err(code::kBadType, what + " is not an array of 2 numbers, or of x, y, pressure (and tilt) (got " +
                                         show(v) + ")");
      if (auto e = read_point(json::array({v[0], v[1]}), what, op.points[i])) return *e;
      const double pd = v[2].get<double>();
      if (!(std::isfinite(pd) && pd >= 0.0 && pd <= 1.0))
        return err(code::kBadValue, what + "'s pressure must be in 0..1, got " + fmt_num(pd));
      pressure[i] = float(pd);
      any_pressure = true;
    } else if (auto e = read_point(v, what, op.points[i])) {
      return *e;
    }
  }
  if (any_pressure) op.pressure = std::move(pressure);
  if (const json* pm = field(j, "pen")) {
    if (!pm->is_string()) return err(code::kBadType, "pen must be a string, got " + type_of(*pm));
    const std::string& a = pm->get_ref<const std::string&>();
    if (a == "size") op.pressure_drives = StrokeOp::kPressureSize;
    else if (a == "opacity") op.pressure_drives = StrokeOp::kPressureOpacity;
    else if (a == "both") op.pressure_drives = StrokeOp::kPressureSize | StrokeOp::kPressureOpacity;
    else return err(code::kBadValue, "pen must be \"size\", \"opacity\" or \"both\" (what pressure drives)");
  }

  const json* r = field(j, "radius");
  if (!r) return err(code::kMissingField, "missing field \"radius\" (pixels, > 0 and <= 4096)");
  if (!r->is_number()) return err(code::kBadType, "radius must be a number, got " + type_of(*r));
  double rd = r->get<double>();
  if (!(std::isfinite(rd) && rd > 0.0 && rd <= double(kMaxRadius)))
    return err(code::kBadValue,
               "radius must be > 0 and <= " + fmt_num(kMaxRadius) + ", got " + fmt_num(rd));
  op.radius = float(rd);
  if (!(op.radius > 0.0f)) op.radius = std::numeric_limits<float>::denorm_min();  // tiny doubles

  if (auto e = read_tool(j, op)) return *e;
  if (auto e = read_material(j, op.material)) return *e;
  if (op.tool != StrokeOp::Tool::paint && !op.material.plain())
    return err(code::kBadValue, "blur, smudge and clone act on the colour only (no \"material\")");
  // The screen tools blend towards what the view shows, and a stroke of material alone paints
  // no colour: they need none.
  if ((op.tool == StrokeOp::Tool::paint && op.material.color) || field(j, "color"))
    if (auto e = read_color(j, op.color)) return *e;

  if (const json* o = field(j, "opacity")) {
    if (!o->is_number()) return err(code::kBadType, "opacity must be a number, got " + type_of(*o));
    double od = o->get<double>();
    if (!(std::isfinite(od) && od >= 0.0 && od <= 1.0))
      return err(code::kBadValue, "opacity must be in 0..1, got " + fmt_num(od));
    op.opacity = float(od);
  }
  if (const json* h = field(j, "hardness")) {
    if (!h->is_number()) return err(code::kBadType, "hardness must be a number, got " + type_of(*h));
    const double hd = h->get<double>();
    if (!(std::isfinite(hd) && hd >= 0.0 && hd <= 1.0))
      return err(code::kBadValue, "hardness must be in 0..1, got " + fmt_num(hd));
    op.hardness = float(hd);
  }
  if (auto e = read_optional_bool(j, "laser", op.laser)) return *e;
  if (auto e = read_optional_bool(j, "under", op.under)) return *e;
  if (op.laser && op.under) return err(code::kBadValue, "a stroke is either laser or under, not both");
  if (auto e = read_mirror(j, op.mirror)) return *e;
  if (const json* g = field(j, "gesture")) {
    if (!g->is_number_integer() && !g->is_number_unsigned())
      return err(code::kBadType, "gesture must be an integer id, got " + type_of(*g));
    const double gd = g->get<double>();
    if (!(gd >= 1.0 && gd <= 4294967295.0))
      return err(code::kBadValue, "gesture must be an id in 1..4294967295, got " + fmt_num(gd));
    op.gesture = uint64_t(gd);
  }
  if (auto e = read_optional_bool(j, "end", op.gesture_end)) return *e;
  if (op.gesture_end && !op.gesture) return err(code::kBadValue, "\"end\" needs a \"gesture\"");
  if (auto e = read_optional_bool(j, "erase", op.erase)) return *e;
  if (op.tool != StrokeOp::Tool::paint && (op.erase || op.laser))
    return err(code::kBadValue, "blur, smudge and clone paint neither as the eraser nor as the laser");
  return Operation{std::move(op)};
}

std::variant<Operation, DecodeError> decode_fill(const json& j) {
  FillOp op;
  if (auto e = read_camera_field(j, op.camera)) return *e;
  const json* p = field(j, "point");
  if (!p) return err(code::kMissingField, "missing field \"point\" ([x,y])");
  if (auto e = read_point(*p, "point", op.point)) return *e;
  if (auto e = read_optional_bool(j, "erase", op.erase)) return *e;
  if (auto e = read_material(j, op.material)) return *e;
  // An eraser's fill needs no colour (it paints the base back), nor one of material alone.
  if ((!op.erase && op.material.color) || field(j, "color"))
    if (auto e = read_color(j, op.color)) return *e;
  if (auto e = read_mirror(j, op.mirror)) return *e;
  if (const json* t = field(j, "tolerance")) {
    int64_t tol = 0;
    if (auto e = read_int(*t, "tolerance", 0, 255, tol)) return *e;
    op.tolerance = int(tol);
  }
  return Operation{op};
}

std::variant<Operation, DecodeError> decode_dunk(const json& j) {
  DunkOp op;
  if (auto e = read_material(j, op.material)) return *e;
  if (!op.material.color) return err(code::kBadValue, "a dunk paints the colour (material.color cannot be false)");
  if (auto e = read_color(j, op.color)) return *e;
  return Operation{op};
}

std::variant<Operation, DecodeError> decode_boundary(const json& j) {
  BoundaryOp op;
  const json* edges = field(j, "edges");
  if (!edges) return err(code::kMissingField, "missing field \"edges\" ([[i,j],...])");
  if (!edges->is_array())
    return err(code::kBadType, "edges must be an array of [i,j] pairs, got " + type_of(*edges));
  if (edges->size() > kMaxBoundaryEdges)
    return err(code::kTooManyEdges, "edges must hold at most " + std::to_string(kMaxBoundaryEdges) +
                                        " edges, got " + std::to_string(edges->size()));
  op.edges.reserve(edges->size());
  constexpr int64_t kMaxIndex = int64_t(std::numeric_limits<uint32_t>::max());
  for (size_t k = 0; k < edges->size(); ++k) {
    const json& e = (*edges)[k];
    std::string what = "edges[" + std::to_string(k) + "]";
    if (!e.is_array() || e.size() != 2 || !e[0].is_number() || !e[1].is_number())
      return err(code::kBadType, what + " is not an array of 2 vertex indices (got " + show(e) + ")");
    int64_t a = 0, b = 0;
    if (auto x = read_int(e[0], what + "[0]", 0, kMaxIndex, a)) return *x;
    if (auto x = read_int(e[1], what + "[1]", 0, kMaxIndex, b)) return *x;
    if (a == b)
      return err(code::kBadValue, what + " joins vertex " + std::to_string(a) + " to itself");
    op.edges.emplace_back(uint32_t(a), uint32_t(b));
  }
  if (auto e = read_optional_bool(j, "on", op.on)) return *e;
  return Operation{std::move(op)};
}

template <class T>
std::variant<T, DecodeError> with_json(std::string_view text,
                                       std::variant<T, DecodeError> (*f)(const json&)) {
  auto parsed = parse_json(text);
  if (auto* e = std::get_if<DecodeError>(&parsed)) return *e;
  return f(std::get<json>(parsed));
}

json matrix_json(const glm::mat4& m) {
  json a = json::array();
  const float* p = glm::value_ptr(m);
  for (int i = 0; i < 16; ++i) a.push_back(nice_double(p[i]));
  return a;
}

json point_json(glm::vec2 p) { return json::array({nice_double(p.x), nice_double(p.y)}); }

}  // namespace

// -----------------------------------------------------------------------------------------------

std::variant<nlohmann::json, DecodeError> parse_json(std::string_view text) {
  // nlohmann's parser is iterative, but walking and dumping a value are recursive; refuse absurd
  // nesting up front. The scan skips strings, so brackets inside them do not count. It is only a
  // bound: anything it lets through is still checked by the parser.
  size_t depth = 0;
  bool in_string = false;
  for (size_t i = 0; i < text.size(); ++i) {
    char c = text[i];
    if (c == '\0')  // never valid in JSON, and nlohmann would take it for the end of input
      return err(code::kBadJson, "JSON text contains a NUL byte at byte " + std::to_string(i));
    if (in_string) {
      if (c == '\\' && i + 1 < text.size() && text[i + 1] != '\0') ++i;
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > kMaxJsonDepth)
        return err(code::kBadJson, "JSON nests deeper than " + std::to_string(kMaxJsonDepth) +
                                       " levels (at byte " + std::to_string(i) + ")");
    } else if (c == ']' || c == '}') {
      if (depth > 0) --depth;
    }
  }
  try {
    return json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/true,
                       /*ignore_comments=*/false);
  } catch (const json::out_of_range& e) {
    // 406: a number too large for a double, e.g. 1e999.
    std::string what = e.what();
    auto pos = what.find("] ");
    if (pos != std::string::npos) what = what.substr(pos + 2);
    if (e.id == 406) return err(code::kBadValue, "a number is too large to represent (" + what + ")");
    return err(code::kBadJson, what);
  } catch (const json::exception& e) {
    std::string what = e.what();
    auto pos = what.find("] ");
    if (pos != std::string::npos) what = what.substr(pos + 2);
    return err(code::kBadJson, what);
  } catch (const std::bad_alloc&) {
    return err(code::kBadJson, "out of memory while parsing JSON");
  } catch (const std::exception& e) {
    return err(code::kBadJson, std::string("cannot parse JSON: ") + e.what());
  } catch (...) {
    return err(code::kBadJson, "cannot parse JSON");
  }
}

std::optional<Rgba8> color_from_hex(std::string_view s) {
  if (s.size() != 7 || s[0] != '#') return std::nullopt;
  auto hex = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  uint8_t v[3];
  for (int k = 0; k < 3; ++k) {
    int hi = hex(s[size_t(1 + 2 * k)]), lo = hex(s[size_t(2 + 2 * k)]);
    if (hi < 0 || lo < 0) return std::nullopt;
    v[k] = uint8_t(hi * 16 + lo);
  }
  return Rgba8{v[0], v[1], v[2], 255};
}

std::string color_to_hex(Rgba8 c) {
  static const char* digits = "0123456789abcdef";
  std::string s = "#";
  for (uint8_t v : {c.r, c.g, c.b}) {
    s += digits[v >> 4];
    s += digits[v & 15];
  }
  return s;
}

bool camera_is_singular(const glm::mat4& view, const glm::mat4& proj) {
  // In double: M = proj * view (column-major, m[col][row]).
  double m[4][4];
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) {
      double s = 0.0;
      for (int k = 0; k < 4; ++k) s += double(proj[k][r]) * double(view[c][k]);
      m[c][r] = s;
    }
  double norms = 1.0;
  for (int c = 0; c < 4; ++c) {
    double n2 = 0.0;
    for (int r = 0; r < 4; ++r) {
      if (!std::isfinite(m[c][r])) return true;
      n2 += m[c][r] * m[c][r];
    }
    if (!(n2 > 0.0) || !std::isfinite(n2)) return true;
    norms *= std::sqrt(n2);
  }
  // Determinant by Gaussian elimination with partial pivoting.
  double a[4][4];
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) a[r][c] = m[c][r];
  double det = 1.0;
  for (int i = 0; i < 4; ++i) {
    int p = i;
    for (int r = i + 1; r < 4; ++r)
      if (std::fabs(a[r][i]) > std::fabs(a[p][i])) p = r;
    if (a[p][i] == 0.0) return true;
    if (p != i) {
      for (int c = 0; c < 4; ++c) std::swap(a[i][c], a[p][c]);
      det = -det;
    }
    det *= a[i][i];
    for (int r = i + 1; r < 4; ++r) {
      double f = a[r][i] / a[i][i];
      for (int c = i; c < 4; ++c) a[r][c] -= f * a[i][c];
    }
  }
  // Hadamard: |det| <= product of column lengths, so the ratio is a scale-free measure in [0, 1].
  double ratio = std::fabs(det) / norms;
  return !std::isfinite(ratio) || ratio < 1e-9;
}

std::variant<Camera, DecodeError> decode_camera(const nlohmann::json& j) {
  try {
    if (!j.is_object())
      return err(code::kBadType,
                 "camera must be an object {\"view\",\"proj\",\"width\",\"height\"}, got " + type_of(j));
    Camera cam;
    if (auto e = read_matrix(j, "view", cam.view)) return *e;
    if (auto e = read_matrix(j, "proj", cam.proj)) return *e;
    for (const char* name : {"width", "height"}) {
      const json* v = field(j, name);
      std::string what = std::string("camera.") + name;
      if (!v) return err(code::kMissingField, "missing field \"" + what + "\" (CSS pixels)");
      int64_t n = 0;
      if (auto e = read_int(*v, what, 1, kMaxViewport, n)) return *e;
      (name[0] == 'w' ? cam.width : cam.height) = int(n);
    }
    if (camera_is_singular(cam.view, cam.proj))
      return err(code::kBadCamera, "camera is singular: proj * view has (nearly) zero determinant");
    return cam;
  } catch (const std::exception& e) {  // not expected: every access above is type-checked
    return err(code::kBadValue, std::string("cannot decode camera: ") + e.what());
  }
}

nlohmann::json encode_camera(const Camera& camera) {
  return json{{"view", matrix_json(camera.view)},
              {"proj", matrix_json(camera.proj)},
              {"width", camera.width},
              {"height", camera.height}};
}

std::variant<Operation, DecodeError> decode_operation(const nlohmann::json& j) {
  try {
    if (!j.is_object())
      return err(code::kBadType, "an operation must be a JSON object, got " + type_of(j));
    const json* op = field(j, "op");
    if (!op) return err(code::kMissingField, "missing field \"op\"");
    if (!op->is_string()) return err(code::kBadType, "op must be a string, got " + type_of(*op));
    const std::string& name = op->get_ref<const std::string&>();
    if (name == "stroke") return decode_stroke(j);
    if (name == "fill") return decode_fill(j);
    if (name == "dunk") return decode_dunk(j);
    if (name == "undo") return Operation{UndoOp{}};
    if (name == "redo") return Operation{RedoOp{}};
    if (name == "boundary") return decode_boundary(j);
    if (name == "pick")
      return err(code::kUnknownOp, "\"pick\" (eye dropper) is a query, not an operation");
    return err(code::kUnknownOp,
               "unknown op " + show(*op) + " (expected stroke, fill, dunk, undo, redo or boundary)");
  } catch (const std::bad_alloc&) {
    return err(code::kBadValue, "out of memory while decoding the operation");
  } catch (const std::exception& e) {  // not expected: every access is type-checked
    return err(code::kBadValue, std::string("cannot decode operation: ") + e.what());
  }
}

std::variant<Operation, DecodeError> decode_operation(std::string_view text) {
  return with_json<Operation>(text, &decode_operation);
}

nlohmann::json encode_operation(const Operation& op) {
  struct V {
    json operator()(const StrokeOp& s) const {
      json pts = json::array();
      for (size_t i = 0; i < s.points.size(); ++i) {
        json p = point_json(s.points[i]);
        if (i < s.pressure.size()) p.push_back(nice_double(s.pressure[i]));
        pts.push_back(std::move(p));
      }
      json j{{"op", "stroke"},
                  {"camera", encode_camera(s.camera)},
                  {"points", std::move(pts)},
                  {"radius", nice_double(s.radius)},
                  {"color", color_to_hex(s.color)},
                  {"opacity", nice_double(s.opacity)},
                  {"laser", s.laser}};
      if (s.hardness != 1.0f) j["hardness"] = nice_double(s.hardness);
      if (s.under) j["under"] = true;
      if (s.mirror) j["mirror"] = std::string(1, s.mirror);
      if (s.gesture) j["gesture"] = s.gesture;
      if (s.gesture_end) j["end"] = true;
      if (s.erase) j["erase"] = true;
      if (s.tool == StrokeOp::Tool::blur) j["tool"] = "blur", j["blur"] = nice_double(s.blur);
      if (s.tool == StrokeOp::Tool::smudge) j["tool"] = "smudge";
      if (s.tool == StrokeOp::Tool::clone) j["tool"] = "clone", j["offset"] = point_json(s.offset);
      if (!s.material.plain()) j["material"] = material_json(s.material);
      if (!s.pressure.empty() && s.pressure_drives != StrokeOp::kPressureSize)
        j["pen"] = s.pressure_drives == StrokeOp::kPressureOpacity ? "opacity" : "both";
      return j;
    }
    json operator()(const FillOp& f) const {
      json j{{"op", "fill"},
             {"camera", encode_camera(f.camera)},
             {"point", point_json(f.point)},
             {"color", color_to_hex(f.color)}};
      if (f.erase) j["erase"] = true;
      if (f.mirror) j["mirror"] = std::string(1, f.mirror);
      if (f.tolerance >= 0) j["tolerance"] = f.tolerance;
      if (!f.material.plain()) j["material"] = material_json(f.material);
      return j;
    }
    json operator()(const DunkOp& d) const {
      json j{{"op", "dunk"}, {"color", color_to_hex(d.color)}};
      if (!d.material.plain()) j["material"] = material_json(d.material);
      return j;
    }
    json operator()(const UndoOp&) const { return json{{"op", "undo"}}; }
    json operator()(const RedoOp&) const { return json{{"op", "redo"}}; }
    json operator()(const BoundaryOp& b) const {
      json edges = json::array();
      for (auto [a, c] : b.edges) edges.push_back(json::array({a, c}));
      return json{{"op", "boundary"}, {"edges", std::move(edges)}, {"on", b.on}};
    }
  };
  return std::visit(V{}, op);
}

std::variant<PickQuery, DecodeError> decode_pick(const nlohmann::json& j) {
  try {
    if (!j.is_object())
      return err(code::kBadType, "a pick query must be a JSON object, got " + type_of(j));
    if (const json* op = field(j, "op")) {
      if (!op->is_string()) return err(code::kBadType, "op must be a string, got " + type_of(*op));
      if (op->get_ref<const std::string&>() != "pick")
        return err(code::kUnknownOp, "a pick query has op \"pick\", got " + show(*op));
    }
    PickQuery q;
    if (auto e = read_camera_field(j, q.camera)) return *e;
    const json* p = field(j, "point");
    if (!p) return err(code::kMissingField, "missing field \"point\" ([x,y])");
    if (auto e = read_point(*p, "point", q.point)) return *e;
    return q;
  } catch (const std::exception& e) {
    return err(code::kBadValue, std::string("cannot decode pick query: ") + e.what());
  }
}

std::variant<PickQuery, DecodeError> decode_pick(std::string_view text) {
  return with_json<PickQuery>(text, &decode_pick);
}

nlohmann::json encode_pick(const PickQuery& q) {
  return json{{"op", "pick"}, {"camera", encode_camera(q.camera)}, {"point", point_json(q.point)}};
}

}  // namespace chameleon::protocol
