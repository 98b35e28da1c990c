// The client's one state object, `app` (also window.chameleon: what tests and debugging read),
// the page's parameters and this browser's identity. The other modules keep their mutable state
// in `app`, grouped by job, and nowhere else; what they create once (the renderer, the session)
// are constants of their modules.
import * as THREE from 'three';

export const $ = (id) => document.getElementById(id);
export const params = new URLSearchParams(location.search);
const fragment = new URLSearchParams(location.hash.slice(1));
export const docId = params.get('doc') || fragment.get('doc') || 'sample';
export const flat = params.get('flat') === '1';

// A value kept per browser (localStorage), made the first time.
function stored(key, make) {
  let v = null;
  try { v = localStorage.getItem(key); } catch (e) { /* private mode */ }
  if (!v) { v = make(); try { localStorage.setItem(key, v); } catch (e) { /* ignore */ } }
  return v;
}

const ANIMALS = ['Gecko', 'Anole', 'Iguana', 'Skink', 'Agama', 'Basilisk', 'Tegu', 'Monitor', 'Dragon', 'Newt'];

export const app = window.chameleon = {
  // ---- what the page shows (read by tests) ----
  moduleStart: performance.now(),   // when the client's code began to run (after the shell painted)
  doc: docId, ready: false, seq: 0, name: '', client: null, user: null, flat,
  acks: 0, deltas: 0,               // operations acknowledged, deltas applied (the e2e progress test counts them)
  errors: [], pending: 0, status: 'connecting', faces: 0,

  // ---- who paints here (kept per browser) ----
  me: {
    token: stored('chameleon.user', () => Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, '0')).join('')),
    name: ((kept) => params.get('name') || kept)(stored('chameleon.name', () => ANIMALS[Math.floor(Math.random() * ANIMALS.length)] + ' ' + (100 + Math.floor(Math.random() * 900)))),
    color: stored('chameleon.color', () => '#' + new THREE.Color().setHSL(Math.random(), 0.7, 0.6).getHexString()),
  },

  // ---- input (input.js, stroke.js, tools.js) ----
  input: {
    tool: 'brush', prevPaintTool: 'brush',
    pointers: new Map(),    // pointerId -> {x, y}
    drag: null,             // {kind: 'paint'|'rotate'|'pan'|'pinch'|'edges'|'idle', ...}
    stroke: null,           // the stroke being drawn: {points, radius, color, opacity, laser, view, wireCamera, ...}
    pauseTimer: 0, spaceDown: false,
    lastEnd: null,          // the model point where the last stroke ended (Shift+click: a straight line)
    gestureSeq: 0,
  },

  // ---- drawing frames (view.js) ----
  frame: { needRender: true, lastRaf: 0, lastRafDrew: false, lastDrawAt: 0, frameGap: 16, forceFrame: false,
           deltaUnshown: false },   // a delta applied since the last frame (app.shownAt: when it was drawn)
  topology: null,                   // the walk's mesh topology, rebuilt when the mesh changes

  // ---- the snapshot being loaded (session_view.js) ----
  load: { meshBuilt: null,          // {doc, faces, vertices} of the geometry in the scene
          patchesExpected: 0, patchesSeen: 0, patchBytes: 0,
          decodes: [],              // pending patch decodes of the message being assembled
          snapshotFaces: null, firstSnapshot: true },

  // ---- the panel and menus (tools.js, ui.js, documents.js) ----
  brush: { ready: false, recent: [] },   // ready: nothing is saved before the stored settings are read
  busy: { timer: 0, what: '' },
  presenceOut: { timer: 0, due: undefined, sent: undefined, lastAt: 0 },   // our cursor (null: off the model; undefined: nothing new), rate-limited to 20 a second
  menus: { atlasAsked: -1, dragDepth: 0 },
};
