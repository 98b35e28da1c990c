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
#include "raycast.h"

namespace chameleon {

namespace {
constexpr const char* kOpNames[] = {"stroke", "fill", "dunk", "undo", "redo", "boundary"};
static_assert(std::size(kOpNames) == std::variant_size_v<Operation>);
}  // namespace

const char* op_name(OpKind kind) { return kOpNames[size_t(kind)]; }

std::optional<OpKind> op_kind_named(std::string_view name) {
  for (size_t i = 0; i < std::size(kOpNames); ++i)
    if (name == kOpNames[i]) return OpKind(i);
  return std::nullopt;
}

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

constexpr float kMaxDensity = 16.0f;  // texels per screen pixel a patch may reach
// A group whose box is this many times larger than its faces' projected area (a diagonal or
// curved stroke) is considered for a split (taken when the halves cost less), so that texels
// follow the painted area, not its bounding box.
constexpr float kMaxBoxWaste = 1.5f;
constexpr int kMaxLayers = 16;

// A face on a 1x1 patch (one colour: no detail).
FaceEntry flat_entry(PatchId patch) {
  FaceEntry e;
  e.patch = patch;
  e.uv = {glm::vec2(0.5f), glm::vec2(0.5f), glm::vec2(0.5f)};
  return e;
}

// A face's screen edge matrix [s1 - s0, s2 - s0] (pixels per unit of its affine parameter).
glm::mat2 screen_edges(const ScreenTri& st) { return glm::mat2(st.s[1] - st.s[0], st.s[2] - st.s[0]); }

// A face seen exactly edge-on has no screen area to sample it by. Any other face, however
// foreshortened or thin, keeps its detail up to kMaxDensity: it goes to a density level (and so a
// patch) of its own instead of inflating its neighbours' (a thin face that lost its detail here
// showed as a notch in fine lines).
bool grazing(const ScreenTri& st) { return !(std::abs(glm::determinant(screen_edges(st))) > 1e-4f); }

// Every point of the triangle gets the brush's full coverage: all corners within the opaque core
// of one segment's capsule (a capsule is convex, so the triangle is inside it).
bool inside_core(const ScreenTri& st, std::span<const glm::vec2> line, float core) {
  const size_t nseg = line.size() == 1 ? 1 : line.size() - 1;
  for (size_t i = 0; i < nseg; ++i) {
    const glm::vec2 a = line[i], b = line.size() == 1 ? line[0] : line[i + 1];
    bool all = true;
    for (int k = 0; k < 3 && all; ++k) {
      const glm::vec2 ab = b - a, ap = st.s[k] - a;
      const float len2 = glm::dot(ab, ab);
      const float t = len2 > 0.0f ? std::clamp(glm::dot(ap, ab) / len2, 0.0f, 1.0f) : 0.0f;
      all = glm::length(ap - ab * t) <= core;
    }
    if (all) return true;
  }
  return false;
}

void append_corners(std::vector<float>& out, const Mesh& m, uint32_t f, const FaceEntry& e) {
  for (int k = 0; k < 3; ++k) {
    const glm::vec3& p = m.positions[m.faces[f][k]];
    out.insert(out.end(), {p.x, p.y, p.z, e.uv[k].x * e.q[k], e.uv[k].y * e.q[k], e.q[k]});
  }
}

}  // namespace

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
  stamp_.assign(mesh_.faces.size(), 0);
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

namespace {
int wrap_index(int i, int n, Mesh::Wrap w) {
  switch (w) {
    case Mesh::Wrap::repeat:
      return ((i % n) + n) % n;
    case Mesh::Wrap::mirrored_repeat: {
      const int m = ((i % (2 * n)) + 2 * n) % (2 * n);
      return m < n ? m : 2 * n - 1 - m;
    }
    case Mesh::Wrap::clamp_to_edge:
      break;
  }
  return std::clamp(i, 0, n - 1);
}
}  // namespace

// The file's sampler says how UVs outside [0, 1] read the texture (glTF: REPEAT unless it says
// otherwise); every patch of the document is read clamped, inside [0, 1]. So, once, from the
// mesh alone: a face inside one tile of a repeating axis has its UVs moved into [0, 1] (a shift,
// or a reflection in a mirrored tile: exact), and a face that crosses tiles gets a copy of its
// texels as the sampler addresses them (one patch for all such faces, shelf-packed, two texels
// of margin for the filters). Detail is unchanged: the texture's own density.
void Document::unwrap_imported_texture() {
  std::vector<TexelBox> boxes;
  for (uint32_t f = 0; f < entries_.size(); ++f) {
    FaceEntry& e = entries_[f];
    const auto slot = std::find(texture_slots_.begin(), texture_slots_.end(), e.patch);
    if (slot == texture_slots_.end()) continue;  // not textured
    const size_t k = size_t(slot - texture_slots_.begin());
    const Image& timg = patches_.at(e.patch)->image;
    const glm::vec2 size(float(timg.width), float(timg.height));
    const bool own = k == 0 || k - 1 >= mesh_.extra_wraps.size();
    const Mesh::Wrap wrap[2] = {own ? mesh_.wrap_u : mesh_.extra_wraps[k - 1][0], own ? mesh_.wrap_v : mesh_.extra_wraps[k - 1][1]};
    std::array<glm::vec2, 3> uv = e.uv;
    bool cross = false;
    for (int a = 0; a < 2; ++a) {
      if (wrap[a] == Mesh::Wrap::clamp_to_edge) continue;
      const float lo = std::min({uv[0][a], uv[1][a], uv[2][a]}), hi = std::max({uv[0][a], uv[1][a], uv[2][a]});
      if (!std::isfinite(lo) || !std::isfinite(hi)) continue;
      const float tile = std::floor(lo);
      // Inside one tile but within a texel and a half of its edge, REPEAT's filter blends in
      // the opposite edge's texels: such a face needs a copy too (MIRRORED_REPEAT's neighbour is
      // the same texel, which clamping reproduces).
      const float n = a == 0 ? size.x : size.y, margin = 1.5f / n;
      const bool seam = wrap[a] == Mesh::Wrap::repeat && (lo - tile < margin || (tile + 1.0f) - hi < margin);
      if (hi > tile + 1.0f || seam) {
        cross = true;
        continue;
      }
      const bool reflect = wrap[a] == Mesh::Wrap::mirrored_repeat && std::fmod(std::abs(tile), 2.0f) == 1.0f;
      for (glm::vec2& c : uv) c[a] = reflect ? (tile + 1.0f) - c[a] : c[a] - tile;
    }
    if (!cross) {
      e.uv = uv;
      continue;
    }
    glm::vec2 lo = glm::min(glm::min(e.uv[0], e.uv[1]), e.uv[2]) * size, hi = glm::max(glm::max(e.uv[0], e.uv[1]), e.uv[2]) * size;
    TexelBox b;
    b.src = &timg;
    b.x0 = int(std::floor(lo.x)) - 2, b.y0 = int(std::floor(lo.y)) - 2;
    b.x1 = int(std::ceil(hi.x)) + 2, b.y1 = int(std::ceil(hi.y)) + 2;
    // A face spanning more than a patch may hold stays clamped (a limitation, in README).
    if (b.x1 - b.x0 > options_.max_patch_size || b.y1 - b.y0 > options_.max_patch_size) continue;
    b.faces = {f};
    b.wrap_x = wrap[0], b.wrap_y = wrap[1];
    boxes.push_back(std::move(b));
  }
  // Packed in patches of at most 8 M texels each.
  std::sort(boxes.begin(), boxes.end(), [](const TexelBox& a, const TexelBox& b) { return a.faces[0] < b.faces[0]; });
  for (size_t i = 0; i < boxes.size();) {
    std::vector<TexelBox> chunk;
    size_t area = 0;
    while (i < boxes.size()) {
      const size_t a = size_t(boxes[i].x1 - boxes[i].x0) * size_t(boxes[i].y1 - boxes[i].y0);
      if (!chunk.empty() && area + a > (size_t(8) << 20)) break;
      area += a;
      chunk.push_back(std::move(boxes[i++]));
    }
    std::vector<glm::ivec2> at;
    PatchPtr np = add_patch(pack_texel_boxes(chunk, at));
    import_patches_.push_back(np->id);
    const glm::vec2 nsize(float(np->image.width), float(np->image.height));
    for (size_t k = 0; k < chunk.size(); ++k) {
      const glm::vec2 shift(float(at[k].x - chunk[k].x0), float(at[k].y - chunk[k].y0));
      const glm::vec2 size(float(chunk[k].src->width), float(chunk[k].src->height));
      for (uint32_t f : chunk[k].faces) {
        FaceEntry& e = entries_[f];
        e.patch = np->id;
        for (glm::vec2& uv : e.uv) uv = (uv * size + shift) / nsize;
      }
    }
  }
}

Document::~Document() = default;

uint32_t Document::next_stamp() const {
  if (++stamp_counter_ == 0) {  // wrapped: start over from a clean slate
    std::fill(stamp_.begin(), stamp_.end(), 0);
    stamp_counter_ = 1;
  }
  return stamp_counter_;
}

PatchPtr Document::patch(PatchId id) const {
  auto it = patches_.find(id);
  return it == patches_.end() ? nullptr : it->second;
}

PatchPtr Document::add_patch(Image image) {
  auto p = std::make_shared<Patch>();
  p->id = next_patch_++;
  p->image = std::move(image);
  PatchPtr cp = p;
  insert_patch(cp);
  return cp;
}

namespace {
size_t patch_bytes(const Patch& p) { return size_t(p.image.width) * size_t(p.image.height) * sizeof(Rgba8); }
}  // namespace

void Document::insert_patch(PatchPtr p) {
  const PatchId id = p->id;
  if (patches_.emplace(id, p).second) resident_bytes_ += patch_bytes(*p);
}

void Document::erase_patch(std::unordered_map<PatchId, PatchPtr>::iterator it) {
  resident_bytes_ -= patch_bytes(*it->second);
  renderer_->forget_patch(it->second->texture_key);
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

// Repacking (what keeps live texels following the painted surface, not the history): a stroke
// or fill that takes faces off a patch leaves the rest of that patch in place, and a patch stays
// whole while any face shows it, so over a session patches turn into mostly-dead boxes. When
// what is left of a patch would fit in under kRepackRatio of its texels, the same operation
// copies the texels of the remaining faces (each face's texel box plus the gutter, boxes that
// overlap merged) into one new compact patch and moves those faces there. The copy is texel for
// texel at integer offsets: the faces look exactly as before (no resampling), their q and detail
// are unchanged, and undoing the operation puts them back on the old patch.
namespace {
constexpr double kRepackRatio = 0.6;
constexpr size_t kMinRepackTexels = 64 * 64;
constexpr size_t kMaxRepackFaces = 4096;
}  // namespace

void Document::repack_sources(Delta& d) {
  std::vector<PatchId> sources;
  for (const FaceChange& c : d.faces)
    if (c.before.patch != c.after.patch && c.before.patch != base_patch_ && c.before.patch != texture_patch_)
      sources.push_back(c.before.patch);
  std::sort(sources.begin(), sources.end());
  sources.erase(std::unique(sources.begin(), sources.end()), sources.end());
  const int m = std::max(1, options_.gutter);
  for (PatchId pid : sources) {
    auto pf = patch_faces_.find(pid);
    auto pp = patches_.find(pid);
    if (pf == patch_faces_.end() || pp == patches_.end()) continue;
    const Image& src = pp->second->image;
    const size_t total = size_t(src.width) * size_t(src.height);
    if (total < kMinRepackTexels) continue;
    std::vector<uint32_t> rest;
    for (uint32_t f : pf->second)
      if (entries_[f].patch == pid && !retired(f)) rest.push_back(f);  // a retired face shows nothing
    std::sort(rest.begin(), rest.end());
    rest.erase(std::unique(rest.begin(), rest.end()), rest.end());
    if (rest.empty() || rest.size() > kMaxRepackFaces) continue;
    // Texel boxes [x0, x1) x [y0, y1) of each face (or connected piece), plus the gutter.
    using Box = TexelBox;
    std::vector<Box> boxes;
    const glm::vec2 size(float(src.width), float(src.height));
    // No repack can keep fewer texels than the faces cover: most patches stop here, cheaply.
    double covered = 0;
    for (uint32_t f : rest) {
      const FaceEntry& e = entries_[f];
      const glm::vec2 a = (e.uv[1] - e.uv[0]) * size, b = (e.uv[2] - e.uv[0]) * size;
      covered += 0.5 * std::abs(double(a.x) * b.y - double(a.y) * b.x);
    }
    if (covered > kRepackRatio * double(total)) continue;
    auto face_box = [&](uint32_t f) { return face_texel_box(entries_[f], src, f, m); };
    if (rest.size() <= 32) {
      for (uint32_t f : rest) boxes.push_back(face_box(f));
    } else {
      // Many faces: one box per connected piece (faces that share an edge share texels).
      std::unordered_map<uint32_t, uint32_t> parent;
      for (uint32_t f : rest) parent[f] = f;
      std::function<uint32_t(uint32_t)> root = [&](uint32_t f) {
        while (parent[f] != f) f = parent[f] = parent[parent[f]];
        return f;
      };
      for (uint32_t f : rest)
        for (int k = 0; k < 3; ++k) {
          const uint32_t n = topology_.raw_neighbour(f, k);
          if (n != kNoFace && parent.count(n)) parent[root(f)] = root(n);
        }
      std::unordered_map<uint32_t, size_t> piece;
      for (uint32_t f : rest) grow_piece(boxes, piece, root(f), face_box(f));
    }
    if (boxes.size() <= 64) merge_free_boxes(boxes);
    size_t kept = 0;
    for (const Box& b : boxes) kept += size_t(b.x1 - b.x0) * size_t(b.y1 - b.y0);
    if (double(kept) > kRepackRatio * double(total)) continue;
    std::vector<glm::ivec2> at;
    PatchPtr np = add_patch(pack_texel_boxes(boxes, at));
    d.new_patches.push_back(np);
    remap_to_packed(d, boxes, at, *np);
  }
}

Document::TexelBox Document::face_texel_box(const FaceEntry& e, const Image& src, uint32_t face, int margin) {
  const glm::vec2 size(float(src.width), float(src.height));
  glm::vec2 lo(1e30f), hi(-1e30f);
  for (const glm::vec2& uv : e.uv) lo = glm::min(lo, uv * size), hi = glm::max(hi, uv * size);
  // Not clipped to the image: past its edge the copy repeats the edge texels, as the source's
  // clamp-to-edge sampling did.
  return TexelBox{&src, int(std::floor(lo.x)) - margin, int(std::floor(lo.y)) - margin, int(std::ceil(hi.x)) + margin,
                  int(std::ceil(hi.y)) + margin, {face}};
}

void Document::grow_piece(std::vector<TexelBox>& boxes, std::unordered_map<uint32_t, size_t>& piece, uint32_t root,
                          const TexelBox& fb) {
  auto [it, fresh] = piece.try_emplace(root, boxes.size());
  if (fresh) {
    boxes.push_back(fb);
    return;
  }
  TexelBox& b = boxes[it->second];
  b.x0 = std::min(b.x0, fb.x0), b.y0 = std::min(b.y0, fb.y0);
  b.x1 = std::max(b.x1, fb.x1), b.y1 = std::max(b.y1, fb.y1);
  b.faces.insert(b.faces.end(), fb.faces.begin(), fb.faces.end());
}

void Document::merge_free_boxes(std::vector<TexelBox>& boxes) {
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t i = 0; i < boxes.size() && !merged; ++i)
      for (size_t j = i + 1; j < boxes.size(); ++j) {
        TexelBox &a = boxes[i], &b = boxes[j];
        // Merge only where it costs nothing: the union is no bigger than the two apart (faces
        // that share texels get one copy; a chain of faces does not become its bounding box).
        if (a.src != b.src) continue;
        auto area = [](int x0, int y0, int x1, int y1) { return int64_t(x1 - x0) * int64_t(y1 - y0); };
        if (area(std::min(a.x0, b.x0), std::min(a.y0, b.y0), std::max(a.x1, b.x1), std::max(a.y1, b.y1)) >
            area(a.x0, a.y0, a.x1, a.y1) + area(b.x0, b.y0, b.x1, b.y1))
          continue;
        a.x0 = std::min(a.x0, b.x0), a.y0 = std::min(a.y0, b.y0);
        a.x1 = std::max(a.x1, b.x1), a.y1 = std::max(a.y1, b.y1);
        a.faces.insert(a.faces.end(), b.faces.begin(), b.faces.end());
        boxes.erase(boxes.begin() + ptrdiff_t(j));
        merged = true;
        break;
      }
  }
}

