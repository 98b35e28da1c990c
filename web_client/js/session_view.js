// The document as the server sends it (session.js): the snapshot (welcome, mesh, patches, faces)
// and every delta applied to the model; operations sent and their acknowledgements; the up
// axis; our presence (cursor and name), rate-limited.
import { $, app, docId, params } from './state.js';
import { Close, Session } from './session.js';
import { decodePatch, stackedHeight } from './atlas.js';
import { PRESETS } from './camera.js';
import { decodeMesh } from './draco.js';
import * as docs from './docs.js';
import { atlas, model, presence, rig, scene, render, hitTest } from './view.js';
import { toast, reportError, setLoading, setStatus, setName, updateStats, busyStart, busyEnd } from './ui.js';

// What the tools (tools.js) hear from the session, set by tools.js when it loads: callbacks rather
// than an import, because tools.js imports this module (sendOp, undo, redo, the session).
export const toolHooks = {
  colorUsed: (c) => {},    // an operation that paints with colour c is sent (the recent colours)
  edgesChanged: () => {},  // faces refined or boundary edges changed: the Edges tool redraws
};

function loadProgress(stage) {
  if (app.ready) return;
  const l = app.load;
  const total = Math.max(1, l.patchesExpected);
  const mb = l.patchBytes > 262144 ? ` (${(l.patchBytes / 1048576).toFixed(1)} MB)` : '';
  const what = stage || (l.meshBuilt ? `${Math.min(l.patchesSeen, total)} / ${total} patches${mb}` : 'mesh');
  setLoading(`Loading ${app.name || 'model'}… ${what}`, (l.meshBuilt ? 0.25 : 0.05) + 0.7 * Math.min(1, l.patchesSeen / total) + (stage ? 0.05 : 0));
}

