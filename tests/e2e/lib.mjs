// Helpers for the end-to-end tests: Debian's Chromium driven by npm playwright-core, screenshots
// decoded with pngjs, documents created over HTTP.
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import pngjs from 'pngjs';

export const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
export const MESHES = process.env.CHAMELEON_MESH_DIR || path.resolve(ROOT, '../shared/meshes');
export const BASE = process.env.CHAMELEON_URL || 'http://127.0.0.1:8080';
export const SHOTS = process.env.CHAMELEON_SHOTS || '';   // a folder to keep screenshots in, if set

export const LAUNCH = {
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--no-sandbox', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic'],
};

export function launch() { return chromium.launch(LAUNCH); }

export class AssertionError extends Error {}
export function check(cond, msg) { if (!cond) throw new AssertionError(msg); }

// Uploads a mesh over HTTP (POST /api/documents?name=FILE) and returns the document.
export async function createDoc(file = 'bunny-npm-lowres.obj') {
  const body = fs.readFileSync(path.join(MESHES, file));
  const r = await fetch(`${BASE}/api/documents?name=${encodeURIComponent(path.basename(file))}`, { method: 'POST', body });
  const text = await r.text();
  check(r.status === 201, `upload of ${file}: HTTP ${r.status} ${text}`);
  return JSON.parse(text);
}

export const VIEWPORT = { width: 1200, height: 780 };
const HIDE = '#brush-cursor, #hint, #labels, #toasts { display: none !important; }';

// Opens the client on a document in flat mode and waits until the snapshot is shown.
export async function openDoc(browser, doc, { query = 'flat=1', context = null, hide = true } = {}) {
  const ctx = context || await browser.newContext({ viewport: VIEWPORT });
  const page = await ctx.newPage();
  page.errors = [];
  page.on('pageerror', (e) => page.errors.push(e.message));
  page.on('console', (m) => { if (m.type() === 'error') page.errors.push(m.text()); });
  await page.goto(`${BASE}/?doc=${encodeURIComponent(doc)}${query ? '&' + query : ''}`);
  await waitReady(page);
  if (hide) await page.addStyleTag({ content: HIDE });
  return page;
}

export async function waitReady(page, timeout = 30000) {
  await page.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout });
  await settle(page);
}

// Waits until no operation is in flight and two frames have been drawn.
export async function settle(page) {
  await page.waitForFunction(() => window.chameleon.pending === 0 && !window.chameleon.overlayActive(), null, { timeout: 30000 });
  await page.evaluate(() => new Promise((r) => { window.chameleon.renderNow(); requestAnimationFrame(() => requestAnimationFrame(r)); }));
}

export async function canvasBox(page) { return page.locator('#view').boundingBox(); }

// Screenshot of the 3D view, decoded: {width, height, data (RGBA)}.
export async function shot(page, name) {
  const buf = await page.locator('#view').screenshot();
  if (SHOTS && name) fs.writeFileSync(path.join(SHOTS, name + '.png'), buf);
  return pngjs.PNG.sync.read(buf);
}
export async function pageShot(page, name) {
  if (SHOTS && name) await page.screenshot({ path: path.join(SHOTS, name + '.png') });
}

export function pixel(img, x, y) {
  x = Math.round(x); y = Math.round(y);
  const i = 4 * (y * img.width + x);
  return [img.data[i], img.data[i + 1], img.data[i + 2]];
}
export const hex = (c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16));
export const near = (a, b, tol) => Math.abs(a[0] - b[0]) <= tol && Math.abs(a[1] - b[1]) <= tol && Math.abs(a[2] - b[2]) <= tol;
export const fmt = (c) => `(${c.join(', ')})`;

// Draws a polyline with the mouse (left button) in canvas CSS coordinates.
export async function drag(page, pts, { steps = 6, button = 'left', hold = false } = {}) {
  const box = await canvasBox(page);
  await page.mouse.move(box.x + pts[0][0], box.y + pts[0][1]);
  await page.mouse.down({ button });
  for (let i = 1; i < pts.length; i++) await page.mouse.move(box.x + pts[i][0], box.y + pts[i][1], { steps });
  if (!hold) await page.mouse.up({ button });
}

