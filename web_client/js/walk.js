// The engine's surface walk, run in the browser so that stroke feedback shows exactly the faces
// the server will paint (PROTOCOL.md §4.1; server/core/document.cpp, Document::apply_stroke,
// step 1). From its seeds the walk visits neighbouring faces, never across a boundary edge
// (EDGES, §9.3), keeping a face while its projection comes within radius + 1 px of the stroke and
// it faces the viewer as its seed does. Smart brush: the seed is the face under the first centre
// sample on the model, or, for a later piece of a drag, the faces the last piece kept. "Under":
// every surface the centre line passes over seeds it (centreSamples, the engine's sampling).
//
// A walk grows as points arrive: faces it has turned away only for being too far from the line
// so far are tried again against each new segment.

// The adjacency of the model's current faces over positions welded exactly, cut at boundary
// edges. Rebuilt when the model's faces or masks change (model.topoVersion).
export class Topology {
  constructor(model) {
    const { points, index, faces } = model;
    const masks = model.edgeMasks;
    const key = new Map();
    const nv = points.length / 3;
    const weld = new Uint32Array(nv);
    let nw = 0;
    for (let v = 0; v < nv; v++) {
      const k = points[3 * v] + ',' + points[3 * v + 1] + ',' + points[3 * v + 2];
      let w = key.get(k);
      if (w === undefined) { w = nw++; key.set(k, w); }
      weld[v] = w;
    }
    this.adj = new Int32Array(3 * faces).fill(-1);
    const edges = new Map();   // welded edge -> first (face, k), or -2 once a third face shows up
    for (let f = 0; f < faces; f++) {
      if (model.retired[f]) continue;
      for (let k = 0; k < 3; k++) {
        if (masks && (masks[f] >> k) & 1) continue;   // a boundary edge: no neighbour there
        const a = weld[index[3 * f + k]], b = weld[index[3 * f + (k + 1) % 3]];
        if (a === b) continue;
        const e = a < b ? a * nw + b : b * nw + a;
        const o = edges.get(e);
        if (o === undefined) edges.set(e, 3 * f + k);
        else if (o >= 0) { this.adj[o] = f; this.adj[3 * f + k] = Math.floor(o / 3); edges.set(e, -2); }
        else { /* non-manifold: the server marks it a boundary */ }
      }
    }
    this.version = model.topoVersion;
    this.weld = weld;
    this.rep = new Uint32Array(nw);   // a vertex of each welded position
    for (let v = nv - 1; v >= 0; v--) this.rep[weld[v]] = v;
    this.model = model;
    this.vgraph = null;
  }

  // The shortest path along mesh edges between two vertices (welded positions), as vertex ids,
  // or null when it is not found within `limit` steps (Dijkstra over edge lengths).
  path(a, b, limit = 20000) {
    const { points, index, faces } = this.model;
    if (!this.vgraph) {
      const g = new Map();
      const add = (u, v) => { let l = g.get(u); if (!l) g.set(u, l = new Set()); l.add(v); };
      for (let f = 0; f < faces; f++) {
        if (this.model.retired[f]) continue;
        for (let k = 0; k < 3; k++) {
          const u = this.weld[index[3 * f + k]], v = this.weld[index[3 * f + (k + 1) % 3]];
          if (u !== v) { add(u, v); add(v, u); }
        }
      }
      this.vgraph = g;
    }
    const wa = this.weld[a], wb = this.weld[b];
    if (wa === wb) return [a];
    const len = (u, v) => {
      const p = this.rep[u], q = this.rep[v];
      return Math.hypot(points[3 * p] - points[3 * q], points[3 * p + 1] - points[3 * q + 1], points[3 * p + 2] - points[3 * q + 2]);
    };
    const dist = new Map([[wa, 0]]), prev = new Map(), done = new Set();
    // A binary heap of [distance, vertex]: a drag across disconnected parts explores up to
    // `limit` vertices before giving up, which a linear scan would make quadratic.
    const heap = [[0, wa]];
    const push = (e) => {
      heap.push(e);
      for (let i = heap.length - 1; i > 0;) {
        const p = (i - 1) >> 1;
        if (heap[p][0] <= heap[i][0]) break;
        [heap[p], heap[i]] = [heap[i], heap[p]]; i = p;
      }
    };
    const pop = () => {
      const top = heap[0], last = heap.pop();
      if (heap.length) {
        heap[0] = last;
        for (let i = 0; ;) {
          const l = 2 * i + 1, r = l + 1;
          let m = i;
          if (l < heap.length && heap[l][0] < heap[m][0]) m = l;
          if (r < heap.length && heap[r][0] < heap[m][0]) m = r;
          if (m === i) break;
          [heap[m], heap[i]] = [heap[i], heap[m]]; i = m;
        }
      }
      return top;
    };
    let steps = 0;
    while (heap.length && steps++ < limit) {
      const [d, u] = pop();
      if (done.has(u)) continue;
      done.add(u);
      if (u === wb) break;
      for (const v of this.vgraph.get(u) || []) {
        const nd = d + len(u, v);
        if (nd < (dist.has(v) ? dist.get(v) : Infinity)) { dist.set(v, nd); prev.set(v, u); push([nd, v]); }
      }
    }
    if (!done.has(wb)) return null;
    const out = [];
    for (let u = wb; u !== undefined; u = prev.get(u)) out.push(this.rep[u]);
    return out.reverse();
  }
}

