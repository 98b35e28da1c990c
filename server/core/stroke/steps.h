// The stroke as a pipeline of steps (the paper's section 4.1; DESIGN.md steps 1-4). Each step is
// a free function in a file of its own here; it reads the document's state through `const
// Document&`, takes what earlier steps made as explicit structs and returns what it makes.
// Document::apply_stroke (stroke.cpp) calls them in this order and applies the result:
//   check, make_setup        what the stroke asks, checked (setup.cpp)
//   find_faces               1.  which faces the brush reaches (search.cpp)
//   faces_to_refine          1b. which of them refinement halves first (refine.cpp)
//   assign_layers            2a. faces that overlap on screen never share texels (layers.cpp)
//   set_detail               2b. what detail each face must keep (density.cpp)
//   take_in_place            2b'. faces whose own texels are painted in place (in_place.cpp)
//   plan_patches             2b. the new patches: members, frame, size (plan.cpp)
//   reproject                2c. the faces rendered into the new patches (reproject.cpp; the
//                            only step that touches the Renderer)
//   paint_brush, paint_in_place  3. the brush drawn into them (brush.cpp, in_place.cpp)
//   new_entries              4. each face's entry on its new patch (entries.cpp)
#pragma once
#include <cstdint>
#include <glm/glm.hpp>
#include <memory>
#include <optional>
#include <span>
#include <utility>
#include <vector>

#include "camera.h"
#include "detail.h"
#include "document.h"
#include "paint.h"
#include "render_api.h"

