// The Edges tool (PROTOCOL.md §4.5): a drag picks, at each point, the corner of the face under it
// nearest on screen, and joins the corners by the shortest path along mesh edges; on release the
// path's edges are marked (Shift: cleared) as one boundary operation. A drag that ends near its
// start closes the loop; a click marks the nearest edge. Marked edges (EDGES bit 3 + k) are drawn
// for every client as wide lines with a dark outline (three.js's LineSegments2: a 1-pixel GL line
// vanished on yellow paint).
import * as THREE from 'three';
import { LineSegments2 } from 'three/addons/lines/LineSegments2.js';
import { LineSegmentsGeometry } from 'three/addons/lines/LineSegmentsGeometry.js';
import { LineMaterial } from 'three/addons/lines/LineMaterial.js';

// Wide screen-space lines (px), their resolution kept to the drawing buffer's.
function wideLines(color, width, order) {
  const m = new LineMaterial({ color, linewidth: width, worldUnits: false });
  const l = new LineSegments2(new LineSegmentsGeometry(), m);
  const size = new THREE.Vector2();
  l.onBeforeRender = (renderer) => { renderer.getDrawingBufferSize(size); m.resolution.copy(size); m.linewidth = width * renderer.getPixelRatio(); };
  l.frustumCulled = false;
  l.renderOrder = order;
  return l;
}

export class EdgeTool {
  // ctx: {model, scene, camera, rig, hitTest(x, y), topology(), sendOp(op), toast(text, kind),
  //       reportError(e), render()}
  constructor(ctx) {
    this.ctx = ctx;
    this.drag = null;
    this.marked = 0;
    // Marked edges: amber over a dark outline, visible on any paint; the drag's path in green
    // (red while clearing) likewise.
    this.outline = wideLines(0x14161a, 5, 1);
    this.lines = wideLines(0xffc83d, 2.5, 2);
    this.previewOutline = wideLines(0x14161a, 5, 3);
    this.preview = wideLines(0x34c38f, 2.5, 4);
    ctx.scene.add(this.outline, this.lines, this.previewOutline, this.preview);
    // Loose ends of the marked edges (a chain that does not close: paint can go round it), as
    // red dots; "Close the loop" joins them along the surface.
    this.ends = [];
    this.endDots = new THREE.Points(new THREE.BufferGeometry(), new THREE.PointsMaterial({ color: 0xef3d3d, size: 9, sizeAttenuation: false, depthTest: false }));
    this.endDots.frustumCulled = false;
    this.endDots.renderOrder = 5;
    ctx.scene.add(this.endDots);
  }

  // Screen position of vertex v.
  screen(v) {
    const { model, camera, rig } = this.ctx;
    const p = new THREE.Vector3(model.points[3 * v], model.points[3 * v + 1], model.points[3 * v + 2]).project(camera);
    return [(p.x + 1) / 2 * rig.width, (1 - p.y) / 2 * rig.height];
  }

  cornerAt(p) {
    const hit = this.ctx.hitTest(p.x, p.y);
    if (!hit) return -1;
    const { model } = this.ctx;
    let best = -1, bd = Infinity;
    for (let k = 0; k < 3; k++) {
      const v = model.index[3 * hit.faceIndex + k], [x, y] = this.screen(v);
      const d = Math.hypot(x - p.x, y - p.y);
      if (d < bd) { bd = d; best = v; }
    }
    return best;
  }

  // Sets the segments of a line and its outline.
  setLines(line, outline, pairs) {
    const { model } = this.ctx;
    const pos = new Float32Array(6 * pairs.length);
    pairs.forEach(([a, b], i) => {
      pos.set(model.points.subarray(3 * a, 3 * a + 3), 6 * i);
      pos.set(model.points.subarray(3 * b, 3 * b + 3), 6 * i + 3);
    });
    for (const l of [line, outline]) {
      l.geometry.dispose();
      l.geometry = new LineSegmentsGeometry();
      if (pairs.length) l.geometry.setPositions(pos);
      l.visible = pairs.length > 0;
    }
  }

  showPreview(pairs) {
    this.setLines(this.preview, this.previewOutline, pairs);
    this.ctx.render();
  }

  start(p, clear) {
    this.drag = { start: p, verts: [], pairs: [], clear, last: p };
    this.preview.material.color.set(clear ? 0xef5d5d : 0x34c38f);
    this.move(p);
  }

  extend(d, v) {
    if (v < 0) return;
    const last = d.verts[d.verts.length - 1];
    if (last === undefined) { d.verts.push(v); return; }
    if (last === v) return;
    const path = this.ctx.topology().path(last, v);
    if (!path) return;
    for (let i = 1; i < path.length; i++) { d.pairs.push([path[i - 1], path[i]]); d.verts.push(path[i]); }
  }

  move(p) {
    const d = this.drag;
    if (!d) return;
    // Every 3 px along the drag (a fast drag still follows the path drawn).
    const a = d.last, n = Math.max(1, Math.ceil(Math.hypot(p.x - a.x, p.y - a.y) / 3));
    for (let i = 1; i <= n; i++) this.extend(d, this.cornerAt({ x: a.x + (p.x - a.x) * i / n, y: a.y + (p.y - a.y) * i / n }));
    if (d.verts.length === 0) this.extend(d, this.cornerAt(p));
    d.last = p;
    this.showPreview(d.pairs);
  }

