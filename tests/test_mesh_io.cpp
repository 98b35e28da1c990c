// Mesh loaders on the real meshes of ../shared/meshes and on small (broken) files built here.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <sstream>

#include <unistd.h>

#include "mesh_io.h"
#include "test_support.h"

using namespace chameleon;
using chameleon::test::TempDir;
namespace fs = std::filesystem;

namespace {

const std::string kDir = CHAMELEON_MESH_DIR;

std::string path_of(const std::string& rel) { return kDir + "/" + rel; }

std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

Mesh load_ok(const std::string& path, const LoadOptions& opt = {}) {
  LoadResult r = load_mesh_file(path, opt);
  if (auto* e = std::get_if<MeshError>(&r)) {
    ADD_FAILURE() << "load failed: " << e->message();
    return Mesh{};
  }
  return std::get<Mesh>(std::move(r));
}

MeshError load_err(std::string_view bytes, const std::string& name, const LoadOptions& opt = {}) {
  LoadResult r = load_mesh_bytes(bytes, name, "", opt);
  if (auto* e = std::get_if<MeshError>(&r)) return *e;
  ADD_FAILURE() << name << ": expected an error, got a mesh with "
                << std::get<Mesh>(r).face_count() << " faces";
  return MeshError{};
}

Mesh bytes_ok(std::string_view bytes, const std::string& name, const std::string& base_dir = "",
              const LoadOptions& opt = {}) {
  LoadResult r = load_mesh_bytes(bytes, name, base_dir, opt);
  if (auto* e = std::get_if<MeshError>(&r)) {
    ADD_FAILURE() << "load failed: " << e->message();
    return Mesh{};
  }
  return std::get<Mesh>(std::move(r));
}

void expect_sane(const Mesh& m) {
  ASSERT_EQ(m.face_group.size(), m.faces.size());
  for (const auto& f : m.faces)
    for (int k = 0; k < 3; ++k) ASSERT_LT(f[k], m.positions.size());
  for (const auto& p : m.positions) ASSERT_TRUE(std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z));
  for (uint32_t g : m.face_group) ASSERT_LT(g, m.group_names.size());
  if (!m.corner_uvs.empty()) {
    ASSERT_EQ(m.corner_uvs.size(), m.faces.size() * 3);
  }
  if (m.texture) {
    ASSERT_EQ(m.corner_uvs.size(), m.faces.size() * 3);
    ASSERT_FALSE(m.texture->empty());
    ASSERT_EQ(m.texture->pixels.size(), size_t(m.texture->width) * size_t(m.texture->height));
  }
}


template <typename T>
void put(std::string& s, T v, bool big = false) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  if (big) std::reverse(b, b + sizeof(T));
  s.append(b, sizeof(T));
}

std::string binary_stl(const std::vector<std::array<glm::vec3, 3>>& tris, uint32_t declared,
                       const std::string& header = "binary stl") {
  std::string s = header;
  s.resize(80, ' ');
  put<uint32_t>(s, declared);
  for (const auto& t : tris) {
    for (int i = 0; i < 3; ++i) put<float>(s, 0.0f);
    for (const auto& v : t)
      for (int i = 0; i < 3; ++i) put<float>(s, v[i]);
    put<uint16_t>(s, 0);
  }
  return s;
}

// Rotates a triangle so that its smallest index comes first (orientation kept).
glm::uvec3 canonical(glm::uvec3 t) {
  while (t.x > t.y || t.x > t.z) t = glm::uvec3(t.y, t.z, t.x);
  return t;
}

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

}  // namespace

// ---- real meshes ---------------------------------------------------------------------------

struct Expect {
  const char* file;
  size_t vertices;
  size_t faces;
  bool textured;
};

class RealMesh : public ::testing::TestWithParam<Expect> {};

TEST_P(RealMesh, LoadsWithExpectedCounts) {
  const Expect& e = GetParam();
  Mesh m = load_ok(path_of(e.file));
  EXPECT_EQ(m.face_count(), e.faces) << e.file;
  if (e.vertices) {
    EXPECT_EQ(m.positions.size(), e.vertices) << e.file;
  }
  EXPECT_EQ(m.has_texture(), e.textured) << e.file;
  expect_sane(m);
}

INSTANTIATE_TEST_SUITE_P(
    Meshes, RealMesh,
    ::testing::Values(Expect{"suzanne.obj", 507, 968, false},
                      Expect{"bunny-npm-lowres.obj", 1839, 3674, false},
                      Expect{"spot/spot_triangulated.obj", 2930, 5856, false},
                      Expect{"teapot.obj", 3644, 6320, false}, Expect{"beetle.obj", 1148, 2053, false},
                      Expect{"stanford-bunny.obj", 35947, 69451, false},
                      Expect{"armadillo-50k.obj", 25002, 50000, false},
                      Expect{"igea-tris.ply", 134345, 268686, false},
                      Expect{"igea-tristrips.ply", 134345, 268686, false},
                      Expect{"gltf/Duck.glb", 2399, 4212, true},
                      Expect{"gltf/BoxTextured-draco.glb", 0, 12, true},
                      Expect{"gltf/Box-draco.glb", 0, 12, false},
                      Expect{"gltf/DamagedHelmet.glb", 14556, 15452, true},
                      Expect{"draco/bunny.drc", 0, 69451, false}),
    [](const auto& param_info) {
      std::string n = param_info.param.file;
      for (char& c : n)
        if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
      return n;
    });

