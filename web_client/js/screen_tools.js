// The screen tools' feedback (PROTOCOL.md §4.1 "Screen tools"): blur, smudge and clone blend the
// surface towards what the view shows, transformed, as the engine does. What the view shows is
// the paint's colour (flat, no light) drawn into `base` when the stroke begins; the source the
// overlay composites is that, blurred on the GPU (a separable Gaussian over the model's pixels
// only), shifted by the clone's offset, or smudged on the CPU dab by dab as the stroke grows.
import * as THREE from 'three';
import { camera, model, renderer } from './view.js';

const rtOpts = { depthBuffer: true, stencilBuffer: false, minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, generateMipmaps: false };
const base = new THREE.WebGLRenderTarget(1, 1, rtOpts);
const pass = [new THREE.WebGLRenderTarget(1, 1, rtOpts), new THREE.WebGLRenderTarget(1, 1, rtOpts)];
const quadCam = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
const blurMaterial = new THREE.ShaderMaterial({
  vertexShader: 'varying vec2 vUv; void main() { vUv = position.xy * 0.5 + 0.5; gl_Position = vec4(position.xy, 0.0, 1.0); }',
  fragmentShader: /* glsl */`
precision highp float;
uniform sampler2D src;
uniform vec2 texel;      // one pixel along the pass's axis, in uv
uniform float sigma;     // device px
uniform float last;      // 1: the second pass (back to straight colour, the model's pixels only)
uniform sampler2D mask;  // the unblurred view: off the model stays off it
varying vec2 vUv;
void main() {
  int r = int(ceil(3.0 * sigma));
  vec4 acc = vec4(0.0);
  float wsum = 0.0;
  for (int i = -192; i <= 192; i++) {
    if (i < -r || i > r) continue;
    float w = exp(-0.5 * float(i * i) / (sigma * sigma));
    vec4 c = texture2D(src, vUv + float(i) * texel);
    acc += w * (last > 0.5 ? c : vec4(c.rgb * c.a, c.a));   // premultiplied
    wsum += w;
  }
  acc /= wsum;
  if (last > 0.5) {
    if (texture2D(mask, vUv).a <= 0.0 || acc.a <= 0.0) { gl_FragColor = vec4(0.0); return; }
    gl_FragColor = vec4(acc.rgb / acc.a, 1.0);
  } else {
    gl_FragColor = acc;
  }
}`,
  uniforms: { src: { value: null }, texel: { value: new THREE.Vector2() }, sigma: { value: 3 }, last: { value: 0 }, mask: { value: null } },
  depthTest: false, depthWrite: false, blending: THREE.NoBlending,
});
const quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), blurMaterial);
quad.frustumCulled = false;
let smudgeTexture = null;

// The view's paint colour (no light, no feedback) into `base`.
function drawBase() {
  const size = renderer.getDrawingBufferSize(new THREE.Vector2());
  for (const t of [base, ...pass]) if (t.width !== size.x || t.height !== size.y) t.setSize(size.x, size.y);
  const shading = model.shading, on = model.material.uniforms.overlayOn.value;
  const prev = renderer.getRenderTarget(), prevColor = renderer.getClearColor(new THREE.Color()), prevAlpha = renderer.getClearAlpha();
  model.setShading('flat');
  model.material.uniforms.overlayOn.value = 0;
  renderer.setRenderTarget(base);
  renderer.setClearColor(0x000000, 0);
  renderer.clear(true, true, false);
  renderer.render(model.mesh, camera);
  model.setShading(shading);
  model.material.uniforms.overlayOn.value = on;
  renderer.setRenderTarget(prev);
  renderer.setClearColor(prevColor, prevAlpha);
  return size;
}

function blurBase(sigma, size) {
  const prev = renderer.getRenderTarget();
  const u = blurMaterial.uniforms;
  u.sigma.value = sigma;
  u.mask.value = base.texture;
  for (let k = 0; k < 2; k++) {
    u.src.value = k ? pass[0].texture : base.texture;
    u.texel.value.set(k ? 0 : 1 / size.x, k ? 1 / size.y : 0);
    u.last.value = k;
    renderer.setRenderTarget(pass[k]);
    renderer.render(quad, quadCam);
  }
  renderer.setRenderTarget(prev);
  return pass[1].texture;
}