export const session = new Session(docId, app.me.token, {
  onStatus(s) {
    setStatus(s, () => session.retryNow());
    if (s.state === 'offline' || s.state === 'connecting') app.ready = false;
    if (!app.ready && s.state !== 'closed' && s.state !== 'offline') setLoading(s.text, 0.02);
    if (s.state === 'offline' && !app.load.meshBuilt) setLoading(s.text, 0);
  },
  onClosed(code, text) {
    app.ready = false;
    setLoading(null);
    toast(text.charAt(0).toUpperCase() + text.slice(1) + '.', 'error');
    if (code === Close.unknown_document || code === Close.deleted) {
      dropQueue(code === Close.deleted ? 'the document was deleted' : 'there is no such document');
      // Nothing here to export or paint with: say so where it shows.
      if (code === Close.unknown_document) { docs.forget(docId); setName('Unknown document'); }
      for (const id of ['btn-export', 'btn-undo', 'btn-redo', 'btn-dunk']) if ($(id)) $(id).disabled = true;
      presence.clear();
      $('people-count').textContent = '0';
    }
  },
  // Another server holds the document now (PROTOCOL.md §9.10): the session reconnects at once.
  onMoved() { app.moves = (app.moves || 0) + 1; },
  onWelcome(j) {
    const l = app.load;
    setUp(j.settings && j.settings.up, false);
    setFloor(j.settings && j.settings.texel_floor, false);
    app.client = j.client; app.user = j.user; app.seq = j.seq; app.faces = j.faces;
    app.eraser = j.eraser || 'texture';   // what the eraser brings back: '#rrggbb' or the imported texture
    app.server = j.server || '';          // which server holds the document (several servers)
    // The shared sample says whether its paint is kept (stored like any document) or not.
    app.sample = j.sample || '';
    const note = $('sample-note');
    note.hidden = !app.sample;
    note.classList.toggle('memory', app.sample === 'memory');
    note.textContent = app.sample === 'stored' ? 'Shared sample: everyone here paints on it, and the paint is kept'
      : app.sample === 'memory' ? 'Shared sample: the paint is not kept when the server restarts — upload your own model to keep yours' : '';
    app.joins = (app.joins || 0) + 1;     // snapshots begun: 1, then one per reconnect
    setName(j.name);
    docs.remember(docId, j.name);
    l.patchesSeen = 0; l.patchBytes = 0;
    l.decodes = [];
    l.snapshotFaces = null;
    presence.clear();
    fetch(`/api/documents/${encodeURIComponent(docId)}`).then((r) => r.ok ? r.json() : null).then((i) => {
      if (i) { l.patchesExpected = i.patches; loadProgress(); }
    }).catch(() => {});
    loadProgress();
  },
  async onMesh(h, bytes) {
    const l = app.load;
    const same = l.meshBuilt && l.meshBuilt.doc === docId && l.meshBuilt.faces === h.a && l.meshBuilt.vertices === h.b;
    // A reconnect: the same mesh; back to it as loaded (the snapshot sends every refinement
    // again), and the snapshot's FACES re-point every face.
    if (same) { model.reset(); return; }
    const { positions, index, attributes } = await decodeMesh(bytes, h.a, h.b);
    const mesh = model.build(positions, index, attributes);
    if (!mesh.parent) scene.add(mesh);
    rig.setModel(model.centre, model.radius);
    l.meshBuilt = { doc: docId, faces: h.a, vertices: h.b };
    loadProgress();
  },
  // A glTF's materials (LOOK, §9.3): the lit view shows them once their images are decoded.
  async onLook(h, glb) {
    const l = app.load;
    if (l.lookBuilt && l.lookBuilt.doc === docId && l.lookBuilt.bytes === glb.byteLength && model.look) return;
    try {
      await model.setLook(glb);
      l.lookBuilt = { doc: docId, bytes: glb.byteLength };
      app.lookShown = true;
    } catch (e) {
      toast('The material could not be shown: ' + (e.message || e));
    }
    render();
  },
  onPatch(h, png) {
    const l = app.load;
    l.patchesSeen++;
    l.patchBytes += png.byteLength;
    if (l.patchesSeen % 16 === 0 || png.byteLength > 262144) loadProgress();
    const id = h.a;
    if (atlas.has(id)) { atlas.get(id).fresh = true; return; }   // immutable: cached by id
    const w = h.b & 0xffff, hh = h.b >>> 16;
    const bytes = png.slice();
    // A patch with material channels is its colour over its surface and emission channels.
    const stacked = stackedHeight(bytes) === 3 * hh;
    const parts = [0, ...(stacked ? [1, 2] : [])].map((top) => decodePatch(bytes, w, hh, atlas.maxSide, top));
    l.decodes.push(Promise.all(parts).then(([bmp, ...channels]) => {
      if (!atlas.has(id)) atlas.add(id, bmp, w, hh, stacked ? channels : null);
      atlas.get(id).fresh = true;
    }, (e) => { throw new Error(`patch ${id}: could not decode its PNG (${e.message || e})`); }));
  },
  onFaces(f) { app.load.snapshotFaces = f; },
  async onSnapshot(j) {
    const l = app.load;
    const d = l.decodes; l.decodes = [];
    if (d.length) loadProgress(`decoding ${d.length} patch${d.length === 1 ? '' : 'es'}…`);
    await Promise.all(d);
    if (l.snapshotFaces) model.applyFaces(l.snapshotFaces);
    l.snapshotFaces = null;
    app.seq = j.seq;
    app.ready = true;
    setLoading(null);
    flushQueue();
    if (l.firstSnapshot) {
      l.firstSnapshot = false;
      rig.preset(params.get('view') && PRESETS[params.get('view')] ? params.get('view') : 'front');
    }
    sendPresence(true);
    updateStats();
    render();
  },
  async onDelta(j, f) {
    app.deltaAt = performance.now();
    app.lastDelta = { apply_ms: j.apply_ms, queue_ms: j.queue_ms };
    const d = app.load.decodes; app.load.decodes = [];
    await Promise.all(d);
    app.decodedAt = performance.now();
    if (f) model.applyFaces(f);
    app.seq = j.seq;
    app.deltas++;
    app.frame.deltaUnshown = true;
    if (j.eraser) app.eraser = j.eraser;
    if (j.client !== app.client) presence.flash(j.client);
    updateStats();
    render();
  },
  // Faces halved where a stroke needed it (big faces): the mesh grows, nothing looks different.
  onRefine(j) { model.refine(j.records); app.faces = model.faces; toolHooks.edgesChanged(); },
  onEdges(masks) { model.setEdges(masks); toolHooks.edgesChanged(); },
  onPresence(j) { presence.set(j); render(); },
  onLeave(j) { presence.remove(j.client); render(); },
  onRenamed(j) { setName(j.name); docs.remember(docId, j.name); },
  // Another client (or this one) chose the document's up axis: the preset views follow it.
  onSettings(j) { setFloor(j.texel_floor, true); if (setUp(j.up, true) && model.mesh) rig.preset('front'); },
  // The server dropped our oldest undo steps to stay within its memory budget (no --data).
  onUndoDepth(j) { if (j.user === app.user) toast(`Undo now goes back ${j.depth} step${j.depth === 1 ? '' : 's'} (server memory limit).`); },
  onError(j) { if (j.code !== 'unknown_document') reportError({ code: j.code, message: j.reason }); },
});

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
// The document's texel-density floor (0: as painted; else an atlas side, PROTOCOL.md §9.4).
function setFloor(n, announce) {
  n = Number.isInteger(n) ? n : 0;
  const el = $('texel-floor');
  if (![...el.options].some((o) => Number(o.value) === n)) el.add(new Option(`at least ${n}²`, String(n)));
  const was = String(app.texelFloor || 0);
  app.texelFloor = n;
  el.value = String(n);
  if (announce && was !== el.value) toast(n ? `Strokes now paint at least as finely as a ${n}² atlas over the model.` : 'Strokes now paint as finely as they are painted.', 'ok');
}
$('texel-floor').addEventListener('change', async () => {
  const want = Number($('texel-floor').value);
  try { await session.request({ type: 'settings', texel_floor: want }); } catch (e) { reportError(e); $('texel-floor').value = String(app.texelFloor || 0); }
});
$('up-axis').addEventListener('change', async () => {
  const want = $('up-axis').value;
  try { await session.request({ type: 'settings', up: want }); } catch (e) { reportError(e); $('up-axis').value = rig.up; }
});

