// A Node client of the paint server, written from protocol/PROTOCOL.md §9 alone: joins the public
// "sample" document (or DOC), decodes the snapshot (Draco mesh with npm draco3d, PNG patches with npm pngjs,
// FACES), checks the state hash against the server's, paints (dunk), applies the delta, undoes it,
// and checks again. Prints "ok" and exits 0 on success.
//
//   node tests/node/snapshot_client.mjs PORT [MESH.obj|-] [DOC]   (needs: npm install ws draco3d pngjs)
import fs from 'node:fs';
import zlib from 'node:zlib';
import WebSocket from 'ws';
import draco3d from 'draco3d';
import pngjs from 'pngjs';

const port = Number(process.argv[2] || 8080);
const objPath = process.argv[3] && process.argv[3] !== '-' ? process.argv[3] : null;
const docId = process.argv[4] || 'sample';
const fail = (msg) => { console.error('snapshot_client: ' + msg); process.exit(1); };
setTimeout(() => fail('timed out'), 60000).unref();

const decoderModule = await draco3d.createDecoderModule({});

// ---- FNV-1a 64 (PROTOCOL.md §9.4) ----
const FNV_PRIME = 0x100000001b3n, MASK = (1n << 64n) - 1n;
function fnv(h, bytes) {
  for (let i = 0; i < bytes.length; ++i) h = ((h ^ BigInt(bytes[i])) * FNV_PRIME) & MASK;
  return h;
}
const u64 = (v) => { const b = new Uint8Array(8); new DataView(b.buffer).setBigUint64(0, BigInt(v), true); return b; };
const i32x2 = (a, b) => { const u = new Uint8Array(8); const d = new DataView(u.buffer); d.setInt32(0, a, true); d.setInt32(4, b, true); return u; };

// ---- client state ----
const state = { faces: 0, patch: null, uvq: null, patches: new Map(), seq: 0, pending: null };
const copy = (buf) => { const ab = new ArrayBuffer(buf.length); new Uint8Array(ab).set(buf); return ab; };

function header(ab) {
  const d = new DataView(ab);
  if (d.getUint8(0) !== 0x43 || d.getUint8(1) !== 0x48) fail('bad magic');
  if (d.getUint8(2) !== 1) fail('bad binary version');
  return { kind: d.getUint8(3), seq: d.getUint32(4, true), a: d.getUint32(8, true), b: d.getUint32(12, true) };
}

// Packed FACES (flag bit 1): zlib of the 44 n bytes with face and patch ids as differences and
// the uv and q floats as four byte planes each; unpacked here to the plain layout.
async function unpackFaces(ab, h) {
  const n = h.a;
  const z = new Uint8Array(ab, 16);
  const t = new Uint8Array(await new Response(new Blob([z]).stream().pipeThrough(new DecompressionStream('deflate'))).arrayBuffer());
  if (t.length !== 44 * n) fail(`packed FACES unpacks to ${t.length} bytes, not 44*${n}`);
  const out = new ArrayBuffer(16 + 44 * n);
  const o = new Uint8Array(out);
  o.set(new Uint8Array(ab, 0, 16));
  const s = new DataView(t.buffer, t.byteOffset), d = new DataView(out, 16);
  for (let a = 0; a < 2; ++a) {
    let prev = 0;
    for (let i = 0; i < n; ++i) { prev = (prev + s.getUint32(4 * (a * n + i), true)) >>> 0; d.setUint32(4 * (a * n + i), prev, true); }
  }
  for (const [offset, floats] of [[8 * n, 6 * n], [32 * n, 3 * n]])
    for (let i = 0; i < floats; ++i) for (let b = 0; b < 4; ++b) o[16 + offset + 4 * i + b] = t[offset + b * floats + i];
  return out;
}

function decodeFaces(ab, h) {
  const n = h.a;
  if (ab.byteLength !== 16 + 44 * n) fail(`FACES size ${ab.byteLength} != 16 + 44*${n}`);
  return {
    face: new Uint32Array(ab, 16, n), patch: new Uint32Array(ab, 16 + 4 * n, n),
    uv: new Uint8Array(ab, 16 + 8 * n, 24 * n), q: new Uint8Array(ab, 16 + 32 * n, 12 * n), n,
    snapshot: (h.b & 1) !== 0, seq: h.seq,
  };
}

function applyFaces(f) {
  for (let i = 0; i < f.n; ++i) {
    const face = f.face[i];
    if (face >= state.faces) fail(`face ${face} out of range`);
    state.patch[face] = f.patch[i];
    state.uvq.set(f.uv.subarray(24 * i, 24 * i + 24), 36 * face);
    state.uvq.set(f.q.subarray(12 * i, 12 * i + 12), 36 * face + 24);
    if (!state.patches.has(f.patch[i])) fail(`face ${face} points at patch ${f.patch[i]} never sent`);
  }
}

function localHash() {
  let h = 0xcbf29ce484222325n;
  const used = new Set();
  for (let f = 0; f < state.faces; ++f) {
    h = fnv(h, u64(state.patch[f]));
    h = fnv(h, state.uvq.subarray(36 * f, 36 * f + 36));
    used.add(state.patch[f]);
  }
  for (const id of [...used].sort((a, b) => a - b)) {
    const p = state.patches.get(id);
    h = fnv(h, u64(id));
    h = fnv(h, i32x2(p.width, p.height));
    h = fnv(h, p.data);
  }
  return h.toString(16).padStart(16, '0');
}