Image Document::pack_texel_boxes(std::vector<TexelBox>& boxes, std::vector<glm::ivec2>& at) {
  // Shelves, tallest first; each box copied texel for texel.
  std::sort(boxes.begin(), boxes.end(), [](const TexelBox& a, const TexelBox& b) {
    return a.y1 - a.y0 != b.y1 - b.y0 ? a.y1 - a.y0 > b.y1 - b.y0 : a.faces.front() < b.faces.front();
  });
  size_t kept = 0;
  int widest = 0;
  for (const TexelBox& b : boxes) kept += size_t(b.x1 - b.x0) * size_t(b.y1 - b.y0), widest = std::max(widest, b.x1 - b.x0);
  const int shelf = std::max(widest, int(std::ceil(std::sqrt(double(kept)) * 1.15)));
  at.assign(boxes.size(), glm::ivec2(0));
  int x = 0, y = 0, row_h = 0, used_w = 0;
  for (size_t i = 0; i < boxes.size(); ++i) {
    const int w = boxes[i].x1 - boxes[i].x0, h = boxes[i].y1 - boxes[i].y0;
    if (x + w > shelf) x = 0, y += row_h, row_h = 0;
    at[i] = {x, y};
    x += w, row_h = std::max(row_h, h), used_w = std::max(used_w, x);
  }
  // The space between boxes is never sampled (each box carries the margin its faces' filtering
  // reads): one opaque grey.
  Image img(used_w, y + row_h, Rgba8{128, 128, 128, 255});
  for (size_t i = 0; i < boxes.size(); ++i) {
    const TexelBox& b = boxes[i];
    const Image& src = *b.src;
    for (int yy = b.y0; yy < b.y1; ++yy) {
      const int sy = wrap_index(yy, src.height, b.wrap_y);
      Rgba8* out = &img.at(at[i].x, at[i].y + yy - b.y0);
      if (b.x0 >= 0 && b.x1 <= src.width) {
        std::copy(&src.at(b.x0, sy), &src.at(b.x0, sy) + (b.x1 - b.x0), out);
        continue;
      }
      for (int xx = b.x0; xx < b.x1; ++xx) out[xx - b.x0] = src.at(wrap_index(xx, src.width, b.wrap_x), sy);
    }
  }
  return img;
}