// ---- operations: sent at once, or queued while offline ------------------------------------------
// An operation made while the connection is down (or behind others still queued) waits here, in
// order, and is sent once the next snapshot is in: it applies to the document as it is then, and
// its delta replaces the pending paint the feedback shows. The queue is kept in this tab's
// storage (sessionStorage, per document): a reload sends what was queued, and another tab of the
// same document, with a queue of its own, never sends it twice.
const QUEUE_KEY = 'chameleon.queue.' + docId;
const queue = [];        // {op, resolve, reject}
let flushing = false;
function saveQueue() {
  try {
    if (queue.length) sessionStorage.setItem(QUEUE_KEY, JSON.stringify(queue.map((q) => q.op)));
    else sessionStorage.removeItem(QUEUE_KEY);
  } catch (e) { /* private mode: kept in this page only */ }
  app.queued = queue.length;
  const n = $('queue-note');
  if (n) { n.hidden = !queue.length; n.textContent = `${queue.length} waiting to be sent`; }
}
try {
  for (const op of JSON.parse(sessionStorage.getItem(QUEUE_KEY) || '[]'))
    if (op && typeof op === 'object') queue.push({ op, resolve: () => {}, reject: (e) => reportError(e) });
} catch (e) { /* a damaged entry: nothing to send */ }
saveQueue();
async function flushQueue() {
  if (flushing) return;
  flushing = true;
  while (queue.length && app.ready && session.open) {
    const q = queue[0];
    let reply;
    try {
      reply = await session.request({ type: 'op', op: q.op });
    } catch (e) {
      // Offline again: it stays first in line (it may have been applied if the answer was lost).
      if (e.code === 'offline' || e.code === 'timeout') break;
      queue.shift(); saveQueue(); q.reject(e);
      continue;
    }
    queue.shift(); saveQueue(); q.resolve(reply);
  }
  flushing = false;
}
// The document is gone: what is queued cannot be sent anywhere.
function dropQueue(why) {
  if (!queue.length) return;
  const n = queue.length;
  for (const q of queue.splice(0)) q.reject(Object.assign(new Error(why), { code: 'quiet' }));
  saveQueue();
  toast(`${n} operation${n === 1 ? '' : 's'} made offline could not be sent: ${why}.`, 'error');
}
// Whether an operation can be made now: connected, or offline with the model shown (queued).
export function canPaint() { return app.ready || (!!app.load.meshBuilt && !session.open && !session.stopped); }
export function sendOp(op) {
  if (op.color && (op.op === 'stroke' || op.op === 'fill' || op.op === 'dunk')) toolHooks.colorUsed(op.color);
  app.pending++;
  busyStart(op.op);
  const sent = app.ready && !queue.length && session.open ? session.request({ type: 'op', op })
    : new Promise((resolve, reject) => { queue.push({ op, resolve, reject }); saveQueue(); });
  return sent.then((ack) => { app.acks++; return ack; }).finally(() => { app.pending--; busyEnd(); });
}
export async function undo() {
  try { await sendOp({ op: 'undo' }); } catch (e) { reportError(e); }
}
export async function redo() {
  try { await sendOp({ op: 'redo' }); } catch (e) { reportError(e); }
}

