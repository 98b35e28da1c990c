// One paintable document: mesh, patches, face entries and history (the paper's section 4.1 and
// DESIGN.md). apply() runs one operation and returns its delta; operations run one at a time
// (the caller serialises them, and calls apply() on the thread that owns the Renderer).
#pragma once
#include <algorithm>
#include <array>
#include <functional>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <unordered_map>
#include <variant>
#include <vector>

#include <glm/glm.hpp>

#include "detail.h"
#include "error.h"
#include "mesh.h"
#include "ops.h"
#include "paint.h"
#include "render_api.h"
#include "texel_box.h"
#include "raycast.h"

namespace chameleon {

namespace stroke_steps {
struct Setup;
struct Continuation;
struct Found;
struct PaintedFace;
struct SmudgeState;
}  // namespace stroke_steps



// (patch, three UVs) of one face. UVs are in [0,1] of the patch, v = 0 at its top row.
//
// q makes the mapping exact under any camera: a stroke's patch is painted in the screen space of
// its camera, so UVs are affine on *that* screen, not on the surface. With q_k = the patch
// camera's clip w at corner k (normalised), interpolating (u q, v q, q) perspective-correctly
// and dividing reproduces the patch camera's screen mapping everywhere on the face (DESIGN.md
// "Perspective"). Imported UVs and flat patches have q = 1. Formats without it (glTF, OBJ) use
// uv alone, which is off by at most a quarter of the face's relative depth change.
struct FaceEntry {
  PatchId patch = 0;
  std::array<glm::vec2, 3> uv{};
  std::array<float, 3> q{1.0f, 1.0f, 1.0f};
  // The finest detail painted on the face (detail.h): what any later patch of it must keep.
  // Server-side only: not sent to clients and not in the state hash (it does not change the
  // look); stored with the deltas, so replay and restart keep it.
  Detail detail{};
  // The UV at barycentric weights b (over the face's corners 0, 1, 2), honouring q.
  glm::vec2 uv_at(glm::vec3 b) const {
    const float w0 = b[0] * q[0], w1 = b[1] * q[1], w2 = b[2] * q[2];
    return (uv[0] * w0 + uv[1] * w1 + uv[2] * w2) / (w0 + w1 + w2);
  }
  friend bool operator==(const FaceEntry&, const FaceEntry&) = default;
};

struct FaceChange {
  uint32_t face = 0;
  FaceEntry before;
  FaceEntry after;
};

struct BoundaryChange {
  uint32_t a = 0, b = 0;  // file vertex indices as given
  bool before = false;
  bool after = false;
};

// Wall-clock cost of an operation's phases, milliseconds.
struct PhaseTimes {
  double face_search = 0, patch_allocation = 0, reprojection = 0, brush = 0, uv_update = 0;
  double total = 0;
};

using UserId = uint32_t;

// One bisection of a face (refinement; PROTOCOL.md §4.6): face `face` = (v0, v1, v2) is halved
// across its edge `edge` (corners edge, edge + 1) at vertex `vertex` (appended with `position`
// when it equals the vertex count, else an existing vertex there). Its two halves are appended
// as faces `first_child` = (v_e, m, v_e+2) and `first_child` + 1 = (m, v_e+1, v_e+2) and show
// exactly what the face showed; the face is retired (its triangle becomes (v_e, v_e, v_e)).
// `twin` is the face across the edge, halved by the next record (kNoFace on an open edge).
// Refinement is never undone (an undo that coarsened would destroy later paint).
struct Refinement {
  uint32_t face = 0;
  uint8_t edge = 0;
  uint32_t vertex = 0;
  glm::vec3 position{0.0f};
  uint32_t first_child = 0;
  uint32_t twin = kNoFace;
  bool operator==(const Refinement&) const = default;
};

// The entry a half of a face gets when refinement splits the face across its edge `edge`
// (which 0: the half at corner edge, 1: the half at corner edge + 1): what the face showed there.
FaceEntry refined_half(const FaceEntry& e, int edge, int which);

// What one operation changed. Applying `after` of every FaceChange to the state before gives the
// state after; new_patches are the patches the operation created (immutable from now on).
struct Delta {
  uint64_t seq = 0;          // 1, 2, 3 ... in the document's order
  OpKind op = OpKind::stroke;
  UserId user = 0;
  std::optional<uint64_t> target_seq;  // for undo / redo: the operation undone or redone
  // Undo / redo of a gesture: every piece undone or redone, in the order it was (the undo of a
  // gesture takes its last piece first); target_seq is the first of them. Empty: target_seq alone.
  std::vector<uint64_t> targets;
  // A stroke that is a piece of a gesture: the seq of the gesture's first piece (0: none).
  uint64_t gesture = 0;
  std::vector<PatchPtr> new_patches;
  std::vector<Refinement> refinements;  // applied first, in order (a stroke on big faces)
  std::vector<FaceChange> faces;       // sorted by face index
  std::vector<BoundaryChange> boundaries;
  std::optional<Rgba8> base_before, base_after;
  PhaseTimes times;
  // False for a delta read from a store written before faces carried their detail: replay then
  // derives each face's detail from the patch it shows (the density that patch has).
  bool detail_stored = true;
  size_t painted_faces() const { return faces.size(); }
};

// An operation's error: code "bad_camera", "nothing_to_undo", ... (PROTOCOL.md §7).
using OpError = Error;

// Scratch for walks over faces: stamp[f] == the walk's mark means "seen in this walk", so no
// per-operation clearing is needed and a walk costs what it visits, not the mesh.
struct FaceMarks {
  std::vector<uint32_t> stamp;  // one per face
  uint32_t counter = 0;
  // A mark no face carries yet.
  uint32_t next() {
    if (++counter == 0) {  // wrapped: start over from a clean slate
      std::fill(stamp.begin(), stamp.end(), 0);
      counter = 1;
    }
    return counter;
  }
};

struct DocumentOptions {
  Topology::Options topology;
  // A face counts as "of the clicked colour" for flood fill when every texel it covers is within
  // this distance of that colour on each of R, G, B (0..255).
  int fill_tolerance = 8;
  int max_patch_size = 4096;   // texels per side
  int gutter = 2;              // texels of neighbour colour around each new patch
  // Undo steps kept per user (0: unlimited). Older steps can no longer be undone, so their
  // patches become collectable (collect_garbage) and storage stays bounded.
  size_t max_undo_steps = 10000;
  // Bytes of patches that only undo / redo can reach (no face shows them) kept in memory per
  // document; 0: no limit. Past it (enforce_undo_budget): with a patch source (a store that
  // holds every committed patch), the oldest of them leave memory and are read back when an
  // undo or redo needs them; without one, the oldest undo steps are dropped. Undo stays exact.
  size_t undo_bytes = size_t(256) << 20;
  // Refinement: a stroke halves the faces it touches (longest edge first, keeping the mesh
  // conforming) while a face's patch would need over refine_min_texels texels and over
  // refine_ratio times what the stroke can paint of it (its part of the stroke's box, at most the
  // brush's footprint), and faces that
  // cross the near or far plane near the stroke; at most refine_budget new faces per stroke.
  // false: the paper's behaviour (a face is re-projected whole).
  bool refine = true;
  double refine_ratio = 4.0;
  double refine_min_texels = 64.0 * 64.0;
  size_t refine_budget = 4096;
  // Painting in place (docs/painting.md "Painting in place"): a face whose patch already samples it at
  // least one texel per pixel in the stroke's view, and at most kInPlaceSurplus times the
  // texels its detail needs there, keeps its own texels (copied exactly into the stroke's new
  // patch, the brush drawn through the face's own mapping) instead of being re-projected.
  // false: every painted face is re-projected (the paper's behaviour).
  bool paint_in_place = true;
};

// Reads back a patch that left memory (Document::enforce_undo_budget); null if it cannot.
using PatchSource = std::function<PatchPtr(PatchId)>;

// What enforce_undo_budget did.
struct UndoBudgetResult {
  std::vector<PatchId> evicted;    // left memory (still reachable: read back on demand)
  std::vector<PatchId> collected;  // unreachable after dropped undo steps: gone for good
  std::vector<std::pair<UserId, size_t>> undo_depth;  // users whose undo depth shrank: new depth
  bool empty() const { return evicted.empty() && collected.empty() && undo_depth.empty(); }
};

class Document {
 public:
  // The renderer must outlive the document; it may be shared by several documents (one thread).
  Document(Mesh mesh, DocumentOptions options, Renderer& renderer);
  // The same without a GL call, so that it may run on any thread (the unwrap of a big upload
  // stays off the painting threads): prepare_renderer() then runs on the renderer's thread
  // before anything else.
  struct NoGl {};
  Document(Mesh mesh, DocumentOptions options, Renderer& renderer, NoGl);
  // Hands the imported textures to the renderer (the constructor without NoGl does it).
  void prepare_renderer();
  ~Document();
  Document(const Document&) = delete;
  Document& operator=(const Document&) = delete;

