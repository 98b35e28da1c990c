// Step 2c, re-projection (the paper's section 4.1 "bright light rendering"): what the faces look
// like now, rendered unlit from the stroke's camera into each planned patch, with one ring of
// neighbours underneath so that the gutter holds real colour (dilated from the face's own texels
// where a neighbour would bleed another island, the far side of a silhouette or finer detail
// into it). The eraser of an imported texture renders the same boxes from the imported entries
// too. The only step that touches the Renderer.
#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {

PatchPtr no_channel() {
  static const PatchPtr none = [] {
    auto p = std::make_shared<Patch>();
    p->image = Image(1, 1, Rgba8{0, 0, 0, 0});
    return PatchPtr(p);
  }();
  return none;
}

namespace {
// Re-projection's gutter: a neighbour whose detail asks for more than this many times the
// patch's density along either of its axes is not drawn into it (see `finer` in step 2c).
constexpr float kFinerNeighbour = 2.0f;
}  // namespace

// A neighbour across a seam of one texture (the same patch, other UVs along the shared edge:
// an imported texture's island border) shows other texels there: in the gutter they would
// bleed into the face's edge pixels, which showed the face's own island before. Such gutters
// are dilated from the face's own texels.
bool uv_seam(const Document& doc, uint32_t f, int k, uint32_t n) {
  const std::vector<FaceEntry>& entries = doc.entries();
  const Topology& topology = doc.topology();
  const FaceEntry& a = entries[f];
  const FaceEntry& b = entries[n];
  if (a.patch != b.patch) return false;
  const glm::uvec3& wf = topology.welded_face(f);
  const glm::uvec3& wn = topology.welded_face(n);
  for (int c : {k, (k + 1) % 3}) {
    int m = -1;
    for (int j = 0; j < 3; ++j)
      if (wn[j] == wf[c]) m = j;
    if (m < 0) return true;
    if (glm::any(glm::greaterThan(glm::abs(a.uv[size_t(c)] - b.uv[size_t(m)]), glm::vec2(1e-5f)))) return true;
  }
  return false;
}

