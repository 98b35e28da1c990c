// Protocol v1: operation / camera / pick JSON (protocol/ops_json.h, protocol/PROTOCOL.md).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>
#include <string>

#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <nlohmann/json.hpp>

#include "ops_json.h"
#include "session.h"
#include "wire.h"

using nlohmann::json;
using namespace chameleon;
using namespace chameleon::protocol;

namespace {

json elements(const glm::mat4& m) {
  json a = json::array();
  const float* p = glm::value_ptr(m);
  for (int i = 0; i < 16; ++i) a.push_back(p[i]);
  return a;
}

// A three.js-like perspective camera at (0, 0, 3) looking at the origin.
json camera_json(int w = 1280, int h = 720) {
  glm::mat4 view = glm::lookAt(glm::vec3(0, 0, 3), glm::vec3(0), glm::vec3(0, 1, 0));
  glm::mat4 proj = glm::perspective(glm::radians(35.0f), float(w) / float(h), 0.1f, 100.0f);
  return json{{"view", elements(view)}, {"proj", elements(proj)}, {"width", w}, {"height", h}};
}

json stroke_json() {
  return json{{"op", "stroke"},
              {"camera", camera_json()},
              {"points", json::array({json::array({10, 20}), json::array({30.5, 40.25})})},
              {"radius", 8},
              {"color", "#ff8000"}};
}

DecodeError op_error(const json& j) {
  auto r = decode_operation(j);
  if (auto* e = std::get_if<DecodeError>(&r)) return *e;
  ADD_FAILURE() << "expected an error for " << j.dump().substr(0, 300) << ", got op "
                << encode_operation(std::get<Operation>(r)).dump().substr(0, 300);
  return {};
}

DecodeError op_error(std::string_view text) {
  auto r = decode_operation(text);
  if (auto* e = std::get_if<DecodeError>(&r)) return *e;
  ADD_FAILURE() << "expected an error for " << std::string(text.substr(0, 300));
  return {};
}

Operation op_ok(const json& j) {
  auto r = decode_operation(j);
  if (auto* e = std::get_if<DecodeError>(&r)) {
    ADD_FAILURE() << "unexpected error " << e->code << ": " << e->reason << " for "
                  << j.dump().substr(0, 300);
    return UndoOp{};
  }
  return std::get<Operation>(r);
}

DecodeError camera_error(const json& j) {
  auto r = decode_camera(j);
  if (auto* e = std::get_if<DecodeError>(&r)) return *e;
  ADD_FAILURE() << "expected a camera error for " << j.dump().substr(0, 300);
  return {};
}

Camera camera_ok(const json& j) {
  auto r = decode_camera(j);
  if (auto* e = std::get_if<DecodeError>(&r)) {
    ADD_FAILURE() << "unexpected camera error " << e->code << ": " << e->reason;
    return {};
  }
  return std::get<Camera>(r);
}

std::string read_file(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Camera

TEST(ProtocolCamera, ElementOrderIsColumnMajorLikeThreeJs) {
  // three.js Matrix4.elements of a translation by (5, 6, 7): elements 12, 13, 14.
  json view = json::array({1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 5, 6, 7, 1});
  json cam{{"view", view}, {"proj", elements(glm::mat4(1.0f))}, {"width", 100}, {"height", 50}};
  Camera c = camera_ok(cam);
  EXPECT_EQ(c.view[3][0], 5.0f);  // GLM m[col][row]: element 12 is column 3, row 0
  EXPECT_EQ(c.view[3][1], 6.0f);
  EXPECT_EQ(c.view[3][2], 7.0f);
  EXPECT_EQ(c.view, glm::translate(glm::mat4(1.0f), glm::vec3(5, 6, 7)));
  glm::vec4 o = c.view * glm::vec4(0, 0, 0, 1);
  EXPECT_EQ(o, glm::vec4(5, 6, 7, 1));
  EXPECT_EQ(c.width, 100);
  EXPECT_EQ(c.height, 50);

  // Every element lands where glm::make_mat4 puts it.
  json seq = json::array();
  for (int i = 0; i < 16; ++i) seq.push_back(i == 0 || i == 5 || i == 10 || i == 15 ? 2.0 + i : 0.01 * i);
  Camera d = camera_ok(json{{"view", seq}, {"proj", seq}, {"width", 1}, {"height", 1}});
  for (int i = 0; i < 16; ++i) EXPECT_EQ(d.view[i / 4][i % 4], float(seq[size_t(i)].get<double>())) << i;
}

TEST(ProtocolCamera, RoundTrip) {
  json j = camera_json(1920, 1080);
  Camera c = camera_ok(j);
  json back = encode_camera(c);
  Camera c2 = camera_ok(back);
  EXPECT_EQ(c.view, c2.view);
  EXPECT_EQ(c.proj, c2.proj);
  EXPECT_EQ(c2.width, 1920);
  EXPECT_EQ(c2.height, 1080);
  ASSERT_TRUE(back["view"].is_array());
  EXPECT_EQ(back["view"].size(), 16u);
  // Floats are written in their shortest form.
  Camera tenth;
  tenth.view[3][0] = 0.1f;
  tenth.width = tenth.height = 4;
  EXPECT_EQ(encode_camera(tenth)["view"][12].dump(), "0.1");
}

TEST(ProtocolCamera, WidthHeight) {
  json j = camera_json();
  j["width"] = 3.0;
  j["height"] = 16384;
  Camera c = camera_ok(j);
  EXPECT_EQ(c.width, 3);
  EXPECT_EQ(c.height, 16384);
  for (json bad : {json(3.5), json(0), json(-1), json(16385), json(1e300)}) {
    j = camera_json();
    j["width"] = bad;
    EXPECT_EQ(camera_error(j).code, "bad_value") << bad;
  }
  j = camera_json();
  j["height"] = "720";
  EXPECT_EQ(camera_error(j).code, "bad_type");
  j = camera_json();
  j.erase("height");
  EXPECT_EQ(camera_error(j).code, "missing_field");
}

TEST(ProtocolCamera, Matrices) {
  json j = camera_json();
  j["view"].erase(15);
  DecodeError e = camera_error(j);
  EXPECT_EQ(e.code, "bad_camera");
  EXPECT_NE(e.reason.find("16"), std::string::npos) << e.reason;

  j = camera_json();
  j["proj"][3] = "0";
  EXPECT_EQ(camera_error(j).code, "bad_type");
  j = camera_json();
  j["proj"] = "identity";
  EXPECT_EQ(camera_error(j).code, "bad_type");
  j = camera_json();
  j.erase("view");
  EXPECT_EQ(camera_error(j).code, "missing_field");
  EXPECT_EQ(camera_error(json::array()).code, "bad_type");

  // Huge and non-finite numbers.
  for (double bad : {1e300, -1e39, std::numeric_limits<double>::infinity(),
                     std::numeric_limits<double>::quiet_NaN()}) {
    j = camera_json();
    j["view"][12] = bad;
    EXPECT_EQ(camera_error(j).code, "bad_camera") << bad;
  }
}

TEST(ProtocolCamera, Singular) {
  json zeros = json::array();
  for (int i = 0; i < 16; ++i) zeros.push_back(0);
  json j = camera_json();
  j["view"] = zeros;
  EXPECT_EQ(camera_error(j).code, "bad_camera");
  j = camera_json();
  j["proj"] = zeros;
  EXPECT_EQ(camera_error(j).code, "bad_camera");
  // Rank 3: a projection that flattens z and w together.
  glm::mat4 flat(1.0f);
  flat[2] = flat[3];
  j = camera_json();
  j["proj"] = elements(flat);
  EXPECT_EQ(camera_error(j).code, "bad_camera");
  // Scale-free: a tiny but regular matrix is fine, a huge singular one is not.
  j = camera_json();
  j["view"] = elements(glm::scale(glm::mat4(1.0f), glm::vec3(1e-6f)));
  camera_ok(j);
  glm::mat4 big;
  for (int c = 0; c < 4; ++c) big[c] = glm::vec4(1e20f);
  j["view"] = elements(big);  // every entry 1e20: rank 1
  EXPECT_EQ(camera_error(j).code, "bad_camera");
}

TEST(ProtocolCamera, RealisticCamerasAccepted) {
  // Perspective from far away with a small near plane, orthographic, off-centre orthographic.
  glm::mat4 far_view = glm::lookAt(glm::vec3(0, 0, 1000), glm::vec3(0), glm::vec3(0, 1, 0));
  glm::mat4 persp = glm::perspective(glm::radians(35.0f), 16.0f / 9.0f, 0.01f, 5000.0f);
  camera_ok(json{{"view", elements(far_view)}, {"proj", elements(persp)}, {"width", 1280}, {"height", 720}});
  glm::mat4 top = glm::lookAt(glm::vec3(0, 5, 0), glm::vec3(0), glm::vec3(0, 0, -1));
  glm::mat4 ortho = glm::ortho(-2.0f, 2.0f, -1.0f, 1.0f, 0.1f, 100.0f);
  camera_ok(json{{"view", elements(top)}, {"proj", elements(ortho)}, {"width", 400}, {"height", 200}});
  glm::mat4 off = glm::ortho(100.0f, 101.0f, -50.0f, -49.0f, 0.1f, 10.0f);
  camera_ok(json{{"view", elements(top)}, {"proj", elements(off)}, {"width", 16}, {"height", 16}});
  camera_ok(json{{"view", elements(glm::mat4(1.0f))}, {"proj", elements(glm::mat4(1.0f))},
                 {"width", 1}, {"height", 1}});
}

// ---------------------------------------------------------------------------------------------
// Operations

TEST(ProtocolOps, StrokeDecodesWithDefaults) {
  Operation op = op_ok(stroke_json());
  ASSERT_TRUE(std::holds_alternative<StrokeOp>(op));
  const StrokeOp& s = std::get<StrokeOp>(op);
  ASSERT_EQ(s.points.size(), 2u);
  EXPECT_EQ(s.points[0], glm::vec2(10, 20));
  EXPECT_EQ(s.points[1], glm::vec2(30.5f, 40.25f));
  EXPECT_EQ(s.radius, 8.0f);
  EXPECT_EQ(s.color, (Rgba8{255, 128, 0, 255}));
  EXPECT_EQ(s.opacity, 1.0f);
  EXPECT_FALSE(s.laser);
  EXPECT_EQ(s.camera.width, 1280);
  EXPECT_EQ(s.camera.height, 720);
  Camera expect = camera_ok(camera_json());
  EXPECT_EQ(s.camera.view, expect.view);
  EXPECT_EQ(s.camera.proj, expect.proj);

  json j = stroke_json();
  j["opacity"] = 0.25;
  j["laser"] = true;
  j["radius"] = 4096;
  const StrokeOp t = std::get<StrokeOp>(op_ok(j));
  EXPECT_EQ(t.opacity, 0.25f);
  EXPECT_TRUE(t.laser);
  EXPECT_EQ(t.radius, 4096.0f);
}

TEST(ProtocolOps, RoundTripEveryOp) {
  StrokeOp s = std::get<StrokeOp>(op_ok(stroke_json()));
  s.opacity = 0.3f;
  s.laser = true;
  s.radius = 2.7f;
  FillOp f;
  f.camera = s.camera;
  f.point = {100.5f, 7.25f};
  f.color = {1, 2, 3, 255};
  DunkOp d;
  d.color = {0xab, 0xcd, 0xef, 255};
  BoundaryOp b;
  b.edges = {{0, 1}, {4294967295u, 7}};
  b.on = false;
  std::vector<Operation> ops{s, f, d, UndoOp{}, RedoOp{}, b};
  for (const Operation& op : ops) {
    json j = encode_operation(op);
    // Through text too, as it travels.
    auto r = decode_operation(std::string_view(j.dump()));
    ASSERT_TRUE(std::holds_alternative<Operation>(r))
        << std::get<DecodeError>(r).code << ": " << std::get<DecodeError>(r).reason;
    const Operation& back = std::get<Operation>(r);
    ASSERT_EQ(back.index(), op.index()) << j.dump();
    EXPECT_EQ(encode_operation(back), j);
  }
  const StrokeOp s2 = std::get<StrokeOp>(std::get<Operation>(decode_operation(encode_operation(s))));
  EXPECT_EQ(s2.points, s.points);
  EXPECT_EQ(s2.radius, s.radius);
  EXPECT_EQ(s2.opacity, s.opacity);
  EXPECT_EQ(s2.camera.view, s.camera.view);
  EXPECT_EQ(s2.camera.proj, s.camera.proj);
  const FillOp f2 = std::get<FillOp>(std::get<Operation>(decode_operation(encode_operation(f))));
  EXPECT_EQ(f2.point, f.point);
  EXPECT_EQ(f2.color, f.color);
  const BoundaryOp b2 = std::get<BoundaryOp>(std::get<Operation>(decode_operation(encode_operation(b))));
  EXPECT_EQ(b2.edges, b.edges);
  EXPECT_FALSE(b2.on);
  EXPECT_EQ(encode_operation(UndoOp{}), json({{"op", "undo"}}));
}

// Pen pressure ([x, y, p] points, "pen"), the eraser ("erase") and a mirrored fill.
TEST(ProtocolOps, PressureEraserAndMirroredFill) {
  json j = stroke_json();
  j["points"] = json::parse("[[10,20,0.5],[30,40],[50,60,1,0.2,-0.3]]");  // tilt ignored
  j["pen"] = "both";
  j["erase"] = true;
  StrokeOp s = std::get<StrokeOp>(op_ok(j));
  EXPECT_EQ(s.points, (std::vector<glm::vec2>{{10, 20}, {30, 40}, {50, 60}}));
  EXPECT_EQ(s.pressure, (std::vector<float>{0.5f, 1.0f, 1.0f})) << "a point without pressure counts as 1";
  EXPECT_EQ(s.pressure_drives, StrokeOp::kPressureSize | StrokeOp::kPressureOpacity);
  EXPECT_TRUE(s.erase);
  const StrokeOp back = std::get<StrokeOp>(std::get<Operation>(decode_operation(encode_operation(s))));
  EXPECT_EQ(back.pressure, s.pressure);
  EXPECT_EQ(back.pressure_drives, s.pressure_drives);
  EXPECT_TRUE(back.erase);
  EXPECT_TRUE(std::get<StrokeOp>(op_ok(stroke_json())).pressure.empty()) << "no pressure, no list";
  for (const char* pen : {"size", "opacity"}) {
    j["pen"] = pen;
    EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).pressure_drives,
              std::string(pen) == "size" ? StrokeOp::kPressureSize : StrokeOp::kPressureOpacity);
  }
  j["pen"] = "tilt";
  EXPECT_EQ(op_error(j).code, "bad_value");
  j["pen"] = 1;
  EXPECT_EQ(op_error(j).code, "bad_type");
  j["pen"] = "size";
  j["points"] = json::parse("[[10,20,1.5]]");
  DecodeError e = op_error(j);
  EXPECT_EQ(e.code, "bad_value");
  EXPECT_NE(e.reason.find("points[0]'s pressure must be in 0..1"), std::string::npos) << e.reason;
  j["points"] = json::parse("[[10,20,0.5,\"x\"]]");
  EXPECT_EQ(op_error(j).code, "bad_type");
  j["points"] = json::parse("[[10,20]]");
  j["erase"] = "yes";
  EXPECT_EQ(op_error(j).code, "bad_type");

