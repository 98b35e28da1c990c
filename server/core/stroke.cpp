// The stroke (the paper's section 4.1; DESIGN.md steps 1-4): the pipeline of stroke/steps.h run in
// order, its result applied to the document (new patches, face entries), and the gesture the
// stroke is a piece of brought up to date.
#include <algorithm>
#include <cmath>
#include <map>

#include "document.h"
#include "face_geometry.h"
#include "stroke/steps.h"

namespace chameleon {

std::optional<OpError> Document::apply_stroke(const StrokeOp& op, Delta& d) {
  if (std::optional<OpError> bad = stroke_steps::check(op)) return bad;
  stroke_steps::Setup s = stroke_steps::make_setup(op, *this);
  Gesture* gesture = gesture_of(op, d.user);
  const bool same_view = gesture && gesture->laser == op.laser && gesture->camera.view == s.cam.view &&
                         gesture->camera.proj == s.cam.proj && gesture->camera.width == s.cam.width &&
                         gesture->camera.height == s.cam.height;
  if (op.tool != StrokeOp::Tool::paint) {  // the look before anything changes
    if (same_view && gesture->tool == op.tool) s.smudge = gesture->smudge;
    stroke_steps::screen_source(*this, s);
  }
  // A later piece of a gesture from the same view continues the surface the gesture is on: its
  // walk starts from what the last piece painted (the faces under the point where that piece
  // ended and this one begins), not from whatever its own first point hits.
  stroke_steps::Continuation cont;
  if (same_view && !gesture->faces.empty() && !op.laser && !op.under)
    cont = {true, &gesture->faces, gesture->seed_front};
  auto t = Clock::now();

  // 1. Which faces; 1b. refinement of those much bigger than the stroke needs.
  stroke_steps::Found found = stroke_steps::find_faces(*this, marks_, s, cont, d.refinements);
  if (found.seeds.empty()) return OpError{"off_model", "the stroke's centre line does not pass over the model"};
  if (options_.refine) refine_for_stroke(s, cont, found, d);
  if (found.painted.empty()) return OpError{"off_model", "the stroke does not touch any paintable face"};
  d.times.face_search = ms_since(t);
  t = Clock::now();

  // 2a. Layers, 2b. detail, 2b'. faces painted in place, 2b. the new patches.
  std::vector<stroke_steps::PaintedFace>& painted = found.painted;
  stroke_steps::assign_layers(painted, s.cam, layer_owner_, layer_depth_);
  stroke_steps::set_detail(*this, s, painted);
  const std::vector<stroke_steps::PaintedFace> in_place = stroke_steps::take_in_place(*this, s, painted);
  const std::vector<stroke_steps::PatchPlan> plans =
      stroke_steps::plan_patches(painted, options_.max_patch_size, float(options_.gutter));
  d.times.patch_allocation = ms_since(t);
  t = Clock::now();

  // 2c. Re-projection.
  stroke_steps::Reprojected images = stroke_steps::reproject(*this, marks_, *renderer_, s, painted, plans);
  d.times.reprojection = ms_since(t);
  t = Clock::now();

  // 3. The brush, into the re-projected patches and into copies of the in-place faces' texels.
  std::vector<PriorPiece> prior;
  if (same_view && gesture->color == op.color && gesture->opacity == op.opacity && gesture->erase == op.erase &&
      op.tool == StrokeOp::Tool::paint && gesture->tool == op.tool && gesture->material == op.material)
    prior = stroke_steps::nearby_pieces(gesture->pieces, s);
  stroke_steps::paint_brush(images, plans, s, prior);
  std::vector<stroke_steps::KeptBox> kept = stroke_steps::paint_in_place(*this, s, in_place, prior);
  for (stroke_steps::KeptBox& box : kept) {
    PatchPtr patch = add_patch(std::move(box.image), std::move(box.channels));
    d.new_patches.push_back(patch);
    for (auto& [f, e] : box.entries) e.patch = patch->id;
  }
  d.times.brush = ms_since(t);

  // 4. New entries.
  t = Clock::now();
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    PatchPtr patch = add_patch(std::move(images.images[pi]), std::move(images.channels[pi]));
    d.new_patches.push_back(patch);
    for (uint32_t i : plans[pi].members)
      set_entry(d, painted[i].face, stroke_steps::projected_entry(patch->id, plans[pi].frame, painted[i]));
  }
  for (const stroke_steps::KeptBox& box : kept)
    for (const auto& [f, e] : box.entries) set_entry(d, f, e);
  set_solid_entries(d, s, painted);
  echo_twins(d);  // before the repack, which would otherwise move a twin's old entry first
  repack_sources(d);
  if (op.gesture) record_gesture_piece(op, gesture, same_view, s, found.walk_front, painted, in_place, d);
  d.times.uv_update = ms_since(t);
  return std::nullopt;
}