TEST(MeshIo, SpotWithTextureOption) {
  LoadOptions opt;
  opt.texture_path = path_of("spot/spot_texture.png");
  Mesh m = load_ok(path_of("spot/spot_triangulated.obj"), opt);
  ASSERT_EQ(m.face_count(), 5856u);
  ASSERT_TRUE(m.has_texture());
  EXPECT_EQ(m.texture->width, 1024);
  EXPECT_EQ(m.texture->height, 1024);
  // glTF convention: v' = 1 - v. The file's first face is "f 739/1 735/2 736/3" with
  // vt 1 = (0.800375, 0.667457) and vt 2 = (0.789584, 0.668215).
  EXPECT_EQ(m.faces[0], glm::uvec3(738, 734, 735));
  EXPECT_NEAR(m.corner_uvs[0].x, 0.800375f, 1e-6f);
  EXPECT_NEAR(m.corner_uvs[0].y, 1.0f - 0.667457f, 1e-6f);
  EXPECT_NEAR(m.corner_uvs[1].y, 1.0f - 0.668215f, 1e-6f);
}

TEST(MeshIo, TextureOptionFailureIsAnError) {
  LoadOptions opt;
  opt.texture_path = "/nonexistent/texture.png";
  LoadResult r = load_mesh_file(path_of("spot/spot_triangulated.obj"), opt);
  ASSERT_TRUE(std::holds_alternative<MeshError>(r));
  EXPECT_TRUE(contains(std::get<MeshError>(r).message(), "texture")) << std::get<MeshError>(r).message();
}

TEST(MeshIo, GltfTextures) {
  Mesh duck = load_ok(path_of("gltf/Duck.glb"));
  ASSERT_TRUE(duck.has_texture());
  EXPECT_GT(duck.texture->width, 0);
  Mesh box = load_ok(path_of("gltf/BoxTextured-draco.glb"));
  ASSERT_TRUE(box.has_texture());
  EXPECT_EQ(box.corner_uvs.size(), 36u);
  EXPECT_EQ(box.group_names.size(), 1u);
  // The Khronos BoxTextured UVs span u in [0, 6] (REPEAT wrapping), v in [0, 1]; Draco
  // dequantisation keeps them within a small error.
  for (const auto& uv : box.corner_uvs) {
    EXPECT_GE(uv.x, -0.01f);
    EXPECT_LE(uv.x, 6.01f);
    EXPECT_GE(uv.y, -0.01f);
    EXPECT_LE(uv.y, 1.01f);
  }
}

TEST(MeshIo, GltfNodeTransformApplied) {
  // The Draco box: node transforms give a unit cube centred at the origin.
  Mesh box = load_ok(path_of("gltf/Box-draco.glb"));
  glm::vec3 lo(1e9f), hi(-1e9f);
  for (const auto& p : box.positions) {
    lo = glm::min(lo, p);
    hi = glm::max(hi, p);
  }
  EXPECT_NEAR(hi.x - lo.x, 1.0f, 1e-3f);
  EXPECT_NEAR(hi.y - lo.y, 1.0f, 1e-3f);
  EXPECT_NEAR(hi.z - lo.z, 1.0f, 1e-3f);
}

TEST(MeshIo, TristripsMatchFaceList) {
  Mesh tris = load_ok(path_of("igea-tris.ply"));
  Mesh strips = load_ok(path_of("igea-tristrips.ply"));
  ASSERT_EQ(tris.face_count(), 268686u);
  ASSERT_EQ(strips.face_count(), tris.face_count());
  ASSERT_EQ(strips.positions.size(), tris.positions.size());
  EXPECT_EQ(strips.positions, tris.positions);
  auto key = [](glm::uvec3 t) {
    t = canonical(t);
    return std::array<uint32_t, 3>{t.x, t.y, t.z};
  };
  std::vector<std::array<uint32_t, 3>> a, b;
  for (const auto& t : tris.faces) a.push_back(key(t));
  for (const auto& t : strips.faces) b.push_back(key(t));
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  EXPECT_TRUE(a == b) << "oriented triangle sets differ";
}

// Loads the two large meshes and prints the time (no timed assertion: figures are bench work).
TEST(MeshIo, LargeMeshesLoad) {
  for (const char* f : {"igea-tris.ply", "armadillo-50k.obj"}) {
    auto t0 = std::chrono::steady_clock::now();
    Mesh m = load_ok(path_of(f));
    double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    std::printf("[ timing ] %s: %.1f ms (%zu faces)\n", f, ms, m.face_count());
    EXPECT_GE(m.face_count(), 50000u) << f;
  }
}

// ---- OBJ -----------------------------------------------------------------------------------

