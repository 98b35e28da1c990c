// The painted model as the server describes it: Draco mesh (positions, faces in the server's
// order), and per face a (patch, three UVs, three q). One non-indexed BufferGeometry, one
// ShaderMaterial sampling the atlas with perspective-correct (u q, v q, q), and a screen-space
// overlay term that shows strokes in flight on the model's surface only.
import * as THREE from 'three';
import { acceleratedRaycast, computeBoundsTree, disposeBoundsTree } from 'three-mesh-bvh';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

// Ray casts (picking, the feedback walk's seeds, "paint everything under the brush") go through a
// bounding-volume hierarchy of the model (three-mesh-bvh): ~6 ms a ray on a 50k-face model and
// 22 ms on 270k faces by brute force. "indirect" keeps the geometry's own triangle order, so a
// hit's faceIndex is the document's face.
THREE.BufferGeometry.prototype.computeBoundsTree = computeBoundsTree;
THREE.BufferGeometry.prototype.disposeBoundsTree = disposeBoundsTree;
THREE.Mesh.prototype.raycast = acceleratedRaycast;

// What both of the model's materials share: the atlas (perspective-correct (u q, v q, q) into a
// face's slot of the 2D-array atlas) and the stroke feedback drawn over it.
const VARYINGS = /* glsl */`
varying vec3 vUvq;
flat varying float vFb;
varying vec4 vMirrorClip;
flat varying vec4 vSlot;
flat varying float vLayer;
`;
const VERTEX_PARS = /* glsl */`
attribute vec3 uvq;
attribute vec4 slot;
attribute float layer;
attribute float fb;
uniform mat4 mirrorMat;
` + VARYINGS;
const VERTEX_MAIN = /* glsl */`
  vUvq = uvq;
  vSlot = slot;
  vLayer = layer;
  vFb = fb;
  // Where the mirror image of this point is on the screen: symmetry feedback reads the overlay there.
  vMirrorClip = projectionMatrix * viewMatrix * mirrorMat * vec4(position, 1.0);
`;
const FRAGMENT_PARS = /* glsl */`
precision highp sampler2DArray;
uniform sampler2DArray atlas;
uniform sampler2DArray chSurface;
uniform sampler2DArray chEmission;
uniform float atlasSize;
uniform sampler2D overlay;
uniform vec2 viewport;
uniform float overlayOn;
uniform float laserMirror;
uniform float minify;
` + VARYINGS + /* glsl */`
// The face's layer of the atlas; past 1000 its patch has material channels (writeSlot).
float chameleonLayer() { return mod(vLayer, 1000.0); }
bool chameleonHasChannels() { return vLayer > 999.5; }
// A material channel here (PROTOCOL.md §4.1 "Material": premultiplied pairs over the material's own).
vec4 chameleonChannel(sampler2DArray t) {
  if (!chameleonHasChannels()) return vec4(0.0);
  vec2 uv = vUvq.xy / vUvq.z;
  vec2 lo = vec2(0.5), hi = max(vSlot.zw - 0.5, vec2(0.5));
  return texture(t, vec3((vSlot.xy + clamp(uv * vSlot.zw, lo, hi)) / atlasSize, chameleonLayer()));
}
// The painted surface's colour here (sRGB, straight alpha), the strokes in flight over it.
vec4 chameleonColour() {
  vec2 uv = vUvq.xy / vUvq.z;
  vec2 lo = vec2(0.5), hi = max(vSlot.zw - 0.5, vec2(0.5));
  vec2 p = uv * vSlot.zw;   // texels inside the patch
  // Zoomed out, a pixel covers several texels: the atlas has no mipmaps (patches are packed a
  // texel apart, so coarser levels would mix neighbours), so the pixel's footprint is sampled
  // with up to 4 x 4 bilinear taps spread across it, each kept inside the patch: no shimmer.
  vec2 dx = dFdx(p), dy = dFdy(p);
  float foot = max(length(dx), length(dy));
  vec4 c;
  if (foot <= 1.25 || minify < 0.5) {
    c = texture(atlas, vec3((vSlot.xy + clamp(p, lo, hi)) / atlasSize, chameleonLayer()));
  } else {
    float n = min(4.0, ceil(foot / 1.25));
    c = vec4(0.0);
    for (float i = 0.0; i < 4.0; i++) {
      if (i >= n) break;
      for (float j = 0.0; j < 4.0; j++) {
        if (j >= n) break;
        vec2 o = (vec2(i, j) + 0.5) / n - 0.5;
        vec2 q = clamp(p + o.x * dx + o.y * dy, lo, hi);
        c += texture(atlas, vec3((vSlot.xy + q) / atlasSize, chameleonLayer()));
      }
    }
    c /= n * n;
  }
  // Feedback shows on the faces the stroke's walk keeps (the faces the server will paint), or on
  // every face under the brush for the laser (overlayOn 2).
  // vFb: 1 the stroke's walk keeps the face, 2 its mirror image's walk does (symmetry), 3 both.
  if (overlayOn > 1.5 || (overlayOn > 0.5 && mod(vFb, 2.0) > 0.5)) {
    vec4 o = texture(overlay, gl_FragCoord.xy / viewport);   // premultiplied
    c.rgb = c.rgb * (1.0 - o.a) + o.rgb;
  }
  // The laser's mirror image (symmetry) paints through everything too (laserMirror).
  if (overlayOn > 0.5 && (vFb > 1.5 || (overlayOn > 1.5 && laserMirror > 0.5))) {
    vec4 o = texture(overlay, vMirrorClip.xy / vMirrorClip.w * 0.5 + 0.5);
    c.rgb = c.rgb * (1.0 - o.a) + o.rgb;
  }
  return c;
}
vec3 chameleonLinear(vec3 c) {
  return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c));
}
`;