// Fails unless every pixel along the polyline (every 6 px, 12 px from its ends) shows colour `c`.
export function colourAlong(img, pts, c, label, tol = 12) {
  const bad = [];
  for (const [x, y] of along(pts, 6, 12)) { const p = pixel(img, x, y); if (!near(p, hex(c), tol)) bad.push(`${fmt(p)} at (${x | 0}, ${y | 0})`); }
  check(bad.length === 0, `${label}: not ${c} along the stroke: ${bad.slice(0, 4).join('; ')}`);
}

// Points along a polyline, every `step` px, at least `margin` px from its ends.
export function along(pts, step = 6, margin = 0) {
  const out = [];
  let total = 0;
  const segs = [];
  for (let i = 1; i < pts.length; i++) { const l = Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]); segs.push(l); total += l; }
  for (let s = margin; s <= total - margin; s += step) {
    let t = s, i = 0;
    while (i < segs.length - 1 && t > segs[i]) { t -= segs[i]; i++; }
    const f = segs[i] ? t / segs[i] : 0;
    out.push([pts[i][0] + f * (pts[i + 1][0] - pts[i][0]), pts[i][1] + f * (pts[i + 1][1] - pts[i][1])]);
  }
  return out;
}

export function distToPolyline(x, y, pts) {
  let best = Infinity;
  for (let i = 1; i < pts.length; i++) {
    const [ax, ay] = pts[i - 1], [bx, by] = pts[i];
    const dx = bx - ax, dy = by - ay;
    const t = Math.max(0, Math.min(1, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy || 1)));
    best = Math.min(best, Math.hypot(x - ax - t * dx, y - ay - t * dy));
  }
  return best;
}

// Compares two screenshots: how many pixels farther than `dist` px from the polyline differ by more
// than `tol` in some channel, and the largest difference found there.
export function diffAway(a, b, pts, dist, tol = 8) {
  let changed = 0, maxd = 0, total = 0;
  for (let y = 0; y < a.height; y++) for (let x = 0; x < a.width; x++) {
    if (pts && distToPolyline(x + 0.5, y + 0.5, pts) <= dist) continue;
    total++;
    const i = 4 * (y * a.width + x);
    const d = Math.max(Math.abs(a.data[i] - b.data[i]), Math.abs(a.data[i + 1] - b.data[i + 1]), Math.abs(a.data[i + 2] - b.data[i + 2]));
    if (d > maxd) maxd = d;
    if (d > tol) changed++;
  }
  return { changed, maxd, total };
}

// A horizontal line through the model's middle whose every point is on the model.
export async function lineOnModel(page, { y = null, half = 90 } = {}) {
  const box = await canvasBox(page);
  const cx = Math.round(box.width / 2);
  const ys = y !== null ? [y] : [0.62, 0.58, 0.66, 0.55, 0.7, 0.5].map((f) => Math.round(box.height * f));
  for (const yy of ys) {
    for (let h = half; h >= 30; h -= 15) {
      const pts = [[cx - h, yy], [cx - h / 3, yy + 12], [cx + h / 3, yy - 10], [cx + h, yy]];
      const ok = await page.evaluate((ps) => ps.every(([x, y]) => window.chameleon.hit(x, y)), along(pts, 3));
      if (ok) return pts;
    }
  }
  throw new AssertionError('found no line on the model');
}

// PSNR (dB, RGB) of two screenshots over the pixels either covers; 99 when identical.
export function psnr(a, b) {
  let se = 0, n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    if (a.data[i + 3] === 0 && b.data[i + 3] === 0) continue;
    for (let k = 0; k < 3; k++) { const d = a.data[i + k] - b.data[i + k]; se += d * d; }
    n += 3;
  }
  return se === 0 ? 99 : 10 * Math.log10(255 * 255 * n / se);
}
