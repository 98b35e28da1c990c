import WebSocket from 'ws';
const ws = new WebSocket(`ws://127.0.0.1:8931/ws?doc=sample`);
let cam = null, t0 = 0, n = 0; const times = [];
ws.on('message', (data, bin) => {
  if (bin) return;
  const j = JSON.parse(data.toString());
  if (j.type === 'snapshot') go();
  if (j.type === 'delta' && t0) { times.push(['delta', (performance.now() - t0).toFixed(1), j.apply_ms]); }
  if (j.type === 'ack' && t0) { times.push(['ack', (performance.now() - t0).toFixed(1)]); if (++n < 6) setTimeout(go, 100); else { console.log(JSON.stringify(times)); process.exit(0); } }
});
function go() {
  const view = [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,-3,1];
  const f = 1 / Math.tan(17.5 * Math.PI / 180), a = 876 / 732, nr = 0.1, fr = 10;
  const proj = [f / a,0,0,0, 0,f,0,0, 0,0,(fr + nr) / (nr - fr),-1, 0,0,2 * fr * nr / (nr - fr),0];
  t0 = performance.now();
  ws.send(JSON.stringify({ type: 'op', id: n + 1, op: { op: 'stroke', camera: { view, proj, width: 876, height: 732 }, points: [[420 + 5 * n, 400], [470, 410]], radius: 6, color: '#ff0000' } }));
}
