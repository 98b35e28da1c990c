// The screen tools (StrokeOp::Tool, PROTOCOL.md §4.1): blur, smudge and clone are strokes whose
// brush blends towards a screen-space image instead of a colour — what the view shows now,
// transformed — and are re-projected like any stroke (the paper's own design: every operation
// is drawn in the screen's image). The source covers the part of the screen the stroke can
// reach; outside it (and off the model) it is transparent, and texels there are left alone.
#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "../face_geometry.h"
#include "steps.h"

namespace chameleon::stroke_steps {
namespace {

// Premultiplied float pixels over a box of the screen.
struct Box {
  int x0 = 0, y0 = 0, w = 0, h = 0;
  std::vector<glm::vec4> px;  // r g b a, premultiplied, 0..1
  glm::vec4& at(int x, int y) { return px[size_t(y - y0) * size_t(w) + size_t(x - x0)]; }
  bool inside(int x, int y) const { return x >= x0 && y >= y0 && x < x0 + w && y < y0 + h; }
};

// `im` shows the screen box [x0, x0 + w) x [y0, y0 + h).
Box read_box(const Image& im, int x0, int y0) {
  Box b;
  b.x0 = x0, b.y0 = y0, b.w = im.width, b.h = im.height;
  b.px.resize(size_t(b.w) * size_t(b.h));
  for (int y = b.y0; y < b.y0 + b.h; ++y)
    for (int x = b.x0; x < b.x0 + b.w; ++x) {
      const Rgba8 c = im.at(x - x0, y - y0);
      const float a = float(c.a) / 255.0f;
      b.at(x, y) = glm::vec4(float(c.r) / 255.0f * a, float(c.g) / 255.0f * a, float(c.b) / 255.0f * a, a);
    }
  return b;
}

// Back into an image of the box: straight colour where the model is, alpha 0 elsewhere.
Image write_box(const Box& b) {
  Image out(b.w, b.h, Rgba8{0, 0, 0, 0});
  for (int y = 0; y < b.h; ++y)
    for (int x = 0; x < b.w; ++x) {
      const glm::vec4 p = b.px[size_t(y) * size_t(b.w) + size_t(x)];
      if (p.a <= 1e-4f) continue;
      const glm::vec3 c = glm::clamp(glm::vec3(p) / p.a, 0.0f, 1.0f) * 255.0f + 0.5f;
      out.at(x, y) = Rgba8{uint8_t(c.r), uint8_t(c.g), uint8_t(c.b), 255};
    }
  return out;
}

// The view as it shows the document now (unlit, nearest surface), over the screen box
// [x0, x1) x [y0, y1) only: the faces whose projection reaches it, rendered into a target of
// the box's size.
// With `channel` >= 0, that material channel's render instead (0 where a face has none);
// `held` says whether any face drawn has it.
Image render_box(const Document& doc, const Camera& cam, int x0, int y0, int x1, int y1, int channel = -1,
                 bool* held = nullptr) {
  PatchFrame fr;
  fr.x0 = float(x0), fr.y0 = float(y0), fr.x1 = float(x1), fr.y1 = float(y1);
  fr.width = x1 - x0, fr.height = y1 - y0;
  RenderRequest req;
  req.view = cam.view;
  req.proj = frame_projection(fr, cam.width, cam.height) * cam.proj;
  req.width = fr.width, req.height = fr.height;
  req.depth_test = true;
  const glm::mat4 vp = cam.proj * cam.view;
  const Mesh& mesh = doc.mesh();
  std::unordered_map<PatchId, size_t> idx;
  for (uint32_t f = 0; f < doc.entries().size(); ++f) {
    if (doc.retired(f)) continue;
    ScreenTri st;
    if (project_face(mesh, f, vp, cam.width, cam.height, st)) {  // else across the near plane: drawn, clipped
      const glm::vec2 lo = glm::min(glm::min(st.s[0], st.s[1]), st.s[2]), hi = glm::max(glm::max(st.s[0], st.s[1]), st.s[2]);
      if (hi.x < float(x0) || hi.y < float(y0) || lo.x > float(x1) || lo.y > float(y1)) continue;
    }
    const FaceEntry& e = doc.entries()[f];
    auto [it, fresh] = idx.try_emplace(e.patch, req.batches.size());
    if (fresh) {
      PatchPtr p = doc.patches().at(e.patch);
      if (channel >= 0) {
        if (p->channel[size_t(channel)] && held) *held = true;
        p = p->channel[size_t(channel)] ? p->channel[size_t(channel)] : no_channel();
      }
      req.batches.push_back({p, {}});
    }
    append_corners(req.batches[it->second].corners, mesh, f, e);
  }
  if (held && !*held) return Image();  // nothing to draw
  return doc.renderer().render(req);
}

// A material channel's render blurred as blur_box blurs the colour: all four lanes are values,
// weighted by `mask` (the colour's render: where the model is); off the model stays 0.
Image blur_lanes(const Image& data, const Image& mask, float sigma) {
  const int w = data.width, h = data.height, r = std::max(1, int(std::ceil(3.0f * sigma)));
  std::vector<float> k(size_t(2 * r + 1));
  float sum = 0.0f;
  for (int i = -r; i <= r; ++i) sum += k[size_t(i + r)] = std::exp(-0.5f * float(i * i) / (sigma * sigma));
  for (float& v : k) v /= sum;
  // Lanes premultiplied by the mask, and the mask itself as a fifth.
  std::vector<std::array<float, 5>> src(size_t(w) * size_t(h)), tmp(src.size());
  for (size_t i = 0; i < src.size(); ++i) {
    const float m = float(mask.pixels[i].a) / 255.0f;
    const Rgba8 c = data.pixels[i];
    src[i] = {float(c.r) * m, float(c.g) * m, float(c.b) * m, float(c.a) * m, m};
  }
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      std::array<float, 5> acc{};
      for (int i = -r; i <= r; ++i) {
        const auto& v = src[size_t(y) * size_t(w) + size_t(std::clamp(x + i, 0, w - 1))];
        for (int l = 0; l < 5; ++l) acc[size_t(l)] += k[size_t(i + r)] * v[size_t(l)];
      }
      tmp[size_t(y) * size_t(w) + size_t(x)] = acc;
    }
  Image out(w, h, Rgba8{0, 0, 0, 0});
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t at = size_t(y) * size_t(w) + size_t(x);
      if (src[at][4] <= 0.0f) continue;
      std::array<float, 5> acc{};
      for (int i = -r; i <= r; ++i) {
        const auto& v = tmp[size_t(std::clamp(y + i, 0, h - 1)) * size_t(w) + size_t(x)];
        for (int l = 0; l < 5; ++l) acc[size_t(l)] += k[size_t(i + r)] * v[size_t(l)];
      }
      if (acc[4] <= 0.0f) continue;
      auto q = [&](int l) { return uint8_t(std::clamp(acc[size_t(l)] / acc[4] + 0.5f, 0.0f, 255.0f)); };
      out.pixels[at] = Rgba8{q(0), q(1), q(2), q(3)};
    }
  return out;
}

