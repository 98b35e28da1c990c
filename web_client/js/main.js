// Chameleon browser client: a thin view of the server's document. It never computes paint; it
// shows the snapshot and the deltas, and draws strokes in flight as a screen-space overlay
// projected onto the model until the server's delta replaces them.
import * as THREE from 'three';
import { Session } from './session.js';
import { Atlas, decodePatch } from './atlas.js';
import { Model } from './model.js';
import { CameraRig, PRESETS } from './camera.js';
import { decodeMesh, dracoModule } from './draco.js';
import { Overlay } from './overlay.js';
import { Topology, PieceWalk, centreSamples } from './walk.js';
import { EdgeTool } from './edges.js';
import { Presence } from './presence.js';
import * as docs from './docs.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const hash = new URLSearchParams(location.hash.slice(1));
const docId = params.get('doc') || hash.get('doc') || 'sample';
const flat = params.get('flat') === '1';

// ---- app state, exposed for tests and debugging -------------------------------------------------
const app = window.chameleon = {
  moduleStart: performance.now(),   // when the client's code began to run (after the shell painted)
  doc: docId, ready: false, seq: 0, name: '', client: null, user: null, flat,
  acks: 0, deltas: 0, errors: [], lastError: null, pending: 0, status: 'connecting', faces: 0,
};

// ---- input state ----------------------------------------------------------------------------
let tool = 'brush', prevPaintTool = 'brush';
const PAINT_TOOLS = new Set(['brush', 'laser', 'eraser']);   // tools that drag a brush
const pointers = new Map();   // pointerId -> {x, y}
let drag = null;              // {kind: 'paint'|'rotate'|'pan'|'pinch', ...}
let stroke = null;            // {points, radius, color, opacity, laser, view, wireCamera, ...}
let pauseTimer = 0;

// ---- identity (kept per browser) ----------------------------------------------------------------
function stored(key, make) {
  let v = null;
  try { v = localStorage.getItem(key); } catch (e) { /* private mode */ }
  if (!v) { v = make(); try { localStorage.setItem(key, v); } catch (e) { /* ignore */ } }
  return v;
}
const userToken = stored('chameleon.user', () => Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, '0')).join(''));
const ANIMALS = ['Gecko', 'Anole', 'Iguana', 'Skink', 'Agama', 'Basilisk', 'Tegu', 'Monitor', 'Dragon', 'Newt'];
let myName = stored('chameleon.name', () => ANIMALS[Math.floor(Math.random() * ANIMALS.length)] + ' ' + (100 + Math.floor(Math.random() * 900)));
const myColor = stored('chameleon.color', () => '#' + new THREE.Color().setHSL(Math.random(), 0.7, 0.6).getHexString());
if (params.get('name')) myName = params.get('name');

// ---- renderer, scene, camera --------------------------------------------------------------------
const stage = $('stage');
const canvas = $('view');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: params.get('aa') !== '0', alpha: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
renderer.setClearColor(0x000000, 0);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
const rig = new CameraRig(camera);
const atlas = new Atlas(renderer, { size: Number(params.get('atlas')) || 2048, layers: 1 });
const overlay = new Overlay(renderer);
const model = new Model(atlas, overlay.texture, { flat });
const presence = new Presence(scene, $('labels'), $('people'), $('people-count'));
presence.setMe(myName, myColor);
let meshBuilt = null;   // {doc, faces, vertices} of the geometry in the scene
let needRender = true;
const render = () => { needRender = true; };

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

rig.onChange = () => {
  render();
  flushStroke('view');        // strokes are sent when the view changes
  overlay.setView(rig.version);
};

// A GPU slower than the display (software WebGL: ~50 ms to present a frame) would let a drag's
// feedback frames queue up, and the server's result would wait behind them. `frameGap` follows
// how long the GPU takes to accept the next frame (rAF to rAF while drawing every one); while
// painting on such a GPU, frames are drawn at half that pace. On a real GPU nothing changes.
let lastRaf = 0, lastRafDrew = false, lastDrawAt = 0, frameGap = 16, forceFrame = false;
function frame(now) {
  requestAnimationFrame(frame);
  if (lastRafDrew) frameGap = 0.8 * frameGap + 0.2 * Math.min(200, now - lastRaf);
  lastRaf = now;
  lastRafDrew = false;
  if (!needRender) return;
  if (!forceFrame && drag && drag.kind === 'paint' && frameGap > 30 && now - lastDrawAt < 2 * frameGap) return;
  forceFrame = false;
  lastRafDrew = true;
  lastDrawAt = now;
  needRender = false;
  if (overlay.dirty) overlay.upload();
  // 1: feedback on the faces the walks keep; 2: everywhere under the brush (the laser).
  model.material.uniforms.overlayOn.value = !overlay.active ? 0 : overlay.anyLaser() ? 2 : 1;
  model.material.uniforms.laserMirror.value = overlay.active && overlay.shown().some((s) => s.laser && s.mirror) ? 1 : 0;
  presence.update(camera, rig, model.radius || 1);
  renderer.render(scene, camera);
  if (deltaUnshown) { deltaUnshown = false; app.shownSeq = app.seq; app.shownAt = performance.now(); }
}
let deltaUnshown = false;   // a delta applied since the last frame (app.shownAt: when it was drawn)
requestAnimationFrame(frame);

// ---- UI helpers ---------------------------------------------------------------------------------
function toast(text, kind = '') {
  const t = document.createElement('div');
  t.className = 'toast ' + kind;
  t.textContent = text;
  $('toasts').appendChild(t);
  setTimeout(() => t.remove(), kind === 'error' ? 6000 : 3000);
  while ($('toasts').children.length > 4) $('toasts').firstChild.remove();
}

const ERROR_TEXT = {
  off_model: 'That missed the model.',
  nothing_to_undo: 'Nothing to undo.',
  nothing_to_redo: 'Nothing to redo.',
  rate_limited: 'Too many operations at once — slow down a little.',
  busy: 'The server is busy with this document; try again.',
  message_too_large: 'That stroke was too large to send.',
  too_many_points: 'That stroke has too many points.',
  offline: 'Not connected to the server.',
  timeout: 'The server did not answer in time.',
  undo_unavailable: 'That undo step could not be read back from storage.',
};
function reportError(e, quietCodes = []) {
  const code = e.code || 'client';
  app.lastError = { code, reason: e.message };
  app.errors.push(app.lastError);
  if (quietCodes.includes(code)) return;
  toast(ERROR_TEXT[code] || `Server error (${code}): ${e.message}`, 'error');
}