  // Runs one operation as `user`. On error nothing changes. Undo / redo act on that user's own
  // operations: an undo restores only the faces whose entry is still what the undone operation
  // set (work painted since by anyone is kept), a redo only faces still as the undo left them.
  std::variant<Delta, OpError> apply(const Operation& op, UserId user = 0);

  // Re-applies a stored delta without rendering anything (restoring a document from its log):
  // registers its new patches under their ids, sets the faces, boundaries and base colour to
  // `after`, and rebuilds history and the undo / redo stacks exactly as apply() left them.
  // Deltas must come in seq order, starting from a fresh document; a delta that does not fit
  // (wrong seq, unknown patch, face out of range) is refused with the reason and changes nothing.
  // derive_befores: the delta's `before` entries were not stored; each is what the face holds
  // when the delta is replayed (after the delta's refinements).
  std::optional<OpError> replay(const Delta& delta, bool derive_befores = false);

  // Seqs of the operations some user can still undo or redo (on an undo or redo stack).
  std::vector<uint64_t> held_seqs() const;
  // Patches reachable now or through an undo / redo that is still possible.
  std::vector<PatchId> reachable_patches() const;
  // Drops every patch no face and no possible undo / redo can reach (also from the renderer's
  // cache), and the face changes of operations no undo / redo can reach that the current state
  // does not need (trim_history); returns the dropped patch ids. Memory then stays bounded by
  // the undo depth rather than by the length of the painting.
  std::vector<PatchId> collect_garbage();
  void trim_history();

