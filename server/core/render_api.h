// The narrow interface between the paint engine and the GPU. The engine builds draw lists;
// an implementation (server/gl: EGL + OpenGL) rasterises them offscreen. Implementations own a
// GL context bound to one thread: call render() from that thread only.
#pragma once
#include <array>
#include <atomic>
#include <cstdint>
#include <functional>
#include <string>
#include <memory>
#include <vector>

#include <glm/glm.hpp>

#include "image.h"

namespace chameleon {

using PatchId = uint64_t;

// Process-wide unique key for GPU texture caches: patch ids are per document (documents share
// one renderer), so caches key on this instead.
inline uint64_t next_texture_key() {
  static std::atomic<uint64_t> next{1};
  return next.fetch_add(1, std::memory_order_relaxed);
}

// Material channels a patch may hold beside its colour (docs/painting.md "Material"), each an
// image of the colour's size in the same layout, as premultiplied (value x cover, cover) pairs
// over the face's own material: where cover is 0 the material shows as the file has it, where
// it is 1 the painted value replaces it. Plain interpolation and "mix towards" of such pairs is
// exactly Porter-Duff "over", so re-projection, brushes and gestures need nothing new.
//   kSurface:  r = roughness x cover_r, g = cover_r, b = metalness x cover_m, a = cover_m
//   kEmission: rgb = emitted colour x strength / kEmissionRange x cover, a = cover
enum MaterialChannel : int { kSurface = 0, kEmission = 1 };
constexpr int kChannels = 2;

struct Patch;
using PatchPtr = std::shared_ptr<const Patch>;

// An immutable RGBA8 bitmap that faces map into. Never edited after creation, so texture_key
// is a valid cache key for its GPU texture.
struct Patch {
  PatchId id = 0;
  Image image;
  uint64_t texture_key = next_texture_key();
  // The image as the wire sends it when it is not a PNG made on demand: an imported JPEG
  // texture goes as a JPEG (PROTOCOL.md §9.3), a few times smaller than its PNG.
  std::shared_ptr<const std::string> encoded;
  // Material channels (MaterialChannel): null where nothing was painted in that channel (cover 0
  // everywhere); else a patch of its own (its texture key) whose image is `image`'s size.
  std::array<PatchPtr, kChannels> channel{};
  bool has_channels() const {
    for (const PatchPtr& c : channel)
      if (c) return true;
    return false;
  }
};

// The image the store and the wire carry for a patch: `image` alone, or, when it has channels,
// `image` above every channel (kChannels + 1 times its height; an absent channel as zeros).
Image stacked_image(const Patch& p);
// Its PNG (the plain image's without a copy of it).
std::string encode_patch_png(const Patch& p, int level);
// Splits a stacked image of a patch whose recorded size is width x height into p's image and
// channels (an all-zero channel stays null); false when the image is neither size.
bool unstack_image(Image stacked, int width, int height, Patch& p);
// A channel image as a patch (null when every texel is 0: nothing painted).
PatchPtr channel_patch(Image image);

struct RenderBatch {
  PatchPtr patch;              // texture for these triangles (sampled bilinear, clamp to edge)
  // 6 floats per corner: x y z (world), u*q v*q q (v = 0 at the top row; the fragment's UV is
  // the perspective-correct interpolation of the last three, divided: see FaceEntry::q).
  std::vector<float> corners;
};

struct RenderRequest {
  glm::mat4 view{1.0f};
  glm::mat4 proj{1.0f};
  int width = 0;
  int height = 0;
  // With depth_test the nearest surface wins everywhere. Without it, the first `underlay`
  // batches are drawn first with the nearest winning among them (a patch's neighbour ring), and
  // the rest are drawn over them unconditionally (a patch's own faces, which do not overlap one
  // another). Where surfaces tie in depth the later batch wins, so an implementation that groups
  // batches by texture orders the groups by their first batch in the request (never by anything
  // that depends on what it drew before: the same request gives the same image in every process).
  bool depth_test = true;
  size_t underlay = 0;
  // Re-projection into a new patch: sample with an interpolating cubic (Catmull-Rom) rather than
  // bilinear, so that resampling a patch at about its own density keeps its edges.
  bool resample = false;
  std::vector<RenderBatch> batches;
};

class Renderer {
 public:
  virtual ~Renderer() = default;
  // Unlit ("bright light") render, no culling, background (0,0,0,0); returns width x height
  // pixels, top row first. Texture colour is written as sampled, straight alpha.
  virtual Image render(const RenderRequest& request) = 0;
  // Several renders at once (a stroke's new patches): what render() of each would draw, in
  // order, up to the rounding of clipping; an implementation may draw them in one pass. The
  // same list always gives the same images.
  virtual std::vector<Image> render_all(const std::vector<RenderRequest>& requests) {
    std::vector<Image> out;
    out.reserve(requests.size());
    for (const RenderRequest& r : requests) out.push_back(render(r));
    return out;
  }
  // Drops any cached texture of a patch (by Patch::texture_key) that no longer exists.
  virtual void forget_patch(uint64_t texture_key) {}
  // Makes these patches' textures resident ahead of their first use: a model's imported
  // texture at load, whose upload would otherwise fall on the first stroke (15 ms for spot's
  // 1024² texture on llvmpipe). A hint: an implementation may do nothing.
  virtual void prepare(const std::vector<PatchPtr>& patches) {}
  // What renders ("llvmpipe (LLVM 15.0.6, 256 bits)", the GPU's name), for logs and /api.
  virtual std::string name() const { return {}; }
};

// Makes a renderer on the calling thread (which then owns it); null + *error when none can be
// made. The service takes one so that it needs no GL itself (EglRenderer::factory()).
using RendererFactory = std::function<std::unique_ptr<Renderer>(std::string* error)>;

}  // namespace chameleon