function setLoading(text, frac) {
  const box = $('loading');
  if (text === null) { box.classList.add('done'); return; }
  box.classList.remove('done');
  $('loading-text').textContent = text;
  if (frac !== undefined) $('loading-bar').style.width = Math.round(100 * Math.max(0, Math.min(1, frac))) + '%';
}

function setStatus(s) {
  app.status = s.state;
  const el = $('conn');
  el.className = 'conn ' + s.state;
  $('conn-text').textContent = s.state === 'online' ? 'Live' : s.state === 'loading' ? 'Loading…' : s.state === 'connecting' ? s.text : s.state === 'closed' ? 'Closed' : 'Offline';
  const banner = $('banner');
  if (s.state === 'offline') {
    banner.hidden = false;
    banner.innerHTML = '';
    const span = document.createElement('span');
    span.textContent = s.text;
    const b = document.createElement('button');
    b.textContent = 'Retry now';
    b.onclick = () => session.retryNow();
    banner.append(span, b);
  } else if (s.state === 'closed') {
    banner.hidden = false;
    banner.textContent = s.text.charAt(0).toUpperCase() + s.text.slice(1) + '.';
    const b = document.createElement('button');
    b.textContent = 'Open the sample';
    b.onclick = () => { location.href = '/?doc=sample'; };
    banner.append(' ', b);
  } else if (s.state === 'online') banner.hidden = true;
}

// ---- the session ----------------------------------------------------------------------------
let docInfo = null;
let patchesExpected = 0, patchesSeen = 0, patchBytes = 0;
let decodes = [];          // pending patch decodes of the message being assembled
let snapshotFaces = null;
let firstSnapshot = true;

function loadProgress(stage) {
  if (app.ready) return;
  const total = Math.max(1, patchesExpected);
  const mb = patchBytes > 262144 ? ` (${(patchBytes / 1048576).toFixed(1)} MB)` : '';
  const what = stage || (meshBuilt ? `${Math.min(patchesSeen, total)} / ${total} patches${mb}` : 'mesh');
  setLoading(`Loading ${app.name || 'model'}… ${what}`, (meshBuilt ? 0.25 : 0.05) + 0.7 * Math.min(1, patchesSeen / total) + (stage ? 0.05 : 0));
}

const session = new Session(docId, userToken, {
  onStatus(s) {
    setStatus(s);
    if (s.state === 'offline' || s.state === 'connecting') app.ready = false;
    if (!app.ready && s.state !== 'closed' && s.state !== 'offline') setLoading(s.text, 0.02);
    if (s.state === 'offline' && !meshBuilt) setLoading(s.text, 0);
  },
  onClosed(code, text) {
    app.ready = false;
    setLoading(null);
    toast(text.charAt(0).toUpperCase() + text.slice(1) + '.', 'error');
    if (code === 4404) { docs.forget(docId); setName('Unknown document'); }
  },
  onWelcome(j) {
    setUp(j.settings && j.settings.up, false);
    app.client = j.client; app.user = j.user; app.seq = j.seq; app.faces = j.faces;
    app.eraser = j.eraser || 'texture';   // what the eraser brings back: '#rrggbb' or the imported texture
    setName(j.name);
    docs.remember(docId, j.name);
    patchesSeen = 0; patchBytes = 0;
    decodes = [];
    snapshotFaces = null;
    presence.clear();
    fetch(`/api/documents/${encodeURIComponent(docId)}`).then((r) => r.ok ? r.json() : null).then((i) => {
      if (i) { docInfo = i; patchesExpected = i.patches; loadProgress(); }
    }).catch(() => {});
    loadProgress();
  },
  async onMesh(h, bytes) {
    const same = meshBuilt && meshBuilt.doc === docId && meshBuilt.faces === h.a && meshBuilt.vertices === h.b;
    // A reconnect: the same mesh; back to it as loaded (the snapshot sends every refinement
    // again), and the snapshot's FACES re-point every face.
    if (same) { model.reset(); return; }
    const { positions, index } = await decodeMesh(bytes, h.a, h.b);
    const mesh = model.build(positions, index);
    if (!mesh.parent) scene.add(mesh);
    rig.setModel(model.centre, model.radius);
    meshBuilt = { doc: docId, faces: h.a, vertices: h.b };
    loadProgress();
  },
  onPatch(h, png) {
    patchesSeen++;
    patchBytes += png.byteLength;
    if (patchesSeen % 16 === 0 || png.byteLength > 262144) loadProgress();
    const id = h.a;
    if (atlas.has(id)) { atlas.get(id).fresh = true; return; }   // immutable: cached by id
    const w = h.b & 0xffff, hh = h.b >>> 16;
    const bytes = png.slice();
    decodes.push(decodePatch(bytes, w, hh, atlas.maxSide).then((bmp) => {
      if (!atlas.has(id)) atlas.add(id, bmp, w, hh);
      atlas.get(id).fresh = true;
    }, (e) => { throw new Error(`patch ${id}: could not decode its PNG (${e.message || e})`); }));
  },
  onFaces(f) { snapshotFaces = f; },
  async onSnapshot(j) {
    const d = decodes; decodes = [];
    if (d.length) loadProgress(`decoding ${d.length} patch${d.length === 1 ? '' : 'es'}…`);
    await Promise.all(d);
    if (snapshotFaces) model.applyFaces(snapshotFaces);
    snapshotFaces = null;
    app.seq = j.seq;
    app.ready = true;
    setLoading(null);
    if (firstSnapshot) {
      firstSnapshot = false;
      rig.preset(params.get('view') && PRESETS[params.get('view')] ? params.get('view') : 'front');
    }
    sendPresence(true);
    updateStats();
    render();
  },
  async onDelta(j, f) {
    app.deltaAt = performance.now();
    app.lastDelta = { apply_ms: j.apply_ms, queue_ms: j.queue_ms };
    const d = decodes; decodes = [];
    await Promise.all(d);
    app.decodedAt = performance.now();
    if (f) model.applyFaces(f);
    app.seq = j.seq;
    app.deltas++;
    deltaUnshown = true;
    if (j.base) app.base = j.base;
    if (j.eraser) app.eraser = j.eraser;
    if (j.client !== app.client) presence.flash(j.client);
    updateStats();
    render();
  },
  // Faces halved where a stroke needed it (big faces): the mesh grows, nothing looks different.
  onRefine(j) { model.refine(j.records); app.faces = model.faces; edges.redraw(); },
  onEdges(masks) { model.setEdges(masks); edges.redraw(); },
  onPresence(j) { presence.set(j); render(); },
  onLeave(j) { presence.remove(j.client); render(); },
  onRenamed(j) { setName(j.name); docs.remember(docId, j.name); },
  // Another client (or this one) chose the document's up axis: the preset views follow it.
  onSettings(j) { if (setUp(j.up, true) && model.mesh) rig.preset('front'); },
  // The server dropped our oldest undo steps to stay within its memory budget (no --data).
  onUndoDepth(j) { if (j.user === app.user) toast(`Undo now goes back ${j.depth} step${j.depth === 1 ? '' : 's'} (server memory limit).`); },
  onError(j) { if (j.code !== 'unknown_document') reportError({ code: j.code, message: j.reason }); },
});
session.connect();

