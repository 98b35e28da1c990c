// Refinement in the browser: a dot on a big face of a 12-face box halves that face where the dot
// is (PROTOCOL.md §9.9). The painter sees the dot and nothing else change; a second client that
// joins afterwards (snapshot: the base mesh and every refinement) and the painter after a
// reload show the same picture, pixel for pixel.
import { createDoc, openDoc, shot, pixel, hex, near, fmt, drag, settle, check, psnr } from './lib.mjs';

const RED = '#e02020';


export const tests = [
  {
    name: 'a dot on a big face refines it; a late joiner and a reload show the same',
    async run(browser) {
      const doc = await createDoc('gltf/Box-draco.glb');
      const page = await openDoc(browser, doc.id);
      const faces0 = await page.evaluate(() => window.chameleon.faces);
      await page.locator('#color').evaluate((el, c) => { el.value = c; el.dispatchEvent(new Event('input', { bubbles: true })); }, RED);
      await page.locator('#size').evaluate((el) => { el.value = '8'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      const box = await page.locator('#view').boundingBox();
      // A point on the model near the middle.
      let at = null;
      for (const [fx, fy] of [[0.5, 0.5], [0.45, 0.55], [0.55, 0.45], [0.5, 0.6]]) {
        const p = [Math.round(box.width * fx), Math.round(box.height * fy)];
        if (await page.evaluate(([x, y]) => window.chameleon.hit(x, y), p)) { at = p; break; }
      }
      check(at, 'no point of the box under the middle of the view');
      const before = await shot(page, 'refine-0-before');
      const seq0 = await page.evaluate(() => window.chameleon.seq);
      await drag(page, [at, [at[0] + 1, at[1]]]);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq0, { timeout: 20000 });
      await settle(page);
      const after = await shot(page, 'refine-1-dot');
      const faces1 = await page.evaluate(() => window.chameleon.faces);
      check(faces1 > faces0, `the box has ${faces1} faces after the dot (${faces0} before): no refinement`);
      const c = pixel(after, at[0], at[1]);
      check(near(c, hex(RED), 16), `the dot's centre is ${fmt(c)}, not ${RED}`);
      // Away from the dot nothing changed.
      let changed = 0;
      for (let y = 0; y < after.height; y++) for (let x = 0; x < after.width; x++) {
        if (Math.hypot(x - at[0], y - at[1]) < 14) continue;
        const i = 4 * (y * after.width + x);
        if (Math.max(...[0, 1, 2].map((k) => Math.abs(after.data[i + k] - before.data[i + k]))) > 10) changed++;
      }
      check(changed < 30, `${changed} pixels changed away from the dot`);
      // The painter reloads: same picture.
      await page.reload();
      await page.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 30000 });
      await page.addStyleTag({ content: '#brush-cursor, #hint, #labels, #toasts { display: none !important; }' });
      await settle(page);
      const reloaded = await shot(page, 'refine-2-reloaded');
      const p2 = psnr(after, reloaded);
      check(p2 >= 45, `after a reload the view is ${p2.toFixed(1)} dB from before`);
      check((await page.evaluate(() => window.chameleon.faces)) === faces1, 'the reloaded client has the refined faces');
      const errors = [...page.errors];
      // A second client joins once the painter has left (its cursor would be drawn over the model).
      await page.context().close();
      const late = await openDoc(browser, doc.id);
      const seen = await shot(late, 'refine-3-late-joiner');
      const p1 = psnr(after, seen);
      check(p1 >= 45, `the late joiner's view is ${p1.toFixed(1)} dB from the painter's`);
      check((await late.evaluate(() => window.chameleon.faces)) === faces1, 'the late joiner has the refined faces');
      check(errors.length === 0 && late.errors.length === 0, 'page errors: ' + [...errors, ...late.errors].join(' | '));
    },
  },
];
