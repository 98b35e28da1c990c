// Operations a document applies, as plain C++ values (protocol/ turns JSON into these).
// Coordinates: screen points are CSS pixels, origin top-left, x right, y down; pixel (i, j) has
// its centre at (i + 0.5, j + 0.5); x_ndc = 2x/W - 1, y_ndc = 1 - 2y/H.
#pragma once
#include <cstdint>
#include <string>
#include <utility>
#include <variant>
#include <optional>
#include <string_view>
#include <vector>

#include <glm/glm.hpp>

#include "image.h"

namespace chameleon {

// Column-major OpenGL matrices (three.js camera.matrixWorldInverse / projectionMatrix) and the
// viewport in CSS pixels. The mesh's model matrix is the identity.
struct Camera {
  glm::mat4 view{1.0f};
  glm::mat4 proj{1.0f};
  int width = 0;
  int height = 0;
};

// What a painting operation puts into each of a material's channels (docs/painting.md
// "Material"): the colour (the operation's `color`) unless `color` is false, and roughness,
// metalness (0..1) and emission (an sRGB colour and a strength 0..kEmissionRange) where set.
// The eraser takes every channel back to the material's own.
constexpr float kEmissionRange = 8.0f;  // emission strengths 0..8 (KHR_materials_emissive_strength)
struct MaterialPaint {
  bool color = true;
  std::optional<float> roughness, metalness;
  std::optional<Rgba8> emission;
  float emission_strength = 1.0f;
  bool channels() const { return roughness || metalness || emission; }
  bool plain() const { return color && !channels(); }
  // Why the values cannot be painted (empty: they can).
  std::string problem() const {
    if ((roughness && !(*roughness >= 0.0f && *roughness <= 1.0f)) || (metalness && !(*metalness >= 0.0f && *metalness <= 1.0f)))
      return "roughness and metalness must be in 0..1";
    if (!(emission_strength >= 0.0f && emission_strength <= kEmissionRange)) return "emission_strength must be in 0..8";
    return {};
  }
  friend bool operator==(const MaterialPaint&, const MaterialPaint&) = default;
};

struct StrokeOp {
  Camera camera;
  std::vector<glm::vec2> points;  // one polyline
  float radius = 10.0f;           // screen pixels, 0 < r <= 4096
  Rgba8 color{0, 0, 0, 255};
  float opacity = 1.0f;           // 0..1, composited once per stroke (once per gesture)
  float hardness = 1.0f;          // 0..1: where the falloff starts, a fraction of the radius (1: hard)
  bool laser = false;             // paint through the model (both sides, every layer)
  // "Paint everything under the brush" (PROTOCOL.md §4.1): every surface the stroke's centre line
  // passes over seeds the walk (not only the one under its first point); the walk still never
  // crosses a boundary edge. Off: the smart brush, paint stays on the surface it started on.
  bool under = false;
  // Symmetry (PROTOCOL.md §4.1): 0 none, else 'x', 'y' or 'z': the stroke is also painted mirrored
  // across that axis's plane through the centre of the model's bounding box, in the same delta
  // (one undo step).
  char mirror = 0;
  // Eraser (PROTOCOL.md §4.1): under the brush the document's base comes back instead of a
  // colour: the imported texture where no dunk has replaced it, else the latest dunk's colour.
  bool erase = false;
  // Pen pressure (PROTOCOL.md §4.1): empty, or one value in 0..1 per point. It scales the radius
  // at each point (kPressureSize), the opacity (kPressureOpacity) or both, linearly along each
  // segment; `radius` and `opacity` are then the values at pressure 1.
  std::vector<float> pressure;
  uint8_t pressure_drives = 1;  // bits: kPressureSize, kPressureOpacity
  static constexpr uint8_t kPressureSize = 1, kPressureOpacity = 2;
  // A gesture: the pieces of one drag, sent as they are drawn, are one stroke (PROTOCOL.md §4.1):
  // a later piece's walk continues the surface the gesture is on, its opacity composites once
  // over the whole gesture, and undo / redo take the whole gesture. 0: a stroke of its own. The
  // wire's id is the sender's; the service makes it a key unique in the document.
  uint64_t gesture = 0;
  bool gesture_end = false;       // the drag's last piece
  // Screen tools (PROTOCOL.md §4.1): instead of `color`, the brush blends towards what the view
  // shows there, transformed: blurred (Gaussian of `blur` px), smudged (pulled along the stroke,
  // `opacity` the share of colour it carries on), or cloned (what the view shows at the brush
  // point + `offset`). Re-projected like any stroke; opacity, hardness, pressure and symmetry
  // act as they do for colour.
  enum class Tool : uint8_t { paint, blur, smudge, clone };
  Tool tool = Tool::paint;
  float blur = 3.0f;        // blur: the Gaussian's sigma, px (0.5..64)
  glm::vec2 offset{0.0f};   // clone: the source, relative to the brush, px
  MaterialPaint material;   // the channels painted (the screen tools: colour only)
};

struct FillOp {
  Camera camera;
  glm::vec2 point{0.0f};
  Rgba8 color{0, 0, 0, 255};
  bool erase = false;  // the region gets the document's base back (StrokeOp::erase), not a colour
  char mirror = 0;     // also fills at the mirror image of the point (StrokeOp::mirror)
  int tolerance = -1;  // 0..255 per channel from the clicked colour; -1: the document's (8)
  MaterialPaint material;  // the channels filled
};

struct DunkOp {
  DunkOp() = default;
  explicit DunkOp(Rgba8 c, MaterialPaint m = {}) : color(c), material(m) {}
  Rgba8 color{255, 255, 255, 255};
  // Roughness, metalness and emission for the whole model too (the colour is always painted).
  // The eraser afterwards brings back the dunk's colour and the material's own channels.
  MaterialPaint material;
};

struct UndoOp {};
struct RedoOp {};

struct BoundaryOp {
  std::vector<std::pair<uint32_t, uint32_t>> edges;  // file vertex indices (0-based)
  bool on = true;
};

using Operation = std::variant<StrokeOp, FillOp, DunkOp, UndoOp, RedoOp, BoundaryOp>;

// The kind of an operation, as history and the store keep it ("op" of a delta on the wire).
enum class OpKind : uint8_t { stroke, fill, dunk, undo, redo, boundary };
inline OpKind op_kind(const Operation& op) { return OpKind(op.index()); }  // Operation's order
const char* op_name(OpKind kind);
inline const char* op_name(const Operation& op) { return op_name(op_kind(op)); }
// The kind a name stands for; nullopt for a name that is none.
std::optional<OpKind> op_kind_named(std::string_view name);

// Limits shared by the protocol decoder and the engine.
constexpr float kMaxRadius = 4096.0f;
constexpr size_t kMaxStrokePoints = 100'000;
constexpr int kMaxViewport = 16384;

}  // namespace chameleon