// The soft view's headlight: how much of the colour a surface facing `n` (view space) shows.
export const SOFT_SHADE = /* glsl */`
float softShade(vec3 n) {
  if (!gl_FrontFacing) n = -n;
  float l = max(n.z, 0.0);
  return 0.5 + 0.5 * l + 0.08 * pow(1.0 - l, 3.0);
}
`;

// "Colour only" and "soft shading": the painted colour as it is, or under a headlight.
const vertexShader = VERTEX_PARS + /* glsl */`
varying vec3 vNormal;
void main() {` + VERTEX_MAIN + /* glsl */`
  vNormal = normalMatrix * normal;
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}`;

const fragmentShader = /* glsl */`
precision highp float;
uniform float flatShade;
varying vec3 vNormal;
` + FRAGMENT_PARS + SOFT_SHADE + /* glsl */`
void main() {
  vec3 c = chameleonColour().rgb;
  if (flatShade < 0.5) c *= softShade(normalize(vNormal));
  gl_FragColor = vec4(c, 1.0);
}`;

// The lit view: three.js's own physically based material (the file's, as its glTF loader makes it,
// or a plain one), its base colour read from the atlas with the feedback over it, in linear light.
// Painted roughness, metalness and emission go over the material's own (its factors and maps)
// as the export bakes them: own x (1 - cover) + painted (premultiplied).
const SHARED_UNIFORMS = ['atlas', 'chSurface', 'chEmission', 'atlasSize', 'overlay', 'viewport', 'overlayOn', 'laserMirror', 'minify', 'mirrorMat'];
function paintedMaterial(material, uniforms) {
  material.onBeforeCompile = (shader) => {
    for (const k of SHARED_UNIFORMS) shader.uniforms[k] = uniforms[k];
    shader.vertexShader = VERTEX_PARS + shader.vertexShader.replace('#include <begin_vertex>', '#include <begin_vertex>\n' + VERTEX_MAIN);
    shader.fragmentShader = FRAGMENT_PARS + shader.fragmentShader.replace('#include <map_fragment>',
      'vec4 chC = chameleonColour();\n  diffuseColor *= vec4(chameleonLinear(chC.rgb), chC.a);')
      .replace('#include <roughnessmap_fragment>', '#include <roughnessmap_fragment>\n  vec4 chS = chameleonChannel(chSurface);\n  roughnessFactor = roughnessFactor * (1.0 - chS.g) + chS.r;')
      .replace('#include <metalnessmap_fragment>', '#include <metalnessmap_fragment>\n  metalnessFactor = metalnessFactor * (1.0 - chS.a) + chS.b;')
      .replace('#include <emissivemap_fragment>', '#include <emissivemap_fragment>\n  vec4 chE = chameleonChannel(chEmission);\n' +
        '  if (chE.a > 0.0) totalEmissiveRadiance = totalEmissiveRadiance * (1.0 - chE.a) + chameleonLinear(chE.rgb / chE.a) * chE.a * 8.0;');
  };
  material.customProgramCacheKey = () => 'chameleon-painted';
  return material;
}

