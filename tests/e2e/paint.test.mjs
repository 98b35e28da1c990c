// Painting: a mouse stroke shows the brush colour along its path and nothing elsewhere; the
// feedback drawn before the server answers stays on the model; undo and redo (shortcuts);
// the eye dropper picks the painted colour; `[` and `]` change the size.
import {
  VIEWPORT, createDoc, openDoc, shot, pageShot, pixel, hex, near, fmt, drag, along, diffAway, lineOnModel, settle, check,
} from './lib.mjs';

const RED = '#e02020';

async function paintedDoc(browser) {
  const doc = await createDoc('bunny-npm-lowres.obj');
  const page = await openDoc(browser, doc.id);
  return { doc, page };
}

async function setColor(page, c) {
  await page.locator('#color').evaluate((el, c) => { el.value = c; el.dispatchEvent(new Event('input', { bubbles: true })); }, c);
}
async function setSize(page, v) {
  await page.locator('#size').evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);
}

function checkStroke(img, pts, color, radius, label) {
  const want = hex(color);
  const bad = [];
  for (const [x, y] of along(pts, 5, radius + 2)) {
    const c = pixel(img, x, y);
    if (!near(c, want, 12)) bad.push(`${fmt(c)} at (${x.toFixed(0)}, ${y.toFixed(0)})`);
  }
  check(bad.length === 0, `${label}: not the brush colour ${color} along the stroke: ${bad.slice(0, 5).join('; ')}`);
}

