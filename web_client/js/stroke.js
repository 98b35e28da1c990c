// A stroke from the first pointer event to the server: its points (with a pen's pressure), the
// pieces it is sent in (a gesture: on a pause, a view change, every second, and at the end), the
// feedback drawn until the server's delta replaces it, and the feedback walks (walk.js) that
// keep that feedback to the faces the server will paint.
import * as THREE from 'three';
import { $, app } from './state.js';
import { PieceWalk, centreSamples } from './walk.js';
import { atlas, camera, model, overlay, rig, render, renderFeedback, whenShown, hitTest, hitMirrored, topology } from './view.js';
import { reportError } from './ui.js';
import { sendOp } from './session_view.js';
import { color, size, opacity, hardness, smoothing, blurSigma, materialPaint } from './tools.js';
import { sourceFor } from './screen_tools.js';

// The screen tools (PROTOCOL.md §4.1): strokes that blend towards what the view shows.
export const SCREEN_TOOLS = new Set(['blur', 'smudge', 'clone']);

const PAUSE_MS = 250;
export const CHUNK_MS = 1000;

// The eraser reaches a pixel past the brush of the same size: the anti-aliased rim of paint laid
// at that size (its last pixel of partial cover) goes with it, rather than staying as a ghost.
const ERASER_RIM_PX = 1;

// A stroke of the current tool and brush settings; `pen`: what pressure drives ('' none).
export function newStroke(points, pen) {
  const tool = app.input.tool;
  const material = tool === 'brush' || tool === 'laser' ? materialPaint() : null;
  // A stroke of material alone sends no colour; its feedback draws the emitted colour, or a
  // light grey, where it paints (the lit result then shows the material there).
  const shownColour = material && material.color === false ? (material.emission || '#b4bcc4') : color();
  return {
    points, radius: Math.max(0.5, size() / 2) + (tool === 'eraser' ? ERASER_RIM_PX : 0), color: shownColour, opacity: opacity(), hardness: hardness(), laser: tool === 'laser',
    erase: tool === 'eraser', eraser: app.eraser || 'texture', pen, lastMove: performance.now(), started: performance.now(),
    view: rig.version, wireCamera: rig.wire(), gesture: (app.input.gestureSeq = app.input.gestureSeq % 4294967295 + 1),
    under: $('under').checked, mirror: $('mirror').value, smoothing: smoothing(),
    tool: SCREEN_TOOLS.has(tool) ? tool : undefined, blur: blurSigma(),
    // The channels painted (the brush and laser; the eraser takes every channel back itself).
    material,
    // The clone's offset: from the brush's first point to the source picked (Ctrl+click), kept
    // along this stroke and the next ones until another source is picked.
    offset: tool === 'clone' && app.clone ? cloneOffset(points[0]) : undefined,
  };
}
export function penPressure(e) {
  const v = Number(e.pressure);
  return Number.isFinite(v) && v > 0 ? Math.min(1, Math.round(v * 1000) / 1000) : 0.5;
}

function cloneOffset(p0) {
  const c = app.clone;
  if (!c.offset) c.offset = [Math.round((c.source[0] - p0[0]) * 100) / 100, Math.round((c.source[1] - p0[1]) * 100) / 100];
  return c.offset;
}

// Begins drawing `s` (its feedback and walks).
export function beginStroke(s) {
  if (s.tool) s.source = sourceFor(s);   // the view as it shows now, transformed
  if (s.source && s.source.smudge) s.source.smudge.extend(s.points);
  app.input.stroke = s;
  startWalk(s, null);
  walkAdd(s, s.points);
  overlay.setCurrent(s);
}
// More points of the stroke being drawn.
export function extendStroke(added) {
  const s = app.input.stroke;
  walkAdd(s, added);
  if (s.source && s.source.smudge && added.length) s.source.smudge.extend(added);
  s.lastMove = performance.now();
  overlay.setCurrent(s);
  armPause();
}
// A stroke begun but nothing of it sent (a second finger made it a pinch): forgotten.
export function dropStroke() {
  dropWalk(app.input.stroke);
  app.input.stroke = null;
  overlay.setCurrent(null);
}

export function armPause() {
  clearTimeout(app.input.pauseTimer);
  app.input.pauseTimer = setTimeout(() => {
    if (app.input.stroke && app.input.drag && app.input.drag.kind === 'paint') flushStroke('pause');
  }, PAUSE_MS);
}

// Shift+click with the brush: a straight line from where the last stroke ended (the model point
// there, seen from the current view) to the click, as a stroke of its own.
function rememberEnd(pt) {
  const hit = pt && hitTest(pt[0], pt[1]);
  if (hit) app.input.lastEnd = hit.point.clone();
}
export function straightLine(p) {
  const a3 = app.input.lastEnd.clone().project(camera);
  if (!(a3.z > -1 && a3.z < 1)) { app.input.lastEnd = null; return; }
  const a = [(a3.x + 1) / 2 * rig.width, (1 - a3.y) / 2 * rig.height];
  const n = Math.max(1, Math.ceil(Math.hypot(p.x - a[0], p.y - a[1]) / 2));
  const points = [];
  for (let i = 0; i <= n; i++) points.push([a[0] + (p.x - a[0]) * i / n, a[1] + (p.y - a[1]) * i / n]);
  beginStroke(newStroke(points, ''));
  finishStroke();
  render();
}

