// Gestures (PROTOCOL.md §4.1): a drag the client sends in pieces (it pauses mid-way) is one stroke:
// one Ctrl+Z takes it all, also after a reload; a translucent drag has no darker bead where its
// pieces meet.
import { openDoc, createDoc, shot, pixel, hex, near, fmt, along, diffAway, lineOnModel, settle, check, canvasBox, waitReady } from './lib.mjs';

async function setInput(page, id, v) {
  await page.locator('#' + id).evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);
}

// The sample, with a 50 % blue brush of size 18.
async function translucentPage(browser) {
  const doc = await createDoc('bunny-npm-lowres.obj');
  const page = await openDoc(browser, doc.id);
  await setInput(page, 'color', '#2040c0');
  await setInput(page, 'size', 18);
  await setInput(page, 'opacity', 50);
  return page;
}

// A pause of the held mouse: at least `ms`, and until the client has sent the piece drawn so far
// (stroke.js, 250 ms without a move; on a loaded machine its timer may fire later than `ms`).
async function pause(page, ms = 450) {
  await page.waitForTimeout(ms);
  await page.waitForFunction(() => { const s = window.chameleon.input.stroke; return s && s.sentAny && s.points.length === 1; }, null, { timeout: 60000 });
}

// Draws pts with the mouse, pausing at every inner point (the client sends a piece at each
// pause), and waits until the server has applied at least `pieces` operations.
async function pausedDrag(page, pts, pieces) {
  const box = await canvasBox(page);
  const seq0 = await page.evaluate(() => window.chameleon.seq);
  await page.mouse.move(box.x + pts[0][0], box.y + pts[0][1]);
  await page.mouse.down();
  for (let i = 1; i < pts.length; i++) {
    await page.mouse.move(box.x + pts[i][0], box.y + pts[i][1], { steps: 12 });
    if (i < pts.length - 1) await pause(page);
  }
  await page.mouse.up();
  await page.waitForFunction(([s, n]) => window.chameleon.seq >= s + n, [seq0, pieces], { timeout: 20000 });
  await settle(page);
  return (await page.evaluate(() => window.chameleon.seq)) - seq0;
}