namespace chameleon::stroke_steps {

// What the stroke asks, checked, and what every step derives from it.
struct Setup {
  const StrokeOp* op = nullptr;
  Camera cam;
  glm::mat4 vp{1.0f};                      // cam.proj * cam.view
  std::span<const glm::vec2> line;         // the centre line (op->points)
  float reach = 0;                         // the brush's anti-aliased rim reaches one pixel out
  glm::vec2 line_lo{0.0f}, line_hi{0.0f};  // the line's box, grown by reach
  // The eraser's base (StrokeOp::erase): one colour after a dunk, else the imported look face
  // by face.
  bool erase_flat = false, erase_imported = false;
  BrushPiece brush;      // as painted (pen pressure scales radius and / or opacity per point)
  Rgba8 paint_colour{};  // op->color, or the eraser's one colour
  // Material channels (render_api.h MaterialChannel): the lanes the stroke paints in each (0: none) and
  // the premultiplied pair it paints there; the eraser takes every lane towards 0. `colour`:
  // whether it paints the colour at all.
  bool colour = true;
  std::array<uint8_t, kChannels> lanes{};
  std::array<Rgba8, kChannels> channel_value{};
  // The opaque core: full coverage, inside the hardness falloff and the anti-aliased edge (0
  // with pen pressure: then the radius and opacity vary and no face is taken as solid; 0 for
  // the screen tools, whose result is not one colour).
  float core = 0;
  // The screen tools (StrokeOp::Tool): what the brush blends towards (screen_source()).
  std::shared_ptr<const Image> screen_image;
  ScreenSource screen;
  // The same for each material channel the box's faces hold (blur and clone; the smudge
  // carries channels as they are): its render transformed alike, masked by the colour's render.
  std::shared_ptr<const Image> screen_mask;
  std::array<std::shared_ptr<const Image>, kChannels> screen_channel_images;
  std::array<ScreenSource, kChannels> screen_channels;
  // A smudge: the brush as the gesture's last piece from this view left it (null: a new one),
  // then as this piece leaves it.
  std::shared_ptr<struct SmudgeState> smudge;
};

// A smudge's brush between the pieces of a gesture: what it carries (premultiplied, its
// footprint around the dab) and how far the stroke has gone past its last dab.
struct SmudgeState {
  float radius = 0.0f;
  std::vector<glm::vec4> carried;
  float carry = 0.0f;
};

// The screen tools' source: the view as it shows the document now (an unlit render of the
// camera), blurred, smudged along the stroke, or as it is for a clone (shifted by the offset),
// over the part of the screen the stroke can reach. Sets s.screen_image and s.screen.
void screen_source(const Document& doc, Setup& s);

// The stroke's values in range (bad_camera, bad_value otherwise).
std::optional<OpError> check(const StrokeOp& op);
Setup make_setup(const StrokeOp& op, const Document& doc);

// A later piece of a gesture (StrokeOp::gesture) from the same view continues the surface the
// gesture is on: its walk starts from what the last piece painted.
struct Continuation {
  bool continues = false;
  const std::vector<uint32_t>* faces = nullptr;  // what the last piece painted
  bool seed_front = true;                        // the side its walk kept
};

// A face the stroke paints.
struct PaintedFace {
  uint32_t face = 0;
  ScreenTri st;
  Detail detail{};
  bool grazing = false;
  bool solid = false;  // wholly under the opaque core: one colour, a 1x1 patch
  int layer = 0;
};

// 1. Which faces: a walk over the adjacency from the seed face(s), keeping faces whose projection
//    comes within the brush's reach of the centre line, never crossing a boundary edge.
struct Found {
  std::vector<PaintedFace> painted;
  std::vector<uint32_t> seeds;
  std::vector<uint32_t> clipped;  // faces near the stroke crossing the near or far plane
  bool walk_front = true;         // which side the walk kept (a gesture's later pieces keep it)
};
// `refinements`: this stroke's so far (a continued gesture's faces may have halves now).
Found find_faces(const Document& doc, FaceMarks& marks, const Setup& s, const Continuation& c,
                 const std::vector<Refinement>& refinements);

// 1b. Which faces refinement halves before the search runs again: faces much larger on the
//     screen than what the stroke can paint of them, and faces crossing the near or far plane.
double brush_footprint(const Setup& s);  // px², the capsule swept along the line
std::vector<uint32_t> faces_to_refine(const Document& doc, const Setup& s, const Found& found, double footprint);

// 2a. Layers (DESIGN.md "Overlap"): faces peeled by depth at pixel centres; `owner` and `depth`
//     are scratch kept across strokes.
void assign_layers(std::vector<PaintedFace>& painted, const Camera& cam, std::vector<int32_t>& owner,
                   std::vector<float>& depth);

// 2b. Density (detail.h): each face's detail requirement raised by what this stroke paints.
void set_detail(const Document& doc, const Setup& s, std::vector<PaintedFace>& painted);
// The density (texels per pixel along the rows of R) a patch must give a member.
glm::vec2 member_density(const PaintedFace& p, const glm::mat2& R);

// 2b'. Painting in place (DocumentOptions::paint_in_place): moves the faces that keep their own
//      texels out of `painted` and returns them.
std::vector<PaintedFace> take_in_place(const Document& doc, const Setup& s, std::vector<PaintedFace>& painted);

// 2b. The new patches: which faces share one, in which frame, at what size.
struct PatchPlan {
  std::vector<uint32_t> members;  // indices into painted
  PatchFrame frame;
};
std::vector<PatchPlan> plan_patches(const std::vector<PaintedFace>& painted, int max_size, float gutter);

// 2c. Re-projection: each plan's faces rendered as they look now; for the eraser of an imported
//     texture, also as they were imported.
struct Reprojected {
  std::vector<Image> images, base_images;
  // Per plan, each material channel rendered the same way (empty: the patch has none: neither
  // its faces had it nor does the stroke paint it).
  std::vector<std::array<Image, kChannels>> channels;
};
Reprojected reproject(const Document& doc, FaceMarks& marks, Renderer& renderer, const Setup& s,
                      const std::vector<PaintedFace>& painted, const std::vector<PatchPlan>& plans);
// What a patch without a material channel draws in that channel's render: 0 (nothing painted).
PatchPtr no_channel();
// Whether face f's edge k to neighbour n is a seam of one texture (same patch, other UVs).
bool uv_seam(const Document& doc, uint32_t f, int k, uint32_t n);

// 3. The brush. A gesture composites once: `prior` holds its earlier pieces near this one.
std::vector<PriorPiece> nearby_pieces(const std::vector<PriorPiece>& pieces, const Setup& s);
// The channel images a stroke paints (those whose lanes it names), as paint_capsule's `also`.
std::vector<LaneTarget> channel_targets(const Setup& s, std::array<Image, kChannels>& channels);
void paint_brush(Reprojected& r, const std::vector<PatchPlan>& plans, const Setup& s,
                 const std::vector<PriorPiece>& prior);
// The faces painted in place: a new patch per box of their own texels, the brush drawn on it;
// each entry's patch is set once the image is a patch.
struct KeptBox {
  Image image;
  std::array<Image, kChannels> channels;  // its material channels (empty: none)
  std::vector<std::pair<uint32_t, FaceEntry>> entries;
};
std::vector<KeptBox> paint_in_place(const Document& doc, const Setup& s, const std::vector<PaintedFace>& in_place,
                                    const std::vector<PriorPiece>& prior);

// 4. A face's entry on the re-projected patch `patch` of frame `fr`: its projected corners
//    (v from the top row), q from the corners' w.
FaceEntry projected_entry(PatchId patch, const PatchFrame& fr, const PaintedFace& p);

}  // namespace chameleon::stroke_steps
