// Feedback equals result (docs/painting.md "What you see while drawing is what you get"): while a
// stroke is drawn, the client shows it on exactly the faces the server will paint — it runs the
// engine's surface walk on its copy of the mesh with the snapshot's boundary edges (EDGES).
// Measured as that section says: of the pixels the held feedback changed by more than 24 levels
// from the unpainted view, at least 97 % are so changed in the result, and the other way round; for
// the smart brush (paint stays on the surface it started on) and "paint everything under the
// brush", on the sample's paw-to-body drag, a drag over a silhouette, a flick across the body, and
// across the parts of DamagedHelmet.
import { createDoc, openDoc, shot, drag, settle, check, canvasBox, pixel } from './lib.mjs';

const changedMask = (a, b, tol = 24) => {
  const m = new Uint8Array(a.width * a.height);
  for (let i = 0, p = 0; p < m.length; i += 4, p++) {
    const d = Math.max(Math.abs(a.data[i] - b.data[i]), Math.abs(a.data[i + 1] - b.data[i + 1]), Math.abs(a.data[i + 2] - b.data[i + 2]));
    m[p] = d > tol ? 1 : 0;
  }
  return m;
};

// Draws `pts` (fractions of the canvas) held, screenshots the feedback, lets go, screenshots the
// result; returns the agreement both ways.
export async function feedbackVsResult(page, frac, { under, size = 14, name, hardness = 100, mirror = '', tool = 'brush', steps = 24 }) {
  const box = await canvasBox(page);
  await page.locator(`.tool[data-tool="${tool}"]`).click();
  const pts = frac.map(([fx, fy]) => [Math.round(fx * box.width), Math.round(fy * box.height)]);
  await page.locator('#under').evaluate((el, v) => { el.checked = v; el.dispatchEvent(new Event('change', { bubbles: true })); }, under);
  await page.locator('#size').evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, size);
  await page.locator('#color').evaluate((el) => { el.value = '#1060f0'; el.dispatchEvent(new Event('input', { bubbles: true })); });
  await page.locator('#hardness').evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, hardness);
  await page.locator('#mirror').selectOption(mirror);
  await settle(page);
  const before = await shot(page, name + '-0-before');
  await page.evaluate(() => { window.chameleon.holdStrokes = true; });
  await drag(page, pts, { steps, hold: true });
  await page.evaluate(() => new Promise((r) => { window.chameleon.renderNow(); requestAnimationFrame(() => requestAnimationFrame(r)); }));
  const fb = await shot(page, name + '-1-feedback');
  const seq0 = await page.evaluate(() => window.chameleon.seq);
  await page.evaluate(() => { window.chameleon.holdStrokes = false; });
  await page.mouse.up();
  await page.waitForFunction((s) => window.chameleon.seq > s || window.chameleon.pending === 0, seq0, { timeout: 20000 });
  await settle(page);
  const res = await shot(page, name + '-2-result');
  const F = changedMask(fb, before), R = changedMask(res, before);
  let f = 0, r = 0, both = 0;
  for (let i = 0; i < F.length; i++) { f += F[i]; r += R[i]; both += F[i] & R[i]; }
  const fr = f ? both / f : 1, rf = r ? both / r : 1;
  console.log(`  ${name} (${under ? 'under the brush' : 'smart brush'}${hardness < 100 ? `, hardness ${hardness} %` : ''}): feedback changed ${f} px, result ${r} px; ` +
    `${(100 * fr).toFixed(1)} % of the feedback's in the result, ${(100 * rf).toFixed(1)} % of the result's in the feedback`);
  return { f, r, fr, rf, res, before, pts };
}

export function agree(m, what) {
  check(m.fr >= 0.97 && m.rf >= 0.97,
    `${what}: ${(100 * m.fr).toFixed(1)} % of the ${m.f} pixels the feedback changed are changed in the result, ` +
    `${(100 * m.rf).toFixed(1)} % of the result's ${m.r} in the feedback (need 97 % both ways)`);
}

// The sample in its front view (the bunny seen from its side, facing left): a drag from the near
// front paw up over the chest, and a drag from the head up across the far ear behind it.
const PAW_TO_BODY = [[0.345, 0.79], [0.37, 0.72], [0.42, 0.64], [0.47, 0.58]];
const HEAD_TO_EAR = [[0.30, 0.42], [0.33, 0.33], [0.36, 0.27], [0.40, 0.24]];

