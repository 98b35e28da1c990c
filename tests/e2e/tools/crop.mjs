// Crops screenshots side by side, enlarged: node crop.mjs OUT.png X Y W H SCALE A.png [B.png ...]
import fs from 'node:fs'; import pngjs from 'pngjs';
const [out, x0, y0, w, h, k, ...files] = process.argv.slice(2);
const imgs = files.map((f) => pngjs.PNG.sync.read(fs.readFileSync(f)));
const K = Number(k), W = Number(w), H = Number(h);
const o = new pngjs.PNG({ width: W * K * imgs.length + (imgs.length - 1) * 4, height: H * K });
o.data.fill(255);
imgs.forEach((img, n) => {
  for (let y = 0; y < H * K; y++) for (let x = 0; x < W * K; x++) {
    const sx = Number(x0) + Math.floor(x / K), sy = Number(y0) + Math.floor(y / K);
    const i = 4 * (sy * img.width + sx), j = 4 * (y * o.width + x + n * (W * K + 4));
    for (let c = 0; c < 4; c++) o.data[j + c] = img.data[i + c];
  }
});
fs.writeFileSync(out, pngjs.PNG.sync.write(o));