  // The edge of the face under p nearest to it.
  nearestEdge(p) {
    const { model } = this.ctx;
    const hit = this.ctx.hitTest(p.x, p.y);
    if (!hit) return null;
    const s = [0, 1, 2].map((k) => { const v = model.index[3 * hit.faceIndex + k]; return [...this.screen(v), v]; });
    let best = null, bd = Infinity;
    for (let k = 0; k < 3; k++) {
      const [ax, ay, va] = s[k], [bx, by, vb] = s[(k + 1) % 3];
      const dx = bx - ax, dy = by - ay, t = Math.max(0, Math.min(1, ((p.x - ax) * dx + (p.y - ay) * dy) / (dx * dx + dy * dy || 1)));
      const dd = Math.hypot(p.x - ax - t * dx, p.y - ay - t * dy);
      if (dd < bd) { bd = dd; best = [va, vb]; }
    }
    return best;
  }

  async finish() {
    const d = this.drag;
    this.drag = null;
    if (!d) return;
    if (d.verts.length > 2 && Math.hypot(d.last.x - d.start.x, d.last.y - d.start.y) < 12) this.extend(d, d.verts[0]);   // a loop
    if (!d.pairs.length) { const e = this.nearestEdge(d.start); if (e) d.pairs.push(e); }   // a click
    this.showPreview([]);
    if (!d.pairs.length) return;
    try {
      await this.ctx.sendOp({ op: 'boundary', edges: d.pairs, on: !d.clear });
      this.ctx.toast(`${d.clear ? 'Cleared' : 'Marked'} ${d.pairs.length} edge${d.pairs.length === 1 ? '' : 's'}: paint ${d.clear ? 'crosses them again' : 'stops there'}.`, 'ok');
    } catch (e) { this.ctx.reportError(e); }
  }

  // The edges users marked, from the latest EDGES (and refinements since).
  redraw() {
    const { model } = this.ctx;
    const m = model.edgeMasks;
    if (!m || !model.index) return;
    const seen = new Set(), pairs = [];
    const weld = this.ctx.topology().weld;
    for (let f = 0; f < model.faces; f++) {
      if (model.retired[f] || !(m[f] & 56)) continue;
      for (let k = 0; k < 3; k++) {
        if (!((m[f] >> (3 + k)) & 1)) continue;
        const a = model.index[3 * f + k], b = model.index[3 * f + (k + 1) % 3];
        const wa = weld[a], wb = weld[b], key = wa < wb ? wa + ',' + wb : wb + ',' + wa;
        if (!seen.has(key)) { seen.add(key); pairs.push([a, b]); }
      }
    }
    this.setLines(this.lines, this.outline, pairs);
    this.marked = pairs.length;
    // Loose ends: welded vertices with an odd number of marked edges.
    const degree = new Map();
    for (const [a, b] of pairs) for (const v of [weld[a], weld[b]]) degree.set(v, (degree.get(v) || 0) + 1);
    const rep = this.ctx.topology().rep;
    this.ends = [...degree].filter(([, d]) => d % 2 === 1).map(([w]) => rep[w]);
    const pos = new Float32Array(3 * this.ends.length);
    this.ends.forEach((v, i) => pos.set(model.points.subarray(3 * v, 3 * v + 3), 3 * i));
    this.endDots.geometry.dispose();
    this.endDots.geometry = new THREE.BufferGeometry();
    this.endDots.geometry.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    this.endDots.visible = this.ends.length > 0;
    this.ctx.onLoose?.(this.ends.length, pairs.length);
    this.ctx.render();
  }

  // Joins the loose ends of the marked edges pairwise along the surface (the shortest path along
  // mesh edges from each end to the nearest other one), as one boundary operation: a loop marked
  // from two views whose halves do not meet at the silhouette becomes closed.
  async closeLoops() {
    const topo = this.ctx.topology();
    const left = [...this.ends], pairs = [];
    const length = (path) => {
      let l = 0;
      const p = this.ctx.model.points;
      for (let i = 1; i < path.length; i++) l += Math.hypot(p[3 * path[i]] - p[3 * path[i - 1]], p[3 * path[i] + 1] - p[3 * path[i - 1] + 1], p[3 * path[i] + 2] - p[3 * path[i - 1] + 2]);
      return l;
    };
    while (left.length >= 2) {
      const a = left.shift();
      let best = null, bi = -1;
      left.forEach((b, i) => { const path = topo.path(a, b); if (path && (!best || length(path) < length(best))) { best = path; bi = i; } });
      if (!best) continue;
      left.splice(bi, 1);
      for (let i = 1; i < best.length; i++) pairs.push([best[i - 1], best[i]]);
    }
    if (!pairs.length) { this.ctx.toast('No loose ends to join.', 'ok'); return; }
    try {
      await this.ctx.sendOp({ op: 'boundary', edges: pairs, on: true });
      this.ctx.toast(`Joined the loose ends with ${pairs.length} edge${pairs.length === 1 ? '' : 's'}: the region is closed.`, 'ok');
    } catch (e) { this.ctx.reportError(e); }
  }
}