// ---- presence: rate-limited to 20 per second (the server coalesces too) ---------------------------
function sendPresence(full) {
  const o = app.presenceOut;
  const msg = { type: 'presence' };
  if (full) { msg.name = app.me.name; msg.color = app.me.color; }
  // The cursor when it changed, null included (the pointer left the model: the others stop
  // showing it); a full message always has it, so a late joiner never sees a stale one.
  if (o.due !== undefined) msg.cursor = o.due;
  else if (full) msg.cursor = o.sent === undefined ? null : o.sent;
  if ('cursor' in msg) o.sent = msg.cursor;
  o.due = undefined;
  o.lastAt = performance.now();
  session.send(msg);
}
export function hoverPresence(p) {
  if (!app.ready) return;
  const o = app.presenceOut;
  const hit = p ? hitTest(p.x, p.y) : null;
  const at = hit ? [hit.point.x, hit.point.y, hit.point.z].map((v) => Math.round(v * 1e5) / 1e5) : null;
  if (at === null && o.due === undefined && o.sent === null) return;   // still off the model
  o.due = at;
  const wait = 50 - (performance.now() - o.lastAt);
  if (wait <= 0) sendPresence(false);
  else if (!o.timer) o.timer = setTimeout(() => { o.timer = 0; sendPresence(false); }, wait);
}
$('my-name').value = app.me.name;
// Enter commits the name and leaves the field, so the next key is a shortcut again, not a letter
// of the name (renaming the painter for everyone).
$('my-name').addEventListener('keydown', (e) => { if (e.key === 'Enter' || e.key === 'Escape') $('my-name').blur(); });
$('my-name').addEventListener('change', () => {
  app.me.name = $('my-name').value.trim().slice(0, 40) || app.me.name;
  $('my-name').value = app.me.name;
  try { localStorage.setItem('chameleon.name', app.me.name); } catch (e) { /* ignore */ }
  presence.setMe(app.me.name, app.me.color);
  session.send({ type: 'presence', name: app.me.name });
});
