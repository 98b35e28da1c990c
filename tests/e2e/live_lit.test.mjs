// The live view shows the material (docs/painting.md "The live view shows the material"): the
// client's lit view of a glTF document against three.js's own rendering of the original file
// (GLTFLoader's materials, the same renderer, camera, studio light and tone mapping, in the same
// page), and "colour only" a toggle away. The original is loaded beside the model, each drawn
// alone; PSNR over RGB where either covers the canvas (its alpha).
import fs from 'node:fs';
import path from 'node:path';
import pngjs from 'pngjs';
import { MESHES, SHOTS, createDoc, openDoc, check, settle } from './lib.mjs';

// In the page: the view (model hidden) with the original file, then the model alone; both as
// RGBA rows from readPixels, compared there. Returns {psnr, covered}.
async function againstOriginal(page, file, label) {
  const b64 = fs.readFileSync(path.join(MESHES, file)).toString('base64');
  return page.evaluate(async ([b64, dump]) => {
    const THREE = await import('three');
    const { GLTFLoader } = await import('three/addons/loaders/GLTFLoader.js');
    const view = await import('/js/view.js');
    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
    const gltf = await new GLTFLoader().parseAsync(bytes.buffer, '');
    const root = gltf.scene;
    const { renderer, scene, camera, model } = view;
    const gl = renderer.getContext();
    const W = gl.drawingBufferWidth, H = gl.drawingBufferHeight;
    const grab = () => { renderer.render(scene, camera); const px = new Uint8Array(W * H * 4); gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px); return px; };
    const ours = grab();
    model.mesh.visible = false;
    scene.add(root);
    const theirs = grab();
    scene.remove(root);
    model.mesh.visible = true;
    let se = 0, n = 0;
    for (let i = 0; i < ours.length; i += 4) {
      if (ours[i + 3] === 0 && theirs[i + 3] === 0) continue;
      n++;
      for (let k = 0; k < 3; k++) { const d = ours[i + k] - theirs[i + k]; se += d * d; }
    }
    const mse = se / Math.max(1, 3 * n);
    const b64of = (px) => { let s = ''; for (let i = 0; i < px.length; i += 0x8000) s += String.fromCharCode.apply(null, px.subarray(i, i + 0x8000)); return btoa(s); };
    return { psnr: mse === 0 ? 99 : 10 * Math.log10(255 * 255 / mse), covered: n, W, H, ...(dump ? { ours: b64of(ours), theirs: b64of(theirs) } : {}) };
  }, [b64, !!SHOTS]).then((r) => {
    if (SHOTS) for (const k of ['ours', 'theirs']) {
      const png = new pngjs.PNG({ width: r.W, height: r.H });
      const src = Buffer.from(r[k], 'base64');
      for (let y = 0; y < r.H; y++) src.copy(png.data, y * r.W * 4, (r.H - 1 - y) * r.W * 4, (r.H - y) * r.W * 4);
      fs.writeFileSync(path.join(SHOTS, `live-lit-${path.basename(file, '.glb')}-${label}-${k}.png`), pngjs.PNG.sync.write(png));
    }
    return r;
  });
}

const setShading = (page, mode) => page.locator('#shading').selectOption(mode).then(() => settle(page));

export const tests = [
  {
    name: 'the lit view shows a glTF as three.js shows the file; colour only is a toggle away',
    async run(browser) {
      const rows = [];
      // Maps (normal, metallic-roughness, occlusion, emission), authored normals, vertex colours,
      // a mirrored node, emissive strength.
      // What is left is the atlas's sampling (no mip levels: up to 4 x 4 taps across a pixel's
      // footprint, against three.js's trilinear mipmaps: fine detail and edges), 16-bit positions
      // and 12-bit normals. EmissiveStrengthTest's backdrop repeats its grid 16 times over faces
      // wider than a patch holds, which stay clamped (docs/painting.md "Known limits"): its lines
      // are missing, about 2 dB.
      for (const [file, min] of [['gltf/DamagedHelmet.glb', 28], ['gltf/Duck.glb', 28], ['gltf/VertexColorTest.glb', 28],
        ['gltf/NegativeScaleTest.glb', 28], ['gltf/EmissiveStrengthTest.glb', 26]]) {
        const doc = await createDoc(file);
        const page = await openDoc(browser, doc.id, { query: 'shading=lit' });
        await page.waitForFunction(() => window.chameleon.lookShown, null, { timeout: 30000 });
        await settle(page);
        for (const view of ['front', 'right']) {
          await page.locator(`[data-view="${view}"]`).click();
          await settle(page);
          const lit = await againstOriginal(page, file, view + '-lit');
          await setShading(page, 'flat');
          const flat = await againstOriginal(page, file, view + '-flat');
          await setShading(page, 'lit');
          rows.push({ file, view, lit: +lit.psnr.toFixed(1), colourOnly: +flat.psnr.toFixed(1), px: lit.covered });
          console.log(`  ${file} ${view}: lit ${lit.psnr.toFixed(1)} dB, colour only ${flat.psnr.toFixed(1)} dB against the file in three.js (${lit.covered} px)`);
          check(lit.covered > 5000, `${file} ${view}: the model covers only ${lit.covered} px`);
          check(lit.psnr >= min, `${file} ${view}: the lit view is ${lit.psnr.toFixed(1)} dB from the file as three.js shows it (need ${min})`);
          check(lit.psnr > flat.psnr + 3, `${file} ${view}: lit ${lit.psnr.toFixed(1)} dB is not nearer the file than colour only (${flat.psnr.toFixed(1)} dB)`);
        }
        check(page.errors.length === 0, 'page errors: ' + page.errors.join(' | '));
        await page.context().close();
      }
    },
  },
];