export const tests = [
  {
    name: 'feedback equals result: paw to body and over a silhouette, both brush modes',
    async run(browser) {
      const out = {};
      for (const under of [false, true]) {
        for (const [label, pts] of [['paw-to-body', PAW_TO_BODY], ['over-silhouette', HEAD_TO_EAR]]) {
          const doc = await createDoc('bunny-npm-lowres.obj');
          const page = await openDoc(browser, doc.id);
          const m = await feedbackVsResult(page, pts, { under, name: `fb-${label}-${under ? 'under' : 'smart'}` });
          check(m.r > 200, `${label}: the result painted only ${m.r} pixels`);
          agree(m, `${label}, ${under ? 'under the brush' : 'smart brush'}`);
          out[label + (under ? '-under' : '-smart')] = m.r;
          check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
          await page.context().close();
        }
      }
      // The modes differ where they should: under the brush paints the surfaces the smart brush
      // leaves alone (the body past the paw).
      check(out['paw-to-body-under'] > out['paw-to-body-smart'] * 1.2,
        `under the brush painted ${out['paw-to-body-under']} px on the paw-to-body drag, the smart brush ${out['paw-to-body-smart']}`);
    },
  },
  {
    name: 'feedback equals result across the parts of DamagedHelmet, both brush modes',
    async run(browser) {
      const painted = {};
      for (const under of [false, true]) {
        const doc = await createDoc('gltf/DamagedHelmet.glb');
        const page = await openDoc(browser, doc.id);
        // From the dome across the side pieces and the straps to the right of it.
        const m = await feedbackVsResult(page, [[0.44, 0.36], [0.54, 0.38], [0.62, 0.42], [0.7, 0.47]],
          { under, size: 12, name: `fb-helmet-${under ? 'under' : 'smart'}` });
        check(m.r > 60, `the result painted only ${m.r} pixels`);
        painted[under ? 'under' : 'smart'] = m.r;
        agree(m, `DamagedHelmet, ${under ? 'under the brush' : 'smart brush'}`);
        check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
        await page.context().close();
      }
      // The smart brush stays on the part the drag started on; under the brush paints them all.
      check(painted.under > 1.2 * painted.smart, `under the brush painted ${painted.under} px, the smart brush ${painted.smart}`);
    },
  },
  {
    // A big model on a slow GPU draws the feedback over a picture of the model (fastframe.js)
    // instead of the whole model each frame. Forced on the sample, in both colour views: the held
    // feedback drawn that way against the same frame drawn whole.
    name: 'held feedback drawn over the picture of the model is the frame drawn whole (fast frames)',
    async run(browser) {
      for (const query of ['flat=1&fastframes=1', 'shading=soft&fastframes=1']) {
        const doc = await createDoc('bunny-npm-lowres.obj');
        const page = await openDoc(browser, doc.id, { query });
        const box = await canvasBox(page);
        const before = await shot(page, null);
        await page.evaluate(() => { window.chameleon.holdStrokes = true; });
        await drag(page, PAW_TO_BODY.map(([fx, fy]) => [Math.round(fx * box.width), Math.round(fy * box.height)]), { steps: 24, hold: true });
        const frame = () => page.evaluate(() => new Promise((r) => { window.chameleon.renderNow(); requestAnimationFrame(() => requestAnimationFrame(r)); }));
        await frame();
        const used = await page.evaluate(() => window.chameleon.fastFrames.used);
        const fast = await shot(page, 'fb-fast-' + query.split('&')[0].replace('=', '-') + '-picture');
        await page.evaluate(() => { window.chameleon.fastFrames.off = true; });
        await frame();
        const whole = await shot(page, 'fb-fast-' + query.split('&')[0].replace('=', '-') + '-whole');
        const F = changedMask(fast, before), D = changedMask(fast, whole);
        // The picture knows one face a pixel where the whole frame blends its samples (MSAA): at
        // the edge of the faces the walk keeps, a pixel may show one side's colour instead of a
        // blend (where two such edges meet, the colour two pixels away). Anything else (a colour
        // the whole frame has nowhere within 2 px) is a defect.
        const W = fast.width, H = fast.height;
        const near24 = (i, j) => Math.max(...[0, 1, 2].map((k) => Math.abs(fast.data[4 * i + k] - whole.data[4 * j + k]))) <= 24;
        let stroke = 0, off = 0, shifted = 0;
        for (let i = 0; i < F.length; i++) {
          stroke += F[i];
          if (!D[i]) continue;
          off++;
          const x = i % W, y = (i - x) / W;
          let ok = false;
          for (let dy = -2; dy <= 2 && !ok; dy++) for (let dx = -2; dx <= 2 && !ok; dx++) {
            const xx = x + dx, yy = y + dy;
            ok = xx >= 0 && yy >= 0 && xx < W && yy < H && near24(i, yy * W + xx);
          }
          shifted += ok;
        }
        console.log(`  fast frames (${query}): ${used} frames from the picture; the held stroke changed ${stroke} px; ${off} px differ by more than 24 levels from the frame drawn whole, ${shifted} of them within 2 px of that colour in it (a face's edge)`);
        check(used > 0, `${query}: no frame came from the picture`);
        check(stroke > 200, `${query}: the held stroke shows on only ${stroke} pixels`);
        check(off === shifted, `${query}: ${off - shifted} pixels differ from the frame drawn whole by more than a shift of 2 px`);
        check(off <= 0.05 * stroke, `${query}: ${off} of the stroke's ${stroke} pixels differ from the frame drawn whole`);
        await page.evaluate(() => { window.chameleon.holdStrokes = false; });
        await page.mouse.up();
        check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
        await page.context().close();
      }
    },
  },
  {
    // The lit view (the material under the studio light): the feedback is drawn into the base
    // colour before the light, as the paint will be.
    name: 'feedback equals result in the lit view of DamagedHelmet',
    async run(browser) {
      const doc = await createDoc('gltf/DamagedHelmet.glb');
      const page = await openDoc(browser, doc.id, { query: 'shading=lit' });
      await page.waitForFunction(() => window.chameleon.lookShown, null, { timeout: 30000 });
      const m = await feedbackVsResult(page, [[0.44, 0.36], [0.54, 0.38], [0.62, 0.42], [0.7, 0.47]],
        { under: false, size: 12, name: 'fb-helmet-lit' });
      check(m.r > 60, `the result painted only ${m.r} pixels`);
      agree(m, 'DamagedHelmet lit, smart brush');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    // A quick flick: the mouse jumps from the background on one side of the body to the other,
    // so the stroke's only points are off the model (slightly slanted: a line along pixel rows
    // puts two whole rows of its anti-aliased rim either side of the 24-level threshold). The
    // smart brush starts from the first point of the centre line over the model, in the feedback
    // as on the server.
    name: 'a flick whose points all miss the model paints across it, as its feedback showed',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const m = await feedbackVsResult(page, [[0.03, 0.60], [0.97, 0.66]], { under: false, name: 'fb-flick', steps: 1 });
      for (const [x, y] of m.pts) {  // background there: as the canvas's edge on that row
        const p = pixel(m.before, x, y), bg = pixel(m.before, x < m.before.width / 2 ? 1 : m.before.width - 2, y);
        check(p.every((v, i) => Math.abs(v - bg[i]) <= 2), `the flick's point (${x}, ${y}) is on the model (${p} against the background ${bg})`);
      }
      check(m.r > 500, `the flick painted only ${m.r} pixels`);
      agree(m, 'a flick across the body');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
      await page.context().close();
    },
  },
  {
    name: 'a soft brush: the feedback fades as the result does',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const m = await feedbackVsResult(page, [[0.45, 0.5], [0.52, 0.55], [0.6, 0.56]], { under: false, size: 30, hardness: 20, name: 'fb-soft' });
      check(m.r > 500, `the result painted only ${m.r} pixels`);
      agree(m, 'hardness 20 %');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'symmetry: a stroke and its mirror image, in the feedback as in the result',
    async run(browser) {
      const doc = await createDoc('suzanne.obj');
      const page = await openDoc(browser, doc.id);
      const m = await feedbackVsResult(page, [[0.36, 0.45], [0.42, 0.52], [0.46, 0.62]], { under: false, size: 10, mirror: 'x', name: 'fb-mirror' });
      agree(m, 'symmetry X');
      // The front view looks straight at the centre: the plane x = centre is the middle column.
      const img = m.res, W = img.width, H = img.height;
      const red = (x, y) => { const i = 4 * (y * W + x); return img.data[i + 2] > 150 && img.data[i] < 90; };
      let left = 0, unmatched = 0;
      for (let y = 0; y < H; y++) for (let x = 0; x < W / 2; x++) {
        if (!red(x, y)) continue;
        left++;
        let found = false;
        for (let dx = -1; dx <= 1 && !found; dx++) for (let dy = -1; dy <= 1 && !found; dy++) {
          const mx = W - 1 - x + dx, my = y + dy;
          found = mx >= 0 && mx < W && my >= 0 && my < H && red(mx, my);
        }
        unmatched += !found;
      }
      console.log(`  symmetry: ${left} painted pixels left of the centre, ${unmatched} without one within 1 px of their mirror image`);
      check(left > 300, `only ${left} painted pixels on the left`);
      check(unmatched <= left * 0.01, `${unmatched} of ${left} painted pixels have no mirror image within 1 px`);
      // The laser with symmetry: its mirror image shows in the feedback too.
      const l = await feedbackVsResult(page, [[0.38, 0.6], [0.44, 0.66]], { under: false, mirror: 'x', tool: 'laser', name: 'fb-mirror-laser' });
      // What the mirror image adds is the result's half: every pixel of it is in the feedback. The
      // laser's feedback rim is about half a pixel wider than the result's (96.9 % at size 14:
      // known, docs/painting.md "Known limits"), so the other way round it is held to 95 %.
      console.log(`  laser with symmetry: ${(100 * l.fr).toFixed(1)} % / ${(100 * l.rf).toFixed(1)} %`);
      check(l.rf >= 0.97 && l.fr >= 0.95, `laser with symmetry: ${(100 * l.fr).toFixed(1)} % of the feedback is in the result, ${(100 * l.rf).toFixed(1)} % of the result in the feedback`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
