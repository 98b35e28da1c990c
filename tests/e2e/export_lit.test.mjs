// A painted glTF's export, rendered lit in three.js (its own material pipeline, a studio
// environment) beside the original file: outside the stroke it looks as the file did, and the
// stroke shows. The stroke is painted twice, magenta and cyan (`chameleon paint`); where the two
// exports differ is the paint, left out of the comparison (tools/lit_compare.mjs).
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { execFileSync } from 'node:child_process';
import { MESHES, ROOT, check } from './lib.mjs';
import { litCompare } from './tools/lit_compare.mjs';
import { glbJson, cameraFor } from './tools/stroke_for.mjs';

const BIN = path.resolve(ROOT, process.env.CHAMELEON_BIN || 'build/chameleon');

function paintAndExport(file, colour, dir) {
  const json = glbJson(fs.readFileSync(file));
  const camera = cameraFor(json, 'front');
  const points = Array.from({ length: 21 }, (_, i) => [300 + i * 10, 300]);
  const ops = path.join(dir, `ops-${colour.slice(1)}.jsonl`);
  fs.writeFileSync(ops, JSON.stringify({ op: 'stroke', camera, points, radius: 25, color: colour, opacity: 1 }) + '\n');
  const out = path.join(dir, `export-${colour.slice(1)}.glb`);
  execFileSync(BIN, ['paint', file, ops, '--export', out], { stdio: 'pipe' });
  return fs.readFileSync(out);
}

export const tests = [
  {
    name: 'painted glTF assets export lit as the file looks, outside the stroke (>= 40 dB)',
    async run(browser) {
      const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'chameleon-lit-'));
      try {
        for (const name of ['Duck', 'DamagedHelmet', 'Fox', 'VertexColorTest', 'NegativeScaleTest']) {
          const file = path.join(MESHES, 'gltf', `${name}.glb`);
          const magenta = paintAndExport(file, '#ff00ff', dir), cyan = paintAndExport(file, '#00ffff', dir);
          const r = await litCompare(fs.readFileSync(file), magenta, { browser, maskFrom: cyan, maskDilate: 2, size: 384 });
          const painted = r.views.reduce((n, v) => n + v.masked_px, 0);
          console.log(`     ${name}: lit ${r.views.map((v) => `${v.view} ${v.psnr} dB`).join(', ')}; ${painted} px painted`);
          check(painted > 200, `${name}: the stroke does not show in the export (${painted} px)`);
          check(r.min_psnr >= 40, `${name}: the export looks unlike the file outside the stroke: ${JSON.stringify(r.views)}`);
        }
      } finally {
        fs.rmSync(dir, { recursive: true, force: true });
      }
    },
  },
];