TEST(Obj, GroupsObjectsMaterials) {
  TempDir dir;
  std::string p = dir.write("groups.obj",
                            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                            "g first\nf 1 2 3\nf 1 3 4\n"
                            "g second\nf 1 2 4\n"
                            "g first\nf 2 3 4\n"
                            "usemtl red\nf 1 2 3\n");
  Mesh m = load_ok(p);
  ASSERT_EQ(m.face_count(), 5u);
  EXPECT_EQ(m.face_group, (std::vector<uint32_t>{0, 0, 1, 0, 2}));
  ASSERT_EQ(m.group_names.size(), 3u);
  EXPECT_EQ(m.group_names[0], "first");
  EXPECT_EQ(m.group_names[1], "second");
  EXPECT_EQ(m.group_names[2], "first/red");
}

TEST(Obj, IndexFormsNegativeIndicesAndFans) {
  std::string obj =
      "# comment\r\n"
      "v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\n"
      "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
      "vn 0 0 1\n"
      "f 1/1/1 2/2/1 3/3/1 4/4/1\n"  // quad -> 2 triangles
      "f -4/-4 -3/-3 -2/-2\n"        // relative
      "f 1//1 2//1 4//1\n"
      "f 1 3 4\n";
  Mesh m = bytes_ok(obj, "forms.obj");
  ASSERT_EQ(m.face_count(), 5u);
  EXPECT_EQ(m.faces[0], glm::uvec3(0, 1, 2));
  EXPECT_EQ(m.faces[1], glm::uvec3(0, 2, 3));
  EXPECT_EQ(m.faces[2], glm::uvec3(0, 1, 2));
  EXPECT_EQ(m.faces[3], glm::uvec3(0, 1, 3));
  EXPECT_TRUE(m.corner_uvs.empty());  // not every face has UVs
  EXPECT_FALSE(m.has_texture());
}

TEST(Obj, UvsFlippedToGltfConvention) {
  std::string obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.25 0.1\nvt 0.5 0.2\nvt 0.75 1\nf 1/1 2/2 3/3\n";
  Mesh m = bytes_ok(obj, "uv.obj");
  ASSERT_EQ(m.corner_uvs.size(), 3u);
  EXPECT_FLOAT_EQ(m.corner_uvs[0].x, 0.25f);
  EXPECT_FLOAT_EQ(m.corner_uvs[0].y, 0.9f);
  EXPECT_FLOAT_EQ(m.corner_uvs[1].y, 0.8f);
  EXPECT_FLOAT_EQ(m.corner_uvs[2].y, 0.0f);
  EXPECT_FALSE(m.texture.has_value());
}