void Document::remap_to_packed(Delta& d, const std::vector<TexelBox>& boxes, const std::vector<glm::ivec2>& at,
                               const Patch& packed) {
  // The copy is at integer offsets: each face's UVs move by a whole number of texels (exact;
  // q and detail unchanged: an affine change of UV commutes with the perspective divide).
  const glm::vec2 nsize(float(packed.image.width), float(packed.image.height));
  for (size_t i = 0; i < boxes.size(); ++i) {
    const glm::vec2 size(float(boxes[i].src->width), float(boxes[i].src->height));
    const glm::vec2 shift(float(at[i].x - boxes[i].x0), float(at[i].y - boxes[i].y0));
    for (uint32_t f : boxes[i].faces) {
      FaceEntry e = entries_[f];
      e.patch = packed.id;
      for (glm::vec2& uv : e.uv) uv = (uv * size + shift) / nsize;
      set_entry(d, f, e);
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

// ---------------------------------------------------------------------------------------------
// Faces that cross the near or far plane: the part inside the view volume, on the screen.

namespace {
// The face clipped to the depth range (z between -w and w, w > 0) in clip space, projected.
std::vector<glm::vec2> clipped_polygon(const Mesh& m, uint32_t f, const glm::mat4& vp, int width, int height) {
  std::vector<glm::vec4> poly;
  for (int k = 0; k < 3; ++k) poly.push_back(vp * glm::vec4(m.positions[m.faces[f][k]], 1.0f));
  auto clip = [&](auto dist) {
    std::vector<glm::vec4> out;
    for (size_t i = 0; i < poly.size(); ++i) {
      const glm::vec4 a = poly[i], b = poly[(i + 1) % poly.size()];
      const float da = dist(a), db = dist(b);
      if (da >= 0) out.push_back(a);
      if ((da >= 0) != (db >= 0)) out.push_back(a + (b - a) * (da / (da - db)));
    }
    poly.swap(out);
  };
  clip([](const glm::vec4& c) { return c.z + c.w; });          // near
  clip([](const glm::vec4& c) { return c.w - c.z; });          // far
  clip([](const glm::vec4& c) { return c.w - 1e-6f; });        // in front of the eye
  std::vector<glm::vec2> s;
  for (const glm::vec4& c : poly)
    s.push_back({(c.x / c.w + 1.0f) * 0.5f * float(width), (1.0f - c.y / c.w) * 0.5f * float(height)});
  return s;
}

bool clipped_box(const Mesh& m, uint32_t f, const glm::mat4& vp, int width, int height, glm::vec2& lo, glm::vec2& hi) {
  const std::vector<glm::vec2> s = clipped_polygon(m, f, vp, width, height);
  if (s.size() < 3) return false;
  lo = glm::vec2(1e30f), hi = glm::vec2(-1e30f);
  for (const glm::vec2& p : s) lo = glm::min(lo, p), hi = glm::max(hi, p);
  return std::isfinite(lo.x) && std::isfinite(hi.x) && std::isfinite(lo.y) && std::isfinite(hi.y);
}

// Front-facing as ScreenTri::front() decides it, from the visible part.
bool clip_facing(const Mesh& m, uint32_t f, const glm::mat4& vp) {
  const std::vector<glm::vec2> s = clipped_polygon(m, f, vp, 2, 2);
  double a = 0;
  for (size_t i = 0; i < s.size(); ++i) {
    const glm::vec2 p = s[i], q = s[(i + 1) % s.size()];
    a += double(p.x) * q.y - double(p.y) * q.x;
  }
  return a < 0;
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// Refinement (Refinement in document.h; PROTOCOL.md §4.6).

// A half of a face's entry: the same patch, UVs and q at the half's corners. (u q, v q, q) is
// linear over the face in 3D, so the midpoint's values are the mean of the edge's ends, and the
// half shows exactly what the face showed.
FaceEntry refined_half(const FaceEntry& e, int k, int which) {
  auto P = [&](int i) { return glm::vec3(e.uv[size_t(i)] * e.q[size_t(i)], e.q[size_t(i)]); };
  const int k1 = (k + 1) % 3, k2 = (k + 2) % 3;
  const glm::vec3 mid = (P(k) + P(k1)) * 0.5f;
  const glm::vec3 c[3] = {which == 0 ? P(k) : mid, which == 0 ? mid : P(k1), P(k2)};
  FaceEntry out = e;
  for (size_t j = 0; j < 3; ++j) {
    out.q[j] = c[j].z;
    out.uv[j] = glm::vec2(c[j].x, c[j].y) / c[j].z;
  }
  // Detail is a metric in the face's own parameter (detail.h): the half's parameter maps into
  // the face's by A (columns: the half's edges in the face's parameter), so K' = A^T K A.
  const glm::vec2 par[3] = {{0, 0}, {1, 0}, {0, 1}};
  const glm::vec2 pm = (par[k] + par[k1]) * 0.5f;
  const glm::vec2 h0 = which == 0 ? par[k] : pm, h1 = which == 0 ? pm : par[k1], h2 = par[k2];
  const glm::mat2 A(h1 - h0, h2 - h0);
  const glm::mat2 K(e.detail.xx, e.detail.xy, e.detail.xy, e.detail.yy);
  const glm::mat2 R = glm::transpose(A) * K * A;
  out.detail = Detail{R[0][0], 0.5f * (R[0][1] + R[1][0]), R[1][1]};
  return out;
}

namespace {

double edge_len2(const Mesh& m, uint32_t f, int k) {
  const glm::dvec3 a(m.positions[m.faces[f][k]]), b(m.positions[m.faces[f][(k + 1) % 3]]);
  const glm::dvec3 d = b - a;
  return glm::dot(d, d);
}

int longest_edge(const Mesh& m, uint32_t f) {
  int best = 0;
  double l = edge_len2(m, f, 0);
  for (int k = 1; k < 3; ++k)
    if (const double lk = edge_len2(m, f, k); lk > l * (1.0 + 1e-9)) best = k, l = lk;
  return best;
}
}  // namespace

void Document::apply_refinement(const Refinement& r) {
  const glm::uvec3 F = mesh_.faces[r.face];
  const int k = r.edge, k1 = (k + 1) % 3, k2 = (k + 2) % 3;
  if (r.vertex == mesh_.positions.size()) mesh_.positions.push_back(r.position);
  const uint32_t m = r.vertex;
  mesh_.faces.push_back({F[k], m, F[k2]});
  mesh_.faces.push_back({m, F[k1], F[k2]});
  const uint32_t g = mesh_.face_group[r.face];
  mesh_.face_group.push_back(g);
  mesh_.face_group.push_back(g);
  if (mesh_.corner_uvs.size() == size_t(r.first_child) * 3) {
    const size_t o = size_t(r.face) * 3;
    const glm::vec2 ua = mesh_.corner_uvs[o + k], ub = mesh_.corner_uvs[o + k1], uc = mesh_.corner_uvs[o + k2];
    const glm::vec2 um = (ua + ub) * 0.5f;
    mesh_.corner_uvs.insert(mesh_.corner_uvs.end(), {ua, um, uc, um, ub, uc});
  }
  const FaceEntry parent = entries_[r.face];
  entries_.push_back(refined_half(parent, k, 0));
  entries_.push_back(refined_half(parent, k, 1));
  const FaceEntry imported = import_entries_[r.face];
  import_entries_.push_back(refined_half(imported, k, 0));
  import_entries_.push_back(refined_half(imported, k, 1));
  stamp_.push_back(0);
  stamp_.push_back(0);
  if (auto it = patch_faces_.find(parent.patch); it != patch_faces_.end()) {
    it->second.push_back(r.first_child);
    it->second.push_back(r.first_child + 1);
  }
  retired_[r.face] = {r.first_child, uint8_t(k), F};
  mesh_.faces[r.face] = {F[k], F[k], F[k]};
  refinement_log_.push_back(r);
}

Mesh Document::base_mesh() const {
  Mesh m;
  m.positions.assign(mesh_.positions.begin(), mesh_.positions.begin() + ptrdiff_t(base_vertices_));
  m.faces.assign(mesh_.faces.begin(), mesh_.faces.begin() + ptrdiff_t(base_faces_));
  for (const auto& [f, s] : retired_)
    if (f < base_faces_) m.faces[f] = s.triangle;
  m.face_group.assign(mesh_.face_group.begin(), mesh_.face_group.begin() + ptrdiff_t(base_faces_));
  m.group_names = mesh_.group_names;
  if (mesh_.corner_uvs.size() >= base_faces_ * 3)
    m.corner_uvs.assign(mesh_.corner_uvs.begin(), mesh_.corner_uvs.begin() + ptrdiff_t(base_faces_ * 3));
  m.wrap_u = mesh_.wrap_u, m.wrap_v = mesh_.wrap_v;
  return m;
}

void Document::apply_refinements(const std::vector<Refinement>& rs) {
  for (size_t i = 0; i < rs.size();) {
    const Refinement& r = rs[i];
    apply_refinement(r);
    if (r.twin != kNoFace && i + 1 < rs.size()) {
      const Refinement& t = rs[i + 1];
      apply_refinement(t);
      topology_.bisect(mesh_, r.face, r.edge, r.first_child, t.face, t.edge, t.first_child);
      i += 2;
    } else {
      topology_.bisect(mesh_, r.face, r.edge, r.first_child, kNoFace, 0, 0);
      i += 1;
    }
  }
}

// Rivara's longest-edge bisection: a face is halved across its longest edge together with the
// face across that edge, once that edge is the neighbour's longest too (else the neighbour is
// refined first). The mesh stays conforming (no T-junctions: the surface walk, flood fill and
// boundary edges see the halves as ordinary faces) and the angles stay bounded.
bool Document::bisect_lepp(uint32_t f, Delta& d, size_t& budget, int depth) {
  for (int guard = 0; !retired(f); ++guard) {
    if (budget < 4 || depth > 64 || guard > 64) return false;
    const int e = longest_edge(mesh_, f);
    const uint32_t n = topology_.raw_neighbour(f, e);
    int en = -1;
    if (n != kNoFace)
      for (int j = 0; j < 3; ++j)
        if (topology_.raw_neighbour(n, j) == f) en = j;
    if (n != kNoFace && en >= 0 && longest_edge(mesh_, n) != en) {
      if (!bisect_lepp(n, d, budget, depth + 1)) return false;
      continue;
    }
    const glm::uvec3 F = mesh_.faces[f];
    const glm::vec3 mid = (mesh_.positions[F[e]] + mesh_.positions[F[(e + 1) % 3]]) * 0.5f;
    std::vector<Refinement> rs;
    Refinement r;
    r.face = f, r.edge = uint8_t(e), r.position = mid;
    r.vertex = uint32_t(mesh_.positions.size());
    r.first_child = uint32_t(mesh_.faces.size());
    r.twin = (n != kNoFace && en >= 0) ? n : kNoFace;
    rs.push_back(r);
    if (r.twin != kNoFace) {
      const glm::uvec3 N = mesh_.faces[n];
      Refinement t;
      t.face = n, t.edge = uint8_t(en), t.position = mid;
      // The twin shares the midpoint when it uses the same two vertices; a seam (the file split
      // its vertices there) gets a second vertex at the same position.
      const bool shared = (N[en] == F[(e + 1) % 3] && N[(en + 1) % 3] == F[e]) || (N[en] == F[e] && N[(en + 1) % 3] == F[(e + 1) % 3]);
      t.vertex = shared ? r.vertex : r.vertex + 1;
      t.first_child = r.first_child + 2;
      rs.push_back(t);
    }
    apply_refinements(rs);
    d.refinements.insert(d.refinements.end(), rs.begin(), rs.end());
    budget -= 2 * rs.size();
  }
  return true;
}

RayCaster::Hit Document::leaf_of(RayCaster::Hit h) const {
  for (auto it = retired_.find(h.face); it != retired_.end(); it = retired_.find(h.face)) {
    const int k = it->second.edge, k1 = (k + 1) % 3, k2 = (k + 2) % 3;
    const float la = h.bary[k], lb = h.bary[k1], lc = h.bary[k2];
    if (la >= lb) {
      h.face = it->second.first_child;
      h.bary = {la - lb, 2.0f * lb, lc};
    } else {
      h.face = it->second.first_child + 1;
      h.bary = {2.0f * la, lb - la, lc};
    }
  }
  return h;
}

void Document::restore_where(Delta& d, uint32_t f, const FaceEntry& expect, const FaceEntry& value, bool dry,
                             PatchId* need) {
  if (auto it = retired_.find(f); it != retired_.end()) {
    for (int which = 0; which < 2; ++which)
      restore_where(d, it->second.first_child + uint32_t(which), refined_half(expect, it->second.edge, which),
                    refined_half(value, it->second.edge, which), dry, need);
    return;
  }
  if (!(entries_[f] == expect)) return;
  if (dry) {
    if (need) *need = value.patch;
    return;
  }
  set_entry(d, f, value);
}

// ---------------------------------------------------------------------------------------------
// Symmetry: the stroke, then its mirror image, in one delta.

// The reflection across the plane of `axis` ('x', 'y', 'z') through the bounding box's centre.
glm::mat4 Document::mirror_matrix(char mirror) {
  if (!mirror_centre_) {
    // Over the vertices faces use (a file's stray vertices do not move the plane), as a client
    // computes it from the mesh it draws.
    glm::vec3 lo(std::numeric_limits<float>::max()), hi(-std::numeric_limits<float>::max());
    for (const glm::uvec3& f : mesh_.faces)
      for (int k = 0; k < 3; ++k) lo = glm::min(lo, mesh_.positions[f[k]]), hi = glm::max(hi, mesh_.positions[f[k]]);
    if (mesh_.faces.empty()) lo = hi = glm::vec3(0.0f);
    mirror_centre_ = (lo + hi) * 0.5f;
  }
  const int axis = mirror == 'x' ? 0 : mirror == 'y' ? 1 : 2;
  glm::mat4 S(1.0f);
  S[axis][axis] = -1.0f;
  S[3][axis] = 2.0f * (*mirror_centre_)[axis];
  return S;
}

namespace {
// A face an operation changed twice (an operation and its mirror image): one change, from what
// it held before to what it holds now.
void fold_face_changes(Delta& d) {
  std::unordered_map<uint32_t, size_t> at;
  std::vector<FaceChange> folded;
  folded.reserve(d.faces.size());
  for (const FaceChange& c : d.faces) {
    auto [it, fresh] = at.try_emplace(c.face, folded.size());
    if (fresh) folded.push_back(c);
    else folded[it->second].after = c.after;
  }
  d.faces = std::move(folded);
}
}  // namespace

std::optional<OpError> Document::apply_mirrored_fill(const FillOp& op, Delta& d) {
  // The fill, then the same fill clicked in the mirrored world's camera (the mirror image of the
  // point). A mirror image the first fill already reached (a region that crosses the plane) is
  // not filled again: it would flood whatever touches the new colour.
  FillOp plain = op;
  plain.mirror = 0;
  FillOp image = plain;
  image.camera.view = op.camera.view * mirror_matrix(op.mirror);
  const std::optional<Rgba8> mirrored_before = pick_color(image.camera, image.point);
  std::optional<OpError> first = apply_fill(plain, d);
  if (first && first->code != "off_model") return first;
  if (!first && mirrored_before && pick_color(image.camera, image.point) != mirrored_before) {
    fold_face_changes(d);
    return std::nullopt;
  }
  std::optional<OpError> second = apply_fill(image, d);
  if (first && second) return first;
  fold_face_changes(d);
  return std::nullopt;
}

std::optional<OpError> Document::apply_mirrored(const StrokeOp& op, Delta& d) {
  // The mirror image of a stroke is the same stroke drawn in the camera of the mirrored world:
  // view' = view * S, S the reflection across the plane through the bounding box's centre.
  const glm::mat4 S = mirror_matrix(op.mirror);
  StrokeOp plain = op;
  plain.mirror = 0;
  std::optional<OpError> first = apply_stroke(plain, d);
  if (first && first->code != "off_model") return first;  // refused as it stands: nothing changed
  StrokeOp image = plain;
  image.camera.view = op.camera.view * S;
  if (image.gesture) image.gesture |= kMirrorGesture;  // its own walk and compositing
  std::optional<OpError> second = apply_stroke(image, d);
  if (first && second) return first;
  // The stroke and its mirror image are one gesture for undo: the seq of the first piece either
  // of them painted (one of them may have missed the model at first).
  if (plain.gesture) {
    auto a = gestures_.find(plain.gesture), b = gestures_.find(image.gesture);
    uint64_t g = 0;
    for (auto it : {a, b})
      if (it != gestures_.end()) g = g ? std::min(g, it->second.first_seq) : it->second.first_seq;
    for (auto it : {a, b})
      if (it != gestures_.end()) it->second.first_seq = g;
    if (g) d.gesture = g;
  }
  fold_face_changes(d);
  return std::nullopt;
}

namespace {
// Painting in place (DocumentOptions::paint_in_place): a face keeps its texels while its patch
// samples it at least one texel per pixel here and at most this many times the texels its
// detail needs (more would hold surplus the detail rule does not ask for: re-projection sheds it).
constexpr double kInPlaceSurplus = 2.0;
// Only faces whose detail asks for at least this many texels per square pixel here (twice the
// stroke's own density along each axis): finer detail than the stroke paints, which
// re-projection would have to resample at that density. Others are re-projected at the
// stroke's density, where they share boxes and gutters with their neighbours.
constexpr double kInPlaceDetail = 4.0;
// Re-projection's gutter: a neighbour whose detail asks for more than this many times the
// patch's density along either of its axes is not drawn into it (see `finer` in step 2c).
constexpr float kFinerNeighbour = 2.0f;

// The projective map from a face's texels in its patch (texel units; centres at i + 0.5) to the
// screen of a camera that sees it as `st`: (u q, v q, q) and (x w, y w, w) are both linear over
// the face, so texel (x, y, 1) -> screen (homogeneous) is one 3x3 matrix, S U^-1.
bool texel_to_screen(const FaceEntry& e, glm::vec2 size, const ScreenTri& st, glm::dmat3& H) {
  glm::dmat3 U(1.0), S(1.0);
  for (int k = 0; k < 3; ++k) {
    if (!(e.q[k] > 0.0f) || !(st.w[k] > 0.0f)) return false;
    const glm::dvec2 t = glm::dvec2(e.uv[k]) * glm::dvec2(size);
    U[k] = glm::dvec3(t * double(e.q[k]), double(e.q[k]));
    S[k] = glm::dvec3(glm::dvec2(st.s[k]) * double(st.w[k]), double(st.w[k]));
  }
  const double det = glm::determinant(U);
  if (!std::isfinite(det) || std::abs(det) < 1e-12) return false;
  H = S * glm::inverse(U);
  return true;
}

// How the texels stretch under the face on the screen: over its corners, the least and the
// most texels per pixel along any direction, and the most texels per square pixel.
struct Stretch {
  double least = 1e30, most = 0, area = 0;
};
bool texel_stretch(const glm::dmat3& H, const ScreenTri& st, Stretch& out) {
  const glm::dmat3 T = glm::inverse(H);  // screen -> texel
  for (int k = 0; k < 3; ++k) {
    const glm::dvec3 h = T * glm::dvec3(glm::dvec2(st.s[k]), 1.0);
    if (!(h.z > 0.0) || !std::isfinite(h.z)) return false;
    const glm::dvec2 t(h.x / h.z, h.y / h.z);
    const glm::dvec2 jx = (glm::dvec2(T[0].x, T[0].y) - t * T[0].z) / h.z;
    const glm::dvec2 jy = (glm::dvec2(T[1].x, T[1].y) - t * T[1].z) / h.z;
    const double a = glm::dot(jx, jx), b = glm::dot(jx, jy), c = glm::dot(jy, jy);
    const double mid = 0.5 * (a + c), r = std::sqrt(0.25 * (a - c) * (a - c) + b * b);
    out.least = std::min(out.least, std::sqrt(std::max(0.0, mid - r)));
    out.most = std::max(out.most, std::sqrt(mid + r));
    out.area = std::max(out.area, std::abs(jx.x * jy.y - jx.y * jy.x));
  }
  return std::isfinite(out.most) && out.most > 0.0;
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// Stroke (paper 4.1; DESIGN.md steps 1-4).

std::optional<OpError> Document::apply_stroke(const StrokeOp& op, Delta& d) {
  if (std::string why = camera_problem(op.camera); !why.empty()) return OpError{"bad_camera", why};
  if (op.points.empty() || op.points.size() > kMaxStrokePoints)
    return OpError{"bad_value", "a stroke needs 1.." + std::to_string(kMaxStrokePoints) + " points"};
  if (!(op.radius > 0.0f) || op.radius > kMaxRadius)
    return OpError{"bad_value", "radius must be > 0 and <= 4096"};
  if (!(op.opacity >= 0.0f && op.opacity <= 1.0f)) return OpError{"bad_value", "opacity must be in 0..1"};
  for (const glm::vec2& p : op.points)
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) return OpError{"bad_value", "stroke points must be finite"};
  if (!op.pressure.empty() && op.pressure.size() != op.points.size())
    return OpError{"bad_value", "pressure needs one value per point"};
  for (float v : op.pressure)
    if (!(v >= 0.0f && v <= 1.0f)) return OpError{"bad_value", "pressure must be in 0..1"};
  // The brush as painted (pen pressure scales radius and / or opacity per point).
  BrushPiece brush{op.points, op.radius, op.hardness, {}, {}};
  if (!op.pressure.empty()) {
    if (op.pressure_drives & StrokeOp::kPressureSize) brush.rscale = op.pressure;
    if (op.pressure_drives & StrokeOp::kPressureOpacity) brush.oscale = op.pressure;
  }
  // The eraser's base (StrokeOp::erase): the imported look face by face, or one colour.
  const bool erase_flat = op.erase && dunked();
  const bool erase_imported = op.erase && !dunked();

  const Camera& cam = op.camera;
  const glm::mat4 vp = cam.proj * cam.view;
  const std::span<const glm::vec2> line(op.points);
  auto t = Clock::now();

  // 1. Painted faces: walk the adjacency from the seed face(s), keeping faces whose projection
  //    comes within the radius of the stroke, never crossing a boundary edge.
  struct Painted {
    uint32_t face;
    ScreenTri st;
    Detail detail{};
    bool grazing = false;
    bool solid = false;  // wholly under the opaque core: one colour, a 1x1 patch
    int layer = 0;
  };
  std::vector<Painted> painted;
  std::vector<uint32_t> seeds, clipped;  // clipped: faces near the stroke crossing the near or far plane
  bool walk_front = true;  // which side the walk kept (a gesture's later pieces keep it too)
  const float reach = op.radius + 1.0f;  // the brush's anti-aliased rim reaches one pixel out
  glm::vec2 line_lo(1e30f), line_hi(-1e30f);
  for (const glm::vec2& p : op.points) line_lo = glm::min(line_lo, p - reach), line_hi = glm::max(line_hi, p + reach);
  // A later piece of a gesture from the same view continues the surface the gesture is on: its
  // walk starts from what the last piece painted (the faces under the point where that piece
  // ended and this one begins), not from whatever its own first point hits.
  Gesture* gesture = nullptr;
  if (op.gesture) {
    auto it = gestures_.find(op.gesture);
    if (it != gestures_.end() && it->second.user == d.user) gesture = &it->second;
  }
  const bool same_view = gesture && gesture->laser == op.laser && gesture->camera.view == cam.view &&
                         gesture->camera.proj == cam.proj && gesture->camera.width == cam.width &&
                         gesture->camera.height == cam.height;
  const bool continues = same_view && !gesture->faces.empty() && !op.laser && !op.under;
  auto search = [&]() {
    seeds.clear();
    painted.clear();
    clipped.clear();
    std::vector<uint32_t> back_seeds;  // "under": seeds facing away, walked on their own side
    if (continues) {
      // The last piece's faces, or their halves where this piece has refined them (a retired
      // face is no seed; records come in order, so halves of halves follow).
      std::unordered_set<uint32_t> from(gesture->faces.begin(), gesture->faces.end());
      for (const Refinement& r : d.refinements)
        if (from.count(r.face)) from.insert(r.first_child), from.insert(r.first_child + 1);
      for (uint32_t f : from)
        if (f < mesh_.faces.size() && !retired(f)) seeds.push_back(f);
      std::sort(seeds.begin(), seeds.end());  // the walk's order must not depend on the set's
    } else if (op.under) {
      // Everything under the brush: the surface under every sample of the centre line seeds
      // the walk, each on the side it shows (a cup's inside and outside alike).
      std::unordered_set<uint32_t> seen;
      for (const glm::vec2& p : centre_samples(line, op.radius))
        if (auto hit = rays_->first_hit(ray_through(cam, p)))
          if (const uint32_t f = leaf_of(*hit).face; seen.insert(f).second) {
            ScreenTri st;
            const bool front = project_face(mesh_, f, vp, cam.width, cam.height, st)
                                   ? st.front()
                                   : (!options_.refine || clip_facing(mesh_, f, vp));
            (front ? seeds : back_seeds).push_back(f);
          }
      if (seeds.empty()) seeds.swap(back_seeds);
    } else if (!op.laser) {
      // The smart brush starts from the first point of the centre line over the model, sampled
      // along it as "under" does: a quick flick across the model sends only points off it.
      for (const glm::vec2& p : centre_samples(line, op.radius))
        if (auto hit = rays_->first_hit(ray_through(cam, p))) {
          seeds.push_back(leaf_of(*hit).face);
          break;
        }
    } else {
      // Laser: every surface the rays through the stroke's points cross seeds the walk.
      std::unordered_set<uint32_t> seen;
      const size_t step = std::max<size_t>(1, op.points.size() / 256);
      for (size_t i = 0; i < op.points.size(); i += step)
        for (const RayCaster::Hit& h : rays_->all_hits(ray_through(cam, op.points[i])))
          if (const uint32_t f = leaf_of(h).face; seen.insert(f).second) seeds.push_back(f);
    }
    if (seeds.empty()) return;
    // Normal mode keeps faces facing the viewer the way the seed does (front-facing on a closed
    // model; the visible inside of an open one, such as a cup's, works the same way).
    bool seed_front = true;
    if (continues) {
      seed_front = gesture->seed_front;
    } else if (op.under) {
      ScreenTri st;
      seed_front = project_face(mesh_, seeds[0], vp, cam.width, cam.height, st)
                       ? st.front()
                       : (!options_.refine || clip_facing(mesh_, seeds[0], vp));
    } else if (!op.laser) {
      ScreenTri st;
      if (project_face(mesh_, seeds[0], vp, cam.width, cam.height, st)) seed_front = st.front();
      else if (options_.refine) seed_front = clip_facing(mesh_, seeds[0], vp);
    }
    auto walk = [&](const std::vector<uint32_t>& from, bool front) {
      const uint32_t cur = next_stamp();
      std::deque<uint32_t> queue;
      for (uint32_t s : from)
        if (stamp_[s] != cur) stamp_[s] = cur, queue.push_back(s);
      while (!queue.empty()) {
        const uint32_t f = queue.front();
        queue.pop_front();
        ScreenTri st;
        if (!project_face(mesh_, f, vp, cam.width, cam.height, st)) {
          // Reaching behind the eye (or past the far plane): its part inside the view may be
          // under the brush; refinement splits it there.
          glm::vec2 lo, hi;
          if (options_.refine && clipped_box(mesh_, f, vp, cam.width, cam.height, lo, hi) &&
              lo.x <= line_hi.x && hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y &&
              (op.laser || clip_facing(mesh_, f, vp) == front))
            clipped.push_back(f);
          continue;
        }
        if (std::abs(st.area2) < 1e-6f) continue;  // edge-on or degenerate: nothing to paint
        if (!op.laser && st.front() != front) continue;
        if (!triangle_within(st.s, line, reach)) continue;
        if (painted.empty()) walk_front = front;
        painted.push_back({f, st});
        for (int k = 0; k < 3; ++k) {
          const uint32_t n = topology_.neighbour(f, k);
          if (n != kNoFace && stamp_[n] != cur) stamp_[n] = cur, queue.push_back(n);
        }
      }
    };
    walk(seeds, seed_front);
    if (!back_seeds.empty()) walk(back_seeds, !seed_front);
  };
  search();
  if (seeds.empty()) return OpError{"off_model", "the stroke's centre line does not pass over the model"};
  // 1b. Refinement (the paper's future work, "subdividing big faces"): a face much larger on the
  //     screen than the part of it the stroke needs, or one crossing the near or far plane, is
  //     halved (longest edge first) and the search runs again on the halves, until every face
  //     painted is about the stroke's size or the budget is spent. The new patch then covers what
  //     the stroke paints, not the whole face.
  if (options_.refine) {
    size_t budget = options_.refine_budget;
    // The brush's footprint on the screen, px²: the capsule swept along the line.
    double footprint = 3.14159265 * double(reach) * double(reach);
    for (size_t i = 1; i < op.points.size(); ++i)
      footprint += 2.0 * double(reach) * double(glm::length(op.points[i] - op.points[i - 1]));
    for (int round = 0; round < 40; ++round) {
      std::vector<uint32_t> big = clipped;
      for (const Painted& p : painted) {
        // Most faces are small on the screen: too small to need refining at any density.
        const double px = 0.5 * std::abs(double(p.st.area2));
        if (px * double(kMaxDensity) * double(kMaxDensity) <= options_.refine_min_texels) continue;
        // Texels a patch of the face needs at its detail in this view (one per pixel at least).
        glm::vec2 dens(1.0f);
        // The eraser's patch keeps the imported texture's detail too (below).
        const Detail kept = erase_imported ? intersect(entries_[p.face].detail, import_entries_[p.face].detail)
                                           : entries_[p.face].detail;
        if (!kept.empty()) {
          const glm::vec2 sd = screen_density(kept, screen_edges(p.st));
          if (sd.x > 0.0f) dens = glm::clamp(sd, glm::vec2(1.0f), glm::vec2(kMaxDensity));
        }
        const double per_px = double(dens.x) * double(dens.y);
        const double texels = px * per_px;
        if (texels <= options_.refine_min_texels) continue;
        glm::vec2 lo = glm::min(glm::min(p.st.s[0], p.st.s[1]), p.st.s[2]), hi = glm::max(glm::max(p.st.s[0], p.st.s[1]), p.st.s[2]);
        lo = glm::max(lo, line_lo), hi = glm::min(hi, line_hi);
        // What the stroke can paint of it: its part of the stroke's box, and no more than the
        // brush's whole footprint (a capsule along the line).
        const double part = double(std::max(0.0f, hi.x - lo.x)) * double(std::max(0.0f, hi.y - lo.y));
        const double need = std::max(16.0 * 16.0, std::min(part, footprint)) * per_px;
        if (texels > options_.refine_ratio * need) big.push_back(p.face);
      }
      if (big.empty()) break;
      const size_t before = d.refinements.size();
      for (uint32_t f : big)
        if (!retired(f) && !bisect_lepp(f, d, budget, 0)) break;
      if (d.refinements.size() == before) break;
      search();
    }
  }
  if (painted.empty()) return OpError{"off_model", "the stroke does not touch any paintable face"};
  d.times.face_search = ms_since(t);
  t = Clock::now();

  // 2a. Layers: faces whose projections overlap may not share texels (DESIGN.md "Overlap").
  //     Peel by depth at pixel centres: a face joins the current layer only if no other remaining
  //     face is nearer at any pixel it covers.
  {
    std::vector<uint32_t> remaining(painted.size());
    for (uint32_t i = 0; i < remaining.size(); ++i) remaining[i] = i;
    int layer = 0;
    // Scratch kept across operations: a fresh full-view buffer per stroke costs page faults.
    std::vector<int32_t>& owner = layer_owner_;
    std::vector<float>& depth = layer_depth_;
    std::vector<uint8_t> loses(painted.size(), 0);
    while (!remaining.empty()) {
      glm::vec2 lo(1e30f), hi(-1e30f);
      for (uint32_t i : remaining)
        for (const glm::vec2& s : painted[i].st.s) lo = glm::min(lo, s), hi = glm::max(hi, s);
      const int bx0 = std::max(0, int(std::floor(lo.x))), by0 = std::max(0, int(std::floor(lo.y)));
      const int bx1 = std::min(cam.width, int(std::ceil(hi.x))), by1 = std::min(cam.height, int(std::ceil(hi.y)));
      const int bw = std::max(0, bx1 - bx0), bh = std::max(0, by1 - by0);
      if (layer == kMaxLayers - 1 || bw == 0 || bh == 0) {
        for (uint32_t i : remaining) painted[i].layer = layer;
        break;
      }
      owner.assign(size_t(bw) * size_t(bh), -1);
      depth.assign(size_t(bw) * size_t(bh), 0.0f);
      for (uint32_t i : remaining) loses[i] = 0;
      for (uint32_t i : remaining) {
        const ScreenTri& st = painted[i].st;
        const glm::vec2 tlo = glm::min(glm::min(st.s[0], st.s[1]), st.s[2]);
        const glm::vec2 thi = glm::max(glm::max(st.s[0], st.s[1]), st.s[2]);
        const int x0 = std::max(bx0, int(std::floor(tlo.x))), x1 = std::min(bx1 - 1, int(std::ceil(thi.x)));
        const int y0 = std::max(by0, int(std::floor(tlo.y))), y1 = std::min(by1 - 1, int(std::ceil(thi.y)));
        const float inv_area = 1.0f / st.area2;
        for (int y = y0; y <= y1; ++y)
          for (int x = x0; x <= x1; ++x) {
            const glm::vec2 p(float(x) + 0.5f, float(y) + 0.5f);
            auto edge = [&](int a, int b) {
              const glm::vec2 u = st.s[b] - st.s[a], v = p - st.s[a];
              return (u.x * v.y - u.y * v.x) * inv_area;
            };
            const float b0 = edge(1, 2), b1 = edge(2, 0), b2 = edge(0, 1);
            if (b0 < 0 || b1 < 0 || b2 < 0) continue;
            // View depth at the pixel: 1/w interpolates linearly on the screen.
            const float w = 1.0f / (b0 / st.w[0] + b1 / st.w[1] + b2 / st.w[2]);
            const size_t k = size_t(y - by0) * size_t(bw) + size_t(x - bx0);
            if (owner[k] < 0) {
              owner[k] = int32_t(i), depth[k] = w;
            } else if (w < depth[k] * (1.0f - 1e-3f)) {
              loses[uint32_t(owner[k])] = 1;
              owner[k] = int32_t(i), depth[k] = w;
            } else if (w > depth[k] * (1.0f + 1e-3f)) {
              loses[i] = 1;
            }
          }
      }
      std::vector<uint32_t> next;
      bool progress = false;
      for (uint32_t i : remaining) {
        if (loses[i]) next.push_back(i);
        else painted[i].layer = layer, progress = true;
      }
      if (!progress) {  // faces that interpenetrate: give one its own layer and go on
        painted[next.front()].layer = layer;
        next.erase(next.begin());
      }
      remaining.swap(next);
      ++layer;
    }
  }

  // 2b. Density (detail.h): each face's detail requirement is raised by what this stroke paints
  //     on it (one texel per pixel; nothing for a face wholly under the opaque core, which is one
  //     colour afterwards, and nothing at opacity 0), and a new patch samples each face at least
  //     as densely as that requirement asks, along screen x and y. The requirement, not the
  //     density a patch happened to get, is what later patches must keep, so nothing compounds.
  //     Faces of very different density go to different patches (by power of two).
  // The opaque core: full coverage (inside the hardness falloff and the anti-aliased edge).
  // With pen pressure the radius and opacity vary along the stroke: no face is taken as solid.
  const float core = op.pressure.empty() ? std::min(op.radius - 1.0f, op.hardness * op.radius) : 0.0f;
  for (Painted& p : painted) {
    const glm::mat2 S = screen_edges(p.st);
    Detail k = entries_[p.face].detail;
    if (op.opacity > 0.0f) {
      if (op.opacity >= 1.0f && core > 0.0f && inside_core(p.st, line, core)) {
        // One colour afterwards; the eraser's face is its imported entry again, at its density.
        k = erase_imported ? import_entries_[p.face].detail : Detail{}, p.solid = true;
      } else {
        k = intersect(k, metric_of(S));
        // Erased texels show the imported texture: its density counts as painted there.
        if (erase_imported) k = intersect(k, import_entries_[p.face].detail);
      }
    }
    p.detail = k;
    p.grazing = grazing(p.st);
  }
  // Each patch is a box in a frame of its own: rotated on the screen to whichever of a few
  // angles needs the fewest texels (a diagonal sliver, or faces foreshortened along a diagonal,
  // would waste most of a screen-aligned box), then sampled along the frame's axes at the least
  // density that keeps every member's detail (screen_density in that frame), never below one
  // texel per pixel (the brush's own detail) and at most kMaxDensity.
  auto member_density = [&](const Painted& p, const glm::mat2& R) {
    if (p.grazing || p.detail.empty()) return glm::vec2(1.0f);
    const glm::vec2 dens = screen_density(p.detail, R * screen_edges(p.st));
    if (dens.x < 0.0f) return glm::vec2(1.0f);
    return glm::clamp(dens, glm::vec2(1.0f), glm::vec2(kMaxDensity));
  };
  // 2b'. Painting in place (DocumentOptions::paint_in_place): a face whose patch already samples
  //      it densely enough in this view (at least one texel per pixel in every direction, so
  //      the brush keeps its detail) and not wastefully (at most kInPlaceSurplus times the
  //      texels its detail needs) keeps its own texels: they are copied, exactly, into the
  //      stroke's new patch and the brush is drawn on them through the face's own mapping (step
  //      3). Nothing is resampled, so detail painted closer survives any number of later strokes
  //      over it; copying costs a fraction of rendering and resampling. The other faces are
  //      re-projected. The eraser of an imported texture re-renders its base, so it is always
  //      re-projected.
  const int max_size = options_.max_patch_size;
  auto keeps_own_texels = [&](const Painted& p) {
    if (p.grazing || p.solid) return false;
    const FaceEntry& e = entries_[p.face];
    const auto it = patches_.find(e.patch);
    if (it == patches_.end() || !it->second) return false;
    const Image& im = it->second->image;
    if (size_t(im.width) * size_t(im.height) <= 1) return false;  // one colour: nothing to keep
    const glm::vec2 size(float(im.width), float(im.height));
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (const glm::vec2& uv : e.uv) lo = glm::min(lo, uv * size), hi = glm::max(hi, uv * size);
    if (hi.x - lo.x > float(max_size / 2) || hi.y - lo.y > float(max_size / 2)) return false;
    glm::dmat3 H;
    Stretch sg;
    if (!texel_to_screen(e, size, p.st, H) || !texel_stretch(H, p.st, sg)) return false;
    const glm::vec2 need = member_density(p, glm::mat2(1.0f));
    const double needed = double(need.x) * double(need.y);
    return needed >= kInPlaceDetail && sg.least >= 0.999 && sg.area <= kInPlaceSurplus * needed;
  };
  std::vector<Painted> in_place;
  if (options_.paint_in_place && !erase_imported) {
    std::vector<Painted> rest;
    rest.reserve(painted.size());
    for (Painted& p : painted) (keeps_own_texels(p) ? in_place : rest).push_back(std::move(p));
    painted.swap(rest);
  }
  const float gutter = float(options_.gutter);
  struct Framed {
    PatchFrame frame;
    glm::vec2 s{1.0f};
    double texels = 0;
  };
  // dens (indexed like painted), when given, holds each member's density in this frame already.
  auto frame_at = [&](const std::vector<uint32_t>& members, float angle, const glm::vec2* dens = nullptr) {
    Framed f;
    f.frame.ax = {std::cos(angle), std::sin(angle)};
    const glm::vec2 ay = f.frame.ay();
    const glm::mat2 R(f.frame.ax.x, ay.x, f.frame.ax.y, ay.y);  // rows ax, ay
    glm::vec2 lo(1e30f), hi(-1e30f);
    for (uint32_t i : members) {
      for (const glm::vec2& c : painted[i].st.s) {
        const glm::vec2 u = R * c;
        lo = glm::min(lo, u), hi = glm::max(hi, u);
      }
      f.s = glm::max(f.s, dens ? dens[i] : member_density(painted[i], R));
    }
    // Densities in steps of 1/8 and boxes on the lattice of texel centres (k + 1/2) / s of
    // their frame: patches of the same density from the same camera and frame angle share one
    // texel grid, so re-projecting a patch from the camera it was made from copies its texels
    // instead of resampling them (repeated strokes from one view lose nothing).
    f.s = glm::ceil(f.s * 8.0f - 1e-3f) / 8.0f;
    const glm::vec2 pad = gutter / f.s;
    f.frame.x0 = std::floor((lo.x - pad.x) * f.s.x) / f.s.x, f.frame.y0 = std::floor((lo.y - pad.y) * f.s.y) / f.s.y;
    f.frame.x1 = std::ceil((hi.x + pad.x) * f.s.x) / f.s.x, f.frame.y1 = std::ceil((hi.y + pad.y) * f.s.y) / f.s.y;
    f.texels = double(f.frame.x1 - f.frame.x0) * f.s.x * double(f.frame.y1 - f.frame.y0) * f.s.y;
    return f;
  };
  auto best_frame = [&](const std::vector<uint32_t>& members) {
    Framed best = frame_at(members, 0.0f);
    std::vector<float> angles;
    if (members.size() <= 16) {
      for (int k = 1; k < 12; ++k) angles.push_back(float(k) * 3.14159265f / 24.0f);
      for (uint32_t i : members) {  // along the faces' own edges
        const ScreenTri& st = painted[i].st;
        for (int k = 0; k < 3 && members.size() <= 4; ++k) {
          const glm::vec2 e = st.s[(k + 1) % 3] - st.s[k];
          angles.push_back(std::atan2(e.y, e.x));
        }
      }
    } else {
      // Many faces: the stroke's own direction (principal axis of the face centres) and the
      // diagonals; the box of a curve of small faces follows the curve, not the faces.
      glm::vec2 mean(0.0f);
      for (uint32_t i : members) mean += (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f;
      mean /= float(members.size());
      float sxx = 0, sxy = 0, syy = 0;
      for (uint32_t i : members) {
        const glm::vec2 c = (painted[i].st.s[0] + painted[i].st.s[1] + painted[i].st.s[2]) / 3.0f - mean;
        sxx += c.x * c.x, sxy += c.x * c.y, syy += c.y * c.y;
      }
      const float axis = 0.5f * std::atan2(2.0f * sxy, sxx - syy);
      angles = {axis, 3.14159265f / 4.0f, -3.14159265f / 4.0f};
    }
    for (float ang : angles) {
      Framed f = frame_at(members, ang);
      // A rotated frame resamples the pixel grid: take it only for a real saving.
      if (f.texels < 0.85 * best.texels) best = f;
    }
    return best;
  };
  // What a patch costs: its texels, plus a fixed price for being one more patch (one more render,
  // readback, PNG, upload and atlas slot; on llvmpipe a small render costs what ~2k texels do).
  constexpr double kPatchCost = 1024.0;
  auto cost = [&](const Framed& f) { return f.texels + kPatchCost; };
  // Boxes: a group's faces are split into the boxes that cost least in all, by the cheapest
  // tree of halvings (each box halved across its longer side, recursively, and a box kept whole
  // wherever that costs less than the best of its halves), evaluated in the group's frame. A box
  // over the size limit is always halved (rather than lowering the density). Every node of the
  // tree is evaluated, not only while halving pays at once: a few dense faces scattered along a
  // stroke (faces seen edge-on here that were painted face-on, closer) end in small boxes of
  // their own instead of setting the density of one box over the whole stroke (that was a
  // 2055 x 864 patch at 16 texels a pixel for 30 such faces late in a long session).
  struct BoxSplit {
    double cost = 0;
    std::vector<std::vector<uint32_t>> leaves;
  };
  std::vector<glm::vec2> dens(painted.size());
  auto partition = [&](const std::vector<uint32_t>& members, float angle) {
    PatchFrame probe;
    probe.ax = {std::cos(angle), std::sin(angle)};
    const glm::vec2 ay = probe.ay();
    const glm::mat2 R(probe.ax.x, ay.x, probe.ax.y, ay.y);
    for (uint32_t i : members) dens[i] = member_density(painted[i], R);
    BoxSplit out;
    auto node = [&](auto&& self, std::vector<uint32_t> m, int depth) -> double {
      const Framed f = frame_at(m, angle, dens.data());
      const float bw = f.frame.x1 - f.frame.x0, bh = f.frame.y1 - f.frame.y0;
      float face_area = 0;
      for (uint32_t i : m) face_area += std::abs(painted[i].st.area2) * 0.5f;
      const bool too_big = bw * f.s.x > float(max_size) || bh * f.s.y > float(max_size);
      const bool wasteful = bw * bh > kMaxBoxWaste * face_area;
      // Halves cost at least two patches' fixed price: a box cheaper than that stays whole.
      if (m.size() <= 1 || (!too_big && (!wasteful || cost(f) <= 2.0 * kPatchCost)) || depth >= 32) {
        out.leaves.push_back(std::move(m));
        return cost(f);
      }
      const glm::vec2 axis = bw >= bh ? f.frame.ax : f.frame.ay();
      auto key = [&](uint32_t i) {
        const ScreenTri& st = painted[i].st;
        return glm::dot(st.s[0] + st.s[1] + st.s[2], axis);
      };
      std::sort(m.begin(), m.end(), [&](uint32_t x, uint32_t y) { return key(x) < key(y); });
      const size_t at = out.leaves.size(), half = m.size() / 2;
      const double halves = self(self, std::vector<uint32_t>(m.begin(), m.begin() + ptrdiff_t(half)), depth + 1) +
                            self(self, std::vector<uint32_t>(m.begin() + ptrdiff_t(half), m.end()), depth + 1);
      if (too_big || halves < cost(f)) return halves;
      out.leaves.resize(at);  // whole is cheaper: drop what the halves added
      out.leaves.push_back(std::move(m));
      return cost(f);
    };
    out.cost = node(node, members, 0);
    return out;
  };
  auto angle_of = [](const Framed& f) { return std::atan2(f.frame.ax.y, f.frame.ax.x); };
  struct Group {
    std::vector<uint32_t> members;  // indices into painted
    float angle = 0;
    BoxSplit split;
  };
  auto make_group = [&](std::vector<uint32_t> members) {
    Group g;
    g.members = std::move(members);
    g.angle = angle_of(best_frame(g.members));
    g.split = partition(g.members, g.angle);
    return g;
  };
  // Layers first (faces that overlap on screen never share a patch), then density levels in
  // half powers of two (a patch samples all its faces at its densest member's density, so a
  // coarser member pays at most sqrt(2) per axis); neighbouring levels merge back together
  // whenever their boxes together cost less than apart.
  std::map<std::pair<int, int>, std::vector<uint32_t>> by_key;
  for (uint32_t i = 0; i < painted.size(); ++i) {
    if (painted[i].solid) continue;  // no texels of its own (below)
    const glm::vec2 d0 = member_density(painted[i], glm::mat2(1.0f));
    const int level = int(std::ceil(2.0f * std::log2(std::max(d0.x, d0.y)) - 1e-4f));
    by_key[{painted[i].layer, level}].push_back(i);
  }
  std::vector<std::pair<int, Group>> row;  // (layer, group) in key order
  for (auto& [key, members] : by_key) row.emplace_back(key.first, make_group(std::move(members)));
  // The leftmost pair that pays merges first; pairs left of it were weighed already and stay as
  // they are, so only the merged group's left neighbour is weighed again.
  for (size_t i = 0; i + 1 < row.size();) {
    if (row[i].first != row[i + 1].first) {
      ++i;
      continue;
    }
    std::vector<uint32_t> both = row[i].second.members;
    both.insert(both.end(), row[i + 1].second.members.begin(), row[i + 1].second.members.end());
    Group g = make_group(std::move(both));
    if (g.split.cost < row[i].second.split.cost + row[i + 1].second.split.cost) {
      row[i].second = std::move(g);
      row.erase(row.begin() + ptrdiff_t(i) + 1);
      if (i > 0) --i;
    } else {
      ++i;
    }
  }
  // Each box then takes whichever frame angle needs the fewest texels for its own faces.
  struct Planned {
    std::vector<uint32_t> members;
    PatchFrame frame;
  };
  std::vector<Planned> plans;
  for (auto& [layer, g] : row)
    for (std::vector<uint32_t>& leaf : g.split.leaves) {
      Framed f = frame_at(leaf, g.angle);
      const Framed b = best_frame(leaf);
      auto fits = [&](const Framed& x) {
        return (x.frame.x1 - x.frame.x0) * x.s.x <= float(max_size) && (x.frame.y1 - x.frame.y0) * x.s.y <= float(max_size);
      };
      if (cost(b) < cost(f) && fits(b)) f = b;
      PatchFrame fr = f.frame;
      // A single face larger than the limit keeps the limit (it cannot be split without re-meshing).
      fr.width = std::clamp(int(std::lround((fr.x1 - fr.x0) * f.s.x)), 1, max_size);
      fr.height = std::clamp(int(std::lround((fr.y1 - fr.y0) * f.s.y)), 1, max_size);
      plans.push_back({std::move(leaf), fr});
    }
  d.times.patch_allocation = ms_since(t);

  // A neighbour across a seam of one texture (the same patch, other UVs along the shared edge:
  // an imported texture's island border) shows other texels there: in the gutter they would
  // bleed into the face's edge pixels, which showed the face's own island before. Such gutters
  // are dilated from the face's own texels.
  auto uv_seam = [&](uint32_t f, int k, uint32_t n) {
    const FaceEntry& a = entries_[f];
    const FaceEntry& b = entries_[n];
    if (a.patch != b.patch) return false;
    const glm::uvec3& wf = topology_.welded_face(f);
    const glm::uvec3& wn = topology_.welded_face(n);
    for (int c : {k, (k + 1) % 3}) {
      int m = -1;
      for (int j = 0; j < 3; ++j)
        if (wn[j] == wf[c]) m = j;
      if (m < 0) return true;
      if (glm::any(glm::greaterThan(glm::abs(a.uv[size_t(c)] - b.uv[size_t(m)]), glm::vec2(1e-5f))))
        return true;
    }
    return false;
  };

  // 2c. Re-projection: render what the faces look like now, unlit, from the stroke's camera into
  //     each patch (paper 4.1 "bright light rendering"), with one ring of neighbours underneath
  //     so that the gutter holds real colour.
  double brush_ms = 0;
  t = Clock::now();
  std::vector<RenderRequest> reqs(plans.size());
  // The eraser renders the same boxes a second time from the faces' imported entries.
  std::vector<RenderRequest> base_reqs(erase_imported ? plans.size() : 0);
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const Planned& plan = plans[pi];
    const PatchFrame& fr = plan.frame;
    const glm::mat4 M = frame_projection(fr, cam.width, cam.height);
    RenderRequest& req = reqs[pi];
    req.view = cam.view;
    req.proj = M * cam.proj;
    req.width = fr.width;
    req.height = fr.height;
    req.depth_test = false;
    req.resample = true;
    std::unordered_map<PatchId, size_t> ring_batch, face_batch, base_ring_batch, base_face_batch;
    std::vector<RenderBatch> ring, own, base_ring, base_own;
    auto add_entry = [&](std::unordered_map<PatchId, size_t>& idx, std::vector<RenderBatch>& list, uint32_t f,
                         const FaceEntry& e) {
      auto [it, fresh] = idx.try_emplace(e.patch, list.size());
      if (fresh) list.push_back({patches_.at(e.patch), {}});
      append_corners(list[it->second].corners, mesh_, f, e);
    };
    // A face (or, ring = true, a neighbour for the gutter), from its entry now and, for the
    // eraser, from its imported entry.
    auto add = [&](bool is_ring, uint32_t f) {
      add_entry(is_ring ? ring_batch : face_batch, is_ring ? ring : own, f, entries_[f]);
      if (erase_imported)
        add_entry(is_ring ? base_ring_batch : base_face_batch, is_ring ? base_ring : base_own, f, import_entries_[f]);
    };
    const uint32_t ring_stamp = next_stamp();
    for (uint32_t i : plan.members) stamp_[painted[i].face] = ring_stamp;
    const glm::vec2 fay = fr.ay();
    const glm::mat2 R(fr.ax.x, fay.x, fr.ax.y, fay.y);  // rows ax, ay: screen -> this frame
    // A neighbour whose detail is finer than this patch samples (a thin line painted close up,
    // beside faces painted from far away) would be averaged into the gutter's coarse texels,
    // and the face's filtering would pull that average over its own edge: a faded copy of the
    // detail, a texel wide, beside it (and compounding with every re-projection from a new
    // view). Such gutters are dilated from the face's own texels too.
    auto finer = [&](uint32_t n, const ScreenTri& st) {
      const Detail& k = entries_[n].detail;
      if (k.empty()) return false;
      const glm::vec2 need = screen_density(k, R * screen_edges(st));
      return need.x > kFinerNeighbour * fr.sx() || need.y > kFinerNeighbour * fr.sy();
    };
    for (uint32_t i : plan.members) {
      const uint32_t f = painted[i].face;
      add(false, f);
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.raw_neighbour(f, k);
        if (n == kNoFace || stamp_[n] == ring_stamp) continue;
        stamp_[n] = ring_stamp;
        // A neighbour turned the other way (across a silhouette) would put the far side's colour
        // into the gutter, and the face's silhouette pixels would change where nothing was
        // painted: such gutters are dilated from the face's own texels instead.
        ScreenTri st;
        if (project_face(mesh_, n, vp, cam.width, cam.height, st) && st.front() == painted[i].st.front() &&
            !uv_seam(f, k, n) && !finer(n, st))
          add(true, n);
      }
    }
    if (erase_imported) {
      RenderRequest& br = base_reqs[pi];
      br = req;
      br.underlay = base_ring.size();
      br.batches = std::move(base_ring);
      for (RenderBatch& b : base_own) br.batches.push_back(std::move(b));
    }
    req.underlay = ring.size();
    req.batches = std::move(ring);
    for (RenderBatch& b : own) req.batches.push_back(std::move(b));
  }
  std::vector<Image> images = renderer_->render_all(reqs);
  for (Image& im : images) dilate_uncovered(im, 4);
  std::vector<Image> base_images;
  if (erase_imported) {
    base_images = renderer_->render_all(base_reqs);
    for (Image& im : base_images) dilate_uncovered(im, 4);
  }
  d.times.reprojection = ms_since(t);

  // 3. The stroke, drawn with an ordinary anti-aliased 2D brush into every new patch.
  t = Clock::now();
  // A gesture composites once: the earlier pieces from this view in the same colour and opacity.
  // Only pieces that come near this one matter (a long drag has many).
  std::vector<PriorPiece> prior;
  if (same_view && gesture->color == op.color && gesture->opacity == op.opacity && gesture->erase == op.erase)
    for (const PriorPiece& pp : gesture->pieces) {  // (pieces of another hardness composite as theirs)
      glm::vec2 lo(1e30f), hi(-1e30f);
      for (const glm::vec2& q : pp.points) lo = glm::min(lo, q - pp.radius - 1.0f), hi = glm::max(hi, q + pp.radius + 1.0f);
      if (lo.x <= line_hi.x && hi.x >= line_lo.x && lo.y <= line_hi.y && hi.y >= line_lo.y) prior.push_back(pp);
    }
  const Rgba8 paint_colour = erase_flat ? base_color() : op.color;
  for (size_t pi = 0; pi < plans.size(); ++pi)
    paint_capsule(images[pi], plans[pi].frame, brush, paint_colour, op.opacity, prior,
                  erase_imported ? &base_images[pi] : nullptr);
  // The faces painted in place: their texels (with a gutter of the margin their filtering
  // reads) copied from their patches into new patches, in boxes that never mix pieces (faces
  // of one patch joined across edges along which the patch is continuous: the same UVs on both
  // sides, and no fold: both faces wound the same way in texel space); then the brush, texel by
  // texel, through each face's mapping to the screen. Two pieces may share texels (an imported
  // texture that maps mirrored parts onto the same texels): each is painted on a copy of its own.
  std::vector<std::pair<uint32_t, FaceEntry>> kept_entries;
  if (!in_place.empty()) {
    const int m = std::max(2, options_.gutter);
    std::unordered_map<uint32_t, size_t> which;  // face -> index in in_place
    std::unordered_map<uint32_t, uint32_t> parent;
    for (size_t i = 0; i < in_place.size(); ++i) which[in_place[i].face] = i, parent[in_place[i].face] = in_place[i].face;
    // A mirrored texture maps the two halves of a symmetric part onto the same texels, wound
    // opposite ways: such neighbours are different pieces (each painted on its own copy).
    auto uv_winding = [](const FaceEntry& e) {
      const glm::vec2 a = e.uv[1] - e.uv[0], b = e.uv[2] - e.uv[0];
      return a.x * b.y - a.y * b.x;
    };
    auto root = [&](uint32_t f) {
      while (parent[f] != f) f = parent[f] = parent[parent[f]];
      return f;
    };
    for (const Painted& p : in_place)
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology_.raw_neighbour(p.face, k);
        if (n == kNoFace || !parent.count(n) || entries_[n].patch != entries_[p.face].patch || uv_seam(p.face, k, n) ||
            (uv_winding(entries_[n]) > 0.0f) != (uv_winding(entries_[p.face]) > 0.0f))
          continue;
        const uint32_t ra = root(p.face), rb = root(n);
        if (ra != rb) parent[std::max(ra, rb)] = std::min(ra, rb);  // the smallest face is the root
      }
    // Within a piece, each face's own box, merged with another where the union costs no more
    // texels than the two apart (as repacking does; a piece's bounding box can be mostly waste:
    // a strip of faces along a curved stroke). A large piece takes its bounding box.
    std::map<uint32_t, std::vector<TexelBox>> by_piece;  // root -> its faces' boxes
    for (const Painted& p : in_place) {
      const FaceEntry& e = entries_[p.face];
      by_piece[root(p.face)].push_back(face_texel_box(e, patches_.at(e.patch)->image, p.face, m));
    }
    std::vector<TexelBox> merged;
    for (auto& [r, boxes] : by_piece) {
      if (boxes.size() > 64) {
        std::unordered_map<uint32_t, size_t> one;
        std::vector<TexelBox> whole;
        for (const TexelBox& b : boxes) grow_piece(whole, one, r, b);
        boxes.swap(whole);
      } else {
        merge_free_boxes(boxes);
      }
      for (TexelBox& b : boxes) merged.push_back(std::move(b));
    }
    // A patch per box, as re-projection makes a patch per plan (one packed image would add its
    // shelves' waste to every copy).
    for (TexelBox& box : merged) {
      std::vector<TexelBox> one{box};
      std::vector<glm::ivec2> at;
      Image img = pack_texel_boxes(one, at);  // the box itself, at (0, 0)
      const glm::vec2 size(float(box.src->width), float(box.src->height));
      const glm::vec2 nsize(float(img.width), float(img.height));
      const glm::vec2 shift(float(-box.x0), float(-box.y0));
      MappedBox mb;
      mb.box = {0, 0, img.width, img.height};
      const size_t first = kept_entries.size();
      for (uint32_t f : box.faces) {
        const Painted& p = in_place[which.at(f)];
        FaceEntry e = entries_[f];
        MappedFace mf;
        for (int k = 0; k < 3; ++k) {
          mf.corner[k] = e.uv[size_t(k)] * size + shift;  // a whole number of texels: exact
          e.uv[size_t(k)] = mf.corner[k] / nsize;
        }
        e.detail = p.detail;
        Stretch sg;  // as when the face was chosen (the copy only moved its texels by whole texels)
        if (texel_to_screen(e, nsize, p.st, mf.to_screen) && texel_stretch(mf.to_screen, p.st, sg)) {
          mf.ramp = float(1.0 / sg.most);
          mb.faces.push_back(mf);
        }
        kept_entries.push_back({f, e});
      }
      paint_mapped(img, std::span<const MappedBox>(&mb, 1), m, brush, paint_colour, op.opacity, prior);
      PatchPtr patch = add_patch(std::move(img));
      d.new_patches.push_back(patch);
      for (size_t k = first; k < kept_entries.size(); ++k) kept_entries[k].second.patch = patch->id;
    }
  }
  brush_ms = ms_since(t);
  d.times.brush = brush_ms;

  // 4. New UVs: each face's projected corners inside its patch's box (v from the top row).
  t = Clock::now();
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const PatchFrame& fr = plans[pi].frame;
    PatchPtr patch = add_patch(std::move(images[pi]));
    d.new_patches.push_back(patch);
    for (uint32_t i : plans[pi].members) {
      const ScreenTri& st = painted[i].st;
      FaceEntry e;
      e.patch = patch->id;
      e.detail = painted[i].detail;
      const float wmax = std::max({st.w[0], st.w[1], st.w[2]});
      for (int k = 0; k < 3; ++k) {
        e.uv[k] = fr.uv(st.s[k]);
        e.q[k] = st.w[k] / wmax;
      }
      set_entry(d, painted[i].face, e);
    }
  }
  for (const auto& [f, e] : kept_entries) set_entry(d, f, e);
  // Faces wholly under the opaque core are the brush colour everywhere: they share one 1x1
  // patch, as a fill's faces do, and hold no texels of the stroke's boxes.
  PatchPtr solid;
  for (const Painted& p : painted) {
    if (!p.solid) continue;
    if (erase_imported) {  // erased whole: the face shows exactly what it showed when imported
      set_entry(d, p.face, import_entries_[p.face]);
      continue;
    }
    if (!solid) {
      solid = add_patch(Image(1, 1, Rgba8{paint_colour.r, paint_colour.g, paint_colour.b, 255}));
      d.new_patches.push_back(solid);
    }
    set_entry(d, p.face, flat_entry(solid->id));
  }
  repack_sources(d);
  if (op.gesture) {
    // What the next piece of this gesture continues from.
    Gesture& g = gesture ? *gesture : gestures_[op.gesture];
    if (!gesture) g.user = d.user, g.first_seq = seq_ + 1;  // this operation's seq (commit follows)
    if (!same_view || g.color != op.color || g.opacity != op.opacity || g.erase != op.erase) g.pieces.clear();
    g.erase = op.erase;
    g.camera = cam;
    g.laser = op.laser;
    g.color = op.color;
    g.opacity = op.opacity;
    g.seed_front = walk_front;
    g.faces.clear();
    for (const Painted& p : painted) g.faces.push_back(p.face);
    for (const Painted& p : in_place) g.faces.push_back(p.face);
    g.pieces.push_back(std::move(brush));
    // A very long drag keeps its last few thousand points for compositing (a drag that crosses
    // itself further back than that composites twice there).
    size_t points = 0;
    for (const PriorPiece& pp : g.pieces) points += pp.points.size();
    while (g.pieces.size() > 1 && points > 8192) points -= g.pieces.front().points.size(), g.pieces.erase(g.pieces.begin());
    d.gesture = g.first_seq;
    if (op.gesture_end) gestures_.erase(op.gesture);
  }
  d.times.uv_update = ms_since(t);
  return std::nullopt;
}

void Document::end_gestures_of(UserId user) {
  for (auto it = gestures_.begin(); it != gestures_.end();)
    it = it->second.user == user ? gestures_.erase(it) : std::next(it);
}

// The operation on top of the stack and, when it is a gesture's piece, every other piece of that
// gesture still on the stack, top first. Pieces need not be consecutive: two tabs of one user
// (one token) are one user, and the other tab's strokes may land between a gesture's pieces
// (PROTOCOL.md §4.1: undo takes the whole gesture); they stay where they are.
std::vector<uint64_t> Document::group_on(const std::vector<uint64_t>& stack) const {
  std::vector<uint64_t> group;
  if (stack.empty()) return group;
  group.push_back(stack.back());
  const uint64_t g = history_[stack.back() - 1].gesture;
  if (g == 0) return group;
  for (size_t i = stack.size() - 1; i-- > 0;)
    if (history_[stack[i] - 1].gesture == g) group.push_back(stack[i]);
  return group;
}

namespace {
// Removes `seq` from a stack, looking from the top (where it nearly always is).
void take_from(std::vector<uint64_t>& stack, uint64_t seq) {
  for (size_t i = stack.size(); i-- > 0;)
    if (stack[i] == seq) {
      stack.erase(stack.begin() + ptrdiff_t(i));
      return;
    }
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// Picking, fill, dunk.

uint32_t Document::pick_face(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return kNoFace;
  auto hit = rays_->first_hit(ray_through(camera, point));
  return hit ? leaf_of(*hit).face : kNoFace;
}

namespace {
// Cells of a w x h grid whose value is `from` and that touch (8-connected) a cell of value 2.
std::vector<uint32_t> touching_filled(const std::vector<uint8_t>& m, int w, int h, uint8_t from) {
  std::vector<uint32_t> out;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      if (m[size_t(y) * size_t(w) + size_t(x)] != from) continue;
      bool next = false;
      for (int dy = -1; dy <= 1 && !next; ++dy)
        for (int dx = -1; dx <= 1 && !next; ++dx) {
          const int xx = x + dx, yy = y + dy;
          next = xx >= 0 && yy >= 0 && xx < w && yy < h && m[size_t(yy) * size_t(w) + size_t(xx)] == 2;
        }
      if (next) out.push_back(uint32_t(y) * uint32_t(w) + uint32_t(x));
    }
  return out;
}

// A colour fill's rim: the unfilled texels of a face's footprint, two rings deep, around the
// filled ones (PROTOCOL.md §4.2). Anti-aliased paint there is a mix of the clicked colour S and
// the paint next to it, so recolouring only the texels of S left a light, stair-stepped line of
// the old colour along every stroke the fill met. Each rim texel P takes the fill F in place of
// its share of S: P + a (F - S), where a is P's position between the most different colour C
// near it (within two texels, in the footprint and unfilled: the stroke's core) and S,
// projected on C..S. Texels with none of S (a = 0: the stroke itself) and texels off the line
// from C to S (a colour of their own) are unchanged. `mask` is the copy's box (0 outside the
// footprint, 1 unfilled, 2 filled), `src` the face's patch, (bx0, by0) the box's corner in it;
// the result goes to `out` at `at`.
void unmix_rim(const std::vector<uint8_t>& mask, int bw, int bh, const Image& src, int bx0, int by0, Rgba8 s,
               Rgba8 f, Image& out, glm::ivec2 at) {
  // Two rings: the first counted as filled while the second is found.
  std::vector<uint8_t> grown = mask;
  std::vector<uint32_t> rim = touching_filled(grown, bw, bh, 1);
  for (uint32_t c : rim) grown[c] = 2;
  const std::vector<uint32_t> second = touching_filled(grown, bw, bh, 1);
  rim.insert(rim.end(), second.begin(), second.end());
  const glm::vec3 S(s.r, s.g, s.b), F(f.r, f.g, f.b);
  auto colour_at = [&](int x, int y) {
    const Rgba8& p = src.at(std::clamp(bx0 + x, 0, src.width - 1), std::clamp(by0 + y, 0, src.height - 1));
    return glm::vec3(p.r, p.g, p.b);
  };
  for (uint32_t c : rim) {
    const int x = int(c % uint32_t(bw)), y = int(c / uint32_t(bw));
    const glm::vec3 P = colour_at(x, y);
    glm::vec3 C = P;
    float far = glm::dot(P - S, P - S);
    for (int dy = -2; dy <= 2; ++dy)
      for (int dx = -2; dx <= 2; ++dx) {
        const int xx = x + dx, yy = y + dy;
        if (xx < 0 || yy < 0 || xx >= bw || yy >= bh || mask[size_t(yy) * size_t(bw) + size_t(xx)] != 1) continue;
        const glm::vec3 q = colour_at(xx, yy);
        if (const float d2 = glm::dot(q - S, q - S); d2 > far) far = d2, C = q;
      }
    const glm::vec3 cs = S - C;
    const float len2 = glm::dot(cs, cs);
    if (len2 < 1.0f) continue;  // nothing near differs from S: not a rim
    const float a = std::clamp(glm::dot(P - C, cs) / len2, 0.0f, 1.0f);
    if (a <= 0.0f) continue;
    // Only a texel on the way from C to S is a mix of the two (a pure colour of its own, green
    // beside black and white, is not a third of white).
    const glm::vec3 off = P - (C + a * cs);
    if (glm::dot(off, off) > 0.04f * len2 + 64.0f) continue;
    const glm::vec3 r = glm::clamp(P + a * (F - S), glm::vec3(0.0f), glm::vec3(255.0f));
    Rgba8& o = out.at(at.x + x, at.y + y);
    o = Rgba8{uint8_t(r.x + 0.5f), uint8_t(r.y + 0.5f), uint8_t(r.z + 0.5f), o.a};
  }
}

// Bilinear, texel centres at half integers, edges clamped (how a view samples a patch).
Rgba8 sample_bilinear(const Image& im, glm::vec2 uv) {
  const float x = uv.x * float(im.width) - 0.5f, y = uv.y * float(im.height) - 0.5f;
  const float fx = std::floor(x), fy = std::floor(y), ax = x - fx, ay = y - fy;
  auto px = [&](int i, int j) { return im.at(std::clamp(i, 0, im.width - 1), std::clamp(j, 0, im.height - 1)); };
  const int i = int(fx), j = int(fy);
  const Rgba8 a = px(i, j), b = px(i + 1, j), c = px(i, j + 1), e = px(i + 1, j + 1);
  auto mix = [&](uint8_t p00, uint8_t p10, uint8_t p01, uint8_t p11) {
    const float top = float(p00) + (float(p10) - float(p00)) * ax, bottom = float(p01) + (float(p11) - float(p01)) * ax;
    return uint8_t(std::clamp(top + (bottom - top) * ay + 0.5f, 0.0f, 255.0f));
  };
  return {mix(a.r, b.r, c.r, e.r), mix(a.g, b.g, c.g, e.g), mix(a.b, b.b, c.b, e.b), 255};
}

Rgba8 sample_nearest(const Patch& p, glm::vec2 uv) {
  const int x = std::clamp(int(std::floor(uv.x * float(p.image.width))), 0, p.image.width - 1);
  const int y = std::clamp(int(std::floor(uv.y * float(p.image.height))), 0, p.image.height - 1);
  return p.image.at(x, y);
}
bool close(Rgba8 a, Rgba8 b, int tol) {
  return std::abs(int(a.r) - int(b.r)) <= tol && std::abs(int(a.g) - int(b.g)) <= tol &&
         std::abs(int(a.b) - int(b.b)) <= tol;
}
}  // namespace

std::optional<Rgba8> Document::pick_color(const Camera& camera, glm::vec2 point) const {
  if (!camera_problem(camera).empty()) return std::nullopt;
  auto hit = rays_->first_hit(ray_through(camera, point));
  if (!hit) return std::nullopt;
  hit = leaf_of(*hit);
  const FaceEntry& e = entries_[hit->face];
  return sample_nearest(*patches_.at(e.patch), e.uv_at(hit->bary));
}

bool Document::face_is_colour(uint32_t f, Rgba8 colour) const {
  const FaceEntry& e = entries_[f];
  const Patch& p = *patches_.at(e.patch);
  const glm::vec2 size(float(p.image.width), float(p.image.height));
  const glm::vec2 t[3] = {e.uv[0] * size, e.uv[1] * size, e.uv[2] * size};
  const glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]), hi = glm::max(glm::max(t[0], t[1]), t[2]);
  const int x0 = std::max(0, int(std::floor(lo.x))), x1 = std::min(p.image.width - 1, int(std::ceil(hi.x)));
  const int y0 = std::max(0, int(std::floor(lo.y))), y1 = std::min(p.image.height - 1, int(std::ceil(hi.y)));
  const float area = (t[1].x - t[0].x) * (t[2].y - t[0].y) - (t[1].y - t[0].y) * (t[2].x - t[0].x);
  bool any = false;
  if (std::abs(area) > 1e-9f) {
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        const glm::vec2 q(float(x) + 0.5f, float(y) + 0.5f);
        auto edge = [&](int a, int b) {
          const glm::vec2 u = t[b] - t[a], v = q - t[a];
          return (u.x * v.y - u.y * v.x) / area;
        };
        if (edge(1, 2) < -1e-4f || edge(2, 0) < -1e-4f || edge(0, 1) < -1e-4f) continue;
        any = true;
        if (!close(p.image.at(x, y), colour, options_.fill_tolerance)) return false;
      }
  }
  // A face smaller than a texel: its centroid's texel decides.
  if (!any) return close(sample_nearest(p, (e.uv[0] + e.uv[1] + e.uv[2]) / 3.0f), colour, options_.fill_tolerance);
  return true;
}

std::optional<OpError> Document::apply_fill(const FillOp& op, Delta& d) {
  if (std::string why = camera_problem(op.camera); !why.empty()) return OpError{"bad_camera", why};
  if (!std::isfinite(op.point.x) || !std::isfinite(op.point.y)) return OpError{"bad_value", "point must be finite"};
  auto hit = rays_->first_hit(ray_through(op.camera, op.point));
  if (!hit) return OpError{"off_model", "nothing of the model under the fill point"};
  hit = leaf_of(*hit);
  const uint32_t seed = hit->face;
  const FaceEntry& se = entries_[seed];
  const Rgba8 clicked = sample_nearest(*patches_.at(se.patch), se.uv_at(hit->bary));

  // Texel-exact (beyond the paper's per-face rule, PROTOCOL.md §4.2): the filled region is the
  // clicked colour's connected texels, within the region bounded by boundary edges, across faces
  // and patches. Each face's footprint is the texels of its patch within 3/4 of a texel of its UV
  // triangle (every texel bilinear filtering reads for a point of the face); the flood runs 4-connected inside a footprint and crosses to a neighbour face
  // along their shared edge (sampled perspective-correctly in both faces' UVs). A face whose
  // whole footprint filled becomes one 1x1 patch of the colour; a face filled in part gets a
  // copy of its texels with the filled ones recoloured (one new patch for all such faces).
  const int tol = options_.fill_tolerance;
  struct FaceFill {
    int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // texel box [x0, x1) x [y0, y1) in its patch
    std::vector<uint8_t> state;          // 0 outside the footprint, 1 unfilled, 2 filled
    size_t footprint = 0, filled = 0;
    bool dirty = false;                  // gained texels since its edges were last swept
    const Patch* patch = nullptr;
    int w() const { return x1 - x0; }
  };
  std::unordered_map<uint32_t, FaceFill> fills;
  auto texel_of = [](const Patch& p, glm::vec2 uv) {
    return glm::ivec2(std::clamp(int(std::floor(uv.x * float(p.image.width))), 0, p.image.width - 1),
                      std::clamp(int(std::floor(uv.y * float(p.image.height))), 0, p.image.height - 1));
  };
  auto fill_of = [&](uint32_t f) -> FaceFill& {
    auto [it, fresh] = fills.try_emplace(f);
    FaceFill& ff = it->second;
    if (!fresh) return ff;
    const FaceEntry& e = entries_[f];
    ff.patch = patches_.at(e.patch).get();
    const Image& im = ff.patch->image;
    const glm::vec2 size(float(im.width), float(im.height));
    const glm::vec2 t[3] = {e.uv[0] * size, e.uv[1] * size, e.uv[2] * size};
    const glm::vec2 lo = glm::min(glm::min(t[0], t[1]), t[2]), hi = glm::max(glm::max(t[0], t[1]), t[2]);
    ff.x0 = std::clamp(int(std::floor(lo.x - 0.5f)), 0, im.width - 1);
    ff.y0 = std::clamp(int(std::floor(lo.y - 0.5f)), 0, im.height - 1);
    ff.x1 = std::clamp(int(std::ceil(hi.x + 0.5f)), ff.x0 + 1, im.width);
    ff.y1 = std::clamp(int(std::ceil(hi.y + 0.5f)), ff.y0 + 1, im.height);
    ff.state.assign(size_t(ff.w()) * size_t(ff.y1 - ff.y0), 0);
    for (int y = ff.y0; y < ff.y1; ++y)
      for (int x = ff.x0; x < ff.x1; ++x) {
        const glm::vec2 c(float(x) + 0.5f, float(y) + 0.5f);
        if (triangle_segment_distance(t, c, c) <= 0.75f)
          ff.state[size_t(y - ff.y0) * size_t(ff.w()) + size_t(x - ff.x0)] = 1, ++ff.footprint;
      }
    if (ff.footprint == 0) {  // smaller than a texel: the texel at its centroid
      const glm::ivec2 c = texel_of(*ff.patch, (e.uv[0] + e.uv[1] + e.uv[2]) / 3.0f);
      ff.state[size_t(c.y - ff.y0) * size_t(ff.w()) + size_t(c.x - ff.x0)] = 1, ff.footprint = 1;
    }
    return ff;
  };
  std::vector<std::pair<uint32_t, uint32_t>> work;  // (face, texel index in its box)
  std::vector<uint32_t> grew;                         // faces that gained texels: sweep their edges
  // Faces on a 1x1 patch are one texel: filled or not, tracked by stamp (no per-face state), so
  // a fill over a large plain region costs what the per-face rule did.
  const uint32_t flat_stamp = next_stamp();
  std::vector<uint32_t> flat_filled;
  auto is_flat = [&](uint32_t f) {
    const Image& im = patches_.at(entries_[f].patch)->image;
    return size_t(im.width) * size_t(im.height) <= 1;
  };
  auto try_fill = [&](uint32_t f, glm::ivec2 texel) {
    if (is_flat(f)) {
      if (stamp_[f] == flat_stamp || !close(patches_.at(entries_[f].patch)->image.pixels[0], clicked, tol)) return;
      stamp_[f] = flat_stamp;
      flat_filled.push_back(f);
      grew.push_back(f);
      return;
    }
    FaceFill& ff = fill_of(f);
    if (texel.x < ff.x0 || texel.y < ff.y0 || texel.x >= ff.x1 || texel.y >= ff.y1) return;
    const uint32_t i = uint32_t(texel.y - ff.y0) * uint32_t(ff.w()) + uint32_t(texel.x - ff.x0);
    if (ff.state[i] != 1 || !close(ff.patch->image.at(texel.x, texel.y), clicked, tol)) return;
    ff.state[i] = 2;
    ++ff.filled;
    if (!ff.dirty) ff.dirty = true, grew.push_back(f);
    work.emplace_back(f, i);
  };
  // The surface point at parameter m along edge (a, b) of face f, as a UV of f (perspective-correct).
  auto edge_uv = [&](uint32_t f, int a, int b, float m) {
    const FaceEntry& e = entries_[f];
    const float wa = (1.0f - m) * e.q[size_t(a)], wb = m * e.q[size_t(b)];
    return (e.uv[size_t(a)] * wa + e.uv[size_t(b)] * wb) / (wa + wb);
  };
  auto edge_texels = [&](uint32_t g, int a, int b) {
    const Image& im = patches_.at(entries_[g].patch)->image;
    const glm::vec2 size(float(im.width), float(im.height));
    return glm::length((entries_[g].uv[size_t(b)] - entries_[g].uv[size_t(a)]) * size);
  };
  auto sweep_edges = [&](uint32_t f) {
    const bool f_flat = is_flat(f);
    const glm::uvec3 wf = topology_.welded_face(f);
    for (int k = 0; k < 3; ++k) {
      const uint32_t n = topology_.neighbour(f, k);
      if (n == kNoFace) continue;
      const bool n_flat = is_flat(n);
      if (n_flat && stamp_[n] == flat_stamp) continue;
      const glm::uvec3 wn = topology_.welded_face(n);
      int na = -1, nb = -1;
      for (int j = 0; j < 3; ++j) {
        if (wn[j] == wf[k]) na = j;
        if (wn[j] == wf[(k + 1) % 3]) nb = j;
      }
      if (na < 0 || nb < 0) continue;
      if (f_flat && n_flat) {
        try_fill(n, {0, 0});
        continue;
      }
      // Enough samples for a texel step in either face.
      const float len = std::max(f_flat ? 0.0f : edge_texels(f, k, (k + 1) % 3), n_flat ? 0.0f : edge_texels(n, na, nb));
      // Samples are even in the surface parameter; under perspective (q) their UV spacing varies
      // by up to the ratio of the corners' q, so take that many more.
      auto q_ratio = [&](uint32_t g, int a, int b) {
        const float qa = entries_[g].q[size_t(a)], qb = entries_[g].q[size_t(b)];
        return std::max(qa, qb) / std::max(1e-6f, std::min(qa, qb));
      };
      const float stretch = std::max(q_ratio(f, k, (k + 1) % 3), q_ratio(n, na, nb));
      const int steps = std::clamp(int(std::ceil(2.0f * len * std::min(stretch, 64.0f))) + 1, 2, 1 << 16);
      const FaceFill* ff = f_flat ? nullptr : &fill_of(f);
      for (int i = 0; i <= steps; ++i) {
        const float m = float(i) / float(steps);
        if (ff) {
          const glm::ivec2 tf = texel_of(*ff->patch, edge_uv(f, k, (k + 1) % 3, m));
          if (tf.x < ff->x0 || tf.y < ff->y0 || tf.x >= ff->x1 || tf.y >= ff->y1) continue;
          if (ff->state[size_t(tf.y - ff->y0) * size_t(ff->w()) + size_t(tf.x - ff->x0)] != 2) continue;
        }
        if (n_flat) {
          try_fill(n, {0, 0});
          break;
        }
        try_fill(n, texel_of(*fill_of(n).patch, edge_uv(n, na, nb, m)));
      }
    }
  };
  const glm::ivec2 clicked_texel = texel_of(*patches_.at(se.patch), se.uv_at(hit->bary));
  if (!is_flat(seed)) {
    // The clicked texel belongs to the face even where it lies just past the footprint's
    // half-texel margin (at a sharp corner).
    FaceFill& ff = fill_of(seed);
    if (clicked_texel.x >= ff.x0 && clicked_texel.y >= ff.y0 && clicked_texel.x < ff.x1 && clicked_texel.y < ff.y1) {
      uint8_t& st = ff.state[size_t(clicked_texel.y - ff.y0) * size_t(ff.w()) + size_t(clicked_texel.x - ff.x0)];
      if (st == 0) st = 1, ++ff.footprint;
    }
  }
  try_fill(seed, clicked_texel);
  while (!work.empty() || !grew.empty()) {
    while (!work.empty()) {
      const auto [f, i] = work.back();
      work.pop_back();
      const FaceFill& ff = fills.at(f);
      const int x = ff.x0 + int(i % uint32_t(ff.w())), y = ff.y0 + int(i / uint32_t(ff.w()));
      try_fill(f, {x + 1, y});
      try_fill(f, {x - 1, y});
      try_fill(f, {x, y + 1});
      try_fill(f, {x, y - 1});
    }
    std::vector<uint32_t> faces;
    faces.swap(grew);
    for (uint32_t f : faces)
      if (auto it = fills.find(f); it != fills.end()) it->second.dirty = false;
    for (uint32_t f : faces) sweep_edges(f);
  }

  // The eraser also takes the stroke's anti-aliased rim: a texel of a face's footprint next to
  // (8-connected) a filled one and not of the clicked colour is filled too, once; painted edges
  // are one texel soft, so no fringe of the old paint is left around the region.
  if (op.erase)
    for (auto& [f, ff] : fills)
      if (ff.filled)
        for (uint32_t i : touching_filled(ff.state, ff.w(), ff.y1 - ff.y0, 1)) ff.state[i] = 2, ++ff.filled;
  // Every new patch is made before any face changes (an allocation that fails leaves the
  // document as it was); partial copies go in patches of at most max_patch_size² texels each.
  std::vector<uint32_t> order = flat_filled, whole;
  for (const auto& [f, ff] : fills)
    if (ff.filled) order.push_back(f);
  std::sort(order.begin(), order.end());
  const int m = std::max(1, options_.gutter);
  std::vector<std::vector<TexelBox>> chunks(1);
  double chunk_texels = 0;
  const double chunk_limit = double(options_.max_patch_size) * double(options_.max_patch_size);
  for (uint32_t f : order) {
    auto fit = fills.find(f);
    if (fit == fills.end() || fit->second.filled == fit->second.footprint) {
      whole.push_back(f);
      continue;
    }
    const FaceFill& ff = fit->second;
    TexelBox b;
    b.src = &ff.patch->image;
    b.x0 = ff.x0 - m, b.y0 = ff.y0 - m, b.x1 = ff.x1 + m, b.y1 = ff.y1 + m;  // edge texels repeat past the image
    b.faces = {f};
    const double texels = double(b.x1 - b.x0) * double(b.y1 - b.y0);
    if (!chunks.back().empty() && chunk_texels + texels > chunk_limit) chunks.emplace_back(), chunk_texels = 0;
    chunk_texels += texels;
    chunks.back().push_back(std::move(b));
  }
  // The eraser (FillOp::erase): the base colour after a dunk, else the imported look: a whole
  // face takes its imported entry back, a part of one the imported texture at each texel.
  const bool erase_imported = op.erase && !dunked();
  const Rgba8 colour = op.erase ? base_color() : Rgba8{op.color.r, op.color.g, op.color.b, 255};
  // What a filled texel (x, y) of face f's current patch becomes: the colour, or for the eraser
  // the imported texture at the centre of that texel on the surface (bilinear). Set up per face.
  auto fill_of_face = [&](uint32_t f) {
    const FaceEntry& e = entries_[f];
    const FaceEntry& be = import_entries_[f];
    const Image& im = patches_.at(e.patch)->image;
    const Image* base = erase_imported ? &patches_.at(be.patch)->image : nullptr;
    const glm::vec2 size(float(im.width), float(im.height));
    const glm::vec2 t0 = e.uv[0] * size, e1 = e.uv[1] * size - t0, e2 = e.uv[2] * size - t0;
    const float den = e1.x * e2.y - e2.x * e1.y;
    return [=, &e, &be](int x, int y) {
      if (!base) return colour;
      if (std::abs(den) < 1e-12f) return sample_bilinear(*base, be.uv[0]);
      const glm::vec2 p = glm::vec2(float(x) + 0.5f, float(y) + 0.5f) - t0;
      const float l1 = (p.x * e2.y - e2.x * p.y) / den, l2 = (e1.x * p.y - p.x * e1.y) / den;
      // Affine in the patch is perspective on the surface (FaceEntry::q): b_k ~ l_k / q_k.
      glm::vec3 b(std::clamp(1.0f - l1 - l2, 0.0f, 1.0f) / e.q[0], std::clamp(l1, 0.0f, 1.0f) / e.q[1],
                  std::clamp(l2, 0.0f, 1.0f) / e.q[2]);
      b /= std::max(1e-12f, b.x + b.y + b.z);
      return sample_bilinear(*base, be.uv_at(b));
    };
  };
  std::vector<std::pair<Image, std::vector<glm::ivec2>>> made;  // per chunk: image, box corners
  for (std::vector<TexelBox>& partial : chunks) {
    if (partial.empty()) continue;
    std::vector<glm::ivec2> at;
    Image img = pack_texel_boxes(partial, at);
    // Recolour each face's filled texels in its copy. Texels just outside the footprint (and the
    // copy's margin) are read only by filtering at the face's edge, by a client's wider
    // minification footprint most: next to filled texels they get the fill too (two rings), or a
    // line of the old colour would show along the face's edges.
    for (size_t i = 0; i < partial.size(); ++i) {
      const uint32_t f = partial[i].faces[0];
      const FaceFill& ff = fills.at(f);
      const auto fill_at = fill_of_face(f);
      const int bx0 = partial[i].x0, by0 = partial[i].y0, bw = partial[i].x1 - bx0, bh = partial[i].y1 - by0;
      std::vector<uint8_t> mask(size_t(bw) * size_t(bh), 0);  // the copy's box: FaceFill::state's values
      for (int y = ff.y0; y < ff.y1; ++y)
        for (int x = ff.x0; x < ff.x1; ++x)
          mask[size_t(y - by0) * size_t(bw) + size_t(x - bx0)] = ff.state[size_t(y - ff.y0) * size_t(ff.w()) + size_t(x - ff.x0)];
      auto paint = [&](uint32_t cell) {
        const int cx = int(cell % uint32_t(bw)), cy = int(cell / uint32_t(bw));
        img.at(at[i].x + cx, at[i].y + cy) = fill_at(bx0 + cx, by0 + cy);
      };
      for (uint32_t cell = 0; cell < mask.size(); ++cell)
        if (mask[cell] == 2) paint(cell);
      if (!op.erase) unmix_rim(mask, bw, bh, ff.patch->image, bx0, by0, clicked, colour, img, at[i]);
      for (int ring = 0; ring < 2; ++ring)
        for (uint32_t cell : touching_filled(mask, bw, bh, 0)) mask[cell] = 2, paint(cell);
    }
    made.emplace_back(std::move(img), std::move(at));
  }
  d.faces.reserve(d.faces.size() + order.size());
  if (!whole.empty() && erase_imported) {
    for (uint32_t f : whole) set_entry(d, f, import_entries_[f]);
  } else if (!whole.empty()) {
    PatchPtr flat = add_patch(Image(1, 1, colour));
    d.new_patches.push_back(flat);
    for (uint32_t f : whole) set_entry(d, f, flat_entry(flat->id));
  }
  size_t ci = 0;
  for (std::vector<TexelBox>& partial : chunks) {
    if (partial.empty()) continue;
    auto& [img, at] = made[ci++];
    PatchPtr np = add_patch(std::move(img));
    d.new_patches.push_back(np);
    remap_to_packed(d, partial, at, *np);
  }
  if (d.faces.empty()) return OpError{"off_model", "nothing of the clicked colour to fill"};
  repack_sources(d);
  return std::nullopt;
}

std::optional<OpError> Document::apply_dunk(const DunkOp& op, Delta& d) {
  // Dunk fill (paper 4.1): every face, an imported texture's included, back to one 1x1 patch.
  const Rgba8 c{op.color.r, op.color.g, op.color.b, 255};
  PatchPtr p = add_patch(Image(1, 1, c));
  d.new_patches.push_back(p);
  d.base_before = base_color_;
  d.base_after = c;
  base_color_ = c;
  const FaceEntry e = flat_entry(p->id);
  d.faces.reserve(entries_.size());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) set_entry(d, f, e);
  return std::nullopt;
}

