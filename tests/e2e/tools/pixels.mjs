// Prints pixels of screenshots: node pixels.mjs A.png,B.png '[[x,y],...]'
import fs from 'node:fs'; import pngjs from 'pngjs';
const files = process.argv[2].split(','); const pts = JSON.parse(process.argv[3]);
const imgs = files.map((f) => pngjs.PNG.sync.read(fs.readFileSync(f)));
for (const [x, y] of pts) console.log(x, y, imgs.map((im) => { const i = 4 * (y * im.width + x); return `(${im.data[i]},${im.data[i+1]},${im.data[i+2]})`; }).join(' '));
