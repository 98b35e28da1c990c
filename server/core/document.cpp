// The document (the paper's section 4.1; DESIGN.md "Words"): the state (mesh, face entries,
// patches, history) and the dispatch of operations to the files that carry them out: stroke.cpp
// and stroke/ (the stroke's steps), fill.cpp, dunk.cpp, mirror.cpp, history.cpp (undo / redo,
// replay, garbage collection), undo_budget.cpp, refinement.cpp, repack.cpp, import_unwrap.cpp.
// Here: construction, patch bookkeeping, commit, boundary marks and the queries.
#include "document.h"
#include "state_hash.h"

#include <algorithm>
#include <limits>
#include <map>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>

#include "camera.h"
#include "paint.h"
#include "face_geometry.h"
#include "raycast.h"

namespace chameleon {

Document::Document(Mesh mesh, DocumentOptions options, Renderer& renderer)
    : Document(std::move(mesh), options, renderer, NoGl{}) {
  prepare_renderer();
}

Document::Document(Mesh mesh, DocumentOptions options, Renderer& renderer, NoGl)
    : mesh_(std::move(mesh)), options_(options), renderer_(&renderer) {
  if (std::string why = validate_mesh(mesh_); !why.empty()) throw std::invalid_argument(why);
  if (mesh_.face_group.empty()) mesh_.face_group.assign(mesh_.faces.size(), 0);
  base_faces_ = mesh_.faces.size();
  base_vertices_ = mesh_.positions.size();
  topology_ = Topology(mesh_, options_.topology);
  rays_ = std::make_unique<RayCaster>(mesh_);
  marks_.stamp.assign(mesh_.faces.size(), 0);
  // A fresh model points every face at one 1x1 patch of the base colour, UV (0.5, 0.5) (paper 4.1).
  base_patch_ = add_patch(Image(1, 1, base_color()))->id;
  entries_.assign(mesh_.faces.size(), flat_entry(base_patch_));
  if (mesh_.has_texture()) {
    // The file's own texture starts out as a patch like any other. Paint is opaque, so its
    // alpha is dropped (a transparent texel would read as "not covered" in re-projection).
    Image tex = *mesh_.texture;
    for (Rgba8& p : tex.pixels) p.a = 255;
    texture_patch_ = add_patch(std::move(tex))->id;
    // Further images (a glTF whose primitives use different ones): a patch each.
    texture_slots_ = {texture_patch_};
    for (Image& extra : mesh_.extra_textures) {
      for (Rgba8& p : extra.pixels) p.a = 255;
      texture_slots_.push_back(add_patch(std::move(extra))->id);
      import_patches_.push_back(texture_slots_.back());
    }
    mesh_.extra_textures.clear();
    for (size_t f = 0; f < mesh_.faces.size(); ++f) {
      const uint16_t slot = mesh_.face_texture.empty() ? 0 : mesh_.face_texture[f];
      if (slot >= texture_slots_.size()) continue;  // a primitive without an image: the base colour
      FaceEntry& e = entries_[f];
      e.patch = texture_slots_[slot];
      const Image& timg = patches_.at(e.patch)->image;
      const glm::vec2 size(float(timg.width), float(timg.height));
      e.uv = {mesh_.corner_uvs[f * 3], mesh_.corner_uvs[f * 3 + 1], mesh_.corner_uvs[f * 3 + 2]};
      // An imported texture counts as painted at its own density (detail.h).
      e.detail = metric_of(glm::mat2((e.uv[1] - e.uv[0]) * size, (e.uv[2] - e.uv[0]) * size));
    }
    mesh_.texture.reset();  // the patches own the pixels now
    unwrap_imported_texture();
  }
  // Faces without an image show their material's colour (a glTF's base colour factor): a 1x1
  // patch per colour, imported like the textures.
  if (mesh_.face_colour.size() == mesh_.faces.size()) {
    std::map<uint32_t, PatchId> by_colour;
    for (size_t f = 0; f < mesh_.faces.size(); ++f) {
      if (entries_[f].patch != base_patch_) continue;
      const Rgba8 c = mesh_.face_colour[f];
      const uint32_t key = uint32_t(c.r) << 24 | uint32_t(c.g) << 16 | uint32_t(c.b) << 8 | c.a;
      auto it = by_colour.find(key);
      if (it == by_colour.end()) {
        it = by_colour.emplace(key, add_patch(Image(1, 1, c))->id).first;
        import_patches_.push_back(it->second);
      }
      entries_[f] = flat_entry(it->second);
    }
  }
  mesh_.face_colour.clear();
  encode_imported_jpegs();
  find_twins();
  import_entries_ = entries_;
}

void Document::prepare_renderer() {
  // The imported textures go to the renderer now, while the model loads, rather than with the
  // first stroke that samples them.
  std::vector<PatchId> ids;
  for (const FaceEntry& e : entries_)
    if (e.patch != base_patch_) ids.push_back(e.patch);
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  std::vector<PatchPtr> shown;
  for (PatchId id : ids) shown.push_back(patches_.at(id));
  if (!shown.empty()) renderer_->prepare(shown);
}

Document::~Document() = default;

void Document::set_texel_floor(int atlas) {
  if (atlas == texel_floor_) return;
  texel_floor_ = atlas;
  floor_density_ = 0.0f;
  if (atlas <= 0) return;
  // The surface's area (a face refinement retired is covered by its halves).
  double area = 0.0;
  for (uint32_t f = 0; f < mesh_.faces.size(); ++f) {
    if (retired(f)) continue;
    const glm::uvec3& t = mesh_.faces[f];
    const glm::dvec3 a(mesh_.positions[t[0]]), b(mesh_.positions[t[1]]), c(mesh_.positions[t[2]]);
    area += 0.5 * glm::length(glm::cross(b - a, c - a));
  }
  if (area > 0.0 && std::isfinite(area)) floor_density_ = float(double(atlas) / std::sqrt(area));
}

PatchPtr Document::patch(PatchId id) const {
  auto it = patches_.find(id);
  return it == patches_.end() ? nullptr : it->second;
}

PatchPtr Document::add_patch(Image image) { return add_patch(std::move(image), {}); }

PatchPtr Document::add_patch(Image image, std::array<Image, kChannels> channels) {
  auto p = std::make_shared<Patch>();
  p->id = next_patch_++;
  p->image = std::move(image);
  for (int k = 0; k < kChannels; ++k)
    if (channels[size_t(k)].width == p->image.width && channels[size_t(k)].height == p->image.height)
      p->channel[size_t(k)] = channel_patch(std::move(channels[size_t(k)]));
  PatchPtr cp = p;
  insert_patch(cp);
  return cp;
}


PatchPtr Document::one_texel_patch(Delta& d, std::map<LookKey, PatchPtr>& made, const Patch& old, bool colour_on,
                                   Rgba8 colour, const std::array<uint8_t, kChannels>& lanes,
                                   const std::array<Rgba8, kChannels>& value) {
  auto word = [](Rgba8 t) { return uint32_t(t.r) | uint32_t(t.g) << 8 | uint32_t(t.b) << 16 | uint32_t(t.a) << 24; };
  const bool one = old.image.width * old.image.height == 1;
  const Rgba8 look = colour_on || !one ? colour : old.image.pixels[0];
  std::array<Rgba8, kChannels> ch{};
  LookKey key{word(look)};
  for (int k = 0; k < kChannels; ++k) {
    if (one && old.channel[size_t(k)]) ch[size_t(k)] = old.channel[size_t(k)]->image.pixels[0];
    if (lanes[size_t(k)]) mix_lanes(ch[size_t(k)], value[size_t(k)], 1.0f, lanes[size_t(k)]);
    key[size_t(k) + 1] = word(ch[size_t(k)]);
  }
  PatchPtr& p = made[key];
  if (!p) {
    std::array<Image, kChannels> images;
    for (int k = 0; k < kChannels; ++k) images[size_t(k)] = Image(1, 1, ch[size_t(k)]);
    p = add_patch(Image(1, 1, look), std::move(images));
    d.new_patches.push_back(p);
  }
  return p;
}

void Document::insert_patch(PatchPtr p) {
  const PatchId id = p->id;
  if (patches_.emplace(id, p).second) resident_bytes_ += patch_bytes(*p), channel_patches_ += p->has_channels();
}

void Document::erase_patch(std::unordered_map<PatchId, PatchPtr>::iterator it) {
  resident_bytes_ -= patch_bytes(*it->second);
  channel_patches_ -= it->second->has_channels();
  renderer_->forget_patch(it->second->texture_key);
  for (const PatchPtr& c : it->second->channel)
    if (c) renderer_->forget_patch(c->texture_key);
  patches_.erase(it);
}

void Document::set_entry(Delta& d, uint32_t face, const FaceEntry& e) {
  d.faces.push_back({face, entries_[face], e});
  entries_[face] = e;
}

void Document::commit(Delta& d) {
  std::sort(d.faces.begin(), d.faces.end(), [](const FaceChange& a, const FaceChange& b) { return a.face < b.face; });
  d.seq = ++seq_;
  note_patch_faces(d);
  note_face_ops(d);
  history_.push_back(std::move(d));
}

void Document::note_patch_faces(const Delta& d) {
  // Every face an operation puts on a multi-texel patch (its creator, or an undo / redo bringing
  // it back): a superset of the faces on it now, whatever history was folded away before replay.
  for (const FaceChange& c : d.faces) {
    if (c.after.patch == c.before.patch) continue;
    auto it = patches_.find(c.after.patch);
    if (it == patches_.end() || size_t(it->second->image.width) * size_t(it->second->image.height) <= 1) continue;
    std::vector<uint32_t>& faces = patch_faces_[c.after.patch];
    faces.push_back(c.face);
    // Undo / redo put the same faces back again and again: dedupe whenever a list doubles.
    if (faces.size() >= 64 && (faces.size() & (faces.size() - 1)) == 0) {
      std::sort(faces.begin(), faces.end());
      faces.erase(std::unique(faces.begin(), faces.end()), faces.end());
    }
  }
}

std::variant<Delta, OpError> Document::apply(const Operation& op, UserId user) {
  const auto t0 = Clock::now();
  Delta d;
  d.op = op_kind(op);
  d.user = user;
  std::optional<OpError> err = std::visit(
      [&](const auto& o) -> std::optional<OpError> {
        using T = std::decay_t<decltype(o)>;
        if constexpr (std::is_same_v<T, StrokeOp>) return o.mirror ? apply_mirrored(o, d) : apply_stroke(o, d);
        else if constexpr (std::is_same_v<T, FillOp>) return o.mirror ? apply_mirrored_fill(o, d) : apply_fill(o, d);
        else if constexpr (std::is_same_v<T, DunkOp>) return apply_dunk(o, d);
        else if constexpr (std::is_same_v<T, UndoOp>) return apply_undo(user, d);
        else if constexpr (std::is_same_v<T, RedoOp>) return apply_redo(user, d);
        else return apply_boundary(o, d);
      },
      op);
  // A gesture's last piece ends it, whether it painted or not (its mirror image's too).
  if (const auto* s = std::get_if<StrokeOp>(&op); s && s->gesture && s->gesture_end)
    gestures_.erase(s->gesture), gestures_.erase(s->gesture | kMirrorGesture);
  // Refinement changes the mesh even when the stroke then paints nothing: that is kept (and
  // sent, and stored) as an operation that paints nothing.
  if (err && d.refinements.empty()) return *err;
  commit(d);
  update_stacks(history_.back());
  history_.back().times.total = ms_since(t0);
  Delta out = history_.back();
  return out;
}

std::optional<OpError> Document::apply_boundary(const BoundaryOp& op, Delta& d) {
  const size_t n = mesh_.positions.size();
  for (size_t i = 0; i < op.edges.size(); ++i) {
    const auto [a, b] = op.edges[i];
    if (a >= n || b >= n)
      return OpError{"bad_value", "edges[" + std::to_string(i) + "] names a vertex past the last (" +
                                      std::to_string(n) + " vertices)"};
    if (topology_.weld(a) == topology_.weld(b))
      return OpError{"bad_value", "edges[" + std::to_string(i) + "] joins a vertex to itself"};
  }
  for (const auto& [a, b] : op.edges) {
    const bool before = topology_.set_user_boundary(edge_key(topology_.weld(a), topology_.weld(b)), op.on);
    if (before != op.on) d.boundaries.push_back({a, b, before, op.on});
  }
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Queries.

Image Document::render(const Camera& camera) const { return render_channel(camera, -1); }

Image Document::render_channel(const Camera& camera, int channel) const {
  static const PatchPtr none = [] {
    auto p = std::make_shared<Patch>();
    p->image = Image(1, 1, Rgba8{0, 0, 0, 0});
    return PatchPtr(p);
  }();
  RenderRequest req;
  req.view = camera.view;
  req.proj = camera.proj;
  req.width = camera.width;
  req.height = camera.height;
  req.depth_test = true;
  std::unordered_map<PatchId, size_t> idx;
  for (uint32_t f = 0; f < entries_.size(); ++f) {
    if (retired(f)) continue;
    const FaceEntry& e = entries_[f];
    auto [it, fresh] = idx.try_emplace(e.patch, req.batches.size());
    if (fresh) {
      PatchPtr p = patches_.at(e.patch);
      if (channel >= 0) p = p->channel[size_t(channel)] ? p->channel[size_t(channel)] : none;
      req.batches.push_back({p, {}});
    }
    append_corners(req.batches[it->second].corners, mesh_, f, e);
  }
  return renderer_->render(req);
}

uint64_t Document::state_hash() const {
  StateHasher h;
  for (const Refinement& r : refinement_log_) h.refinement(r.face, r.edge, r.vertex, r.position);  // the refined mesh
  std::vector<PatchId> used;
  for (uint32_t f = 0; f < entries_.size(); ++f) {
    if (retired(f)) continue;  // shows nothing (its halves are hashed)
    const FaceEntry& e = entries_[f];
    h.face(e.patch, e.uv, e.q);
    used.push_back(e.patch);
  }
  std::sort(used.begin(), used.end());
  used.erase(std::unique(used.begin(), used.end()), used.end());
  for (PatchId id : used) {
    const Patch& p = *patches_.at(id);
    if (p.has_channels()) h.patch(id, stacked_image(p));  // as the store and the wire carry it
    else h.patch(id, p.image);
  }
  return h.value();
}

size_t Document::painted_face_count() const {
  size_t n = 0;
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (const FaceEntry& e = entries_[f]; !retired(f))
    n += (e.patch != base_patch_ && e.patch != texture_patch_ &&
          std::find(import_patches_.begin(), import_patches_.end(), e.patch) == import_patches_.end());
  return n;
}

size_t Document::live_patch_count() const {
  std::unordered_set<PatchId> used;
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) used.insert(entries_[f].patch);
  return used.size();
}

size_t Document::live_texel_count() const {
  std::unordered_set<PatchId> used;
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) used.insert(entries_[f].patch);
  size_t n = 0;
  for (PatchId id : used) {
    const Image& img = patches_.at(id)->image;
    n += size_t(img.width) * size_t(img.height);
  }
  return n;
}

}  // namespace chameleon