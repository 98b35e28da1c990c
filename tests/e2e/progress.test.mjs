// Waits (docs/usage.md "In the browser"): the page shell paints before the client's code runs;
// an operation the server has not answered after 300 ms puts up a "waiting" pill that goes away
// with the answer; and a short drag's result arrives and is drawn, every piece it is sent in
// answered once, one delta per ack, on the sample and on armadillo-50k. Nothing here is timed:
// the latency from pointerup to the result on screen is bench/bench_latency.mjs's.
import { BASE, VIEWPORT, createDoc, openDoc, check, canvasBox, settle, waitReady } from './lib.mjs';

export const tests = [
  {
    name: 'the page shell paints before the client\'s code runs; an unanswered stroke puts up a waiting pill',
    async run(browser) {
      // A context that has started once (the browser's own first start is not the page's).
      const warm = await browser.newContext();
      const wp = await warm.newPage();
      await wp.goto(`${BASE}/?doc=sample`);
      await waitReady(wp);
      await warm.close();
      const ctx = await browser.newContext({ viewport: VIEWPORT });
      const page = await ctx.newPage();
      // Once held, the server's messages wait here until released: the stroke stays unanswered
      // for as long as the test looks (a fixed delay would race a loaded machine's frames).
      await page.routeWebSocket(/\/ws/, (ws) => {
        const server = ws.connectToServer();
        let hold = false;
        const held = [];
        ws.onMessage((m) => server.send(m));
        server.onMessage((m) => { if (hold) held.push(m); else ws.send(m); });
        page.holdAnswers = () => { hold = true; };
        page.release = () => { hold = false; for (const m of held.splice(0)) ws.send(m); };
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
      page.holdAnswers();
      const box = await canvasBox(page);
      const y = Math.round(box.height * 0.6), x = Math.round(box.width * 0.5);
      check(await page.evaluate(([a, b]) => window.chameleon.hit(a, b), [x, y]), 'no model in the middle');
      const seq = await page.evaluate(() => window.chameleon.seq);
      await page.mouse.move(box.x + x - 30, box.y + y);
      await page.mouse.down();
      await page.mouse.move(box.x + x + 30, box.y + y, { steps: 6 });
      await page.mouse.up();
      // The pill comes up while the answer is held back (300 ms after the stroke went out).
      await page.waitForFunction(() => !document.getElementById('busy').hidden, null, { timeout: 60000 }).catch(() => {});
      const pill = await page.evaluate(() => window.chameleon.pending > 0 && !document.getElementById('busy').hidden && document.getElementById('busy-text').textContent);
      check(pill, 'no waiting pill while the stroke is unanswered');
      check(await page.evaluate((s) => window.chameleon.seq === s, seq), 'the stroke was answered while its answer was held back');
      page.release();
      // The pill goes in the same step as the last pending answer (ui.js busyEnd).
      await page.waitForFunction((s) => window.chameleon.seq > s && window.chameleon.pending === 0, seq, { timeout: 60000 });
      const gone = await page.evaluate(() => document.getElementById('busy').hidden);
      console.log(`  an unanswered stroke: "${pill}"; gone with the answer: ${gone}`);
      check(gone, 'the waiting pill stays after the answer');
      await ctx.close();
    },
  },
  {
    name: 'a short drag: its result arrives and is drawn, every piece answered once, one delta per ack (sample, armadillo-50k)',
    async run(browser) {
      const out = [];
      for (const [label, file] of [['sample', null], ['armadillo-50k', 'armadillo-50k.obj']]) {
        const id = file ? (await createDoc(file)).id : 'sample';
        const page = await openDoc(browser, id);
        const box = await canvasBox(page);
        // Every message the page sends, by type (ops with their `end` flag), and the operations
        // the server refused (PROTOCOL.md §9.5: a later piece lying over another surface is
        // `off_model`; a loaded machine sends a drag in more pieces, so there can be such).
        await page.evaluate(() => {
          const ws = window.chameleon.session.ws;
          const orig = ws.send.bind(ws);
          window.__sent = []; window.__other = []; window.__refused = [];
          ws.send = (m) => {
            const j = JSON.parse(m);
            if (j.type === 'op') window.__sent.push(j.op.end ? 'op-end' : 'op');
            else if (j.type !== 'presence') window.__other.push(j.type);
            orig(m);
          };
          ws.addEventListener('message', (e) => {
            if (typeof e.data !== 'string') return;
            const j = JSON.parse(e.data);
            if (j.type === 'error') window.__refused.push(j.code);
          });
        });
        const count0 = await page.evaluate(() => ({ acks: window.chameleon.acks, deltas: window.chameleon.deltas }));
        let drags = 0, ops = 0, offModel = 0;
        let seed = 3;
        const rnd = () => { seed = (seed * 1103515245 + 12345) & 0x7fffffff; return seed / 0x7fffffff; };
        for (let i = 0; i < 24 && drags < 15; i++) {
          const x = box.width * (0.35 + 0.3 * rnd()), y = box.height * (0.35 + 0.3 * rnd());
          if (!(await page.evaluate(([a, b]) => window.chameleon.hit(a, b) && window.chameleon.hit(a + 40, b) && window.chameleon.hit(a + 40, b + 10), [x, y]))) continue;
          const [seq, acks0] = await page.evaluate(() => { window.__sent = []; window.__refused = []; return [window.chameleon.seq, window.chameleon.acks]; });
          await page.mouse.move(box.x + x, box.y + y);
          await page.mouse.down();
          await page.mouse.move(box.x + x + 40, box.y + y + 10, { steps: 5 });
          await page.mouse.up();
          // The drag over (its pointerup handled), its pieces answered and the result drawn. A
          // loaded machine may send the drag in more than one piece (stroke.js: on a pause of
          // 250 ms), each an operation of its own; when a pause sent everything, the pointerup
          // has nothing left to send.
          await page.waitForFunction((s) => { const a = window.chameleon; return !a.input.stroke && !a.input.drag && a.pending === 0 && a.seq > s && a.shownSeq === a.seq; }, seq, { timeout: 60000 });
          const [sent, refused, seqNow, acksNow] = await page.evaluate(() => [window.__sent, window.__refused, window.chameleon.seq, window.chameleon.acks]);
          const what = `${label}: drag ${drags + 1} (${sent.join(', ') || 'nothing sent'}; refused: ${refused.join(', ') || 'none'})`;
          const ends = sent.filter((t) => t === 'op-end').length;
          check(sent.length >= 1 && (ends === 0 ? sent.length > 1 : ends === 1 && sent[sent.length - 1] === 'op-end'),
            `${what}: one final piece, the last (or none after a pause that sent it all) expected`);
          const acked = acksNow - acks0;
          check(acked >= 1 && acked + refused.length === sent.length && refused.every((c) => c === 'off_model'),
            `${what}: ${acked} acks; every piece is answered once, only a later piece over another surface refused`);
          check(seqNow === seq + acked, `${what}: ${acked} acked operations took the document from seq ${seq} to ${seqNow}`);
          drags++; ops += acked; offModel += refused.length;
          await settle(page);
        }
        check(drags >= 10, `${label}: only ${drags} short drags found on the model`);
        const count = await page.evaluate(() => ({ acks: window.chameleon.acks, deltas: window.chameleon.deltas }));
        const acks = count.acks - count0.acks, deltas = count.deltas - count0.deltas;
        const other = await page.evaluate(() => window.__other);
        check(acks === ops && deltas === ops, `${label}: ${ops} operations acked one by one, ${acks} acks and ${deltas} deltas in all`);
        check(other.length === 0, `${label}: the page sent ${other.join(', ')} besides its operations`);
        check(page.errors.length === 0, `${label}: page errors: ` + page.errors.join(' | '));
        out.push(`${label}: ${drags} drags, ${ops} operations acked with ${deltas} deltas${offModel ? `, ${offModel} later pieces off the model` : ''}`);
        await page.context().close();
      }
      console.log('  ' + out.join('; '));
    },
  },
];
