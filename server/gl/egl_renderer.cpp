#include "egl_renderer.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GL/gl.h>
#include <GL/glext.h>

#include <cstdlib>
#include <cstring>
#include <list>
#include <unordered_map>
#include <vector>

#include <glm/gtc/type_ptr.hpp>

namespace chameleon {

namespace {

// Move-only owners of GL names (magnum's habit): the destructor releases the name.
template <void (*Del)(GLsizei, const GLuint*)>
class GlName {
 public:
  GlName() = default;
  explicit GlName(GLuint n) : n_(n) {}
  GlName(GlName&& o) noexcept : n_(o.release()) {}
  GlName& operator=(GlName&& o) noexcept {
    reset(o.release());
    return *this;
  }
  GlName(const GlName&) = delete;
  GlName& operator=(const GlName&) = delete;
  ~GlName() { reset(0); }
  GLuint get() const { return n_; }
  GLuint release() {
    GLuint n = n_;
    n_ = 0;
    return n;
  }
  void reset(GLuint n) {
    if (n_) Del(1, &n_);
    n_ = n;
  }

 private:
  GLuint n_ = 0;
};
void del_tex(GLsizei n, const GLuint* p) { glDeleteTextures(n, p); }
void del_buf(GLsizei n, const GLuint* p) { glDeleteBuffers(n, p); }
void del_fbo(GLsizei n, const GLuint* p) { glDeleteFramebuffers(n, p); }
void del_rbo(GLsizei n, const GLuint* p) { glDeleteRenderbuffers(n, p); }
void del_vao(GLsizei n, const GLuint* p) { glDeleteVertexArrays(n, p); }
using Texture = GlName<del_tex>;
using Buffer = GlName<del_buf>;
using Framebuffer = GlName<del_fbo>;
using Renderbuffer = GlName<del_rbo>;
using VertexArray = GlName<del_vao>;

const char* kVertexShader = R"(#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 uvq;
uniform mat4 view_proj;
out vec3 v_uvq;
void main() {
  v_uvq = uvq;
  gl_Position = view_proj * vec4(position, 1.0);
})";

// Bright-light rendering (paper 4.1): texture colour only, no shading. Views sample bilinear;
// re-projection (RenderRequest::resample) samples Catmull-Rom, an interpolating cubic: a texel
// grid resampled at about its own density keeps its edges (bilinear halves the contrast of a
// one-texel line at half a texel's offset, and repeated re-projections compound it). Bilinear
// taps between texel pairs give the sixteen-tap filter (the weights are positive in the middle
// pair).
// Two programs, not a uniform branch: llvmpipe ran the cubic path's cost (34 ns a texel against
// 9) even when the branch skipped it. One-texel patches (flat colour) always take the plain one.
const char* kFragmentShader = R"(#version 330 core
in vec3 v_uvq;
uniform sampler2D tex;
out vec4 colour;
void main() { colour = texture(tex, v_uvq.xy / v_uvq.z); })";

const char* kCubicFragmentShader = R"(#version 330 core
in vec3 v_uvq;
uniform sampler2D tex;
out vec4 colour;
vec4 catmull_rom(vec2 uv) {
  vec2 size = vec2(textureSize(tex, 0));
  vec2 p = uv * size;
  vec2 t1 = floor(p - 0.5) + 0.5;
  vec2 f = p - t1;
  vec2 w0 = f * (-0.5 + f * (1.0 - 0.5 * f));
  vec2 w1 = 1.0 + f * f * (-2.5 + 1.5 * f);
  vec2 w2 = f * (0.5 + f * (2.0 - 1.5 * f));
  vec2 w3 = f * f * (-0.5 + 0.5 * f);
  vec2 w12 = w1 + w2;
  vec2 c0 = (t1 - 1.0) / size, c3 = (t1 + 2.0) / size, c12 = (t1 + w2 / w12) / size;
  // The four corner taps carry weights of at most 1/64 and are left out (five bilinear taps,
  // renormalised), as real-time renderers do for their temporal resolve.
  float a = w12.x * w0.y, b = w0.x * w12.y, c = w12.x * w12.y, d = w3.x * w12.y, e = w12.x * w3.y;
  vec4 r = texture(tex, vec2(c12.x, c0.y)) * a + texture(tex, vec2(c0.x, c12.y)) * b +
           texture(tex, c12) * c + texture(tex, vec2(c3.x, c12.y)) * d + texture(tex, vec2(c12.x, c3.y)) * e;
  return clamp(r / (a + b + c + d + e), 0.0, 1.0);
}
void main() { colour = catmull_rom(v_uvq.xy / v_uvq.z); })";