Document::Gesture* Document::gesture_of(const StrokeOp& op, UserId user) {
  if (!op.gesture) return nullptr;
  auto it = gestures_.find(op.gesture);
  return it != gestures_.end() && it->second.user == user ? &it->second : nullptr;
}

// 1b. Refinement (stroke/refine.cpp): the faces to halve, halved, and the search run again on the
// halves, until every face painted is about the stroke's size or the budget is spent. The new
// patch then covers what the stroke paints, not the whole face.
void Document::refine_for_stroke(const stroke_steps::Setup& s, const stroke_steps::Continuation& cont,
                                 stroke_steps::Found& found, Delta& d) {
  size_t budget = options_.refine_budget;
  const double footprint = stroke_steps::brush_footprint(s);
  for (int round = 0; round < 40; ++round) {
    const std::vector<uint32_t> big = stroke_steps::faces_to_refine(*this, s, found, footprint);
    if (big.empty()) break;
    const size_t before = d.refinements.size();
    for (uint32_t f : big)
      if (!retired(f) && !bisect_lepp(f, d, budget, 0)) break;
    if (d.refinements.size() == before) break;
    found = stroke_steps::find_faces(*this, marks_, s, cont, d.refinements);
  }
}

// Faces wholly under the opaque core are the brush colour everywhere: they share one 1x1 patch, as
// a fill's faces do, and hold no texels of the stroke's boxes. The eraser of an imported texture
// gives them exactly what they showed when imported.
void Document::set_solid_entries(Delta& d, const stroke_steps::Setup& s,
                                 const std::vector<stroke_steps::PaintedFace>& painted) {
  // One 1x1 patch per look: the brush's colour (or a one-texel face's own, when the stroke
  // paints no colour), and each channel's lanes painted over what the face had (0, or its
  // one texel's).
  std::map<LookKey, PatchPtr> solids;
  for (const stroke_steps::PaintedFace& p : painted) {
    if (!p.solid) continue;
    if (s.erase_imported) {
      set_entry(d, p.face, import_entries_[p.face]);
      continue;
    }
    const Rgba8 colour{s.paint_colour.r, s.paint_colour.g, s.paint_colour.b, 255};
    const PatchPtr solid = one_texel_patch(d, solids, *patches_.at(entries_[p.face].patch), s.colour, colour, s.lanes, s.channel_value);
    set_entry(d, p.face, flat_entry(solid->id));
  }
}

// What the next piece of this gesture continues from.
void Document::record_gesture_piece(const StrokeOp& op, Gesture* gesture, bool same_view, stroke_steps::Setup& s,
                                    bool walk_front, const std::vector<stroke_steps::PaintedFace>& painted,
                                    const std::vector<stroke_steps::PaintedFace>& in_place, Delta& d) {
  Gesture& g = gesture ? *gesture : gestures_[op.gesture];
  if (!gesture) g.user = d.user, g.first_seq = seq_ + 1;  // this operation's seq (commit follows)
  if (!same_view || g.color != op.color || g.opacity != op.opacity || g.erase != op.erase || g.tool != op.tool ||
      g.material != op.material)
    g.pieces.clear();
  g.material = op.material;
  g.erase = op.erase;
  g.tool = op.tool;
  g.smudge = op.tool == StrokeOp::Tool::smudge ? s.smudge : nullptr;
  g.camera = s.cam;
  g.laser = op.laser;
  g.color = op.color;
  g.opacity = op.opacity;
  g.seed_front = walk_front;
  g.faces.clear();
  for (const stroke_steps::PaintedFace& p : painted) g.faces.push_back(p.face);
  for (const stroke_steps::PaintedFace& p : in_place) g.faces.push_back(p.face);
  g.pieces.push_back(std::move(s.brush));
  // A very long drag keeps its last few thousand points for compositing (a drag that crosses
  // itself further back than that composites twice there).
  size_t points = 0;
  for (const PriorPiece& pp : g.pieces) points += pp.points.size();
  while (g.pieces.size() > 1 && points > 8192)
    points -= g.pieces.front().points.size(), g.pieces.erase(g.pieces.begin());
  d.gesture = g.first_seq;
  if (op.gesture_end) gestures_.erase(op.gesture);
}

void Document::end_gestures_of(UserId user) {
  for (auto it = gestures_.begin(); it != gestures_.end();)
    it = it->second.user == user ? gestures_.erase(it) : std::next(it);
}

}  // namespace chameleon
