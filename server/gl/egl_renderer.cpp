#include "egl_renderer.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GL/gl.h>
#include <GL/glext.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <list>
#include <tuple>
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

// Every patch is sampled through its "frame": a texel coordinate p inside the patch (0..w,
// 0..h) reads the GL texture at (frame.xy + p) * frame.zw. A patch with a texture of its own
// has frame (0, 0, 1/w, 1/h); a small patch shares an atlas page (power-of-two sized) with
// others and has frame (its corner inside the page, 1/page size). Coordinates are rounded to
// 1/256 texel first, so that the sum and the power-of-two scale are exact in float: a patch
// samples the same wherever the cache put it (renders stay deterministic, a replay equals the
// original). p is clamped to one texel past the patch; atlas copies repeat their edge texels
// far enough beyond that (kBorder) that every tap reads what CLAMP_TO_EDGE would.
// Several targets can be drawn in one pass (render_all): each has its own matrix and a region
// of the framebuffer; clip distances keep its triangles inside its region, as its viewport
// would.
const char* kVertexShader = R"(#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 uvq;
layout(location = 2) in vec4 frame;
layout(location = 3) in vec2 size;
layout(location = 4) in float target;
uniform mat4 view_proj[32];
uniform vec4 region[32];  // the target's region in normalised device coordinates: scale, offset (x, y)
out vec3 v_uvq;
flat out vec4 v_frame;
flat out vec2 v_size;
void main() {
  v_uvq = uvq;
  v_frame = frame;
  v_size = size;
  int t = int(target);
  vec4 c = view_proj[t] * vec4(position, 1.0);
  vec4 r = region[t];
  gl_ClipDistance[0] = c.w + c.x;
  gl_ClipDistance[1] = c.w - c.x;
  gl_ClipDistance[2] = c.w + c.y;
  gl_ClipDistance[3] = c.w - c.y;
  gl_Position = vec4(c.x * r.x + c.w * r.y, c.y * r.z + c.w * r.w, c.z, c.w);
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
flat in vec4 v_frame;
flat in vec2 v_size;
uniform sampler2D tex;
out vec4 colour;
void main() {
  vec2 p = clamp(v_uvq.xy / v_uvq.z * v_size, vec2(-1.0), v_size + 1.0);
  p = floor(p * 256.0 + 0.5) / 256.0;
  colour = texture(tex, (v_frame.xy + p) * v_frame.zw);
})";