GLuint compile(GLenum type, const char* src, std::string* error) {
  GLuint s = glCreateShader(type);
  glShaderSource(s, 1, &src, nullptr);
  glCompileShader(s);
  GLint ok = 0;
  glGetShaderiv(s, GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[1024] = {};
    glGetShaderInfoLog(s, sizeof log, nullptr, log);
    *error = std::string("shader compile failed: ") + log;
    glDeleteShader(s);
    return 0;
  }
  return s;
}

std::string egl_error(const char* call) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%s failed (EGL error 0x%04x)", call, eglGetError());
  return buf;
}

}  // namespace

struct EglRenderer::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  std::string renderer_name, platform_name;
  GLuint program = 0, cubic_program = 0;
  GLint loc_view_proj = -1, loc_cubic_view_proj = -1;
  VertexArray vao;
  Buffer vbo;
  Framebuffer fbo;
  Renderbuffer color_rb, depth_rb;
  int fb_w = 0, fb_h = 0;

  // Patch textures, least recently used at the back.
  struct Cached {
    Texture tex;
    size_t bytes;
    std::list<PatchId>::iterator lru;
  };
  std::unordered_map<uint64_t, Cached> textures;
  std::list<uint64_t> lru;
  size_t texture_bytes = 0, texture_budget = size_t(128) << 20;

  ~Impl() {
    if (display != EGL_NO_DISPLAY) {
      textures.clear();
      vao.reset(0);
      vbo.reset(0);
      fbo.reset(0);
      color_rb.reset(0);
      depth_rb.reset(0);
      if (program) glDeleteProgram(program);
      if (cubic_program) glDeleteProgram(cubic_program);
      eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      if (context != EGL_NO_CONTEXT) eglDestroyContext(display, context);
      eglTerminate(display);
    }
  }

  bool open_display(std::string* error) {
    auto query_devices =
        reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(eglGetProcAddress("eglQueryDevicesEXT"));
    auto query_device_string = reinterpret_cast<PFNEGLQUERYDEVICESTRINGEXTPROC>(
        eglGetProcAddress("eglQueryDeviceStringEXT"));
    auto get_platform_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
        eglGetProcAddress("eglGetPlatformDisplayEXT"));
    if (query_devices && get_platform_display) {
      EGLDeviceEXT devices[16];
      EGLint n = 0;
      if (query_devices(16, devices, &n) && n > 0) {
        // First pass: hardware devices (skip Mesa's software device); second pass: any.
        for (int pass = 0; pass < 2 && display == EGL_NO_DISPLAY; ++pass) {
          for (EGLint i = 0; i < n; ++i) {
            const char* ext =
                query_device_string ? query_device_string(devices[i], EGL_EXTENSIONS) : nullptr;
            const bool software = ext && std::strstr(ext, "EGL_MESA_device_software");
            if (pass == 0 && software) continue;
            EGLDisplay d = get_platform_display(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr);
            if (d != EGL_NO_DISPLAY && eglInitialize(d, nullptr, nullptr)) {
              display = d;
              platform_name = software ? "EGL device (software)" : "EGL device";
              break;
            }
          }
        }
      }
    }
    if (display == EGL_NO_DISPLAY && get_platform_display) {
      EGLDisplay d = get_platform_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
      if (d != EGL_NO_DISPLAY && eglInitialize(d, nullptr, nullptr)) {
        display = d;
        platform_name = "Mesa surfaceless";
      }
    }
    if (display == EGL_NO_DISPLAY) {
      *error = egl_error("eglGetPlatformDisplayEXT/eglInitialize (device and surfaceless)");
      return false;
    }
    return true;
  }

  static GLuint link(const char* fragment, std::string* error) {
    GLuint vs = compile(GL_VERTEX_SHADER, kVertexShader, error);
    if (!vs) return 0;
    GLuint fs = compile(GL_FRAGMENT_SHADER, fragment, error);
    if (!fs) return glDeleteShader(vs), 0;
    GLuint p = glCreateProgram();
    glAttachShader(p, vs);
    glAttachShader(p, fs);
    glLinkProgram(p);
    glDeleteShader(vs);
    glDeleteShader(fs);
    GLint ok = 0;
    glGetProgramiv(p, GL_LINK_STATUS, &ok);
    if (!ok) {
      glDeleteProgram(p);
      *error = "shader link failed";
      return 0;
    }
    glUseProgram(p);
    glUniform1i(glGetUniformLocation(p, "tex"), 0);
    return p;
  }

  bool init(std::string* error) {
    if (!open_display(error)) return false;
    if (!eglBindAPI(EGL_OPENGL_API)) return *error = egl_error("eglBindAPI(EGL_OPENGL_API)"), false;
    const EGLint cfg_attr[] = {EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT,
                               EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8, EGL_NONE};
    EGLConfig cfg = nullptr;
    EGLint ncfg = 0;
    const bool have_cfg = eglChooseConfig(display, cfg_attr, &cfg, 1, &ncfg) && ncfg > 0;
    const EGLint ctx_attr[] = {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 3,
                               EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                               EGL_NONE};
    context = eglCreateContext(display, have_cfg ? cfg : EGL_NO_CONFIG_KHR, EGL_NO_CONTEXT, ctx_attr);
    if (context == EGL_NO_CONTEXT) return *error = egl_error("eglCreateContext(OpenGL 3.3 core)"), false;
    if (!eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, context))
      return *error = egl_error("eglMakeCurrent(no surface)"), false;
    if (const char* r = reinterpret_cast<const char*>(glGetString(GL_RENDERER))) renderer_name = r;

    program = link(kFragmentShader, error);
    if (!program) return false;
    cubic_program = link(kCubicFragmentShader, error);
    if (!cubic_program) return false;
    loc_view_proj = glGetUniformLocation(program, "view_proj");
    loc_cubic_view_proj = glGetUniformLocation(cubic_program, "view_proj");

    GLuint n = 0;
    glGenVertexArrays(1, &n);
    vao.reset(n);
    glGenBuffers(1, &n);
    vbo.reset(n);
    glBindVertexArray(vao.get());
    glBindBuffer(GL_ARRAY_BUFFER, vbo.get());
    glEnableVertexAttribArray(0);
    glEnableVertexAttribArray(1);
    glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 6 * sizeof(float), nullptr);
    glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, 6 * sizeof(float),
                          reinterpret_cast<void*>(3 * sizeof(float)));
    glGenFramebuffers(1, &n);
    fbo.reset(n);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glDisable(GL_CULL_FACE);  // both sides of every face
    glDisable(GL_BLEND);
    glDisable(GL_DITHER);
    return glGetError() == GL_NO_ERROR || (*error = "GL setup failed", false);
  }

  void ensure_framebuffer(int w, int h) {
    if (w <= fb_w && h <= fb_h) return;
    fb_w = std::max(w, fb_w);
    fb_h = std::max(h, fb_h);
    GLuint n = 0;
    glGenRenderbuffers(1, &n);
    color_rb.reset(n);
    glBindRenderbuffer(GL_RENDERBUFFER, color_rb.get());
    glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, fb_w, fb_h);
    glGenRenderbuffers(1, &n);
    depth_rb.reset(n);
    glBindRenderbuffer(GL_RENDERBUFFER, depth_rb.get());
    glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT24, fb_w, fb_h);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo.get());
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, color_rb.get());
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, depth_rb.get());
  }

  GLuint texture_for(const PatchPtr& patch) {
    auto it = textures.find(patch->texture_key);
    if (it != textures.end()) {
      lru.splice(lru.begin(), lru, it->second.lru);
      return it->second.tex.get();
    }
    const Image& img = patch->image;
    GLuint n = 0;
    glGenTextures(1, &n);
    glBindTexture(GL_TEXTURE_2D, n);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    // Image rows are top first and v = 0 is the top row, so row 0 uploads at t = 0 as is.
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, img.width, img.height, 0, GL_RGBA, GL_UNSIGNED_BYTE,
                 img.pixels.data());
    const size_t bytes = size_t(img.width) * size_t(img.height) * 4;
    lru.push_front(patch->texture_key);
    textures.emplace(patch->texture_key, Cached{Texture(n), bytes, lru.begin()});
    texture_bytes += bytes;
    evict();
    return n;
  }

  void evict() {
    // Keep at least the most recent few so a single large draw never thrashes its own textures.
    while (texture_bytes > texture_budget && lru.size() > 64) {
      uint64_t id = lru.back();
      lru.pop_back();
      auto it = textures.find(id);
      texture_bytes -= it->second.bytes;
      textures.erase(it);
    }
  }

  void forget(uint64_t id) {
    auto it = textures.find(id);
    if (it == textures.end()) return;
    lru.erase(it->second.lru);
    texture_bytes -= it->second.bytes;
    textures.erase(it);
  }
};

