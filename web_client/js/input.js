// Input: the pointer paints with the left button (or does what the tool in hand does) and moves
// the camera with right / middle / Space / Alt, two fingers pinch and turn, the wheel zooms, and
// the keyboard has shortcuts for tools, views, size, undo and redo.
import { $, app } from './state.js';
import { canvas, model, rig, render, renderFeedback, hitTest } from './view.js';
import { toast, closeMenus, showPanel } from './ui.js';
import { canPaint, hoverPresence, undo, redo } from './session_view.js';
import { cycleShading, doFill, doPick, edges, moveBrushCursor, setCloneSource, setSize, setTool, showCloneReading, size, smoothing } from './tools.js';
import { CHUNK_MS, armPause, beginStroke, dropStroke, extendStroke, finishStroke, flushStroke, newStroke, penPressure,
         straightLine } from './stroke.js';

const input = app.input;

// ---- keyboard ------------------------------------------------------------------------------------
window.addEventListener('keydown', (e) => {
  const t = e.target;
  if (t instanceof HTMLInputElement && (t.type === 'text' || t.type === 'search' || !t.type)) return;
  if (e.key === 'Escape') { closeMenus(); $('keys').hidden = true; return; }
  if (e.key === '?') { $('keys').hidden = !$('keys').hidden; e.preventDefault(); return; }
  const mod = e.ctrlKey || e.metaKey;
  const k = e.key.toLowerCase();
  if (mod && k === 'z') { e.preventDefault(); if (e.shiftKey) redo(); else undo(); return; }
  if (mod && k === 'y') { e.preventDefault(); redo(); return; }
  if (mod) return;
  if (e.key === '[') { setSize(size() > 10 ? size() - Math.max(1, Math.round(size() * 0.15)) : size() - 1); e.preventDefault(); }
  else if (e.key === ']') { setSize(size() >= 10 ? size() + Math.max(1, Math.round(size() * 0.15)) : size() + 1); e.preventDefault(); }
  else if (k === 'b') setTool('brush');
  else if (k === 'l') setTool('laser');
  else if (k === 'f') setTool('fill');
  else if (k === 'x') setTool('eraser');
  else if (k === 'i') setTool('dropper');
  else if (k === 'e') setTool('edges');
  else if (k === 'r') setTool('blur');
  else if (k === 's') setTool('smudge');
  else if (k === 'c') setTool('clone');
  else if (k === 'd') $('btn-dunk').click();
  else if (k === 'm') cycleShading();
  else if (e.key >= '1' && e.key <= '6') rig.preset(['front', 'back', 'left', 'right', 'top', 'bottom'][Number(e.key) - 1]);
  else if (e.key === ' ') { input.spaceDown = true; canvas.classList.add('camera'); e.preventDefault(); }
});
window.addEventListener('keyup', (e) => { if (e.key === ' ') { input.spaceDown = false; canvas.classList.remove('camera'); } });

// ---- pointer ----------------------------------------------------------------------------------
function local(e) { return { x: e.offsetX, y: e.offsetY }; }

canvas.addEventListener('contextmenu', (e) => e.preventDefault());
// Small screens: touching the model closes the panel's sheet.
canvas.addEventListener('pointerdown', () => { if ($('panel').classList.contains('open')) showPanel(false); }, true);
canvas.addEventListener('pointerdown', (e) => {
  if (!canPaint()) return;   // still loading
  if (!app.ready && e.button === 0 && !app.input.offlineSaid) {
    // Offline: the stroke is kept and sent when the connection is back.
    app.input.offlineSaid = true;
    toast('Offline: what you paint now is kept and sent when the connection is back.', 'ok');
  }
  try { canvas.setPointerCapture(e.pointerId); } catch (err) { /* a synthetic or vanished pointer */ }
  const p = local(e);
  input.pointers.set(e.pointerId, p);
  if (input.pointers.size === 2) {
    // A second finger: the gesture is a pinch; a stroke just begun is dropped.
    const painting = input.drag && input.drag.kind === 'paint';
    if (painting && input.stroke && !input.stroke.sentAny) dropStroke();
    else if (painting) finishStroke();
    const [a, b] = [...input.pointers.values()];
    input.drag = { kind: 'pinch', dist: Math.hypot(a.x - b.x, a.y - b.y), mid: { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 } };
    return;
  }
  if (input.pointers.size > 2) return;
  $('hint').classList.add('gone');
  const cameraButton = e.button === 2 || e.button === 1 || (e.button === 0 && (e.altKey || input.spaceDown));
  if (cameraButton) {
    const pan = e.button === 1 || e.shiftKey || !hitTest(p.x, p.y);
    input.drag = { kind: pan ? 'pan' : 'rotate', x: p.x, y: p.y };
    canvas.classList.add('dragging');
    return;
  }
  if (e.button !== 0) return;
  const tool = input.tool;
  if (tool === 'fill') { doFill(p); return; }
  if (tool === 'edges') { edges.start(p, e.shiftKey); input.drag = { kind: 'edges' }; return; }
  if (tool === 'dropper') { doPick(p); return; }
  if (tool === 'clone' && (e.ctrlKey || e.metaKey)) { setCloneSource(p); toast('Clone source set: paint where it should go.', 'ok'); return; }
  if (tool === 'clone' && !app.clone) { toast('Ctrl+click where the clone should copy from first.'); return; }
  if (e.shiftKey && input.lastEnd) { straightLine(p); return; }
  input.drag = { kind: 'paint' };
  // A pen's pressure rides on each point ([x, y, p], PROTOCOL.md §4.1); a mouse has none.
  const pen = e.pointerType === 'pen' && $('pressure').value ? $('pressure').value : '';
  beginStroke(newStroke([pen ? [p.x, p.y, penPressure(e)] : [p.x, p.y]], pen));
  armPause();
  render();
});

