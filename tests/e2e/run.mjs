// Runs every tests/e2e/*.test.mjs against a running server (CHAMELEON_URL) and prints a last
// line "N passed, M failed". Each test file exports `tests`: [{name, run(browser)}].
//   CHAMELEON_URL=http://127.0.0.1:PORT node tests/e2e/run.mjs [FILTER]
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';
import { launch } from './lib.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const filter = process.argv[2] || '';
const files = fs.readdirSync(here).filter((f) => f.endsWith('.test.mjs')).sort();
const browser = await launch();
let passed = 0, failed = 0;
const t0 = Date.now();
// A limit per test against a hang, never a bound on normal work: with two CPU-heavy processes and
// other builds on the 2 cores (load average 13), the slowest tests took 157 s (atlas: sixty
// strokes) and 190 s (feedback: DamagedHelmet), against 23-28 s idle; 600 s is 3x that.
// E2E_TEST_SECONDS overrides it (to measure a test on a slower machine).
const kTestSeconds = Number(process.env.E2E_TEST_SECONDS) || 600;
for (const f of files) {
  const mod = await import(pathToFileURL(path.join(here, f)).href);
  for (const t of mod.tests) {
    const name = `${f.replace('.test.mjs', '')}: ${t.name}`;
    if (filter && !name.includes(filter)) continue;
    const t1 = Date.now();
    try {
      await Promise.race([
        t.run(browser),
        new Promise((_, rej) => setTimeout(() => rej(new Error(`timed out after ${kTestSeconds} s`)), kTestSeconds * 1000)),
      ]);
      passed++;
      console.log(`PASS ${name} (${((Date.now() - t1) / 1000).toFixed(1)} s)`);
    } catch (e) {
      failed++;
      console.log(`FAIL ${name} (${((Date.now() - t1) / 1000).toFixed(1)} s)\n     ${String(e && e.stack || e).split('\n').slice(0, 4).join('\n     ')}`);
    }
    for (const ctx of browser.contexts()) await ctx.close().catch(() => {});
  }
}
await browser.close();
console.log(`e2e: ${((Date.now() - t0) / 1000).toFixed(1)} s`);
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed || !passed ? 1 : 0);
