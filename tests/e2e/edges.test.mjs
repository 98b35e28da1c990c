// Boundary edges marked in the browser (the paper: boundaries "explicitly specified by the
// user"): the Edges tool marks a loop of mesh edges around a region, every client draws it, a
// stroke from inside the loop paints only inside it, and undo takes the marks away again.
import { createDoc, openDoc, shot, pixel, hex, near, fmt, drag, settle, check, canvasBox } from './lib.mjs';

const RED = '#e02020';

// A centre on the body with a loop of radius R (and 25 px past it) all on the model.
async function roomForLoop(page, box, R) {
  for (const [fx, fy] of [[0.6, 0.55], [0.55, 0.6], [0.62, 0.62], [0.5, 0.58]]) {
    const p = [Math.round(box.width * fx), Math.round(box.height * fy)];
    const ring = Array.from({ length: 24 }, (_, i) => [p[0] + (R + 25) * Math.cos(i * Math.PI / 12), p[1] + (R + 25) * Math.sin(i * Math.PI / 12)]);
    if (await page.evaluate((pts) => pts.every(([x, y]) => window.chameleon.hit(x, y)), [p, ...ring])) return p;
  }
  check(false, 'no room on the model for the loop');
  return null;
}

export const tests = [
  {
    name: 'a marked loop of edges keeps a stroke inside it, for every client',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      // A centre on the body with the whole loop (and the stroke past it) on the model.
      const R = 45;
      const c = await roomForLoop(page, box, R);
      const loop = Array.from({ length: 49 }, (_, i) => [c[0] + R * Math.cos(i * Math.PI / 24), c[1] + R * Math.sin(i * Math.PI / 24)]);
      await page.keyboard.press('e');
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await drag(page, loop, { steps: 3 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq0, { timeout: 20000 });
      await settle(page);
      const marked = await page.evaluate(() => window.chameleon.markedEdges);
      await shot(page, 'edges-0-loop');
      check(marked >= 12, `only ${marked} edges marked along the loop`);
      // Paint from the centre out across the loop.
      await page.keyboard.press('b');
      await page.locator('#color').evaluate((el, v) => { el.value = v; el.dispatchEvent(new Event('input', { bubbles: true })); }, RED);
      await page.locator('#size').evaluate((el) => { el.value = '10'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      const seq1 = await page.evaluate(() => window.chameleon.seq);
      await drag(page, [c, [c[0] + R + 40, c[1]]], { steps: 12 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq1, { timeout: 20000 });
      await settle(page);
      const img = await shot(page, 'edges-1-stroke');
      const inside = [], outside = [];
      for (let d = 0; d <= R + 40; d += 3) {
        const col = pixel(img, c[0] + d, c[1]);
        if (d < R - 12) inside.push([d, col]);
        if (d > R + 12) outside.push([d, col]);
      }
      const badIn = inside.filter(([, col]) => !near(col, hex(RED), 16));
      const badOut = outside.filter(([, col]) => near(col, hex(RED), 60));
      console.log(`  ${marked} edges marked; inside the loop ${inside.length - badIn.length}/${inside.length} samples red, outside ${badOut.length}/${outside.length}`);
      check(badIn.length === 0, `inside the loop not painted at ${badIn.map(([d, col]) => `${d} px ${fmt(col)}`).join(', ')}`);
      check(badOut.length === 0, `paint crossed the loop at ${badOut.map(([d]) => d + ' px').join(', ')}`);
      // Another client draws the same marks.
      const other = await openDoc(browser, doc.id);
      check((await other.evaluate(() => window.chameleon.markedEdges)) === marked, 'a second client does not show the marked edges');
      await other.context().close();
      // Undo the stroke, then the marks.
      for (let i = 0; i < 2; i++) {
        const s = await page.evaluate(() => window.chameleon.seq);
        await page.keyboard.press('Control+z');
        await page.waitForFunction((x) => window.chameleon.seq > x, s, { timeout: 20000 });
      }
      await settle(page);
      check((await page.evaluate(() => window.chameleon.markedEdges)) === 0, 'undo left marked edges');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    // Two arcs that do not meet (as halves marked from two views leave at a silhouette): the page
    // says the region is open and where (the loose ends); "Close the loop" joins them along the
    // surface, and a fill inside then stays inside.
    name: 'loose ends of marked edges are shown, and Close the loop closes the region for a fill',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const R = 45;
      const c = await roomForLoop(page, box, R);
      // Two arcs of about 150 degrees each, with gaps of about 30 degrees between them.
      const arc = (from, to) => Array.from({ length: 16 }, (_, i) => { const a = from + (to - from) * i / 15; return [c[0] + R * Math.cos(a), c[1] + R * Math.sin(a)]; });
      await page.keyboard.press('e');
      for (const [from, to] of [[0.15, 2.95], [3.3, 6.1]]) {
        const s = await page.evaluate(() => window.chameleon.seq);
        await drag(page, arc(from, to), { steps: 3 });
        await page.waitForFunction((x) => window.chameleon.seq > x, s, { timeout: 20000 });
      }
      await settle(page);
      const open = await page.locator('#edges-status').textContent();
      console.log(`  after two arcs: "${open}"`);
      check(/4 loose ends/.test(open), `the page says "${open}", not that the two arcs leave 4 loose ends`);
      check(await page.locator('#btn-close-loop').isEnabled(), 'Close the loop is not offered');
      await shot(page, 'edges-2-loose');
      const s = await page.evaluate(() => window.chameleon.seq);
      await page.locator('#btn-close-loop').click();
      await page.waitForFunction((x) => window.chameleon.seq > x, s, { timeout: 20000 });
      await settle(page);
      const closed = await page.locator('#edges-status').textContent();
      await shot(page, 'edges-3-closed');
      check(/every region closed/.test(closed), `after Close the loop the page says "${closed}"`);
      // A fill inside stays inside.
      await page.locator('.tool[data-tool="fill"]').click();
      await page.locator('#color').evaluate((el, v) => { el.value = v; el.dispatchEvent(new Event('input', { bubbles: true })); }, RED);
      const s2 = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.click(box.x + c[0], box.y + c[1]);
      await page.waitForFunction((x) => window.chameleon.seq > x, s2, { timeout: 20000 });
      await settle(page);
      const img = await shot(page, 'edges-4-fill');
      let inside = 0, outside = 0, nIn = 0, nOut = 0;
      for (let i = 0; i < 36; i++) {
        const a = i * Math.PI / 18;
        for (const [r, isIn] of [[R - 14, true], [R + 16, false]]) {
          const col = pixel(img, c[0] + r * Math.cos(a), c[1] + r * Math.sin(a));
          if (isIn) { nIn++; inside += near(col, hex(RED), 16); } else { nOut++; outside += near(col, hex(RED), 60); }
        }
      }
      console.log(`  fill inside the closed loop: ${inside}/${nIn} inside samples red, ${outside}/${nOut} outside`);
      check(inside === nIn, `the fill left ${nIn - inside} of ${nIn} samples inside the loop unpainted`);
      check(outside === 0, `the fill leaked out of the closed loop at ${outside} of ${nOut} samples`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
