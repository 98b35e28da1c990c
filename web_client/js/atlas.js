// Client-side texture atlas: every patch the server sent is placed in one layer of a
// THREE.DataArrayTexture (a few 2048² layers) by a skyline packer and uploaded with a sub-image
// copy, so the whole model draws with one material and one draw call however many patches exist.
// When the layers are full, the atlas is first compacted (only patches some face uses are kept),
// then given more layers; either way onRelayout() tells the model to re-read the slots.
import * as THREE from 'three';

const PAD = 1;   // texels between patches (sampling is also clamped inside each patch)

class Skyline {
  constructor(w, h) { this.w = w; this.h = h; this.nodes = [{ x: 0, y: 0, w }]; this.used = 0; }

  // Bottom-left skyline: the lowest top edge, then the leftmost.
  insert(w, h) {
    let best = null;
    for (let i = 0; i < this.nodes.length; i++) {
      const x = this.nodes[i].x;
      if (x + w > this.w) break;
      let y = 0, left = w, j = i;
      while (left > 0) {
        y = Math.max(y, this.nodes[j].y);
        left -= this.nodes[j].w;
        j++;
      }
      if (y + h > this.h) continue;
      if (!best || y + h < best.y + best.h || (y + h === best.y + best.h && x < best.x)) best = { i, x, y, h };
    }
    if (!best) return null;
    const node = { x: best.x, y: best.y + h, w };
    this.nodes.splice(best.i, 0, node);
    for (let k = best.i + 1; k < this.nodes.length; k++) {
      const n = this.nodes[k], p = this.nodes[k - 1];
      if (n.x >= p.x + p.w) break;
      const shrink = p.x + p.w - n.x;
      n.x += shrink; n.w -= shrink;
      if (n.w <= 0) { this.nodes.splice(k, 1); k--; } else break;
    }
    for (let k = 0; k < this.nodes.length - 1; k++) {
      if (this.nodes[k].y === this.nodes[k + 1].y) {
        this.nodes[k].w += this.nodes[k + 1].w;
        this.nodes.splice(k + 1, 1);
        k--;
      }
    }
    this.used += w * h;
    return { x: best.x, y: best.y };
  }
}

export class Atlas {
  constructor(renderer, { size = 2048, layers = 1, maxLayers = 32 } = {}) {
    this.renderer = renderer;
    const max = renderer.capabilities.maxTextureSize || 2048;
    this.size = Math.min(size, max);
    this.maxLayers = maxLayers;
    this.patches = new Map();   // id -> {bitmap, w, h, slot|null}
    this.onRelayout = null;
    this.uploads = 0;
    this.alloc(layers);
  }

  // The largest patch side the atlas keeps at full resolution; bigger ones are scaled down at decode.
  get maxSide() { return this.size - 2 * PAD; }

  // An array texture of the atlas's size and `layers` layers, storage only.
  makeTexture(layers) {
    const tex = new THREE.DataArrayTexture(null, this.size, this.size, layers);
    tex.format = THREE.RGBAFormat;
    tex.type = THREE.UnsignedByteType;
    tex.minFilter = THREE.LinearFilter;
    tex.magFilter = THREE.LinearFilter;
    tex.generateMipmaps = false;
    tex.flipY = false;
    tex.premultiplyAlpha = false;
    tex.unpackAlignment = 1;
    tex.colorSpace = THREE.NoColorSpace;
    tex.source.dataReady = false;   // allocate storage only; patches arrive as sub-images
    tex.needsUpdate = true;
    this.renderer.initTexture(tex);
    return tex;
  }

  alloc(layers) {
    const tex = this.makeTexture(layers);
    // The material channels (PROTOCOL.md §4.1 "Material"), in the same slots: made when the
    // first patch that has them arrives, and again with the colour's layers.
    if (this.channels) {
      for (const t of this.channels) t.dispose();
      this.channels = [this.makeTexture(layers), this.makeTexture(layers)];
    }
    const old = this.texture;
    this.texture = tex;
    this.layers = layers;
    this.packers = [];
    for (let i = 0; i < layers; i++) this.packers.push(new Skyline(this.size, this.size));
    return old;
  }

  has(id) { return this.patches.has(id); }
  get(id) { return this.patches.get(id); }

  // `channels`: the patch's surface and emission bitmaps, or null (it has none).
  add(id, bitmap, w, h, channels = null) {
    this.patches.set(id, { bitmap, w: bitmap.width, h: bitmap.height, srcW: w, srcH: h, slot: null, channels });
  }