// The document's up axis ("y" or "z", stored with it): which way the preset views keep up.
function setUp(up, announce) {
  up = up === 'z' ? 'z' : 'y';
  $('up-axis').value = up;
  app.up = up;
  if (rig.up === up) return false;
  rig.up = up;
  if (announce) toast(up === 'z' ? 'Z is up: the views follow.' : 'Y is up: the views follow.', 'ok');
  return true;
}
$('up-axis').addEventListener('change', async () => {
  const want = $('up-axis').value;
  try { await session.request({ type: 'settings', up: want }); } catch (e) { reportError(e); $('up-axis').value = rig.up; }
});

function setName(n) {
  app.name = n;
  if (document.activeElement !== $('doc-name')) $('doc-name').value = n;
  document.title = n + ' — Chameleon';
}

function updateStats() {
  const s = atlas.stats();
  $('stats').textContent = `${model.faces.toLocaleString()} faces · ${model.refs.size} patches · atlas ${s.layers}×${s.size}² ${(100 * s.fill).toFixed(0)}% · seq ${app.seq}`;
}

// ---- operations -----------------------------------------------------------------------------
// A drag is one gesture (PROTOCOL.md §4.1): its pieces share an id, the last says "end", and the
// server makes them one stroke (one walk, one compositing, one undo step for every client).
let gestureSeq = 0;

function sendOp(op) {
  if (op.color && (op.op === 'stroke' || op.op === 'fill' || op.op === 'dunk')) useColor(op.color);
  app.pending++;
  busyStart(op.op);
  return session.request({ type: 'op', op }).then((ack) => { app.acks++; return ack; }).finally(() => { app.pending--; busyEnd(); });
}

// Waits over 300 ms say so: a pill over the model while operations are unanswered.
const BUSY_TEXT = { stroke: 'Painting', fill: 'Filling', dunk: 'Dunking', undo: 'Undoing', redo: 'Redoing', boundary: 'Marking edges' };
let busyTimer = 0, busyWhat = '';
function busyStart(what) {
  busyWhat = BUSY_TEXT[what] || 'Working';
  if (!busyTimer && $('busy').hidden) busyTimer = setTimeout(() => { busyTimer = 0; if (app.pending > 0) showBusy(); }, 300);
}
function showBusy() {
  $('busy-text').textContent = `${busyWhat}… waiting for the server${app.pending > 1 ? ` (${app.pending} operations)` : ''}`;
  $('busy').hidden = false;
}
function busyEnd() {
  if (app.pending > 0) { if (!$('busy').hidden) showBusy(); return; }
  clearTimeout(busyTimer); busyTimer = 0;
  $('busy').hidden = true;
}

async function undo() {
  try { await sendOp({ op: 'undo' }); } catch (e) { reportError(e); }
}
async function redo() {
  try { await sendOp({ op: 'redo' }); } catch (e) { reportError(e); }
}

// ---- tools ---------------------------------------------------------------------------------------
const colorInputs = [$('color'), $('color2')];
function color() { return $('color').value.toLowerCase(); }
function setColor(c) {
  c = c.toLowerCase();
  for (const i of colorInputs) i.value = c;
  if (document.activeElement !== $('hex')) $('hex').value = c;
  $('hex').classList.remove('bad');
  overlay.redraw();
  saveBrush();
}
for (const i of colorInputs) i.addEventListener('input', () => setColor(i.value));
const SWATCHES = ['#e8463c', '#f08a24', '#f4d03f', '#7bc043', '#34c38f', '#2e9fd8', '#4b5fd6', '#9b59b6',
  '#ec7ab8', '#8b5a2b', '#f5e6cf', '#ffffff', '#bfc5cf', '#7f8793', '#3d434f', '#111111'];
