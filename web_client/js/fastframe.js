// Frames while a stroke is drawn on a big model with a slow GPU (software WebGL: a 69k-face model
// took ~190 ms a frame, and pointer moves waited that long to be handled). The model is drawn
// once into a texture with, beside it, which face each pixel shows (and its soft shading); while
// only the stroke's feedback changes, a frame is one full-screen pass that puts the feedback over
// that picture on the pixels of the faces the stroke's walk keeps, as the model's own shader does
// (model.js chameleonColour). Anything else that asks for a frame (the camera, a delta, another
// painter's cursor) draws the model again. Not used for symmetry or on a fast GPU. In the lit
// view the feedback is put under the soft view's headlight, not the material's light (the
// result shows it lit when it lands).
import * as THREE from 'three';
import { SOFT_SHADE } from './model.js';

const idVertex = /* glsl */`
flat varying float vFace;
varying vec3 vNormal;
void main() {
  vFace = float(gl_VertexID / 3) + 1.0;   // non-indexed: three corners a face
  vNormal = normalMatrix * normal;
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}`;
const idFragment = /* glsl */`
precision highp float;
uniform float flatShade;
flat varying float vFace;
varying vec3 vNormal;
` + SOFT_SHADE + /* glsl */`
void main() {
  // The soft view's headlight (model.js), kept to put the feedback under it.
  float s = flatShade < 0.5 ? softShade(normalize(vNormal)) : 1.0;
  float f = vFace;
  gl_FragColor = vec4(mod(f, 256.0), mod(floor(f / 256.0), 256.0), floor(f / 65536.0), 0.0) / 255.0 + vec4(0.0, 0.0, 0.0, s);
}`;
const compVertex = /* glsl */`
void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }`;
const compFragment = /* glsl */`
precision highp float;
uniform sampler2D picture;
uniform sampler2D faces;
uniform sampler2D marks;
uniform sampler2D overlay;
uniform vec2 viewport;
uniform vec2 marksSize;
uniform float overlayOn;
void main() {
  vec2 uv = gl_FragCoord.xy / viewport;
  vec4 c = texture(picture, uv);
  vec4 id = texture(faces, uv);
  float f = floor(id.r * 255.0 + 0.5) + 256.0 * floor(id.g * 255.0 + 0.5) + 65536.0 * floor(id.b * 255.0 + 0.5);
  if (f > 0.5 && overlayOn > 0.5) {
    f -= 1.0;
    vec2 at = vec2(mod(f, marksSize.x), floor(f / marksSize.x));
    float fb = floor(texture(marks, (at + 0.5) / marksSize).r * 255.0 + 0.5);
    if (overlayOn > 1.5 || mod(fb, 2.0) > 0.5) {
      vec4 o = texture(overlay, uv);   // premultiplied, under the view's shading
      c.rgb = c.rgb * (1.0 - o.a) + o.rgb * id.a;
    }
  }
  gl_FragColor = c;
}`;