export class Model {
  constructor(atlas, overlayTexture, { flat = false } = {}) {
    this.atlas = atlas;
    this.faces = 0;
    this.mesh = null;
    this.refs = new Map();   // patch id -> number of faces using it
    this.edgeMasks = null;   // per face, bit k: edge k is a boundary edge (EDGES, §9.3)
    this.topoVersion = 0;    // bumped when faces or boundary edges change (the walk's topology)
    this.fbCount = new Uint16Array(0);   // per face: strokes in flight whose walk keeps it
    this.fbMirror = new Uint16Array(0);  // ... whose mirror image's walk keeps it
    this.fbChanged = [];   // faces whose marks changed since fastframe.js last read them
    this.shading = flat ? 'flat' : 'lit';   // 'lit' (the material), 'soft' (a headlight), 'flat' (colour only)
    this.look = null;        // a glTF's materials (LOOK, §9.3): {materials, prims, attributes}
    this.corners = new Map(); // MESH's other attributes per face corner: unique id -> {array, nc}
    this.facePrim = new Int32Array(0);   // per face: the glTF primitive it came from (-1: none)
    this.material = new THREE.ShaderMaterial({
      vertexShader, fragmentShader,
      uniforms: {
        atlas: { value: atlas.texture },
        chSurface: { value: atlas.texture },   // the channels' textures once the atlas has them
        chEmission: { value: atlas.texture },
        atlasSize: { value: atlas.size },
        overlay: { value: overlayTexture },
        viewport: { value: new THREE.Vector2(1, 1) },
        overlayOn: { value: 0 },
        laserMirror: { value: 0 },
        flatShade: { value: flat ? 1 : 0 },
        minify: { value: 1 },
        mirrorMat: { value: new THREE.Matrix4() },
      },
      side: THREE.DoubleSide,
      // Marked edges are drawn as lines over the surface.
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    atlas.onRelayout = () => this.refreshSlots();
    atlas.onChannels = () => this.refreshChannels();
    this.litMaterials = [];
  }

  // positions: Float32Array(3N); index: Uint32Array(3F) in the server's face order; attributes:
  // MESH's other attributes per vertex (Draco unique id -> {array, nc}), which LOOK names.
  build(positions, index, attributes = new Map()) {
    this.basePoints = positions.slice();
    this.baseIndex = index.slice();
    this.baseAttributes = attributes;
    this.look = null;
    this.retired = new Uint8Array(index.length / 3);
    this.children = new Map();   // retired face -> its first half (the second is first + 1)
    this.refined = 0;
    return this.buildGeometry(positions, index, null);
  }

  // Back to the mesh as loaded (a reconnect: the snapshot sends every refinement again).
  reset() {
    if (!this.baseIndex) return;
    if (this.refined) this.build(this.basePoints, this.baseIndex);
  }

  // Refinement records (PROTOCOL.md §9.9): [face, edge, vertex, x, y, z], in order. Face f =
  // (v0, v1, v2) is halved across its edge (v_e, v_e+1) at vertex m: (v_e, m, v_e+2) and
  // (m, v_e+1, v_e+2) are appended and show what f showed; f is retired (degenerate).
  refine(records) {
    if (!records.length) return;
    let F = this.faces;
    const add = 2 * records.length;
    let points = this.points;
    let nv = points.length / 3;
    for (const r of records) if (r[2] >= nv) nv = r[2] + 1;
    if (nv * 3 > points.length) { const p = new Float32Array(nv * 3); p.set(points); points = p; }
    const index = new Uint32Array(this.index.length + 3 * add); index.set(this.index);
    const keep = { uvq: new Float32Array(9 * (F + add)), slot: new Float32Array(12 * (F + add)), layer: new Float32Array(3 * (F + add)),
                   facePatch: new Uint32Array(F + add).fill(0xffffffff), facePrim: new Int32Array(F + add).fill(-1), corners: new Map() };
    keep.facePrim.set(this.facePrim.subarray(0, Math.min(F, this.facePrim.length)));
    for (const [id, { array, nc }] of this.corners) {
      const a = new Float32Array(3 * nc * (F + add)); a.set(array.subarray(0, 3 * nc * F));
      keep.corners.set(id, { array: a, nc });
    }
    keep.uvq.set(this.uvq.array); keep.slot.set(this.slot.array); keep.layer.set(this.layer.array); keep.facePatch.set(this.facePatch);
    const retired = new Uint8Array(F + add); retired.set(this.retired);
    const masks = this.edgeMasks && new Uint8Array(F + add);
    if (masks) masks.set(this.edgeMasks.subarray(0, Math.min(this.edgeMasks.length, F)));
    const fb = new Uint16Array(F + add); fb.set(this.fbCount.subarray(0, Math.min(this.fbCount.length, F)));
    const fbm = new Uint16Array(F + add); fbm.set(this.fbMirror.subarray(0, Math.min(this.fbMirror.length, F)));
    for (const [f, e, m, x, y, z] of records) {
      points[3 * m] = x; points[3 * m + 1] = y; points[3 * m + 2] = z;
      const k = [e, (e + 1) % 3, (e + 2) % 3];
      const v = k.map((i) => index[3 * f + i]);
      const kids = [[v[0], m, v[2]], [m, v[1], v[2]]];
      // (u q, v q, q) is linear over the face: the midpoint's is the mean of the edge's ends.
      const c = (i) => keep.uvq.subarray(9 * f + 3 * k[i], 9 * f + 3 * k[i] + 3);
      const mid = [0, 1, 2].map((j) => 0.5 * (c(0)[j] + c(1)[j]));
      const corners = [[c(0), mid, c(2)], [mid, c(1), c(2)]];
      for (let w = 0; w < 2; w++) {
        const g = F + w;
        index.set(kids[w], 3 * g);
        for (let j = 0; j < 3; j++) keep.uvq.set(corners[w][j], 9 * g + 3 * j);
        keep.slot.set(keep.slot.subarray(12 * f, 12 * f + 12), 12 * g);
        keep.layer.set(keep.layer.subarray(3 * f, 3 * f + 3), 3 * g);
        keep.facePatch[g] = keep.facePatch[f];
        keep.facePrim[g] = keep.facePrim[f];
      }
      // The material's attributes at the new vertex: along the split edge, where it lies on it.
      const ax = points[3 * v[0]], ay = points[3 * v[0] + 1], az = points[3 * v[0] + 2];
      const ex = points[3 * v[1]] - ax, ey = points[3 * v[1] + 1] - ay, ez = points[3 * v[1] + 2] - az;
      const t = Math.min(1, Math.max(0, ((x - ax) * ex + (y - ay) * ey + (z - az) * ez) / (ex * ex + ey * ey + ez * ez || 1)));
      for (const { array: a, nc } of keep.corners.values()) {
        const at = (i) => a.slice(nc * (3 * f + k[i]), nc * (3 * f + k[i]) + nc);
        const c0 = at(0), c1 = at(1), c2 = at(2), mid = c0.map((v0, j) => v0 + t * (c1[j] - v0));
        a.set(c0, nc * 3 * F); a.set(mid, nc * (3 * F + 1)); a.set(c2, nc * (3 * F + 2));
        a.set(mid, nc * 3 * (F + 1)); a.set(c1, nc * (3 * (F + 1) + 1)); a.set(c2, nc * (3 * (F + 1) + 2));
      }
      const p = keep.facePatch[f];
      if (p !== 0xffffffff) this.refs.set(p, (this.refs.get(p) || 0) + 1);   // two halves, one face gone
      keep.facePatch[f] = 0xffffffff;
      // Boundary edges: a half keeps its parent's on the halves of the split edge and on the
      // edge it keeps whole; the new edge between the halves is none (Topology::bisect).
      if (masks) {
        const bit = (i) => (masks[f] >> k[i]) & 1, mark = (i) => (masks[f] >> (3 + k[i])) & 1;
        masks[F] = bit(0) | bit(2) << 2 | mark(0) << 3 | mark(2) << 5;
        masks[F + 1] = bit(0) | bit(1) << 1 | mark(0) << 3 | mark(1) << 4;
      }
      fb[F] = fb[F + 1] = fb[f];
      fbm[F] = fbm[F + 1] = fbm[f];
      this.children.set(f, F);
      index.set([v[0], v[0], v[0]], 3 * f);
      retired[f] = 1;
      F += 2;
    }
    const refs = new Map(this.refs);
    this.retired = retired;
    if (masks) this.edgeMasks = masks;
    this.fbCount = fb;
    this.fbMirror = fbm;
    this.buildGeometry(points, index, keep);
    this.refs = refs;
    this.refined += records.length;
  }

  buildGeometry(positions, index, keep) {
    const F = index.length / 3;
    this.faces = F;
    this.index = index;
    this.points = positions;
    const pos = new Float32Array(9 * F);
    for (let f = 0; f < F; f++) {
      for (let k = 0; k < 3; k++) {
        const v = index[3 * f + k];
        pos[9 * f + 3 * k] = positions[3 * v];
        pos[9 * f + 3 * k + 1] = positions[3 * v + 1];
        pos[9 * f + 3 * k + 2] = positions[3 * v + 2];
      }
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    g.setAttribute('normal', new THREE.BufferAttribute(smoothNormals(positions, index), 3));
    this.uvq = new THREE.BufferAttribute(keep ? keep.uvq : new Float32Array(9 * F).fill(0.5), 3);
    this.slot = new THREE.BufferAttribute(keep ? keep.slot : new Float32Array(12 * F), 4);
    this.layer = new THREE.BufferAttribute(keep ? keep.layer : new Float32Array(3 * F), 1);
    for (const a of [this.uvq, this.slot, this.layer]) { a.setUsage(THREE.DynamicDrawUsage); a.onUpload(uploaded); }
    if (!keep) for (let i = 0; i < 3 * F; i++) this.uvq.array[3 * i + 2] = 1;
    g.setAttribute('uvq', this.uvq);
    g.setAttribute('slot', this.slot);
    g.setAttribute('layer', this.layer);
    const fit = (a) => { if (a.length === F) return a; const c = new Uint16Array(F); c.set(a.subarray(0, Math.min(F, a.length))); return c; };
    this.fbCount = fit(this.fbCount);
    this.fbMirror = fit(this.fbMirror);
    this.fb = new THREE.BufferAttribute(new Float32Array(3 * F), 1);
    this.fb.setUsage(THREE.DynamicDrawUsage);
    for (let f = 0; f < F; f++) {
      const v = (this.fbCount[f] ? 1 : 0) + (this.fbMirror[f] ? 2 : 0);
      if (v) this.fb.array[3 * f] = this.fb.array[3 * f + 1] = this.fb.array[3 * f + 2] = v;
    }
    g.setAttribute('fb', this.fb);
    this.topoVersion++;
    g.computeBoundingBox();
    g.computeBoundingSphere();
    const t0 = performance.now();
    g.computeBoundsTree({ indirect: true });
    this.bvhMs = performance.now() - t0;
    this.facePatch = keep ? keep.facePatch : new Uint32Array(F).fill(0xffffffff);
    if (keep) {
      this.corners = keep.corners;
      this.facePrim = keep.facePrim;
    } else {
      this.corners = new Map();
      for (const [id, { array, nc }] of this.baseAttributes || []) {
        const a = new Float32Array(3 * nc * F);
        for (let c = 0; c < 3 * F; c++) for (let j = 0; j < nc; j++) a[nc * c + j] = array[nc * index[c] + j];
        this.corners.set(id, { array: a, nc });
      }
      this.facePrim = new Int32Array(F).fill(-1);
      if (this.look) this.assignPrims();
    }
    if (this.mesh) { this.mesh.geometry.disposeBoundsTree(); this.mesh.geometry.dispose(); this.mesh.geometry = g; } else {
      this.mesh = new THREE.Mesh(g, this.material);
      this.mesh.frustumCulled = false;
      // Picking and the feedback walk see every face from both sides, whatever the view shows.
      const model = this;
      this.mesh.raycast = function (raycaster, hits) {
        const m = this.material;
        this.material = model.material;
        try { acceleratedRaycast.call(this, raycaster, hits); } finally { this.material = m; }
      };
    }
    this.applyLook();
    this.refs.clear();
    const bb = g.boundingBox;
    this.centre = bb.getCenter(new THREE.Vector3());
    this.radius = Math.max(bb.getSize(new THREE.Vector3()).length() / 2, 1e-6);
    return this.mesh;
  }

  // LOOK (§9.3): a glTF's materials as a GLB of their own, parsed by three.js's glTF loader into
  // the materials it would show for the file; its extras name MESH's attributes and give each
  // primitive's faces.
  async setLook(glb) {
    const gltf = await new GLTFLoader().parseAsync(glb.slice().buffer, '');
    const parser = gltf.parser, json = parser.json;
    const info = (json.extras && json.extras.chameleon) || {};
    const materials = await Promise.all((json.materials || []).map((_, i) => parser.getDependency('material', i)));
    this.look = { materials, prims: info.prims || [], attributes: info.attributes || {} };
    this.assignPrims();
    this.applyLook();
  }

  // Each face's primitive: the loaded faces by the primitives' ranges, the halves refinement made
  // after their parents (in the order they were made).
  assignPrims() {
    const fp = this.facePrim;
    fp.fill(-1);
    this.look.prims.forEach((p, i) => { const [first, n] = p.faces; fp.fill(i, first, Math.min(fp.length, first + n)); });
    for (const [f, c] of this.children || []) if (c + 1 < fp.length) fp[c] = fp[c + 1] = fp[f];
  }

  // The lit view's materials and the geometry's attributes they read: one material per kind of
  // primitive (the file's material; vertex colours or not; authored normals or flat; tangents
  // given or derived, as three.js's glTF loader makes them), a draw group per run of faces.
  applyLook() {
    const g = this.mesh && this.mesh.geometry;
    if (!g) return;
    // Kept while the look is: refinement rebuilds the geometry, not the materials.
    if (!this.kinds || this.kinds.look !== this.look) {
      for (const m of this.litMaterials) m.dispose();
      this.litMaterials = [];
      this.kinds = { look: this.look, byKey: new Map() };
    }
    const F = this.faces, look = this.look;
    const corner = (name) => look && look.attributes[name] !== undefined ? this.corners.get(look.attributes[name]) : null;
    const prims = look ? look.prims : [];
    const has = (p, name) => !!(p && p.attributes && p.attributes[name]);
    const normals = corner('NORMAL');
    if (normals) {
      const n = g.attributes.normal.array;
      for (let f = 0; f < F; f++) if (has(prims[this.facePrim[f]], 'NORMAL')) n.set(normals.array.subarray(9 * f, 9 * f + 9), 9 * f);
    }
    const tangents = corner('TANGENT');
    const withTangents = !!tangents && prims.every((p) => has(p, 'TANGENT'));
    if (withTangents) g.setAttribute('tangent', new THREE.BufferAttribute(tangents.array, 4));
    ['uv', 'uv1', 'uv2', 'uv3'].forEach((name, i) => { const c = corner('TEXCOORD_' + i); if (c) g.setAttribute(name, new THREE.BufferAttribute(c.array, 2)); });
    const colours = corner('COLOR_0');
    if (colours) g.setAttribute('color', new THREE.BufferAttribute(colours.array, 4));
    const kinds = this.kinds.byKey, byPrim = new Map();
    const kindOf = (pi) => {
      const known = byPrim.get(pi);
      if (known !== undefined) return known;
      const p = prims[pi];
      const mi = p ? p.material : -1;
      const key = `${mi}|${has(p, 'COLOR_0') && colours ? 1 : 0}|${has(p, 'NORMAL') || !p ? 1 : 0}`;
      let k = kinds.get(key);
      if (k === undefined) {
        const base = look && mi >= 0 ? look.materials[mi] : null;
        let m;
        if (base) m = base.clone();
        else if (look) m = new THREE.MeshStandardMaterial({ color: 0xffffff, metalness: 1, roughness: 1 });   // glTF's default material
        else m = new THREE.MeshStandardMaterial({ color: 0xffffff, metalness: 0, roughness: 0.7, side: THREE.DoubleSide });
        if (base && !withTangents) {   // as three.js's glTF loader does for derived tangents
          if (m.normalScale) m.normalScale.y *= -1;
          if (m.clearcoatNormalScale) m.clearcoatNormalScale.y *= -1;
        }
        if (p) { m.vertexColors = has(p, 'COLOR_0') && !!colours; m.flatShading = !has(p, 'NORMAL'); }
        m.polygonOffset = true; m.polygonOffsetFactor = 1; m.polygonOffsetUnits = 1;
        this.litMaterials.push(paintedMaterial(m, this.material.uniforms));
        k = this.litMaterials.length - 1;
        kinds.set(key, k);
      }
      byPrim.set(pi, k);
      return k;
    };
    g.clearGroups();
    for (let f = 0; f < F;) {
      const k = kindOf(this.facePrim[f]);
      let e = f + 1;
      while (e < F && kindOf(this.facePrim[e]) === k) e++;
      g.addGroup(3 * f, 3 * (e - f), k);
      f = e;
    }
    this.setShading(this.shading);
  }

  // 'lit': the material under a studio environment; 'soft': the colour under a headlight;
  // 'flat': the colour only.
  setShading(mode) {
    this.shading = mode;
    this.material.uniforms.flatShade.value = mode === 'flat' ? 1 : 0;
    if (this.mesh) this.mesh.material = mode === 'lit' && this.litMaterials.length ? this.litMaterials : this.material;
  }

  // EDGES (§9.3): the boundary masks of faces 0..F'-1 (the snapshot's, or all again after a
  // boundary operation).
  setEdges(masks) {
    const m = new Uint8Array(this.faces);
    m.set(masks.subarray(0, Math.min(masks.length, this.faces)));
    this.edgeMasks = m;
    this.topoVersion++;
  }

  // The faces that show what face f showed: f itself, or the halves it was refined into.
  leaves(f, out = []) {
    const c = this.children && this.children.get(f);
    if (c === undefined) out.push(f); else { this.leaves(c, out); this.leaves(c + 1, out); }
    return out;
  }

  // Feedback marks: a stroke in flight adds its walk's faces (+1) and takes them off (-1) when
  // its delta has been shown; the shader shows the overlay on marked faces only.
  markFeedback(faces, delta, mirrored = false) {
    if (!this.fb || !faces || !faces.length) return;
    const a = this.fb.array, c = mirrored ? this.fbMirror : this.fbCount;
    let lo = Infinity, hi = -1;
    for (const f0 of faces) {
      for (const f of (this.children && this.children.has(f0) ? this.leaves(f0) : [f0])) {
        if (f >= c.length) continue;
        const was = c[f] > 0;
        c[f] = Math.max(0, c[f] + delta);
        if ((c[f] > 0) !== was) {
          a[3 * f] = a[3 * f + 1] = a[3 * f + 2] = (this.fbCount[f] ? 1 : 0) + (this.fbMirror[f] ? 2 : 0);
          // fastframe.js copies only these (past a bound it reads them all, once).
          if (this.fbChanged.length < 65536) this.fbChanged.push(f); else this.fbChanged.overflow = true;
          lo = Math.min(lo, f); hi = Math.max(hi, f);
        }
      }
    }
    if (hi >= 0) { this.fb.addUpdateRange(3 * lo, 3 * (hi - lo + 1)); this.fb.needsUpdate = true; }
  }

  live(id) {
    const p = this.atlas.get(id);
    return (this.refs.get(id) || 0) > 0 || (p && p.fresh);
  }

  // Applies a FACES message (snapshot or delta). Patches it points at are in the atlas already.
  applyFaces(m) {
    const { n, face, patch, uv, q } = m;
    const uvq = this.uvq.array, slot = this.slot.array, layer = this.layer.array;
    const live = (id) => this.live(id);
    const freed = new Set();
    // A relayout (the atlas compacted or grew) rewrites every face's slot: the whole attribute
    // must go to the GPU then, not only this message's ranges (which would leave the other faces
    // pointing at where their patches used to be: scrambled triangles, black blocks).
    let relaid = false;
    for (let i = 0; i < n; i++) if (!this.atlas.ensure(patch[i], live)) relaid = true;
    for (let i = 0; i < n; i++) {
      const f = face[i];
      if (f >= this.faces || this.retired[f]) continue;
      const old = this.facePatch[f];
      const p = patch[i];
      if (old !== p) {
        if (old !== 0xffffffff) {
          const r = (this.refs.get(old) || 0) - 1;
          if (r <= 0) { this.refs.delete(old); freed.add(old); } else this.refs.set(old, r);
        }
        this.refs.set(p, (this.refs.get(p) || 0) + 1);
        this.facePatch[f] = p;
      }
      for (let k = 0; k < 3; k++) {
        const qq = q[3 * i + k];
        uvq[9 * f + 3 * k] = uv[6 * i + 2 * k] * qq;
        uvq[9 * f + 3 * k + 1] = uv[6 * i + 2 * k + 1] * qq;
        uvq[9 * f + 3 * k + 2] = qq;
      }
      this.writeSlot(f, p, slot, layer);
    }
    for (const id of freed) if (!this.refs.has(id)) this.atlas.free(id);
    for (let i = 0; i < n; i++) { const p = this.atlas.get(patch[i]); if (p) p.fresh = false; }
    if (m.snapshot || relaid || n > this.faces / 4) {
      for (const a of [this.uvq, this.slot, this.layer]) queueWhole(a);
    } else if (n > 0) {
      // Face indices ascend: one update range per run of nearby faces.
      let start = face[0], end = face[0];
      const flush = () => {
        queueRange(this.uvq, 9 * start, 9 * (end - start + 1));
        queueRange(this.slot, 12 * start, 12 * (end - start + 1));
        queueRange(this.layer, 3 * start, 3 * (end - start + 1));
      };
      for (let i = 1; i < n; i++) {
        if (face[i] - end <= 64) end = face[i];
        else { flush(); start = end = face[i]; }
      }
      flush();
    }
  }

  writeSlot(f, p, slot, layer) {
    const e = this.atlas.get(p);
    const s = e && e.slot;
    for (let k = 0; k < 3; k++) {
      if (s) {
        slot[12 * f + 4 * k] = s.x; slot[12 * f + 4 * k + 1] = s.y;
        slot[12 * f + 4 * k + 2] = s.w; slot[12 * f + 4 * k + 3] = s.h;
        layer[3 * f + k] = s.layer + (e.channels ? 1000 : 0);   // chameleonHasChannels()
      } else {
        slot[12 * f + 4 * k + 2] = 1; slot[12 * f + 4 * k + 3] = 1;
      }
    }
  }

  refreshChannels() {
    const c = this.atlas.channels;
    this.material.uniforms.chSurface.value = c ? c[0] : this.atlas.texture;
    this.material.uniforms.chEmission.value = c ? c[1] : this.atlas.texture;
  }

  refreshSlots() {
    this.material.uniforms.atlas.value = this.atlas.texture;
    this.refreshChannels();
    if (!this.mesh) return;
    const slot = this.slot.array, layer = this.layer.array;
    for (let f = 0; f < this.faces; f++) if (this.facePatch[f] !== 0xffffffff) this.writeSlot(f, this.facePatch[f], slot, layer);
    for (const a of [this.slot, this.layer]) queueWhole(a);
  }
}

// A face attribute's upload to the GPU, queued for the next frame: whole, or only some ranges.
// A whole upload still queued stays whole: three.js uploads only the ranges when an attribute has
// any, so a second FACES message before the next frame would otherwise upload its own ranges and
// leave the rest of a relayout's slots behind (scrambled triangles, black blocks).
function queueWhole(a) { a.clearUpdateRanges(); a.wholeQueued = true; a.needsUpdate = true; }
function queueRange(a, start, count) { if (!a.wholeQueued) a.addUpdateRange(start, count); a.needsUpdate = true; }
function uploaded() { this.wholeQueued = false; }   // three.js calls it on the attribute

// Area-weighted vertex normals, shared by points at the same position (seams, duplicated points).
function smoothNormals(positions, index) {
  const N = positions.length / 3, F = index.length / 3;
  const key = new Map();
  const rep = new Uint32Array(N);
  for (let v = 0; v < N; v++) {
    const k = positions[3 * v] + ',' + positions[3 * v + 1] + ',' + positions[3 * v + 2];
    let r = key.get(k);
    if (r === undefined) { r = v; key.set(k, v); }
    rep[v] = r;
  }
  const acc = new Float32Array(3 * N);
  const fn = new Float32Array(3 * F);
  for (let f = 0; f < F; f++) {
    const a = index[3 * f], b = index[3 * f + 1], c = index[3 * f + 2];
    const ux = positions[3 * b] - positions[3 * a], uy = positions[3 * b + 1] - positions[3 * a + 1], uz = positions[3 * b + 2] - positions[3 * a + 2];
    const vx = positions[3 * c] - positions[3 * a], vy = positions[3 * c + 1] - positions[3 * a + 1], vz = positions[3 * c + 2] - positions[3 * a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    fn[3 * f] = nx; fn[3 * f + 1] = ny; fn[3 * f + 2] = nz;
    for (const v of [a, b, c]) { const r = rep[v]; acc[3 * r] += nx; acc[3 * r + 1] += ny; acc[3 * r + 2] += nz; }
  }
  const out = new Float32Array(9 * F);
  for (let f = 0; f < F; f++) {
    for (let k = 0; k < 3; k++) {
      const r = rep[index[3 * f + k]];
      let x = acc[3 * r], y = acc[3 * r + 1], z = acc[3 * r + 2];
      // A corner whose smoothed normal turns away from its face (a crease) keeps the face normal.
      const d = x * fn[3 * f] + y * fn[3 * f + 1] + z * fn[3 * f + 2];
      if (!(d > 0)) { x = fn[3 * f]; y = fn[3 * f + 1]; z = fn[3 * f + 2]; }
      const l = Math.hypot(x, y, z) || 1;
      out[9 * f + 3 * k] = x / l; out[9 * f + 3 * k + 1] = y / l; out[9 * f + 3 * k + 2] = z / l;
    }
  }
  return out;
}
