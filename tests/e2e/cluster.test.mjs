// A document shared by two servers (PROTOCOL.md §9.10): a throwaway PostgreSQL, a blob folder and
// two `chameleon serve --data postgres://…`. The page paints on server 1; server 2 takes the
// document over (a request for it arrives there); server 1 closes the page's connection with
// "moved" (4307), the page reconnects at once, server 1 takes the document back, and the page
// shows what was painted and goes on painting.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import net from 'node:net';
import { spawn, execFileSync } from 'node:child_process';
import { ROOT, MESHES, VIEWPORT, check, colourAlong, drag, lineOnModel, settle, shot } from './lib.mjs';

const BIN = process.env.CHAMELEON_BIN || path.join(ROOT, 'build/chameleon');

function freePort() {
  return new Promise((resolve) => { const s = net.createServer(); s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => resolve(p)); }); });
}
// As the postgres user when we are root (PostgreSQL refuses to run as root).
function asOwner(cmd, args) {
  return process.getuid && process.getuid() === 0 ? ['runuser', ['-u', 'postgres', '--', cmd, ...args]] : [cmd, args];
}
function pgBin() {
  for (const v of fs.existsSync('/usr/lib/postgresql') ? fs.readdirSync('/usr/lib/postgresql') : [])
    if (fs.existsSync(`/usr/lib/postgresql/${v}/bin/initdb`)) return `/usr/lib/postgresql/${v}/bin`;
  return null;
}

async function startPostgres(dir) {
  const bin = pgBin();
  check(bin, 'PostgreSQL is not installed (scripts/setup.sh installs it)');
  fs.mkdirSync(dir, { recursive: true });
  if (process.getuid && process.getuid() === 0) execFileSync('chown', ['postgres', dir]);
  const port = await freePort();
  const run = (cmd, args) => { const [c, a] = asOwner(cmd, args); execFileSync(c, a, { stdio: 'ignore' }); };
  run(`${bin}/initdb`, ['-D', `${dir}/data`, '-U', 'postgres', '--auth=trust', '--no-sync']);
  run(`${bin}/pg_ctl`, ['-D', `${dir}/data`, '-l', `${dir}/log`, '-w', '-o',
    `-p ${port} -k ${dir} -c listen_addresses=127.0.0.1 -c fsync=off`, 'start']);
  return { port, stop: () => { try { run(`${bin}/pg_ctl`, ['-D', `${dir}/data`, '-m', 'immediate', '-w', 'stop']); } catch (e) { /* gone */ } } };
}

async function startServer(name, uri, blobs, logFile) {
  const port = await freePort();
  const log = fs.openSync(logFile, 'a');
  const child = spawn(BIN, ['serve', '--host', '127.0.0.1', '--port', String(port), '--data', uri, '--blobs', blobs,
    '--web', path.join(ROOT, 'web_client'), '--server-name', name, '--lease-ms', '200'], { stdio: ['ignore', log, log] });
  // Up to a minute to come up (a loaded machine); not up by then is a failure, said as one.
  let up = false;
  for (let i = 0; i < 600 && !up; i++) {
    try { up = (await fetch(`http://127.0.0.1:${port}/`)).ok; } catch (e) { /* not yet */ }
    if (!up) await new Promise((r) => setTimeout(r, 100));
  }
  check(up, `server ${name} did not come up on port ${port} (see ${logFile})`);
  return { port, url: `http://127.0.0.1:${port}`, stop: () => child.kill('SIGTERM') };
}

async function paintLine(page, pts, c) {
  await page.locator('#color').evaluate((el, c) => { el.value = c; el.dispatchEvent(new Event('input', { bubbles: true })); }, c);
  const seq = await page.evaluate(() => window.chameleon.seq);
  await drag(page, pts);
  await page.waitForFunction((s) => window.chameleon.seq > s, seq, { timeout: 20000 });
  await settle(page);
}

export const tests = [
  {
    name: 'a document taken over by another server: the page is told "moved", reconnects and paints on',
    async run(browser) {
      const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'chameleon-e2e-cluster-'));
      fs.chmodSync(tmp, 0o755);
      const stops = [];
      try {
        const pg = await startPostgres(path.join(tmp, 'pg'));
        stops.push(pg.stop);
        execFileSync('psql', ['-q', '-h', '127.0.0.1', '-p', String(pg.port), '-U', 'postgres', '-c', 'CREATE DATABASE paint']);
        const uri = `postgresql://postgres@127.0.0.1:${pg.port}/paint`, blobs = path.join(tmp, 'blobs');
        const s1 = await startServer('s1', uri, blobs, path.join(tmp, 's1.log'));
        stops.push(s1.stop);
        const s2 = await startServer('s2', uri, blobs, path.join(tmp, 's2.log'));
        stops.push(s2.stop);

        const body = fs.readFileSync(path.join(MESHES, 'bunny-npm-lowres.obj'));
        const up = await fetch(`${s1.url}/api/documents?name=bunny.obj`, { method: 'POST', body });
        check(up.status === 201, `upload: HTTP ${up.status}`);
        const doc = (await up.json()).id;
        const ctx = await browser.newContext({ viewport: VIEWPORT });
        const page = await ctx.newPage();
        page.errors = [];
        page.on('pageerror', (e) => page.errors.push(e.message));
        await page.goto(`${s1.url}/?doc=${doc}&flat=1`);
        await page.waitForFunction(() => window.chameleon && window.chameleon.ready, null, { timeout: 30000 });
        await page.addStyleTag({ content: '#brush-cursor, #hint, #labels, #toasts { display: none !important; }' });
        await settle(page);
        check(await page.evaluate(() => window.chameleon.server) === 's1', 'the page is on s1');
        const first = await lineOnModel(page, { y: 0.6 * VIEWPORT.height });
        await paintLine(page, first, '#d02090');

        const painted = await page.evaluate(() => window.chameleon.seq);
        // Server 2 is asked for the document: it takes it over; server 1 lets go.
        check((await fetch(`${s2.url}/api/documents/${doc}`)).ok, 's2 serves the document');
        await page.waitForFunction(() => window.chameleon.joins >= 2 && window.chameleon.ready, null, { timeout: 15000 });
        await settle(page);
        const after = await page.evaluate(() => ({ server: window.chameleon.server, seq: window.chameleon.seq, moves: window.chameleon.moves }));
        check(after.moves === 1, `the page was told "moved" once: ${JSON.stringify(after)}`);
        check(after.server === 's1' && after.seq === painted, `after the move the page is back on s1 at seq ${painted}: ${JSON.stringify(after)}`);
        colourAlong(await shot(page, 'cluster-after-move'), first, '#d02090', 'the stroke painted before the move');

        // And it paints on: the second stroke is acknowledged and shown.
        const second = await lineOnModel(page, { y: 0.7 * VIEWPORT.height, half: 60 });
        await paintLine(page, second, '#2060d0');
        const img = await shot(page, 'cluster-second-stroke');
        colourAlong(img, second, '#2060d0', 'the stroke painted after the move');
        check(await page.evaluate(() => window.chameleon.seq) > painted, 'the second stroke has a later seq');
        const log1 = fs.readFileSync(path.join(tmp, 's1.log'), 'utf8');
        check(page.errors.length === 0, `page errors: ${page.errors.join('; ')}`);
        console.log(`     moved and back in one reconnect; s1's log: ${log1.includes('moved') ? 'fenced' : 'lease check'}`);
      } finally {
        for (const stop of stops.reverse()) stop();
        await new Promise((r) => setTimeout(r, 300));
        fs.rmSync(tmp, { recursive: true, force: true });
      }
    },
  },
];