// ---------------------------------------------------------------------------------------------
// Undo / redo (per user) and boundary edges.

void Document::update_stacks(const Delta& d) {
  auto& undo = undo_[d.user];
  auto& redo = redo_[d.user];
  const std::vector<uint64_t> targets = d.targets.empty() && d.target_seq ? std::vector<uint64_t>{*d.target_seq} : d.targets;
  if (d.op == OpKind::undo) {
    for (uint64_t t : targets) take_from(undo, t), redo.push_back(t);
  } else if (d.op == OpKind::redo) {
    for (uint64_t t : targets) take_from(redo, t), undo.push_back(t);
  } else {
    undo.push_back(d.seq);
    redo.clear();
    if (options_.max_undo_steps && undo.size() > options_.max_undo_steps) undo.erase(undo.begin());
  }
}

std::optional<OpError> Document::replay(const Delta& stored, bool derive_befores) {
  // A delta from before faces carried their detail: each face's detail is what its patch holds
  // (texel metric of its UVs), the old rule's estimate.
  std::optional<Delta> derived;
  if (!stored.detail_stored) {
    derived = stored;
    derived->detail_stored = true;
    auto find = [&](PatchId id) -> const Patch* {
      for (const PatchPtr& p : stored.new_patches)
        if (p && p->id == id) return p.get();
      auto it = patches_.find(id);
      return it == patches_.end() ? nullptr : it->second.get();
    };
    for (FaceChange& c : derived->faces)
      for (FaceEntry* e : {&c.before, &c.after})
        if (const Patch* p = find(e->patch)) {
          const glm::vec2 size(float(p->image.width), float(p->image.height));
          e->detail = p->image.width * p->image.height > 1
                          ? metric_of(glm::mat2((e->uv[1] - e->uv[0]) * size, (e->uv[2] - e->uv[0]) * size))
                          : Detail{};
        }
  }
  const Delta& d = derived ? *derived : stored;
  auto bad = [](std::string why) { return OpError{"bad_delta", std::move(why)}; };
  if (d.seq != seq_ + 1) return bad("delta " + std::to_string(d.seq) + " does not follow " + std::to_string(seq_));
  if (size_t(d.op) >= std::size(kOpNames)) return bad("unknown operation " + std::to_string(int(d.op)));
  if (d.op == OpKind::undo || d.op == OpKind::redo) {
    const auto& stack = d.op == OpKind::undo ? undo_[d.user] : redo_[d.user];
    const std::vector<uint64_t> targets = d.targets.empty() && d.target_seq ? std::vector<uint64_t>{*d.target_seq} : d.targets;
    // The first target is on top; a gesture's other pieces anywhere below (group_on).
    bool ok = d.target_seq && !targets.empty() && targets.front() == *d.target_seq && targets.size() <= stack.size() &&
              stack.back() == targets.front();
    for (size_t i = 1; ok && i < targets.size(); ++i) ok = std::find(stack.begin(), stack.end(), targets[i]) != stack.end();
    if (!ok)
      return bad(std::string(op_name(d.op)) + " of seq " + (d.target_seq ? std::to_string(*d.target_seq) : "?") + " does not match the user's history");
  }
  for (const PatchPtr& p : d.new_patches)
    if (!p || p->id == 0 || patches_.count(p->id) || p->image.empty())
      return bad("delta " + std::to_string(d.seq) + " brings an invalid or duplicate patch");
  auto known = [&](PatchId id) {
    return patches_.count(id) || std::any_of(d.new_patches.begin(), d.new_patches.end(), [&](const PatchPtr& p) { return p->id == id; });
  };
  {
    // Refinements: each halves a live face at a midpoint that is appended or already exists,
    // its halves appended next; a twin record follows its pair.
    size_t nf = mesh_.faces.size(), nv = mesh_.positions.size();
    std::unordered_set<uint32_t> halved;
    for (size_t i = 0; i < d.refinements.size(); ++i) {
      const Refinement& r = d.refinements[i];
      const bool ok = r.face < nf && !retired(r.face) && !halved.count(r.face) && r.edge < 3 && r.vertex <= nv &&
                      r.first_child == nf && std::isfinite(r.position.x) && std::isfinite(r.position.y) &&
                      std::isfinite(r.position.z) &&
                      (r.twin == kNoFace || (i + 1 < d.refinements.size() && d.refinements[i + 1].face == r.twin));
      if (!ok) return bad("delta " + std::to_string(d.seq) + " has an invalid refinement of face " + std::to_string(r.face));
      halved.insert(r.face);
      nv += r.vertex == nv;
      nf += 2;
    }
    for (const FaceChange& c : d.faces)
      if (c.face >= nf || !known(c.after.patch))
        return bad("delta " + std::to_string(d.seq) + " sets face " + std::to_string(c.face) + " to an unknown patch or past the last face");
  }
  for (const BoundaryChange& b : d.boundaries)
    if (b.a >= mesh_.positions.size() || b.b >= mesh_.positions.size())
      return bad("delta " + std::to_string(d.seq) + " names a vertex past the last");
  for (const PatchPtr& p : d.new_patches) {
    insert_patch(p);
    next_patch_ = std::max(next_patch_, p->id + 1);
  }
  apply_refinements(d.refinements);
  history_.push_back(d);
  Delta& kept = history_.back();
  if (derive_befores)
    for (FaceChange& c : kept.faces) c.before = entries_[c.face];
  note_patch_faces(kept);
  for (const FaceChange& c : kept.faces) entries_[c.face] = c.after;
  for (const BoundaryChange& b : kept.boundaries)
    topology_.set_user_boundary(edge_key(topology_.weld(b.a), topology_.weld(b.b)), b.after);
  if (kept.base_after) base_color_ = *kept.base_after;
  seq_ = kept.seq;
  update_stacks(kept);
  return std::nullopt;
}