// Separable Gaussian of sigma px over premultiplied pixels (what is off the model does not bleed
// in: dividing by the blurred alpha takes the mean of the model's pixels). Pixels off the model
// stay off it.
void blur_box(Box& b, float sigma) {
  const int r = std::max(1, int(std::ceil(3.0f * sigma)));
  std::vector<float> k(size_t(2 * r + 1));
  float sum = 0.0f;
  for (int i = -r; i <= r; ++i) sum += k[size_t(i + r)] = std::exp(-0.5f * float(i * i) / (sigma * sigma));
  for (float& v : k) v /= sum;
  const std::vector<glm::vec4> src = b.px;
  std::vector<glm::vec4> tmp(src.size());
  for (int y = 0; y < b.h; ++y)
    for (int x = 0; x < b.w; ++x) {
      glm::vec4 acc(0.0f);
      for (int i = -r; i <= r; ++i) acc += k[size_t(i + r)] * src[size_t(y) * size_t(b.w) + size_t(std::clamp(x + i, 0, b.w - 1))];
      tmp[size_t(y) * size_t(b.w) + size_t(x)] = acc;
    }
  for (int y = 0; y < b.h; ++y)
    for (int x = 0; x < b.w; ++x) {
      const size_t at = size_t(y) * size_t(b.w) + size_t(x);
      if (src[at].a <= 0.0f) continue;  // off the model: stays so
      glm::vec4 acc(0.0f);
      for (int i = -r; i <= r; ++i) acc += k[size_t(i + r)] * tmp[size_t(std::clamp(y + i, 0, b.h - 1)) * size_t(b.w) + size_t(x)];
      // The model's mean colour there, at the pixel's own coverage.
      b.px[at] = acc.a > 0.0f ? acc * (src[at].a / acc.a) : src[at];
    }
}

// Dab centres every `step` px along the polyline: its first point too, unless the stroke goes
// on from an earlier piece (`carry`: how far past that piece's last dab its end was). `carry`
// becomes how far past the last dab this line's end is.
std::vector<glm::vec2> dabs(std::span<const glm::vec2> line, float step, bool continues, float& carry) {
  std::vector<glm::vec2> out;
  if (!continues) out.push_back(line[0]), carry = 0.0f;
  for (size_t i = 1; i < line.size(); ++i) {
    const glm::vec2 a = line[i - 1], ab = line[i] - a;
    const float len = glm::length(ab);
    if (len <= 0.0f) continue;
    float t = step - carry;
    for (; t <= len; t += step) out.push_back(a + ab * (t / len));
    carry = len - (t - step);
  }
  return out;
}

