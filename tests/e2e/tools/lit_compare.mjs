// Renders two GLB files LIT, the way a user's glTF viewer shows them (three.js MeshStandardMaterial as
// GLTFLoader makes it, RoomEnvironment PMREM + one directional light, sRGB output, no tone mapping),
// from the same cameras framed on the ORIGINAL, and reports how far the second is from the first.
//   node tests/e2e/tools/lit_compare.mjs ORIGINAL.glb EXPORT.glb [--out DIR] [--size 512] [--views 4]
//        [--mask-colour r,g,b --mask-tolerance N --mask-dilate PX] [--mask-from SAME_PAINT_OTHER_COLOUR.glb]
// Prints {views:[{view, psnr, diff_frac, compared_px, masked_px}], min_psnr, mean_psnr}: PSNR in dB over
// RGB (8-bit) on the pixels where either render shows the model, 99 when they are identical; diff_frac is
// the fraction of those pixels with a channel more than 10 levels off. --mask-colour leaves out the EXPORT's
// pixels within --mask-tolerance (largest channel difference, default 24) of that colour, grown by
// --mask-dilate px (default 4): the painted stroke. --out DIR writes orig_N.png, export_N.png, diff_N.png.
// Also `import { litCompare } from './lit_compare.mjs'`: litCompare(origBytes, exportBytes, opts).
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';
import { chromium } from 'playwright-core';
import pngjs from 'pngjs';
import { LAUNCH, ROOT } from '../lib.mjs';

const THREE_DIR = path.join(ROOT, 'node_modules/three');
const ORIGIN = 'http://lit-compare.invalid';
export const VIEW_NAMES = ['front', 'right', 'back', 'left', 'top', 'bottom'];
const BG = 128;          // background grey, sRGB
const DIFF_LEVELS = 10;  // diff_frac threshold
const PSNR_CAP = 99;

const MIME = { '.js': 'text/javascript', '.mjs': 'text/javascript', '.wasm': 'application/wasm', '.html': 'text/html', '.json': 'application/json' };