const char* kCubicFragmentShader = R"(#version 330 core
in vec3 v_uvq;
flat in vec4 v_frame;
flat in vec2 v_size;
uniform sampler2D tex;
out vec4 colour;
vec4 tap(vec2 c) { return texture(tex, (v_frame.xy + c) * v_frame.zw); }
void main() {
  vec2 p = clamp(v_uvq.xy / v_uvq.z * v_size, vec2(-1.0), v_size + 1.0);
  p = floor(p * 256.0 + 0.5) / 256.0;
  vec2 t1 = floor(p - 0.5) + 0.5;
  vec2 f = p - t1;
  // Magnifying a coarse patch (a source texel over more than two target texels), bilinear is what
  // every view of it showed: keep that look rather than the cubic's (which differs by up to a
  // tenth of the contrast between texels there). The weights blend towards the linear ones
  // (0, 1 - f, f, 0), so it costs no extra tap.
  float s = smoothstep(0.3, 0.5, max(length(dFdx(p)), length(dFdy(p))));
  vec2 w0 = s * (f * (-0.5 + f * (1.0 - 0.5 * f)));
  vec2 w1 = mix(1.0 - f, 1.0 + f * f * (-2.5 + 1.5 * f), s);
  vec2 w2 = mix(f, f * (0.5 + f * (2.0 - 1.5 * f)), s);
  vec2 w3 = s * (f * f * (-0.5 + 0.5 * f));
  vec2 w12 = w1 + w2;
  vec2 c0 = t1 - 1.0, c3 = t1 + 2.0, c12 = t1 + floor(w2 / w12 * 256.0 + 0.5) / 256.0;
  // The four corner taps carry weights of at most 1/64 and are left out (five bilinear taps,
  // renormalised), as real-time renderers do for their temporal resolve.
  float a = w12.x * w0.y, b = w0.x * w12.y, c = w12.x * w12.y, d = w3.x * w12.y, e = w12.x * w3.y;
  vec4 r = tap(vec2(c12.x, c0.y)) * a + tap(vec2(c0.x, c12.y)) * b + tap(c12) * c +
           tap(vec2(c3.x, c12.y)) * d + tap(vec2(c12.x, c3.y)) * e;
  colour = clamp(r / (a + b + c + d + e), 0.0, 1.0);
})";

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
  GLint loc_view_proj = -1, loc_cubic_view_proj = -1, loc_region = -1, loc_cubic_region = -1;
  VertexArray vao;
  Buffer vbo;
  Framebuffer fbo;
  Renderbuffer color_rb, depth_rb;
  int fb_w = 0, fb_h = 0;

  // GPU copies of patches. A "unit" is one GL texture: an atlas page shared by small patches,
  // or a large patch's own texture. One draw call covers every batch of a unit (llvmpipe pays
  // ~20 us a draw for texture and state changes, which was most of a long session's
  // re-projection time). Units are evicted least recently used first, never one the current
  // render has used.
  struct Unit {
    Texture tex;
    size_t bytes = 0;
    bool page = false;
    struct Shelf {
      int y, h, x;
    };
    std::vector<Shelf> shelves;
    int next_y = 0;
    std::vector<uint64_t> keys;  // patches placed in it (some may be forgotten since)
    size_t live = 0;             // of which still placed
    uint64_t used_in = 0;        // the render that last used it
    std::list<uint64_t>::iterator lru;
  };
  struct Placed {
    uint64_t unit;
    float ox, oy, sx, sy;  // the patch's frame (see the shaders)
  };
  std::unordered_map<uint64_t, Unit> units;
  std::unordered_map<uint64_t, Placed> placed;  // texture_key -> where
  std::list<uint64_t> lru;                      // unit ids, most recent first
  uint64_t next_unit = 1, render_id = 0;
  size_t texture_bytes = 0, texture_budget = size_t(128) << 20;

  ~Impl() {
    if (display != EGL_NO_DISPLAY) {
      units.clear();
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
    loc_region = glGetUniformLocation(program, "region");
    loc_cubic_region = glGetUniformLocation(cubic_program, "region");

    GLuint n = 0;
    glGenVertexArrays(1, &n);
    vao.reset(n);
    glGenBuffers(1, &n);
    vbo.reset(n);
    glBindVertexArray(vao.get());
    glBindBuffer(GL_ARRAY_BUFFER, vbo.get());
    // Per corner: position (3), u*q v*q q (3), the patch's frame (4) and size (2), target (1).
    for (GLuint a = 0; a < 5; ++a) glEnableVertexAttribArray(a);
    const GLsizei stride = kVertexFloats * sizeof(float);
    glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, stride, nullptr);
    glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(3 * sizeof(float)));
    glVertexAttribPointer(2, 4, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(6 * sizeof(float)));
    glVertexAttribPointer(3, 2, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(10 * sizeof(float)));
    glVertexAttribPointer(4, 1, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(12 * sizeof(float)));
    glGenFramebuffers(1, &n);
    fbo.reset(n);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glDisable(GL_CULL_FACE);  // both sides of every face
    glDisable(GL_BLEND);
    glDisable(GL_DITHER);
    warm_pages();
    ensure_framebuffer(kFramebuffer, kFramebuffer);
    return glGetError() == GL_NO_ERROR || (*error = "GL setup failed", false);
  }

  // The framebuffer is made with the context (kFramebuffer square) and a larger target is drawn
  // in tiles of it: a new size is a fresh allocation the driver faults in (~25 ms for 1024² on
  // these machines, 50 ms and more past it), which once set a long session's p99. Only a pass
  // of several targets whose layout does not fit grows it (rare: render_all keeps its passes
  // inside it).
  void ensure_framebuffer(int w, int h) {
    if (w <= fb_w && h <= fb_h) return;
    fb_w = std::max((w + 511) & ~511, fb_w);
    fb_h = std::max((h + 511) & ~511, fb_h);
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

  static constexpr int kVertexFloats = 13;
  static constexpr int kMaxTargets = 32;  // the shaders' array size
  static constexpr int kPage = 1024;   // atlas page side, texels (4 MiB)
  static constexpr int kBorder = 4;    // repeated edge texels around an atlas copy
  static constexpr int kMaxAtlas = 256 - 2 * kBorder;  // larger patches get a texture of their own
  static constexpr int kPages = 6;
  static constexpr int kFramebuffer = 1024;

  void warm_pages() {
    for (int i = 0; i < kPages; ++i) create_page();
  }

  void touch(uint64_t id, Unit& u) {
    lru.splice(lru.begin(), lru, u.lru);
    u.used_in = render_id;
  }

  Unit& new_unit(uint64_t* id, bool page, size_t bytes) {
    *id = next_unit++;
    Unit& u = units[*id];
    GLuint n = 0;
    glGenTextures(1, &n);
    u.tex.reset(n);
    u.page = page;
    u.bytes = bytes;
    lru.push_front(*id);
    u.lru = lru.begin();
    texture_bytes += bytes;
    glBindTexture(GL_TEXTURE_2D, n);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    return u;
  }

  void drop_unit(uint64_t id) {
    auto it = units.find(id);
    if (it == units.end()) return;
    for (uint64_t k : it->second.keys) {
      auto p = placed.find(k);
      if (p != placed.end() && p->second.unit == id) placed.erase(p);
    }
    lru.erase(it->second.lru);
    texture_bytes -= it->second.bytes;
    units.erase(it);
  }

  // Shelf packing inside a page: the lowest shelf that fits, else a new shelf.
  static bool shelf_alloc(Unit& u, int w, int h, int* x, int* y) {
    Unit::Shelf* best = nullptr;
    for (Unit::Shelf& sh : u.shelves)
      if (sh.h >= h && sh.h <= h + h / 2 + 8 && sh.x + w <= kPage && (!best || sh.h < best->h)) best = &sh;
    if (!best) {
      const int sh_h = (h + 3) & ~3;
      if (u.next_y + sh_h > kPage) return false;
      u.shelves.push_back({u.next_y, sh_h, 0});
      u.next_y += sh_h;
      best = &u.shelves.back();
    }
    *x = best->x;
    *y = best->y;
    best->x += w;
    return true;
  }

  // A page with room for a w x h block. A new page is a fresh allocation the driver zeroes
  // (llvmpipe: ~11 ms for 4 MiB, page faults), where emptying one costs only the re-upload of
  // what is still drawn from it: the kPages pages are made with the context, and when all are
  // full the least recently used one this pass does not draw from is emptied and reused. Only a
  // pass that draws from every page makes one more.
  // A pass that draws from every page (late in a session a stroke's faces come from dozens of
  // patches) puts the copy in a texture of its own instead, a power of two on each side with the
  // copy at its corner: sampled exactly as a page copy is (the coordinates stay binary fractions,
  // the same edge texels around it), so the result never depends on where a patch is resident,
  // and it costs the copy's own bytes rather than a fresh 4 MiB page (11 ms of page faults).
  // Returns the unit and its scale (1 / side).
  uint64_t page_for(int w, int h, int* x, int* y, float* sx, float* sy) {
    *sx = *sy = 1.0f / float(kPage);
    for (uint64_t id : lru) {
      Unit& u = units.at(id);
      if (u.page && shelf_alloc(u, w, h, x, y)) return id;
    }
    for (auto it = lru.rbegin(); it != lru.rend(); ++it) {
      Unit& u = units.at(*it);
      if (!u.page || u.used_in == render_id) continue;
      const uint64_t id = *it;
      for (uint64_t k : u.keys) {
        auto p = placed.find(k);
        if (p != placed.end() && p->second.unit == id) placed.erase(p);
      }
      empty_page(u);
      shelf_alloc(u, w, h, x, y);
      return id;
    }
    int pw = 1, ph = 1;
    while (pw < w) pw *= 2;
    while (ph < h) ph *= 2;
    uint64_t id = 0;
    new_unit(&id, false, size_t(pw) * size_t(ph) * 4);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, pw, ph, 0, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
    *x = *y = 0;
    *sx = 1.0f / float(pw), *sy = 1.0f / float(ph);
    return id;
  }

  uint64_t create_page() {
    uint64_t id = 0;
    new_unit(&id, true, size_t(kPage) * kPage * 4);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, kPage, kPage, 0, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
    return id;
  }

  // The GL texture and frame a patch samples through, uploading it if it is not resident.
  std::pair<GLuint, Placed> texture_for(const PatchPtr& patch) {
    auto it = placed.find(patch->texture_key);
    if (it != placed.end()) {
      Unit& u = units.at(it->second.unit);
      touch(it->second.unit, u);
      return {u.tex.get(), it->second};
    }
    const Image& img = patch->image;
    Placed pl{};
    if (img.width <= kMaxAtlas && img.height <= kMaxAtlas) {
      const int bw = img.width + 2 * kBorder, bh = img.height + 2 * kBorder;
      int x = 0, y = 0;
      float sx = 0, sy = 0;
      pl.unit = page_for(bw, bh, &x, &y, &sx, &sy);
      // The copy with its edge texels repeated kBorder times on every side.
      scratch.resize(size_t(bw) * bh);
      for (int r = 0; r < bh; ++r) {
        const int sr = std::clamp(r - kBorder, 0, img.height - 1);
        const Rgba8* src = img.pixels.data() + size_t(sr) * img.width;
        Rgba8* dst = scratch.data() + size_t(r) * bw;
        std::fill(dst, dst + kBorder, src[0]);
        std::copy(src, src + img.width, dst + kBorder);
        std::fill(dst + kBorder + img.width, dst + bw, src[img.width - 1]);
      }
      Unit& u = units.at(pl.unit);
      glBindTexture(GL_TEXTURE_2D, u.tex.get());
      glTexSubImage2D(GL_TEXTURE_2D, 0, x, y, bw, bh, GL_RGBA, GL_UNSIGNED_BYTE, scratch.data());
      pl.ox = float(x + kBorder), pl.oy = float(y + kBorder);
      pl.sx = sx, pl.sy = sy;
      u.keys.push_back(patch->texture_key);
      ++u.live;
    } else {
      Unit& u = new_unit(&pl.unit, false, size_t(img.width) * size_t(img.height) * 4);
      // Image rows are top first and v = 0 is the top row, so row 0 uploads at t = 0 as is.
      glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, img.width, img.height, 0, GL_RGBA, GL_UNSIGNED_BYTE,
                   img.pixels.data());
      pl.ox = pl.oy = 0;
      pl.sx = 1.0f / float(img.width), pl.sy = 1.0f / float(img.height);
      u.keys.push_back(patch->texture_key);
    }
    placed[patch->texture_key] = pl;
    Unit& u = units.at(pl.unit);
    touch(pl.unit, u);
    evict();
    return {u.tex.get(), pl};
  }

  void evict() {
    // Never a unit the current render uses: a single large draw never thrashes its own textures.
    std::vector<uint64_t> victims;
    size_t bytes = texture_bytes;
    for (auto it = lru.rbegin(); bytes > texture_budget && it != lru.rend(); ++it) {
      const Unit& u = units.at(*it);
      if (u.used_in == render_id || u.page) continue;  // pages are reused, not dropped
      victims.push_back(*it);
      bytes -= u.bytes;
    }
    for (uint64_t id : victims) drop_unit(id);
  }

  void forget(uint64_t key) {
    auto it = placed.find(key);
    if (it == placed.end()) return;
    const uint64_t unit = it->second.unit;
    placed.erase(it);
    Unit& u = units.at(unit);
    if (!u.page) {
      drop_unit(unit);
      return;
    }
    // A page whose patches are all gone is emptied for reuse.
    if (--u.live == 0) empty_page(u);
  }

  static void empty_page(Unit& u) {
    u.keys.clear();
    u.shelves.clear();
    u.next_y = 0;
    u.live = 0;
  }
  // Draws targets side by side in one pass (regions packed in shelves, tallest first; the layout
  // depends only on the targets' sizes, so a pass is reproducible) and reads each one back.
  std::vector<Image> draw(const std::vector<const RenderRequest*>& ts, bool regions) {
    std::vector<Image> out;
    out.reserve(ts.size());
    for (const RenderRequest* t : ts) out.emplace_back(std::max(0, t->width), std::max(0, t->height));
    struct Region {
      int x = 0, y = 0;
    };
    std::vector<Region> at(ts.size());
    int fw = 0, fh = 0;
    if (!regions) {
      fw = ts[0]->width, fh = ts[0]->height;
    } else {
      std::vector<size_t> order(ts.size());
      size_t area = 0;
      int widest = 0;
      for (size_t i = 0; i < ts.size(); ++i) {
        order[i] = i;
        area += size_t(ts[i]->width) * size_t(ts[i]->height);
        widest = std::max(widest, ts[i]->width);
      }
      std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return ts[a]->height > ts[b]->height; });
      fw = std::max(widest, int(std::ceil(std::sqrt(double(area) * 1.25))));
      int x = 0, y = 0, row_h = 0;
      for (size_t i : order) {
        if (x + ts[i]->width > fw) x = 0, y += row_h, row_h = 0;
        at[i] = {x, y};
        x += ts[i]->width;
        row_h = std::max(row_h, ts[i]->height);
      }
      fh = y + row_h;
    }
    if (fw <= 0 || fh <= 0) return out;
    // One target larger than the framebuffer is drawn in tiles of it (each tile the same
    // triangles with the target's region moved by a whole number of pixels); a pass of several
    // targets is one tile.
    const bool tiled = !regions && (fw > fb_w || fh > fb_h);
    if (!tiled) ensure_framebuffer(fw, fh);
    const int vw = tiled ? std::min(fw, fb_w) : fw, vh = tiled ? std::min(fh, fb_h) : fh;
    glBindFramebuffer(GL_FRAMEBUFFER, fbo.get());
    glViewport(0, 0, vw, vh);
    // Clear only this pass's corner of the framebuffer (an unscissored clear of a large buffer
    // for every small patch cost more than the patch).
    glEnable(GL_SCISSOR_TEST);
    glScissor(0, 0, vw, vh);
    glClearColor(0, 0, 0, 0);
    glClearDepth(1.0);
    for (GLenum c = 0; c < 4; ++c) regions ? glEnable(GL_CLIP_DISTANCE0 + c) : glDisable(GL_CLIP_DISTANCE0 + c);

    std::vector<float> mats(ts.size() * 16), regs(ts.size() * 4);
    for (size_t i = 0; i < ts.size(); ++i) {
      const glm::mat4 vp = ts[i]->proj * ts[i]->view;
      std::memcpy(&mats[i * 16], glm::value_ptr(vp), 16 * sizeof(float));
    }
    // Target i's pixels land at (at[i].x, at[i].y) of the viewport (GL's rows, bottom first).
    auto set_regions = [&] {
      for (size_t i = 0; i < ts.size(); ++i) {
        const float sx = float(ts[i]->width) / float(vw), sy = float(ts[i]->height) / float(vh);
        const float ox = float(2 * at[i].x + ts[i]->width) / float(vw) - 1.0f;
        const float oy = float(2 * at[i].y + ts[i]->height) / float(vh) - 1.0f;
        const float r[4] = {sx, ox, sy, oy};
        std::memcpy(&regs[i * 4], r, sizeof r);
      }
      const GLsizei n = GLsizei(ts.size());
      glUseProgram(cubic_program);
      glUniform4fv(loc_cubic_region, n, regs.data());
      glUseProgram(program);
      glUniform4fv(loc_region, n, regs.data());
    };
    const GLsizei n = GLsizei(ts.size());
    glUseProgram(cubic_program);
    glUniformMatrix4fv(loc_cubic_view_proj, n, GL_FALSE, mats.data());
    glUseProgram(program);
    glUniformMatrix4fv(loc_view_proj, n, GL_FALSE, mats.data());
    glBindVertexArray(vao.get());
    glBindBuffer(GL_ARRAY_BUFFER, vbo.get());

    // Resolve every batch to its GL texture, then draw each part (underlays, the rest) one call
    // per texture and program.
    ++render_id;
    struct Draw {
      unsigned part;
      GLuint tex;
      bool cubic;
      size_t target, batch;
      Placed frame;
    };
    std::vector<Draw> draws;
    bool any_underlay = false;
    for (size_t t = 0; t < ts.size(); ++t) {
      const RenderRequest& req = *ts[t];
      const size_t underlay = req.depth_test ? req.batches.size() : std::min(req.underlay, req.batches.size());
      any_underlay |= underlay > 0;
      for (size_t i = 0; i < req.batches.size(); ++i) {
        const RenderBatch& b = req.batches[i];
        if (b.corners.size() < 18 || !b.patch) continue;
        auto [tex, frame] = texture_for(b.patch);
        const bool flat = size_t(b.patch->image.width) * size_t(b.patch->image.height) <= 1;
        // The underlay (a neighbour ring) only fills a patch's gutter: one bilinear tap is enough.
        draws.push_back({i < underlay ? 0u : 1u, tex, req.resample && !flat && i >= underlay, t, i, frame});
      }
    }
    // The depth-tested part is drawn in the request's order, batch by batch (consecutive batches
    // of one texture in one call): where surfaces tie in depth the later batch wins, whatever GL
    // texture each patch is resident in. Grouping by texture reordered them by GL name or by
    // which patches shared an atlas page, both of which follow what the renderer drew before (a
    // session on igea-tris painted other bytes after the renderer had served armadillo-50k and
    // Duck). The rest (a patch's own faces, which never overlap) is one call per texture.
    {
      std::unordered_map<GLuint, size_t> first;
      for (size_t k = 0; k < draws.size(); ++k) first.try_emplace(draws[k].tex, k);
      std::stable_sort(draws.begin(), draws.end(), [&](const Draw& a, const Draw& b) {
        if (a.part != b.part) return a.part < b.part;
        if (a.part == 0) return false;
        return std::make_tuple(first.at(a.tex), a.cubic) < std::make_tuple(first.at(b.tex), b.cubic);
      });
    }
    std::vector<float>& v = vertices;
    v.clear();
    struct Run {
      unsigned part;
      GLuint tex;
      bool cubic;
      GLint first;
      GLsizei count;
    };
    std::vector<Run> runs;
    for (const Draw& d : draws) {
      const RenderBatch& b = ts[d.target]->batches[d.batch];
      const Placed& f = d.frame;
      const float w = float(b.patch->image.width), h = float(b.patch->image.height), tf = float(d.target);
      const GLint first = GLint(v.size() / kVertexFloats);
      for (size_t c = 0; c + 6 <= b.corners.size(); c += 6) {
        v.insert(v.end(), b.corners.begin() + ptrdiff_t(c), b.corners.begin() + ptrdiff_t(c + 6));
        v.insert(v.end(), {f.ox, f.oy, f.sx, f.sy, w, h, tf});
      }
      const GLsizei count = GLint(v.size() / kVertexFloats) - first;
      if (!runs.empty() && runs.back().part == d.part && runs.back().tex == d.tex && runs.back().cubic == d.cubic)
        runs.back().count += count;
      else
        runs.push_back({d.part, d.tex, d.cubic, first, count});
    }
    glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(v.size() * sizeof(float)), v.data(), GL_STREAM_DRAW);
    glActiveTexture(GL_TEXTURE0);
    auto draw_runs = [&] {
      GLuint bound = 0;
      for (size_t r = 0; r < runs.size(); ++r) {
        const Run& run = runs[r];
        if (r == 0 || runs[r - 1].part != run.part) {
          if (run.part == 0 && (ts[0]->depth_test || any_underlay)) {
            glEnable(GL_DEPTH_TEST);
            glDepthFunc(GL_LEQUAL);
          } else {
            glDisable(GL_DEPTH_TEST);
          }
        }
        const GLuint want = run.cubic ? cubic_program : program;
        if (want != bound) glUseProgram(bound = want);
        glBindTexture(GL_TEXTURE_2D, run.tex);
        glDrawArrays(GL_TRIANGLES, run.first, run.count);
      }
    };
    if (!tiled) {
      set_regions();
      glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
      draw_runs();
      for (size_t t = 0; t < ts.size(); ++t) {
        Image& img = out[t];
        if (img.width <= 0 || img.height <= 0) continue;
        glReadPixels(at[t].x, at[t].y, img.width, img.height, GL_RGBA, GL_UNSIGNED_BYTE, img.pixels.data());
        // glReadPixels returns the bottom row first; images are top row first.
        const size_t row = size_t(img.width);
        for (int y = 0; y < img.height / 2; ++y)
          std::swap_ranges(img.pixels.begin() + ptrdiff_t(size_t(y) * row),
                           img.pixels.begin() + ptrdiff_t(size_t(y + 1) * row),
                           img.pixels.begin() + ptrdiff_t(size_t(img.height - 1 - y) * row));
      }
      return out;
    }
    Image& img = out[0];
    std::vector<Rgba8>& tile = scratch;
    tile.resize(size_t(vw) * size_t(vh));
    for (int y0 = 0; y0 < fh; y0 += vh)
      for (int x0 = 0; x0 < fw; x0 += vw) {
        at[0] = {-x0, -y0};
        set_regions();
        glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
        draw_runs();
        const int tw = std::min(vw, fw - x0), th = std::min(vh, fh - y0);
        glReadPixels(0, 0, tw, th, GL_RGBA, GL_UNSIGNED_BYTE, tile.data());
        for (int k = 0; k < th; ++k)  // GL row y0 + k is image row fh - 1 - (y0 + k)
          std::copy(tile.begin() + ptrdiff_t(size_t(k) * size_t(tw)), tile.begin() + ptrdiff_t(size_t(k + 1) * size_t(tw)),
                    img.pixels.begin() + ptrdiff_t(size_t(fh - 1 - y0 - k) * size_t(fw) + size_t(x0)));
      }
    return out;
  }

  std::vector<Rgba8> scratch;
  std::vector<float> vertices;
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
  r->warm_up();
  return r;
}

