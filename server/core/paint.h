// Screen-space building blocks of a stroke (paper 4.1, DESIGN.md "Notes for the implementer"):
// projecting faces, triangle-to-polyline distance, the anti-aliased capsule brush, patch gutters.
#pragma once
#include <span>
#include <vector>

#include <glm/glm.hpp>

#include "image.h"
#include "mesh.h"
#include "ops.h"
#include "render_api.h"

namespace chameleon {

// A face projected to the screen: corners in pixels (y down) and clip w (view depth).
struct ScreenTri {
  glm::vec2 s[3];
  float w[3];
  // Twice the signed area in screen pixels; negative for faces that are front-facing in GL's
  // convention (counter-clockwise in NDC, which is clockwise once y points down).
  float area2 = 0;
  bool front() const { return area2 < 0; }
};

// False when the face cannot be projected: a corner is behind the near plane or past the far one.
bool project_face(const Mesh& mesh, uint32_t face, const glm::mat4& view_proj, int width, int height,
                  ScreenTri& out);

// Distance in the plane between a triangle and a segment (0 if they meet).
float triangle_segment_distance(const glm::vec2 t[3], glm::vec2 a, glm::vec2 b);
// Whether the triangle comes within `reach` of the polyline; stops at the first segment that
// does and skips segments whose boxes are farther than reach (the face walk's hot test).
bool triangle_within(const glm::vec2 t[3], std::span<const glm::vec2> line, float reach);

// Where "paint everything under the brush" looks for surfaces (PROTOCOL.md §4.1): every point of
// the polyline, and along each segment every `step` px from its start (its end excluded), with
// step = max(1, radius / 2, total length / 4096). Clients run the same sampling for feedback.
std::vector<glm::vec2> centre_samples(std::span<const glm::vec2> line, float radius);

// Where a patch lies on the screen: box [x0, x1] x [y0, y1] in pixels covered by image.width x
// image.height texels (so sx = width / (x1 - x0) texels per pixel).
// A patch's frame on the screen: axes ax and ay = ax rotated a quarter turn (screen y points
// down, so ax = (1, 0) gives the screen's own axes), the box [x0, x1] x [y0, y1] in those frame
// coordinates (pixels), sampled by width x height texels. Texel (i, j) has its centre at frame
// point (x0 + (i + 0.5) / sx, y0 + (j + 0.5) / sy).
struct PatchFrame {
  float x0 = 0, y0 = 0, x1 = 1, y1 = 1;
  int width = 1, height = 1;
  glm::vec2 ax{1.0f, 0.0f};
  glm::vec2 ay() const { return {-ax.y, ax.x}; }
  float sx() const { return float(width) / (x1 - x0); }
  float sy() const { return float(height) / (y1 - y0); }
  glm::vec2 to_frame(glm::vec2 screen) const { return {glm::dot(screen, ax), glm::dot(screen, ay())}; }
  // Patch UV of a screen point (v = 0 at the top row).
  glm::vec2 uv(glm::vec2 screen) const {
    const glm::vec2 f = to_frame(screen);
    return {(f.x - x0) / (x1 - x0), (f.y - y0) / (y1 - y0)};
  }
};

// Maps a camera's clip space to the patch's: applied after the camera's projection, it renders
// exactly the frame's box into a width x height target (row 0 at the box's y0 side).
glm::mat4 frame_projection(const PatchFrame& frame, int view_width, int view_height);

// One polyline of the brush in a camera's screen space: the stroke being painted, or a piece of
// the same gesture painted before (same camera).
struct BrushPiece {
  std::vector<glm::vec2> points;
  float radius = 0;
  float hardness = 1.0f;
  // Pen pressure (StrokeOp::pressure), per point: the radius and the opacity there are radius x
  // rscale[i] and opacity x oscale[i], linear along each segment. Empty: 1 everywhere.
  std::vector<float> rscale, oscale;
};
using PriorPiece = BrushPiece;

// The brush's coverage at distance d px from the polyline: the anti-aliased edge
// clamp((r - d) / ramp + 0.5, 0, 1), and for hardness h < 1 a falloff that starts at h r and
// reaches 0 at r, 1 - smoothstep(h r, r, d) (PROTOCOL.md §4.1). Hardness 1 is the hard brush.
inline float brush_coverage(float d, float radius, float ramp, float hardness) {
  float c = (radius - d) / ramp + 0.5f;
  c = c < 0.0f ? 0.0f : (c > 1.0f ? 1.0f : c);
  if (hardness < 1.0f) {
    const float inner = hardness * radius;
    if (d > inner) {
      float t = (d - inner) / (radius - inner);
      t = t < 0.0f ? 0.0f : (t > 1.0f ? 1.0f : t);
      const float f = 1.0f - t * t * (3.0f - 2.0f * t);
      c = c < f ? c : f;
    }
  }
  return c;
}

// Composites the brush piece over the image with the given colour and opacity, once: coverage
// is brush_coverage() (one texel ramp, the piece's hardness; with pressure, the radius and
// opacity at the nearest point of the segment), the maximum over segments, not accumulated dab
// by dab.
// With `prior` (the earlier pieces of one gesture, in this colour and opacity), the gesture
// composites once as a whole: where they covered a texel by c0 and this piece covers it by c1,
// the texel (which holds their result) ends as if painted once with coverage max(c0, c1):
// blended by (a max(c0, c1) - a c0) / (1 - a c0) for opacity a. No beads where pieces meet.
// With `source` (an image of the same size: the eraser's base), each texel blends towards the
// source's texel there instead of towards `colour`.
// More images painted in the same call with the same coverage (a stroke's material channels,
// each the main image's size): each blends its lanes towards its value.
struct LaneTarget {
  Image* image = nullptr;
  Rgba8 value{};
  uint8_t lanes = 0;
  // A screen tool's source for this channel (ScreenSource::sample_lanes): the value there
  // instead of `value`; where it has none the texel is left alone.
  const struct ScreenSource* screen = nullptr;
};
void paint_capsule(Image& image, const PatchFrame& frame, const BrushPiece& piece, Rgba8 colour, float opacity,
                   std::span<const PriorPiece> prior = {}, const Image* source = nullptr,
                   const struct ScreenSource* screen = nullptr, uint8_t lanes = 0, std::span<const LaneTarget> also = {});
// `lanes` (bit 0 r ... bit 3 a), when not 0: only those lanes blend, alpha as one of them (a
// material channel, render_api.h MaterialChannel); 0: colour, r g b blend and alpha becomes opaque.

// A screen-space source (a stroke's screen tools, StrokeOp::Tool): each texel blends towards the
// source's colour at the texel's point on the screen + `shift` (bilinear over pixel centres)
// instead of towards a colour; where the source has alpha 0 (off the model) it is left alone.
// `weighted`: the source carries the brush's falloff itself (a smudge): texels the brush reaches
// take it whole.
struct ScreenSource {
  const Image* image = nullptr;
  glm::vec2 origin{0.0f};  // the screen point of the image's top-left corner (px)
  glm::vec2 shift{0.0f};
  bool weighted = false;
  // The colour at screen point p (px); false off the model.
  bool sample(glm::vec2 p, Rgba8& out) const;
  // A material channel's source (all four lanes are values): `mask` (an image of the same box,
  // the colour's render) says where the model is, and weights the bilinear taps.
  const Image* mask = nullptr;
  bool sample_lanes(glm::vec2 p, Rgba8& out) const;
};

// A face as it lies in a patch image, for painting it where it is (Document's in-place path):
// its corners in texel units (texel (i, j) has its centre at (i + 0.5, j + 0.5)) and the
// projective map from texel coordinates to the stroke's screen, homogeneous: screen =
// (H t).xy / (H t).z for t = (x, y, 1). Both are exact for a planar face seen by two cameras.
struct MappedFace {
  glm::vec2 corner[3];
  glm::dmat3 to_screen{1.0};
  float ramp = 1.0f;  // the brush's anti-aliased edge, px: one texel here
};

// The faces of one box of texels [x0, x1) x [y0, y1) of an image (box = (x0, y0, x1, y1)):
// faces of different boxes share no texels.
struct MappedBox {
  glm::ivec4 box{0};
  std::vector<MappedFace> faces;
};

// paint_capsule for faces that keep their own texels: every texel inside a face, or within
// `margin` texels of one (the gutter its filtering reads), takes the brush as seen at its own
// point on the screen (the nearest face's mapping for gutter texels), box by box; only texels
// the stroke's reach can touch are visited. Coverage, gesture compositing (`prior`) and
// blending are paint_capsule's.
void paint_mapped(Image& image, std::span<const MappedBox> boxes, int margin, const BrushPiece& piece, Rgba8 colour,
                  float opacity, std::span<const PriorPiece> prior = {}, const ScreenSource* screen = nullptr,
                  uint8_t lanes = 0, std::span<const LaneTarget> also = {});

// Fills texels with alpha 0 from their covered neighbours, ring by ring (up to `rings`), then
// any still empty with the mean covered colour; leaves every texel opaque. Keeps bilinear
// filtering at a patch's edge from reading undefined colour.
void dilate_uncovered(Image& image, int rings);

// Blends the lanes `lanes` (bit 0 r ... bit 3 a) of p towards c by a: a material channel's
// premultiplied pairs (render_api.h MaterialChannel), alpha included.
inline void mix_lanes(Rgba8& p, Rgba8 c, float a, uint8_t lanes) {
  auto mix = [a](uint8_t& d, uint8_t v) { d = uint8_t(float(d) + (float(v) - float(d)) * a + 0.5f); };
  if (lanes & 1) mix(p.r, c.r);
  if (lanes & 2) mix(p.g, c.g);
  if (lanes & 4) mix(p.b, c.b);
  if (lanes & 8) mix(p.a, c.a);
}

// What an operation paints into the material channels (render_api.h MaterialChannel): per channel, the
// lanes it blends (0: the channel is left as it is) and the premultiplied pair it blends them
// towards; `colour`: whether the colour is painted. The eraser: every lane towards 0 (the
// material's own again) and the colour.
void set_channels(const MaterialPaint& m, bool erase, bool& colour, std::array<uint8_t, kChannels>& lanes,
                  std::array<Rgba8, kChannels>& value);
// The emission channel's texel for an sRGB colour at a strength (0..kEmissionRange), fully
// covered, and back (the sRGB colour x strength / kEmissionRange as the texel holds it).
Rgba8 emission_texel(Rgba8 srgb, float strength);
// The same for a material channel rendered beside `colour` (its render before dilation): the
// texels no face drew (alpha 0 in `colour`) take the mean of their known 8-neighbours, every
// lane (cover included), ring by ring; what no ring reaches stays 0 (nothing painted).
void dilate_channel(Image& image, const Image& colour, int rings);

}  // namespace chameleon
