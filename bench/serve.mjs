// A `chameleon serve` of the benches' own: a free port, a fresh data folder, the sample; sets
// CHAMELEON_URL for tests/e2e/lib.mjs. `const srv = await startServer('name'); … srv.stop()`.
// Environment: CHAMELEON_BIN (default build/chameleon), CHAMELEON_MESH_DIR (../shared/meshes).
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

export const root = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
export const meshes = process.env.CHAMELEON_MESH_DIR || path.resolve(root, '../shared/meshes');

export async function startServer(name) {
  const bin = process.env.CHAMELEON_BIN || path.join(root, 'build/chameleon');
  const port = await new Promise((r) => { const s = net.createServer(); s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => r(p)); }); });
  const data = fs.mkdtempSync(path.join(os.tmpdir(), `chameleon-bench-${name}-`));
  const server = spawn(bin, ['serve', '--host', '127.0.0.1', '--port', String(port), '--data', path.join(data, 'docs'),
    '--web', path.join(root, 'web_client'), '--sample', path.join(meshes, 'bunny-npm-lowres.obj')], { stdio: ['ignore', 'ignore', 'inherit'] });
  const stop = () => { server.kill('SIGTERM'); fs.rmSync(data, { recursive: true, force: true }); };
  process.env.CHAMELEON_URL = `http://127.0.0.1:${port}`;
  for (let i = 0; ; i++) {
    try { if ((await fetch(`${process.env.CHAMELEON_URL}/api/documents/sample`)).ok) break; } catch (e) { /* not up yet */ }
    if (i > 600 || server.exitCode !== null) { stop(); throw new Error('the server did not come up'); }
    await new Promise((r) => setTimeout(r, 100));
  }
  return { port, stop };
}