  json fill = json::parse(R"({"op":"fill","point":[5,6],"erase":true,"mirror":"x"})");
  fill["camera"] = stroke_json()["camera"];
  const FillOp f = std::get<FillOp>(op_ok(fill));
  EXPECT_TRUE(f.erase) << "an eraser's fill needs no colour";
  EXPECT_EQ(f.mirror, 'x');
  const FillOp f2 = std::get<FillOp>(std::get<Operation>(decode_operation(encode_operation(f))));
  EXPECT_TRUE(f2.erase);
  EXPECT_EQ(f2.mirror, 'x');
  fill.erase("erase");
  EXPECT_EQ(op_error(fill).code, "missing_field") << "a colour fill needs its colour";
  fill["color"] = "#102030";
  fill["mirror"] = "w";
  EXPECT_EQ(op_error(fill).code, "bad_value");
}

TEST(ProtocolOps, FillDunkUndoRedoBoundary) {
  Operation fill = op_ok(json{{"op", "fill"}, {"camera", camera_json()}, {"point", {3, 4}}, {"color", "#00FF7f"}});
  ASSERT_TRUE(std::holds_alternative<FillOp>(fill));
  EXPECT_EQ(std::get<FillOp>(fill).point, glm::vec2(3, 4));
  EXPECT_EQ(std::get<FillOp>(fill).color, (Rgba8{0, 255, 127, 255}));

  Operation dunk = op_ok(json{{"op", "dunk"}, {"color", "#102030"}});
  ASSERT_TRUE(std::holds_alternative<DunkOp>(dunk));
  EXPECT_EQ(std::get<DunkOp>(dunk).color, (Rgba8{0x10, 0x20, 0x30, 255}));

  EXPECT_TRUE(std::holds_alternative<UndoOp>(op_ok(json{{"op", "undo"}})));
  EXPECT_TRUE(std::holds_alternative<RedoOp>(op_ok(json{{"op", "redo"}})));

  Operation bd = op_ok(json::parse(R"({"op":"boundary","edges":[[0,1],[2,3.0],[4294967295,0]]})"));
  ASSERT_TRUE(std::holds_alternative<BoundaryOp>(bd));
  const BoundaryOp& b = std::get<BoundaryOp>(bd);
  EXPECT_TRUE(b.on);  // default
  ASSERT_EQ(b.edges.size(), 3u);
  EXPECT_EQ(b.edges[1], (std::pair<uint32_t, uint32_t>{2, 3}));
  EXPECT_EQ(b.edges[2].first, 4294967295u);
  EXPECT_TRUE(std::get<BoundaryOp>(op_ok(json::parse(R"({"op":"boundary","edges":[]})"))).edges.empty());
  EXPECT_FALSE(std::get<BoundaryOp>(op_ok(json::parse(R"({"op":"boundary","edges":[[1,2]],"on":false})"))).on);
}