TEST(Obj, MtllibMapKd) {
  TempDir dir;
  dir.write("tex.png", read_bytes(path_of("spot/spot_texture.png")));
  dir.write("m.mtl", "newmtl plain\nKd 1 0 0\nnewmtl skin\nKd 1 1 1\nmap_Kd -s 1 1 1 tex.png\n");
  std::string p = dir.write("m.obj",
                            "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                            "usemtl skin\nf 1/1 2/2 3/3\n");
  Mesh m = load_ok(p);
  ASSERT_TRUE(m.has_texture());
  EXPECT_EQ(m.texture->width, 1024);
  // From memory without a base directory the MTL is not read.
  Mesh mem = bytes_ok(read_bytes(p), "m.obj", "");
  EXPECT_FALSE(mem.has_texture());
  EXPECT_EQ(mem.corner_uvs.size(), 3u);
}

TEST(Obj, MixedTexturesGiveNoTexture) {
  TempDir dir;
  dir.write("tex.png", read_bytes(path_of("spot/spot_texture.png")));
  dir.write("a.mtl", "newmtl one\nmap_Kd tex.png\n");
  dir.write("b.mtl", "newmtl two\nKd 1 0 0\n");
  std::string body = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                     "usemtl one\nf 1/1 2/2 3/3\nusemtl two\nf 1/1 3/3 2/2\n";
  Mesh m = load_ok(dir.write("mixed.obj", "mtllib a.mtl b.mtl\n" + body));
  EXPECT_EQ(m.corner_uvs.size(), 6u);
  EXPECT_FALSE(m.has_texture());  // "two" has no map_Kd: one image cannot serve both
  ASSERT_EQ(m.group_names.size(), 2u);
  Mesh one = load_ok(dir.write("one.obj", "mtllib a.mtl b.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\n"
                                          "usemtl one\nf 1/1 2/1 3/1\n"));
  EXPECT_TRUE(one.has_texture());
}

TEST(Obj, DegenerateFacesKept) {
  Mesh m = bytes_ok("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 1 2\nf 1 2 3\nf 1 2 4\n", "degenerate.obj");
  EXPECT_EQ(m.face_count(), 3u);  // face numbering stays the file's
}

TEST(Obj, ForwardReferenceAllowed) {
  Mesh m = bytes_ok("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n", "forward.obj");
  EXPECT_EQ(m.face_count(), 1u);
}

// ---- PLY -----------------------------------------------------------------------------------

TEST(Ply, AsciiWithExtraPropertiesAndUnknownElements) {
  std::string ply =
      "ply\nformat ascii 1.0\ncomment hi\n"
      "element material 2\nproperty list uchar float rgb\nproperty int id\n"
      "element vertex 4\nproperty double x\nproperty uchar red\nproperty float y\nproperty list uchar int junk\n"
      "property float z\n"
      "element face 2\nproperty uchar flags\nproperty list uint8 uint32 vertex_index\nproperty float q\n"
      "element edge 1\nproperty int a\nproperty int b\n"
      "end_header\n"
      "3 1 2 3 7\n0 9\n"
      "0 255 0 2 5 6 0\n1 0 0 0 0\n1 1 1 1 9 0\n0 7 1 0 0\n"
      "3 4 0 1 2 3 0.5\n"
      "1 3 0 2 3 0.5\n"
      "0 1\n";
  Mesh m = bytes_ok(ply, "a.ply");
  ASSERT_EQ(m.positions.size(), 4u);
  EXPECT_EQ(m.positions[2], glm::vec3(1, 1, 0));
  ASSERT_EQ(m.face_count(), 3u);
  EXPECT_EQ(m.faces[0], glm::uvec3(0, 1, 2));
  EXPECT_EQ(m.faces[1], glm::uvec3(0, 2, 3));
  EXPECT_EQ(m.faces[2], glm::uvec3(0, 2, 3));
}

std::string binary_ply(bool big, bool strips) {
  std::string s = std::string("ply\nformat ") + (big ? "binary_big_endian" : "binary_little_endian") +
                  " 1.0\nelement extra 2\nproperty short s\nproperty list uchar double d\n"
                  "element vertex 4\nproperty float x\nproperty double y\nproperty int16 z\nproperty uchar r\n" +
                  (strips ? "element tristrips 1\nproperty list int int vertex_indices\n"
                          : "element face 2\nproperty list ushort int vertex_indices\n") +
                  "end_header\n";
  for (int i = 0; i < 2; ++i) {
    put<int16_t>(s, 5, big);
    put<uint8_t>(s, 2, big);
    put<double>(s, 1.5, big);
    put<double>(s, 2.5, big);
  }
  const float xs[4] = {0, 1, 1, 0};
  const double ys[4] = {0, 0, 1, 1};
  for (int i = 0; i < 4; ++i) {
    put<float>(s, xs[i], big);
    put<double>(s, ys[i], big);
    put<int16_t>(s, int16_t(i), big);
    put<uint8_t>(s, 200, big);
  }
  if (strips) {
    // strip 0 1 3 2, restart, strip 0 1 2
    int32_t idx[] = {0, 1, 3, 2, -1, 0, 1, 2};
    put<int32_t>(s, 8, big);
    for (int32_t v : idx) put<int32_t>(s, v, big);
  } else {
    put<uint16_t>(s, 3, big);
    for (int32_t v : {0, 1, 2}) put<int32_t>(s, v, big);
    put<uint16_t>(s, 4, big);
    for (int32_t v : {0, 1, 2, 3}) put<int32_t>(s, v, big);
  }
  return s;
}

TEST(Ply, BinaryLittleAndBigEndian) {
  for (bool big : {false, true}) {
    Mesh m = bytes_ok(binary_ply(big, false), big ? "be.ply" : "le.ply");
    ASSERT_EQ(m.positions.size(), 4u) << big;
    EXPECT_EQ(m.positions[2], glm::vec3(1, 1, 2));
    EXPECT_EQ(m.positions[3], glm::vec3(0, 1, 3));
    ASSERT_EQ(m.face_count(), 3u);
    EXPECT_EQ(m.faces[2], glm::uvec3(0, 2, 3));
  }
}

TEST(Ply, TristripsAlternateWinding) {
  for (bool big : {false, true}) {
    Mesh m = bytes_ok(binary_ply(big, true), "strips.ply");
    ASSERT_EQ(m.face_count(), 3u);
    EXPECT_EQ(m.faces[0], glm::uvec3(0, 1, 3));
    EXPECT_EQ(m.faces[1], glm::uvec3(3, 1, 2));  // odd triangle: (s1, s0, s2) of (1, 3, 2)
    EXPECT_EQ(m.faces[2], glm::uvec3(0, 1, 2));
  }
  std::string ascii =
      "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
      "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
      "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 3 2\n";
  Mesh a = bytes_ok(ascii, "strips_ascii.ply");
  ASSERT_EQ(a.face_count(), 2u);
  EXPECT_EQ(a.faces[1], glm::uvec3(3, 1, 2));
}

// ---- STL -----------------------------------------------------------------------------------

TEST(Stl, AsciiAndBinary) {
  std::string ascii =
      "solid cube\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 1 1 0\n"
      "  endloop\n endfacet\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 1 0\n"
      "   vertex 0 1 0\n  endloop\n endfacet\nendsolid cube\n";
  Mesh a = bytes_ok(ascii, "a.stl");
  EXPECT_EQ(a.face_count(), 2u);
  EXPECT_EQ(a.positions.size(), 6u);
  std::vector<std::array<glm::vec3, 3>> tris = {
      {glm::vec3(0, 0, 0), glm::vec3(1, 0, 0), glm::vec3(1, 1, 0)},
      {glm::vec3(0, 0, 0), glm::vec3(1, 1, 0), glm::vec3(0, 1, 1)}};
  // A binary file whose header starts with "solid": detected by its size.
  Mesh b = bytes_ok(binary_stl(tris, 2, "solid looks like ascii"), "b.stl");
  ASSERT_EQ(b.face_count(), 2u);
  EXPECT_EQ(b.positions[5], glm::vec3(0, 1, 1));
}

std::string base64(const std::string& in) {
  static const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    uint32_t v = uint32_t(uint8_t(in[i])) << 16 | uint32_t(uint8_t(in[i + 1])) << 8 | uint8_t(in[i + 2]);
    for (int s = 18; s >= 0; s -= 6) out.push_back(k[(v >> s) & 63]);
  }
  if (i + 1 == in.size()) {
    uint32_t v = uint32_t(uint8_t(in[i])) << 16;
    out += {k[(v >> 18) & 63], k[(v >> 12) & 63], '=', '='};
  } else if (i + 2 == in.size()) {
    uint32_t v = uint32_t(uint8_t(in[i])) << 16 | uint32_t(uint8_t(in[i + 1])) << 8;
    out += {k[(v >> 18) & 63], k[(v >> 12) & 63], k[(v >> 6) & 63], '='};
  }
  return out;
}

