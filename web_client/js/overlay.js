// Stroke feedback before the server answers (paper §4.2). Strokes in flight are drawn into a
// screen-sized render target that the model's shader samples at each fragment's screen position,
// on the faces the stroke's walk keeps (walk.js): so the feedback lies on the surfaces the server
// will paint and nowhere else. The brush is the engine's (server/core/paint.cpp, cover_capsule):
// coverage clamp((r − d) / ramp + 0.5, 0, 1) at each pixel centre, d the distance to the
// polyline, maxed over its segments (a stroke composites once, however its segments overlap),
// then composited over with the stroke's colour and opacity. A stroke stays until the server's
// delta for it has been applied; strokes of another view are hidden. The pieces of one gesture
// composite once, as the engine does (paint.h, paint_capsule's `prior`): coverage C maxed over
// every piece in flight, C0 over the pieces already painted (their deltas shown), and the
// overlay adds (a C - a C0) / (1 - a C0): no bead where pieces meet or where a drag paused.
import * as THREE from 'three';

const segVertex = /* glsl */`
attribute vec4 seg;      // a.xy, b.xy in device pixels, y down
attribute vec4 scale;    // pen pressure at a and b: radius factors (xy), opacity factors (zw)
uniform vec2 viewport;   // device pixels
uniform float reach;
varying vec4 vSeg;
varying vec4 vScale;
void main() {
  vSeg = seg;
  vScale = scale;
  // position.xy in 0..1 across the segment's box grown by reach.
  vec2 lo = min(seg.xy, seg.zw) - reach, hi = max(seg.xy, seg.zw) + reach;
  vec2 p = mix(lo, hi, position.xy);
  gl_Position = vec4(p.x / viewport.x * 2.0 - 1.0, 1.0 - p.y / viewport.y * 2.0, 0.0, 1.0);
}`;
const segFragment = /* glsl */`
precision highp float;
uniform vec2 viewport;
uniform float radius;
uniform float ramp;
uniform float hardness;
uniform float painted;   // 1: a piece already painted (its coverage also goes to G, the prior C0)
varying vec4 vSeg;
varying vec4 vScale;
void main() {
  vec2 p = vec2(gl_FragCoord.x, viewport.y - gl_FragCoord.y);   // pixel centre, y down
  vec2 a = vSeg.xy, ab = vSeg.zw - vSeg.xy;
  float l2 = dot(ab, ab);
  float t = l2 > 0.0 ? clamp(dot(p - a, ab) / l2, 0.0, 1.0) : 0.0;
  float d = length(p - a - ab * t);
  // Pen pressure: the radius and opacity at the nearest point of the segment (cover_capsule).
  float r = radius * mix(vScale.x, vScale.y, t), o = mix(vScale.z, vScale.w, t);
  if (r <= 0.0) discard;
  float c = clamp((r - d) / ramp + 0.5, 0.0, 1.0);
  // The engine's falloff (brush_coverage): from hardness * radius to the rim.
  if (hardness < 1.0 && d > hardness * r) c = min(c, 1.0 - smoothstep(hardness * r, r, d));
  c *= o;
  gl_FragColor = vec4(c, c * painted, 0.0, c);
}`;
const compVertex = /* glsl */`
varying vec2 vUv;
void main() { vUv = position.xy * 0.5 + 0.5; gl_Position = vec4(position.xy, 0.0, 1.0); }`;
const compFragment = /* glsl */`
precision highp float;
uniform sampler2D cover;
uniform vec3 color;
uniform float opacity;
uniform float checker;   // the eraser over an imported texture (which this client does not hold)
uniform sampler2D src;   // the screen tools (screen_tools.js): what the view shows, transformed
uniform float srcOn;     // 1: blend towards src, 2: src carries the brush's falloff (smudge)
uniform vec2 shift;      // where src is read, relative to the pixel (device px, GL's y up)
uniform vec2 size;       // the target, device px
varying vec2 vUv;
void main() {
  vec2 cov = texture2D(cover, vUv).rg;
  float a1 = cov.r * opacity, a0 = cov.g * opacity;
  // What the pieces in flight add over those of the same gesture already painted.
  float a = a1 > a0 ? (a1 - a0) / max(1e-6, 1.0 - a0) : 0.0;
  vec3 c = color;
  if (srcOn > 0.5) {
    vec4 s = texture2D(src, (gl_FragCoord.xy + shift) / size);
    if (s.a <= 0.0) a = 0.0;   // off the model there: left as it is
    c = s.rgb;
    if (srcOn > 1.5) a = cov.r > 0.0 && s.a > 0.0 ? 1.0 : 0.0;
  }
  if (checker > 0.5) {
    // A light checkerboard, the usual picture of "erased": the texture comes back with the result.
    vec2 q = floor(gl_FragCoord.xy / 6.0);
    c = mod(q.x + q.y, 2.0) < 1.0 ? vec3(0.93) : vec3(0.72);
  }
  gl_FragColor = vec4(c * a, a);   // premultiplied: composited "over" by the blending
}`;