RendererFactory EglRenderer::factory() {
  return [](std::string* error) -> std::unique_ptr<Renderer> { return create(error); };
}

void EglRenderer::warm_up() {
  // Drivers compile shader variants on first use of each state (llvmpipe: 5-15 ms each): draw
  // what strokes and views draw once, with throwaway patches, so that a document's first
  // stroke costs what later ones do.
  auto patch = [](int w, int h) {
    auto p = std::make_shared<Patch>();
    p->image = Image(w, h, Rgba8{128, 128, 128, 255});
    return PatchPtr(p);
  };
  const PatchPtr flat = patch(1, 1), small = patch(8, 8), large = patch(300, 2);
  auto tri = [](float z) { return std::vector<float>{-1, -1, z, 0, 0, 1, 1, -1, z, 1, 0, 1, -1, 1, z, 0, 1, 1}; };
  RenderRequest a;
  a.width = a.height = 16;
  a.depth_test = false;
  a.resample = true;
  a.underlay = 1;
  a.batches = {{small, tri(0.1f)}, {flat, tri(0.0f)}, {small, tri(0.0f)}, {large, tri(0.0f)}};
  render_all({a, a});  // a stroke's patches: one pass, regions
  render(a);           // a lone patch
  RenderRequest v = a;
  v.depth_test = true;
  v.resample = false;
  render(v);           // a view
  for (const PatchPtr& p : {flat, small, large}) forget_patch(p->texture_key);
}