canvas.addEventListener('pointermove', (e) => {
  const t0 = performance.now();
  onMove(e);
  // bench/bench_pointer.mjs: how long a move waited to be handled and how long handling took.
  const perf = app.perf;
  if (perf && perf.on) { perf.handle.push(performance.now() - t0); perf.wait.push(t0 - e.timeStamp); }
});
// With smoothing L (a pulled string), the brush stays where it is while the pointer is within L
// of it, and is pulled along the string, L behind the pointer, when it goes further: the points
// the stroke gets (its feedback and the operation sent alike).
function pulled(stroke, x, y) {
  const L = stroke.smoothing;
  if (!L) return [x, y];
  const b = stroke.brush || (stroke.brush = { x: stroke.points[0][0], y: stroke.points[0][1] });
  const d = Math.hypot(x - b.x, y - b.y);
  if (d <= L) return null;
  b.x += (x - b.x) * (d - L) / d; b.y += (y - b.y) * (d - L) / d;
  return [Math.round(b.x * 100) / 100, Math.round(b.y * 100) / 100];
}
function onMove(e) {
  const p = local(e);
  const drag = input.drag, stroke = input.stroke;
  const trailing = drag && drag.kind === 'paint' && stroke && stroke.smoothing;
  if (!trailing) moveBrushCursor(p, e.pointerType);
  if (input.pointers.has(e.pointerId)) input.pointers.set(e.pointerId, p);
  if (!drag) { hoverPresence(p); return; }
  if (drag.kind === 'paint' && stroke) {
    const evs = e.getCoalescedEvents ? e.getCoalescedEvents() : [e];
    const added = [];
    for (const ce of (evs.length ? evs : [e])) {
      const q = pulled(stroke, ce.offsetX, ce.offsetY);
      if (!q) continue;
      const last = stroke.points[stroke.points.length - 1];
      if (last && Math.hypot(q[0] - last[0], q[1] - last[1]) < 0.75) continue;
      if (stroke.pen) q.push(penPressure(ce));
      stroke.points.push(q);
      added.push(q);
    }
    if (trailing) moveBrushCursor(p, e.pointerType, stroke.brush);
    if (stroke.tool === 'clone') showCloneReading(stroke.brush || p);
    extendStroke(added);
    if (stroke.opacity >= 1 && performance.now() - stroke.started > CHUNK_MS) flushStroke('chunk');
    hoverPresence(p);
    renderFeedback();
  } else if (drag.kind === 'edges') {
    edges.move(p);
  } else if (drag.kind === 'rotate') {
    rig.rotate(drag.x, drag.y, p.x, p.y); drag.x = p.x; drag.y = p.y;
  } else if (drag.kind === 'pan') {
    rig.pan(p.x - drag.x, p.y - drag.y); drag.x = p.x; drag.y = p.y;
  } else if (drag.kind === 'pinch' && input.pointers.size >= 2) {
    const [a, b] = [...input.pointers.values()];
    const dist = Math.hypot(a.x - b.x, a.y - b.y), mid = { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
    // Two fingers: pinching zooms about their midpoint, moving them together turns the model.
    if (dist > 0 && drag.dist > 0) rig.zoom(drag.dist / dist, mid.x, mid.y, hitTest(mid.x, mid.y)?.point);
    rig.rotate(drag.mid.x, drag.mid.y, mid.x, mid.y);
    drag.dist = dist; drag.mid = mid;
  }
}

function endPointer(e) {
  input.pointers.delete(e.pointerId);
  const drag = input.drag;
  if (!drag) return;
  if (drag.kind === 'paint') { if (input.stroke) input.stroke.points.length && finishStroke(); $('lazy-string').style.display = 'none'; }
  if (drag.kind === 'edges') edges.finish();
  if (drag.kind === 'pinch' && input.pointers.size > 0) { input.drag = { kind: 'idle' }; return; }
  input.drag = null;
  canvas.classList.remove('dragging');
}
canvas.addEventListener('pointerup', endPointer);
canvas.addEventListener('pointercancel', endPointer);
// A page put away (another tab, a minimised window) leaves the model for the others too.
document.addEventListener('visibilitychange', () => { if (document.hidden) hoverPresence(null); });
canvas.addEventListener('pointerleave', () => { $('brush-cursor').hidden = true; if (!input.drag) hoverPresence(null); });
canvas.addEventListener('wheel', (e) => {
  e.preventDefault();
  if (!model.mesh) return;
  const dy = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
  // Toward the point under the cursor, which stays under it (the background: the target's plane).
  rig.zoom(Math.exp(dy * 0.0015), e.offsetX, e.offsetY, hitTest(e.offsetX, e.offsetY)?.point);
}, { passive: false });