export class Overlay {
  constructor(renderer) {
    this.renderer = renderer;
    this.current = null;
    this.pending = new Set();
    this.painted = new Set();   // pieces whose delta is shown, kept while their gesture goes on
    this.view = 0;
    this.dpr = 1;
    this.active = false;
    this.dirty = true;
    const opts = { depthBuffer: false, stencilBuffer: false, minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, generateMipmaps: false };
    this.target = new THREE.WebGLRenderTarget(1, 1, opts);
    this.cover = new THREE.WebGLRenderTarget(1, 1, opts);
    this.texture = this.target.texture;
    this.camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
    this.segMaterial = new THREE.ShaderMaterial({
      vertexShader: segVertex, fragmentShader: segFragment,
      uniforms: { viewport: { value: new THREE.Vector2(1, 1) }, reach: { value: 1 }, radius: { value: 1 }, ramp: { value: 1 }, hardness: { value: 1 }, painted: { value: 0 } },
      blending: THREE.CustomBlending, blendEquation: THREE.MaxEquation, blendSrc: THREE.OneFactor, blendDst: THREE.OneFactor,
      depthTest: false, depthWrite: false, side: THREE.DoubleSide,
    });
    this.compMaterial = new THREE.ShaderMaterial({
      vertexShader: compVertex, fragmentShader: compFragment,
      uniforms: { cover: { value: this.cover.texture }, color: { value: new THREE.Vector3() }, opacity: { value: 1 }, checker: { value: 0 },
                  src: { value: null }, srcOn: { value: 0 }, shift: { value: new THREE.Vector2() }, size: { value: new THREE.Vector2(1, 1) } },
      blending: THREE.CustomBlending, blendEquation: THREE.AddEquation, blendSrc: THREE.OneFactor, blendDst: THREE.OneMinusSrcAlphaFactor,
      depthTest: false, depthWrite: false, side: THREE.DoubleSide,
    });
    this.quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), this.compMaterial);
    this.quad.frustumCulled = false;
    this.scene = new THREE.Scene();
  }

  setSize(w, h, dpr) {
    this.dpr = dpr;
    const W = Math.max(1, Math.round(w * dpr)), H = Math.max(1, Math.round(h * dpr));
    this.target.setSize(W, H);
    this.cover.setSize(W, H);
    this.segMaterial.uniforms.viewport.value.set(W, H);
    this.active = true;   // clear the resized target once
    this.redraw();
  }

  setCurrent(stroke) { this.current = stroke; this.redraw(); }
  addPending(s) { this.pending.add(s); this.redraw(); return s; }
  // Its delta is shown: it is part of the picture now, and the prior of its gesture's later pieces.
  removePending(s) { this.pending.delete(s); if (s.gesture) this.painted.add(s); this.redraw(); }
  setView(v) { if (v !== this.view) { this.view = v; this.redraw(); } }

  shown() {
    const out = [...this.pending].filter((s) => s.view === this.view && s.points.length);
    if (this.current && this.current.points.length && this.current.view === this.view) out.push(this.current);
    return out;
  }

  redraw() {
    if (!this.shown().length && !this.active) return;   // empty and already drawn empty
    this.dirty = true;
  }

  anyLaser() { return this.shown().some((s) => s.laser); }

  // Draws the strokes in flight into the target (called before the frame is rendered).
  upload() {
    this.dirty = false;
    const r = this.renderer;
    const strokes = this.shown();
    const prevTarget = r.getRenderTarget(), prevColor = r.getClearColor(new THREE.Color()), prevAlpha = r.getClearAlpha();
    const autoClear = r.autoClear;
    r.autoClear = false;
    r.setClearColor(0x000000, 0);
    r.setRenderTarget(this.target);
    r.clear(true, false, false);
    // Strokes by gesture: each group composites once, over the pieces of it already painted.
    const live = new Set(strokes.map((s) => s.gesture).filter((g) => g));
    for (const p of this.painted) if (!live.has(p.gesture)) this.painted.delete(p);
    const groups = new Map();
    for (const s of strokes) {
      const key = s.gesture || s;
      if (!groups.has(key)) groups.set(key, { first: s, pieces: [] });
      groups.get(key).pieces.push(s);
    }
    for (const p of this.painted) if (p.view === this.view && groups.has(p.gesture)) groups.get(p.gesture).pieces.push({ ...p, isPainted: true });
    for (const { first, pieces } of groups.values()) {
      r.setRenderTarget(this.cover);
      r.clear(true, false, false);
      for (const s of pieces) this.coverPiece(s);
      this.composite(first);
    }
    this.active = strokes.length > 0;
    r.setRenderTarget(prevTarget);
    r.setClearColor(prevColor, prevAlpha);
    r.autoClear = autoClear;
  }

  // 1. A piece's coverage into the cover target (R: every piece, G: painted ones), maxed over its
  // segments and over the other pieces of its gesture.
  coverPiece(s) {
    const r = this.renderer;
    const k = this.dpr, pts = s.points;
    const n = pts.length === 1 ? 1 : pts.length - 1;
    const seg = new Float32Array(24 * n), scale = new Float32Array(24 * n), pos = new Float32Array(18 * n);
    const corners = [0, 0, 1, 0, 1, 1, 0, 0, 1, 1, 0, 1];
    // Pen pressure (a third number per point) drives size, opacity or both, as s.pen says.
    const bySize = s.pen === 'size' || s.pen === 'both', byOpacity = s.pen === 'opacity' || s.pen === 'both';
    const pr = (q) => (q.length > 2 ? q[2] : 1);
    for (let i = 0; i < n; i++) {
      const a = pts[i], b = pts.length === 1 ? pts[0] : pts[i + 1];
      const sc = [bySize ? pr(a) : 1, bySize ? pr(b) : 1, byOpacity ? pr(a) : 1, byOpacity ? pr(b) : 1];
      for (let v = 0; v < 6; v++) {
        seg.set([a[0] * k, a[1] * k, b[0] * k, b[1] * k], 24 * i + 4 * v);
        scale.set(sc, 24 * i + 4 * v);
        pos.set([corners[2 * v], corners[2 * v + 1], 0], 18 * i + 3 * v);
      }
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    g.setAttribute('seg', new THREE.BufferAttribute(seg, 4));
    g.setAttribute('scale', new THREE.BufferAttribute(scale, 4));
    const mesh = new THREE.Mesh(g, this.segMaterial);
    mesh.frustumCulled = false;
    const u = this.segMaterial.uniforms;
    u.radius.value = s.radius * k;
    // The engine ramps over one texel, then the view resamples the patch: the edge seen is
    // about 1 px + half a texel soft (s.ramp, from the patch density the stroke will get).
    u.ramp.value = (s.ramp || 1.5) * k;
    u.reach.value = s.radius * k + 2 * k;
    u.hardness.value = s.hardness === undefined ? 1 : s.hardness;
    u.painted.value = s.isPainted ? 1 : 0;
    this.scene.add(mesh);
    r.render(this.scene, this.camera);
    this.scene.remove(mesh);
    g.dispose();
  }

  // 2. A gesture's pieces in flight composited over what is drawn already, with its colour and
  // opacity.
  composite(s) {
    const r = this.renderer;
    // The colour as sent (no colour management: the atlas holds sRGB bytes as they are).
    // The eraser shows what it brings back: the base colour when that is one colour.
    const flatBase = s.erase && typeof s.eraser === 'string' && s.eraser[0] === '#';
    const hex = parseInt((s.erase ? (flatBase ? s.eraser : '#ffffff') : s.color).slice(1), 16);
    this.compMaterial.uniforms.color.value.set((hex >> 16 & 255) / 255, (hex >> 8 & 255) / 255, (hex & 255) / 255);
    this.compMaterial.uniforms.checker.value = s.erase && !flatBase ? 1 : 0;
    this.compMaterial.uniforms.opacity.value = s.opacity;
    const u = this.compMaterial.uniforms, src = s.source;
    u.srcOn.value = src ? (src.weighted ? 2 : 1) : 0;
    u.src.value = src ? src.texture : null;
    if (src) u.shift.value.set(src.shift[0], -src.shift[1]);
    u.size.value.set(this.target.width, this.target.height);
    r.setRenderTarget(this.target);
    this.scene.add(this.quad);
    r.render(this.scene, this.camera);
    this.scene.remove(this.quad);
  }
}