  free(id) {
    const p = this.patches.get(id);
    if (!p) return;
    this.patches.delete(id);
    p.bitmap.close?.();
    for (const c of p.channels || []) c.close?.();
  }

  tryPlace(p) {
    for (let l = 0; l < this.packers.length; l++) {
      const at = this.packers[l].insert(p.w + 2 * PAD, p.h + 2 * PAD);
      if (at) {
        p.slot = { layer: l, x: at.x + PAD, y: at.y + PAD, w: p.w, h: p.h };
        return true;
      }
    }
    return false;
  }

  upload(p) {
    const at = new THREE.Vector3(p.slot.x, p.slot.y, p.slot.layer);
    const src = new THREE.Texture(p.bitmap);
    src.flipY = false;
    this.renderer.copyTextureToTexture(src, this.texture, null, at);
    if (p.channels) {
      if (!this.channels) {
        this.channels = [this.makeTexture(this.layers), this.makeTexture(this.layers)];
        this.onChannels?.();
      }
      p.channels.forEach((b, k) => {
        const c = new THREE.Texture(b);
        c.flipY = false;
        this.renderer.copyTextureToTexture(c, this.channels[k], null, at);
      });
    }
    this.uploads++;
  }

  // Places (and uploads) the patch if it has no slot yet. `live(id)` says whether a face uses it;
  // it is asked only when the atlas must be compacted. Returns false if it had to relayout.
  ensure(id, live) {
    const p = this.patches.get(id);
    if (!p || p.slot) return true;
    if (this.tryPlace(p)) { this.upload(p); return true; }
    this.relayout(live, p);
    return false;
  }

  relayout(live, need) {
    let keep = [];
    for (const [id, p] of this.patches) {
      if (p === need || live(id)) keep.push(p);
      else { this.patches.delete(id); p.bitmap.close?.(); }
    }
    let area = 0;
    for (const p of keep) area += (p.w + 2 * PAD) * (p.h + 2 * PAD);
    let layers = this.layers;
    const cap = this.size * this.size;
    while (area > 0.7 * cap * layers && layers < this.maxLayers) layers++;
    for (;;) {
      if (layers !== this.layers) this.alloc(layers)?.dispose();
      else this.packers = this.packers.map(() => new Skyline(this.size, this.size));
      keep.sort((a, b) => b.h - a.h || b.w - a.w);
      let ok = true;
      for (const p of keep) { p.slot = null; if (!this.tryPlace(p)) { ok = false; break; } }
      if (ok || layers >= this.maxLayers) break;
      layers++;
    }
    for (const p of keep) if (p.slot) this.upload(p);
    this.onRelayout?.();
  }

  stats() {
    let used = 0;
    for (const k of this.packers) used += k.used;
    return { patches: this.patches.size, layers: this.layers, size: this.size, fill: used / (this.size * this.size * this.layers), uploads: this.uploads };
  }
}

// PNG (or, for an imported JPEG texture, JPEG: PROTOCOL.md §9.3) bytes -> ImageBitmap, straight
// alpha, no colour conversion; scaled down to fit maxSide.
// A patch with material channels comes as one PNG of its colour above each channel (PROTOCOL.md
// §9.3): the colour is the top w x h, the surface and emission channels the next two (`top`).
export function stackedHeight(bytes) {
  const png = bytes.length > 24 && bytes[0] === 0x89 && bytes[1] === 0x50 && bytes[12] === 0x49 && bytes[13] === 0x48;
  return png ? ((bytes[20] << 24) | (bytes[21] << 16) | (bytes[22] << 8) | bytes[23]) >>> 0 : 0;
}

export async function decodePatch(bytes, w, h, maxSide, top = 0) {
  const jpeg = bytes.length > 2 && bytes[0] === 0xff && bytes[1] === 0xd8;
  const blob = new Blob([bytes], { type: jpeg ? 'image/jpeg' : 'image/png' });
  const opts = { premultiplyAlpha: 'none', colorSpaceConversion: 'none' };
  if (w > maxSide || h > maxSide) {
    const s = Math.min(maxSide / w, maxSide / h);
    opts.resizeWidth = Math.max(1, Math.floor(w * s));
    opts.resizeHeight = Math.max(1, Math.floor(h * s));
    opts.resizeQuality = 'high';
  }
  if (!jpeg && stackedHeight(bytes) > h) return createImageBitmap(blob, 0, top * h, w, h, opts);
  return createImageBitmap(blob, opts);
}
