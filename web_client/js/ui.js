// What the page tells the painter: toasts, errors, the loading box and connection state, the
// busy pill, progress of uploads and exports, menus and the panel, the document's name.
import { $, app } from './state.js';
import { atlas, model } from './view.js';

export function toast(text, kind = '') {
  const t = document.createElement('div');
  t.className = 'toast ' + kind;
  t.textContent = text;
  $('toasts').appendChild(t);
  setTimeout(() => t.remove(), kind === 'error' ? 6000 : 3000);
  while ($('toasts').children.length > 4) $('toasts').firstChild.remove();
}

const ERROR_TEXT = {
  off_model: 'That missed the model.',
  nothing_to_undo: 'Nothing to undo.',
  nothing_to_redo: 'Nothing to redo.',
  rate_limited: 'Too many operations at once — slow down a little.',
  busy: 'The server is busy with this document; try again.',
  message_too_large: 'That stroke was too large to send.',
  too_many_points: 'That stroke has too many points.',
  offline: 'Not connected to the server.',
  timeout: 'The server did not answer in time.',
  undo_unavailable: 'That undo step could not be read back from storage.',
};
export function reportError(e, quietCodes = []) {
  const code = e.code || 'client';
  app.errors.push({ code, reason: e.message });
  if (quietCodes.includes(code) || code === 'quiet') return;   // 'quiet': said once already
  toast(ERROR_TEXT[code] || `Server error (${code}): ${e.message}`, 'error');
}

export function setLoading(text, frac) {
  const box = $('loading');
  if (text === null) { box.classList.add('done'); return; }
  box.classList.remove('done');
  $('loading-text').textContent = text;
  if (frac !== undefined) $('loading-bar').style.width = Math.round(100 * Math.max(0, Math.min(1, frac))) + '%';
}

// The connection's state in the header, and a banner while offline or closed.
export function setStatus(s, retryNow) {
  app.status = s.state;
  const el = $('conn');
  el.className = 'conn ' + s.state;
  $('conn-text').textContent = s.state === 'online' ? 'Live' : s.state === 'loading' ? 'Loading…' : s.state === 'connecting' ? s.text : s.state === 'closed' ? 'Closed' : 'Offline';
  const banner = $('banner');
  if (s.state === 'offline') {
    banner.hidden = false;
    banner.innerHTML = '';
    const span = document.createElement('span');
    span.textContent = s.text;
    const b = document.createElement('button');
    b.textContent = 'Retry now';
    b.onclick = retryNow;
    banner.append(span, b);
  } else if (s.state === 'closed') {
    banner.hidden = false;
    banner.textContent = s.text.charAt(0).toUpperCase() + s.text.slice(1) + '.';
    const b = document.createElement('button');
    b.textContent = 'Open the sample';
    b.onclick = () => { location.href = '/?doc=sample'; };
    banner.append(' ', b);
  } else if (s.state === 'online') banner.hidden = true;
}

export function setName(n) {
  app.name = n;
  if (document.activeElement !== $('doc-name')) $('doc-name').value = n;
  document.title = n + ' — Chameleon';
}

export function updateStats() {
  const s = atlas.stats();
  $('stats').textContent = `${model.faces.toLocaleString()} faces · ${model.refs.size} patches · atlas ${s.layers}×${s.size}² ${(100 * s.fill).toFixed(0)}% · seq ${app.seq}`;
}

// Waits over 300 ms say so: a pill over the model while operations are unanswered.
const BUSY_TEXT = { stroke: 'Painting', fill: 'Filling', dunk: 'Dunking', undo: 'Undoing', redo: 'Redoing', boundary: 'Marking edges' };
export function busyStart(what) {
  const b = app.busy;
  b.what = BUSY_TEXT[what] || 'Working';
  if (!b.timer && $('busy').hidden) b.timer = setTimeout(() => { b.timer = 0; if (app.pending > 0) showBusy(); }, 300);
}
function showBusy() {
  $('busy-text').textContent = `${app.busy.what}… waiting for the server${app.pending > 1 ? ` (${app.pending} operations)` : ''}`;
  $('busy').hidden = false;
}
export function busyEnd() {
  if (app.pending > 0) { if (!$('busy').hidden) showBusy(); return; }
  clearTimeout(app.busy.timer); app.busy.timer = 0;
  $('busy').hidden = true;
}

export function progressBox(text, frac) {
  const box = $('upload-box');
  if (text === null) { box.hidden = true; return; }
  box.hidden = false;
  $('upload-text').textContent = text;
  $('upload-bar').style.width = (frac === undefined ? 0 : Math.round(100 * frac)) + '%';
}

export function toggleMenu(menu, show) {
  for (const m of document.querySelectorAll('.menu')) if (m !== menu) m.hidden = true;
  menu.hidden = show === undefined ? !menu.hidden : !show;
}
export function closeMenus() {
  for (const m of document.querySelectorAll('.menu')) m.hidden = true;
}
document.addEventListener('pointerdown', (e) => { if (!e.target.closest('.menu-wrap')) closeMenus(); });
// Small screens: the panel is a sheet over the model, opened and closed from the header.
export function showPanel(open) {
  $('panel').classList.toggle('open', open);
  $('btn-panel').classList.toggle('on', open);
  $('btn-panel').setAttribute('aria-expanded', String(open));
}
$('btn-panel').onclick = () => showPanel(!$('panel').classList.contains('open'));
$('keys').addEventListener('click', () => { $('keys').hidden = true; });