std::vector<uint64_t> Document::held_seqs() const {
  std::vector<uint64_t> out;
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks) out.insert(out.end(), stack.begin(), stack.end());
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<PatchId> Document::reachable_patches() const {
  std::unordered_set<PatchId> live{base_patch_};
  if (texture_patch_) live.insert(texture_patch_);
  live.insert(import_patches_.begin(), import_patches_.end());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) live.insert(entries_[f].patch);
  // An operation on an undo or redo stack can be toggled any number of times (undo, redo, undo
  // ...), each bringing back its `before` or its `after`: both stay alive while it is held.
  for (const auto* stacks : {&undo_, &redo_})
    for (const auto& [user, stack] : *stacks)
      for (uint64_t seq : stack)
        for (const FaceChange& c : history_[seq - 1].faces) {
          live.insert(c.before.patch);
          live.insert(c.after.patch);
        }
  std::vector<PatchId> out(live.begin(), live.end());
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<PatchId> Document::collect_garbage() {
  const std::vector<PatchId> live = reachable_patches();
  std::vector<PatchId> dead;
  for (auto it = patches_.begin(); it != patches_.end();) {
    auto next = std::next(it);
    if (!std::binary_search(live.begin(), live.end(), it->first)) {
      dead.push_back(it->first);
      patch_faces_.erase(it->first);
      erase_patch(it);
    }
    it = next;
  }
  for (auto it = evicted_.begin(); it != evicted_.end();) {
    if (!std::binary_search(live.begin(), live.end(), it->first)) {
      dead.push_back(it->first);
      patch_faces_.erase(it->first);
      it = evicted_.erase(it);
    } else {
      ++it;
    }
  }
  // History keeps its record of what changed, but no longer holds dead patches' pixels.
  if (!dead.empty()) {
    std::sort(dead.begin(), dead.end());
    for (Delta& d : history_)
      std::erase_if(d.new_patches, [&](const PatchPtr& p) { return std::binary_search(dead.begin(), dead.end(), p->id); });
  }
  trim_history();
  return dead;
}