  // Keeps the pixels of patches reachable only through undo / redo within options().undo_bytes
  // (see DocumentOptions::undo_bytes). Cheap when within budget (a running byte count).
  void set_patch_source(PatchSource source) { patch_source_ = std::move(source); }
  void set_undo_bytes(size_t bytes) { options_.undo_bytes = bytes; }
  UndoBudgetResult enforce_undo_budget();
  size_t resident_patch_bytes() const { return resident_bytes_; }
  // Whether any patch in memory holds material channels (a document nobody painted material on
  // skips their work in every stroke).
  bool has_channel_patches() const { return channel_patches_ > 0; }
  size_t evicted_patch_count() const { return evicted_.size(); }
  size_t undo_depth(UserId user) const;

  // Eye dropper: colour of the nearest surface under a screen point, nullopt off the model.
  std::optional<Rgba8> pick_color(const Camera& camera, glm::vec2 point) const;
  // The material channels' texels there (render_api.h MaterialChannel; 0 where nothing was
  // painted in one), or nullopt off the model.
  std::optional<std::array<Rgba8, kChannels>> pick_channels(const Camera& camera, glm::vec2 point) const;
  // Face under a screen point (nearest hit), kNoFace off the model.
  uint32_t pick_face(const Camera& camera, glm::vec2 point) const;

