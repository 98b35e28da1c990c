// Where feedback and result disagree (changed > 24 levels from BEFORE): red feedback only, green result only, blue both.
//   node mismatch.mjs BEFORE.png FEEDBACK.png RESULT.png OUT.png
import fs from 'node:fs'; import pngjs from 'pngjs';
const [b, f, r, out] = process.argv.slice(2);
const [B, F, R] = [b, f, r].map((x) => pngjs.PNG.sync.read(fs.readFileSync(x)));
const o = new pngjs.PNG({ width: B.width, height: B.height });
const ch = (a, i) => Math.max(Math.abs(a.data[i] - B.data[i]), Math.abs(a.data[i + 1] - B.data[i + 1]), Math.abs(a.data[i + 2] - B.data[i + 2])) > 24;
let fo = [], ro = [];
for (let i = 0; i < B.data.length; i += 4) {
  const cf = ch(F, i), cr = ch(R, i);
  const g = (B.data[i] + B.data[i + 1] + B.data[i + 2]) / 12;
  o.data[i] = cf && !cr ? 255 : g; o.data[i + 1] = cr && !cf ? 255 : g; o.data[i + 2] = cf && cr ? 255 : g; o.data[i + 3] = 255;
  const p = i / 4, x = p % B.width, y = Math.floor(p / B.width);
  if (cf && !cr) fo.push([x, y]); if (cr && !cf) ro.push([x, y]);
}
console.log('feedback only', fo.length, JSON.stringify(fo.slice(0, 12)), 'result only', ro.length, JSON.stringify(ro.slice(0, 12)));
fs.writeFileSync(out, pngjs.PNG.sync.write(o));