// Smudge on the CPU: the base read back once, then dabs laid as the stroke grows (the engine's
// smudge_box: pick up 1 - opacity of what is under the dab, lay down by opacity x coverage).
class Smudge {
  constructor(size, s, k) {
    this.w = size.x; this.h = size.y; this.k = k; this.s = s;
    const px = new Uint8Array(this.w * this.h * 4);
    renderer.readRenderTargetPixels(base, 0, 0, this.w, this.h, px);   // rows bottom-up
    this.px = new Float32Array(px.length);
    for (let i = 0; i < px.length; i += 4) {
      const a = px[i + 3] / 255;
      this.px[i] = px[i] / 255 * a; this.px[i + 1] = px[i + 1] / 255 * a; this.px[i + 2] = px[i + 2] / 255 * a; this.px[i + 3] = a;
    }
    this.r = s.radius * k;
    this.ir = Math.ceil(this.r + k);
    this.side = 2 * this.ir + 1;
    this.carried = new Float32Array(this.side * this.side * 4);
    this.step = Math.max(1, 0.125 * s.radius) * k;
    this.carry = 0;       // distance along the polyline since the last dab
    this.last = null;
    this.out = new Uint8Array(this.w * this.h * 4);
    this.dirty = null;
    this.write([0, 0, this.w, this.h]);
    this.texture = new THREE.DataTexture(this.out, this.w, this.h, THREE.RGBAFormat);
    this.texture.needsUpdate = true;
  }
  at(x, y) { return (((this.h - 1 - y) * this.w) + x) * 4; }   // y down to the bottom-up rows
  pickUp(p, keep) {
    const cx = Math.floor(p[0]), cy = Math.floor(p[1]), ir = this.ir;
    for (let dy = -ir; dy <= ir; dy++)
      for (let dx = -ir; dx <= ir; dx++) {
        const x = cx + dx, y = cy + dy, c = ((dy + ir) * this.side + dx + ir) * 4;
        const inside = x >= 0 && y >= 0 && x < this.w && y < this.h, i = inside ? this.at(x, y) : -1;
        for (let q = 0; q < 4; q++) this.carried[c + q] = keep * this.carried[c + q] + (1 - keep) * (inside ? this.px[i + q] : 0);
      }
  }
  lay(p) {
    const s = this.s, cx = Math.floor(p[0]), cy = Math.floor(p[1]), ir = this.ir, r = this.r;
    // What changed, for write(): the dabs' boxes.
    const box = [cx - ir, cy - ir, cx + ir + 1, cy + ir + 1], d = this.dirty;
    this.dirty = d ? [Math.min(d[0], box[0]), Math.min(d[1], box[1]), Math.max(d[2], box[2]), Math.max(d[3], box[3])] : box;
    const h = s.hardness === undefined ? 1 : s.hardness;
    for (let dy = -ir; dy <= ir; dy++)
      for (let dx = -ir; dx <= ir; dx++) {
        const x = cx + dx, y = cy + dy;
        if (x < 0 || y < 0 || x >= this.w || y >= this.h) continue;
        const i = this.at(x, y), c = ((dy + ir) * this.side + dx + ir) * 4;
        const pa = this.px[i + 3], ca = this.carried[c + 3];
        if (pa <= 0 || ca <= 0) continue;
        const d = Math.hypot(x + 0.5 - p[0], y + 0.5 - p[1]);
        let cov = Math.min(1, Math.max(0, (r - d) / this.k + 0.5));
        if (h < 1 && d > h * r) { const t = Math.min(1, Math.max(0, (d - h * r) / (r - h * r))); cov = Math.min(cov, 1 - t * t * (3 - 2 * t)); }
        const w = s.opacity * cov;
        if (w <= 0) continue;
        for (let q = 0; q < 4; q++) this.px[i + q] = (1 - w) * this.px[i + q] + w * this.carried[c + q] * (pa / ca);
      }
  }
  // Dabs along the points added (CSS px), every `step` device px.
  extend(points) {
    const k = this.k;
    for (const pt of points) {
      const p = [pt[0] * k, pt[1] * k];
      if (this.last && p[0] === this.last[0] && p[1] === this.last[1]) continue;
      if (!this.last) { this.last = p; this.pickUp(p, 0); continue; }
      const a = this.last, len = Math.hypot(p[0] - a[0], p[1] - a[1]);
      let t = this.step - this.carry;
      for (; t <= len; t += this.step) {
        const q = [a[0] + (p[0] - a[0]) * t / len, a[1] + (p[1] - a[1]) * t / len];
        this.pickUp(q, this.s.opacity);
        this.lay(q);
      }
      this.carry = len - (t - this.step);
      this.last = p;
    }
    if (!this.dirty) return;
    this.write(this.dirty);
    this.dirty = null;
    this.texture.needsUpdate = true;
  }
  // Straight 8-bit colour of the pixels in box [x0, x1) x [y0, y1) (y down) into `out`.
  write([x0, y0, x1, y1]) {
    for (let y = Math.max(0, y0); y < Math.min(this.h, y1); y++)
      for (let x = Math.max(0, x0); x < Math.min(this.w, x1); x++) {
        const i = this.at(x, y), a = this.px[i + 3];
        if (a <= 1e-4) { this.out[i + 3] = 0; continue; }
        for (let q = 0; q < 3; q++) this.out[i + q] = Math.min(255, Math.round(this.px[i + q] / a * 255));
        this.out[i + 3] = 255;
      }
  }
}

// The source for stroke `s` of a screen tool, drawn from the view as it is now: { texture,
// shift (device px, y down), weighted }, or null for a colour stroke.
export function sourceFor(s) {
  if (!s.tool || s.tool === 'paint' || !model.mesh) return null;
  const size = drawBase();
  const k = renderer.getPixelRatio();
  if (s.tool === 'blur') return { texture: blurBase(s.blur * k, size), shift: [0, 0], weighted: false };
  if (s.tool === 'clone') return { texture: base.texture, shift: [s.offset[0] * k, s.offset[1] * k], weighted: false };
  if (smudgeTexture) smudgeTexture.dispose();
  const sm = new Smudge(size, s, k);
  smudgeTexture = sm.texture;
  return { texture: sm.texture, shift: [0, 0], weighted: true, smudge: sm };
}
