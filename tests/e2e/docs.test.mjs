// Documents: upload a model through the file picker (progress, then the new document opens),
// the list of documents this browser opened, the share link, the export downloads (GLB, OBJ zip),
// and a clear message for an unknown document.
import fs from 'node:fs';
import path from 'node:path';
import { BASE, MESHES, VIEWPORT, openDoc, waitReady, check, pageShot } from './lib.mjs';

export const tests = [
  {
    name: 'upload a model with the file picker; it opens and is listed',
    async run(browser) {
      const ctx = await browser.newContext({ viewport: VIEWPORT });
      const page = await openDoc(browser, 'sample', { context: ctx });
      const chooser = page.waitForEvent('filechooser');
      await page.click('#btn-upload');
      const fc = await chooser;
      const nav = page.waitForURL(/\?doc=[0-9a-f]{32}/, { timeout: 30000 });
      await fc.setFiles(path.join(MESHES, 'suzanne.obj'));
      await nav;
      await waitReady(page);
      const st = await page.evaluate(() => ({ doc: window.chameleon.doc, faces: window.chameleon.faces, name: window.chameleon.name }));
      check(/^[0-9a-f]{32}$/.test(st.doc), 'a new document id: ' + st.doc);
      check(st.faces >= 500 && st.name === 'suzanne', `the uploaded model is shown (${st.faces} faces, "${st.name}")`);
      await pageShot(page, 'docs-0-uploaded');
      await page.click('#btn-docs');
      const items = await page.locator('#docs-list .menu-item').allInnerTexts();
      check(items.some((t) => t.includes('suzanne')) && items.some((t) => t.includes('bunny')), 'the recent list has both documents: ' + items.join(' | '));
      await pageShot(page, 'docs-1-list');
      await page.keyboard.press('Escape');
      // Drag and drop goes through the same upload.
      const bytes = fs.readFileSync(path.join(MESHES, 'bunny-npm-lowres.obj')).toString('base64');
      const nav2 = page.waitForURL((u) => u.search.includes('doc=') && !u.search.includes(st.doc), { timeout: 30000 });
      await page.evaluate((b64) => {
        const bin = Uint8Array.from(atob(b64), (ch) => ch.charCodeAt(0));
        const dt = new DataTransfer();
        dt.items.add(new File([bin], 'dropped-bunny.obj'));
        const stage = document.getElementById('stage');
        stage.dispatchEvent(new DragEvent('dragenter', { dataTransfer: dt, bubbles: true }));
        stage.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
      }, bytes);
      await nav2;
      await waitReady(page);
      check((await page.evaluate(() => window.chameleon.name)) === 'dropped-bunny', 'the dropped model opened');
    },
  },
  {
    name: 'export downloads GLB and OBJ zip; share copies the link',
    async run(browser) {
      const ctx = await browser.newContext({ viewport: VIEWPORT, acceptDownloads: true });
      await ctx.grantPermissions(['clipboard-read', 'clipboard-write'], { origin: BASE });
      const page = await openDoc(browser, 'sample', { context: ctx });
      for (const [btn, magic, ext] of [['#btn-export-glb', 'glTF', '.glb'], ['#btn-export-zip', 'PK', '.zip']]) {
        await page.click('#btn-export');
        const dl = page.waitForEvent('download', { timeout: 30000 });
        await page.click(btn);
        const d = await dl;
        const file = await d.path();
        const buf = fs.readFileSync(file);
        check(buf.length > 100 && buf.subarray(0, magic.length).toString('latin1') === magic, `${ext}: ${buf.length} bytes starting ${JSON.stringify(buf.subarray(0, 4).toString('latin1'))}`);
        check(d.suggestedFilename().endsWith(ext), 'file name ' + d.suggestedFilename());
      }
      await page.click('#btn-share');
      await page.waitForFunction(() => !!window.chameleon.shareUrl);
      const url = await page.evaluate(() => window.chameleon.shareUrl);
      check(url === `${BASE}/?doc=sample`, 'share link ' + url);
      const clip = await page.evaluate(() => navigator.clipboard.readText().catch(() => null));
      check(clip === null || clip === url, 'clipboard has the link: ' + clip);
    },
  },
  {
    name: 'an unknown document gets a clear message',
    async run(browser) {
      const ctx = await browser.newContext({ viewport: VIEWPORT });
      const page = await ctx.newPage();
      await page.goto(`${BASE}/?doc=0123456789abcdef0123456789abcdef`);
      await page.waitForFunction(() => window.chameleon && window.chameleon.status === 'closed', null, { timeout: 15000 });
      const text = await page.locator('#banner').innerText();
      check(/no such document/i.test(text), 'banner: ' + text);
      await pageShot(page, 'docs-2-unknown');
    },
  },
];