// Where "under" looks for surfaces: the engine's centre_samples (server/core/paint.cpp).
export function centreSamples(line, radius) {
  const out = [];
  if (!line.length) return out;
  let total = 0;
  for (let i = 0; i + 1 < line.length; i++) total += Math.hypot(line[i + 1][0] - line[i][0], line[i + 1][1] - line[i][1]);
  const step = Math.max(1, radius * 0.5, total / 4096);
  for (let i = 0; i < line.length; i++) {
    out.push(line[i]);
    if (i + 1 === line.length) break;
    const [ax, ay] = line[i], [bx, by] = line[i + 1];
    const len = Math.hypot(bx - ax, by - ay);
    for (let t = step; t < len; t += step) out.push([ax + (bx - ax) * t / len, ay + (by - ay) * t / len]);
  }
  return out;
}

const cross = (ax, ay, bx, by) => ax * by - ay * bx;

function pointInTri(px, py, t) {
  const d0 = cross(t[2] - t[0], t[3] - t[1], px - t[0], py - t[1]);
  const d1 = cross(t[4] - t[2], t[5] - t[3], px - t[2], py - t[3]);
  const d2 = cross(t[0] - t[4], t[1] - t[5], px - t[4], py - t[5]);
  return !((d0 < 0 || d1 < 0 || d2 < 0) && (d0 > 0 || d1 > 0 || d2 > 0));
}
function pointSeg(px, py, ax, ay, bx, by) {
  const dx = bx - ax, dy = by - ay, l2 = dx * dx + dy * dy;
  const t = l2 > 0 ? Math.max(0, Math.min(1, ((px - ax) * dx + (py - ay) * dy) / l2)) : 0;
  return Math.hypot(px - ax - t * dx, py - ay - t * dy);
}
function segsCross(ax, ay, bx, by, cx, cy, dx, dy) {
  const d1 = cross(bx - ax, by - ay, cx - ax, cy - ay), d2 = cross(bx - ax, by - ay, dx - ax, dy - ay);
  const d3 = cross(dx - cx, dy - cy, ax - cx, ay - cy), d4 = cross(dx - cx, dy - cy, bx - cx, by - cy);
  return ((d1 > 0) !== (d2 > 0)) && ((d3 > 0) !== (d4 > 0));
}
function triSegDist(t, ax, ay, bx, by) {
  if (pointInTri(ax, ay, t) || pointInTri(bx, by, t)) return 0;
  let best = Infinity;
  for (let k = 0; k < 3; k++) {
    const px = t[2 * k], py = t[2 * k + 1], qx = t[(2 * k + 2) % 6], qy = t[(2 * k + 3) % 6];
    if (segsCross(ax, ay, bx, by, px, py, qx, qy)) return 0;
    best = Math.min(best, pointSeg(px, py, ax, ay, bx, by), pointSeg(ax, ay, px, py, qx, qy), pointSeg(bx, by, px, py, qx, qy));
  }
  return best;
}
// Whether triangle t comes within reach of the segments line[from-1 .. to] (all of it: from 0).
function within(t, line, from, reach) {
  if (line.length === 1) return triSegDist(t, line[0][0], line[0][1], line[0][0], line[0][1]) <= reach;
  const lox = Math.min(t[0], t[2], t[4]) - reach, hix = Math.max(t[0], t[2], t[4]) + reach;
  const loy = Math.min(t[1], t[3], t[5]) - reach, hiy = Math.max(t[1], t[3], t[5]) + reach;
  for (let i = Math.max(1, from); i < line.length; i++) {
    const [ax, ay] = line[i - 1], [bx, by] = line[i];
    if (Math.max(ax, bx) < lox || Math.min(ax, bx) > hix || Math.max(ay, by) < loy || Math.min(ay, by) > hiy) continue;
    if (triSegDist(t, ax, ay, bx, by) <= reach) return true;
  }
  return false;
}

