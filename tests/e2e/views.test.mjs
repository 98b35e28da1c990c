// Preset views (PROTOCOL.md §6) and camera controls: a preset button puts the camera exactly where
// the spec says (computed here independently with three.js from the OBJ's own bounding box), the
// picture changes; right-drag rotates, wheel zooms, and the camera sent with an operation is the
// one on screen.
import fs from 'node:fs';
import path from 'node:path';
import * as THREE from 'three';
import { MESHES, createDoc, openDoc, shot, diffAway, check, settle } from './lib.mjs';

const TABLE = {
  front: [[0, 0, 1], [0, 1, 0]], back: [[0, 0, -1], [0, 1, 0]], left: [[-1, 0, 0], [0, 1, 0]],
  right: [[1, 0, 0], [0, 1, 0]], top: [[0, 1, 0], [0, 0, -1]], bottom: [[0, -1, 0], [0, 0, 1]],
};

function objBounds(file) {
  const min = [Infinity, Infinity, Infinity], max = [-Infinity, -Infinity, -Infinity];
  for (const line of fs.readFileSync(file, 'utf8').split('\n')) {
    if (!line.startsWith('v ')) continue;
    const v = line.trim().split(/\s+/).slice(1, 4).map(Number);
    for (let i = 0; i < 3; i++) { min[i] = Math.min(min[i], v[i]); max[i] = Math.max(max[i], v[i]); }
  }
  const c = new THREE.Vector3((min[0] + max[0]) / 2, (min[1] + max[1]) / 2, (min[2] + max[2]) / 2);
  const r = Math.hypot(max[0] - min[0], max[1] - min[1], max[2] - min[2]) / 2;
  return { c, r };
}

function specCamera(name, { c, r }, W, H) {
  const [dir, up] = TABLE[name];
  const halfV = THREE.MathUtils.degToRad(35) / 2, halfH = Math.atan(Math.tan(halfV) * W / H);
  const d = r / Math.sin(Math.min(halfV, halfH));
  const cam = new THREE.PerspectiveCamera(35, W / H, Math.max(d - 1.5 * r, 0.01 * d), d + 1.5 * r);
  cam.position.set(c.x + d * dir[0], c.y + d * dir[1], c.z + d * dir[2]);
  cam.up.set(...up);
  cam.lookAt(c);
  cam.updateMatrixWorld(true);
  cam.updateProjectionMatrix();
  return { view: cam.matrixWorldInverse.elements, proj: cam.projectionMatrix.elements, r };
}

function closeMatrix(a, b, scale, tol) {
  let worst = 0;
  for (let i = 0; i < 16; i++) worst = Math.max(worst, Math.abs(a[i] - b[i]) / (i >= 12 ? scale : 1));
  return { ok: worst <= tol, worst };
}