// Smudge: dab by dab along the stroke, the brush carries the colour under it on and lays it
// down at the next dab: at each dab the carried colour first takes (1 - opacity) of what is
// under it there (opacity: how much it carries on), then each pixel under the dab takes it by
// the brush's coverage there times opacity. So a smear fades as it goes. The result carries the
// brush's falloff itself (weighted). A later piece of the same gesture goes on with the brush as
// the last one left it (s.smudge).
void smudge_box(Box& b, Setup& s) {
  const StrokeOp& op = *s.op;
  const float r = op.radius;
  const int ir = int(std::ceil(r + 1.0f)), side = 2 * ir + 1;
  const bool continues = s.smudge && s.smudge->radius == r && s.smudge->carried.size() == size_t(side) * size_t(side);
  std::vector<glm::vec4> carried = continues ? s.smudge->carried : std::vector<glm::vec4>(size_t(side) * size_t(side), glm::vec4(0.0f));
  float carry = continues ? s.smudge->carry : 0.0f;
  auto pick_up = [&](glm::vec2 p, float keep) {
    const int cx = int(std::floor(p.x)), cy = int(std::floor(p.y));
    for (int dy = -ir; dy <= ir; ++dy)
      for (int dx = -ir; dx <= ir; ++dx) {
        glm::vec4& c = carried[size_t(dy + ir) * size_t(side) + size_t(dx + ir)];
        const glm::vec4 under = b.inside(cx + dx, cy + dy) ? b.at(cx + dx, cy + dy) : glm::vec4(0.0f);
        c = keep * c + (1.0f - keep) * under;
      }
  };
  const std::vector<glm::vec2> centres = dabs(s.line, std::max(1.0f, 0.125f * r), continues, carry);
  if (!continues) pick_up(centres[0], 0.0f);
  for (size_t k = continues ? 0 : 1; k < centres.size(); ++k) {
    const glm::vec2 p = centres[k];
    pick_up(p, op.opacity);
    const int cx = int(std::floor(p.x)), cy = int(std::floor(p.y));
    for (int dy = -ir; dy <= ir; ++dy)
      for (int dx = -ir; dx <= ir; ++dx) {
        const int x = cx + dx, y = cy + dy;
        if (!b.inside(x, y)) continue;
        glm::vec4& px = b.at(x, y);
        const glm::vec4 c = carried[size_t(dy + ir) * size_t(side) + size_t(dx + ir)];
        if (px.a <= 0.0f || c.a <= 0.0f) continue;  // off the model, or carrying nothing there
        const float d = glm::length(glm::vec2(float(x) + 0.5f, float(y) + 0.5f) - p);
        const float w = op.opacity * brush_coverage(d, r, 1.0f, op.hardness);
        if (w <= 0.0f) continue;
        // The carried colour at this pixel's coverage (premultiplied: scale to its alpha).
        px = (1.0f - w) * px + w * (c * (px.a / c.a));
      }
  }
  s.smudge = std::make_shared<SmudgeState>(SmudgeState{r, std::move(carried), carry});
}

}  // namespace

void screen_source(const Document& doc, Setup& s) {
  const StrokeOp& op = *s.op;
  float grow = 2.0f;
  if (op.tool == StrokeOp::Tool::blur) grow += 3.0f * op.blur;
  glm::vec2 lo = s.line_lo - grow, hi = s.line_hi + grow;
  if (op.tool == StrokeOp::Tool::clone) lo += op.offset, hi += op.offset;  // where it reads
  const int x0 = std::clamp(int(std::floor(lo.x)), 0, s.cam.width - 1), y0 = std::clamp(int(std::floor(lo.y)), 0, s.cam.height - 1);
  const int x1 = std::clamp(int(std::ceil(hi.x)) + 1, x0 + 1, s.cam.width), y1 = std::clamp(int(std::ceil(hi.y)) + 1, y0 + 1, s.cam.height);
  auto view = std::make_shared<const Image>(render_box(doc, s.cam, x0, y0, x1, y1));
  Box b = read_box(*view, x0, y0);
  if (op.tool == StrokeOp::Tool::blur) blur_box(b, op.blur);
  if (op.tool == StrokeOp::Tool::smudge) smudge_box(b, s);
  s.screen_image = std::make_shared<const Image>(write_box(b));
  s.screen.image = s.screen_image.get();
  s.screen.origin = glm::vec2(float(x0), float(y0));
  s.screen.shift = op.tool == StrokeOp::Tool::clone ? op.offset : glm::vec2(0.0f);
  s.screen.weighted = op.tool == StrokeOp::Tool::smudge;
  // Blur and clone act on every material channel the box shows the same way (the smudge
  // carries them as they are).
  // (A document nobody painted material on pays nothing more.)
  if (op.tool == StrokeOp::Tool::smudge || !doc.has_channel_patches()) return;
  for (int k = 0; k < kChannels; ++k) {
    bool held = false;
    Image c = render_box(doc, s.cam, x0, y0, x1, y1, k, &held);
    if (!held) continue;
    if (op.tool == StrokeOp::Tool::blur) c = blur_lanes(c, *view, op.blur);
    s.screen_mask = view;
    s.screen_channel_images[size_t(k)] = std::make_shared<const Image>(std::move(c));
    ScreenSource& src = s.screen_channels[size_t(k)];
    src = s.screen;
    src.image = s.screen_channel_images[size_t(k)].get();
    src.mask = view.get();
  }
}

}  // namespace chameleon::stroke_steps
