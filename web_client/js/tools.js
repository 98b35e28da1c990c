// The painter's tools and brush: colour (swatches, hex, recent), size, hardness, opacity, their
// storage per browser; the tool in hand and the brush cursor; fill, eye dropper, dunk, undo and
// redo buttons, preset views, shading; the Edges tool (edges.js).
import { $, app, flat, params } from './state.js';
import { EdgeTool } from './edges.js';
import { camera, canvas, model, overlay, renderer, rig, scene, render, hitTest, topology } from './view.js';
import { toast, reportError } from './ui.js';
import { canPaint, session, sendOp, undo, redo, toolHooks } from './session_view.js';

const PAINT_TOOLS = new Set(['brush', 'laser', 'eraser', 'blur', 'smudge', 'clone']);   // tools that drag a brush

// ---- colour ---------------------------------------------------------------------------------
const colorInputs = [$('color'), $('color2')];
export function color() { return $('color').value.toLowerCase(); }
function setColor(c) {
  c = c.toLowerCase();
  for (const i of colorInputs) i.value = c;
  if (document.activeElement !== $('hex')) $('hex').value = c;
  $('hex').classList.remove('bad');
  overlay.redraw();
  saveBrush();
}
for (const i of colorInputs) i.addEventListener('input', () => setColor(i.value));
const SWATCHES = ['#e8463c', '#f08a24', '#f4d03f', '#7bc043', '#34c38f', '#2e9fd8', '#4b5fd6', '#9b59b6',
  '#ec7ab8', '#8b5a2b', '#f5e6cf', '#ffffff', '#bfc5cf', '#7f8793', '#3d434f', '#111111'];