export class FastFrames {
  constructor(renderer, model, overlay) {
    this.renderer = renderer;
    this.model = model;
    this.overlay = overlay;
    const opts = { depthBuffer: true, stencilBuffer: false, generateMipmaps: false };
    this.picture = new THREE.WebGLRenderTarget(1, 1, { ...opts, samples: renderer.getContext().getContextAttributes().antialias ? 4 : 0 });
    this.faces = new THREE.WebGLRenderTarget(1, 1, { ...opts, minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter });
    this.idMaterial = new THREE.ShaderMaterial({ vertexShader: idVertex, fragmentShader: idFragment,
      uniforms: { flatShade: model.material.uniforms.flatShade }, side: THREE.DoubleSide,
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 });
    this.idMesh = new THREE.Mesh(new THREE.BufferGeometry(), this.idMaterial);
    this.idMesh.frustumCulled = false;
    this.idScene = new THREE.Scene();
    this.idScene.add(this.idMesh);
    this.marks = null;
    this.comp = new THREE.ShaderMaterial({ vertexShader: compVertex, fragmentShader: compFragment, depthTest: false, depthWrite: false,
      blending: THREE.NoBlending, uniforms: { picture: { value: this.picture.texture }, faces: { value: this.faces.texture },
        marks: { value: null }, overlay: { value: overlay.texture }, viewport: { value: new THREE.Vector2(1, 1) },
        marksSize: { value: new THREE.Vector2(1, 1) }, overlayOn: { value: 0 } } });
    this.quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), this.comp);
    this.quad.frustumCulled = false;
    this.quadScene = new THREE.Scene();
    this.quadScene.add(this.quad);
    this.quadCamera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
    this.valid = false;
    this.version = -1;   // model.topoVersion the picture was drawn at (face ids)
    this.after = [];     // what waits for the next picture (a piece's result taking its feedback's place)
    this.used = 0;       // frames drawn from the picture (tests, the bench)
  }

  // Per face, what model.fb says (1: the stroke's walk keeps it, 2: its mirror's), as a texture:
  // made again when the faces change, else only the faces markFeedback changed are copied.
  syncMarks() {
    const m = this.model, F = m.faces, W = 4096, H = Math.max(1, Math.ceil(F / W));
    const mark = (f) => (m.fbCount[f] ? 1 : 0) + (m.fbMirror[f] ? 2 : 0);
    if (!this.marks || this.marks.image.height !== H || this.marksVersion !== m.topoVersion || m.fbChanged.overflow) {
      if (this.marks) this.marks.dispose();
      this.marks = new THREE.DataTexture(new Uint8Array(W * H), W, H, THREE.RedFormat, THREE.UnsignedByteType);
      this.marks.minFilter = this.marks.magFilter = THREE.NearestFilter;
      this.comp.uniforms.marks.value = this.marks;
      this.comp.uniforms.marksSize.value.set(W, H);
      const d = this.marks.image.data;
      for (let f = 0; f < F; f++) d[f] = mark(f);
      this.marks.needsUpdate = true;
      this.marksVersion = m.topoVersion;
    } else if (m.fbChanged.length) {
      const d = this.marks.image.data;
      for (const f of m.fbChanged) if (f < F) d[f] = mark(f);
      this.marks.needsUpdate = true;
    }
    m.fbChanged.length = 0;
    m.fbChanged.overflow = false;
  }

  // Whether a frame may come from the picture: a big model on a slow GPU (frames of the whole
  // model seen taking over 30 ms; from then on for the page), or ?fastframes=1; feedback shown,
  // no symmetry.
  usable(force, frameGap) {
    const m = this.model;
    if (!this.slow && m.faces >= 20000 && frameGap > 30) this.slow = true;
    if (this.off) return false;   // tests: the whole model every frame, to compare
    if (!m.mesh || !this.overlay.active && !this.overlay.shown().length) return false;
    if (this.overlay.shown().some((s) => s.mirror)) return false;
    return force || this.slow;
  }

  // The model drawn into the picture and the face buffer (the scene as it is, without feedback).
  redraw(scene, camera) {
    const r = this.renderer, size = r.getDrawingBufferSize(new THREE.Vector2());
    for (const t of [this.picture, this.faces]) if (t.width !== size.x || t.height !== size.y) t.setSize(size.x, size.y);
    const u = this.model.material.uniforms, was = u.overlayOn.value;
    u.overlayOn.value = 0;
    const prev = r.getRenderTarget(), prevColor = r.getClearColor(new THREE.Color()), prevAlpha = r.getClearAlpha();
    r.setRenderTarget(this.picture);
    r.clear();
    r.render(scene, camera);
    this.idMesh.geometry = this.model.mesh.geometry;
    r.setRenderTarget(this.faces);
    r.setClearColor(0x000000, 0);
    r.clear();
    r.render(this.idScene, camera);
    r.setRenderTarget(prev);
    r.setClearColor(prevColor, prevAlpha);
    u.overlayOn.value = was;
    this.valid = true;
    this.version = this.model.topoVersion;
  }

  // The picture is out of date but may stay while a drag goes on: the faces are the same.
  current() { return this.valid && this.version === this.model.topoVersion; }

  // The picture with the feedback over it, on the canvas.
  show() {
    const r = this.renderer, size = r.getDrawingBufferSize(new THREE.Vector2());
    this.syncMarks();
    this.comp.uniforms.viewport.value.copy(size);
    this.comp.uniforms.overlayOn.value = this.model.material.uniforms.overlayOn.value;
    r.render(this.quadScene, this.quadCamera);
    this.used++;
  }
}