EglRenderer::EglRenderer() : impl_(std::make_unique<Impl>()) {}
EglRenderer::~EglRenderer() = default;

std::unique_ptr<EglRenderer> EglRenderer::create(std::string* error) {
  std::string local;
  if (!error) error = &local;
  // Mesa llvmpipe: rasterise on the calling thread. Re-projection renders are small (a few
  // thousand texels) and many; handing each to rasteriser threads and waiting for them cost
  // more than the rasterising (bench_paint: armadillo median 1.37 -> 1.17 ms; docs/FINDINGS.md).
  // Ignored by other drivers; an LP_NUM_THREADS already set wins.
  ::setenv("LP_NUM_THREADS", "0", 0);
  std::unique_ptr<EglRenderer> r(new EglRenderer());
  if (!r->impl_->init(error)) return nullptr;
  return r;
}

const std::string& EglRenderer::gl_renderer() const { return impl_->renderer_name; }
const std::string& EglRenderer::platform() const { return impl_->platform_name; }
void EglRenderer::set_texture_budget(size_t bytes) {
  impl_->texture_budget = bytes;
  impl_->evict();
}
void EglRenderer::forget_patch(uint64_t key) { impl_->forget(key); }

Image EglRenderer::render(const RenderRequest& req) {
  Impl& m = *impl_;
  Image out(req.width, req.height);
  if (req.width <= 0 || req.height <= 0) return out;
  m.ensure_framebuffer(req.width, req.height);
  glBindFramebuffer(GL_FRAMEBUFFER, m.fbo.get());
  glViewport(0, 0, req.width, req.height);
  // The framebuffer is as large as the largest render so far: clear only this render's corner
  // (an unscissored clear of a 4096² buffer for every small patch cost more than the patch).
  glEnable(GL_SCISSOR_TEST);
  glScissor(0, 0, req.width, req.height);
  glClearColor(0, 0, 0, 0);
  glClearDepth(1.0);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  if (req.depth_test) {
    glEnable(GL_DEPTH_TEST);
    glDepthFunc(GL_LEQUAL);
  } else {
    glDisable(GL_DEPTH_TEST);
  }
  const glm::mat4 vp = req.proj * req.view;
  glUseProgram(m.cubic_program);
  glUniformMatrix4fv(m.loc_cubic_view_proj, 1, GL_FALSE, glm::value_ptr(vp));
  glUseProgram(m.program);
  glUniformMatrix4fv(m.loc_view_proj, 1, GL_FALSE, glm::value_ptr(vp));
  GLuint bound = m.program;
  glBindVertexArray(m.vao.get());
  glBindBuffer(GL_ARRAY_BUFFER, m.vbo.get());
  size_t total = 0;
  for (const RenderBatch& b : req.batches) total += b.corners.size();
  glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(total * sizeof(float)), nullptr, GL_STREAM_DRAW);
  size_t offset = 0;
  for (const RenderBatch& b : req.batches) {
    glBufferSubData(GL_ARRAY_BUFFER, GLintptr(offset * sizeof(float)),
                    GLsizeiptr(b.corners.size() * sizeof(float)), b.corners.data());
    offset += b.corners.size();
  }
  glActiveTexture(GL_TEXTURE0);
  offset = 0;
  for (const RenderBatch& b : req.batches) {
    const GLsizei count = GLsizei(b.corners.size() / 6);
    if (count > 0 && b.patch) {
      const bool flat = size_t(b.patch->image.width) * size_t(b.patch->image.height) <= 1;
      const GLuint want = req.resample && !flat ? m.cubic_program : m.program;
      if (want != bound) glUseProgram(bound = want);
      glBindTexture(GL_TEXTURE_2D, m.texture_for(b.patch));
      glDrawArrays(GL_TRIANGLES, GLint(offset / 6), count);
    }
    offset += b.corners.size();
  }
  glReadPixels(0, 0, req.width, req.height, GL_RGBA, GL_UNSIGNED_BYTE, out.pixels.data());
  // glReadPixels returns the bottom row first; images are top row first.
  const size_t row = size_t(req.width);
  for (int y = 0; y < req.height / 2; ++y)
    std::swap_ranges(out.pixels.begin() + ptrdiff_t(size_t(y) * row),
                     out.pixels.begin() + ptrdiff_t(size_t(y + 1) * row),
                     out.pixels.begin() + ptrdiff_t(size_t(req.height - 1 - y) * row));
  return out;
}

}  // namespace chameleon