export function finishStroke() {
  const s = app.input.stroke;
  clearTimeout(app.input.pauseTimer);
  if (s && s.points.length) rememberEnd(s.points[s.points.length - 1]);
  flushStroke('up');
  app.input.stroke = null;
  overlay.setCurrent(null);
}

// The operation of a piece of stroke `s`: its points, brush and gesture.
function pieceOp(s) {
  const op = { op: 'stroke', camera: s.wireCamera, points: s.points, radius: s.radius, color: s.color, opacity: s.opacity, laser: s.laser,
               gesture: s.gesture };
  if (s.tool) {
    op.tool = s.tool;
    delete op.color;
    if (s.tool === 'blur') op.blur = s.blur;
    if (s.tool === 'clone') op.offset = s.offset;
  }
  if (s.pen && s.pen !== 'size') op.pen = s.pen;
  if (s.erase) op.erase = true;
  if (s.under) op.under = true;
  if (s.hardness < 1) op.hardness = s.hardness;
  if (s.mirror) op.mirror = s.mirror;
  if (s.material && !s.tool && !s.erase) {
    op.material = s.material;
    if (s.material.color === false) delete op.color;
  }
  return op;
}

// Sends the stroke drawn so far as one operation; drawing goes on from its last point.
export function flushStroke(why) {
  const s = app.input.stroke;
  if (!s || s.points.length === 0) return;
  if (app.holdStrokes && why !== 'up') return;   // test hook: keep the stroke local (feedback only)
  if (why === 'view' && s.view === rig.version) return;
  if (s.sentAny && s.points.length === 1) {
    // Only the joint with the piece before: nothing new to draw. Released after a pause: the
    // gesture's end piece is that one point (a dab the pieces before already cover, which
    // composites once with them: nothing changes), and the frame is drawn again without the
    // stroke being drawn (its pieces are the server's now). A screen tool's dab would blur or
    // clone its spot once more (its pieces do not composite): it sends none, and its gesture
    // ends with the next operation.
    if (why === 'up' && !s.tool) {
      const op = pieceOp(s);
      op.end = true;
      sendOp(op).catch((e) => reportError(e, ['off_model']));
    }
    if (why === 'up' || why === 'view') { dropWalk(s); s.points = []; render(); }
    return;
  }
  const radius = s.radius;
  const op = pieceOp(s);
  if (why === 'up') op.end = true;
  const w = s.walk, wm = s.walkM;
  const shown = overlay.addPending({ points: s.points, radius, color: s.color, opacity: s.opacity, hardness: s.hardness, view: s.view, laser: s.laser,
                                     pen: s.pen, erase: s.erase, eraser: s.eraser, mirror: s.mirror, gesture: s.gesture, tool: s.tool, source: s.source,
                                     faces: w ? w.kept : [], facesM: wm ? wm.kept : [], ramp: s.ramp });
  const quiet = s.sentAny ? ['off_model'] : [];   // a later piece of a stroke may leave the model
  sendOp(op).catch((e) => reportError(e, quiet)).finally(() => whenShown(() => {
    model.markFeedback(shown.faces, -1); model.markFeedback(shown.facesM, -1, true); overlay.removePending(shown); render();
  }));
  const last = s.points[s.points.length - 1];
  // What the next piece's walks continue from (the server keeps the last piece that painted).
  const prev = w && w.kept.length ? { view: s.view, faces: w.kept, front: w.front } : s.prevPiece;
  const prevM = wm && wm.kept.length ? { view: s.view, faces: wm.kept, front: wm.front } : s.prevMirror;
  // The next piece starts where this one ended, in the current view.
  const next = app.input.stroke = { ...s, points: why === 'up' ? [] : [last], started: performance.now(), view: rig.version,
                                    wireCamera: rig.wire(), sentAny: true, walk: null, walkM: null, prevPiece: prev,
                                    prevMirror: prevM, ramp: undefined };
  if (why === 'view') { next.points = []; if (next.tool) next.source = sourceFor(next); }
  if (why !== 'up') { startWalk(next, prev, prevM); walkAdd(next, next.points); }
  overlay.setCurrent(next.points.length ? next : null);
  // At the last piece the picture is the same (the stroke moved from "current" to "in flight"):
  // no frame now, so that the one showing the server's result is not queued behind it.
  if (why !== 'up') renderFeedback();
}