const PAGE = `<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{ "imports": { "three": "./three/build/three.module.js", "three/addons/": "./three/examples/jsm/" } }</script>
<style>html,body{margin:0;background:#808080}</style></head><body>
<script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { DRACOLoader } from 'three/addons/loaders/DRACOLoader.js';
import { MeshoptDecoder } from 'three/addons/libs/meshopt_decoder.module.js';
import { RoomEnvironment } from 'three/addons/environments/RoomEnvironment.js';

let renderer, env, size;
const models = {};
const loader = new GLTFLoader();
const draco = new DRACOLoader();
draco.setDecoderPath('./three/examples/jsm/libs/draco/');
draco.setDecoderConfig({ type: 'wasm' });
loader.setDRACOLoader(draco);
loader.setMeshoptDecoder(MeshoptDecoder);

function b64(u8) {
  let s = '';
  for (let i = 0; i < u8.length; i += 0x8000) s += String.fromCharCode.apply(null, u8.subarray(i, i + 0x8000));
  return btoa(s);
}

window.lit = {
  setup(n) {
    size = n;
    renderer = new THREE.WebGLRenderer({ antialias: false, alpha: false, preserveDrawingBuffer: true });
    renderer.setPixelRatio(1);
    renderer.setSize(n, n, false);
    renderer.outputColorSpace = THREE.SRGBColorSpace;
    renderer.toneMapping = THREE.NoToneMapping;
    document.body.appendChild(renderer.domElement);
    const pmrem = new THREE.PMREMGenerator(renderer);
    env = pmrem.fromScene(new RoomEnvironment(), 0.04).texture;
    pmrem.dispose();
    return true;
  },
  async load(name, url) {
    const buf = await (await fetch(url)).arrayBuffer();
    const gltf = await loader.parseAsync(buf, '');
    const root = gltf.scene || gltf.scenes[0];
    root.updateMatrixWorld(true);
    let meshes = 0, skinned = 0;
    root.traverse((o) => { if (o.isMesh || o.isPoints || o.isLine) { o.frustumCulled = false; meshes++; if (o.isSkinnedMesh) skinned++; } });
    models[name] = root;
    return { meshes, skinned, animations: gltf.animations.length };
  },
  // Camera framed on models[ref]'s bounding box; returns nothing, keeps the framing.
  frame(ref) {
    const box = new THREE.Box3().setFromObject(models[ref]);
    if (box.isEmpty()) throw new Error('empty bounding box');
    const sphere = box.getBoundingSphere(new THREE.Sphere());
    this.center = sphere.center.clone();
    this.radius = Math.max(sphere.radius, 1e-6);
    return { min: box.min.toArray(), max: box.max.toArray() };
  },
  camera(view) {
    const fov = 30, r = this.radius, c = this.center;
    const dist = r / Math.sin(THREE.MathUtils.degToRad(fov / 2)) * 1.02;
    const el = THREE.MathUtils.degToRad(15);
    const dirs = {
      front: [0, Math.sin(el), Math.cos(el)], right: [Math.cos(el), Math.sin(el), 0],
      back: [0, Math.sin(el), -Math.cos(el)], left: [-Math.cos(el), Math.sin(el), 0],
      top: [0, 1, 0], bottom: [0, -1, 0],
    };
    const d = new THREE.Vector3(...dirs[view]);
    const cam = new THREE.PerspectiveCamera(fov, 1, Math.max(dist - r * 1.1, dist * 1e-3), dist + r * 1.1);
    if (view === 'top') cam.up.set(0, 0, -1); else if (view === 'bottom') cam.up.set(0, 0, 1);
    cam.position.copy(c).addScaledVector(d, dist);
    cam.lookAt(c);
    cam.updateMatrixWorld(true);
    return cam;
  },
  // Renders models[name] from view: lit RGB (top row first) and a coverage byte per pixel, base64.
  render(name, view) {
    const cam = this.camera(view);
    const root = models[name];
    const scene = new THREE.Scene();
    scene.add(root);
    scene.background = new THREE.Color().setRGB(${BG / 255}, ${BG / 255}, ${BG / 255}, THREE.SRGBColorSpace);
    scene.environment = env;
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    // from above-left of the camera, aimed at the framed centre
    const right = new THREE.Vector3().setFromMatrixColumn(cam.matrixWorld, 0);
    const up = new THREE.Vector3().setFromMatrixColumn(cam.matrixWorld, 1);
    sun.position.copy(cam.position).addScaledVector(right, -this.radius).addScaledVector(up, this.radius * 2);
    sun.target.position.copy(this.center);
    scene.add(sun, sun.target);
    const gl = renderer.getContext();
    const px = new Uint8Array(size * size * 4);
    const flipRows = (src, bpp) => {
      const out = new Uint8Array(size * size * bpp), row = size * 4;
      for (let y = 0; y < size; y++) {
        const s = (size - 1 - y) * row;
        for (let x = 0; x < size; x++) for (let k = 0; k < bpp; k++) out[(y * size + x) * bpp + k] = src[s + x * 4 + k];
      }
      return out;
    };
    renderer.setClearColor(0x000000, 1);
    renderer.render(scene, cam);
    gl.readPixels(0, 0, size, size, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const rgb = flipRows(px, 3);
    // coverage: the same geometry in flat white on black, keeping each material's side and alpha cut-out
    const saved = new Map();
    const cover = (m) => {
      const c = new THREE.MeshBasicMaterial({ color: 0xffffff, side: m.side, alphaTest: m.alphaTest,
        map: m.alphaTest > 0 ? m.map : null, opacity: m.alphaTest > 0 ? m.opacity : 1, toneMapped: false });
      c.onBeforeCompile = (sh) => { sh.fragmentShader = sh.fragmentShader.replace('#include <dithering_fragment>', '#include <dithering_fragment>\\n\\tgl_FragColor = vec4(1.0);'); };
      c.customProgramCacheKey = () => 'lit-compare-cover';
      return c;
    };
    root.traverse((o) => {
      if (!o.material) return;
      saved.set(o, o.material);
      o.material = Array.isArray(o.material) ? o.material.map(cover) : cover(o.material);
    });
    scene.background = new THREE.Color(0x000000);
    scene.environment = null;
    renderer.render(scene, cam);
    gl.readPixels(0, 0, size, size, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const cov = flipRows(px, 1);
    for (const [o, m] of saved) { const t = o.material; (Array.isArray(t) ? t : [t]).forEach((x) => x.dispose()); o.material = m; }
    scene.remove(root);
    return { rgb: b64(rgb), cov: b64(cov) };
  },
};
window.litReady = true;
</script></body></html>`;