// A .gltf with one buffer: 4 positions (a unit quad) then 4 uint16 indices.
std::string quad_gltf(const std::string& buffer_uri, size_t* buffer_len = nullptr) {
  std::string bin;
  const float p[12] = {0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0};
  for (float f : p) put<float>(bin, f);
  for (uint16_t i : {0, 1, 2, 3}) put<uint16_t>(bin, i);
  if (buffer_len) *buffer_len = bin.size();
  std::string uri = buffer_uri.empty() ? "data:application/octet-stream;base64," + base64(bin) : buffer_uri;
  return R"({"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],
  "nodes":[{"children":[1,2]},{"mesh":0,"translation":[10,0,0]},{"mesh":0,"scale":[-1,1,1]}],
  "meshes":[{"name":"quad","primitives":[{"attributes":{"POSITION":0},"indices":1,"mode":5},
                                          {"attributes":{"POSITION":0},"indices":1,"mode":0}]}],
  "buffers":[{"byteLength":56,"uri":")" + uri + R"("}],
  "bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":48},{"buffer":0,"byteOffset":48,"byteLength":8}],
  "accessors":[{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3"},
               {"bufferView":1,"componentType":5123,"count":4,"type":"SCALAR"}]})";
}

TEST(Gltf, StripsNodesMirrorAndDataUri) {
  Mesh m = bytes_ok(quad_gltf(""), "quad.gltf");
  // Two instances of a 4-index strip (2 triangles each); the POINTS primitive is skipped.
  ASSERT_EQ(m.face_count(), 4u);
  ASSERT_EQ(m.positions.size(), 8u);
  EXPECT_EQ(m.positions[1], glm::vec3(11, 0, 0));  // translated instance
  EXPECT_EQ(m.positions[5], glm::vec3(-1, 0, 0));  // mirrored instance
  EXPECT_EQ(m.faces[0], glm::uvec3(0, 1, 2));
  EXPECT_EQ(m.faces[1], glm::uvec3(1, 3, 2));      // odd strip triangle
  EXPECT_EQ(m.faces[2], glm::uvec3(4, 6, 5));      // mirrored: winding flipped
  EXPECT_EQ(m.face_group, (std::vector<uint32_t>{0, 0, 1, 1}));
  EXPECT_EQ(m.group_names.size(), 2u);
}

TEST(Gltf, ExternalBufferNeedsBaseDir) {
  TempDir dir;
  size_t len = 0;
  std::string text = quad_gltf("quad.bin", &len);
  std::string bin;
  const float p[12] = {0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0};
  for (float f : p) put<float>(bin, f);
  for (uint16_t i : {0, 1, 2, 3}) put<uint16_t>(bin, i);
  dir.write("quad.bin", bin);
  Mesh m = load_ok(dir.write("quad.gltf", text));
  EXPECT_EQ(m.face_count(), 4u);
  MeshError e = load_err(text, "quad.gltf");  // from memory, no base directory
  EXPECT_TRUE(contains(e.reason, "not read")) << e.message();
}

TEST(Gltf, BadJsonAndIndices) {
  MeshError j = load_err("{\"asset\": {\"version\": \"2.0\"},\n \"meshes\": [}", "broken.gltf");
  EXPECT_EQ(j.position, "line 2");
  std::string text = quad_gltf("");
  std::string bad = text;
  bad.replace(bad.find("\"count\":4,\"type\":\"VEC3\""), 23, "\"count\":2,\"type\":\"VEC3\"");
  MeshError e = load_err(bad, "oor.gltf");
  EXPECT_TRUE(contains(e.reason, "index 2 out of range (2 vertices)")) << e.message();
  std::string past = text;
  past.replace(past.find("\"count\":4,\"type\":\"SCALAR\""), 25, "\"count\":9,\"type\":\"SCALAR\"");
  MeshError p = load_err(past, "past.gltf");
  EXPECT_TRUE(contains(p.reason, "runs past")) << p.message();
  // GLB whose JSON chunk is not JSON: the byte offset is in the file.
  std::string glb = "glTF";
  std::string json = "{ nope }";
  put<uint32_t>(glb, 2);
  put<uint32_t>(glb, uint32_t(20 + json.size()));
  put<uint32_t>(glb, uint32_t(json.size()));
  put<uint32_t>(glb, 0x4E4F534Au);
  glb += json;
  MeshError g = load_err(glb, "nojson.glb");
  EXPECT_EQ(g.position, "byte 23");  // the "o" of "nope", where the literal goes wrong
}

