// The painter's smaller tools: Shift+click draws a straight line from where the last stroke
// ended; a hex field and the recent colours; the export's atlas size; deleting a document from
// the list (not the sample); the shortcut sheet on "?".
import fs from 'node:fs';
import pngjs from 'pngjs';
import { createDoc, openDoc, shot, pixel, hex, near, fmt, drag, settle, check, canvasBox, along } from './lib.mjs';

const setInput = (page, id, v) => page.locator('#' + id).evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);

export const tests = [
  {
    name: 'Shift+click draws a straight line from the last stroke; hex field and recent colours',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const a = [Math.round(box.width * 0.5), Math.round(box.height * 0.6)], b = [a[0] + 30, a[1] + 4], c = [a[0] + 110, a[1] - 50];
      for (const p of [a, b, c]) check(await page.evaluate(([x, y]) => window.chameleon.hit(x, y), p), `(${p}) is not on the model`);
      // The hex field sets the colour.
      await page.locator('#hex').fill('#2050e0');
      check((await page.locator('#color').inputValue()) === '#2050e0', 'the hex field did not set the colour');
      await setInput(page, 'size', 8);
      let seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, [a, b], { steps: 6 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      seq = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.down('Shift');
      await page.mouse.click(box.x + c[0], box.y + c[1]);
      await page.keyboard.up('Shift');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const img = await shot(page, 'tools-straight');
      const line = along([b, c], 4, 6);
      const bad = line.filter(([x, y]) => !near(pixel(img, x, y), hex('#2050e0'), 20));
      console.log(`  straight line: ${line.length - bad.length} / ${line.length} samples painted between the stroke's end and the click`);
      check(bad.length <= 1, `the straight line is missing at ${bad.length} of ${line.length} points, e.g. ${bad.slice(0, 3).map(([x, y]) => fmt(pixel(img, x, y))).join(' ')}`);
      // Recent colours: the one used is first; clicking it picks it again.
      await setInput(page, 'color', '#10c060');
      const first = await page.locator('#recent button').first().getAttribute('title');
      check(first === '#2050e0', `the first recent colour is ${first}`);
      await page.locator('#recent button').first().click();
      check((await page.locator('#color').inputValue()) === '#2050e0', 'a recent colour did not pick');
      // The eye dropper: the paint colour, or the colour as seen (shaded: darker at the rim).
      const picked = async () => {
        await page.locator('.tool[data-tool="dropper"]').click();
        await page.mouse.click(box.x + b[0], box.y + b[1]);
        await page.waitForFunction(() => document.getElementById('color').value !== '#888888', null, { timeout: 10000 });
      };
      await page.locator('#hex').fill('#888888');
      await picked();
      const painted = await page.locator('#color').inputValue();
      check(painted === '#2050e0', `the dropper picked ${painted}, not the paint colour #2050e0`);
      await page.locator('#pick-mode').selectOption('seen');
      await page.locator('#shade').check();
      await settle(page);
      const shaded = await shot(page, 'tools-shaded');
      await page.locator('#hex').fill('#888888');
      await picked();
      const seen = await page.locator('#color').inputValue();
      const shown = pixel(shaded, b[0], b[1]);
      console.log(`  eye dropper: paint colour ${painted}, as seen (shaded) ${seen}, on screen ${fmt(shown)}`);
      check(near(hex(seen), shown, 6), `"as seen" picked ${seen}, the screen shows ${fmt(shown)}`);
      await page.locator('#pick-mode').selectOption('paint');
      // The shortcut sheet.
      await page.keyboard.press('?');
      check(await page.locator('#keys').isVisible(), '"?" does not show the shortcuts');
      await page.keyboard.press('Escape');
      check(!(await page.locator('#keys').isVisible()), 'Escape does not close the shortcuts');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'export at a chosen atlas size; delete a document from the list',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, [[box.width * 0.45, box.height * 0.6], [box.width * 0.6, box.height * 0.62]], { steps: 6 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      const sides = {};
      for (const size of ['512', '16384']) {
        await page.locator('#btn-export').click();
        await page.locator('#export-size').selectOption(size);
        const dl = page.waitForEvent('download');
        await page.locator('#btn-export-glb').click();
        const file = await (await dl).path();
        const glb = fs.readFileSync(file);
        const jlen = glb.readUInt32LE(12), j = JSON.parse(glb.subarray(20, 20 + jlen).toString());
        const bv = j.bufferViews[j.images[0].bufferView];
        const png = glb.subarray(20 + jlen + 8 + (bv.byteOffset || 0), 20 + jlen + 8 + (bv.byteOffset || 0) + bv.byteLength);
        sides[size] = pngjs.PNG.sync.read(png).width;
      }
      console.log(`  atlas side: ${sides['512']} at 512, ${sides['16384']} as painted`);
      check(sides['512'] <= 512, `an export at 512 has a ${sides['512']}-texel atlas`);
      // Delete: the document goes from the list and from the server; the sample has no delete.
      page.on('dialog', (d) => d.accept());
      await page.locator('#btn-docs').click();
      const item = page.locator('#docs-list .menu-item', { hasText: 'bunny-npm-lowres' }).first();
      await item.locator('.del').click();
      await page.waitForFunction(async (id) => (await fetch(`/api/documents/${id}`)).status === 404, doc.id, { timeout: 10000 });
      const sampleDel = await page.evaluate(() => [...document.querySelectorAll('#docs-list .menu-item')].some((b) => b.textContent.includes('sample') && b.querySelector('.del')));
      check(!sampleDel, 'the sample offers a delete');
    },
  },
];