Reprojected reproject(const Document& doc, FaceMarks& marks, Renderer& renderer, const Setup& s,
                      const std::vector<PaintedFace>& painted, const std::vector<PatchPlan>& plans) {
  const Camera& cam = s.cam;
  const glm::mat4& vp = s.vp;
  const bool erase_imported = s.erase_imported;
  const Mesh& mesh = doc.mesh();
  const Topology& topology = doc.topology();
  const std::vector<FaceEntry>& entries = doc.entries();
  const std::vector<FaceEntry>& imported = doc.import_entries();
  const std::unordered_map<PatchId, PatchPtr>& patches = doc.patches();
  Reprojected r;
  std::vector<RenderRequest> reqs(plans.size());
  // The eraser renders the same boxes a second time from the faces' imported entries.
  std::vector<RenderRequest> base_reqs(erase_imported ? plans.size() : 0);
  for (size_t pi = 0; pi < plans.size(); ++pi) {
    const PatchPlan& plan = plans[pi];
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
      if (fresh) list.push_back({patches.at(e.patch), {}});
      append_corners(list[it->second].corners, mesh, f, e);
    };
    // A face (or, ring = true, a neighbour for the gutter), from its entry now and, for the
    // eraser, from its imported entry.
    auto add = [&](bool is_ring, uint32_t f) {
      add_entry(is_ring ? ring_batch : face_batch, is_ring ? ring : own, f, entries[f]);
      if (erase_imported)
        add_entry(is_ring ? base_ring_batch : base_face_batch, is_ring ? base_ring : base_own, f, imported[f]);
    };
    const uint32_t ring_stamp = marks.next();
    for (uint32_t i : plan.members) marks.stamp[painted[i].face] = ring_stamp;
    const glm::vec2 fay = fr.ay();
    const glm::mat2 R(fr.ax.x, fay.x, fr.ax.y, fay.y);  // rows ax, ay: screen -> this frame
    // A neighbour whose detail is finer than this patch samples (a thin line painted close up,
    // beside faces painted from far away) would be averaged into the gutter's coarse texels,
    // and the face's filtering would pull that average over its own edge: a faded copy of the
    // detail, a texel wide, beside it (and compounding with every re-projection from a new
    // view). Such gutters are dilated from the face's own texels too.
    auto finer = [&](uint32_t n, const ScreenTri& st) {
      const Detail& k = entries[n].detail;
      if (k.empty()) return false;
      const glm::vec2 need = screen_density(k, R * screen_edges(st));
      return need.x > kFinerNeighbour * fr.sx() || need.y > kFinerNeighbour * fr.sy();
    };
    for (uint32_t i : plan.members) {
      const uint32_t f = painted[i].face;
      add(false, f);
      for (int k = 0; k < 3; ++k) {
        const uint32_t n = topology.raw_neighbour(f, k);
        if (n == kNoFace || marks.stamp[n] == ring_stamp) continue;
        marks.stamp[n] = ring_stamp;
        // A neighbour turned the other way (across a silhouette) would put the far side's colour
        // into the gutter, and the face's silhouette pixels would change where nothing was
        // painted: such gutters are dilated from the face's own texels instead.
        ScreenTri st;
        if (project_face(mesh, n, vp, cam.width, cam.height, st) && st.front() == painted[i].st.front() &&
            !uv_seam(doc, f, k, n) && !finer(n, st))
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
  // The material channels a plan's patch holds: those its faces hold now and those the stroke
  // paints (the eraser only clears what is there). Each is rendered like the colour, from the
  // same faces' channel patches (a patch without the channel draws 0: nothing painted).
  r.channels.resize(plans.size());
  std::vector<std::pair<size_t, int>> which;
  std::vector<RenderRequest> extra;
  const bool any_channels = doc.has_channel_patches() || s.lanes != std::array<uint8_t, kChannels>{};
  for (size_t pi = 0; pi < plans.size() && any_channels; ++pi)
    for (int k = 0; k < kChannels; ++k) {
      // (A blur or clone over painted material paints it here too.)
      bool need = (s.lanes[size_t(k)] && !s.op->erase) || s.screen_channels[size_t(k)].image != nullptr;
      for (uint32_t i : plans[pi].members)
        need = need || patches.at(entries[painted[i].face].patch)->channel[size_t(k)] != nullptr;
      if (!need) continue;
      // Nothing drawn would hold the channel (a first pass of material over fresh faces): it is
      // all 0, with no render.
      bool held = false;
      for (const RenderBatch& b : reqs[pi].batches) held = held || b.patch->channel[size_t(k)] != nullptr;
      if (!held) {
        r.channels[pi][size_t(k)] = Image(reqs[pi].width, reqs[pi].height, Rgba8{0, 0, 0, 0});
        continue;
      }
      RenderRequest c = reqs[pi];
      for (RenderBatch& b : c.batches) b.patch = b.patch->channel[size_t(k)] ? b.patch->channel[size_t(k)] : no_channel();
      which.push_back({pi, k});
      extra.push_back(std::move(c));
    }
  for (RenderRequest& c : extra) reqs.push_back(std::move(c));  // one pass for all
  std::vector<Image> drawn = renderer.render_all(reqs);
  for (size_t i = 0; i < which.size(); ++i) {
    Image& c = drawn[plans.size() + i];
    dilate_channel(c, drawn[which[i].first], 4);
    r.channels[which[i].first][size_t(which[i].second)] = std::move(c);
  }
  drawn.resize(plans.size());
  r.images = std::move(drawn);
  for (Image& im : r.images) dilate_uncovered(im, 4);
  if (erase_imported) {
    r.base_images = renderer.render_all(base_reqs);
    for (Image& im : r.base_images) dilate_uncovered(im, 4);
  }
  return r;
}

}  // namespace chameleon::stroke_steps