// ---- errors --------------------------------------------------------------------------------

TEST(Errors, EmptyFile) {
  for (const char* n : {"e.obj", "e.ply", "e.stl", "e.glb", "e.gltf", "e.drc"}) {
    MeshError e = load_err("", n);
    EXPECT_TRUE(contains(e.reason, "no faces") || contains(e.reason, "empty")) << e.message();
    EXPECT_EQ(e.file, n);
  }
  MeshError e = load_err("# just a comment\nv 1 2 3\n", "novert.obj");
  EXPECT_EQ(e.reason, "no faces");
}

// A mesh whose every triangle is degenerate (points repeated, or all in a line) has nothing to
// paint: refused with the reason, in every format.
TEST(Errors, NoFaceWithAnyArea) {
  MeshError e = load_err("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "zero.obj");
  EXPECT_TRUE(contains(e.reason, "no face has any area")) << e.message();
  e = load_err("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 2 1\n", "line.obj");
  EXPECT_TRUE(contains(e.reason, "no face has any area")) << e.message();
  e = load_err("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
               "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n0 0 0\n0 0 0\n3 0 1 2\n",
               "zero.ply");
  EXPECT_TRUE(contains(e.reason, "no face has any area")) << e.message();
}

// The magic of a binary format names the content, whatever the file is called: a GLB saved as
// .obj loads as the GLB it is (it was read as OBJ text and refused with "no faces").
TEST(Errors, ABinaryFileWithTheWrongExtensionLoadsAsWhatItIs) {
  const std::string glb = read_bytes(path_of("gltf/Duck.glb"));
  const Mesh real = bytes_ok(glb, "Duck.glb");
  const Mesh misnamed = bytes_ok(glb, "duck.obj");
  EXPECT_EQ(misnamed.face_count(), real.face_count());
  const std::string drc = read_bytes(path_of("draco/bunny.drc"));
  EXPECT_EQ(bytes_ok(drc, "bunny.stl").face_count(), bytes_ok(drc, "bunny.drc").face_count());
}

TEST(Errors, ObjOutOfRangeIndex) {
  MeshError e = load_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 7\n", "oor.obj");
  EXPECT_EQ(e.position, "line 5");
  EXPECT_TRUE(contains(e.reason, "7") && contains(e.reason, "3 vertices")) << e.message();
  EXPECT_EQ(e.message(), "oor.obj: line 5: " + e.reason);
  MeshError r = load_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n", "rel.obj");
  EXPECT_EQ(r.position, "line 4");
  MeshError z = load_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "zero.obj");
  EXPECT_EQ(z.position, "line 4");
}

TEST(Errors, ObjNanAndBadNumbers) {
  MeshError e = load_err("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "nan.obj");
  EXPECT_EQ(e.position, "line 2");
  EXPECT_TRUE(contains(e.reason, "NaN")) << e.message();
  MeshError i = load_err("v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n", "inf.obj");
  EXPECT_EQ(i.position, "line 2");
  MeshError b = load_err("v 0 0 0\nv 1 0 0\nv 0 1x 0\nf 1 2 3\n", "bad.obj");
  EXPECT_EQ(b.position, "line 3");
  EXPECT_TRUE(contains(b.reason, "bad number")) << b.message();
  MeshError f = load_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "badf.obj");
  EXPECT_EQ(f.position, "line 4");
  MeshError two = load_err("v 0 0 0\nv 1 0 0\nf 1 2\n", "two.obj");
  EXPECT_EQ(two.position, "line 3");
  MeshError fw = load_err("f 1 2 4\nv 0 0 0\nv 1 0 0\nv 0 1 0\n", "fwd.obj");
  EXPECT_EQ(fw.position, "line 1");
}

TEST(Errors, MaxFaces) {
  LoadOptions opt;
  opt.max_faces = 100;
  LoadResult r = load_mesh_file(path_of("suzanne.obj"), opt);
  ASSERT_TRUE(std::holds_alternative<MeshError>(r));
  EXPECT_TRUE(contains(std::get<MeshError>(r).reason, "more than 100 faces"));
  EXPECT_TRUE(contains(std::get<MeshError>(r).position, "line "));
  LoadResult p = load_mesh_file(path_of("igea-tris.ply"), opt);
  ASSERT_TRUE(std::holds_alternative<MeshError>(p));
  EXPECT_TRUE(contains(std::get<MeshError>(p).position, "byte "));
  LoadResult g = load_mesh_file(path_of("gltf/Duck.glb"), opt);
  ASSERT_TRUE(std::holds_alternative<MeshError>(g));
}