async function routeFiles(page, files) {
  await page.route(ORIGIN + '/**', async (route) => {
    const url = new URL(route.request().url());
    const p = decodeURIComponent(url.pathname);
    if (p === '/' || p === '/index.html') return route.fulfill({ status: 200, contentType: 'text/html', body: PAGE });
    if (files[p]) return route.fulfill({ status: 200, contentType: 'model/gltf-binary', body: files[p] });
    if (p.startsWith('/three/')) {
      const f = path.resolve(THREE_DIR, '.' + p.slice('/three'.length));
      if (f.startsWith(THREE_DIR + path.sep) && fs.existsSync(f) && fs.statSync(f).isFile()) {
        return route.fulfill({ status: 200, contentType: MIME[path.extname(f)] || 'application/octet-stream', body: fs.readFileSync(f) });
      }
    }
    return route.fulfill({ status: 404, body: 'not found' });
  });
}

// Grows a 0/1 mask by `r` px (disc).
function dilate(mask, w, h, r) {
  if (r <= 0) return mask;
  const offs = [];
  for (let dy = -r; dy <= r; dy++) for (let dx = -r; dx <= r; dx++) if (dx * dx + dy * dy <= r * r) offs.push([dx, dy]);
  const out = new Uint8Array(w * h);
  for (let y = 0; y < h; y++) for (let x = 0; x < w; x++) {
    if (!mask[y * w + x]) continue;
    for (const [dx, dy] of offs) {
      const xx = x + dx, yy = y + dy;
      if (xx >= 0 && yy >= 0 && xx < w && yy < h) out[yy * w + xx] = 1;
    }
  }
  return out;
}

function toPng(rgb, w, h) {
  const png = new pngjs.PNG({ width: w, height: h });
  for (let i = 0; i < w * h; i++) {
    png.data[4 * i] = rgb[3 * i]; png.data[4 * i + 1] = rgb[3 * i + 1]; png.data[4 * i + 2] = rgb[3 * i + 2]; png.data[4 * i + 3] = 255;
  }
  return pngjs.PNG.sync.write(png);
}

