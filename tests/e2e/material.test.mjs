// Material channels from the panel (PROTOCOL.md §4.1 "Material"): with Colour off and Roughness
// and Metalness ticked, a drag paints only those: the colour on screen stays as it was, and the
// document's GLB export reads a metallic-roughness map that holds the painted values. A preset
// sets every channel at once, and the settings come back after a reload.
import { createDoc, openDoc, drag, settle, check, canvasBox, lineOnModel, shot, pageShot, waitReady, BASE } from './lib.mjs';

const setInput = (page, id, v) => page.locator('#' + id).evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);
const tick = (page, id, on) => page.locator('#' + id).evaluate((el, on) => { el.checked = on; el.dispatchEvent(new Event('input', { bubbles: true })); }, on);

function glbJson(buf) {
  const len = buf.readUInt32LE(12);
  return { json: JSON.parse(buf.subarray(20, 20 + len).toString('utf8')), bin: 20 + ((len + 3) & ~3) + 8 };
}

export const tests = [
  {
    name: 'material: a stroke of roughness and metalness alone leaves the colour and comes back in the export\'s map',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const pts = await lineOnModel(page);
      const before = await shot(page, 'material-0-before');
      await tick(page, 'ch-color', false);
      await tick(page, 'ch-rough', true);
      await tick(page, 'ch-metal', true);
      await setInput(page, 'rough', 10);
      await setInput(page, 'metal', 100);
      await setInput(page, 'size', 30);
      const seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts, { steps: 10 });
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 20000 });
      await settle(page);
      const after = await shot(page, 'material-1-after');
      let moved = 0;
      for (let i = 0; i < before.data.length; i += 4)
        moved += Math.abs(before.data[i] - after.data[i]) + Math.abs(before.data[i + 1] - after.data[i + 1]) + Math.abs(before.data[i + 2] - after.data[i + 2]) > 12;
      console.log(`  colour off: ${moved} of ${box.width * box.height} px changed colour`);
      check(moved < 40, `a stroke of material alone changed the colour of ${moved} px`);
      const r = await fetch(`${BASE}/api/documents/${encodeURIComponent(doc.id)}/export.glb`);
      check(r.ok, 'export failed: ' + r.status);
      const { json } = glbJson(Buffer.from(await r.arrayBuffer()));
      const pbr = json.materials[0].pbrMetallicRoughness;
      check(pbr.metallicRoughnessTexture !== undefined, 'the export has no metallic-roughness map: ' + JSON.stringify(json.materials[0]));
      check(pbr.metallicFactor === 1 && pbr.roughnessFactor === 1, 'the map is read with factors 1');
      // The settings survive a reload; a preset ticks every channel.
      await page.reload();
      await waitReady(page);
      check(!(await page.locator('#ch-color').isChecked()) && (await page.locator('#ch-rough').isChecked()), 'the material settings were not kept');
      await page.locator('#mat-preset').selectOption('rust');
      check(await page.locator('#ch-color').isChecked() && (await page.locator('#ch-metal').isChecked()), 'the preset did not tick the channels');
      check((await page.locator('#rough-out').textContent()) === '0.90', 'rust is rough');
      await pageShot(page, 'material-2-panel');
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
      await page.context().close();
    },
  },
  {
    name: 'material: the lit view shows painted metalness and emission where they were painted, and nowhere else',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id, { query: 'shading=lit' });
      const pts = await lineOnModel(page);
      const before = await shot(page, 'material-lit-0-before');
      await tick(page, 'ch-color', false);
      await tick(page, 'ch-metal', true);
      await tick(page, 'ch-rough', true);
      await tick(page, 'ch-emit', true);
      await setInput(page, 'metal', 100);
      await setInput(page, 'rough', 20);
      await page.locator('#emit').evaluate((el) => { el.value = '#20ff40'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      await setInput(page, 'emit-strength', 30);
      await setInput(page, 'size', 30);
      const seq = await page.evaluate(() => window.chameleon.seq);
      await drag(page, pts, { steps: 10 });
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 20000 });
      await settle(page);
      const after = await shot(page, 'material-lit-1-after');
      // Glowing green along the stroke; the rest as it was.
      let near = 0, green = 0, far = 0, moved = 0;
      const d = (x, y) => Math.min(...pts.slice(1).map((b, i) => {
        const a = pts[i], abx = b[0] - a[0], aby = b[1] - a[1];
        const t = Math.max(0, Math.min(1, ((x - a[0]) * abx + (y - a[1]) * aby) / (abx * abx + aby * aby)));
        return Math.hypot(x - a[0] - t * abx, y - a[1] - t * aby);
      }));
      for (let y = 0; y < after.height; y += 2)
        for (let x = 0; x < after.width; x += 2) {
          const i = 4 * (y * after.width + x), dist = d(x, y);
          const diff = Math.abs(before.data[i] - after.data[i]) + Math.abs(before.data[i + 1] - after.data[i + 1]) + Math.abs(before.data[i + 2] - after.data[i + 2]);
          if (dist < 8) { near++; green += after.data[i + 1] > after.data[i] + 40 && after.data[i + 1] > after.data[i + 2] + 40; }
          else if (dist > 30) { far++; moved += diff > 12; }
        }
      console.log(`  lit: ${green} of ${near} samples on the stroke glow green; ${moved} of ${far} away from it changed`);
      check(green > 0.8 * near, `the painted emission shows on only ${green} of ${near} samples`);
      check(moved < 0.002 * far, `${moved} samples away from the stroke changed`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
      await page.context().close();
    },
  },
];
