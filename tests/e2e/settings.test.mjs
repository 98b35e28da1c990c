// Brush settings (colour, size, opacity) persist per browser: a reload keeps them.
import { openDoc, createDoc, waitReady, check } from './lib.mjs';

export const tests = [
  {
    name: 'brush colour, size and opacity survive a reload',
    async run(browser) {
      const doc = await createDoc('bunny-npm-lowres.obj');
      const page = await openDoc(browser, doc.id);
      const set = (id, v) => page.locator('#' + id).evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event('input', { bubbles: true })); }, v);
      await set('color', '#12ab34');
      await set('size', 33);
      await set('opacity', 40);
      await page.keyboard.press(']');  // a shortcut changes the size too
      const before = await page.evaluate(() => ({ c: document.getElementById('color').value, s: document.getElementById('size').value, o: document.getElementById('opacity').value }));
      await page.reload();
      await waitReady(page);
      const after = await page.evaluate(() => ({ c: document.getElementById('color').value, s: document.getElementById('size').value, o: document.getElementById('opacity').value }));
      console.log(`  before ${JSON.stringify(before)}, after a reload ${JSON.stringify(after)}`);
      check(before.s !== '33', 'the ] shortcut did not change the size');
      check(after.c === '#12ab34' && after.s === before.s && after.o === '40', `settings after a reload: ${JSON.stringify(after)}, expected ${JSON.stringify(before)}`);
      check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
    },
  },
];
