// Stroke feedback before the server answers (paper §4.2): strokes in flight are drawn into a
// screen-sized canvas that the model's shader samples at each fragment's screen position, so the
// feedback lies on the model's surface (shaded with it) and never outside the model. A stroke
// stays until the server's delta for it has been applied; strokes of another view are hidden.
import * as THREE from 'three';

export class Overlay {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.texture = new THREE.CanvasTexture(canvas);
    this.texture.minFilter = THREE.LinearFilter;
    this.texture.magFilter = THREE.LinearFilter;
    this.texture.generateMipmaps = false;
    this.texture.colorSpace = THREE.NoColorSpace;
    this.current = null;
    this.pending = new Set();
    this.view = 0;
    this.dpr = 1;
    this.active = false;
    this.dirty = true;
  }

  setSize(w, h, dpr) {
    this.dpr = dpr;
    this.canvas.width = Math.max(1, Math.round(w * dpr));
    this.canvas.height = Math.max(1, Math.round(h * dpr));
    // A resized canvas needs a fresh texture allocation.
    this.texture.dispose();
    this.active = true;   // force one upload of the cleared canvas
    this.redraw();
  }

  setCurrent(stroke) { this.current = stroke; this.redraw(); }
  addPending(s) { this.pending.add(s); this.redraw(); return s; }
  removePending(s) { this.pending.delete(s); this.redraw(); }
  setView(v) { if (v !== this.view) { this.view = v; this.redraw(); } }

  redraw() {
    const want = (this.current && this.current.points.length && this.current.view === this.view) ||
      [...this.pending].some((s) => s.view === this.view);
    if (!want && !this.active) return;   // empty and already uploaded empty: nothing to do
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    let any = false;
    for (const s of this.pending) if (s.view === this.view) { draw(ctx, s); any = true; }
    if (this.current && this.current.points.length && this.current.view === this.view) { draw(ctx, this.current); any = true; }
    this.active = any;
    this.dirty = true;
  }

  upload() { this.texture.needsUpdate = true; this.dirty = false; }
}

function draw(ctx, s) {
  const pts = s.points;
  ctx.globalAlpha = s.opacity;
  ctx.strokeStyle = ctx.fillStyle = s.color;
  ctx.lineCap = 'round';
  ctx.lineJoin = 'round';
  ctx.lineWidth = 2 * s.radius;
  if (pts.length === 1) {
    ctx.beginPath();
    ctx.arc(pts[0][0], pts[0][1], s.radius, 0, 2 * Math.PI);
    ctx.fill();
  } else {
    ctx.beginPath();
    ctx.moveTo(pts[0][0], pts[0][1]);
    for (let i = 1; i < pts.length; i++) ctx.lineTo(pts[i][0], pts[i][1]);
    ctx.stroke();
  }
  ctx.globalAlpha = 1;
}
