// Shared helpers for engine tests: one EGL renderer per test process, real meshes, cameras.
#pragma once
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "camera.h"
#include "document.h"
#include "egl_renderer.h"
#include "mesh_io.h"

namespace chameleon::test {

// A fresh folder under the system's temporary directory, removed with all it holds at scope exit.
struct TempDir {
  explicit TempDir(const std::string& prefix = "chameleon-test-");
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string str() const { return path.string(); }
  // Writes `bytes` to path / name; returns that path.
  std::string write(const std::string& name, std::string_view bytes) const;
  std::filesystem::path path;
};

// The process's renderer (EGL on llvmpipe here); created on first use, on the calling thread.
EglRenderer& renderer();

std::string mesh_path(const std::string& name);  // CHAMELEON_MESH_DIR + "/" + name
Mesh load(const std::string& name, const LoadOptions& options = {});
std::unique_ptr<Document> open_document(const std::string& name, DocumentOptions options = {});
std::unique_ptr<Document> open_document(Mesh mesh, DocumentOptions options = {});

Camera view(const Document& doc, const char* name, int w = 640, int h = 480, float zoom = 1.0f);
// A real zoom into the surface point under the centre of `far`: the eye moved to 1/factor of its
// distance from that point (perspective changes; pixel grids do not line up). False if the
// centre misses the model.
bool zoomed_in(const Document& doc, const Camera& far, float factor, Camera& close);

StrokeOp stroke(const Camera& cam, std::vector<glm::vec2> points, float radius, Rgba8 colour,
                bool laser = false, float opacity = 1.0f);
std::vector<glm::vec2> line_points(glm::vec2 a, glm::vec2 b, int n);

// Applies an operation and fails the test (returning an empty delta) if the document refused it.
Delta apply_ok(Document& doc, const Operation& op, UserId user = 0);

int max_channel_diff(Rgba8 a, Rgba8 b);  // over r, g, b, a
bool same_rgb(Rgba8 a, Rgba8 b, int tol);
double distance_to_polyline(glm::vec2 p, const std::vector<glm::vec2>& line);
// PSNR (dB) over pixels covered (alpha > 0) in either image, RGB; +inf when identical.
double psnr_covered(const Image& a, const Image& b);
// Writes a PNG next to the test binary (build/test-output/NAME) for looking at by hand.
void save(const Image& img, const std::string& name);

// A square of side 2 in the z = 0 plane, facing +z, made of sub x sub quads, whose UVs run over
// [-1, 2] (a small 6x5 texture tiled 3x3) under the given sampler wrap.
Mesh tiled_quad(Mesh::Wrap wrap, int subdivisions);
// What a viewer shows of texture t at uv: bilinear, addressed as a sampler with these wraps does
// (the reference imported textures are checked against).
Rgba8 sample_wrapped(const Image& t, glm::vec2 uv, Mesh::Wrap wrap_u, Mesh::Wrap wrap_v);
// A 2 x 2 x 2 cube centred on the origin, 12 faces: big faces (refinement, oblique exports).
Mesh cube_mesh();

constexpr Rgba8 kRed{255, 0, 0, 255};
constexpr Rgba8 kBlue{0, 0, 255, 255};
constexpr Rgba8 kGreen{0, 200, 0, 255};
constexpr Rgba8 kWhite{255, 255, 255, 255};

}  // namespace chameleon::test