export const tests = [
  {
    name: 'a drag sent in pieces is one undo step, after a reload too',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      await setInput(page, 'color', '#e02020');
      await setInput(page, 'size', 16);
      const pts = await lineOnModel(page);
      const before = await shot(page, 'gesture-0-before');
      const pieces = await pausedDrag(page, pts, 3);
      const painted = await shot(page, 'gesture-1-painted');
      const bad = along(pts, 5, 10).filter(([x, y]) => !near(pixel(painted, x, y), hex('#e02020'), 12));
      check(bad.length === 0, `the drag is not painted along its path at ${bad.length} points, e.g. ${bad.slice(0, 3).map(([x, y]) => fmt(pixel(painted, x, y))).join(' ')}`);
      await page.reload();
      await waitReady(page);
      await page.addStyleTag({ content: '#brush-cursor, #hint, #labels, #toasts { display: none !important; }' });
      const seq1 = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.press('Control+z');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq1, { timeout: 20000 });
      await settle(page);
      const undone = await shot(page, 'gesture-2-undone');
      const d = diffAway(before, undone, null, 0, 3);
      console.log(`  ${pieces} pieces; after a reload, one undo leaves ${d.changed} pixels different from before the drag`);
      check(pieces >= 3, `the drag went as ${pieces} operations (expected the pauses to send pieces)`);
      check(d.changed === 0, `after one undo ${d.changed} pixels differ from before the drag (largest ${d.maxd})`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'a translucent drag paused mid-way has no darker bead at the pause',
    async run(browser) {
      const page = await translucentPage(browser);
      const pts = await lineOnModel(page);  // four points: paused at the two inner ones
      await pausedDrag(page, pts, 3);
      const m = pts[1];
      const img = await shot(page, 'gesture-translucent');
      // Shading is off (flat=1): along the middle of the line the colour is the same everywhere,
      // the pause included.
      const samples = along(pts, 3, 14).map(([x, y]) => pixel(img, x, y));
      let spread = 0;
      for (const c of samples) for (let k = 0; k < 3; k++) spread = Math.max(spread, Math.abs(c[k] - samples[0][k]));
      const joint = pixel(img, m[0], m[1]);
      console.log(`  along the drag ${fmt(samples[0])}, at the pause ${fmt(joint)}, largest difference along it ${spread}`);
      check(spread <= 8, `the translucent drag varies by ${spread} levels along its path (a bead where the pieces meet?)`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    // Held still before letting go: the piece drawn so far is sent and painted while the button
    // is still down. Neither the held view nor the one after release shows a darker (or lighter)
    // bead at the end: the pieces of one gesture composite once in the feedback as in the engine.
    name: 'a translucent drag held still before release: no bead at its end, held or released',
    async run(browser) {
      const page = await translucentPage(browser);
      const pts = await lineOnModel(page);
      const box = await canvasBox(page);
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.move(box.x + pts[0][0], box.y + pts[0][1]);
      await page.mouse.down();
      for (let i = 1; i < pts.length; i++) await page.mouse.move(box.x + pts[i][0], box.y + pts[i][1], { steps: 12 });
      await pause(page);
      // Its piece is painted (the delta shown) while the button is still held.
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq0, { timeout: 20000 });
      await page.evaluate(() => new Promise((r) => { window.chameleon.renderNow(); requestAnimationFrame(() => requestAnimationFrame(r)); }));
      const end = pts[pts.length - 1];
      const measure = (img, label) => {
        const mid = along(pts, 3, 14).map(([x, y]) => pixel(img, x, y));
        const tip = pixel(img, end[0], end[1]);
        let d = 0;
        for (let k = 0; k < 3; k++) d = Math.max(d, Math.abs(tip[k] - mid[0][k]));
        console.log(`  ${label}: along the drag ${fmt(mid[0])}, at its end ${fmt(tip)} (${d} levels apart)`);
        check(d <= 8, `${label}: the end of the translucent drag is ${d} levels from its middle (a bead)`);
      };
      measure(await shot(page, 'gesture-hold-0-held'), 'held still');
      const seq1 = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.up();
      // The release sends the gesture's end piece (its one point), which the server applies.
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq1, { timeout: 20000 });
      await settle(page);
      measure(await shot(page, 'gesture-hold-1-released'), 'released');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'a reload in the middle of a drag: one undo takes what the drag had painted',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      await setInput(page, 'color', '#20a040');
      await setInput(page, 'size', 14);
      const pts = await lineOnModel(page);
      const before = await shot(page, 'gesture-mid-0-before');
      const box = await canvasBox(page);
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.move(box.x + pts[0][0], box.y + pts[0][1]);
      await page.mouse.down();
      for (let i = 1; i < 3; i++) {
        await page.mouse.move(box.x + pts[i][0], box.y + pts[i][1], { steps: 12 });
        await pause(page);   // a pause: the piece so far is sent
      }
      await page.waitForFunction((s) => window.chameleon.seq >= s + 2, seq0, { timeout: 20000 });
      // Reload with the button still down: the server ends the gesture when the page goes.
      await page.reload();
      await page.mouse.up();
      await waitReady(page);
      await page.addStyleTag({ content: '#brush-cursor, #hint, #labels, #toasts { display: none !important; }' });
      const painted = await shot(page, 'gesture-mid-1-reloaded');
      check(diffAway(before, painted, null, 0, 3).changed > 100, 'the pieces sent before the reload are not painted');
      const seq1 = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.press('Control+z');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq1, { timeout: 20000 });
      await settle(page);
      const undone = await shot(page, 'gesture-mid-2-undone');
      const d = diffAway(before, undone, null, 0, 3);
      console.log(`  ${seq1 - seq0} pieces before the reload; one undo after it leaves ${d.changed} pixels different`);
      check(d.changed === 0, `after one undo ${d.changed} pixels differ from before the drag (largest ${d.maxd})`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
