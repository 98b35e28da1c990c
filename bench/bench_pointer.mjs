// How the client keeps up with the pen on big models (issue: ≤ 30 ms median, ≤ 60 ms p95 to handle
// a pointer move on a 97k-face model in software WebGL): drags over the model in headless Chromium,
// and for every pointer move the time it waited before being handled (its event's timestamp to
// the handler: frames drawn meanwhile count here) and the handler's own time; the time from one
// drawn frame to the next while dragging. Starts its own `chameleon serve`. Prints JSON, asserts
// nothing.
//   node bench/bench_pointer.mjs [--drags N] [--shading flat|soft|lit] [sample | MESH ...]
//        (default: the sample, armadillo-50k, stanford-bunny (69k), igea-tris (269k))
import os from 'node:os';
import { startServer } from './serve.mjs';

const args = process.argv.slice(2);
const opt = (name, dflt) => { const i = args.indexOf(name); if (i < 0) return dflt; const v = args[i + 1]; args.splice(i, 2); return v; };
const drags = Number(opt('--drags', 6));
const shading = opt('--shading', 'flat');
const files = (args.length ? args : ['sample', 'armadillo-50k.obj', 'stanford-bunny.obj', 'igea-tris.ply']).map((f) => (f === 'sample' ? null : f));

const { stop } = await startServer('pointer');
const { launch, createDoc, openDoc, canvasBox, settle } = await import('../tests/e2e/lib.mjs');
const summary = (a) => {
  const s = [...a].sort((x, y) => x - y), at = (p) => s[Math.min(s.length - 1, Math.max(0, Math.ceil(p * s.length) - 1))];
  return s.length ? { n: s.length, median: +at(0.5).toFixed(1), p95: +at(0.95).toFixed(1), max: +s[s.length - 1].toFixed(1) } : null;
};

const browser = await launch();
const results = [];
try {
  for (const file of files) {
    const id = file ? (await createDoc(file)).id : 'sample';
    const page = await openDoc(browser, id, { query: `shading=${shading}${shading === 'flat' ? '&flat=1' : ''}${process.env.POINTER_QUERY ? '&' + process.env.POINTER_QUERY : ''}` });
    const box = await canvasBox(page);
    const faces = await page.evaluate(() => window.chameleon.faces);
    await page.evaluate(() => {
      const a = window.chameleon;
      a.perf = { on: false, handle: [], wait: [], frames: [] };
      let last = 0;
      const tick = (t) => { if (a.perf.on && a.input.drag) { if (last) a.perf.frames.push(t - last); last = t; } else last = 0; requestAnimationFrame(tick); };
      requestAnimationFrame(tick);
    });
    let seed = 7;
    const rnd = () => { seed = (seed * 1103515245 + 12345) & 0x7fffffff; return seed / 0x7fffffff; };
    let done = 0;
    for (let i = 0; i < 4 * drags && done < drags; i++) {
      const x = box.width * (0.35 + 0.2 * rnd()), y = box.height * (0.35 + 0.3 * rnd());
      if (!(await page.evaluate(([a, b]) => window.chameleon.hit(a, b) && window.chameleon.hit(a + 120, b + 20), [x, y]))) continue;
      await page.mouse.move(box.x + x, box.y + y);
      await page.evaluate(() => { window.chameleon.perf.on = true; });
      await page.mouse.down();
      // A quick flick: 60 moves over 120 px, as fast as the page takes them.
      for (let k = 1; k <= 60; k++) await page.mouse.move(box.x + x + 2 * k, box.y + y + k / 3);
      await page.mouse.up();
      await page.evaluate(() => { window.chameleon.perf.on = false; });
      await settle(page);
      done++;
    }
    const perf = await page.evaluate(() => window.chameleon.perf);
    results.push({ mesh: file || 'sample (bunny-npm-lowres)', faces, drags: done, shading,
                   move_wait_ms: summary(perf.wait), move_handle_ms: summary(perf.handle), frame_ms: summary(perf.frames) });
    await page.context().close();
  }
} finally {
  await browser.close();
  stop();
}
console.log(JSON.stringify({ bench: 'pointer', what: 'pointer moves while dragging, headless Chromium, software WebGL', cpus: os.cpus().length, results }, null, 2));