void Document::trim_history() {
  // An operation no stack holds is never undone or redone again (it cannot return to a stack),
  // so its face changes matter only as the record of the current state: keep the change of face
  // f only where the next operation that sets f is held (its `before` must stay exact) or there
  // is none. The store folds its deltas by the same rule (Store::compact), so memory stays
  // bounded by the undo depth, not by the length of the painting.
  const std::vector<uint64_t> held = held_seqs();
  auto is_held = [&](uint64_t seq) { return std::binary_search(held.begin(), held.end(), seq); };
  std::vector<uint64_t> next(entries_.size(), 0);
  for (size_t i = history_.size(); i-- > 0;) {
    Delta& d = history_[i];
    const bool keep_all = is_held(d.seq);
    size_t w = 0;
    for (size_t r = 0; r < d.faces.size(); ++r) {
      const FaceChange& c = d.faces[r];
      const uint64_t ns = next[c.face];
      next[c.face] = d.seq;
      if (keep_all || ns == 0 || is_held(ns)) d.faces[w++] = c;
    }
    if (w != d.faces.size()) {
      d.faces.resize(w);
      d.faces.shrink_to_fit();
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Memory for history (DocumentOptions::undo_bytes).

size_t Document::undo_depth(UserId user) const {
  auto it = undo_.find(user);
  return it == undo_.end() ? 0 : it->second.size();
}

bool Document::make_resident(PatchId id) {
  auto it = evicted_.find(id);
  if (it == evicted_.end()) return patches_.count(id) > 0;
  PatchPtr p = patch_source_ ? patch_source_(id) : nullptr;
  if (!p || p->id != id || p->image.empty()) return false;
  evicted_.erase(it);
  insert_patch(std::move(p));
  return true;
}

size_t Document::held_only_bytes(std::vector<PatchId>* held_only) const {
  std::unordered_set<PatchId> shown{base_patch_, texture_patch_};
  shown.insert(import_patches_.begin(), import_patches_.end());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) shown.insert(entries_[f].patch);
  size_t bytes = 0;
  for (PatchId id : reachable_patches()) {
    if (shown.count(id)) continue;
    auto it = patches_.find(id);
    if (it == patches_.end()) continue;  // evicted already
    bytes += patch_bytes(*it->second);
    if (held_only) held_only->push_back(id);
  }
  return bytes;
}

UndoBudgetResult Document::enforce_undo_budget() {
  UndoBudgetResult r;
  const size_t budget = options_.undo_bytes;
  // Every resident byte not shown by a face is either held by undo / redo or collectable: a
  // cheap upper bound that needs no walk while memory is within budget.
  // Between looks, memory growth triggers one; so does every 32nd operation (a dunk or a big
  // undo turns shown patches into held ones without growing memory).
  if (budget == 0 || resident_bytes_ <= budget) return r;
  if (resident_bytes_ < next_budget_check_ && ++ops_since_budget_check_ < 32) return r;
  ops_since_budget_check_ = 0;
  std::vector<PatchId> held;
  size_t bytes = held_only_bytes(&held);
  // Shown patches are the rest of what is resident: look again only once memory has grown by
  // an eighth of the budget past this point (the walk over history is not free).
  next_budget_check_ = resident_bytes_ + budget / 8;
  if (bytes <= budget) return r;
  const size_t target = budget - budget / 4;  // some headroom, so this runs now and then
  if (patch_source_) {
    // Oldest first (ids grow with time): they are the least likely to be undone back to.
    std::sort(held.begin(), held.end());
    for (PatchId id : held) {
      if (bytes <= target) break;
      auto it = patches_.find(id);
      const size_t b = patch_bytes(*it->second);
      evicted_.emplace(id, b);
      erase_patch(it);
      bytes -= b;
      r.evicted.push_back(id);
    }
    next_budget_check_ = resident_bytes_ + budget / 8;
    // History must not keep the pixels alive either.
    std::sort(r.evicted.begin(), r.evicted.end());
    for (Delta& d : history_)
      std::erase_if(d.new_patches, [&](const PatchPtr& p) { return std::binary_search(r.evicted.begin(), r.evicted.end(), p->id); });
    return r;
  }
  // No store to read them back from: the oldest undo steps (over all users) go, then redo
  // steps, until what they held is within the target.
  std::unordered_map<UserId, size_t> depth_before;
  for (const auto& [user, stack] : undo_) depth_before[user] = stack.size();
  while (bytes > target) {
    size_t total = 0;
    for (const auto& [user, stack] : undo_) total += stack.size();
    for (const auto& [user, stack] : redo_) total += stack.size();
    if (total == 0) break;
    // Drop about a tenth of the remaining steps at a time, oldest seq first.
    size_t drop = std::max<size_t>(1, total / 10);
    while (drop-- > 0) {
      std::vector<uint64_t>* oldest = nullptr;
      for (auto* stacks : {&undo_, &redo_})
        for (auto& [user, stack] : *stacks)
          if (!stack.empty() && (!oldest || stack.front() < oldest->front())) oldest = &stack;
      if (!oldest) break;
      oldest->erase(oldest->begin());
    }
    std::vector<PatchId> gone = collect_garbage();
    r.collected.insert(r.collected.end(), gone.begin(), gone.end());
    bytes = held_only_bytes();
  }
  next_budget_check_ = resident_bytes_ + budget / 8;
  for (const auto& [user, before] : depth_before)
    if (undo_depth(user) < before) r.undo_depth.emplace_back(user, undo_depth(user));
  std::sort(r.undo_depth.begin(), r.undo_depth.end());
  return r;
}

// Undo / redo take a whole gesture (its pieces on the user's stack, group_on), as one
// operation: each piece is reverted in turn (the last first), and a face two pieces changed is
// one change in the delta (from its entry before to its entry after).
namespace {
void merge_face_changes(std::vector<FaceChange>& faces) {
  std::stable_sort(faces.begin(), faces.end(), [](const FaceChange& a, const FaceChange& b) { return a.face < b.face; });
  size_t out = 0;
  for (size_t i = 0; i < faces.size(); ++i) {
    if (out && faces[out - 1].face == faces[i].face) {
      faces[out - 1].after = faces[i].after;  // applied later: its after wins, the first before stays
      continue;
    }
    faces[out++] = faces[i];
  }
  faces.resize(out);
}
}  // namespace

std::optional<OpError> Document::apply_undo(UserId user, Delta& d) { return apply_history(user, d, true); }
std::optional<OpError> Document::apply_redo(UserId user, Delta& d) { return apply_history(user, d, false); }

// Undo (back = true) or redo of the user's latest operation, or latest gesture, on that stack.
// Only faces still as the operation left them (undo) or as the undo left them (redo) change:
// paint laid since, by anyone, is never damaged. Nothing is re-rendered; the earlier entries and
// patches still exist (in memory, or read back from the store first). A face refined since shows
// through its halves: they change where they still show that state (restore_where).
std::optional<OpError> Document::apply_history(UserId user, Delta& d, bool back) {
  end_gestures_of(user);  // an undo or redo mid-gesture ends it first
  auto& stack = back ? undo_[user] : redo_[user];
  if (stack.empty())
    return back ? OpError{"nothing_to_undo", "there is no operation of yours to undo"}
                : OpError{"nothing_to_redo", "there is no undone operation of yours to redo"};
  // Undo takes a gesture's last piece first; redo its first (the undo left it on top).
  const std::vector<uint64_t> group = group_on(stack);
  d.target_seq = group.front();
  if (group.size() > 1) d.targets = group;
  auto from = [&](const FaceChange& c) -> const FaceEntry& { return back ? c.after : c.before; };
  auto to = [&](const FaceChange& c) -> const FaceEntry& { return back ? c.before : c.after; };
  for (uint64_t target : group)
    for (const FaceChange& c : history_[target - 1].faces) {
      PatchId need = 0;
      restore_where(d, c.face, from(c), to(c), true, &need);
      // Across a gesture a face may show an earlier piece's state only once a later piece is
      // reverted: every state it may go to is made resident.
      if (group.size() > 1 && !need && !patches_.count(to(c).patch)) need = to(c).patch;
      if (need && !make_resident(need))
        return OpError{"undo_unavailable", "patch " + std::to_string(need) + " of the state to go back to cannot be read back"};
    }
  for (uint64_t target : group) {
    const Delta& t = history_[target - 1];
    for (const FaceChange& c : t.faces) restore_where(d, c.face, from(c), to(c), false, nullptr);
    for (const BoundaryChange& b : t.boundaries) {
      const uint64_t key = edge_key(topology_.weld(b.a), topology_.weld(b.b));
      const bool was = back ? b.after : b.before, now = back ? b.before : b.after;
      if (topology_.user_boundary(key) == was) {
        topology_.set_user_boundary(key, now);
        d.boundaries.push_back({b.a, b.b, was, now});
      }
    }
    const std::optional<Rgba8>& base_was = back ? t.base_after : t.base_before;
    const std::optional<Rgba8>& base_now = back ? t.base_before : t.base_after;
    if (base_now && base_was && base_color_ == *base_was) {
      if (!d.base_before) d.base_before = base_color_;
      d.base_after = *base_now;
      base_color_ = *base_now;
    }
  }
  if (group.size() > 1) merge_face_changes(d.faces);
  return std::nullopt;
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

Image Document::render(const Camera& camera) const {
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
    if (fresh) req.batches.push_back({patches_.at(e.patch), {}});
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
  for (PatchId id : used) h.patch(id, patches_.at(id)->image);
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