// Compares one view. Returns the figures and a diff picture (RGB): compared pixels dimmed grey with the
// difference in red (x4), masked pixels blue, background black.
export function compareView(a, b, covA, covB, w, h, { maskColour = null, maskTolerance = 24, maskDilate = 4, other = null } = {}) {
  const n = w * h;
  let mask = new Uint8Array(n);
  if (other) {
    // The same paint in another colour: where the two exports' renders differ is the paint.
    for (let i = 0; i < n; i++)
      for (let k = 0; k < 3; k++) if (Math.abs(b[3 * i + k] - other[3 * i + k]) > 8) mask[i] = 1;
    mask = dilate(mask, w, h, maskDilate);
  } else if (maskColour) {
    for (let i = 0; i < n; i++) {
      if (!covB[i]) continue;
      const d = Math.max(Math.abs(b[3 * i] - maskColour[0]), Math.abs(b[3 * i + 1] - maskColour[1]), Math.abs(b[3 * i + 2] - maskColour[2]));
      if (d <= maskTolerance) mask[i] = 1;
    }
    mask = dilate(mask, w, h, maskDilate);
  }
  let se = 0, compared = 0, masked = 0, differing = 0;
  const diff = new Uint8Array(n * 3);
  for (let i = 0; i < n; i++) {
    if (!covA[i] && !covB[i]) continue;
    if (mask[i]) { masked++; diff[3 * i + 2] = 255; continue; }
    compared++;
    let m = 0;
    for (let k = 0; k < 3; k++) { const d = a[3 * i + k] - b[3 * i + k]; se += d * d; if (Math.abs(d) > m) m = Math.abs(d); }
    if (m > DIFF_LEVELS) differing++;
    const g = (a[3 * i] + a[3 * i + 1] + a[3 * i + 2]) / 9;
    diff[3 * i] = Math.min(255, g + 4 * m); diff[3 * i + 1] = g; diff[3 * i + 2] = g;
  }
  let psnr = null;
  if (compared > 0) {
    const mse = se / (3 * compared);
    psnr = mse === 0 ? PSNR_CAP : Math.min(PSNR_CAP, 10 * Math.log10(255 * 255 / mse));
    psnr = Math.round(psnr * 100) / 100;
  }
  return { psnr, diff_frac: compared ? Math.round(differing / compared * 1e5) / 1e5 : 0, compared_px: compared, masked_px: masked, diff };
}

// origBytes, exportBytes: GLB contents (Buffer / Uint8Array). opts: {size=512, views=4, maskColour=[r,g,b]|null,
// maskTolerance=24, maskDilate=4, out=DIR|null, browser (a playwright Browser to reuse), timeout=60000}.
export async function litCompare(origBytes, exportBytes, opts = {}) {
  const size = opts.size || 512;
  const nviews = Math.max(1, Math.min(VIEW_NAMES.length, opts.views || 4));
  const browser = opts.browser || await chromium.launch(LAUNCH);
  const ctx = await browser.newContext({ viewport: { width: size, height: size }, deviceScaleFactor: 1 });
  try {
    const page = await ctx.newPage();
    page.setDefaultTimeout(opts.timeout || 60000);
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
    const files = { '/orig.glb': Buffer.from(origBytes), '/export.glb': Buffer.from(exportBytes) };
    if (opts.maskFrom) files['/other.glb'] = Buffer.from(opts.maskFrom);
    await routeFiles(page, files);
    await page.goto(ORIGIN + '/index.html');
    await page.waitForFunction(() => window.litReady === true, null, { timeout: 20000 }).catch((e) => { throw new Error(`lit_compare page did not start: ${errors.join('; ') || e.message}`); });
    await page.evaluate((n) => window.lit.setup(n), size);
    const info = {};
    for (const name of opts.maskFrom ? ['orig', 'export', 'other'] : ['orig', 'export']) {
      info[name] = await page.evaluate(([nm, u]) => window.lit.load(nm, u), [name, `${ORIGIN}/${name}.glb`])
        .catch((e) => { throw new Error(`loading the ${name === 'orig' ? 'original' : 'export'}: ${e.message.split('\n')[0]}`); });
    }
    await page.evaluate(() => window.lit.frame('orig'));
    if (opts.out) fs.mkdirSync(opts.out, { recursive: true });
    const views = [];
    for (let v = 0; v < nviews; v++) {
      const view = VIEW_NAMES[v];
      const [ra, rb] = [await page.evaluate((vw) => window.lit.render('orig', vw), view), await page.evaluate((vw) => window.lit.render('export', vw), view)];
      const dec = (s) => new Uint8Array(Buffer.from(s, 'base64'));
      const a = dec(ra.rgb), b = dec(rb.rgb), ca = dec(ra.cov), cb = dec(rb.cov);
      const other = opts.maskFrom ? dec((await page.evaluate((vw) => window.lit.render('other', vw), view)).rgb) : null;
      const r = compareView(a, b, ca, cb, size, size, { ...opts, other });
      let covOrig = 0, covExport = 0;
      for (let i = 0; i < ca.length; i++) { if (ca[i]) covOrig++; if (cb[i]) covExport++; }
      if (opts.out) {
        fs.writeFileSync(path.join(opts.out, `orig_${v}.png`), toPng(a, size, size));
        fs.writeFileSync(path.join(opts.out, `export_${v}.png`), toPng(b, size, size));
        fs.writeFileSync(path.join(opts.out, `diff_${v}.png`), toPng(r.diff, size, size));
      }
      views.push({ view, psnr: r.psnr, diff_frac: r.diff_frac, compared_px: r.compared_px, masked_px: r.masked_px, orig_px: covOrig, export_px: covExport });
    }
    const ps = views.map((x) => x.psnr).filter((x) => x !== null);
    const res = {
      views,
      min_psnr: ps.length ? Math.min(...ps) : null,
      mean_psnr: ps.length ? Math.round(ps.reduce((s, x) => s + x, 0) / ps.length * 100) / 100 : null,
    };
    Object.defineProperty(res, 'info', { value: info, enumerable: false });
    Object.defineProperty(res, 'errors', { value: errors, enumerable: false });
    return res;
  } finally {
    await ctx.close().catch(() => {});
    if (!opts.browser) await browser.close().catch(() => {});
  }
}

