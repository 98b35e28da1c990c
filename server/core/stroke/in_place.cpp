// Painting in place (DocumentOptions::paint_in_place; docs/painting.md "Painting in place"):
// steps 2b' and 3 for the faces whose patch already samples them densely enough in this view and not
// wastefully: their own texels are copied, exactly, into new patches and the brush is drawn on
// them through each face's own mapping, so nothing is resampled and detail painted closer
// survives any number of later strokes over it.
#include <algorithm>
#include <cmath>
#include <map>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "../texel_box.h"
#include "steps.h"

namespace chameleon::stroke_steps {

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

// Painting in place (DocumentOptions::paint_in_place): a face whose patch already samples
// it densely enough in this view (at least one texel per pixel in every direction, so
// the brush keeps its detail) and not wastefully (at most kInPlaceSurplus times the
// texels its detail needs) keeps its own texels: they are copied, exactly, into the
// stroke's new patch and the brush is drawn on them through the face's own mapping (step
// 3). Nothing is resampled, so detail painted closer survives any number of later strokes
// over it; copying costs a fraction of rendering and resampling. The other faces are
// re-projected. The eraser of an imported texture re-renders its base, so it is always
// re-projected.
bool keeps_own_texels(const Document& doc, const PaintedFace& p) {
  const int max_size = doc.options().max_patch_size;
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::unordered_map<PatchId, PatchPtr>& patches = doc.patches();
  if (p.grazing || p.solid) return false;
  const FaceEntry& e = entries[p.face];
  const auto it = patches.find(e.patch);
  if (it == patches.end() || !it->second) return false;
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
}
}  // namespace

std::vector<PaintedFace> take_in_place(const Document& doc, const Setup& s, std::vector<PaintedFace>& painted) {
  std::vector<PaintedFace> in_place;
  if (doc.options().paint_in_place && !s.erase_imported) {
    std::vector<PaintedFace> rest;
    rest.reserve(painted.size());
    for (PaintedFace& p : painted) (keeps_own_texels(doc, p) ? in_place : rest).push_back(std::move(p));
    painted.swap(rest);
  }
  return in_place;
}

// The faces painted in place: their texels (with a gutter of the margin their filtering
// reads) copied from their patches into new patches, in boxes that never mix pieces (faces
// of one patch joined across edges along which the patch is continuous: the same UVs on both
// sides, and no fold: both faces wound the same way in texel space); then the brush, texel by
// texel, through each face's mapping to the screen. Two pieces may share texels (an imported
// texture that maps mirrored parts onto the same texels): each is painted on a copy of its own.
std::vector<KeptBox> paint_in_place(const Document& doc, const Setup& s, const std::vector<PaintedFace>& in_place,
                                    const std::vector<PriorPiece>& prior) {
  std::vector<KeptBox> out;
  if (in_place.empty()) return out;
  const StrokeOp& op = *s.op;
  const BrushPiece& brush = s.brush;
  const Rgba8 paint_colour = s.paint_colour;
  const DocumentOptions& options = doc.options();
  const Topology& topology = doc.topology();
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::unordered_map<PatchId, PatchPtr>& patches = doc.patches();
  const int m = std::max(2, options.gutter);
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
  for (const PaintedFace& p : in_place)
    for (int k = 0; k < 3; ++k) {
      const uint32_t n = topology.raw_neighbour(p.face, k);
      if (n == kNoFace || !parent.count(n) || entries[n].patch != entries[p.face].patch || uv_seam(doc, p.face, k, n) ||
          (uv_winding(entries[n]) > 0.0f) != (uv_winding(entries[p.face]) > 0.0f))
        continue;
      const uint32_t ra = root(p.face), rb = root(n);
      if (ra != rb) parent[std::max(ra, rb)] = std::min(ra, rb);  // the smallest face is the root
    }
  // Within a piece, each face's own box, merged with another where the union costs no more
  // texels than the two apart (as repacking does; a piece's bounding box can be mostly waste:
  // a strip of faces along a curved stroke). A large piece takes its bounding box.
  std::map<uint32_t, std::vector<TexelBox>> by_piece;  // root -> its faces' boxes
  for (const PaintedFace& p : in_place) {
    const FaceEntry& e = entries[p.face];
    by_piece[root(p.face)].push_back(face_texel_box(e, patches.at(e.patch)->image, p.face, m));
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
    std::vector<std::pair<uint32_t, FaceEntry>> entriesof_box;
    for (uint32_t f : box.faces) {
      const PaintedFace& p = in_place[which.at(f)];
      FaceEntry e = entries[f];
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
      entriesof_box.push_back({f, e});
    }
    std::array<bool, kChannels> force{};
    for (int k = 0; k < kChannels; ++k)
      force[size_t(k)] = (s.lanes[size_t(k)] && !op.erase) || s.screen_channels[size_t(k)].image != nullptr;
    const Patch* from = patches.at(entries[box.faces.front()].patch).get();
    std::array<Image, kChannels> channels =
        pack_channel_boxes(one, at, {img.width, img.height}, [from](const TexelBox&) { return from; }, force);
    const std::vector<LaneTarget> also = channel_targets(s, channels);
    if (s.colour)
      paint_mapped(img, std::span<const MappedBox>(&mb, 1), m, brush, paint_colour, op.opacity, prior,
                   s.screen.image ? &s.screen : nullptr, 0, also);
    else if (!also.empty())
      paint_mapped(*also[0].image, std::span<const MappedBox>(&mb, 1), m, brush, also[0].value, op.opacity, prior, nullptr,
                   also[0].lanes, std::span<const LaneTarget>(also).subspan(1));
    out.push_back({std::move(img), std::move(channels), std::move(entriesof_box)});
  }
  return out;
}

}  // namespace chameleon::stroke_steps