  const Mesh& mesh() const { return mesh_; }
  // Every refinement so far, in order (the mesh is the loaded one plus these).
  const std::vector<Refinement>& refinements() const { return refinement_log_; }
  size_t base_face_count() const { return base_faces_; }
  size_t base_vertex_count() const { return base_vertices_; }
  // A face halved by a refinement (its triangle is degenerate; its halves show it now).
  bool retired(uint32_t f) const { return retired_.count(f) != 0; }
  // Which edges of face f paint never crosses (bit k: edge k, corners k and k + 1): open
  // borders, non-manifold edges, group changes, user marks. Clients get these (EDGES, §9.3) so
  // that stroke feedback walks the surface as the engine does.
  // Bit 3 + k: edge k was marked by a user (a boundary operation), which clients draw.
  uint8_t boundary_mask(uint32_t f) const {
    uint8_t m = 0;
    const glm::uvec3& w = topology_.welded_face(f);
    const bool marks = !topology_.user_boundaries().empty();  // most documents have none: no look-ups
    for (int k = 0; k < 3; ++k) {
      if (topology_.is_boundary(f, k)) m = uint8_t(m | (1u << k));
      if (marks && w[k] != w[(k + 1) % 3] && topology_.user_boundary(edge_key(w[k], w[(k + 1) % 3])))
        m = uint8_t(m | (8u << k));
    }
    return m;
  }
  // The mesh as loaded (before any refinement): what a client receives before the records.
  Mesh base_mesh() const;
  // The loaded mesh's faces (a retired face as it was before refinement): base_mesh().faces
  // without copying the rest of the mesh.
  std::vector<glm::uvec3> base_faces() const;
  const Topology& topology() const { return topology_; }
  const RayCaster& rays() const { return *rays_; }
  // Each face's entry as the document was made (import_entries_ below): what the eraser paints back.
  const std::vector<FaceEntry>& import_entries() const { return import_entries_; }
  // A ray hit on the loaded mesh (the ray caster's) moved down to the face that shows the point now.
  RayCaster::Hit leaf_of(RayCaster::Hit h) const;
  const std::vector<FaceEntry>& entries() const { return entries_; }
  const std::unordered_map<PatchId, PatchPtr>& patches() const { return patches_; }
  PatchPtr patch(PatchId id) const;
  Rgba8 base_color() const { return Rgba8{base_color_.r, base_color_.g, base_color_.b, 255}; }
  // What the eraser paints back when it is one colour (a dunk is in effect, or nothing was
  // imported: the base patch); nullopt when it is the imported texture.
  std::optional<Rgba8> eraser_colour() const {
    if (dunked() || texture_slots_.empty()) return base_color();
    return std::nullopt;
  }
  // A dunk is in effect (its colour is the eraser's base).
  bool dunked() const { return base_color_.a != 0; }
  // The texel-density floor (PROTOCOL.md §9.4 `texel_floor`): no stroke paints a face coarser
  // than an `atlas` x `atlas` atlas spread evenly over the whole surface would (0: as painted).
  // A painted face's detail is raised to it (detail.h), so it keeps it afterwards.
  void set_texel_floor(int atlas);
  int texel_floor() const { return texel_floor_; }
  float floor_density() const { return floor_density_; }  // texels per unit of length (0: none)
  uint64_t seq() const { return seq_; }
  const std::vector<Delta>& history() const { return history_; }
  const DocumentOptions& options() const { return options_; }

  // Unlit render of the whole document from a camera (both sides, background alpha 0).
  Image render(const Camera& camera) const;
  // The same for a material channel (render_api.h MaterialChannel): its premultiplied pairs as painted,
  // 0 where nothing was painted in it (and off the model).
  Image render_channel(const Camera& camera, int channel) const;
  Renderer& renderer() const { return *renderer_; }

  // Hash over face entries and patch bytes in canonical order (faces in index order; each
  // referenced patch's id, size and pixels in id order). Equal documents hash equal.
  uint64_t state_hash() const;

  // Count of faces whose entry is not the base patch / the imported texture.
  size_t painted_face_count() const;
  size_t live_patch_count() const;   // patches some face uses now
  size_t live_texel_count() const;   // texels of those patches

  // Ends a gesture (StrokeOp::gesture): its next piece starts a new one. The service ends a
  // sender's gesture when it disconnects, after an idle time, or when it starts another; an undo
  // or redo ends the user's gestures itself. Unknown keys are ignored.
  void end_gesture(uint64_t key) { gestures_.erase(key); }
  size_t open_gestures() const { return gestures_.size(); }