for (const c of SWATCHES) {
  const b = document.createElement('button');
  b.style.background = c; b.title = c;
  b.onclick = () => setColor(c);
  $('swatches').appendChild(b);
}
$('hex').addEventListener('input', () => {
  let v = $('hex').value.trim().toLowerCase();
  if (!v.startsWith('#')) v = '#' + v;
  if (/^#[0-9a-f]{6}$/.test(v)) setColor(v); else $('hex').classList.add('bad');
});
$('hex').addEventListener('blur', () => { $('hex').value = color(); $('hex').classList.remove('bad'); });
// The last 8 colours painted with (per browser).
const RECENT_KEY = 'chameleon.recent';
try { app.brush.recent = (JSON.parse(localStorage.getItem(RECENT_KEY) || '[]') || []).filter((c) => /^#[0-9a-f]{6}$/.test(c)).slice(0, 8); } catch (e) { app.brush.recent = []; }
function showRecent() {
  const el = $('recent');
  el.innerHTML = '';
  for (const c of app.brush.recent) {
    const b = document.createElement('button');
    b.style.background = c; b.title = c;
    b.onclick = () => setColor(c);
    el.appendChild(b);
  }
}
function useColor(c) {
  app.brush.recent = [c, ...app.brush.recent.filter((x) => x !== c)].slice(0, 8);
  try { localStorage.setItem(RECENT_KEY, JSON.stringify(app.brush.recent)); } catch (e) { /* private mode */ }
  showRecent();
}
showRecent();
toolHooks.colorUsed = useColor;

// ---- size, hardness, opacity ----------------------------------------------------------------
export function size() { return Number($('size').value); }
export function setSize(v) {
  v = Math.max(1, Math.min(120, Math.round(v)));
  $('size').value = v; $('size-out').textContent = v;
  updateBrushCursor();
  saveBrush();
}
$('size').addEventListener('input', () => setSize(size()));
export function hardness() { return Number($('hardness').value) / 100; }
function setHardness(v) {
  $('hardness').value = String(Math.max(0, Math.min(100, Math.round(v))));
  $('hardness-out').textContent = $('hardness').value + '%';
  overlay.redraw();
  saveBrush();
}
$('hardness').addEventListener('input', () => setHardness(Number($('hardness').value)));
export function opacity() { return Number($('opacity').value) / 100; }
function setOpacity(v) {
  $('opacity').value = String(Math.max(1, Math.min(100, Math.round(v))));
  $('opacity-out').textContent = $('opacity').value + '%';
  saveBrush();
}
$('opacity').addEventListener('input', () => setOpacity(Number($('opacity').value)));
// The blur tool's Gaussian (sigma, CSS px).
export function blurSigma() { return Number($('blur').value) / 2; }
$('blur').addEventListener('input', () => { $('blur-out').textContent = blurSigma() + ' px'; });
// The clone's source (Ctrl+click with the clone tool): a screen point; the offset from the next
// stroke's first point to it is kept until another source is picked.
export function setCloneSource(p) {
  app.clone = { source: [p.x, p.y], offset: null };
  const el = $('clone-source');
  el.hidden = false;
  el.style.left = p.x + 'px'; el.style.top = p.y + 'px';
}
// Where the clone reads while painting: the brush point plus the offset.
export function showCloneReading(p) {
  const c = app.clone, el = $('clone-source');
  if (!c || !c.offset) return;
  el.style.left = (p.x + c.offset[0]) + 'px'; el.style.top = (p.y + c.offset[1]) + 'px';
}
// Smoothing (a pulled string): the brush trails the pointer by this many pixels (0: off).
export function smoothing() { return Number($('smoothing').value); }
function setSmoothing(v) {
  $('smoothing').value = String(Math.max(0, Math.min(120, Math.round(v))));
  $('smoothing-out').textContent = smoothing() ? smoothing() + ' px' : 'off';
  saveBrush();
}
$('smoothing').addEventListener('input', () => setSmoothing(smoothing()));
// The fill's tolerance (PROTOCOL.md §4.2): levels per channel from the clicked colour.
export function tolerance() { return Number($('tolerance').value); }
function setTolerance(v) {
  $('tolerance').value = String(Math.max(0, Math.min(255, Math.round(v))));
  $('tolerance-out').textContent = $('tolerance').value;
  saveBrush();
}
$('tolerance').addEventListener('input', () => setTolerance(tolerance()));

// ---- material channels (PROTOCOL.md §4.1 "Material") -------------------------------------------
// What a stroke or fill paints besides (or instead of) the colour: null for the colour alone.
export function materialPaint() {
  const m = {};
  if (!$('ch-color').checked) m.color = false;
  if ($('ch-rough').checked) m.roughness = Number($('rough').value) / 100;
  if ($('ch-metal').checked) m.metalness = Number($('metal').value) / 100;
  if ($('ch-emit').checked) { m.emission = $('emit').value.toLowerCase(); m.emission_strength = Number($('emit-strength').value) / 10; }
  if (m.color === false && m.roughness === undefined && m.metalness === undefined && m.emission === undefined) return null;
  return Object.keys(m).length ? m : null;
}
function showMaterial() {
  $('rough-out').textContent = (Number($('rough').value) / 100).toFixed(2);
  $('metal-out').textContent = (Number($('metal').value) / 100).toFixed(2);
  $('emit-out').textContent = (Number($('emit-strength').value) / 10).toFixed(1);
  // Colour off with nothing else ticked paints nothing: say so where it is set.
  const none = !$('ch-color').checked && !$('ch-rough').checked && !$('ch-metal').checked && !$('ch-emit').checked;
  $('ch-color').parentElement.title = none ? 'Nothing is ticked: strokes paint the colour until a channel is.' : 'Paint the colour (off: only the channels ticked below)';
}
const PRESETS = {
  metal: { color: '#c8c8cc', rough: 20, metal: 100, emit: false },
  rust: { color: '#8a3b12', rough: 90, metal: 30, emit: false },
  rubber: { color: '#1e1e1e', rough: 75, metal: 0, emit: false },
  glow: { color: '#ffb040', rough: 40, metal: 0, emit: true, emitColor: '#ffb040', strength: 40 },
};
$('mat-preset').addEventListener('change', () => {
  const p = PRESETS[$('mat-preset').value];
  $('mat-preset').value = '';
  if (!p) return;
  setColor(p.color);
  $('ch-color').checked = true; $('ch-rough').checked = true; $('ch-metal').checked = true; $('ch-emit').checked = p.emit;
  $('rough').value = String(p.rough); $('metal').value = String(p.metal);
  if (p.emit) { $('emit').value = p.emitColor; $('emit-strength').value = String(p.strength); }
  showMaterial();
  saveBrush();
});
for (const id of ['ch-color', 'ch-rough', 'ch-metal', 'ch-emit', 'rough', 'metal', 'emit', 'emit-strength'])
  $(id).addEventListener('input', () => { showMaterial(); saveBrush(); });

// Brush settings persist per browser (colour, size, opacity, hardness, under, symmetry, the fill's tolerance).
const BRUSH_KEY = 'chameleon.brush';
function saveBrush() {
  if (!app.brush.ready) return;
  try { localStorage.setItem(BRUSH_KEY, JSON.stringify({ color: color(), size: size(), opacity: Number($('opacity').value), hardness: Number($('hardness').value), under: $('under').checked, mirror: $('mirror').value, tolerance: tolerance(), smoothing: smoothing(),
    material: { color: $('ch-color').checked, rough: $('ch-rough').checked, metal: $('ch-metal').checked, emit: $('ch-emit').checked,
                roughness: Number($('rough').value), metalness: Number($('metal').value), emission: $('emit').value, strength: Number($('emit-strength').value) } })); } catch (e) { /* private mode */ }
}
function loadBrush() {
  let b = null;
  try { b = JSON.parse(localStorage.getItem(BRUSH_KEY) || 'null'); } catch (e) { return; }
  if (!b || typeof b !== 'object') return;
  if (typeof b.color === 'string' && /^#[0-9a-f]{6}$/i.test(b.color)) setColor(b.color);
  if (Number.isFinite(b.size)) setSize(b.size);
  if (Number.isFinite(b.opacity)) setOpacity(b.opacity);
  if (typeof b.under === 'boolean') $('under').checked = b.under;
  if (Number.isFinite(b.hardness)) setHardness(b.hardness);
  if (Number.isFinite(b.tolerance)) setTolerance(b.tolerance);
  if (Number.isFinite(b.smoothing)) setSmoothing(b.smoothing);
  if (['', 'x', 'y', 'z'].includes(b.mirror)) $('mirror').value = b.mirror;
  const m = b.material;
  if (m && typeof m === 'object') {
    for (const [id, k] of [['ch-color', 'color'], ['ch-rough', 'rough'], ['ch-metal', 'metal'], ['ch-emit', 'emit']])
      if (typeof m[k] === 'boolean') $(id).checked = m[k];
    for (const [id, k] of [['rough', 'roughness'], ['metal', 'metalness'], ['emit-strength', 'strength']])
      if (Number.isFinite(m[k])) $(id).value = String(m[k]);
    if (typeof m.emission === 'string' && /^#[0-9a-f]{6}$/i.test(m.emission)) $('emit').value = m.emission;
  }
  showMaterial();
}
$('under').addEventListener('change', () => saveBrush());
$('mirror').addEventListener('change', () => saveBrush());
loadBrush();
app.brush.ready = true;

// ---- the tool in hand and the brush cursor ----------------------------------------------------
export function setTool(t) {
  // The eye dropper hands back the tool it was picked up from (the fill, the eraser …).
  if (t === 'dropper' && app.input.tool !== 'dropper') app.input.beforeDropper = app.input.tool;
  app.input.tool = t;
  for (const b of document.querySelectorAll('.tool[data-tool]')) b.classList.toggle('active', b.dataset.tool === t);
  canvas.className = 'tool-' + t;
  // The clone's source marker shows with the clone tool only (the source is kept).
  $('clone-source').hidden = t !== 'clone' || !app.clone;
  updateBrushCursor();
}
for (const b of document.querySelectorAll('.tool[data-tool]')) b.addEventListener('click', () => setTool(b.dataset.tool));

// The brush cursor at `p`; with smoothing while painting, at the brush (`brush`, where the
// string pulls it) with the string drawn from it to the pointer `p`.
export function moveBrushCursor(p, type, brush = null) {
  const el = $('brush-cursor'), string = $('lazy-string');
  el.hidden = !PAINT_TOOLS.has(app.input.tool) || type === 'touch';
  const at = brush || p;
  el.style.left = at.x + 'px'; el.style.top = at.y + 'px';
  string.style.display = !brush || el.hidden ? 'none' : '';
  if (brush) {
    const line = string.firstElementChild;
    line.setAttribute('x1', brush.x); line.setAttribute('y1', brush.y);
    line.setAttribute('x2', p.x); line.setAttribute('y2', p.y);
  }
}
function updateBrushCursor() {
  const el = $('brush-cursor'), tool = app.input.tool;
  const d = Math.max(4, size());
  el.style.width = d + 'px'; el.style.height = d + 'px';
  if (!PAINT_TOOLS.has(tool)) el.hidden = true;
  if (PAINT_TOOLS.has(tool)) app.input.prevPaintTool = tool;
}
setTool('brush');

// ---- one-click tools ----------------------------------------------------------------------------
export async function doFill(p) {
  const op = { op: 'fill', camera: rig.wire(), point: [p.x, p.y], color: color(), tolerance: tolerance() };
  if ($('fill-mode').value === 'erase') op.erase = true;
  else if (materialPaint()) op.material = materialPaint();
  if ($('mirror').value) op.mirror = $('mirror').value;
  try { await sendOp(op); } catch (e) { reportError(e); }
}
export async function doPick(p) {
  if ($('pick-mode').value === 'seen') {
    // What you see: the pixel as drawn (shading included), read right after drawing the frame.
    if (!hitTest(p.x, p.y)) { toast('Nothing there to pick.'); return; }
    const was = model.material.uniforms.overlayOn.value;
    model.material.uniforms.overlayOn.value = 0;
    renderer.render(scene, camera);
    model.material.uniforms.overlayOn.value = was;
    const gl = renderer.getContext(), k = renderer.getPixelRatio(), px = new Uint8Array(4);
    gl.readPixels(Math.floor(p.x * k), Math.floor((rig.height - p.y) * k), 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const c = '#' + [px[0], px[1], px[2]].map((v) => v.toString(16).padStart(2, '0')).join('');
    setColor(c); toast('Picked ' + c + ' (as seen)', 'ok'); setTool(app.input.beforeDropper || app.input.prevPaintTool);
    render();
    return;
  }
  try {
    const r = await session.request({ type: 'pick', camera: rig.wire(), point: [p.x, p.y] });
    if (r.hit) {
      setColor(r.color);
      // Painted material there (PROTOCOL.md §5): every channel as it is painted at that point.
      const m = r.material;
      if (m) {
        $('ch-color').checked = true;
        $('ch-rough').checked = m.roughness !== undefined; if (m.roughness !== undefined) $('rough').value = String(Math.round(100 * m.roughness));
        $('ch-metal').checked = m.metalness !== undefined; if (m.metalness !== undefined) $('metal').value = String(Math.round(100 * m.metalness));
        $('ch-emit').checked = m.emission !== undefined;
        if (m.emission !== undefined) { $('emit').value = m.emission; $('emit-strength').value = String(Math.round(10 * m.emission_strength)); }
        showMaterial();
        saveBrush();
      }
      const what = m ? [m.roughness !== undefined && `roughness ${m.roughness}`, m.metalness !== undefined && `metalness ${m.metalness}`,
        m.emission !== undefined && `emission ${m.emission} × ${m.emission_strength}`].filter(Boolean).join(', ') : '';
      toast('Picked ' + r.color + (what ? ', ' + what : ''), 'ok');
      setTool(app.input.beforeDropper || app.input.prevPaintTool);
    } else toast('Nothing there to pick.');
  } catch (e) { reportError(e); }
}
$('btn-undo').onclick = undo;
$('btn-redo').onclick = redo;
$('btn-dunk').onclick = async () => {
  if (!canPaint()) return;
  // The dunk paints the colour always, and the material's channels ticked.
  const op = { op: 'dunk', color: color() }, m = materialPaint();
  if (m) { delete m.color; if (Object.keys(m).length) op.material = m; }
  try { await sendOp(op); } catch (e) { reportError(e); }
};
for (const b of document.querySelectorAll('[data-view]')) b.addEventListener('click', () => { if (model.mesh) rig.preset(b.dataset.view); });
// How the model is shown: its material lit (the default), its colour under a headlight, or its
// colour only (flat=1); kept per browser. Shortcut M goes round them.
const SHADINGS = ['lit', 'soft', 'flat'];
function showShading(mode) {
  if (!SHADINGS.includes(mode)) mode = 'lit';
  $('shading').value = mode;
  model.setShading(mode);
  try { localStorage.setItem('chameleon.shading', mode); } catch (e) { /* private mode */ }
  render();
}
export function cycleShading() { showShading(SHADINGS[(SHADINGS.indexOf(model.shading) + 1) % SHADINGS.length]); }
$('shading').value = model.shading = flat ? 'flat' : params.get('shading') || (() => { try { return localStorage.getItem('chameleon.shading'); } catch (e) { return null; } })() || 'lit';
model.setShading($('shading').value || 'lit');
$('shading').addEventListener('change', () => showShading($('shading').value));

// ---- boundary edges: the Edges tool (edges.js) -------------------------------------------------
export const edges = new EdgeTool({ model, scene, camera, rig, hitTest, topology, sendOp, toast, reportError, render,
  // Whether the marked edges close their regions: said beside the tools, with the way to close them.
  onLoose: (ends, marked) => {
    $('edges-row').hidden = marked === 0;
    $('edges-status').textContent = ends ? `Open: ${ends} loose end${ends === 1 ? '' : 's'} (red) — paint can get round` : 'Marked edges: every region closed';
    $('btn-close-loop').disabled = ends < 2;
  } });
$('btn-close-loop').onclick = () => edges.closeLoops();
toolHooks.edgesChanged = () => edges.redraw();