export const tests = [
  {
    name: 'preset view buttons put the camera where PROTOCOL.md §6 says',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const bounds = objBounds(path.join(MESHES, 'bunny-npm-lowres.obj'));
      let prev = await shot(page, 'views-front');
      for (const name of ['top', 'left', 'back', 'right', 'bottom', 'front']) {
        await page.click(`[data-view="${name}"]`);
        await settle(page);
        const cam = await page.evaluate(() => window.chameleon.camera());
        const want = specCamera(name, bounds, cam.width, cam.height);
        const v = closeMatrix(cam.view, want.view, want.r, 2e-3);
        check(v.ok, `${name}: view differs from the spec by ${v.worst.toExponential(2)}\n got  ${cam.view.map((x) => x.toFixed(4))}\n want ${Array.from(want.view, (x) => x.toFixed(4))}`);
        const p = closeMatrix(cam.proj, want.proj, 1, 2e-3 * Math.abs(want.proj[14]) + 1e-6);
        check(p.ok, `${name}: projection differs from the spec by ${p.worst.toExponential(2)}`);
        const img = await shot(page, 'views-' + name);
        const d = diffAway(prev, img, null, 0, 16);
        check(d.changed > 500, `${name}: the picture hardly changed (${d.changed} pixels)`);
        prev = img;
      }
    },
  },
  {
    name: 'right-drag rotates, wheel zooms, and operations carry the camera on screen',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await page.locator('#view').boundingBox();
      const c0 = await page.evaluate(() => window.chameleon.camera());
      const cx = box.x + box.width / 2, cy = box.y + box.height * 0.6;
      await page.mouse.move(cx, cy);
      await page.mouse.down({ button: 'right' });
      await page.mouse.move(cx + 120, cy + 10, { steps: 8 });
      await page.mouse.up({ button: 'right' });
      const c1 = await page.evaluate(() => window.chameleon.camera());
      check(Math.abs(c1.view[8] - c0.view[8]) > 0.1 || Math.abs(c1.view[0] - c0.view[0]) > 0.1, 'right-drag on the model rotates the view');
      const dist = (c) => Math.hypot(c.view[12], c.view[13], c.view[14]);
      await page.mouse.wheel(0, -400);
      // The wheel event reaches the page on its own time (a loaded machine's frames): wait until
      // the view moved, then check how.
      await page.waitForFunction((v) => window.chameleon.camera().view.some((x, i) => x !== v[i]), c1.view, { timeout: 60000 }).catch(() => {});
      const c2 = await page.evaluate(() => window.chameleon.camera());
      check(dist(c2) < dist(c1) * 0.9, `wheel up zooms in (${dist(c1).toFixed(3)} -> ${dist(c2).toFixed(3)})`);
      // The camera the stroke is sent with is the one on screen.
      const probe = page.evaluate(() => new Promise((resolve) => {
        const ws = window.chameleon.session.ws;
        const orig = ws.send.bind(ws);
        ws.send = (m) => { const j = JSON.parse(m); if (j.type === 'op') resolve(j.op); orig(m); };
      }));
      await page.mouse.move(cx - 20, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 20, cy, { steps: 4 });
      await page.mouse.up();
      const op = await probe;
      check(op.op === 'stroke', 'a stroke was sent');
      const c3 = await page.evaluate(() => window.chameleon.camera());
      check(JSON.stringify(op.camera) === JSON.stringify(c3), 'the stroke carries the camera on screen');
      check(Number.isInteger(op.camera.width) && op.camera.width === Math.round(box.width), `camera width ${op.camera.width} is the canvas CSS width ${box.width}`);
      check(op.points.every(([x, y]) => x >= 0 && y >= 0 && x <= box.width && y <= box.height), 'points are canvas CSS pixels');
    },
  },
  {
    name: 'right-drag on the background pans; a two-finger pinch zooms',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await page.locator('#view').boundingBox();
      const c0 = await page.evaluate(() => window.chameleon.camera());
      check(!(await page.evaluate(() => window.chameleon.hit(12, 12))), 'the corner is background');
      await page.mouse.move(box.x + 12, box.y + 12);
      await page.mouse.down({ button: 'right' });
      await page.mouse.move(box.x + 112, box.y + 52, { steps: 5 });
      await page.mouse.up({ button: 'right' });
      const c1 = await page.evaluate(() => window.chameleon.camera());
      const rot = Math.max(...[0, 1, 2, 4, 5, 6, 8, 9, 10].map((i) => Math.abs(c1.view[i] - c0.view[i])));
      check(rot < 1e-9, `panning does not rotate (${rot})`);
      check(c1.view[12] > c0.view[12] && c1.view[13] < c0.view[13], 'the model follows the pointer (right, down)');
      // Pinch: two touch pointers moving apart.
      const before = Math.hypot(c1.view[12], c1.view[13], c1.view[14]);
      await page.evaluate(({ w, h }) => {
        const cv = document.getElementById('view');
        const ev = (type, id, x, y) => cv.dispatchEvent(new PointerEvent(type, { pointerId: id, pointerType: 'touch', isPrimary: id === 11, clientX: x, clientY: y, bubbles: true, button: 0, buttons: type === 'pointerup' ? 0 : 1 }));
        const r = cv.getBoundingClientRect();
        const cx = r.left + w / 2, cy = r.top + h / 2;
        ev('pointerdown', 11, cx - 40, cy); ev('pointerdown', 12, cx + 40, cy);
        for (let i = 1; i <= 5; i++) { ev('pointermove', 11, cx - 40 - 16 * i, cy); ev('pointermove', 12, cx + 40 + 16 * i, cy); }
        ev('pointerup', 11, cx - 120, cy); ev('pointerup', 12, cx + 120, cy);
      }, { w: box.width, h: box.height });
      const c2 = await page.evaluate(() => window.chameleon.camera());
      const after = Math.hypot(c2.view[12], c2.view[13], c2.view[14]);
      check(after < before * 0.8, `pinching out zooms in (${before.toFixed(3)} -> ${after.toFixed(3)})`);
      check((await page.evaluate(() => window.chameleon.seq)) === 0, 'a pinch paints nothing');
    },
  },
  {
    name: 'wheel zoom keeps the face under the cursor under it; two fingers turn the model',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await page.locator('#view').boundingBox();
      // Off-centre points on the model (the head, the back, the tail side).
      const spots = [[0.3, 0.42], [0.6, 0.5], [0.7, 0.7]].map(([fx, fy]) => [Math.round(fx * box.width), Math.round(fy * box.height)]);
      let tried = 0;
      for (const [x, y] of spots) {
        const f0 = await page.evaluate(([x, y]) => window.chameleon.faceAt(x, y), [x, y]);
        if (f0 < 0) continue;
        tried++;
        await page.mouse.move(box.x + x, box.y + y);
        for (let i = 0; i < 6; i++) { await page.mouse.wheel(0, -240); await page.waitForTimeout(20); }
        const f1 = await page.evaluate(([x, y]) => window.chameleon.faceAt(x, y), [x, y]);
        for (let i = 0; i < 6; i++) { await page.mouse.wheel(0, 240); await page.waitForTimeout(20); }
        const f2 = await page.evaluate(([x, y]) => window.chameleon.faceAt(x, y), [x, y]);
        console.log(`  at (${x}, ${y}): face ${f0}, zoomed in ${f1}, out again ${f2}`);
        check(f1 === f0 && f2 === f0, `the face under the cursor changed while zooming at (${x}, ${y}): ${f0} -> ${f1} -> ${f2}`);
        await page.evaluate(() => window.chameleon.preset('front'));
      }
      check(tried >= 2, 'too few spots on the model');
      // Two fingers moved together turn the model (and paint nothing).
      const c0 = await page.evaluate(() => window.chameleon.camera());
      await page.evaluate(({ w, h }) => {
        const cv = document.getElementById('view');
        const ev = (type, id, x, y) => cv.dispatchEvent(new PointerEvent(type, { pointerId: id, pointerType: 'touch', isPrimary: id === 21, clientX: x, clientY: y, bubbles: true, button: 0, buttons: type === 'pointerup' ? 0 : 1 }));
        const r = cv.getBoundingClientRect();
        const cx = r.left + w / 2, cy = r.top + h / 2;
        ev('pointerdown', 21, cx - 40, cy); ev('pointerdown', 22, cx + 40, cy);
        for (let i = 1; i <= 6; i++) { ev('pointermove', 21, cx - 40 + 15 * i, cy); ev('pointermove', 22, cx + 40 + 15 * i, cy); }
        ev('pointerup', 21, cx + 50, cy); ev('pointerup', 22, cx + 130, cy);
      }, { w: box.width, h: box.height });
      const c1 = await page.evaluate(() => window.chameleon.camera());
      const rot = Math.max(...[0, 1, 2, 4, 5, 6, 8, 9, 10].map((i) => Math.abs(c1.view[i] - c0.view[i])));
      check(rot > 0.1, `a two-finger drag did not turn the model (${rot.toFixed(3)})`);
      check((await page.evaluate(() => window.chameleon.seq)) === 0, 'a two-finger drag paints nothing');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'the up axis is the document\'s: Z up turns the preset views, for every client, after a reload too',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const a = await openDoc(browser, doc.id);
      const b = await openDoc(browser, doc.id);
      // Where the camera looks from (unit vector from the model's centre), and its up vector.
      const pose = (page) => page.evaluate(() => {
        const v = window.chameleon.camera().view, c = window.chameleon.bounds().centre;
        const t = [v[12], v[13], v[14]];
        const p = [0, 1, 2].map((i) => -(v[4 * i] * t[0] + v[4 * i + 1] * t[1] + v[4 * i + 2] * t[2]));
        const d = p.map((x, i) => x - c[i]), l = Math.hypot(...d);
        return { from: d.map((x) => Math.round(100 * x / l) / 100), up: [v[1], v[5], v[9]].map((x) => Math.round(100 * x) / 100) };
      });
      const same = (x, y) => x.every((v, i) => Math.abs(v - y[i]) < 0.02);
      check(same((await pose(a)).from, [0, 0, 1]), 'a Y-up document opens looking along -Z');
      await a.locator('#up-axis').selectOption('z');
      await a.waitForFunction(() => window.chameleon.up === 'z', null, { timeout: 10000 });
      await b.waitForFunction(() => window.chameleon.up === 'z', null, { timeout: 10000 });
      for (const page of [a, b]) {
        await page.evaluate(() => window.chameleon.preset('front'));
        const p = await pose(page);
        check(same(p.from, [0, -1, 0]) && same(p.up, [0, 0, 1]), `Z up: Front looks from -Y with Z up, got from ${p.from} up ${p.up}`);
        await page.evaluate(() => window.chameleon.preset('top'));
        const t = await pose(page);
        check(same(t.from, [0, 0, 1]), `Z up: Top looks down from +Z, got ${t.from}`);
      }
      await b.context().close();
      await a.reload();
      await a.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 30000 });
      const r = await pose(a);
      check((await a.evaluate(() => window.chameleon.up)) === 'z' && (await a.locator('#up-axis').inputValue()) === 'z', 'after a reload the document is still Z up');
      check(same(r.from, [0, -1, 0]), `after a reload the first view is Z-up Front, got from ${r.from}`);
      check(a.errors.length === 0, 'page errors: ' + a.errors.join(' | '));
    },
  },
  {
    name: 'the Detail setting (texel-density floor) is the document\'s: set on one page, shown on the other, kept after a reload',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const a = await openDoc(browser, doc.id);
      const b = await openDoc(browser, doc.id);
      check((await a.locator('#texel-floor').inputValue()) === '0', 'a new document paints as painted');
      const seq = await a.evaluate(() => window.chameleon.seq);
      await a.locator('#texel-floor').selectOption('2048');
      await b.waitForFunction(() => document.getElementById('texel-floor').value === '2048', null, { timeout: 10000 });
      check(await b.locator('.toast').filter({ hasText: '2048' }).count() > 0, 'the other page is not told that strokes now paint finer');
      // A stroke after it: the server paints it at the floor (the settings change is no operation).
      check((await a.evaluate(() => window.chameleon.seq)) === seq, 'the settings change counted as an operation');
      await b.context().close();
      await a.reload();
      await a.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 30000 });
      check((await a.locator('#texel-floor').inputValue()) === '2048', 'after a reload the document lost its Detail setting');
      check(a.errors.length === 0, 'page errors: ' + a.errors.join(' | '));
    },
  },
];