 private:
  std::optional<OpError> apply_stroke(const StrokeOp& op, Delta& d);
  std::optional<OpError> apply_fill(const FillOp& op, Delta& d);
  std::optional<OpError> apply_dunk(const DunkOp& op, Delta& d);
  std::optional<OpError> apply_undo(UserId user, Delta& d);
  std::optional<OpError> apply_redo(UserId user, Delta& d);
  std::optional<OpError> apply_history(UserId user, Delta& d, bool back);
  std::optional<OpError> apply_boundary(const BoundaryOp& op, Delta& d);
  std::optional<OpError> apply_mirrored(const StrokeOp& op, Delta& d);
  std::optional<OpError> apply_mirrored_fill(const FillOp& op, Delta& d);
  glm::mat4 mirror_matrix(char mirror);
  static constexpr uint64_t kMirrorGesture = uint64_t(1) << 63;  // a gesture's mirror image's key
  std::optional<glm::vec3> mirror_centre_;  // of the base mesh's bounding box
  bool face_is_colour(uint32_t face, Rgba8 colour) const;
  PatchPtr add_patch(Image image);
  // The same with material channels (an empty image, or one that is all 0: none).
  PatchPtr add_patch(Image image, std::array<Image, kChannels> channels);
  // The one-texel patch a face becomes when an operation makes it one look (a stroke's opaque
  // core, a fill's whole face): `colour`, or the face's own when the operation leaves the colour
  // (`colour_on` false, `old` one texel), and each channel's lanes over what it had (0, or its
  // one texel's). Patches of one look are made once per operation (`made`) and listed in d.
  using LookKey = std::array<uint32_t, 1 + kChannels>;
  PatchPtr one_texel_patch(Delta& d, std::map<LookKey, PatchPtr>& made, const Patch& old, bool colour_on, Rgba8 colour,
                           const std::array<uint8_t, kChannels>& lanes, const std::array<Rgba8, kChannels>& value);
  void insert_patch(PatchPtr p);
  void erase_patch(std::unordered_map<PatchId, PatchPtr>::iterator it);
  // Brings back an evicted patch through the patch source; false if it cannot.
  bool make_resident(PatchId id);
  size_t held_only_bytes(std::vector<PatchId>* held_only = nullptr) const;
  void set_entry(Delta& d, uint32_t face, const FaceEntry& e);
  void commit(Delta& d);
  // Faces showing one surface twice, instances of a glTF mesh and coincident duplicates
  // (instances.cpp): per face, its twins and how their corners match its own.
  struct Twin {
    uint32_t face;
    std::array<uint8_t, 3> perm;  // twin corner j is the face's corner perm[j]
  };
  std::unordered_map<uint32_t, std::vector<Twin>> twins_;   // coincident faces
  std::vector<std::vector<uint32_t>> instances_;            // per face group: its instances' groups
  void find_twins();
  void echo_twins(Delta& d);
  void note_patch_faces(const Delta& d);
  void repack_sources(Delta& d);
  void remap_to_packed(Delta& d, const std::vector<TexelBox>& boxes, const std::vector<glm::ivec2>& at,
                       const Patch& packed);
  void update_stacks(const Delta& d);