const std::string& EglRenderer::gl_renderer() const { return impl_->renderer_name; }
const std::string& EglRenderer::platform() const { return impl_->platform_name; }
void EglRenderer::set_texture_budget(size_t bytes) {
  impl_->texture_budget = bytes;
  impl_->evict();
}
void EglRenderer::forget_patch(uint64_t key) { impl_->forget(key); }
void EglRenderer::prepare(const std::vector<PatchPtr>& patches) {
  for (const PatchPtr& p : patches)
    if (p && !p->image.empty()) impl_->texture_for(p);
}

Image EglRenderer::render(const RenderRequest& req) {
  std::vector<Image> out = impl_->draw({&req}, false);
  return std::move(out[0]);
}

std::vector<Image> EglRenderer::render_all(const std::vector<RenderRequest>& reqs) {
  // Small targets share one pass (one clear, one synchronisation, a few draws: on llvmpipe a
  // pass has a fixed cost of ~60 us, and a stroke's patches are many and small); a large one
  // or a lone one has a pass of its own.
  std::vector<Image> out(reqs.size());
  std::vector<const RenderRequest*> group;
  std::vector<size_t> where;
  auto flush = [&] {
    if (group.empty()) return;
    std::vector<Image> got = impl_->draw(group, group.size() > 1);
    for (size_t k = 0; k < got.size(); ++k) out[where[k]] = std::move(got[k]);
    group.clear();
    where.clear();
  };
  size_t area = 0;
  for (size_t i = 0; i < reqs.size(); ++i) {
    const size_t a = size_t(std::max(0, reqs[i].width)) * size_t(std::max(0, reqs[i].height));
    // A pass's layout stays inside the framebuffer made with the context (no target wider or
    // taller than half of it, at most 0.6 of its area in all).
    const int half = Impl::kFramebuffer / 2;
    const bool alone = reqs[i].width > half || reqs[i].height > half || reqs[i].resample != reqs[0].resample ||
                       reqs[i].depth_test != reqs[0].depth_test;
    if (alone) {
      out[i] = render(reqs[i]);
      continue;
    }
    const size_t budget = size_t(Impl::kFramebuffer) * Impl::kFramebuffer * 3 / 5;
    if (group.size() == size_t(Impl::kMaxTargets) || area + a > budget) flush(), area = 0;
    group.push_back(&reqs[i]);
    where.push_back(i);
    area += a;
  }
  flush();
  return out;
}

}  // namespace chameleon