TEST(ProtocolOps, UnknownFieldsIgnored) {
  json j = stroke_json();
  j["pressure"] = {1, 2, 3};
  j["camera"]["fov"] = 35;
  j["camera"]["zoom"] = "x";
  j["id"] = nullptr;
  EXPECT_TRUE(std::holds_alternative<StrokeOp>(op_ok(j)));
  EXPECT_TRUE(std::holds_alternative<UndoOp>(op_ok(json{{"op", "undo"}, {"user", {{"a", 1}}}})));
  EXPECT_TRUE(std::holds_alternative<DunkOp>(op_ok(json{{"op", "dunk"}, {"color", "#000000"}, {"camera", 5}})));
}

TEST(ProtocolOps, OpField) {
  EXPECT_EQ(op_error(json::object()).code, "missing_field");
  EXPECT_EQ(op_error(json{{"color", "#000000"}}).code, "missing_field");
  EXPECT_EQ(op_error(json{{"op", 5}}).code, "bad_type");
  EXPECT_EQ(op_error(json{{"op", nullptr}}).code, "bad_type");
  DecodeError e = op_error(json{{"op", "smudge"}});
  EXPECT_EQ(e.code, "unknown_op");
  EXPECT_NE(e.reason.find("smudge"), std::string::npos) << e.reason;
  EXPECT_EQ(op_error(json{{"op", "Stroke"}}).code, "unknown_op");
  EXPECT_EQ(op_error(json{{"op", "pick"}}).code, "unknown_op");
  for (json notobj : {json::array({1}), json("stroke"), json(3), json(nullptr), json(true)})
    EXPECT_EQ(op_error(notobj).code, "bad_type") << notobj;
}

TEST(ProtocolOps, StrokeRadius) {
  struct Case { json value; const char* code; };
  for (const Case& c : {Case{0, "bad_value"}, Case{5000, "bad_value"}, Case{-3, "bad_value"},
                        Case{4096.0001, "bad_value"}, Case{1e300, "bad_value"},
                        Case{std::numeric_limits<double>::infinity(), "bad_value"},
                        Case{std::numeric_limits<double>::quiet_NaN(), "bad_value"},
                        Case{"10", "bad_type"}, Case{nullptr, "bad_type"}, Case{json::array({1}), "bad_type"}}) {
    json j = stroke_json();
    j["radius"] = c.value;
    EXPECT_EQ(op_error(j).code, c.code) << c.value;
  }
  json j = stroke_json();
  j["radius"] = -3;
  EXPECT_EQ(op_error(j).reason, "radius must be > 0 and <= 4096, got -3");
  j["radius"] = 5000;
  EXPECT_EQ(op_error(j).reason, "radius must be > 0 and <= 4096, got 5000");
  j.erase("radius");
  EXPECT_EQ(op_error(j).code, "missing_field");
  j["radius"] = 0.5;
  EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).radius, 0.5f);
}

