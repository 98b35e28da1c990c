// Painting: a mouse stroke shows the brush colour along its path and nothing elsewhere; the
// feedback drawn before the server answers stays on the model; undo and redo (shortcuts);
// the eye dropper picks the painted colour; `[` and `]` change the size.
import {
  createDoc, openDoc, shot, pageShot, pixel, hex, near, fmt, drag, along, diffAway, lineOnModel, settle, check,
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
];
