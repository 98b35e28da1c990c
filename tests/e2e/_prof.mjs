import fs from 'node:fs'; import pngjs from 'pngjs';
const [a, b] = process.argv.slice(2, 4).map((f) => pngjs.PNG.sync.read(fs.readFileSync(f)));
const y = Number(process.argv[4]), x0 = Number(process.argv[5]), x1 = Number(process.argv[6]);
for (const img of [a, b]) { const row = []; for (let x = x0; x <= x1; x++) { const i = 4 * (y * img.width + x); row.push(img.data[i]); } console.log(row.join(' ')); }