TEST(Errors, TruncatedBinaryPly) {
  std::string full = binary_ply(false, false);
  MeshError e = load_err(std::string_view(full).substr(0, full.size() - 3), "trunc.ply");
  EXPECT_TRUE(contains(e.position, "byte ")) << e.message();
  EXPECT_TRUE(contains(e.reason, "truncated")) << e.message();
  // A huge declared count is refused before anything is allocated.
  std::string huge =
      "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n"
      "property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n"
      "end_header\n";
  LoadOptions opt;
  opt.max_vertices = size_t(1) << 40;
  MeshError h = load_err(huge + std::string(64, '\0'), "huge.ply", opt);
  EXPECT_TRUE(contains(h.reason, "truncated")) << h.message();
  // Real file cut in the middle of the faces.
  std::string igea = read_bytes(path_of("igea-tris.ply"));
  MeshError c = load_err(std::string_view(igea).substr(0, igea.size() / 2 + 1), "igea-cut.ply");
  EXPECT_TRUE(contains(c.position, "byte ")) << c.message();
}

TEST(Errors, PlyBadIndicesAndNan) {
  std::string head =
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
      "element face 1\nproperty list uchar int vertex_indices\nend_header\n";
  MeshError e = load_err(head + "0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", "oor.ply");
  EXPECT_EQ(e.position, "line 13");
  EXPECT_TRUE(contains(e.reason, "index 3 out of range (file has 3 vertices)")) << e.message();
  MeshError n = load_err(head + "0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", "nan.ply");
  EXPECT_EQ(n.position, "line 11");
  EXPECT_TRUE(contains(n.reason, "NaN")) << n.message();
  MeshError neg = load_err(head + "0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", "neg.ply");
  EXPECT_TRUE(contains(neg.reason, "-1")) << neg.message();
  MeshError bad = load_err(head + "0 0 0\n1 0 0\n0 zz 0\n3 0 1 2\n", "bad.ply");
  EXPECT_EQ(bad.position, "line 12");
  MeshError hdr = load_err("ply\nformat ascii 1.0\nelement vertex 3\nproperty float128 x\nend_header\n", "hdr.ply");
  EXPECT_EQ(hdr.position, "line 4");
  MeshError nohdr = load_err("ply\nformat ascii 1.0\nelement vertex 3\n", "nohdr.ply");
  EXPECT_TRUE(contains(nohdr.reason, "end_header"));
  MeshError magic = load_err("not a ply\n", "magic.ply");
  EXPECT_EQ(magic.position, "line 1");
}

TEST(Errors, TruncatedAndNanBinaryStl) {
  std::vector<std::array<glm::vec3, 3>> tris = {
      {glm::vec3(0, 0, 0), glm::vec3(1, 0, 0), glm::vec3(1, 1, 0)},
      {glm::vec3(0, 0, 0), glm::vec3(1, 1, 0), glm::vec3(0, 1, 1)}};
  std::string s = binary_stl(tris, 3);  // says 3, has 2
  MeshError e = load_err(s, "trunc.stl");
  EXPECT_EQ(e.position, "byte 184");
  EXPECT_TRUE(contains(e.reason, "truncated")) << e.message();
  MeshError h = load_err(std::string(50, 'x'), "short.stl");
  EXPECT_TRUE(contains(h.reason, "truncated")) << h.message();
  tris[1][2].y = std::nanf("");
  MeshError n = load_err(binary_stl(tris, 2), "nan.stl");
  EXPECT_EQ(n.position, "byte " + std::to_string(84 + 50 + 12 + 24));
  EXPECT_TRUE(contains(n.reason, "NaN")) << n.message();
  MeshError a = load_err("solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n", "cut.stl");
  EXPECT_TRUE(contains(a.reason, "truncated")) << a.message();
}

TEST(Errors, GarbageGlb) {
  MeshError e = load_err("this is not a glb file at all, just words", "garbage.glb");
  EXPECT_EQ(e.position, "byte 0");
  EXPECT_TRUE(contains(e.reason, "GLB")) << e.message();
  std::string duck = read_bytes(path_of("gltf/Duck.glb"));
  MeshError t = load_err(std::string_view(duck).substr(0, duck.size() / 2), "cut.glb");
  EXPECT_TRUE(contains(t.reason, "truncated")) << t.message();
  MeshError j = load_err("{\"asset\": {\"version\": \"2.0\"}, \"meshes\": [", "broken.gltf");
  EXPECT_FALSE(j.reason.empty());
  MeshError d = load_err(std::string("DRACO") + std::string(40, '\x7f'), "junk.drc");
  EXPECT_FALSE(d.reason.empty());
}

TEST(Errors, UnknownFormat) {
  MeshError e = load_err("\x01\x02\x03 whatever", "mesh.xyz");
  EXPECT_TRUE(contains(e.reason, "unknown")) << e.message();
  LoadResult r = load_mesh_file("/nonexistent/file.obj");
  ASSERT_TRUE(std::holds_alternative<MeshError>(r));
  EXPECT_EQ(std::get<MeshError>(r).file, "/nonexistent/file.obj");
}

