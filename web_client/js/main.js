// Chameleon browser client: a thin view of the server's document. It never computes paint; it
// shows the snapshot and the deltas, and draws strokes in flight as a screen-space overlay
// projected onto the model until the server's delta replaces them.
//
// Modules, one job each (state in one object, `app`, state.js):
//   state.js         the app state object, the page's parameters, this browser's identity
//   view.js          renderer, scene, camera rig, frame loop, picking
//   ui.js            toasts, errors, loading and connection state, busy pill, menus, panel
//   session_view.js  the session: snapshot and deltas into the model, operations, presence
//   tools.js         brush settings, the tool in hand, fill / dropper / dunk, the Edges tool
//   stroke.js        a stroke's pieces and feedback (overlay.js, walk.js)
//   input.js         pointer, wheel and keyboard
//   documents.js     rename, documents list, upload, export, share
import { app } from './state.js';
import { atlas, model, overlay, presence, rig, render, renderNow, hitTest } from './view.js';
import { toast } from './ui.js';
import { session } from './session_view.js';
import { edges } from './tools.js';
import { flushStroke } from './stroke.js';
import './input.js';
import './documents.js';
import { dracoModule } from './draco.js';

rig.onChange = () => {
  render();
  flushStroke('view');        // strokes are sent when the view changes
  overlay.setView(rig.version);
};

// ---- test hooks -------------------------------------------------------------------------------
Object.defineProperty(app, 'markedEdges', { get: () => edges.marked });   // edges drawn
Object.defineProperty(app, 'bvhMs', { get: () => model.bvhMs });   // the last BVH build (three-mesh-bvh), ms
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
  renderNow,
  session,
});

session.connect();
dracoModule().catch((e) => toast(e.message, 'error'));
