// Two browser contexts (two users) on one document: each sees the other's strokes, name, 3D cursor
// and the list of who is here; a client that loses its connection reconnects and shows the strokes
// painted meanwhile.
import { VIEWPORT, createDoc, openDoc, shot, pixel, hex, near, fmt, drag, along, lineOnModel, settle, check, pageShot, colourAlong } from './lib.mjs';

async function colour(page, c) {
  await page.locator('#color').evaluate((el, c) => { el.value = c; el.dispatchEvent(new Event('input', { bubbles: true })); }, c);
}
async function paint(page, pts) {
  const seq = await page.evaluate(() => window.chameleon.seq);
  await drag(page, pts);
  await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
  await settle(page);
  return page.evaluate(() => window.chameleon.seq);
}

export const tests = [
  {
    name: 'two users see each other\'s strokes, names and cursors',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const a = await openDoc(browser, doc.id, { query: 'flat=1&name=Alice' });
      const b = await openDoc(browser, doc.id, { query: 'flat=1&name=Bob', hide: false });
      await b.addStyleTag({ content: '#brush-cursor, #hint, #toasts { display: none !important; }' });
      // Presence: each is listed by the other.
      await a.waitForFunction(() => window.chameleon.others().some((o) => o.name === 'Bob'), null, { timeout: 10000 });
      await b.waitForFunction(() => window.chameleon.others().some((o) => o.name === 'Alice'), null, { timeout: 10000 });
      check((await b.locator('#people li').count()) === 2, 'Bob\'s list of people has two entries');
      check((await b.locator('#people').innerText()).includes('Alice'), 'Bob\'s list names Alice');

      // Alice paints; Bob (same viewport, same front view) sees it at the same place.
      await colour(a, '#d02090');
      await a.locator('#size').evaluate((el) => { el.value = '18'; el.dispatchEvent(new Event('input', { bubbles: true })); });
      const pts = await lineOnModel(a);
      const seq = await paint(a, pts);
      await b.waitForFunction((s) => window.chameleon.seq >= s, seq, { timeout: 20000 });
      await settle(b);
      colourAlong(await shot(b, 'collab-0-bob-sees-alice'), pts, '#d02090', 'Bob\'s view of Alice\'s stroke');

      // Alice's cursor over the model reaches Bob as a 3D point with her name on it.
      const box = await a.locator('#view').boundingBox();
      const [cx, cy] = pts[1];
      await a.mouse.move(box.x + cx + 4, box.y + cy - 30, { steps: 3 });
      await a.mouse.move(box.x + cx, box.y + cy - 40, { steps: 3 });
      await b.waitForFunction(() => window.chameleon.others().some((o) => o.name === 'Alice' && o.cursor), null, { timeout: 10000 });
      await b.waitForFunction(() => [...document.querySelectorAll('#labels .label')].some((l) => !l.hidden && l.textContent === 'Alice'), null, { timeout: 10000 });
      await pageShot(b, 'collab-1-bob-page');
      // Off the model (the background beside it), her cursor goes, for Bob and for a page that
      // joins after.
      await a.mouse.move(box.x + 6, box.y + 6, { steps: 4 });
      await b.waitForFunction(() => window.chameleon.others().some((o) => o.name === 'Alice' && !o.cursor), null, { timeout: 10000 });
      const late = await openDoc(browser, doc.id, { query: 'flat=1&name=Late' });
      await late.waitForFunction(() => window.chameleon.others().some((o) => o.name === 'Alice'), null, { timeout: 10000 });
      const lateCursor = await late.evaluate(() => window.chameleon.others().find((o) => o.name === 'Alice').cursor);
      check(!lateCursor, `a page that joins later shows Alice's cursor at ${JSON.stringify(lateCursor)} though her pointer is off the model`);
      await late.context().close();

      // Bob paints back; Alice sees it.
      await colour(b, '#10b0c0');
      const pts2 = pts.map(([x, y]) => [x, y + 40]);
      const ok = await b.evaluate((ps) => ps.every(([x, y]) => window.chameleon.hit(x, y)), along(pts2, 3));
      const line2 = ok ? pts2 : pts;
      const seq2 = await paint(b, line2);
      await a.waitForFunction((s) => window.chameleon.seq >= s, seq2, { timeout: 20000 });
      await settle(a);
      colourAlong(await shot(a, 'collab-2-alice-sees-bob'), line2, '#10b0c0', 'Alice\'s view of Bob\'s stroke');

      // Bob leaves: Alice's list shrinks.
      await b.context().close();
      await a.waitForFunction(() => window.chameleon.others().length === 0, null, { timeout: 10000 });
      check(a.errors.length === 0, 'page errors: ' + a.errors.join(' | '));
    },
  },
  {
    name: 'a lost connection reconnects and resumes from the document\'s current state',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const a = await openDoc(browser, doc.id);
      const b = await openDoc(browser, doc.id);
      // Alice's connection drops; she keeps retrying.
      await a.evaluate(() => { window.chameleon.session.ws.close(); });
      await a.waitForFunction(() => window.chameleon.status !== 'online', null, { timeout: 30000 });
      await a.locator('#banner').waitFor({ state: 'visible', timeout: 30000 });  // the user is told
      await colour(b, '#e0a010');
      const pts = await lineOnModel(b);
      const seq = await paint(b, pts);
      await a.waitForFunction((s) => window.chameleon.ready && window.chameleon.seq >= s, seq, { timeout: 20000 });
      await settle(a);
      colourAlong(await shot(a, 'reconnect-0-after'), pts, '#e0a010', 'after reconnecting');
      check(await a.locator('#banner').isHidden(), 'the offline banner goes away once reconnected');
      // Renaming in one client renames it in the other.
      await a.fill('#doc-name', 'Painted bunny');
      await a.press('#doc-name', 'Enter');
      await b.waitForFunction(() => window.chameleon.name === 'Painted bunny', null, { timeout: 10000 });
      check((await b.locator('#doc-name').inputValue()) === 'Painted bunny', 'the other client shows the new name');
    },
  },
  {
    // Offline painting is queued (docs/usage.md): a connection that stays down while the painter
    // draws keeps the strokes (pending on screen, in the tab's storage), sends them in order
    // once it is back, and they apply to the document as it is then (another painter's stroke
    // made meanwhile stays under them).
    name: 'strokes painted offline are kept and sent when the connection is back',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const a = await openDoc(browser, doc.id);
      const b = await openDoc(browser, doc.id);
      // Alice's connection goes down and stays down until let back.
      await a.evaluate(() => {
        const s = window.chameleon.session;
        s.realConnect = s.connect;
        s.connect = () => {};
        s.ws.close();
      });
      await a.waitForFunction(() => window.chameleon.status !== 'online' && !window.chameleon.session.open, null, { timeout: 30000 });
      const pts = await lineOnModel(a);
      const low = pts.map(([x, y]) => [x, y + 30]);
      await colour(a, '#20c040');
      await drag(a, pts);
      await colour(a, '#c02080');
      await drag(a, low);
      await a.waitForFunction(() => window.chameleon.queued >= 2, null, { timeout: 10000 });
      const queued = await a.evaluate(() => window.chameleon.queued);
      const stored = await a.evaluate((id) => JSON.parse(sessionStorage.getItem('chameleon.queue.' + id) || '[]').length, doc.id);
      check(stored === queued, `${queued} operations queued, ${stored} kept in the browser's storage`);
      check(await a.locator('#queue-note').isVisible(), 'the page does not say that strokes are waiting');
      await a.evaluate(() => window.chameleon.renderNow());
      colourAlong(await shot(a, 'offline-0-pending'), pts, '#20c040', 'the pending stroke while offline');
      // Meanwhile Bob paints across the same place.
      await colour(b, '#e0a010');
      const seqB = await paint(b, [[pts[0][0] + 20, pts[0][1] - 40], [pts[0][0] + 20, pts[0][1] + 60]]);
      // Back online: the queue goes out in order, after Bob's stroke.
      await a.evaluate(() => { const s = window.chameleon.session; s.connect = s.realConnect; s.retryNow(); });
      await a.waitForFunction((s) => window.chameleon.ready && window.chameleon.queued === 0 && window.chameleon.pending === 0 && window.chameleon.seq > s + 1, seqB, { timeout: 30000 });
      await settle(a);
      await b.waitForFunction((s) => window.chameleon.seq > s + 1, seqB, { timeout: 20000 });
      await settle(b);
      colourAlong(await shot(b, 'offline-1-bob-sees'), pts, '#20c040', 'Bob\'s view of the stroke painted offline');
      colourAlong(await shot(b, 'offline-1-bob-sees'), low, '#c02080', 'Bob\'s view of the second stroke painted offline');
      check(await a.evaluate((id) => sessionStorage.getItem('chameleon.queue.' + id), doc.id) === null, 'the queue was not emptied in storage');
      check(await a.locator('#queue-note').isHidden(), 'the page still says strokes are waiting');
      check(a.errors.length === 0 && b.errors.length === 0, 'page errors: ' + [...a.errors, ...b.errors].join(' | '));
      // Offline again, a stroke, and a reload before the connection is back: the reloaded page
      // sends it.
      await a.evaluate(() => { const s = window.chameleon.session; s.connect = () => {}; s.ws.close(); });
      await a.waitForFunction(() => !window.chameleon.session.open, null, { timeout: 30000 });
      const third = pts.map(([x, y]) => [x, y - 30]);
      await colour(a, '#2050e0');
      await drag(a, third);
      await a.waitForFunction(() => window.chameleon.queued >= 1, null, { timeout: 10000 });
      const seq3 = await b.evaluate(() => window.chameleon.seq);
      await a.reload();
      await a.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 30000 });
      await b.waitForFunction((s) => window.chameleon.seq > s, seq3, { timeout: 30000 });
      await settle(b);
      colourAlong(await shot(b, 'offline-2-after-reload'), third, '#2050e0', 'the stroke queued before a reload');
    },
  },
];
void VIEWPORT;