TEST(MeshIo, FormatByMagicWithoutExtension) {
  Mesh p = bytes_ok(read_bytes(path_of("gltf/Box-draco.glb")), "upload");
  EXPECT_EQ(p.face_count(), 12u);
  Mesh o = bytes_ok("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "upload2");
  EXPECT_EQ(o.face_count(), 1u);
  Mesh y = bytes_ok(binary_ply(false, false), "upload3");
  EXPECT_EQ(y.face_count(), 3u);
}

// Hostile input: every truncation and many random corruptions of small files are refused or
// loaded, never crash (run under CHAMELEON_SANITIZE for the full check).
TEST(Robustness, TruncationsAndCorruptions) {
  std::vector<std::pair<std::string, std::string>> seeds = {
      {"box.glb", read_bytes(path_of("gltf/Box-draco.glb"))},
      {"boxtex.glb", read_bytes(path_of("gltf/BoxTextured-draco.glb")).substr(0, 4000)},
      {"le.ply", binary_ply(false, false)},
      {"st.ply", binary_ply(true, true)},
      {"s.obj", "mtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nf 1/1 2/2 3/1\nf -1 -2 -3\n"},
      {"b.stl", binary_stl({{glm::vec3(0), glm::vec3(1, 0, 0), glm::vec3(0, 1, 0)}}, 1)},
  };
  seeds.push_back({"boxtex-full.glb", read_bytes(path_of("gltf/BoxTextured-draco.glb"))});
  std::mt19937 rng(1234);
  size_t loaded = 0, refused = 0;
  for (const auto& [name, bytes] : seeds) {
    const size_t step = std::max<size_t>(1, bytes.size() / 400);
    for (size_t n = 0; n < bytes.size(); n += step) {
      LoadResult r = load_mesh_bytes(std::string_view(bytes).substr(0, n), name, "");
      (std::holds_alternative<Mesh>(r) ? loaded : refused)++;
      if (auto* m = std::get_if<Mesh>(&r)) expect_sane(*m);
    }
    for (int k = 0; k < 300; ++k) {
      std::string b = bytes;
      int flips = 1 + int(rng() % 8);
      for (int f = 0; f < flips; ++f) b[rng() % b.size()] = char(rng());
      LoadResult r = load_mesh_bytes(b, name, "");
      (std::holds_alternative<Mesh>(r) ? loaded : refused)++;
      if (auto* m = std::get_if<Mesh>(&r)) expect_sane(*m);
      if (auto* e = std::get_if<MeshError>(&r)) {
        EXPECT_FALSE(e->reason.empty());
      }
    }
  }
  EXPECT_GT(refused, 0u);
  std::printf("[ fuzz ] %zu loaded, %zu refused\n", loaded, refused);
}

// A tiny Draco stream whose header claims millions of faces (found by the fuzzer: Draco itself
// would allocate gigabytes for it) is refused before decoding, with the reason.
TEST(MeshIo, DracoStreamClaimingHugeCountsIsRefused) {
  // Edgebreaker, bitstream 2.2: traversal 0, then varint vertices and faces (2^28 each).
  std::string drc = std::string("DRACO") + char(2) + char(2) + char(1) + char(1) + char(0) + char(0);
  drc += char(0);
  for (int k = 0; k < 2; ++k) drc += std::string("\x80\x80\x80\x80\x01", 5);
  drc += std::string(40, '\x1a');
  MeshError e = load_err(drc, "huge.drc");
  EXPECT_NE(e.message().find("claims"), std::string::npos) << e.message();
  // Real Draco files still load (bitstream 1.1 edgebreaker and 2.2 inside glTF).
  EXPECT_EQ(load_ok(path_of("draco/bunny.drc")).face_count(), 69451u);
  EXPECT_EQ(load_ok(path_of("gltf/Box-draco.glb")).face_count(), 12u);
}

// The up axis a document starts with (its preset views): how the model rests, Y unless the
// model clearly rests on its lowest Z (a Z-up file); the same model turned Z-up is guessed Z.
TEST(UpAxis, GuessedFromHowTheModelRests) {
  for (const char* name : {"bunny-npm-lowres.obj", "stanford-bunny.obj", "armadillo-50k.obj", "spot/spot_triangulated.obj",
                           "teapot.obj", "suzanne.obj"}) {
    LoadResult r = load_mesh_file(chameleon::test::mesh_path(name));
    ASSERT_TRUE(std::holds_alternative<Mesh>(r)) << name;
    Mesh m = std::get<Mesh>(std::move(r));
    const char y = guess_up_axis(m);
    for (glm::vec3& p : m.positions) p = {p.x, -p.z, p.y};  // turned a quarter about X: Y up becomes Z up
    const char z = guess_up_axis(m);
    std::printf("%s: as is %c, turned Z-up %c\n", name, y, z);
    EXPECT_EQ(y, 'y') << name;
    // Suzanne is a head with no base to rest on: no sign either way, so it stays Y (the default).
    if (std::string(name) != "suzanne.obj") {
      EXPECT_EQ(z, 'z') << name;
    }
  }
  LoadResult duck = load_mesh_file(chameleon::test::mesh_path("gltf/Duck.glb"));
  ASSERT_TRUE(std::holds_alternative<Mesh>(duck));
  Mesh d = std::get<Mesh>(std::move(duck));
  for (glm::vec3& p : d.positions) p = {p.x, -p.z, p.y};
  EXPECT_EQ(guess_up_axis(d), 'y') << "a glTF is Y-up by its specification";
}
