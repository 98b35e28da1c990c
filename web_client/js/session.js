// The WebSocket session of one document (protocol/PROTOCOL.md §9): handshake, snapshot, binary
// frames (MESH, PATCH, FACES, EDGES), deltas, presence, requests with ids, automatic reconnect.
// It decodes frames and hands them to the callbacks; it computes no paint.

const KIND_MESH = 1, KIND_PATCH = 2, KIND_FACES = 3, KIND_EDGES = 4, KIND_LOOK = 5;

function parseHeader(ab) {
  if (ab.byteLength < 16) throw new Error('binary message shorter than its header');
  const d = new DataView(ab);
  if (d.getUint8(0) !== 0x43 || d.getUint8(1) !== 0x48) throw new Error('binary message without the "CH" magic');
  if (d.getUint8(2) !== 1) throw new Error('binary format version ' + d.getUint8(2) + ' (this client speaks 1)');
  return { kind: d.getUint8(3), seq: d.getUint32(4, true), a: d.getUint32(8, true), b: d.getUint32(12, true) };
}

// FACES (§9.3): u32 face[n], u32 patch[n], f32 uv[6n], f32 q[3n] from offset 16.
function parseFaces(ab, h) {
  const n = h.a;
  if (ab.byteLength !== 16 + 44 * n) throw new Error(`FACES of ${n} faces has ${ab.byteLength} bytes`);
  return {
    n, seq: h.seq, snapshot: (h.b & 1) !== 0,
    face: new Uint32Array(ab, 16, n),
    patch: new Uint32Array(ab, 16 + 4 * n, n),
    uv: new Float32Array(ab, 16 + 8 * n, 6 * n),
    q: new Float32Array(ab, 16 + 32 * n, 3 * n),
  };
}

// Packed FACES (§9.3, flag bit 1): zlib of the same 44 n bytes rearranged (ids as differences,
// floats as byte planes). Returns the plain message (header + body), byte for byte.
async function unpackFaces(ab, h) {
  const n = h.a;
  const stream = new Blob([new Uint8Array(ab, 16)]).stream().pipeThrough(new DecompressionStream('deflate'));
  const t = new Uint8Array(await new Response(stream).arrayBuffer());
  if (t.byteLength !== 44 * n) throw new Error(`packed FACES of ${n} faces unpacks to ${t.byteLength} bytes`);
  const out = new ArrayBuffer(16 + 44 * n);
  const o = new Uint8Array(out);
  o.set(new Uint8Array(ab, 0, 16));
  new DataView(out).setUint32(12, h.b & ~2, true);
  const src = new DataView(t.buffer, t.byteOffset, t.byteLength), dst = new DataView(out, 16);
  for (let a = 0; a < 2; ++a) {  // face, patch: running sums of the differences (mod 2^32)
    let prev = 0;
    for (let i = 0; i < n; ++i) {
      prev = (prev + src.getUint32(4 * (a * n + i), true)) >>> 0;
      dst.setUint32(4 * (a * n + i), prev, true);
    }
  }
  const planes = (offset, floats) => {
    for (let b = 0; b < 4; ++b) {
      const plane = t.subarray(offset + b * floats, offset + (b + 1) * floats);
      for (let i = 0; i < floats; ++i) o[16 + offset + 4 * i + b] = plane[i];
    }
  };
  planes(8 * n, 6 * n);
  planes(32 * n, 3 * n);
  return out;
}

// WebSocket close codes, named as PROTOCOL.md §9.6 names them (protocol/session_out.h CloseCode).
export const Close = {
  normal: 1000, going_away: 1001, lost: 1006, too_slow: 1008, damaged: 1011, try_again_later: 1013,
  moved: 4307, unknown_document: 4404, deleted: 4410,
};
const CLOSE_TEXT = {
  [Close.normal]: 'closed', [Close.going_away]: 'the server is shutting down', [Close.lost]: 'the connection was lost',
  [Close.too_slow]: 'the connection was too slow to keep up', [Close.unknown_document]: 'no such document',
  [Close.deleted]: 'this document was deleted', [Close.moved]: 'the document moved to another server',
  [Close.try_again_later]: 'the server cannot load or store the document just now',
  [Close.damaged]: 'the stored document is damaged (the server says why in its log)',
};

