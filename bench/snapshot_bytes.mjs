// Bytes of one document's snapshot on the wire, by kind (MESH, PATCH as PNG or JPEG, FACES, EDGES,
// JSON), as JSON: node bench/snapshot_bytes.mjs PORT DOC
import WebSocket from 'ws';

const [port, doc] = process.argv.slice(2);
const ws = new WebSocket(`ws://127.0.0.1:${port}/ws?doc=${doc}`, { headers: { Origin: `http://127.0.0.1:${port}` } });
const out = { mesh: 0, patch_png: 0, patch_jpeg: 0, patches: 0, faces: 0, edges: 0, json: 0 };
ws.on('error', (e) => { console.error('ws: ' + e.message); process.exit(1); });
ws.on('message', (data, isBinary) => {
  if (!isBinary) {
    out.json += data.length;
    if (JSON.parse(data.toString()).type === 'snapshot') {
      out.total = out.mesh + out.patch_png + out.patch_jpeg + out.faces + out.edges + out.json;
      console.log(JSON.stringify(out));
      ws.close();
    }
    return;
  }
  const kind = data[3];
  if (kind === 1) out.mesh += data.length;
  else if (kind === 2) { out.patches++; if (data[16] === 0xff && data[17] === 0xd8) out.patch_jpeg += data.length; else out.patch_png += data.length; }
  else if (kind === 3) out.faces += data.length;
  else if (kind === 4) out.edges += data.length;
});