function decodeMesh(ab, h) {
  const M = decoderModule;
  const decoder = new M.Decoder();
  const mesh = new M.Mesh();
  const bytes = new Int8Array(ab, 16);
  const status = decoder.DecodeArrayToMesh(bytes, bytes.length, mesh);
  if (!status.ok()) fail('draco: ' + status.error_msg());
  if (mesh.num_faces() !== h.a) fail(`draco faces ${mesh.num_faces()} != header ${h.a}`);
  if (mesh.num_points() !== h.b) fail(`draco points ${mesh.num_points()} != header ${h.b}`);
  const faces = new Uint32Array(3 * mesh.num_faces());
  const ia = new M.DracoInt32Array();
  for (let f = 0; f < mesh.num_faces(); ++f) {
    decoder.GetFaceFromMesh(mesh, f, ia);
    for (let k = 0; k < 3; ++k) faces[3 * f + k] = ia.GetValue(k);
  }
  M.destroy(ia); M.destroy(mesh); M.destroy(decoder);
  return faces;
}

// ---- session ----
const ws = new WebSocket(`ws://127.0.0.1:${port}/ws?doc=${docId}`);
const texts = [];
let waiter = null;
ws.on('error', (e) => fail('ws: ' + e.message));
// Messages are handled one after another, in arrival order (unpacking FACES is asynchronous).
let chain = Promise.resolve();
ws.on('message', (data, isBinary) => { chain = chain.then(() => handle(data, isBinary)).catch((e) => fail(String(e))); });
async function handle(data, isBinary) {
  if (isBinary) {
    const ab = copy(data);  // ws hands out a Buffer that may be a slice: copy so arrays are aligned
    const h = header(ab);
    if (h.kind === 1) {
      const faces = decodeMesh(ab, h);
      state.faces = h.a;
      state.patch = new Uint32Array(h.a);
      state.uvq = new Uint8Array(36 * h.a);
      if (objPath) {
        const ref = [];
        for (const line of fs.readFileSync(objPath, 'utf8').split('\n'))
          if (line.startsWith('f ')) for (const t of line.trim().split(/\s+/).slice(1, 4)) ref.push(parseInt(t, 10) - 1);
        if (ref.length !== faces.length) fail(`OBJ has ${ref.length / 3} faces, Draco ${faces.length / 3}`);
        for (let i = 0; i < ref.length; ++i) if (ref[i] !== faces[i]) fail(`face order differs at corner ${i}`);
      }
    } else if (h.kind === 2) {
      const bytes = Buffer.from(ab, 16);
      if (bytes[0] === 0xff && bytes[1] === 0xd8) fail(`patch ${h.a} is a JPEG (an imported JPEG texture): this tool reads PNG patches only`);
      const png = pngjs.PNG.sync.read(bytes);
      if (png.width !== (h.b & 0xffff) || png.height !== (h.b >>> 16)) fail('patch size mismatch');
      state.patches.set(h.a, { width: png.width, height: png.height, data: new Uint8Array(png.data) });
    } else if (h.kind === 3) {
      const f = (h.b & 2) ? decodeFaces(await unpackFaces(ab, h), { ...h, b: h.b & ~2 }) : decodeFaces(ab, h);
      if (f.snapshot) { applyFaces(f); state.seq = f.seq; } else state.pending = f;
    } else if (h.kind === 4) {
      const t = zlib.inflateSync(Buffer.from(ab, 16));
      if (t.length !== h.a) fail(`EDGES of ${h.a} faces inflates to ${t.length} bytes`);
      state.edges = t;
    } else fail('unknown kind ' + h.kind);
    return;
  }
  const j = JSON.parse(data.toString('utf8'));
  if (j.type === 'error' && j.code === 'unknown_document') fail('unknown document ' + docId);
  if (j.type === 'delta') {
    if (j.seq !== state.seq + 1) fail(`delta ${j.seq} after ${state.seq}`);
    if (!state.pending || state.pending.seq !== j.seq) fail('delta without its FACES');
    applyFaces(state.pending);
    state.pending = null;
    state.seq = j.seq;
  }
  texts.push(j);
  if (waiter && waiter.pred(j)) { const w = waiter; waiter = null; w.resolve(j); }
}
const wait = (pred) => new Promise((resolve) => {
  const hit = texts.find(pred);
  if (hit) { texts.splice(texts.indexOf(hit), 1); return resolve(hit); }
  waiter = { pred, resolve };
});
const request = async (msg) => { ws.send(JSON.stringify(msg)); return wait((j) => j.id === msg.id); };

await new Promise((r) => ws.once('open', r));
const welcome = await wait((j) => j.type === 'welcome');
if (welcome.v !== 3) fail('session version ' + welcome.v);
await wait((j) => j.type === 'snapshot');
let h = await request({ type: 'hash', id: 1 });
if (h.hash !== localHash()) fail(`snapshot hash ${localHash()} != server ${h.hash}`);
const ack = await request({ type: 'op', id: 2, op: { op: 'dunk', color: '#336699' } });
if (ack.type !== 'ack') fail('dunk: ' + JSON.stringify(ack));
h = await request({ type: 'hash', id: 3 });
if (h.hash !== localHash()) fail(`after dunk: ${localHash()} != server ${h.hash}`);
const undo = await request({ type: 'op', id: 4, op: { op: 'undo' } });
if (undo.type !== 'ack') fail('undo: ' + JSON.stringify(undo));
h = await request({ type: 'hash', id: 5 });
if (h.hash !== localHash()) fail(`after undo: ${localHash()} != server ${h.hash}`);
const bad = await request({ type: 'op', id: 6, op: { op: 'stroke' } });
if (bad.type !== 'error' || !bad.code || !bad.reason) fail('bad op: ' + JSON.stringify(bad));
console.log(`ok: ${state.faces} faces, ${state.patches.size} patches, seq ${state.seq}, hash ${h.hash}`);
ws.close();
process.exit(0);