// ---- the feedback walk: the faces the server will paint (walk.js) -----------------------------
// A stroke piece's walk, continuing `prev` (the gesture's last piece that painted) when drawn
// from the same view with the smart brush; with symmetry a second walk, of its mirror image (the
// stroke in the mirrored world's camera, PROTOCOL.md §4.1), continuing `prevM`. The laser paints
// through everything under the brush: its feedback is not masked.
function mirrorMatrix(axis) {
  const m = new THREE.Matrix4();
  if (!axis || !model.centre) return m;
  const i = { x: 0, y: 1, z: 2 }[axis], e = m.elements;
  e[5 * i] = -1;
  e[12 + i] = 2 * model.centre.getComponent(i);
  return m;
}
function newWalk(s, cam, prev) {
  const w = new PieceWalk(model, topology(), cam, Math.max(0.5, s.radius));
  w.marked = 0;
  w.continued = !s.under && !!prev && prev.view === s.view && prev.faces.length > 0;
  if (w.continued) {
    const seeds = [];
    for (const f of prev.faces) model.leaves(f, seeds);
    w.seed(seeds, prev.front);
  }
  return w;
}
function startWalk(s, prev, prevM = null) {
  s.walk = s.walkM = null;
  if (s.laser && s.mirror) model.material.uniforms.mirrorMat.value.copy(mirrorMatrix(s.mirror));
  if (!model.mesh) return;
  // The laser's feedback is not masked (it paints through everything); its walk only tells the
  // density the patches will get, which sets how soft the feedback's edge is.
  s.walk = newWalk(s, s.wireCamera, prev);
  if (s.mirror && !s.laser) {
    const S = mirrorMatrix(s.mirror);
    const view = new THREE.Matrix4().fromArray(s.wireCamera.view).multiply(S);
    s.walkM = newWalk(s, { ...s.wireCamera, view: view.elements.slice() }, prevM);
    s.walkM.S = S;
    model.material.uniforms.mirrorMat.value.copy(S);
  }
}
function walkAdd(s, pts) {
  if (!pts.length) return;
  walkOne(s, s.walk, pts, hitTest, false);
  if (s.walkM) walkOne(s, s.walkM, pts, (x, y) => hitMirrored(x, y, s.walkM.S), true);
}
function walkOne(s, w, pts, hit, mirrored) {
  if (!w) return;
  const from = w.line.length;
  w.extend(pts);
  if (s.under) {
    // Every surface the centre line passes over seeds the walk, each on the side it shows.
    const seg = w.line.slice(Math.max(0, from - 1));
    const fronts = [], backs = [];
    for (const [x, y] of centreSamples(seg, w.reach - 1)) {
      const h = hit(x, y);
      if (!h) continue;
      const f = h.faceIndex;
      (w.facing(f) === false ? backs : fronts).push(f);
    }
    if (fronts.length) w.seed(fronts, true);
    if (backs.length) w.seed(backs, false);
  } else if (w.front === null && !w.continued) {
    // The smart brush starts from the first centre sample over the model (the engine's rule):
    // a quick flick across the model may send no point on it.
    for (const [x, y] of centreSamples(w.line.slice(Math.max(0, from - 1)), w.reach - 1)) {
      const h = hit(x, y);
      if (h) { const f = h.faceIndex; w.seed([f], w.facing(f) !== false); break; }
    }
  }
  if (w.kept.length > w.marked) {
    const fresh = w.kept.slice(w.marked);
    model.markFeedback(fresh, 1, mirrored);
    w.marked = w.kept.length;
    if (mirrored) return;
    // Texel density the new patch will have (at least what the faces show now, one a pixel at
    // least): the brush's edge on screen is about as soft as that gives.
    w.texels = w.texels || 0; w.pixels = w.pixels || 0;
    const uvq = model.uvq.array;
    for (const f of fresh) {
      if (!w.project(f)) continue;
      const px = Math.abs(w.area2()) / 2;
      const p = atlas.get(model.facePatch[f]);
      let tx = 0;
      if (p) {
        const uv = [0, 1, 2].map((k) => [uvq[9 * f + 3 * k] / uvq[9 * f + 3 * k + 2], uvq[9 * f + 3 * k + 1] / uvq[9 * f + 3 * k + 2]]);
        tx = Math.abs((uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1]) - (uv[1][1] - uv[0][1]) * (uv[2][0] - uv[0][0])) / 2 * p.srcW * p.srcH;
      }
      w.texels += Math.max(tx, px); w.pixels += px;
    }
    // A texel's ramp, then the view's sampling of the patch (bilinear at one texel a pixel; over
    // a pixel's footprint when denser): about 1 px + half a texel.
    s.ramp = w.pixels > 0 ? 1 + 0.5 / Math.min(16, Math.max(1, Math.sqrt(w.texels / w.pixels))) : 1.5;
  }
}
function dropWalk(s) {
  if (s && s.walk) { model.markFeedback(s.walk.kept, -1); s.walk = null; }
  if (s && s.walkM) { model.markFeedback(s.walkM.kept, -1, true); s.walkM = null; }
}
