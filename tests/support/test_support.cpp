#include "test_support.h"
#include <atomic>
#include <fstream>
#include <random>
#include <unistd.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>

#include "png_codec.h"

namespace chameleon::test {

EglRenderer& renderer() {
  static std::unique_ptr<EglRenderer> r = [] {
    std::string err;
    auto p = EglRenderer::create(&err);
    if (!p) {
      std::fprintf(stderr, "EGL renderer unavailable: %s\n", err.c_str());
      std::abort();
    }
    return p;
  }();
  return *r;
}

std::string mesh_path(const std::string& name) { return std::string(CHAMELEON_MESH_DIR) + "/" + name; }

Mesh load(const std::string& name, const LoadOptions& options) {
  LoadResult r = load_mesh_file(mesh_path(name), options);
  if (auto* e = std::get_if<MeshError>(&r)) {
    ADD_FAILURE() << e->message();
    return {};
  }
  return std::move(std::get<Mesh>(r));
}

std::unique_ptr<Document> open_document(Mesh mesh, DocumentOptions options) {
  return std::make_unique<Document>(std::move(mesh), options, renderer());
}

std::unique_ptr<Document> open_document(const std::string& name, DocumentOptions options) {
  return open_document(load(name), options);
}

Camera view(const Document& doc, const char* name, int w, int h, float zoom) {
  return *preset_view(name, mesh_bounds(doc.mesh()), w, h, zoom);
}

bool zoomed_in(const Document& doc, const Camera& far, float factor, Camera& close) {
  const glm::vec2 c(float(far.width) * 0.5f, float(far.height) * 0.5f);
  const uint32_t hit = doc.pick_face(far, c);
  if (hit == kNoFace) return false;
  const glm::vec3 eye = glm::vec3(glm::inverse(far.view)[3]);
  const Ray ray = ray_through(far, c);
  // Depth of the hit along the ray: intersect with the hit face's plane.
  const glm::uvec3 tri = doc.mesh().faces[hit];
  const glm::vec3 p0 = doc.mesh().positions[tri[0]];
  const glm::vec3 n = glm::cross(doc.mesh().positions[tri[1]] - p0, doc.mesh().positions[tri[2]] - p0);
  const glm::vec3 target = ray.origin + ray.dir * (glm::dot(p0 - ray.origin, n) / glm::dot(ray.dir, n));
  const float dist = glm::length(eye - target);
  close = look_at_camera(target + (eye - target) / factor, target, {0, 1, 0}, 35.0f, far.width, far.height, dist * 0.01f,
                         dist * 3.0f);
  return true;
}

StrokeOp stroke(const Camera& cam, std::vector<glm::vec2> points, float radius, Rgba8 colour, bool laser,
                float opacity) {
  StrokeOp s;
  s.camera = cam;
  s.points = std::move(points);
  s.radius = radius;
  s.color = colour;
  s.laser = laser;
  s.opacity = opacity;
  return s;
}

std::vector<glm::vec2> line_points(glm::vec2 a, glm::vec2 b, int n) {
  std::vector<glm::vec2> pts;
  for (int i = 0; i < n; ++i) pts.push_back(a + (b - a) * (float(i) / float(std::max(1, n - 1))));
  return pts;
}

Delta apply_ok(Document& doc, const Operation& op, UserId user) {
  auto r = doc.apply(op, user);
  if (auto* e = std::get_if<OpError>(&r)) {
    ADD_FAILURE() << op_name(op) << " refused: " << e->code << ": " << e->reason;
    return {};
  }
  return std::get<Delta>(r);
}

int max_channel_diff(Rgba8 a, Rgba8 b) {
  return std::max({std::abs(a.r - b.r), std::abs(a.g - b.g), std::abs(a.b - b.b), std::abs(a.a - b.a)});
}

bool same_rgb(Rgba8 a, Rgba8 b, int tol) {
  return std::abs(a.r - b.r) <= tol && std::abs(a.g - b.g) <= tol && std::abs(a.b - b.b) <= tol;
}

double distance_to_polyline(glm::vec2 p, const std::vector<glm::vec2>& line) {
  double best = std::numeric_limits<double>::max();
  for (size_t i = 0; i + 1 < line.size() || i == 0; ++i) {
    const glm::vec2 a = line[i], b = line.size() > 1 ? line[i + 1] : line[i];
    const glm::vec2 ab = b - a;
    const float len2 = glm::dot(ab, ab);
    const float t = len2 > 0 ? std::clamp(glm::dot(p - a, ab) / len2, 0.0f, 1.0f) : 0.0f;
    best = std::min(best, double(glm::length(p - (a + ab * t))));
    if (line.size() == 1) break;
  }
  return best;
}

double psnr_covered(const Image& a, const Image& b) {
  double se = 0;
  size_t n = 0;
  for (size_t i = 0; i < a.pixels.size() && i < b.pixels.size(); ++i) {
    const Rgba8 p = a.pixels[i], q = b.pixels[i];
    if (p.a == 0 && q.a == 0) continue;
    se += double((p.r - q.r) * (p.r - q.r) + (p.g - q.g) * (p.g - q.g) + (p.b - q.b) * (p.b - q.b));
    n += 3;
  }
  if (n == 0 || se == 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(255.0 * 255.0 / (se / double(n)));
}

void save(const Image& img, const std::string& name) {
  const std::filesystem::path dir = std::filesystem::path(CHAMELEON_BINARY_DIR) / "test-output";
  std::filesystem::create_directories(dir);
  write_file((dir / name).string(), encode_png(img, 3));
}

namespace {
Rgba8 tile_texel(int x, int y) {
  return Rgba8{uint8_t(40 + 25 * x), uint8_t(230 - 20 * y), uint8_t((x + y) % 2 ? 210 : 30), 255};
}
}  // namespace

Mesh tiled_quad(Mesh::Wrap wrap, int subdivisions) {
  Mesh m;
  const int n = subdivisions;
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i) m.positions.push_back({-1.0f + 2.0f * float(i) / float(n), 1.0f - 2.0f * float(j) / float(n), 0.0f});
  auto uv_of = [&](int i, int j) { return glm::vec2(-1.0f + 3.0f * float(i) / float(n), -1.0f + 3.0f * float(j) / float(n)); };
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const uint32_t a = uint32_t(j * (n + 1) + i), b = a + 1, c = a + uint32_t(n + 1), d = c + 1;
      m.faces.push_back({a, c, b});
      m.faces.push_back({b, c, d});
      for (auto [ii, jj] : {std::pair{i, j}, {i, j + 1}, {i + 1, j}, {i + 1, j}, {i, j + 1}, {i + 1, j + 1}})
        m.corner_uvs.push_back(uv_of(ii, jj));
    }
  m.face_group.assign(m.faces.size(), 0);
  Image tex(6, 5);
  for (int y = 0; y < tex.height; ++y)
    for (int x = 0; x < tex.width; ++x) tex.at(x, y) = tile_texel(x, y);
  m.texture = tex;
  m.wrap_u = m.wrap_v = wrap;
  return m;
}

