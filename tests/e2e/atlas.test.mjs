// A small client atlas (?atlas=256) fills up many times over a session: the live view must stay
// what a fresh load of the document shows (no scrambled triangles, no black blocks).
import { createDoc, openDoc, shot, drag, settle, check, psnr, canvasBox } from './lib.mjs';


export const tests = [
  {
    name: 'sixty strokes with a small atlas: the live view equals a fresh load',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id, { query: 'flat=1&atlas=256' });
      const box = await page.locator('#view').boundingBox();
      let seed = 7;
      const rnd = () => { seed = (seed * 1103515245 + 12345) & 0x7fffffff; return seed / 0x7fffffff; };
      let painted = 0;
      for (let i = 0; i < 60; i++) {
        const x = box.width * (0.3 + 0.4 * rnd()), y = box.height * (0.3 + 0.4 * rnd());
        if (!(await page.evaluate(([a, b]) => window.chameleon.hit(a, b), [x, y]))) continue;
        const colour = '#' + [rnd(), rnd(), rnd()].map((v) => Math.floor(40 + 200 * v).toString(16).padStart(2, '0')).join('');
        await page.locator('#color').evaluate((el, c) => { el.value = c; el.dispatchEvent(new Event('input', { bubbles: true })); }, colour);
        await page.locator('#size').evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, 6 + Math.floor(20 * rnd()));
        const seq = await page.evaluate(() => window.chameleon.seq);
        await drag(page, [[x, y], [x + 60 * (rnd() - 0.5), y + 60 * (rnd() - 0.5)], [x + 80 * (rnd() - 0.5), y + 80 * (rnd() - 0.5)]], { steps: 3 });
        await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 }).catch(() => {});
        painted++;
      }
      await settle(page);
      check(painted >= 40, `only ${painted} strokes landed on the model`);
      const stats = await page.evaluate(() => window.chameleon.atlasStats());
      const live = await shot(page, 'atlas-0-live');
      const errors = [...page.errors];
      await page.context().close();   // its cursor would show on the fresh page
      const fresh = await openDoc(browser, doc.id, { query: 'flat=1&atlas=256' });
      const again = await shot(fresh, 'atlas-1-fresh');
      const p = psnr(live, again);
      check(p >= 45, `after ${painted} strokes the live view is ${p.toFixed(1)} dB from a fresh load (atlas ${stats.layers} x ${stats.size}², ${stats.patches} patches)`);
      check(errors.length === 0 && fresh.errors.length === 0, 'page errors: ' + [...errors, ...fresh.errors].join(' | '));
    },
  },
  {
    name: 'zoomed far out, a detailed texture does not shimmer as the model turns',
    async run(browser) {
      const doc = await createDoc('gltf/DamagedHelmet.glb');
      const page = await openDoc(browser, doc.id);
      const box = await canvasBox(page);
      const cx = Math.round(box.width / 2), cy = Math.round(box.height / 2);
      // PSNR over the middle, where the zoomed-out model is.
      const crop = (img) => {
        const w = 200, out = { width: w, height: w, data: new Uint8Array(4 * w * w) };
        for (let y = 0; y < w; y++) for (let x = 0; x < w; x++)
          for (let k = 0; k < 4; k++) out.data[4 * (y * w + x) + k] = img.data[4 * ((cy - w / 2 + y) * img.width + cx - w / 2 + x) + k];
        return out;
      };
      // Two frames a small turn apart, with the footprint sampling on and off.
      const pair = async (on) => {
        await page.evaluate((v) => window.chameleon.setMinify(v), on);
        await page.evaluate(() => window.chameleon.preset('front'));
        await page.mouse.move(box.x + cx, box.y + cy);
        for (let i = 0; i < 4; i++) await page.mouse.wheel(0, 240);
        await settle(page);
        const a = await shot(page, `shimmer-${on ? 'on' : 'off'}-0`);
        await page.evaluate(() => window.chameleon.turn(0.5, 0));
        await settle(page);
        const b = await shot(page, `shimmer-${on ? 'on' : 'off'}-1`);
        return psnr(crop(a), crop(b));
      };
      const off = await pair(false), on = await pair(true);
      console.log(`  a half-pixel turn, zoomed far out: frames ${on.toFixed(1)} dB apart with footprint sampling, ${off.toFixed(1)} dB with one tap`);
      check(on >= off + 1, `footprint sampling does not steady the zoomed-out texture (${on.toFixed(1)} dB against ${off.toFixed(1)} dB)`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