export class Session {
  // handlers: onWelcome(j), onMesh(h, bytes), onPatch(h, pngBytes) -> Promise|void, onFaces(faces),
  // onSnapshot(j), onDelta(j, faces), onPresence(j), onLeave(j), onRenamed(j), onError(j),
  // onStatus({state, text, retryIn}), onClosed(code, reason), onMoved() (another server holds the document now)
  constructor(doc, user, handlers) {
    this.doc = doc;
    this.user = user;
    this.h = handlers;
    this.ws = null;
    this.nextId = 1;
    this.waiting = new Map();   // request id -> {resolve, reject, timer}
    this.pendingFaces = null;   // FACES of a delta, applied when its text arrives
    this.attempt = 0;
    this.stopped = false;
    this.live = false;          // snapshot done
    this.seq = 0;
    this.chain = Promise.resolve();   // keeps message handling in arrival order across async decodes
  }

  url() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    let u = `${proto}//${location.host}/ws?doc=${encodeURIComponent(this.doc)}`;
    if (this.user) u += `&user=${encodeURIComponent(this.user)}`;
    return u;
  }

  connect() {
    if (this.stopped) return;
    this.live = false;
    this.pendingFaces = null;
    this.chain = Promise.resolve();
    this.h.onStatus?.({ state: 'connecting', text: this.attempt ? 'Reconnecting…' : 'Connecting…' });
    const ws = new WebSocket(this.url());
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    ws.onopen = () => { this.h.onStatus?.({ state: 'loading', text: 'Loading the model…' }); };
    ws.onmessage = (ev) => {
      if (ws !== this.ws) return;
      const data = ev.data;
      this.chain = this.chain.then(() => this.handle(data)).catch((e) => {
        console.error(e);
        this.h.onError?.({ code: 'client', reason: String(e.message || e) });
      });
    };
    ws.onclose = (ev) => {
      if (ws !== this.ws) return;
      this.ws = null;
      this.live = false;
      for (const [, w] of this.waiting) { clearTimeout(w.timer); w.reject(Object.assign(new Error('the connection closed before the server answered'), { code: 'offline' })); }
      this.waiting.clear();
      const code = ev.code;
      if (code === Close.unknown_document || code === Close.deleted) {
        this.stopped = true;
        this.h.onClosed?.(code, CLOSE_TEXT[code]);
        this.h.onStatus?.({ state: 'closed', text: CLOSE_TEXT[code] });
        return;
      }
      if (this.stopped) return;
      // Moved (PROTOCOL.md §9.10): another server holds the document now; the router sends the
      // new connection there, so reconnect at once (the snapshot brings everything back).
      if (code === Close.moved) {
        this.attempt = 0;
        this.h.onMoved?.();
        this.h.onStatus?.({ state: 'connecting', text: 'The document moved to another server; reconnecting…' });
        this.retryTimer = setTimeout(() => this.connect(), 50);
        return;
      }
      const delay = Math.min(10000, 500 * Math.pow(2, this.attempt));
      this.attempt++;
      const why = CLOSE_TEXT[code] || `the connection closed (${code})`;
      this.h.onStatus?.({ state: 'offline', text: `Offline: ${why}. Reconnecting in ${Math.round(delay / 1000)} s…`, retryIn: delay });
      this.retryTimer = setTimeout(() => this.connect(), delay);
    };
  }

  // Drops the connection and reconnects at once; the new snapshot replaces the state.
  resync() {
    if (!this.ws) return;
    const ws = this.ws;
    this.ws = null;
    ws.close(1000);
    for (const [, w] of this.waiting) { clearTimeout(w.timer); w.reject(Object.assign(new Error('resynchronising with the server'), { code: 'offline' })); }
    this.waiting.clear();
    this.attempt = 0;
    this.connect();
  }

  retryNow() {
    if (this.ws || this.stopped) return;
    clearTimeout(this.retryTimer);
    this.connect();
  }

  close() {
    this.stopped = true;
    clearTimeout(this.retryTimer);
    if (this.ws) { const ws = this.ws; this.ws = null; ws.close(1000); }
  }

  async handle(data) {
    if (data instanceof ArrayBuffer) {
      const h = parseHeader(data);
      if (h.kind === KIND_MESH) return this.h.onMesh?.(h, new Int8Array(data, 16));
      if (h.kind === KIND_PATCH) return this.h.onPatch?.(h, new Uint8Array(data, 16));
      if (h.kind === KIND_LOOK) return this.h.onLook?.(h, new Uint8Array(data, 16));
      if (h.kind === KIND_FACES) {
        const f = (h.b & 2) ? parseFaces(await unpackFaces(data, h), { ...h, b: h.b & ~2 }) : parseFaces(data, h);
        if (f.snapshot) { this.h.onFaces?.(f); return; }
        this.pendingFaces = f;
        return;
      }
      if (h.kind === KIND_EDGES) {
        // Boundary edges of every face (§9.3): one byte per face, bit k for edge k, deflated.
        const stream = new Blob([new Uint8Array(data, 16)]).stream().pipeThrough(new DecompressionStream('deflate'));
        const masks = new Uint8Array(await new Response(stream).arrayBuffer());
        if (masks.length !== h.a) throw new Error(`EDGES of ${h.a} faces inflates to ${masks.length} bytes`);
        return this.h.onEdges?.(masks);
      }
      return;   // a binary kind this client does not know: ignored (§1)
    }
    let j;
    try { j = JSON.parse(data); } catch (e) { throw new Error('the server sent text that is not JSON'); }
    switch (j.type) {
      case 'welcome':
        this.attempt = 0;
        this.seq = j.seq;
        this.h.onWelcome?.(j);
        break;
      case 'snapshot':
        this.live = true;
        this.h.onStatus?.({ state: 'online', text: 'Connected' });
        return this.h.onSnapshot?.(j);
      case 'delta': {
        const f = this.pendingFaces;
        this.pendingFaces = null;
        // Every delta after the snapshot's seq arrives, in order, each with its FACES (§9.5).
        // Anything else means this copy has drifted from the server's: start over from a fresh
        // snapshot rather than show a state nobody else has.
        if (!f || f.seq !== j.seq || j.seq !== this.seq + 1) {
          console.error(`delta ${j.seq} after ${this.seq}${f ? '' : ' without its faces'}: resynchronising`);
          this.resync();
          return;
        }
        this.seq = j.seq;
        return this.h.onDelta?.(j, f);
      }
      case 'refine': this.h.onRefine?.(j); break;   // before the FACES that name the new faces
      case 'presence': this.h.onPresence?.(j); break;
      case 'leave': this.h.onLeave?.(j); break;
      case 'renamed': this.h.onRenamed?.(j); break;
      case 'settings': this.h.onSettings?.(j); break;
      case 'undo_depth': this.h.onUndoDepth?.(j); break;
      // "moved" and "unavailable" (PROTOCOL.md §9.8, §9.10) are followed by their close code,
      // which reconnects; only a deletion ends the session here.
      case 'closed': if (j.reason === 'deleted') this.h.onStatus?.({ state: 'closed', text: 'This document was deleted' }); break;
      case 'error':
      case 'ack':
      case 'pick':
      case 'hash':
      case 'pong': {
        const w = j.id != null ? this.waiting.get(j.id) : null;
        if (w) {
          this.waiting.delete(j.id);
          clearTimeout(w.timer);
          if (j.type === 'error') w.reject(Object.assign(new Error(j.reason || j.code), { code: j.code, reply: j }));
          else w.resolve(j);
        } else if (j.type === 'error') this.h.onError?.(j);
        break;
      }
      default: break;   // unknown types are ignored (§1)
    }
  }

  get open() { return !!this.ws && this.ws.readyState === WebSocket.OPEN; }

  send(obj) {
    if (!this.open) return false;
    this.ws.send(JSON.stringify(obj));
    return true;
  }

  // Sends a request with a fresh id; resolves with the reply (ack, pick, hash, pong), rejects on error.
  request(obj, timeoutMs = 60000) {
    const id = this.nextId++;
    return new Promise((resolve, reject) => {
      if (!this.send({ ...obj, id })) return reject(Object.assign(new Error('not connected'), { code: 'offline' }));
      const timer = setTimeout(() => { this.waiting.delete(id); reject(Object.assign(new Error('the server did not answer'), { code: 'timeout' })); }, timeoutMs);
      this.waiting.set(id, { resolve, reject, timer });
    });
  }
}
