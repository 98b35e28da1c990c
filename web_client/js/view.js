// The view: the WebGL renderer, the scene with the model, the camera rig, and the frame loop;
// picking the model under a screen point. Everything else asks for a frame with render().
import * as THREE from 'three';
import { RoomEnvironment } from 'three/addons/environments/RoomEnvironment.js';
import { $, app, params, flat } from './state.js';
import { Atlas } from './atlas.js';
import { Model } from './model.js';
import { CameraRig } from './camera.js';
import { Overlay } from './overlay.js';
import { Topology } from './walk.js';
import { Presence } from './presence.js';
import { FastFrames } from './fastframe.js';

const stage = $('stage');
export const canvas = $('view');
export const renderer = new THREE.WebGLRenderer({ canvas, antialias: params.get('aa') !== '0', alpha: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
renderer.setClearColor(0x000000, 0);
export const scene = new THREE.Scene();
export const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
// The lit view's light (model.js 'lit'): a neutral studio environment (three.js's RoomEnvironment,
// prefiltered for image-based lighting) and a key light from above the camera's left shoulder,
// through Khronos' PBR Neutral tone mapping (made for showing an asset's colours as authored; the
// colour-only and soft views are not tone mapped).
renderer.toneMapping = THREE.NeutralToneMapping;
{
  const pmrem = new THREE.PMREMGenerator(renderer);
  scene.environment = pmrem.fromScene(new RoomEnvironment(), 0.04).texture;
  pmrem.dispose();
  const key = new THREE.DirectionalLight(0xffffff, 1.0);
  key.position.set(-1, 2, 0);
  key.target.position.set(0, 0, -3.3);
  camera.add(key, key.target);
  scene.add(camera);
}
export const rig = new CameraRig(camera);
export const atlas = new Atlas(renderer, { size: Number(params.get('atlas')) || 2048, layers: 1 });
export const overlay = new Overlay(renderer);
export const model = new Model(atlas, overlay.texture, { flat });
export const presence = new Presence(scene, $('labels'), $('people'), $('people-count'));
presence.setMe(app.me.name, app.me.color);

// A frame: render() when anything may have changed; renderFeedback() when only the stroke being
// drawn did (a big model on a slow GPU then draws it over the picture it has: fastframe.js).
export function render() { app.frame.needRender = true; app.frame.sceneDirty = true; }
export function renderFeedback() { app.frame.needRender = true; }
// `fn` (a stroke piece's result taking the place of its feedback) now, or, while a drag on a big
// model is drawn from a picture (fastframe.js), once the picture is drawn again.
export function whenShown(fn) {
  const drag = app.input.drag;
  if (fast.valid && drag && drag.kind === 'paint') { fast.after.push(fn); app.frame.needRender = true; } else fn();
}
const fast = new FastFrames(renderer, model, overlay);
app.fastFrames = fast;

function resize() {
  const w = Math.max(1, Math.floor(stage.clientWidth)), h = Math.max(1, Math.floor(stage.clientHeight));
  canvas.style.width = w + 'px';
  canvas.style.height = h + 'px';
  renderer.setSize(w, h, false);
  rig.setSize(w, h);
  overlay.setSize(w, h, renderer.getPixelRatio());
  model.material.uniforms.viewport.value.set(w * renderer.getPixelRatio(), h * renderer.getPixelRatio());
  render();
}
new ResizeObserver(resize).observe(stage);
resize();

// A GPU slower than the display (software WebGL: ~50 ms to present a frame) would let a drag's
// feedback frames queue up, and the server's result would wait behind them. `frameGap` follows
// how long the GPU takes to accept the next frame (rAF to rAF while drawing every one); while
// painting on such a GPU, frames are drawn at half that pace. On a real GPU nothing changes.
function frame(now) {
  requestAnimationFrame(frame);
  const f = app.frame, drag = app.input.drag;
  if (f.lastRafDrew) f.frameGap = 0.8 * f.frameGap + 0.2 * Math.min(200, now - f.lastRaf);
  f.lastRaf = now;
  f.lastRafDrew = false;
  if (!f.needRender) return;
  if (!f.forceFrame && drag && drag.kind === 'paint' && f.frameGap > 30 && now - f.lastDrawAt < 2 * f.frameGap) return;
  f.forceFrame = false;
  f.lastRafDrew = true;
  f.lastDrawAt = now;
  f.needRender = false;
  if (overlay.dirty) overlay.upload();
  // 1: feedback on the faces the walks keep; 2: everywhere under the brush (the laser).
  model.material.uniforms.overlayOn.value = !overlay.active ? 0 : overlay.anyLaser() ? 2 : 1;
  model.material.uniforms.laserMirror.value = overlay.active && overlay.shown().some((s) => s.laser && s.mirror) ? 1 : 0;
  presence.update(camera, rig, model.radius || 1);
  if (fast.usable(params.get('fastframes') === '1', f.frameGap)) {
    // While the pen moves, what else changed (the results of this stroke's earlier pieces,
    // others' strokes) waits for the drag to end, its feedback shown meanwhile: a picture of the
    // whole model costs a few hundred ms here. Faces changing (refinement) cannot wait.
    const painting = drag && drag.kind === 'paint';
    if (!fast.current() || (f.sceneDirty && !painting)) {
      for (const fn of fast.after.splice(0)) fn();
      if (overlay.dirty) overlay.upload();
      model.material.uniforms.overlayOn.value = !overlay.active ? 0 : overlay.anyLaser() ? 2 : 1;
      fast.redraw(scene, camera);
      f.sceneDirty = false;
    }
    fast.show();
  } else {
    fast.valid = false;
    for (const fn of fast.after.splice(0)) fn();
    if (overlay.dirty) overlay.upload();
    renderer.render(scene, camera);
    f.sceneDirty = false;
  }
  if (f.deltaUnshown) { f.deltaUnshown = false; app.shownSeq = app.seq; app.shownAt = performance.now(); }
}
requestAnimationFrame(frame);

// A frame now, even while painting on a slow GPU (tests).
export function renderNow() { app.frame.needRender = true; app.frame.forceFrame = true; }

// ---- picking the model under a screen point --------------------------------------------------
const raycaster = new THREE.Raycaster();
export function hitTest(x, y) {
  if (!model.mesh) return null;
  const ndc = new THREE.Vector2(2 * x / rig.width - 1, 1 - 2 * y / rig.height);
  raycaster.setFromCamera(ndc, camera);
  const hits = raycaster.intersectObject(model.mesh, false);
  return hits.length ? hits[0] : null;
}
// The model under a screen point for a mirror image's walk: the ray through it, reflected by S.
export function hitMirrored(x, y, S) {
  if (!model.mesh) return null;
  raycaster.setFromCamera(new THREE.Vector2(2 * x / rig.width - 1, 1 - 2 * y / rig.height), camera);
  const o = raycaster.ray.origin.clone().applyMatrix4(S);
  const d = raycaster.ray.origin.clone().add(raycaster.ray.direction).applyMatrix4(S).sub(o).normalize();
  raycaster.ray.set(o, d);
  const hits = raycaster.intersectObject(model.mesh, false);
  return hits.length ? hits[0] : null;
}

// The mesh's topology for the feedback walks (walk.js), rebuilt when the mesh changes.
export function topology() {
  if (!app.topology || app.topology.version !== model.topoVersion) app.topology = new Topology(model);
  return app.topology;
}