// One piece of a stroke, walked in one view. camera: the wire camera (§2) the piece is sent with.
export class PieceWalk {
  constructor(model, topo, camera, radius) {
    this.model = model;
    this.topo = topo;
    this.w = camera.width; this.h = camera.height;
    this.vp = mul(camera.proj, camera.view);
    this.reach = radius + 1;
    this.line = [];
    this.kept = [];            // faces kept, in the order found
    this.seen = new Map();     // face -> 1 kept, 2 too far so far, 3 never (facing, edge-on)
    this.far = [];             // faces turned away only for distance
    this.front = null;         // the side the walk keeps (null until seeded)
    this.tri = new Float64Array(6);
  }

  // Screen triangle of face f into this.tri; false when a corner is behind the eye or past the
  // far plane (then the engine refines it where the stroke needs it).
  project(f) {
    const { points, index } = this.model, m = this.vp, t = this.tri;
    for (let k = 0; k < 3; k++) {
      const v = index[3 * f + k], x = points[3 * v], y = points[3 * v + 1], z = points[3 * v + 2];
      const cx = m[0] * x + m[4] * y + m[8] * z + m[12], cy = m[1] * x + m[5] * y + m[9] * z + m[13];
      const cz = m[2] * x + m[6] * y + m[10] * z + m[14], cw = m[3] * x + m[7] * y + m[11] * z + m[15];
      if (!(cw > 1e-7) || cz < -cw || cz > cw) return false;
      t[2 * k] = (cx / cw + 1) * 0.5 * this.w;
      t[2 * k + 1] = (1 - cy / cw) * 0.5 * this.h;
    }
    return true;
  }
  area2() { const t = this.tri; return (t[2] - t[0]) * (t[5] - t[1]) - (t[3] - t[1]) * (t[4] - t[0]); }

  // The side face f shows (true: front-facing), or null if it cannot be projected.
  facing(f) { return this.project(f) ? this.area2() < 0 : null; }

  // Starts the walk from `seeds` on side `front` ("under" seeds each side with its own).
  seed(seeds, front) {
    if (this.front === null) this.front = front;
    const queue = [];
    for (const f of seeds) {
      const k = 2 * f + (front ? 1 : 0), st = this.seen.get(k);
      if (st === undefined) { this.seen.set(k, 0); queue.push([f, front, false]); }
    }
    this.visit(queue, 0);
  }

  // Appends points; faces turned away so far only for their distance are tried against the new
  // segments.
  extend(pts) {
    if (!pts.length) return;
    const from = this.line.length;
    for (const p of pts) this.line.push(p);
    const queue = this.far.map(([f, front]) => [f, front, from > 0]);
    this.far = [];
    this.visit(queue, from);
  }

  visit(queue, from) {
    const adj = this.topo.adj, seen = this.seen, line = this.line;
    while (queue.length) {
      const [f, front, onlyNew] = queue.pop();
      const key = 2 * f + (front ? 1 : 0);
      if (this.model.retired[f]) { seen.set(key, 3); continue; }
      if (!line.length) { seen.set(key, 2); this.far.push([f, front]); continue; }
      if (this.project(f)) {
        const a2 = this.area2();
        if (Math.abs(a2) < 1e-6 || (a2 < 0) !== front) { seen.set(key, 3); continue; }
        if (!within(this.tri, line, onlyNew ? from : 0, this.reach)) { seen.set(key, 2); this.far.push([f, front]); continue; }
      }
      // Kept (a face crossing the near or far plane too: the engine refines it and paints the
      // part of it in view).
      seen.set(key, 1);
      this.kept.push(f);
      for (let k = 0; k < 3; k++) {
        const n = adj[3 * f + k];
        if (n < 0) continue;
        const nk = 2 * n + (front ? 1 : 0);
        if (!seen.has(nk)) { seen.set(nk, 0); queue.push([n, front, false]); }
      }
    }
  }
}

// Column-major 4x4 product a * b (three.js / wire layout).
function mul(a, b) {
  const o = new Float64Array(16);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
    let s = 0;
    for (let k = 0; k < 4; k++) s += a[4 * k + r] * b[4 * c + k];
    o[4 * c + r] = s;
  }
  return o;
}
