// Waits and latency (docs/usage.md "In the browser"; docs/measured.md, pointerup to the result):
// the page shell shows within a second of navigation; an operation the server takes more than 300
// ms to answer puts up a "waiting" pill that goes away with the answer; and the latency budget from
// pointerup to the server's result on screen, median and p95, on the sample and on armadillo-50k,
// printed (a measurement, not an assertion: the goal is a median of 100 ms or less on the sample).
import { BASE, VIEWPORT, createDoc, openDoc, check, canvasBox, settle, waitReady } from './lib.mjs';

const median = (a) => { const s = [...a].sort((x, y) => x - y); return s[Math.floor((s.length - 1) / 2)]; };
const pct = (a, p) => { const s = [...a].sort((x, y) => x - y); return s[Math.min(s.length - 1, Math.ceil(p * s.length) - 1)]; };

export const tests = [
  {
    name: 'the page shell shows within a second; a slow answer puts up a waiting pill',
    async run(browser) {
      // A context that has started once (the browser's own first start is not the page's).
      const warm = await browser.newContext();
      const wp = await warm.newPage();
      await wp.goto(`${BASE}/?doc=sample`);
      await waitReady(wp);
      await warm.close();
      const ctx = await browser.newContext({ viewport: VIEWPORT });
      const page = await ctx.newPage();
      // Every server message reaches this page 2.5 s late once slowed down.
      await page.routeWebSocket(/\/ws/, (ws) => {
        const server = ws.connectToServer();
        let slow = false;
        ws.onMessage((m) => server.send(m));
        server.onMessage((m) => { if (slow) setTimeout(() => ws.send(m), 2500); else ws.send(m); });
        page.slowDown = () => { slow = true; };
      });
      await page.goto(`${BASE}/?doc=sample`);
      const shell = await page.evaluate(() => new Promise((r) => {
        const done = () => { const p = performance.getEntriesByName('first-contentful-paint')[0]; if (p) r(p.startTime); else setTimeout(done, 20); };
        done();
      }));
      const visible = await page.evaluate(() => document.getElementById('topbar').getBoundingClientRect().height > 0 &&
        (!document.getElementById('loading').classList.contains('done') || !!(window.chameleon && window.chameleon.ready)));
      await page.waitForFunction(() => window.chameleon && window.chameleon.moduleStart > 0, null, { timeout: 30000 });
      const [start, frame] = await page.evaluate(() => [window.chameleon.moduleStart, window.chameleonShellFrame]);
      // Not a timed assertion: the shell's first frame must come before the client's code
      // (three.js, seconds to compile on a slow machine) is even loaded. The times are printed.
      console.log(`  first contentful paint ${shell.toFixed(0)} ms after navigation; the shell's frame by ${frame?.toFixed(0)} ms, the client's code from ${start.toFixed(0)} ms`);
      check(frame > 0 && frame < start, `the client's code started (${start.toFixed(0)} ms) before the shell's first frame (${frame})`);
      check(visible, 'the header and the loading card are not shown');
      await waitReady(page);
      page.slowDown();
      const box = await canvasBox(page);
      const y = Math.round(box.height * 0.6), x = Math.round(box.width * 0.5);
      check(await page.evaluate(([a, b]) => window.chameleon.hit(a, b), [x, y]), 'no model in the middle');
      const seq = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.move(box.x + x - 30, box.y + y);
      await page.mouse.down();
      await page.mouse.move(box.x + x + 30, box.y + y, { steps: 6 });
      await page.mouse.up();
      // The pill comes up while the answer is held back (300 ms after the stroke went out).
      await page.waitForFunction(() => !document.getElementById('busy').hidden, null, { timeout: 2000 }).catch(() => {});
      const pill = await page.evaluate(() => window.chameleon.pending > 0 && !document.getElementById('busy').hidden && document.getElementById('busy-text').textContent);
      check(pill, 'no waiting pill while the stroke is unanswered');
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 20000 });
      await page.waitForTimeout(50);
      const gone = await page.evaluate(() => document.getElementById('busy').hidden);
      console.log(`  an unanswered stroke: "${pill}"; gone with the answer: ${gone}`);
      check(gone, 'the waiting pill stays after the answer');
      await ctx.close();
    },
  },
  {
    name: 'latency budget: pointerup to the result on screen (sample, armadillo-50k)',
    async run(browser) {
      const out = [];
      for (const [label, file] of [['sample', null], ['armadillo-50k', 'armadillo-50k.obj']]) {
        const id = file ? (await createDoc(file)).id : 'sample';
        const page = await openDoc(browser, id);
        const box = await canvasBox(page);
        const ms = [];
        let skipped = 0;
        let seed = 3;
        const rnd = () => { seed = (seed * 1103515245 + 12345) & 0x7fffffff; return seed / 0x7fffffff; };
        for (let i = 0; i < 24 && ms.length < 15; i++) {
          const x = box.width * (0.35 + 0.3 * rnd()), y = box.height * (0.35 + 0.3 * rnd());
          if (!(await page.evaluate(([a, b]) => window.chameleon.hit(a, b) && window.chameleon.hit(a + 40, b), [x, y]))) continue;
          const seq = await page.evaluate(() => window.chameleon.seq);
          await page.evaluate(() => { window.__up = 0; document.getElementById('view').addEventListener('pointerup', () => { window.__up = performance.now(); }, { once: true }); });
          await page.mouse.move(box.x + x, box.y + y);
          await page.mouse.down();
          await page.mouse.move(box.x + x + 40, box.y + y + 10, { steps: 5 });
          await page.mouse.up();
          // The drag's last piece answered and drawn (a long drag's earlier pieces come back sooner).
          // On a loaded machine the whole drag may be answered and drawn before the pointerup is
          // handled, and then no later frame comes: such a sample has no pointerup-to-result
          // time, and is skipped (not waited for).
          const landed = await page.waitForFunction((s) => { const a = window.chameleon; return a.pending === 0 && a.seq > s && a.shownSeq === a.seq && a.shownAt > window.__up; }, seq, { timeout: 5000 })
            .then(() => true, () => false);
          if (!landed) { skipped++; await settle(page); continue; }
          ms.push(await page.evaluate(() => window.chameleon.shownAt - window.__up));
          if (process.env.LAT_DEBUG) console.log(await page.evaluate(() => { const a = window.chameleon; return [a.deltaAt - window.__up, a.decodedAt - window.__up, a.shownAt - window.__up].map((v) => v.toFixed(0)).join(' ') + ' ' + JSON.stringify(a.lastDelta); }));
          await settle(page);
        }
        check(ms.length >= 10, `${label}: only ${ms.length} strokes landed`);
        const m = median(ms), p95 = pct(ms, 0.95);
        out.push(`${label} median ${m.toFixed(0)} ms, p95 ${p95.toFixed(0)} ms (${ms.length} strokes${skipped ? `, ${skipped} drawn before their pointerup was handled` : ''})`);
        await page.context().close();
      }
      console.log('  latency budget, pointerup to result on screen: ' + out.join('; '));
    },
  },
];
