// The screen tools (PROTOCOL.md §4.1): blur, smudge and clone on the sample, over a red and a
// blue band. Each one's held feedback against its result (97 % both ways, as for the brush),
// and what each does: blur mixes the bands' edges, smudge carries red out over the white, clone
// puts the bands' colours where it paints.
import { createDoc, openDoc, shot, drag, settle, check, canvasBox, pixel } from './lib.mjs';
import { feedbackVsResult, agree } from './feedback.test.mjs';

const setInput = (page, id, v) => page.locator('#' + id).evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);

// Two bands across the bunny's body: red above, blue below.
async function bands(page) {
  const box = await canvasBox(page);
  const y = [0.58, 0.66].map((f) => Math.round(f * box.height)), x0 = Math.round(0.36 * box.width), x1 = Math.round(0.62 * box.width);
  await setInput(page, 'size', 22);
  for (const [yy, c] of [[y[0], '#e01010'], [y[1], '#1030e0']]) {
    await page.locator('#hex').fill(c);
    const seq = await page.evaluate(() => window.chameleon.seq);
    await drag(page, [[x0, yy], [x1, yy]], { steps: 10 });
    await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 20000 });
  }
  await settle(page);
  return { box, y, x0, x1 };
}

export const tests = [
  {
    name: 'blur, smudge and clone: feedback equals result, and each does what it says',
    async run(browser) {
      const results = {};
      for (const tool of ['blur', 'smudge', 'clone']) {
        const doc = await createDoc('bunny-npm-lowres.obj');
        const page = await openDoc(browser, doc.id);
        const { box, y, x0, x1 } = await bands(page);
        const fx = (x) => x / box.width, fy = (v) => v / box.height;
        await setInput(page, 'opacity', 100);
        let frac;
        if (tool === 'blur') {
          await setInput(page, 'blur', 16);   // sigma 8 px
          frac = [[fx(x0 + 40), fy(y[0] - 20)], [fx(x0 + 40), fy(y[1] + 20)], [fx(x0 + 90), fy(y[1] + 20)], [fx(x0 + 90), fy(y[0] - 20)]];
        } else if (tool === 'smudge') {
          await setInput(page, 'opacity', 90);
          frac = [[fx(x0 + 60), fy(y[0])], [fx(x0 + 60), fy(y[0] + 14)], [fx(x0 + 60), fy(y[0] + 40)]].map(([a, b]) => [a, b]);
        } else {
          // The source: the red band's left part; the drag starts on the white below the blue
          // band (aligned: its first point takes the source point) and runs along it.
          await page.locator('.tool[data-tool="clone"]').click();
          await page.keyboard.down('Control');
          await page.mouse.click(box.x + x0 + 30, box.y + y[0]);
          await page.keyboard.up('Control');
          check(await page.locator('#clone-source').isVisible(), 'no marker shows the clone source');
          const dy = 2 * (y[1] - y[0]);
          frac = [[fx(x0 + 30), fy(y[0] + dy)], [fx(x0 + 90), fy(y[0] + dy)], [fx(x0 + 150), fy(y[0] + dy)]];
        }
        const m = await feedbackVsResult(page, frac, { under: false, size: tool === 'blur' ? 40 : 30, name: `screen-${tool}`, tool, steps: 16 });
        agree(m, tool);
        results[tool] = m;
        check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
        await page.context().close();
      }
      // What each did, in its result: the blur made purple between the bands, smudge and clone
      // put red where there was none.
      const count = (m, test) => {
        let n = 0;
        for (let yy = 0; yy < m.res.height; yy++)
          for (let xx = 0; xx < m.res.width; xx++) n += test(pixel(m.before, xx, yy), pixel(m.res, xx, yy));
        return n;
      };
      const purple = count(results.blur, (b, a) => !(b[0] > 120 && b[2] > 120 && b[1] < 100) && a[0] > 70 && a[2] > 70 && a[1] < 90);
      const redOut = count(results.smudge, (b, a) => b[1] > 150 && a[0] > 150 && a[1] < 120);
      const cloned = count(results.clone, (b, a) => b[1] > 150 && a[1] < 90 && (a[0] > 150 || a[2] > 150));
      console.log(`  blur made ${purple} px of the bands' mix, smudge carried red over ${redOut} px of white, clone put the bands over ${cloned} px of white`);
      check(purple > 150, `the blur mixed the bands over only ${purple} px`);
      check(redOut > 100, `the smudge carried red over only ${redOut} px`);
      check(cloned > 300, `the clone put the bands' colours over only ${cloned} px`);
    },
  },
];
