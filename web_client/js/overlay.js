// Stroke feedback before the server answers (paper §4.2). Strokes in flight are drawn into a
// screen-sized render target that the model's shader samples at each fragment's screen position,
// on the faces the stroke's walk keeps (walk.js): so the feedback lies on the surfaces the server
// will paint and nowhere else. The brush is the engine's (server/core/paint.cpp, cover_capsule):
// coverage clamp((r − d) / ramp + 0.5, 0, 1) at each pixel centre, d the distance to the
// polyline, maxed over its segments (a stroke composites once, however its segments overlap),
// then composited over with the stroke's colour and opacity. A stroke stays until the server's
// delta for it has been applied; strokes of another view are hidden.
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
  gl_FragColor = vec4(c, c, c, c);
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
varying vec2 vUv;
void main() {
  float a = texture2D(cover, vUv).r * opacity;
  vec3 c = color;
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
      uniforms: { viewport: { value: new THREE.Vector2(1, 1) }, reach: { value: 1 }, radius: { value: 1 }, ramp: { value: 1 }, hardness: { value: 1 } },
      blending: THREE.CustomBlending, blendEquation: THREE.MaxEquation, blendSrc: THREE.OneFactor, blendDst: THREE.OneFactor,
      depthTest: false, depthWrite: false, side: THREE.DoubleSide,
    });
    this.compMaterial = new THREE.ShaderMaterial({
      vertexShader: compVertex, fragmentShader: compFragment,
      uniforms: { cover: { value: this.cover.texture }, color: { value: new THREE.Vector3() }, opacity: { value: 1 }, checker: { value: 0 } },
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
  removePending(s) { this.pending.delete(s); this.redraw(); }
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
    for (const s of strokes) {
      // 1. Coverage of this stroke, maxed over its segments.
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
      r.setRenderTarget(this.cover);
      r.clear(true, false, false);
      this.scene.add(mesh);
      r.render(this.scene, this.camera);
      this.scene.remove(mesh);
      g.dispose();
      // 2. Composited over what is drawn already, with its colour and opacity.
      // The colour as sent (no colour management: the atlas holds sRGB bytes as they are).
      // The eraser shows what it brings back: the base colour when that is one colour.
      const flatBase = s.erase && typeof s.eraser === 'string' && s.eraser[0] === '#';
      const hex = parseInt((s.erase ? (flatBase ? s.eraser : '#ffffff') : s.color).slice(1), 16);
      this.compMaterial.uniforms.color.value.set((hex >> 16 & 255) / 255, (hex >> 8 & 255) / 255, (hex & 255) / 255);
      this.compMaterial.uniforms.checker.value = s.erase && !flatBase ? 1 : 0;
      this.compMaterial.uniforms.opacity.value = s.opacity;
      r.setRenderTarget(this.target);
      this.scene.add(this.quad);
      r.render(this.scene, this.camera);
      this.scene.remove(this.quad);
    }
    this.active = strokes.length > 0;
    r.setRenderTarget(prevTarget);
    r.setClearColor(prevColor, prevAlpha);
    r.autoClear = autoClear;
  }
}
