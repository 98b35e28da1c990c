// The painter's smaller tools: Shift+click draws a straight line from where the last stroke
// ended; a hex field and the recent colours; the export's atlas size; deleting a document from
// the list (not the sample); the shortcut sheet on "?"; the eraser (a brush and a fill mode) on a
// textured model; pen pressure along a stroke; a fill beside a soft stroke (its tolerance); smoothing.
import fs from 'node:fs';
import pngjs from 'pngjs';
import { createDoc, openDoc, shot, pixel, hex, near, fmt, drag, settle, check, canvasBox, along, lineOnModel, distToPolyline } from './lib.mjs';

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
      // Ray casts go through a BVH (three-mesh-bvh): the face under each point is brute force's.
      const rays = await page.evaluate(([w, h]) => {
        let same = 0, hits = 0;
        for (let i = 0; i < 400; i++) {
          const x = w * (0.2 + 0.6 * (i % 20) / 20), y = h * (0.2 + 0.6 * Math.floor(i / 20) / 20);
          const f = window.chameleon.hitFace(x, y);
          same += f === window.chameleon.hitFace(x, y, true);
          hits += f >= 0;
        }
        return { same, hits };
      }, [box.width, box.height]);
      console.log(`  ray casts: ${rays.same} / 400 hit the same face as brute force (${rays.hits} on the model)`);
      check(rays.same === 400 && rays.hits > 50, `the BVH ray casts differ from brute force: ${rays.same} / 400 agree`);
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
      // The eye dropper: the paint colour, or the colour as seen (lit: the material's light on it).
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
      await page.locator('#shading').selectOption('lit');
      await settle(page);
      const shaded = await shot(page, 'tools-shaded');
      await page.locator('#hex').fill('#888888');
      await picked();
      const seen = await page.locator('#color').inputValue();
      const shown = pixel(shaded, b[0], b[1]);
      console.log(`  eye dropper: paint colour ${painted}, as seen (lit) ${seen}, on screen ${fmt(shown)}`);
      check(near(hex(seen), shown, 6), `"as seen" picked ${seen}, the screen shows ${fmt(shown)}`);
      await page.locator('#pick-mode').selectOption('paint');
      // It hands back the tool it was picked up from.
      await page.locator('.tool[data-tool="fill"]').click();
      await page.locator('#hex').fill('#888888');
      await picked();
      const back = await page.evaluate(() => window.chameleon.input.tool);
      check(back === 'fill', `after picking, the tool in hand is ${back}, not the fill it was picked up from`);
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
      // The menu tells each size's atlas before exporting: the sizes the exports got.
      await page.locator('#btn-export').click();
      await page.waitForFunction(() => [...document.querySelectorAll('#export-size option')].every((o) => o.textContent.includes('→')), null, { timeout: 20000 });
      const labels = await page.locator('#export-size option').allTextContents();
      console.log(`  export menu: ${labels.join(' | ')}`);
      for (const [size, i] of [['512', 0], ['16384', 4]]) {
        const m = /→ (\d+) × (\d+)/.exec(labels[i]);
        check(m && Number(m[1]) === sides[size], `the menu says "${labels[i]}", the export's atlas is ${sides[size]} wide`);
      }
      await page.locator('#btn-export').click();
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
  {
    name: 'smoothing (a pulled string) paints a shaky drag as a smooth line, the string length behind the pointer',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      await page.locator('#shading').selectOption('flat');
      const box = await canvasBox(page);
      // A zigzag 12 px either side of a line across the body, 20 px per tooth.
      const y0 = Math.round(box.height * 0.62), x0 = Math.round(box.width * 0.5) - 100;
      const zig = [];
      for (let k = 0; k <= 10; k++) zig.push([x0 + 20 * k, y0 + (k % 2 ? 12 : -12)]);
      check(await page.evaluate((ps) => ps.every(([x, y]) => window.chameleon.hit(x, y) && window.chameleon.hit(x, y + 12) && window.chameleon.hit(x, y - 12)), zig),
            'the zigzag is not on the model');
      await page.locator('#hex').fill('#2040d0');
      await setInput(page, 'size', 6);
      await setInput(page, 'smoothing', 40);
      check((await page.locator('#smoothing-out').textContent()) === '40 px', 'the smoothing slider does not say its value');
      const seq = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.move(box.x + zig[0][0], box.y + zig[0][1]);
      await page.mouse.down();
      let stringShown = false;
      for (let i = 1; i < zig.length; i++) {
        await page.mouse.move(box.x + zig[i][0], box.y + zig[i][1], { steps: 8 });
        if (i === 5) stringShown = await page.locator('#lazy-string').isVisible();
      }
      await page.mouse.up();
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 20000 });
      await settle(page);
      const img = await shot(page, 'smoothing');
      check(stringShown, 'no string is drawn from the brush to the pointer while painting');
      const blue = (x, y) => near(pixel(img, x, y), hex('#2040d0'), 40);
      // The teeth's tips (12 px off the line) stay unpainted; the line between them is painted,
      // up to about the string's length before the drag's end.
      const tips = zig.slice(2, -2).filter(([x, y]) => blue(x, y)).length;
      let onLine = 0, n = 0, tail = 0;
      for (let x = x0 + 40; x <= x0 + 140; x += 4) {
        n++;
        let any = false;
        for (let dy = -5; dy <= 5; dy++) any = any || blue(x, y0 + dy);
        onLine += any;
      }
      for (let x = x0 + 185; x <= x0 + 200; x++) for (let dy = -14; dy <= 14; dy++) tail += blue(x, y0 + dy);
      console.log(`  smoothing 40 px: ${tips} of ${zig.length - 4} zigzag tips painted, the middle line painted at ${onLine} of ${n} samples, ${tail} px painted in the last 15 px of the drag`);
      check(tips === 0, `${tips} tips of the shaky drag were painted (the brush did not smooth it)`);
      check(onLine >= n - 1, `the smoothed line is missing at ${n - onLine} of ${n} samples`);
      check(tail === 0, `the brush reached the pointer at the drag's end (${tail} px painted there)`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'a fill beside a soft stroke takes its soft edge (no halo of the old colour), at the tolerance set',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      await page.locator('#shading').selectOption('flat');
      const pts = await lineOnModel(page);
      await page.locator('#hex').fill('#e01010');
      await setInput(page, 'size', 30);
      await setInput(page, 'hardness', 3);
      let seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts, { steps: 10 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const before = await shot(page, 'fill-soft-0-stroke');
      // Beside the stroke on the white, 40 px above its middle.
      const box = await canvasBox(page);
      const at = [Math.round((pts[1][0] + pts[2][0]) / 2), Math.round((pts[1][1] + pts[2][1]) / 2) - 40];
      check(await page.evaluate(([x, y]) => window.chameleon.hit(x, y), at), `(${at}) is not on the model`);
      check(near(pixel(before, at[0], at[1]), hex('#ffffff'), 12), `(${at}) is not white: ${fmt(pixel(before, at[0], at[1]))}`);
      await page.locator('#hex').fill('#1030e0');
      await setInput(page, 'tolerance', 20);
      check((await page.locator('#tolerance-out').textContent()) === '20', 'the tolerance slider does not say its value');
      await page.locator('.tool[data-tool="fill"]').click();
      seq = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.click(box.x + at[0] + 0.5, box.y + at[1] + 0.5);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const after = await shot(page, 'fill-soft-1-filled');
      // The stroke's fade: pixels it changed from the white. After the fill each is a mix of red
      // and blue (green, 255 in the white, stays low), and the stroke's core is still red.
      let fade = 0, halo = 0, core = 0, red = 0;
      for (let y = 0; y < before.height; y++)
        for (let x = 0; x < before.width; x++) {
          const d = distToPolyline(x + 0.5, y + 0.5, pts);
          if (d > 16) continue;
          const b = pixel(before, x, y), a = pixel(after, x, y);
          if (d < 3) { core++; red += a[0] >= 150 && a[1] <= 60 && a[2] <= 120; }
          if (b[1] > 245 || b[1] < 8 || b[0] < 200) continue;
          fade++;
          halo += a[1] > 72;   // red #e01010 and blue #1030e0 have green 16 and 48; the white 255
        }
      console.log(`  fill beside a soft stroke: ${halo} of ${fade} pixels of its fade keep the old white; core ${red} / ${core} still red`);
      check(fade > 500, `the soft stroke's fade covers only ${fade} pixels`);
      check(halo <= fade / 100, `${halo} of ${fade} pixels of the soft edge keep the old colour (a halo)`);
      check(red >= core * 0.97, `the fill changed the stroke's core: ${red} of ${core} pixels still red`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'the eraser brings the imported texture back (as a brush, then as a fill); one undo each',
    async run(browser) {
      const doc = await createDoc('gltf/DamagedHelmet.glb');
      const page = await openDoc(browser, doc.id);
      // Across the dome (the helmet's largest surface from the default view).
      const box0 = await canvasBox(page);
      const pts = await lineOnModel(page, { y: Math.round(box0.height * 0.4), half: 60 });
      const before = await shot(page, 'eraser-0-textured');
      await page.locator('#hex').fill('#e01010');
      await setInput(page, 'size', 16);
      let seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts, { steps: 8 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const painted = await shot(page, 'eraser-1-painted');
      // Pixels the stroke changed, and of them those well inside a wider eraser's path.
      const under = [];
      for (let y = 0; y < before.height; y++)
        for (let x = 0; x < before.width; x++) {
          const a = pixel(before, x, y), b = pixel(painted, x, y);
          if (!near(a, b, 24) && distToPolyline(x + 0.5, y + 0.5, pts) < 8) under.push([x, y]);
        }
      check(under.length > 300, `the stroke changed only ${under.length} pixels`);
      // PSNR (dB) of img against the textured model over the given pixels.
      const psnrOver = (img, pixels) => {
        let se = 0;
        for (const [x, y] of pixels) { const a = pixel(before, x, y), b = pixel(img, x, y); for (let k = 0; k < 3; k++) se += (a[k] - b[k]) ** 2; }
        return se === 0 ? 99 : 10 * Math.log10(255 * 255 * 3 * pixels.length / se);
      };
      await page.keyboard.press('x');
      check(await page.locator('.tool[data-tool="eraser"]').evaluate((b) => b.classList.contains('active')), 'X does not pick the eraser');
      await setInput(page, 'size', 30);
      seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts, { steps: 8 });
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const erased = await shot(page, 'eraser-2-erased');
      const db = psnrOver(erased, under);
      console.log(`  eraser: ${under.length} painted pixels come back at ${db.toFixed(1)} dB against the imported texture`);
      check(db >= 35, `the eraser brings the texture back at ${db.toFixed(1)} dB`);
      // One undo: the paint is back.
      seq = await page.evaluate(() => window.chameleon.seq);
      await page.keyboard.press('Control+z');
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const undone = await shot(page, 'eraser-3-undone');
      const redBack = under.filter(([x, y]) => near(pixel(undone, x, y), pixel(painted, x, y), 8)).length;
      check(redBack >= under.length * 0.98, `undo of the eraser brought back ${redBack} of ${under.length} painted pixels`);
      // The fill in its eraser mode, clicked on the paint: the painted region comes back.
      await page.locator('#fill-mode').selectOption('erase');
      await page.keyboard.press('f');
      // The fill takes the clicked colour's texels: the stroke's solid core, not its soft rim.
      const core = under.filter(([x, y]) => distToPolyline(x + 0.5, y + 0.5, pts) < 5 && near(pixel(painted, x, y), hex('#e01010'), 40));
      check(core.length > 100, `only ${core.length} pixels of the stroke's core are red`);
      const mid = core[Math.floor(core.length / 2)];
      seq = await page.evaluate(() => window.chameleon.seq);
      const box = await canvasBox(page);
      await page.mouse.click(box.x + mid[0] + 0.5, box.y + mid[1] + 0.5);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const filled = await shot(page, 'eraser-4-fill');
      // A fill stops at boundary edges (the dome's panel lines): the clicked panel's part of the
      // stroke is what it takes.
      const cleared = core.filter(([x, y]) => !near(pixel(filled, x, y), hex('#e01010'), 60));
      const fdb = psnrOver(filled, cleared);
      console.log(`  eraser fill: ${cleared.length} of ${core.length} pixels of the stroke's core cleared, back at ${fdb.toFixed(1)} dB`);
      check(cleared.length >= core.length * 0.3 && fdb >= 35, `the eraser fill brings the texture back at ${fdb.toFixed(1)} dB over ${cleared.length} of ${core.length} pixels`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    name: 'pen pressure narrows the stroke where the pen is light, in the feedback and in the result',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const y = Math.round(box.height * 0.62);
      const x0 = Math.round(box.width * 0.5 - 60), x1 = Math.round(box.width * 0.5 + 60);
      for (let x = x0; x <= x1; x += 6) check(await page.evaluate(([a, b]) => window.chameleon.hit(a, b), [x, y]), `(${x}, ${y}) is not on the model`);
      await page.locator('#hex').fill('#1030d0');
      await setInput(page, 'size', 24);
      await page.locator('#pressure').selectOption('size');
      // A pen drag from full pressure down to 0.2 (Playwright's mouse has no pressure: pen events).
      const pen = (type, x, p) => page.evaluate(([type, x, y, p, bx, by]) => {
        const c = document.getElementById('view');
        c.dispatchEvent(new PointerEvent(type, { pointerId: 7, pointerType: 'pen', isPrimary: true, pressure: p, button: type === 'pointermove' ? -1 : 0,
          buttons: type === 'pointerup' ? 0 : 1, clientX: bx + x, clientY: by + y, bubbles: true, cancelable: true, composed: true }));
      }, [type, x, y, p, box.x, box.y]);
      await page.evaluate(() => { window.chameleon.holdStrokes = true; });
      const seq = await page.evaluate(() => window.chameleon.seq);
      await pen('pointerdown', x0, 1);
      for (let i = 1; i <= 30; i++) await pen('pointermove', x0 + (x1 - x0) * i / 30, 1 - 0.8 * i / 30);
      await page.evaluate(() => new Promise((r) => { window.chameleon.renderNow(); requestAnimationFrame(() => requestAnimationFrame(r)); }));
      const feedback = await shot(page, 'pressure-0-feedback');
      await page.evaluate(() => { window.chameleon.holdStrokes = false; });
      await pen('pointerup', x1, 0.2);
      await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
      await settle(page);
      const result = await shot(page, 'pressure-1-result');
      const width = (img, x) => {
        let n = 0;
        for (let dy = -20; dy <= 20; dy++) n += near(pixel(img, x, y + dy), hex('#1030d0'), 60) ? 1 : 0;
        return n;
      };
      const xa = Math.round(x0 + (x1 - x0) * 0.2), xb = Math.round(x0 + (x1 - x0) * 0.8);
      const fa = width(feedback, xa), fb = width(feedback, xb), ra = width(result, xa), rb = width(result, xb);
      console.log(`  pressure: painted width ${ra} px at pressure 0.84, ${rb} px at 0.36 (feedback ${fa}, ${fb})`);
      // Radius 12 px at pressure 1: widths about 20 and 9 px.
      check(ra >= 16 && rb <= 12 && rb >= 5, `the result is ${ra} px then ${rb} px wide`);
      check(Math.abs(fa - ra) <= 2 && Math.abs(fb - rb) <= 2, `the feedback (${fa}, ${fb} px) differs from the result (${ra}, ${rb} px)`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
  {
    // The eraser at the brush's size along the brush's path takes the stroke away whole, its
    // anti-aliased rim included: no faint ghost of it is left (which a fill would then stop at).
    name: 'the eraser at the same size leaves no ghost of the stroke\'s rim',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const pts = await lineOnModel(page);
      const before = await shot(page, 'ghost-0-before');
      await page.locator('#color').evaluate((el) => { el.value = '#202020'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      await page.locator('#size').evaluate((el) => { el.value = '14'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      for (const key of ['b', 'x']) {
        await page.keyboard.press(key);
        const s = await page.evaluate(() => window.chameleon.seq);
        await drag(page, pts);
        await page.waitForFunction((x) => window.chameleon.seq > x && window.chameleon.pending === 0, s, { timeout: 20000 });
        await settle(page);
      }
      const after = await shot(page, 'ghost-1-erased');
      // Every pixel within 12 px of the line (the stroke and its rim), against the view before.
      let worst = 0, n = 0;
      for (const [x, y] of along(pts, 2, 0)) {
        for (let dy = -12; dy <= 12; dy += 2) for (let dx = -12; dx <= 12; dx += 2) {
          const a = pixel(before, x + dx, y + dy), b = pixel(after, x + dx, y + dy);
          n++;
          worst = Math.max(worst, ...[0, 1, 2].map((k) => Math.abs(a[k] - b[k])));
        }
      }
      console.log(`  erased at the same size: ${n} samples around the stroke, the largest difference from before ${worst} levels`);
      check(worst <= 4, `a ghost of the erased stroke is left: ${worst} levels from the model before it`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