TEST(ProtocolOps, StrokePoints) {
  json j = stroke_json();
  json pts = json::array();
  for (size_t i = 0; i < kMaxStrokePoints + 1; ++i) pts.push_back(json::array({i % 1280, i % 720}));
  j["points"] = pts;
  DecodeError e = op_error(j);
  EXPECT_EQ(e.code, "too_many_points");
  EXPECT_NE(e.reason.find("100001"), std::string::npos) << e.reason;
  j["points"].erase(j["points"].size() - 1);
  EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).points.size(), kMaxStrokePoints);

  j = stroke_json();
  j["points"] = json::array();
  EXPECT_EQ(op_error(j).code, "bad_value");
  j["points"] = "10,20";
  EXPECT_EQ(op_error(j).code, "bad_type");
  j.erase("points");
  EXPECT_EQ(op_error(j).code, "missing_field");

  // One bad point among good ones: its index is named.
  for (json bad : {json(7), json::array({1}), json::array({1, 2, "3"}), json::array({1, 2, 3, 4, 5, 6}), json::array({1, "2"}),
                   json::array({nullptr, 2}), json::object()}) {
    j = stroke_json();
    json p = json::array();
    for (int i = 0; i < 20; ++i) p.push_back(json::array({i, i}));
    p[12] = bad;
    j["points"] = p;
    e = op_error(j);
    EXPECT_EQ(e.code, "bad_type") << bad;
    EXPECT_NE(e.reason.find("points[12] is not an array of 2 numbers"), std::string::npos) << e.reason;
  }
  for (double bad : {1e300, -2e6, std::numeric_limits<double>::infinity()}) {
    j = stroke_json();
    j["points"][1][0] = bad;
    e = op_error(j);
    EXPECT_EQ(e.code, "bad_value") << bad;
    EXPECT_NE(e.reason.find("points[1]"), std::string::npos) << e.reason;
  }
  // Off-screen points are allowed (a stroke may leave the viewport).
  j = stroke_json();
  j["points"] = json::array({json::array({-100, 5000})});
  EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).points[0], glm::vec2(-100, 5000));
}

TEST(ProtocolOps, StrokeOpacityLaserCamera) {
  for (json bad : {json(-0.01), json(1.5), json(1e300)}) {
    json j = stroke_json();
    j["opacity"] = bad;
    EXPECT_EQ(op_error(j).code, "bad_value") << bad;
  }
  json j = stroke_json();
  j["opacity"] = "1";
  EXPECT_EQ(op_error(j).code, "bad_type");
  j = stroke_json();
  j["opacity"] = 0;
  EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).opacity, 0.0f);
  j = stroke_json();
  j["laser"] = 1;
  EXPECT_EQ(op_error(j).code, "bad_type");
  j = stroke_json();
  j["laser"] = "true";
  EXPECT_EQ(op_error(j).code, "bad_type");

  j = stroke_json();
  j.erase("camera");
  EXPECT_EQ(op_error(j).code, "missing_field");
  j["camera"] = "front";
  EXPECT_EQ(op_error(j).code, "bad_type");
  json zeros = json::array();
  for (int i = 0; i < 16; ++i) zeros.push_back(0.0);
  j = stroke_json();
  j["camera"]["proj"] = zeros;
  EXPECT_EQ(op_error(j).code, "bad_camera");
  j = stroke_json();
  j["camera"]["width"] = 0;
  EXPECT_EQ(op_error(j).code, "bad_value");
}

TEST(ProtocolOps, Colors) {
  for (const char* bad : {"#12345g", "#fff", "ff8000", "#ff80001", "#ff8000ff", "red", "", "# ff800",
                          "#-12345", "#ff800 "}) {
    json j = stroke_json();
    j["color"] = bad;
    DecodeError e = op_error(j);
    EXPECT_EQ(e.code, "bad_value") << bad;
    EXPECT_NE(e.reason.find("#rrggbb"), std::string::npos) << e.reason;
  }
  json j = stroke_json();
  j["color"] = 0xff8000;
  EXPECT_EQ(op_error(j).code, "bad_type");
  j.erase("color");
  EXPECT_EQ(op_error(j).code, "missing_field");
  EXPECT_EQ(op_error(json{{"op", "dunk"}}).code, "missing_field");
  EXPECT_EQ(op_error(json{{"op", "fill"}, {"camera", camera_json()}, {"point", {1, 1}}, {"color", "#12345g"}}).code,
            "bad_value");

  EXPECT_EQ(color_from_hex("#AbCdEf"), (Rgba8{0xab, 0xcd, 0xef, 255}));
  EXPECT_EQ(color_from_hex("#000000"), (Rgba8{0, 0, 0, 255}));
  EXPECT_FALSE(color_from_hex("#12345g").has_value());
  EXPECT_EQ(color_to_hex(Rgba8{255, 128, 0, 17}), "#ff8000");
  EXPECT_EQ(color_to_hex(Rgba8{0, 1, 0xab, 255}), "#0001ab");
  for (int v = 0; v < 256; v += 17)
    EXPECT_EQ(color_from_hex(color_to_hex(Rgba8{uint8_t(v), uint8_t(255 - v), uint8_t(v / 2), 255})),
              (Rgba8{uint8_t(v), uint8_t(255 - v), uint8_t(v / 2), 255}));
}

TEST(ProtocolOps, FillErrors) {
  json base{{"op", "fill"}, {"camera", camera_json()}, {"point", {3, 4}}, {"color", "#000000"}};
  json j = base;
  j.erase("point");
  EXPECT_EQ(op_error(j).code, "missing_field");
  j["point"] = json::array({1, 2, 3});
  EXPECT_EQ(op_error(j).code, "bad_type");
  j["point"] = json::array({1, 1e300});
  EXPECT_EQ(op_error(j).code, "bad_value");
  j = base;
  j.erase("camera");
  EXPECT_EQ(op_error(j).code, "missing_field");
  // The tolerance: levels 0..255, an integer; it goes to the engine and back.
  for (const json& bad : {json(-1), json(256), json(2.5)}) {
    j = base;
    j["tolerance"] = bad;
    EXPECT_EQ(op_error(j).code, "bad_value") << bad;
  }
  j = base;
  j["tolerance"] = "8";
  EXPECT_EQ(op_error(j).code, "bad_type");
  j = base;
  j["tolerance"] = 40;
  const FillOp f = std::get<FillOp>(op_ok(j));
  EXPECT_EQ(f.tolerance, 40);
  EXPECT_EQ(encode_operation(Operation{f})["tolerance"], 40);
  EXPECT_EQ(std::get<FillOp>(op_ok(base)).tolerance, -1);
  EXPECT_FALSE(encode_operation(op_ok(base)).contains("tolerance"));
}