for (const c of SWATCHES) {
  const b = document.createElement('button');
  b.style.background = c; b.title = c;
  b.onclick = () => setColor(c);
  $('swatches').appendChild(b);
}
function size() { return Number($('size').value); }
function setSize(v) {
  v = Math.max(1, Math.min(120, Math.round(v)));
  $('size').value = v; $('size-out').textContent = v;
  updateBrushCursor();
  saveBrush();
}
$('size').addEventListener('input', () => setSize(size()));
$('hex').addEventListener('input', () => {
  let v = $('hex').value.trim().toLowerCase();
  if (!v.startsWith('#')) v = '#' + v;
  if (/^#[0-9a-f]{6}$/.test(v)) setColor(v); else $('hex').classList.add('bad');
});
$('hex').addEventListener('blur', () => { $('hex').value = color(); $('hex').classList.remove('bad'); });
// The last 8 colours painted with (per browser).
const RECENT_KEY = 'chameleon.recent';
let recent = [];
try { recent = (JSON.parse(localStorage.getItem(RECENT_KEY) || '[]') || []).filter((c) => /^#[0-9a-f]{6}$/.test(c)).slice(0, 8); } catch (e) { recent = []; }
function showRecent() {
  const el = $('recent');
  el.innerHTML = '';
  for (const c of recent) {
    const b = document.createElement('button');
    b.style.background = c; b.title = c;
    b.onclick = () => setColor(c);
    el.appendChild(b);
  }
}
function useColor(c) {
  recent = [c, ...recent.filter((x) => x !== c)].slice(0, 8);
  try { localStorage.setItem(RECENT_KEY, JSON.stringify(recent)); } catch (e) { /* private mode */ }
  showRecent();
}
showRecent();
function hardness() { return Number($('hardness').value) / 100; }
function setHardness(v) {
  $('hardness').value = String(Math.max(0, Math.min(100, Math.round(v))));
  $('hardness-out').textContent = $('hardness').value + '%';
  overlay.redraw();
  saveBrush();
}
$('hardness').addEventListener('input', () => setHardness(Number($('hardness').value)));
function opacity() { return Number($('opacity').value) / 100; }
function setOpacity(v) {
  $('opacity').value = String(Math.max(1, Math.min(100, Math.round(v))));
  $('opacity-out').textContent = $('opacity').value + '%';
  saveBrush();
}
$('opacity').addEventListener('input', () => setOpacity(Number($('opacity').value)));

// Brush settings persist per browser (colour, size, opacity).
const BRUSH_KEY = 'chameleon.brush';
let brushReady = false;   // nothing is saved before the stored settings are read
function saveBrush() {
  if (!brushReady) return;
  try { localStorage.setItem(BRUSH_KEY, JSON.stringify({ color: color(), size: size(), opacity: Number($('opacity').value), hardness: Number($('hardness').value), under: $('under').checked, mirror: $('mirror').value })); } catch (e) { /* private mode */ }
}
function loadBrush() {
  let b = null;
  try { b = JSON.parse(localStorage.getItem(BRUSH_KEY) || 'null'); } catch (e) { return; }
  if (!b || typeof b !== 'object') return;
  if (typeof b.color === 'string' && /^#[0-9a-f]{6}$/i.test(b.color)) setColor(b.color);
  if (Number.isFinite(b.size)) setSize(b.size);
  if (Number.isFinite(b.opacity)) setOpacity(b.opacity);
  if (typeof b.under === 'boolean') $('under').checked = b.under;
  if (Number.isFinite(b.hardness)) setHardness(b.hardness);
  if (['', 'x', 'y', 'z'].includes(b.mirror)) $('mirror').value = b.mirror;
}
$('under').addEventListener('change', () => saveBrush());
$('mirror').addEventListener('change', () => saveBrush());
loadBrush();
brushReady = true;

function setTool(t) {
  tool = t;
  for (const b of document.querySelectorAll('.tool[data-tool]')) b.classList.toggle('active', b.dataset.tool === t);
  canvas.className = 'tool-' + t;
  updateBrushCursor();
}
for (const b of document.querySelectorAll('.tool[data-tool]')) b.addEventListener('click', () => setTool(b.dataset.tool));
setTool('brush');
$('btn-undo').onclick = undo;
$('btn-redo').onclick = redo;
$('btn-dunk').onclick = async () => {
  if (!app.ready) return;
  try { await sendOp({ op: 'dunk', color: color() }); } catch (e) { reportError(e); }
};
for (const b of document.querySelectorAll('[data-view]')) b.addEventListener('click', () => { if (model.mesh) rig.preset(b.dataset.view); });
$('shade').checked = !flat;
$('shade').addEventListener('change', () => { model.material.uniforms.flatShade.value = $('shade').checked ? 0 : 1; render(); });

// ---- keyboard ------------------------------------------------------------------------------------
let spaceDown = false;
window.addEventListener('keydown', (e) => {
  const t = e.target;
  if (t instanceof HTMLInputElement && (t.type === 'text' || t.type === 'search' || !t.type)) return;
  if (e.key === 'Escape') { for (const m of document.querySelectorAll('.menu')) m.hidden = true; $('keys').hidden = true; return; }
  if (e.key === '?') { $('keys').hidden = !$('keys').hidden; e.preventDefault(); return; }
  const mod = e.ctrlKey || e.metaKey;
  const k = e.key.toLowerCase();
  if (mod && k === 'z') { e.preventDefault(); if (e.shiftKey) redo(); else undo(); return; }
  if (mod && k === 'y') { e.preventDefault(); redo(); return; }
  if (mod) return;
  if (e.key === '[') { setSize(size() > 10 ? size() - Math.max(1, Math.round(size() * 0.15)) : size() - 1); e.preventDefault(); }
  else if (e.key === ']') { setSize(size() >= 10 ? size() + Math.max(1, Math.round(size() * 0.15)) : size() + 1); e.preventDefault(); }
  else if (k === 'b') setTool('brush');
  else if (k === 'l') setTool('laser');
  else if (k === 'f') setTool('fill');
  else if (k === 'x') setTool('eraser');
  else if (k === 'i') setTool('dropper');
  else if (k === 'e') setTool('edges');
  else if (k === 'd') $('btn-dunk').click();
  else if (e.key >= '1' && e.key <= '6') rig.preset(['front', 'back', 'left', 'right', 'top', 'bottom'][Number(e.key) - 1]);
  else if (e.key === ' ') { spaceDown = true; canvas.classList.add('camera'); e.preventDefault(); }
});
window.addEventListener('keyup', (e) => { if (e.key === ' ') { spaceDown = false; canvas.classList.remove('camera'); } });

// ---- picking the model under a screen point --------------------------------------------------
const raycaster = new THREE.Raycaster();
function hitTest(x, y) {
  if (!model.mesh) return null;
  const ndc = new THREE.Vector2(2 * x / rig.width - 1, 1 - 2 * y / rig.height);
  raycaster.setFromCamera(ndc, camera);
  const hits = raycaster.intersectObject(model.mesh, false);
  return hits.length ? hits[0] : null;
}

// ---- pointer input: paint with the left button, camera with right / middle / Space / Alt -----
const PAUSE_MS = 250, CHUNK_MS = 1000;

function local(e) { return { x: e.offsetX, y: e.offsetY }; }

canvas.addEventListener('contextmenu', (e) => e.preventDefault());
canvas.addEventListener('pointerdown', (e) => {
  if (!app.ready) {
    // Offline (or still loading): a stroke drawn now could not be sent; say so rather than drop it.
    if (e.button === 0 && meshBuilt) toast('Not connected: strokes are not sent until the connection is back.', 'error');
    return;
  }
  try { canvas.setPointerCapture(e.pointerId); } catch (err) { /* a synthetic or vanished pointer */ }
  const p = local(e);
  pointers.set(e.pointerId, p);
  if (pointers.size === 2) {
    // A second finger: the gesture is a pinch; a stroke just begun is dropped.
    if (drag && drag.kind === 'paint' && stroke && !stroke.sentAny) { dropWalk(stroke); stroke = null; overlay.setCurrent(null); }
    else if (drag && drag.kind === 'paint') finishStroke();
    const [a, b] = [...pointers.values()];
    drag = { kind: 'pinch', dist: Math.hypot(a.x - b.x, a.y - b.y), mid: { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 } };
    return;
  }
  if (pointers.size > 2) return;
  $('hint').classList.add('gone');
  const cameraButton = e.button === 2 || e.button === 1 || (e.button === 0 && (e.altKey || spaceDown));
  if (cameraButton) {
    const pan = e.button === 1 || e.shiftKey || !hitTest(p.x, p.y);
    drag = { kind: pan ? 'pan' : 'rotate', x: p.x, y: p.y };
    canvas.classList.add('dragging');
    return;
  }
  if (e.button !== 0) return;
  if (tool === 'fill') { doFill(p); return; }
  if (tool === 'edges') { edges.start(p, e.shiftKey); drag = { kind: 'edges' }; return; }
  if (tool === 'dropper') { doPick(p); return; }
  if (e.shiftKey && lastEnd) { straightLine(p); return; }
  drag = { kind: 'paint' };
  // A pen's pressure rides on each point ([x, y, p], PROTOCOL.md §4.1); a mouse has none.
  const pen = e.pointerType === 'pen' && $('pressure').value ? $('pressure').value : '';
  stroke = newStroke([pen ? [p.x, p.y, penPressure(e)] : [p.x, p.y]], pen);
  startWalk(stroke, null);
  walkAdd(stroke, stroke.points);
  overlay.setCurrent(stroke);
  armPause();
  render();
});

canvas.addEventListener('pointermove', (e) => {
  const p = local(e);
  moveBrushCursor(p, e.pointerType);
  if (pointers.has(e.pointerId)) pointers.set(e.pointerId, p);
  if (!drag) { hoverPresence(p); return; }
  if (drag.kind === 'paint' && stroke) {
    const evs = e.getCoalescedEvents ? e.getCoalescedEvents() : [e];
    const added = [];
    for (const ce of (evs.length ? evs : [e])) {
      const q = [ce.offsetX, ce.offsetY];
      const last = stroke.points[stroke.points.length - 1];
      if (last && Math.hypot(q[0] - last[0], q[1] - last[1]) < 0.75) continue;
      if (stroke.pen) q.push(penPressure(ce));
      stroke.points.push(q);
      added.push(q);
    }
    walkAdd(stroke, added);
    stroke.lastMove = performance.now();
    overlay.setCurrent(stroke);
    armPause();
    if (stroke.opacity >= 1 && performance.now() - stroke.started > CHUNK_MS) flushStroke('chunk');
    hoverPresence(p);
    render();
  } else if (drag.kind === 'edges') {
    edges.move(p);
  } else if (drag.kind === 'rotate') {
    rig.rotate(drag.x, drag.y, p.x, p.y); drag.x = p.x; drag.y = p.y;
  } else if (drag.kind === 'pan') {
    rig.pan(p.x - drag.x, p.y - drag.y); drag.x = p.x; drag.y = p.y;
  } else if (drag.kind === 'pinch' && pointers.size >= 2) {
    const [a, b] = [...pointers.values()];
    const dist = Math.hypot(a.x - b.x, a.y - b.y), mid = { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
    // Two fingers: pinching zooms about their midpoint, moving them together turns the model.
    if (dist > 0 && drag.dist > 0) rig.zoom(drag.dist / dist, mid.x, mid.y, hitTest(mid.x, mid.y)?.point);
    rig.rotate(drag.mid.x, drag.mid.y, mid.x, mid.y);
    drag.dist = dist; drag.mid = mid;
  }
});

function endPointer(e) {
  pointers.delete(e.pointerId);
  if (!drag) return;
  if (drag.kind === 'paint') { if (stroke) stroke.points.length && finishStroke(); }
  if (drag.kind === 'edges') edges.finish();
  if (drag.kind === 'pinch' && pointers.size > 0) { drag = { kind: 'idle' }; return; }
  drag = null;
  canvas.classList.remove('dragging');
}
canvas.addEventListener('pointerup', endPointer);
canvas.addEventListener('pointercancel', endPointer);
canvas.addEventListener('pointerleave', () => { $('brush-cursor').hidden = true; if (!drag) hoverPresence(null); });
canvas.addEventListener('wheel', (e) => {
  e.preventDefault();
  if (!model.mesh) return;
  const dy = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
  // Toward the point under the cursor, which stays under it (the background: the target's plane).
  rig.zoom(Math.exp(dy * 0.0015), e.offsetX, e.offsetY, hitTest(e.offsetX, e.offsetY)?.point);
}, { passive: false });

function armPause() {
  clearTimeout(pauseTimer);
  pauseTimer = setTimeout(() => { if (stroke && drag && drag.kind === 'paint') flushStroke('pause'); }, PAUSE_MS);
}

// Shift+click with the brush: a straight line from where the last stroke ended (the model point
// there, seen from the current view) to the click, as a stroke of its own.
let lastEnd = null;
function rememberEnd(pt) {
  const hit = pt && hitTest(pt[0], pt[1]);
  if (hit) lastEnd = hit.point.clone();
}
function straightLine(p) {
  const a3 = lastEnd.clone().project(camera);
  if (!(a3.z > -1 && a3.z < 1)) { lastEnd = null; return; }
  const a = [(a3.x + 1) / 2 * rig.width, (1 - a3.y) / 2 * rig.height];
  const n = Math.max(1, Math.ceil(Math.hypot(p.x - a[0], p.y - a[1]) / 2));
  const points = [];
  for (let i = 0; i <= n; i++) points.push([a[0] + (p.x - a[0]) * i / n, a[1] + (p.y - a[1]) * i / n]);
  stroke = newStroke(points, '');
  startWalk(stroke, null);
  walkAdd(stroke, stroke.points);
  overlay.setCurrent(stroke);
  finishStroke();
  render();
}

// A stroke of the current tool and brush settings; `pen`: what pressure drives ('' none).
function newStroke(points, pen) {
  return {
    points, radius: Math.max(0.5, size() / 2), color: color(), opacity: opacity(), hardness: hardness(), laser: tool === 'laser',
    erase: tool === 'eraser', eraser: app.eraser || 'texture', pen, lastMove: performance.now(), started: performance.now(),
    view: rig.version, wireCamera: rig.wire(), gesture: (gestureSeq = gestureSeq % 4294967295 + 1), under: $('under').checked,
    mirror: $('mirror').value,
  };
}
function penPressure(e) {
  const v = Number(e.pressure);
  return Number.isFinite(v) && v > 0 ? Math.min(1, Math.round(v * 1000) / 1000) : 0.5;
}

function finishStroke() {
  clearTimeout(pauseTimer);
  if (stroke && stroke.points.length) rememberEnd(stroke.points[stroke.points.length - 1]);
  flushStroke('up');
  stroke = null;
  overlay.setCurrent(null);
}

// Sends the stroke drawn so far as one operation; drawing goes on from its last point.
function flushStroke(why) {
  if (!stroke || stroke.points.length === 0) return;
  if (app.holdStrokes && why !== 'up') return;   // test hook: keep the stroke local (feedback only)
  if (why === 'view' && stroke.view === rig.version) return;
  if (stroke.sentAny && stroke.points.length === 1) {
    // Only the joint with the piece before: nothing new to send.
    if (why === 'up' || why === 'view') { dropWalk(stroke); stroke.points = []; }
    return;
  }
  const s = stroke;
  const radius = s.radius;
  const op = { op: 'stroke', camera: s.wireCamera, points: s.points, radius, color: s.color, opacity: s.opacity, laser: s.laser,
               gesture: s.gesture };
  if (s.pen && s.pen !== 'size') op.pen = s.pen;
  if (s.erase) op.erase = true;
  if (s.under) op.under = true;
  if (s.hardness < 1) op.hardness = s.hardness;
  if (s.mirror) op.mirror = s.mirror;
  if (why === 'up') op.end = true;
  const w = s.walk, wm = s.walkM;
  const shown = overlay.addPending({ points: s.points, radius, color: s.color, opacity: s.opacity, hardness: s.hardness, view: s.view, laser: s.laser,
                                     pen: s.pen, erase: s.erase, eraser: s.eraser, mirror: s.mirror,
                                     faces: w ? w.kept : [], facesM: wm ? wm.kept : [], ramp: s.ramp });
  const quiet = s.sentAny ? ['off_model'] : [];   // a later piece of a stroke may leave the model
  sendOp(op).catch((e) => reportError(e, quiet)).finally(() => {
    model.markFeedback(shown.faces, -1); model.markFeedback(shown.facesM, -1, true); overlay.removePending(shown); render();
  });
  const last = s.points[s.points.length - 1];
  // What the next piece's walks continue from (the server keeps the last piece that painted).
  const prev = w && w.kept.length ? { view: s.view, faces: w.kept, front: w.front } : s.prevPiece;
  const prevM = wm && wm.kept.length ? { view: s.view, faces: wm.kept, front: wm.front } : s.prevMirror;
  // The next piece starts where this one ended, in the current view.
  stroke = { ...s, points: why === 'up' ? [] : [last], started: performance.now(), view: rig.version, wireCamera: rig.wire(), sentAny: true,
             walk: null, walkM: null, prevPiece: prev, prevMirror: prevM, ramp: undefined };
  if (why === 'view') { stroke.points = []; }
  if (why !== 'up') { startWalk(stroke, prev, prevM); walkAdd(stroke, stroke.points); }
  overlay.setCurrent(stroke.points.length ? stroke : null);
  // At the last piece the picture is the same (the stroke moved from "current" to "in flight"):
  // no frame now, so that the one showing the server's result is not queued behind it.
  if (why !== 'up') render();
}

// ---- the feedback walk: the faces the server will paint (walk.js) -----------------------------
let topo = null;
function topology() {
  if (!topo || topo.version !== model.topoVersion) topo = new Topology(model);
  return topo;
}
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
function newWalk(s, camera, prev) {
  const w = new PieceWalk(model, topology(), camera, Math.max(0.5, s.radius));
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
// The model under a screen point for the mirror image's walk: the ray through it, reflected.
function hitMirrored(x, y, S) {
  if (!model.mesh) return null;
  raycaster.setFromCamera(new THREE.Vector2(2 * x / rig.width - 1, 1 - 2 * y / rig.height), camera);
  const o = raycaster.ray.origin.clone().applyMatrix4(S);
  const d = raycaster.ray.origin.clone().add(raycaster.ray.direction).applyMatrix4(S).sub(o).normalize();
  raycaster.ray.set(o, d);
  const hits = raycaster.intersectObject(model.mesh, false);
  return hits.length ? hits[0] : null;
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
    for (const [x, y] of pts) {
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

async function doFill(p) {
  const op = { op: 'fill', camera: rig.wire(), point: [p.x, p.y], color: color() };
  if ($('fill-mode').value === 'erase') op.erase = true;
  if ($('mirror').value) op.mirror = $('mirror').value;
  try { await sendOp(op); } catch (e) { reportError(e); }
}
async function doPick(p) {
  if ($('pick-mode').value === 'seen') {
    // What you see: the pixel as drawn (shading included), read right after drawing the frame.
    if (!hitTest(p.x, p.y)) { toast('Nothing there to pick.'); return; }
    const was = model.material.uniforms.overlayOn.value;
    model.material.uniforms.overlayOn.value = 0;
    renderer.render(scene, camera);
    model.material.uniforms.overlayOn.value = was;
    const gl = renderer.getContext(), k = renderer.getPixelRatio(), px = new Uint8Array(4);
    gl.readPixels(Math.floor(p.x * k), Math.floor((rig.height - p.y) * k), 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const c = '#' + [px[0], px[1], px[2]].map((v) => v.toString(16).padStart(2, '0')).join('');
    setColor(c); toast('Picked ' + c + ' (as seen)', 'ok'); setTool(prevPaintTool);
    render();
    return;
  }
  try {
    const r = await session.request({ type: 'pick', camera: rig.wire(), point: [p.x, p.y] });
    if (r.hit) { setColor(r.color); toast('Picked ' + r.color, 'ok'); setTool(prevPaintTool); } else toast('Nothing there to pick.');
  } catch (e) { reportError(e); }
}

// ---- boundary edges: the Edges tool (edges.js) -------------------------------------------------
const edges = new EdgeTool({ model, scene, camera, rig, hitTest, topology, sendOp, toast, reportError, render });
Object.defineProperty(app, 'markedEdges', { get: () => edges.marked });   // test hook: edges drawn
Object.defineProperty(app, 'bvhMs', { get: () => model.bvhMs });   // the last BVH build (three-mesh-bvh), ms

// ---- brush cursor ------------------------------------------------------------------------------
let cursorPos = null;
function moveBrushCursor(p, type) {
  cursorPos = p;
  const el = $('brush-cursor');
  el.hidden = !PAINT_TOOLS.has(tool) || type === 'touch';
  el.style.left = p.x + 'px'; el.style.top = p.y + 'px';
}
function updateBrushCursor() {
  const el = $('brush-cursor');
  const d = Math.max(4, size());
  el.style.width = d + 'px'; el.style.height = d + 'px';
  if (!PAINT_TOOLS.has(tool)) el.hidden = true;
  if (PAINT_TOOLS.has(tool)) prevPaintTool = tool;
}

// ---- presence: rate-limited to 20 per second (the server coalesces too) ---------------------------
let presenceTimer = 0, presenceDue = null, lastPresenceAt = 0;
function sendPresence(full) {
  const msg = { type: 'presence' };
  if (full) { msg.name = myName; msg.color = myColor; }
  if (presenceDue !== null) msg.cursor = presenceDue;
  else if (full) msg.cursor = null;
  presenceDue = null;
  lastPresenceAt = performance.now();
  session.send(msg);
}
function hoverPresence(p) {
  if (!app.ready) return;
  const hit = p ? hitTest(p.x, p.y) : null;
  presenceDue = hit ? [hit.point.x, hit.point.y, hit.point.z].map((v) => Math.round(v * 1e5) / 1e5) : null;
  const wait = 50 - (performance.now() - lastPresenceAt);
  if (wait <= 0) sendPresence(false);
  else if (!presenceTimer) presenceTimer = setTimeout(() => { presenceTimer = 0; sendPresence(false); }, wait);
}
$('my-name').value = myName;
$('my-name').addEventListener('change', () => {
  myName = $('my-name').value.trim().slice(0, 40) || myName;
  $('my-name').value = myName;
  try { localStorage.setItem('chameleon.name', myName); } catch (e) { /* ignore */ }
  presence.setMe(myName, myColor);
  session.send({ type: 'presence', name: myName });
});

// ---- documents: rename, list, upload, share, export -------------------------------------------
$('doc-name').addEventListener('keydown', (e) => { if (e.key === 'Enter') $('doc-name').blur(); if (e.key === 'Escape') { $('doc-name').value = app.name; $('doc-name').blur(); } });
$('doc-name').addEventListener('change', async () => {
  const n = $('doc-name').value.trim();
  if (!n || n === app.name) { $('doc-name').value = app.name; return; }
  try { await session.request({ type: 'rename', name: n }); toast('Renamed to “' + n + '”', 'ok'); } catch (e) { reportError(e); $('doc-name').value = app.name; }
});

function toggleMenu(menu, show) {
  for (const m of document.querySelectorAll('.menu')) if (m !== menu) m.hidden = true;
  menu.hidden = show === undefined ? !menu.hidden : !show;
}
document.addEventListener('pointerdown', (e) => { if (!e.target.closest('.menu-wrap')) for (const m of document.querySelectorAll('.menu')) m.hidden = true; });
// Small screens: the panel is a sheet over the model, opened and closed from the header.
function showPanel(open) {
  $('panel').classList.toggle('open', open);
  $('btn-panel').classList.toggle('on', open);
  $('btn-panel').setAttribute('aria-expanded', String(open));
}
$('btn-panel').onclick = () => showPanel(!$('panel').classList.contains('open'));
canvas.addEventListener('pointerdown', () => { if ($('panel').classList.contains('open')) showPanel(false); }, true);
$('keys').addEventListener('click', () => { $('keys').hidden = true; });
async function deleteDoc(d) {
  if (!window.confirm(`Delete “${d.name}”? Its paint is gone for everyone; this cannot be undone.`)) return;
  try {
    const r = await fetch(`/api/documents/${encodeURIComponent(d.id)}`, { method: 'DELETE' });
    if (!r.ok && r.status !== 404) throw new Error(`HTTP ${r.status}`);
    docs.forget(d.id);
    toast(`Deleted “${d.name}”.`, 'ok');
    docs.renderList($('docs-list'), docId, deleteDoc);
  } catch (e) { toast(`Could not delete “${d.name}”: ${e.message}`, 'error'); }
}
$('btn-docs').onclick = () => { docs.renderList($('docs-list'), docId, deleteDoc); toggleMenu($('docs-menu')); };
$('btn-open-sample').onclick = () => { location.href = '/?doc=sample'; };
$('btn-export').onclick = () => { toggleMenu($('export-menu')); if (!$('export-menu').hidden) atlasSizes(); };
// The export menu's sizes, each with the atlas an export at that size gets (GET …/atlas, which
// packs as the export does), asked one after the other while the menu is open.
let atlasAsked = -1;
async function atlasSizes() {
  if (atlasAsked === app.seq) return;
  const asked = atlasAsked = app.seq;
  let complete = true;
  for (const o of $('export-size').options) {
    if ($('export-menu').hidden || atlasAsked !== asked) { complete = false; break; }
    const label = o.value === '16384' ? 'as painted' : `${o.value}²`;
    try {
      const r = await fetch(`/api/documents/${encodeURIComponent(docId)}/atlas?max_size=${o.value}`);
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      const a = await r.json();
      o.textContent = `${label} → ${a.width} × ${a.height}${a.scale < 0.999 ? ` (${Math.round(100 * a.scale)} %)` : ''}`;
    } catch (e) { o.textContent = label; complete = false; }
  }
  if (!complete && atlasAsked === asked) atlasAsked = -1;   // ask again when the menu reopens
}
$('btn-export-glb').onclick = () => { toggleMenu($('export-menu'), false); exportDoc('glb'); };
$('btn-export-zip').onclick = () => { toggleMenu($('export-menu'), false); exportDoc('zip'); };
$('btn-share').onclick = async () => {
  const url = `${location.origin}/?doc=${encodeURIComponent(docId)}`;
  app.shareUrl = url;
  try { await navigator.clipboard.writeText(url); toast('Share link copied: ' + url, 'ok'); } catch (e) { window.prompt('Copy this link to share the document:', url); }
};

function progressBox(text, frac) {
  const box = $('upload-box');
  if (text === null) { box.hidden = true; return; }
  box.hidden = false;
  $('upload-text').textContent = text;
  $('upload-bar').style.width = (frac === undefined ? 0 : Math.round(100 * frac)) + '%';
}

async function exportDoc(fmt) {
  const label = fmt === 'glb' ? 'GLB' : 'OBJ zip';
  progressBox(`Exporting ${label}…`, 0);
  try {
    const blob = await docs.download(`/api/documents/${encodeURIComponent(docId)}/export.${fmt}?max_size=${encodeURIComponent($('export-size').value)}`, (loaded, total) => {
      progressBox(total ? `Downloading ${label}… ${(loaded / 1048576).toFixed(1)} of ${(total / 1048576).toFixed(1)} MB` : `Preparing ${label}…`, total ? loaded / total : 0.05);
    });
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob);
    a.download = (app.name || 'model').replace(/[\\/:*?"<>|]+/g, '_') + (fmt === 'glb' ? '.glb' : '.zip');
    document.body.appendChild(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 10000);
    progressBox(null);
    toast(`Exported ${a.download}`, 'ok');
  } catch (e) {
    progressBox(null);
    toast(`Export failed: ${e.message}`, 'error');
  }
}

async function uploadFile(file) {
  if (!file) return;
  progressBox(`Uploading ${file.name}…`, 0);
  try {
    const r = await docs.upload(file, (loaded, total) => {
      const f = total ? loaded / total : 0;
      progressBox(f < 1 ? `Uploading ${file.name}… ${Math.round(100 * f)}%` : `Unwrapping ${file.name} on the server…`, f);
    }, { seams: $('upload-seams').checked });
    docs.remember(r.id, r.name);
    progressBox(`Opening ${r.name}…`, 1);
    location.href = `/?doc=${r.id}${flat ? '&flat=1' : ''}`;
  } catch (e) {
    progressBox(null);
    toast(`Upload failed: ${e.message}`, 'error');
  }
}
$('btn-upload').onclick = () => $('file').click();
$('file').addEventListener('change', () => { uploadFile($('file').files[0]); $('file').value = ''; });
let dragDepth = 0;
window.addEventListener('dragenter', (e) => { if ([...e.dataTransfer.types].includes('Files')) { dragDepth++; $('drop').hidden = false; e.preventDefault(); } });
window.addEventListener('dragover', (e) => { if ([...e.dataTransfer.types].includes('Files')) e.preventDefault(); });
window.addEventListener('dragleave', () => { if (--dragDepth <= 0) { dragDepth = 0; $('drop').hidden = true; } });
window.addEventListener('drop', (e) => {
  e.preventDefault();
  dragDepth = 0; $('drop').hidden = true;
  const f = e.dataTransfer.files && e.dataTransfer.files[0];
  if (f) uploadFile(f);
});

// ---- test hooks -------------------------------------------------------------------------------
Object.assign(app, {
  camera: () => rig.wire(),
  hit: (x, y) => !!hitTest(x, y),
  // The face under a point, through the BVH and (brute force) without it: the two must agree.
  hitFace: (x, y, brute = false) => {
    const g = model.mesh && model.mesh.geometry, bt = g && g.boundsTree;
    if (brute && g) g.boundsTree = null;
    try { const h = hitTest(x, y); return h ? h.faceIndex : -1; } finally { if (brute && g) g.boundsTree = bt; }
  },
  turn: (dx, dy) => rig.rotate(rig.width / 2, rig.height / 2, rig.width / 2 + dx, rig.height / 2 + dy),
  setMinify: (on) => { model.material.uniforms.minify.value = on ? 1 : 0; render(); },
  faceAt: (x, y) => { const h = hitTest(x, y); return h ? h.faceIndex : -1; },
  hitDistance: (x, y) => { const h = hitTest(x, y); return h ? h.distance : 0; },
  feedbackFaces: () => { let n = 0; for (const c of model.fbCount) n += c > 0; return n; },
  overlayActive: () => overlay.active,
  preset: (n) => rig.preset(n),
  bounds: () => model.centre ? { centre: model.centre.toArray(), radius: model.radius } : null,
  atlasStats: () => atlas.stats(),
  patchesInUse: () => model.refs.size,
  hash: () => session.request({ type: 'hash' }),
  others: () => presence.list(),
  renderNow: () => { needRender = true; forceFrame = true; },
  session,
});
dracoModule().catch((e) => toast(e.message, 'error'));