export const tests = [
  {
    name: 'a stroke shows its colour along its path and nowhere else; undo and redo',
    async run(browser) {
      const { page } = await paintedDoc(browser);
      await setColor(page, RED);
      await setSize(page, 16);
      const pts = await lineOnModel(page);
      const before = await shot(page, 'paint-0-before');
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq0, { timeout: 20000 });
      await settle(page);
      const after = await shot(page, 'paint-1-stroke');
      await pageShot(page, 'paint-1-page');
      checkStroke(after, pts, RED, 8, 'after the stroke');
      const away = diffAway(before, after, pts, 8 + 6, 10);
      check(away.changed <= 0.0005 * away.total, `${away.changed} pixels changed away from the stroke (largest difference ${away.maxd})`);

      const seq1 = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.press('Control+z');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq1, { timeout: 20000 });
      await settle(page);
      const undone = await shot(page, 'paint-2-undone');
      const d = diffAway(before, undone, null, 0, 3);
      check(d.changed === 0, `after undo ${d.changed} pixels differ from before the stroke (largest ${d.maxd})`);

      const seq2 = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.press('Control+Shift+z');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq2, { timeout: 20000 });
      await settle(page);
      checkStroke(await shot(page, 'paint-3-redone'), pts, RED, 8, 'after redo');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'stroke feedback before the server answers lies on the model only',
    async run(browser) {
      const { page } = await paintedDoc(browser);
      await setColor(page, '#1060f0');
      await setSize(page, 20);
      const box = await page.locator('#view').boundingBox();
      const before = await shot(page);
      // From the background across the model and out again.
      const y = Math.round(box.height * 0.62);
      const pts = [[20, y], [box.width - 20, y]];
      await page.evaluate(() => { window.chameleon.holdStrokes = true; });
      await drag(page, pts, { steps: 30, hold: true });
      await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
      const fb = await shot(page, 'feedback-0-held');
      let onModel = 0, offModelBad = 0, onModelBad = 0;
      for (const [x, yy] of along(pts, 4, 12)) {
        const hit = await page.evaluate(([x, y]) => window.chameleon.hit(x, y) && window.chameleon.hit(x - 12, y) && window.chameleon.hit(x + 12, y), [x, yy]);
        const miss = await page.evaluate(([x, y]) => !window.chameleon.hit(x, y - 12) && !window.chameleon.hit(x, y + 12) && !window.chameleon.hit(x - 12, y) && !window.chameleon.hit(x + 12, y), [x, yy]);
        const c = pixel(fb, x, yy);
        if (hit) { onModel++; if (!near(c, hex('#1060f0'), 14)) onModelBad++; }
        if (miss && !near(c, pixel(before, x, yy), 6)) offModelBad++;
      }
      check(onModel > 10, `only ${onModel} samples on the model`);
      check(onModelBad === 0, `${onModelBad} of ${onModel} on-model samples lack the feedback colour`);
      check(offModelBad === 0, `${offModelBad} background samples show the stroke`);
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await page.evaluate(() => { window.chameleon.holdStrokes = false; });
      await page.mouse.up();
      await page.waitForFunction((s) => window.chameleon.seq > s, seq0, { timeout: 20000 });
      await settle(page);
      await shot(page, 'feedback-1-applied');
    },
  },
  {
    name: 'the eye dropper picks the painted colour; [ and ] change the size',
    async run(browser) {
      const { page } = await paintedDoc(browser);
      await setColor(page, '#20a040');
      await setSize(page, 24);
      const pts = await lineOnModel(page);
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq0, { timeout: 20000 });
      await settle(page);
      await setColor(page, '#000000');
      await page.click('.tool[data-tool="dropper"]');
      const box = await page.locator('#view').boundingBox();
      const mid = along(pts, 1000, 0)[0];
      const [x, y] = along(pts, 10, 0)[Math.floor(along(pts, 10, 0).length / 2)] || mid;
      await page.mouse.click(box.x + x, box.y + y);
      await page.waitForFunction(() => document.getElementById('color').value.toLowerCase() !== '#000000', null, { timeout: 10000 });
      const v = (await page.locator('#color').inputValue()).toLowerCase();
      check(v === '#20a040', `the eye dropper gave ${v}, painted #20a040`);
      check(await page.locator('.tool[data-tool="brush"]').evaluate((el) => el.classList.contains('active')), 'the brush is active again after picking');
      await page.keyboard.press(']');
      const s1 = Number(await page.locator('#size').inputValue());
      await page.keyboard.press('[');
      await page.keyboard.press('[');
      const s2 = Number(await page.locator('#size').inputValue());
      check(s1 > 24 && s2 < s1, `size after ] was ${s1}, after [ [ ${s2}`);
    },
  },
  {
    name: 'dunk paints the whole model; flood fill paints the clicked region; laser paints through',
    async run(browser) {
      const { page } = await paintedDoc(browser);
      const box = await page.locator('#view').boundingBox();
      const pts = await lineOnModel(page);
      const [mx, my] = pts[1];
      let seq = await page.evaluate(() => window.chameleon.seq);
      await setColor(page, '#3060c0');
      await page.click('#btn-dunk');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      let img = await shot(page, 'dunk-0');
      for (const [x, y] of along(pts, 20, 0)) check(near(pixel(img, x, y), hex('#3060c0'), 10), `dunk: ${fmt(pixel(img, x, y))} at (${x | 0}, ${y | 0})`);

      seq = await page.evaluate(() => window.chameleon.seq);
      await setColor(page, '#f0c020');
      await page.click('.tool[data-tool="fill"]');
      await page.mouse.click(box.x + mx, box.y + my);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      img = await shot(page, 'fill-0');
      check(near(pixel(img, mx, my), hex('#f0c020'), 10), `fill: ${fmt(pixel(img, mx, my))} where clicked`);

      // Laser: a stroke from the front shows on the back too.
      await page.click('.tool[data-tool="laser"]');
      await setColor(page, '#c02060');
      await setSize(page, 30);
      seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const front = await shot(page, 'laser-0-front');
      for (const [x, y] of along(pts, 10, 18)) check(near(pixel(front, x, y), hex('#c02060'), 12), `laser front: ${fmt(pixel(front, x, y))} at (${x | 0}, ${y | 0})`);
      await page.click('[data-view="back"]');
      await settle(page);
      const back = await shot(page, 'laser-1-back');
      // Seen from the back the stroke is mirrored: x -> W - x.
      let hits = 0;
      for (const [x, y] of along(pts, 10, 18)) if (near(pixel(back, box.width - x, y), hex('#c02060'), 16)) hits++;
      check(hits >= 3, `laser: the back shows the stroke at only ${hits} mirrored points`);
    },
  },
  {
    name: 'atlas compaction and growth keep the picture (thousands of patches share a few textures)',
    async run(browser) {
      const { doc, page } = await paintedDoc(browser);
      // 50 small dabs over the model, sent as operations with the camera on screen.
      const n = await page.evaluate(async () => {
        const app = window.chameleon;
        const cam = app.camera();
        let ok = 0;
        const rnd = (() => { let s = 7; return () => (s = (s * 16807) % 2147483647) / 2147483647; })();
        const jobs = [];
        for (let i = 0; i < 400 && jobs.length < 50; i++) {
          const x = cam.width * (0.25 + 0.5 * rnd()), y = cam.height * (0.25 + 0.6 * rnd());
          if (!app.hit(x, y)) continue;
          const color = '#' + Math.floor(rnd() * 0xffffff).toString(16).padStart(6, '0');
          jobs.push(app.session.request({ type: 'op', op: { op: 'stroke', camera: cam, points: [[x, y]], radius: 5, color } }).then(() => ok++, () => {}));
        }
        await Promise.all(jobs);
        return ok;
      });
      check(n >= 40, `only ${n} dabs landed`);
      await settle(page);
      const ref = await shot(page, 'atlas-0-default');
      const small = await openDoc(browser, doc.id, { query: 'flat=1&atlas=256', context: await browser.newContext({ viewport: VIEWPORT }) });
      const st = await small.evaluate(() => window.chameleon.atlasStats());
      check(st.layers > 1, `a 256² atlas needed more layers (${JSON.stringify(st)})`);
      const img = await shot(small, 'atlas-1-small');
      const d = diffAway(ref, img, null, 0, 12);
      check(d.changed <= 0.002 * d.total, `${d.changed} pixels differ between atlas layouts (largest ${d.maxd})`);
      check(small.errors.length === 0, 'page errors: ' + small.errors.join(' | '));
    },
  },
];