// The screen tools (§4.1): "tool" with "blur" or "offset"; no colour needed; read back as sent.
TEST(ProtocolOps, ScreenTools) {
  json base{{"op", "stroke"}, {"camera", camera_json()}, {"points", {{1, 2}, {3, 4}}}, {"radius", 5}};
  json j = base;
  j["tool"] = "blur";
  j["blur"] = 6;
  const StrokeOp b = std::get<StrokeOp>(op_ok(j));
  EXPECT_EQ(b.tool, StrokeOp::Tool::blur);
  EXPECT_EQ(b.blur, 6.0f);
  EXPECT_EQ(encode_operation(Operation{b})["tool"], "blur");
  EXPECT_EQ(std::get<StrokeOp>(op_ok(encode_operation(Operation{b}))).blur, 6.0f);
  j = base;
  j["tool"] = "clone";
  j["offset"] = {-40, 12.5};
  const StrokeOp c = std::get<StrokeOp>(op_ok(j));
  EXPECT_EQ(c.tool, StrokeOp::Tool::clone);
  EXPECT_EQ(c.offset, glm::vec2(-40.0f, 12.5f));
  EXPECT_EQ(std::get<StrokeOp>(op_ok(encode_operation(Operation{c}))).offset, c.offset);
  j = base;
  j["tool"] = "smudge";
  EXPECT_EQ(std::get<StrokeOp>(op_ok(j)).tool, StrokeOp::Tool::smudge);
  EXPECT_EQ(op_error(base).code, "missing_field") << "a colour stroke still needs its colour";
  struct Case { json change; const char* code; };
  for (const Case& k : {Case{{{"tool", 3}}, "bad_type"}, Case{{{"tool", "sharpen"}}, "bad_value"},
                        Case{{{"tool", "clone"}}, "missing_field"}, Case{{{"tool", "clone"}, {"offset", {1}}}, "bad_type"},
                        Case{{{"tool", "blur"}, {"blur", 0.1}}, "bad_value"}, Case{{{"tool", "blur"}, {"blur", "3"}}, "bad_type"},
                        Case{{{"tool", "smudge"}, {"blur", 3}}, "bad_value"}, Case{{{"tool", "blur"}, {"offset", {1, 2}}}, "bad_value"},
                        Case{{{"tool", "blur"}, {"erase", true}}, "bad_value"}, Case{{{"tool", "smudge"}, {"laser", true}}, "bad_value"}}) {
    j = base;
    for (auto it = k.change.begin(); it != k.change.end(); ++it) j[it.key()] = it.value();
    EXPECT_EQ(op_error(j).code, k.code) << j.dump();
  }
}

TEST(ProtocolOps, BoundaryErrors) {
  struct Case { const char* text; const char* code; };
  for (const Case& c : {Case{R"({"op":"boundary"})", "missing_field"},
                        Case{R"({"op":"boundary","edges":{}})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[[1]]})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[[1,2,3]]})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[[1,"2"]]})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[1,2]})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[[-1,2]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[4294967296,2]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[18446744073709551615,2]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[1e30,2]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[1.5,2]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[3,3]]})", "bad_value"},
                        Case{R"({"op":"boundary","edges":[[1,2]],"on":1})", "bad_type"},
                        Case{R"({"op":"boundary","edges":[[1,2]],"on":"false"})", "bad_type"}}) {
    EXPECT_EQ(op_error(std::string_view(c.text)).code, c.code) << c.text;
  }
  DecodeError e = op_error(std::string_view(R"({"op":"boundary","edges":[[0,1],[2,-5]]})"));
  EXPECT_NE(e.reason.find("edges[1][1]"), std::string::npos) << e.reason;
}

TEST(ProtocolOps, Text) {
  EXPECT_EQ(op_error(std::string_view("")).code, "bad_json");
  EXPECT_EQ(op_error(std::string_view("{\"op\":\"undo\"")).code, "bad_json");
  EXPECT_EQ(op_error(std::string_view("{\"op\":'undo'}")).code, "bad_json");
  EXPECT_EQ(op_error(std::string_view("{\"op\":\"undo\"} // comment")).code, "bad_json");
  DecodeError e = op_error(std::string_view("{\"op\":\"undo\",}"));
  EXPECT_EQ(e.code, "bad_json");
  EXPECT_NE(e.reason.find("column"), std::string::npos) << e.reason;  // says where
  EXPECT_EQ(e.reason.find("[json.exception"), std::string::npos) << e.reason;
  EXPECT_TRUE(std::holds_alternative<Operation>(decode_operation(std::string_view("  {\"op\":\"redo\"}\n"))));

  // Numbers too large for a double.
  json j = stroke_json();
  j["radius"] = 12345;
  std::string text = j.dump();
  text.replace(text.find("12345"), 5, "1e999");
  e = op_error(std::string_view(text));
  EXPECT_EQ(e.code, "bad_value");
  EXPECT_NE(e.reason.find("1e999"), std::string::npos) << e.reason;

  // Deep nesting, inside an otherwise valid op.
  std::string deep = "{\"op\":\"undo\",\"x\":" + std::string(600, '[') + std::string(600, ']') + "}";
  EXPECT_EQ(op_error(std::string_view(deep)).code, "bad_json");
  std::string ok = "{\"op\":\"undo\",\"x\":" + std::string(500, '[') + std::string(500, ']') + "}";
  EXPECT_TRUE(std::holds_alternative<Operation>(decode_operation(std::string_view(ok))));
  // Brackets inside strings do not count.
  std::string str = "{\"op\":\"undo\",\"x\":\"" + std::string(2000, '[') + "\\\"\"}";
  EXPECT_TRUE(std::holds_alternative<Operation>(decode_operation(std::string_view(str))));
  std::string million(1'000'000, '[');
  EXPECT_EQ(op_error(std::string_view(million)).code, "bad_json");
  std::string nul("{\"op\":\"undo\"}\0", 14);
  EXPECT_EQ(op_error(std::string_view(nul)).code, "bad_json");
}

// ---------------------------------------------------------------------------------------------
// Eye dropper, errors

