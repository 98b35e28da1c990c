// Headless OpenGL through EGL: the EGL device platform (NVIDIA or Mesa), falling back to Mesa's
// surfaceless platform; no display, no window, rendering into a framebuffer object.
//
// Threading: an OpenGL context can be current on one thread at a time. The context is made
// current on the constructing thread; call render() only from that thread (the server has one
// GL thread that owns it). One EglRenderer per process is the intent.
#pragma once
#include <memory>
#include <string>

#include "render_api.h"

namespace chameleon {

class EglRenderer final : public Renderer {
 public:
  // Returns null and sets *error (the failing EGL/GL call) when no context can be made.
  static std::unique_ptr<EglRenderer> create(std::string* error);
  // create() as a RendererFactory (what the service is given).
  static RendererFactory factory();
  ~EglRenderer() override;
  EglRenderer(const EglRenderer&) = delete;
  EglRenderer& operator=(const EglRenderer&) = delete;

  Image render(const RenderRequest& request) override;
  std::vector<Image> render_all(const std::vector<RenderRequest>& requests) override;
  void forget_patch(uint64_t texture_key) override;
  void prepare(const std::vector<PatchPtr>& patches) override;

  // "llvmpipe (LLVM 15.0.6, 256 bits)" or the NVIDIA renderer string; and the platform used.
  const std::string& gl_renderer() const;
  std::string name() const override { return gl_renderer(); }
  const std::string& platform() const;

  // Limit on cached patch textures, bytes (least recently used are evicted).
  void set_texture_budget(size_t bytes);

 private:
  EglRenderer();
  void warm_up();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace chameleon
