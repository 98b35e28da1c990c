// Layouts from a phone held upright (390 x 844, touch) to a desktop (900 x 700, 1920 x 1080): every
// header control is on screen and clickable, the hint is not clipped, nothing covers the model
// until the painter opens the panel, and one finger paints. Screenshots of each (CHAMELEON_SHOTS).
import { BASE, check, pageShot, settle, createDoc } from './lib.mjs';

async function open(browser, doc, w, h, touch) {
  const ctx = await browser.newContext({ viewport: { width: w, height: h }, hasTouch: touch, isMobile: touch, deviceScaleFactor: 1 });
  const page = await ctx.newPage();
  page.errors = [];
  page.on('pageerror', (e) => page.errors.push(e.message));
  await page.goto(`${BASE}/?doc=${encodeURIComponent(doc)}`);
  // A guard against a hang, not a bound on speed: with another busy process on the 2 cores a
  // page took over 30 s to load here.
  await page.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 90000 });
  await settle(page);
  return page;
}

// Everything a painter must reach: inside the viewport, not covered by another element.
async function reachable(page, ids) {
  return page.evaluate((ids) => ids.filter((id) => {
    const el = document.getElementById(id);
    if (!el || el.offsetParent === null) return true;
    const r = el.getBoundingClientRect();
    if (r.left < 0 || r.top < 0 || r.right > innerWidth + 0.5 || r.bottom > innerHeight + 0.5 || r.width < 8) return true;
    const top = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
    return !(top === el || el.contains(top));
  }), ids);
}

const HEADER = ['btn-docs', 'btn-upload', 'btn-share', 'btn-export', 'doc-name'];
const TOOLS = ['btn-undo', 'btn-redo', 'btn-dunk', 'color'];

export const tests = [
  {
    name: 'layouts at 390 x 844 (touch), 900 x 700 and 1920 x 1080',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      for (const [w, h, touch] of [[390, 844, true], [900, 700, false], [1920, 1080, false]]) {
        const page = await open(browser, doc.id, w, h, touch);
        await pageShot(page, `layout-${w}x${h}`);
        const bad = await reachable(page, [...HEADER, ...TOOLS]);
        check(bad.length === 0, `${w}x${h}: not reachable: ${bad.join(', ')}`);
        const over = await page.evaluate(() => {
          const bar = document.getElementById('topbar');
          return bar.scrollWidth > bar.clientWidth + 1;
        });
        check(!over, `${w}x${h}: the header overflows`);
        const hint = await page.evaluate(() => {
          const el = document.getElementById('hint'), st = document.getElementById('stage').getBoundingClientRect();
          const r = el.getBoundingClientRect();
          return { clipped: r.left < st.left - 0.5 || r.right > st.right + 0.5, wide: el.scrollWidth > el.clientWidth + 1 };
        });
        check(!hint.clipped && !hint.wide, `${w}x${h}: the hint is clipped`);
        // The model's view: how much of it the panel covers.
        const covered = await page.evaluate(() => {
          const v = document.getElementById('view').getBoundingClientRect(), p = document.getElementById('panel').getBoundingClientRect();
          const ix = Math.max(0, Math.min(v.right, p.right) - Math.max(v.left, p.left)), iy = Math.max(0, Math.min(v.bottom, p.bottom) - Math.max(v.top, p.top));
          return ix * iy / (v.width * v.height);
        });
        check(covered < 0.01, `${w}x${h}: the panel covers ${(100 * covered).toFixed(0)} % of the model's view`);
        const viewW = await page.evaluate(() => document.getElementById('view').getBoundingClientRect().width);
        check(viewW >= 0.6 * w, `${w}x${h}: the view is only ${viewW} px wide`);
        if (touch) {
          // The panel opens as a sheet from the header and closes again.
          // (The sheet slides in 0.18 s; on a loaded machine a frame can take longer: wait for
          // the end of the slide, not for a fixed time.)
          await page.locator('#btn-panel').tap();
          let inPanel = [];
          for (const t0 = Date.now(); Date.now() - t0 < 10000;) {
            inPanel = await reachable(page, ['size', 'opacity', 'under']);
            if (inPanel.length === 0) break;
            await page.waitForTimeout(100);
          }
          await pageShot(page, `layout-${w}x${h}-panel`);
          check(inPanel.length === 0, `${w}x${h}: in the open panel not reachable: ${inPanel.join(', ')}`);
          await page.locator('#btn-panel').tap();
          const closed = await page.waitForFunction(() => document.getElementById('panel').getBoundingClientRect().top >= innerHeight - 1,
                                                    null, { timeout: 10000 }).then(() => true, () => false);
          check(closed, `${w}x${h}: the panel did not close`);
          // One finger paints.
          const box = await page.locator('#view').boundingBox();
          let at = null;
          for (const [fx, fy] of [[0.5, 0.55], [0.45, 0.6], [0.55, 0.5]])
            if (await page.evaluate(([x, y]) => window.chameleon.hit(x, y), [box.width * fx, box.height * fy])) { at = [box.width * fx, box.height * fy]; break; }
          check(at, `${w}x${h}: no point of the model in the middle of the view`);
          const seq = await page.evaluate(() => window.chameleon.seq);
          await page.evaluate(([x, y]) => {
            const cv = document.getElementById('view'), r = cv.getBoundingClientRect();
            const ev = (type, px) => cv.dispatchEvent(new PointerEvent(type, { pointerId: 5, pointerType: 'touch', isPrimary: true, clientX: r.left + px, clientY: r.top + y, bubbles: true, button: 0, buttons: type === 'pointerup' ? 0 : 1 }));
            ev('pointerdown', x - 20);
            for (let i = 1; i <= 8; i++) ev('pointermove', x - 20 + 5 * i);
            ev('pointerup', x + 20);
          }, at);
          await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
          await settle(page);
          await pageShot(page, `layout-${w}x${h}-painted`);
        }
        check(page.errors.length === 0, `${w}x${h}: page errors: ` + page.errors.join(' | '));
        await page.context().close();
      }
    },
  },
];