namespace {
int wrap_ref(int i, int n, Mesh::Wrap w) {
  if (w == Mesh::Wrap::clamp_to_edge) return std::clamp(i, 0, n - 1);
  const int m = ((i % (2 * n)) + 2 * n) % (2 * n);
  if (w == Mesh::Wrap::repeat) return m % n;
  return m < n ? m : 2 * n - 1 - m;
}
}  // namespace

Rgba8 sample_wrapped(const Image& t, glm::vec2 uv, Mesh::Wrap wrap_u, Mesh::Wrap wrap_v) {
  const float x = uv.x * float(t.width) - 0.5f, y = uv.y * float(t.height) - 0.5f;
  const int x0 = int(std::floor(x)), y0 = int(std::floor(y));
  const float fx = x - float(x0), fy = y - float(y0);
  glm::vec4 acc(0.0f);
  for (int j = 0; j < 2; ++j)
    for (int i = 0; i < 2; ++i) {
      const Rgba8 c = t.at(wrap_ref(x0 + i, t.width, wrap_u), wrap_ref(y0 + j, t.height, wrap_v));
      acc += glm::vec4(c.r, c.g, c.b, c.a) * ((i ? fx : 1 - fx) * (j ? fy : 1 - fy));
    }
  return Rgba8{uint8_t(acc.r + 0.5f), uint8_t(acc.g + 0.5f), uint8_t(acc.b + 0.5f), uint8_t(acc.a + 0.5f)};
}

Mesh cube_mesh() {
  Mesh m;
  for (int i = 0; i < 8; ++i) m.positions.push_back({i & 1 ? 1.f : -1.f, i & 2 ? 1.f : -1.f, i & 4 ? 1.f : -1.f});
  const uint32_t quads[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
  for (const auto& q : quads) {
    m.faces.push_back({q[0], q[1], q[2]});
    m.faces.push_back({q[0], q[2], q[3]});
  }
  m.face_group.assign(m.faces.size(), 0);
  return m;
}

TempDir::TempDir(const std::string& prefix) {
  static std::atomic<unsigned> counter{0};
  std::random_device rd;
  path = std::filesystem::temp_directory_path() /
         (prefix + std::to_string(::getpid()) + "-" + std::to_string(rd()) + "-" + std::to_string(counter++));
  std::filesystem::create_directories(path);
}

TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path, ec);
}

std::string TempDir::write(const std::string& name, std::string_view bytes) const {
  const std::string p = (path / name).string();
  std::ofstream(p, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size()));
  return p;
}

}  // namespace chameleon::test
