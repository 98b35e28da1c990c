// The latency budget of a short drag in the browser client: from pointerup to the server's result
// on screen (the frame that first shows the delta), median and p95 over 15 strokes, on the sample
// and on armadillo-50k, in headless Chromium (software WebGL). Starts its own `chameleon serve`
// on a free port with a fresh data folder. Prints JSON; asserts nothing (the goal, README: a
// median of 100 ms or less on the sample). The e2e suite checks what this measures arrives
// (tests/e2e/progress.test.mjs), not how fast.
//   node bench/bench_latency.mjs [--strokes N]
// Environment: CHAMELEON_BIN (default build/chameleon), CHAMELEON_MESH_DIR (../shared/meshes),
// CHROMIUM (/usr/bin/chromium); LAT_DEBUG=1 prints each stroke's delta / decoded / shown times.
import os from 'node:os';
import { startServer } from './serve.mjs';

const arg = (name, dflt) => { const i = process.argv.indexOf(name); return i > 0 ? process.argv[i + 1] : dflt; };
const strokes = Number(arg('--strokes', 15));

const { stop } = await startServer('latency');
const { launch, createDoc, openDoc, canvasBox, settle } = await import('../tests/e2e/lib.mjs');

const median = (a) => { const s = [...a].sort((x, y) => x - y); return s[Math.floor((s.length - 1) / 2)]; };
const pct = (a, p) => { const s = [...a].sort((x, y) => x - y); return s[Math.min(s.length - 1, Math.ceil(p * s.length) - 1)]; };

const browser = await launch();
const results = [];
try {
  for (const [label, file] of [['sample', null], ['armadillo-50k', 'armadillo-50k.obj']]) {
    const id = file ? (await createDoc(file)).id : 'sample';
    const page = await openDoc(browser, id);
    const box = await canvasBox(page);
    const ms = [];
    let skipped = 0;
    let seed = 3;
    const rnd = () => { seed = (seed * 1103515245 + 12345) & 0x7fffffff; return seed / 0x7fffffff; };
    for (let i = 0; i < 2 * strokes && ms.length < strokes; i++) {
      const x = box.width * (0.35 + 0.3 * rnd()), y = box.height * (0.35 + 0.3 * rnd());
      if (!(await page.evaluate(([a, b]) => window.chameleon.hit(a, b) && window.chameleon.hit(a + 40, b), [x, y]))) continue;
      const seq = await page.evaluate(() => window.chameleon.seq);
      await page.evaluate(() => { window.__up = 0; document.getElementById('view').addEventListener('pointerup', () => { window.__up = performance.now(); }, { once: true }); });
      await page.mouse.move(box.x + x, box.y + y);
      await page.mouse.down();
      await page.mouse.move(box.x + x + 40, box.y + y + 10, { steps: 5 });
      await page.mouse.up();
      // The drag's last piece answered and drawn. On a loaded machine the whole drag may be
      // answered and drawn before the pointerup is handled, and then no later frame comes: such
      // a sample has no pointerup-to-result time and is counted as skipped.
      const landed = await page.waitForFunction((s) => { const a = window.chameleon; return a.pending === 0 && a.seq > s && a.shownSeq === a.seq && a.shownAt > window.__up; }, seq, { timeout: 5000 })
        .then(() => true, () => false);
      if (!landed) { skipped++; await settle(page); continue; }
      ms.push(await page.evaluate(() => window.chameleon.shownAt - window.__up));
      if (process.env.LAT_DEBUG) console.error(await page.evaluate(() => { const a = window.chameleon; return [a.deltaAt - window.__up, a.decodedAt - window.__up, a.shownAt - window.__up].map((v) => v.toFixed(0)).join(' ') + ' ' + JSON.stringify(a.lastDelta); }));
      await settle(page);
    }
    results.push({ mesh: label, strokes: ms.length, skipped, median_ms: ms.length ? +median(ms).toFixed(1) : null,
                   p95_ms: ms.length ? +pct(ms, 0.95).toFixed(1) : null, samples_ms: ms.map((v) => +v.toFixed(1)) });
    await page.context().close();
  }
} finally {
  await browser.close();
  stop();
}
console.log(JSON.stringify({ bench: 'latency', what: 'pointerup to the result on screen, headless Chromium, software WebGL', cpus: os.cpus().length, results }, null, 2));