  Mesh mesh_;
  DocumentOptions options_;
  Renderer* renderer_;
  Topology topology_;
  std::unique_ptr<RayCaster> rays_;
  std::vector<FaceEntry> entries_;
  std::unordered_map<PatchId, PatchPtr> patches_;
  // Faces each multi-texel patch was made for (by the operation that created it): the faces that
  // can ever show it. Lets a stroke find what is left on a patch it takes faces from.
  std::unordered_map<PatchId, std::vector<uint32_t>> patch_faces_;
  size_t resident_bytes_ = 0;                   // pixel bytes of patches_
  size_t channel_patches_ = 0;                  // of patches_, those with material channels
  size_t next_budget_check_ = 0;                // enforce_undo_budget looks again past this
  size_t ops_since_budget_check_ = 0;
  std::unordered_map<PatchId, size_t> evicted_;  // reachable patches not in memory: bytes
  PatchSource patch_source_;
  PatchId next_patch_ = 1;
  PatchId base_patch_ = 0;
  PatchId texture_patch_ = 0;
  // Copies of the imported texture for faces whose UVs cross a tile of a repeating sampler
  // (made with the document from the mesh alone; kept, like the texture, for undo).
  std::vector<PatchId> import_patches_;
  std::vector<PatchId> texture_slots_;  // the file's images: texture_patch_, then further ones
  // Refinement (Refinement above): retired face -> its first child and the edge it was split at.
  struct Split {
    uint32_t first_child;
    uint8_t edge;
    glm::uvec3 triangle;  // the face's vertices before it was retired
  };
  std::unordered_map<uint32_t, Split> retired_;
  std::vector<Refinement> refinement_log_;
  size_t base_faces_ = 0, base_vertices_ = 0;
  int texel_floor_ = 0;
  float floor_density_ = 0.0f;
  void apply_refinement(const Refinement& r);
  void apply_refinements(const std::vector<Refinement>& rs);  // records and topology
  bool bisect_lepp(uint32_t f, Delta& d, size_t& budget, int depth);
  // Sets `value` on f where f still shows `expect` (undo / redo), through a retired face's halves.
  void restore_where(Delta& d, uint32_t f, const FaceEntry& expect, const FaceEntry& value, bool dry, PatchId* need);
  void unwrap_imported_texture();
  void pad_repeating_textures();
  void encode_imported_jpegs();
  // The latest dunk's colour; alpha 0 while no dunk is in effect (a fresh document, or every
  // dunk undone): then the eraser's base is the imported look (import_entries_).
  Rgba8 base_color_{255, 255, 255, 0};
  // Each face's entry as the document was made (the imported texture, or the base patch); a
  // refined face's halves get the halves of its entry. The eraser paints these back.
  std::vector<FaceEntry> import_entries_;
  uint64_t seq_ = 0;
  std::vector<Delta> history_;
  // Per user: seqs of their undoable operations (undo stack) and of undone ones (redo stack).
  std::unordered_map<UserId, std::vector<uint64_t>> undo_, redo_;
  // Every operation undone and not redone, also once its redo was dropped (a new operation):
  // an undo or redo of another operation looks through it (without_undone). Held like the stacks.
  std::set<uint64_t> undone_;
  // Per face: the operations (not undo / redo) that changed it, in seq order.
  std::unordered_map<uint32_t, std::vector<uint64_t>> face_ops_;
  void note_face_ops(const Delta& d);
  // What face f would show before operation `seq` with every undone operation taken out: from
  // `e` (its `before` there), while the operation that left f as `e` is undone, that one's
  // `before` (PROTOCOL.md §9.7: undo composes).
  FaceEntry without_undone(uint32_t f, FaceEntry e, uint64_t seq) const;
  // The seqs an undo (redo) of `user` takes now: the top of the stack, and the pieces of the same
  // gesture below it.
  std::vector<uint64_t> group_on(const std::vector<uint64_t>& stack) const;
  // Gestures being drawn (by StrokeOp::gesture): what the next piece continues. Not stored:
  // a gesture ends with its sender's connection, and a restart ends every one.
  struct Gesture {
    UserId user = 0;
    uint64_t first_seq = 0;        // Delta::gesture of every piece
    Camera camera;                 // of the last piece: a piece from another view starts afresh
    bool laser = false, seed_front = true, erase = false;
    Rgba8 color{};
    MaterialPaint material;
    float opacity = 1.0f;
    StrokeOp::Tool tool = StrokeOp::Tool::paint;
    std::shared_ptr<stroke_steps::SmudgeState> smudge;  // a smudge's brush, carried to the next piece
    std::vector<uint32_t> faces;   // what the last piece painted: the next one's walk starts there
    std::vector<PriorPiece> pieces;  // painted so far from this camera (for compositing once)
  };
  std::unordered_map<uint64_t, Gesture> gestures_;
  void end_gestures_of(UserId user);
  // The stroke's own bookkeeping around its steps (stroke.cpp).
  Gesture* gesture_of(const StrokeOp& op, UserId user);
  void refine_for_stroke(const stroke_steps::Setup& s, const stroke_steps::Continuation& cont, stroke_steps::Found& found, Delta& d);
  void set_solid_entries(Delta& d, const stroke_steps::Setup& s, const std::vector<stroke_steps::PaintedFace>& painted);
  void record_gesture_piece(const StrokeOp& op, Gesture* gesture, bool same_view, stroke_steps::Setup& s, bool walk_front,
                            const std::vector<stroke_steps::PaintedFace>& painted,
                            const std::vector<stroke_steps::PaintedFace>& in_place, Delta& d);
  FaceMarks marks_;  // scratch for walks over faces
  std::vector<int32_t> layer_owner_;
  std::vector<float> layer_depth_;
};

}  // namespace chameleon