TEST(ProtocolPick, DecodeAndRoundTrip) {
  json j{{"op", "pick"}, {"camera", camera_json(640, 480)}, {"point", {320.5, 240.5}}, {"extra", 1}};
  auto r = decode_pick(j);
  ASSERT_TRUE(std::holds_alternative<PickQuery>(r)) << std::get<DecodeError>(r).reason;
  PickQuery q = std::get<PickQuery>(r);
  EXPECT_EQ(q.point, glm::vec2(320.5f, 240.5f));
  EXPECT_EQ(q.camera.width, 640);
  auto r2 = decode_pick(std::string_view(encode_pick(q).dump()));
  ASSERT_TRUE(std::holds_alternative<PickQuery>(r2));
  EXPECT_EQ(std::get<PickQuery>(r2).point, q.point);
  EXPECT_EQ(std::get<PickQuery>(r2).camera.view, q.camera.view);

  j.erase("op");  // op is optional for a pick
  EXPECT_TRUE(std::holds_alternative<PickQuery>(decode_pick(j)));
  j["op"] = "stroke";
  EXPECT_EQ(std::get<DecodeError>(decode_pick(j)).code, "unknown_op");
  j.erase("op");
  j.erase("point");
  EXPECT_EQ(std::get<DecodeError>(decode_pick(j)).code, "missing_field");
  j["point"] = "center";
  EXPECT_EQ(std::get<DecodeError>(decode_pick(j)).code, "bad_type");
  j["point"] = {1, 1};
  j["camera"]["view"] = json::array();
  EXPECT_EQ(std::get<DecodeError>(decode_pick(j)).code, "bad_camera");
  EXPECT_EQ(std::get<DecodeError>(decode_pick(std::string_view("[1,"))).code, "bad_json");
  EXPECT_EQ(std::get<DecodeError>(decode_pick(json(3))).code, "bad_type");
}

TEST(ProtocolError, Shape) {
  json e = error_json(DecodeError{"bad_value", "radius must be > 0 and <= 4096, got -3"}, 17);
  EXPECT_EQ(e, json::parse(R"({"type":"error","id":17,"code":"bad_value",
                               "reason":"radius must be > 0 and <= 4096, got -3"})"));
  EXPECT_TRUE(error_json(DecodeError{"bad_json", "x"})["id"].is_null());
  EXPECT_EQ(encode(ErrorMessage{"a", {"busy", "try again"}}),
            R"({"code":"busy","id":"a","reason":"try again","type":"error"})");
  EXPECT_EQ(http_error_body({"not_found", "no such document"}), R"({"code":"not_found","reason":"no such document"})");
}

// Request ids come back as the client wrote them: numbers keep their kind, other types are no id.
TEST(ProtocolSession, RequestIdsEchoByteExact) {
  auto id_of = [](const char* text) { return decode_client_message(text, 10).id; };
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":17})")}), R"({"id":17,"type":"pong"})");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":-3})")}), R"({"id":-3,"type":"pong"})");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":1.5})")}), R"({"id":1.5,"type":"pong"})");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":"x\u00e9"})")}), "{\"id\":\"x\xc3\xa9\",\"type\":\"pong\"}");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":true})")}), R"({"id":null,"type":"pong"})");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping"})")}), R"({"id":null,"type":"pong"})");
  EXPECT_EQ(encode(PongMessage{id_of(R"({"type":"ping","id":18446744073709551615})")}),
            R"({"id":18446744073709551615,"type":"pong"})");
  EXPECT_EQ(id_of(R"({"type":"hash","id":4})"), RequestId(4));
  EXPECT_FALSE(RequestId(nullptr).has_value());
  EXPECT_EQ(encode(AckMessage{nullptr, 1}), R"({"id":null,"seq":1,"type":"ack"})");
}