function parseArgs(argv) {
  const o = { files: [], size: 512, views: 4, maskColour: null, maskTolerance: 24, maskDilate: 4, out: null };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const val = () => { if (i + 1 >= argv.length) throw new Error(`${a} needs a value`); return argv[++i]; };
    if (a === '--out') o.out = val();
    else if (a === '--size') o.size = parseInt(val(), 10);
    else if (a === '--views') o.views = parseInt(val(), 10);
    else if (a === '--mask-colour' || a === '--mask-color') {
      const c = val().replace(/^#/, '');
      o.maskColour = /^[0-9a-f]{6}$/i.test(c) ? [0, 2, 4].map((k) => parseInt(c.slice(k, k + 2), 16)) : c.split(',').map(Number);
      if (o.maskColour.length !== 3 || o.maskColour.some((x) => !(x >= 0 && x <= 255))) throw new Error('--mask-colour wants r,g,b (0-255) or rrggbb');
    } else if (a === '--mask-tolerance') o.maskTolerance = Number(val());
    else if (a === '--mask-dilate') o.maskDilate = parseInt(val(), 10);
    else if (a === '--mask-from') o.maskFrom = fs.readFileSync(val());
    else if (a === '-h' || a === '--help') o.help = true;
    else if (a.startsWith('--')) throw new Error(`unknown option ${a}`);
    else o.files.push(a);
  }
  if (!(o.size >= 16 && o.size <= 4096)) throw new Error('--size must be 16..4096');
  return o;
}

if (process.argv[1] && import.meta.url === pathToFileURL(path.resolve(process.argv[1])).href) {
  let o;
  try { o = parseArgs(process.argv.slice(2)); } catch (e) { console.error(`lit_compare: ${e.message}`); process.exit(2); }
  if (o.help || o.files.length !== 2) {
    const src = fs.readFileSync(fileURLToPath(import.meta.url), 'utf8').split('\n');
    const text = src.slice(0, src.findIndex((l) => !l.startsWith('//'))).map((l) => l.slice(3)).join('\n');
    if (o.help) console.log(text); else console.error(text);
    process.exit(o.help ? 0 : 2);
  }
  try {
    const res = await litCompare(fs.readFileSync(o.files[0]), fs.readFileSync(o.files[1]), o);
    console.log(JSON.stringify(res));
  } catch (e) {
    console.error(`lit_compare: ${e.message}`);
    process.exit(1);
  }
}