// The server's text messages, byte for byte as clients (and the e2e suite) read them.
TEST(ProtocolSession, ServerMessagesAsOnTheWire) {
  EXPECT_EQ(encode(AckMessage{5, 12}), R"({"id":5,"seq":12,"type":"ack"})");
  EXPECT_EQ(encode(AckMessage{"r", std::nullopt}), R"({"id":"r","type":"ack"})");
  EXPECT_EQ(encode(SnapshotMessage{3, 7}), R"({"patches":7,"seq":3,"type":"snapshot"})");
  EXPECT_EQ(encode(ClosedMessage{ClosedReason::moved}), R"({"reason":"moved","type":"closed"})");
  EXPECT_EQ(encode(ClosedMessage{ClosedReason::unavailable}), R"({"reason":"unavailable","type":"closed"})");
  EXPECT_EQ(encode(RenamedMessage{"cow"}), R"({"name":"cow","type":"renamed"})");
  EXPECT_EQ(encode(SettingsChangedMessage{{"z"}}), R"({"texel_floor":0,"type":"settings","up":"z"})");
  EXPECT_EQ(encode(DocumentSettings{"z", 2048}), R"({"texel_floor":2048,"up":"z"})");
  EXPECT_EQ(decode_settings(R"({"up":"z"})").up, "z");
  EXPECT_EQ(decode_settings(R"({"up":"x"})").up, "y");
  EXPECT_EQ(decode_settings("not json").up, "y");
  EXPECT_EQ(decode_settings(R"({"up":"z","texel_floor":4096})").texel_floor, 4096);
  EXPECT_EQ(decode_settings(R"({"up":"z"})").texel_floor, 0);
  EXPECT_EQ(decode_settings(R"({"texel_floor":100})").texel_floor, 0);
  EXPECT_EQ(encode(UndoDepthMessage{2, 9}), R"({"depth":9,"reason":"memory","type":"undo_depth","user":2})");
  EXPECT_EQ(encode(LeaveMessage{4}), R"({"client":4,"type":"leave"})");
  EXPECT_EQ(encode(HashReply{"h", 3, 0x0123456789abcdefull}), R"({"hash":"0123456789abcdef","id":"h","seq":3,"type":"hash"})");
  EXPECT_EQ(encode(PickReply{1, Rgba8{255, 0, 16, 255}, 42u}), R"({"color":"#ff0010","face":42,"hit":true,"id":1,"type":"pick"})");
  EXPECT_EQ(encode(PickReply{1, std::nullopt, std::nullopt}), R"({"hit":false,"id":1,"type":"pick"})");
  const std::vector<Refinement> rs = {{7, 2, 100, {0.5f, -1.0f, 0.1f}}};
  EXPECT_EQ(encode(RefineMessage{4, rs}), R"({"records":[[7,2,100,0.5,-1.0,0.10000000149011612]],"seq":4,"type":"refine"})");
  const std::vector<PatchId> patches = {3, 9};
  const std::vector<uint64_t> targets = {6, 5};
  const std::vector<BoundaryChange> bounds = {{1, 2, false, true}};
  DeltaMessage d;
  d.seq = 8;
  d.op = OpKind::undo;
  d.user = 2;
  d.client = 3;
  d.faces = 11;
  d.patches = patches;
  d.apply_ms = 1.23456;
  d.queue_ms = 0.0004;
  d.target_seq = 6;
  d.targets = targets;
  d.base = Rgba8{1, 2, 3, 255};
  d.boundaries = bounds;
  EXPECT_EQ(encode(d), R"({"apply_ms":1.235,"base":"#010203","boundaries":[[1,2,true]],"client":3,"eraser":"texture",)"
                       R"("faces":11,"op":"undo","patches":[3,9],"queue_ms":0.0,"seq":8,"target_seq":6,"targets":[6,5],)"
                       R"("type":"delta","user":2})");
  DeltaMessage plain;
  plain.seq = 1;
  plain.gesture = 1;
  EXPECT_EQ(encode(plain), R"({"apply_ms":0.0,"client":0,"faces":0,"gesture":1,"op":"stroke","patches":[],"queue_ms":0.0,)"
                           R"("seq":1,"type":"delta","user":0})");
  PresenceState st;
  st.name = "ann";
  st.cursor.emplace(std::array<double, 3>{1, 2.5, 3});
  PresenceState later;
  later.color = "#00ff00";
  st.merge(later);
  EXPECT_EQ(encode(PeerPresenceMessage{2, 5, &st}),
            R"({"client":2,"color":"#00ff00","cursor":[1.0,2.5,3.0],"name":"ann","type":"presence","user":5})");
  later.cursor.emplace(std::nullopt);
  st.merge(later);
  EXPECT_EQ(encode(PeerPresenceMessage{2, 5, &st}),
            R"({"client":2,"color":"#00ff00","cursor":null,"name":"ann","type":"presence","user":5})");
  WelcomeMessage w;
  w.doc = "d";
  w.name = "n";
  w.client = 1;
  w.user = 2;
  w.seq = 3;
  w.faces = 4;
  w.vertices = 5;
  w.base = Rgba8{255, 255, 255, 255};
  w.limits.ops_per_second = 60;
  w.eraser.colour = Rgba8{0, 0, 0, 255};
  EXPECT_EQ(encode(w), R"({"base":"#ffffff","client":1,"doc":"d","eraser":"#000000","faces":4,"limits":{)"
                       R"("max_brush_pixels":0,"max_connections":0,"max_coordinate":0.0,"max_documents":0,"max_faces":0,)"
                       R"("max_texture_pixels":0,"max_vertices":0,"max_viewport_pixels":0,"message_bytes":0,)"
                       R"("ops_per_second":60.0,"presence_per_second":0.0,"queue_bytes":0,"stroke_points":0,)"
                       R"("undo_bytes":0,"undo_steps":0,"upload_bytes":0},"name":"n","seq":3,"settings":{"texel_floor":0,"up":"y"},)"
                       R"("type":"welcome","user":2,"v":3,"vertices":5})");
  w.server = "s:1";
  EXPECT_NE(encode(w).find(R"("server":"s:1")"), std::string::npos);
  EXPECT_EQ(encode(DocumentInfo{"i", "n", 1, 2, 3, 4, 5, {}}),
            R"({"clients":4,"faces":1,"id":"i","name":"n","patches":3,"seq":5,"vertices":2})");
  // The upload's answer names what painting does not show.
  EXPECT_EQ(encode(DocumentInfo{"i", "n", 1, 2, 3, 4, 5, {"normal maps: kept"}}),
            R"({"clients":4,"faces":1,"id":"i","name":"n","notes":["normal maps: kept"],"patches":3,"seq":5,"vertices":2})");
}

TEST(ProtocolSession, CloseCodes) {
  EXPECT_EQ(close_value(CloseCode::moved), 4307);
  EXPECT_EQ(close_value(CloseCode::deleted), 4410);
  EXPECT_EQ(close_value(CloseCode::unknown_document), 4404);
  EXPECT_EQ(close_value(CloseCode::going_away), 1001);
  EXPECT_EQ(close_value(CloseCode::try_again_later), 1013);
  EXPECT_EQ(close_value(CloseCode::too_slow), 1008);
  EXPECT_EQ(close_value(CloseCode::damaged), 1011);
  EXPECT_EQ(close_value(CloseCode::message_too_big), 1009);
  EXPECT_STREQ(close_reason(CloseCode::moved), "document moved");
  EXPECT_STREQ(close_reason(CloseCode::deleted), "document deleted");
  EXPECT_STREQ(close_reason(CloseCode::try_again_later), "try again later");
}

// ---------------------------------------------------------------------------------------------
// Robustness: the JSONTestSuite corpus and mutated ops never crash or throw.

TEST(ProtocolRobustness, JsonTestSuite) {
  namespace fs = std::filesystem;
  fs::path dir = fs::path(CHAMELEON_SOURCE_DIR) / ".." / "shared" / "json-test-suite" / "test_parsing";
  if (!fs::is_directory(dir)) GTEST_SKIP() << "no JSONTestSuite corpus at " << dir;
  int n = 0, y = 0, i = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    std::string name = entry.path().filename().string();
    if (entry.path().extension() != ".json") continue;
    std::string text = read_file(entry.path());
    auto parsed = parse_json(text);
    // Every decoder is total on every file.
    auto op = decode_operation(std::string_view(text));
    auto pick = decode_pick(std::string_view(text));
    if (name.rfind("n_", 0) == 0) {
      ++n;
      EXPECT_TRUE(std::holds_alternative<DecodeError>(parsed)) << name << " parsed but is invalid JSON";
      EXPECT_TRUE(std::holds_alternative<DecodeError>(op)) << name;
      EXPECT_TRUE(std::holds_alternative<DecodeError>(pick)) << name;
      if (auto* e = std::get_if<DecodeError>(&parsed)) {
        EXPECT_FALSE(e->reason.empty()) << name;
      }
    } else if (name.rfind("y_", 0) == 0) {
      ++y;
      if (auto* e = std::get_if<DecodeError>(&parsed))
        ADD_FAILURE() << name << " is valid JSON but gave " << e->code << ": " << e->reason;
      // Valid JSON, but none of these is an operation.
      EXPECT_TRUE(std::holds_alternative<DecodeError>(op)) << name;
      if (auto* j = std::get_if<nlohmann::json>(&parsed)) {
        EXPECT_TRUE(std::holds_alternative<DecodeError>(decode_operation(*j))) << name;
        EXPECT_TRUE(std::holds_alternative<DecodeError>(decode_camera(*j))) << name;
      }
    } else {
      ++i;  // implementation-defined: either answer, but no crash
    }
  }
  EXPECT_GT(n, 150);
  EXPECT_GT(y, 80);
  EXPECT_GT(i, 10);
}

TEST(ProtocolRobustness, MutatedOpsNeverThrow) {
  json boundary = json::parse(R"({"op":"boundary","edges":[[0,1],[2,3]],"on":true})");
  json fill{{"op", "fill"}, {"camera", camera_json()}, {"point", {3, 4}}, {"color", "#00ff7f"}};
  std::vector<std::string> seeds{stroke_json().dump(), boundary.dump(), fill.dump(), R"({"op":"undo"})"};
  std::mt19937 rng(1234);
  const char alphabet[] = "{}[]\",:0123456789.-+eE \\tnrufalsx#\x80\xff";
  int ok = 0;
  for (int iter = 0; iter < 20000; ++iter) {
    std::string s = seeds[size_t(iter) % seeds.size()];
    int edits = 1 + int(rng() % 4);
    for (int k = 0; k < edits && !s.empty(); ++k) {
      size_t pos = rng() % s.size();
      switch (rng() % 4) {
        case 0: s[pos] = alphabet[rng() % (sizeof alphabet - 1)]; break;
        case 1: s.erase(pos, 1 + rng() % 8); break;
        case 2: s.insert(pos, 1, alphabet[rng() % (sizeof alphabet - 1)]); break;
        case 3: s.resize(pos); break;
      }
    }
    auto r = decode_operation(std::string_view(s));
    if (std::holds_alternative<Operation>(r)) {
      ++ok;
      // Whatever decodes re-encodes to something that decodes to the same thing.
      json again = encode_operation(std::get<Operation>(r));
      auto r2 = decode_operation(again);
      ASSERT_TRUE(std::holds_alternative<Operation>(r2)) << s;
      EXPECT_EQ(encode_operation(std::get<Operation>(r2)), again) << s;
    } else {
      EXPECT_FALSE(std::get<DecodeError>(r).code.empty());
    }
    (void)decode_pick(std::string_view(s));
  }
  EXPECT_GT(ok, 0);
}

// Packed FACES (PROTOCOL.md §9.3, flag bit 1) give back the plain message byte for byte, whatever
// the floats hold (every bit pattern: the state hash is over these exact bytes), and a packed
// message that lies about its count or is corrupt is refused.
TEST(Session, SettingsMessagesNameTheUpAxis) {
  auto ok = decode_client_message(R"({"type":"settings","id":3,"up":"z"})", 100000);
  ASSERT_TRUE(std::holds_alternative<ClientMessage>(ok.body));
  const auto* m = std::get_if<SettingsMessage>(&std::get<ClientMessage>(ok.body));
  ASSERT_TRUE(m);
  EXPECT_EQ(m->up, "z");
  EXPECT_FALSE(m->texel_floor);
  EXPECT_EQ(ok.id, 3);
  // The texel-density floor alone: the up axis stays as it is.
  auto floor = decode_client_message(R"({"type":"settings","id":4,"texel_floor":2048})", 100000);
  ASSERT_TRUE(std::holds_alternative<ClientMessage>(floor.body));
  const auto* f = std::get_if<SettingsMessage>(&std::get<ClientMessage>(floor.body));
  ASSERT_TRUE(f);
  EXPECT_FALSE(f->up);
  EXPECT_EQ(f->texel_floor, 2048);
  for (const auto& [text, code] : std::vector<std::pair<std::string, std::string>>{
           {R"({"type":"settings"})", "missing_field"},
           {R"({"type":"settings","up":1})", "bad_type"},
           {R"({"type":"settings","up":"x"})", "bad_value"},
           {R"({"type":"settings","up":"Z"})", "bad_value"},
           {R"({"type":"settings","texel_floor":"2048"})", "bad_type"},
           {R"({"type":"settings","texel_floor":100})", "bad_value"},
           {R"({"type":"settings","texel_floor":2048.5})", "bad_value"},
           {R"({"type":"settings","texel_floor":-2048})", "bad_value"},
           {R"({"type":"settings","texel_floor":1e30})", "bad_value"}}) {
    auto r = decode_client_message(text, 100000);
    ASSERT_TRUE(std::holds_alternative<DecodeError>(r.body)) << text;
    EXPECT_EQ(std::get<DecodeError>(r.body).code, code) << text;
  }
}

TEST(Wire, EdgesRoundTripAndRefuseWhatIsNotOne) {
  std::vector<uint8_t> masks(5000, 0);
  for (size_t i = 0; i < masks.size(); i += 7) masks[i] = uint8_t(i % 64);
  const std::string msg = protocol::edges_message(12, masks);
  EXPECT_LT(msg.size(), 16 + masks.size() / 4) << "deflated";
  auto back = protocol::decode_edges(msg);
  ASSERT_TRUE(back);
  EXPECT_EQ(*back, masks);
  EXPECT_EQ(protocol::parse_header(msg)->seq, 12u);
  std::string cut = msg.substr(0, msg.size() - 3);
  EXPECT_FALSE(protocol::decode_edges(cut));
  std::string lie = msg;
  lie[8] = char(lie[8] + 1);  // a count the stream does not inflate to
  EXPECT_FALSE(protocol::decode_edges(lie));
  std::vector<uint8_t> bad(10, 64);  // a bit past the user marks
  EXPECT_FALSE(protocol::decode_edges(protocol::edges_message(1, bad)));
}

TEST(Wire, PackedFacesUnpackToTheSameBytes) {
  std::mt19937 rng(3);
  for (size_t n : {size_t(256), size_t(1000), size_t(20000)}) {
    std::vector<FaceEntry> entries(n * 2);
    std::vector<uint32_t> faces;
    for (uint32_t f = 0; f < entries.size(); ++f) {
      FaceEntry& e = entries[f];
      e.patch = rng() % 7 == 0 ? rng() : 1000 + f / 50;  // runs, with jumps
      for (int k = 0; k < 3; ++k) {
        uint32_t bits = rng();
        float x;
        std::memcpy(&x, &bits, 4);  // any pattern, NaNs and denormals included
        e.uv[k] = {rng() % 3 ? float(f % 97) / 97.0f : x, float(rng() % 1000) / 1000.0f};
        e.q[k] = rng() % 5 ? 1.0f : x;
      }
      if (f % 2 == 0) faces.push_back(f);
    }
    const std::string plain = faces_message(9, true, faces, entries);
    const std::string packed = pack_faces_message(plain, 6);
    ASSERT_NE(packed, plain);
    auto h = parse_header(packed);
    ASSERT_TRUE(h);
    EXPECT_EQ(h->b, 3u);  // snapshot + packed
    std::printf("%zu faces: %zu bytes plain, %zu packed (%.1fx)\n", n, plain.size(), packed.size(),
                double(plain.size()) / double(packed.size()));
    auto a = decode_faces(plain), b = decode_faces(packed);
    ASSERT_TRUE(a && b);
    EXPECT_EQ(a->faces, b->faces);
    ASSERT_EQ(a->entries.size(), b->entries.size());
    for (size_t i = 0; i < a->entries.size(); ++i) {
      EXPECT_EQ(a->entries[i].patch, b->entries[i].patch);
      EXPECT_EQ(std::memcmp(&a->entries[i].uv, &b->entries[i].uv, sizeof(a->entries[i].uv)), 0) << i;
      EXPECT_EQ(std::memcmp(&a->entries[i].q, &b->entries[i].q, sizeof(a->entries[i].q)), 0) << i;
    }
    // Corrupt or lying packed messages are refused.
    std::string bad = packed;
    bad[bad.size() / 2] ^= 0x5a;
    EXPECT_FALSE(decode_faces(bad).has_value());
    std::string lie = packed;
    const uint32_t more = uint32_t(n + 1);
    std::memcpy(lie.data() + 8, &more, 4);
    EXPECT_FALSE(decode_faces(lie).has_value());
    const uint32_t huge = 0xffffffffu;
    std::memcpy(lie.data() + 8, &huge, 4);
    EXPECT_FALSE(decode_faces(lie).has_value());
  }
  // Small messages stay plain.
  std::vector<FaceEntry> few(10);
  const std::string small = faces_message(1, false, {0, 1, 2}, few);
  EXPECT_EQ(pack_faces_message(small, 6), small);
}
