// The document as a file: its name (rename), the list of documents this browser knows, upload
// (button and drag and drop), export with the atlas each size gets, the share link.
import { $, app, docId, flat } from './state.js';
import * as docs from './docs.js';
import { toast, reportError, progressBox, toggleMenu } from './ui.js';
import { session } from './session_view.js';

$('doc-name').addEventListener('keydown', (e) => { if (e.key === 'Enter') $('doc-name').blur(); if (e.key === 'Escape') { $('doc-name').value = app.name; $('doc-name').blur(); } });
$('doc-name').addEventListener('change', async () => {
  const n = $('doc-name').value.trim();
  if (!n || n === app.name) { $('doc-name').value = app.name; return; }
  try { await session.request({ type: 'rename', name: n }); toast('Renamed to “' + n + '”', 'ok'); } catch (e) { reportError(e); $('doc-name').value = app.name; }
});

async function deleteDoc(d) {
  if (!window.confirm(`Delete “${d.name}”? Its paint is gone for everyone; this cannot be undone.`)) return;
  try {
    const r = await fetch(`/api/documents/${encodeURIComponent(d.id)}`, { method: 'DELETE' });
    if (!r.ok && r.status !== 404) throw new Error(`HTTP ${r.status}`);
    docs.forget(d.id);
    toast(`Deleted “${d.name}”.`, 'ok');
    docs.renderList($('docs-list'), docId, deleteDoc);
  } catch (e) { toast(`Could not delete “${d.name}”: ${e.message}`, 'error'); }
}
$('btn-docs').onclick = () => { docs.renderList($('docs-list'), docId, deleteDoc); toggleMenu($('docs-menu')); };
$('btn-open-sample').onclick = () => { location.href = '/?doc=sample'; };
$('btn-export').onclick = () => { toggleMenu($('export-menu')); if (!$('export-menu').hidden) atlasSizes(); };
// The export menu's sizes, each with the atlas an export at that size gets (GET …/atlas, which
// packs as the export does), asked one after the other while the menu is open.
async function atlasSizes() {
  const m = app.menus;
  if (m.atlasAsked === app.seq) return;
  const asked = m.atlasAsked = app.seq;
  let complete = true;
  for (const o of $('export-size').options) {
    if ($('export-menu').hidden || m.atlasAsked !== asked) { complete = false; break; }
    const label = o.value === '16384' ? 'as painted' : `${o.value}²`;
    try {
      const r = await fetch(`/api/documents/${encodeURIComponent(docId)}/atlas?max_size=${o.value}`);
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      const a = await r.json();
      o.textContent = `${label} → ${a.width} × ${a.height}${a.scale < 0.999 ? ` (${Math.round(100 * a.scale)} %)` : ''}`;
    } catch (e) { o.textContent = label; complete = false; }
  }
  if (!complete && m.atlasAsked === asked) m.atlasAsked = -1;   // ask again when the menu reopens
}
$('btn-export-glb').onclick = () => { toggleMenu($('export-menu'), false); exportDoc('glb'); };
$('btn-export-zip').onclick = () => { toggleMenu($('export-menu'), false); exportDoc('zip'); };
$('btn-share').onclick = async () => {
  const url = `${location.origin}/?doc=${encodeURIComponent(docId)}`;
  app.shareUrl = url;
  try { await navigator.clipboard.writeText(url); toast('Share link copied: ' + url, 'ok'); } catch (e) { window.prompt('Copy this link to share the document:', url); }
};

async function exportDoc(fmt) {
  const label = fmt === 'glb' ? 'GLB' : 'OBJ zip';
  progressBox(`Exporting ${label}…`, 0);
  try {
    const blob = await docs.download(`/api/documents/${encodeURIComponent(docId)}/export.${fmt}?max_size=${encodeURIComponent($('export-size').value)}`, (loaded, total) => {
      progressBox(total ? `Downloading ${label}… ${(loaded / 1048576).toFixed(1)} of ${(total / 1048576).toFixed(1)} MB` : `Preparing ${label}…`, total ? loaded / total : 0.05);
    });
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob);
    a.download = (app.name || 'model').replace(/[\\/:*?"<>|]+/g, '_') + (fmt === 'glb' ? '.glb' : '.zip');
    document.body.appendChild(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 10000);
    progressBox(null);
    toast(`Exported ${a.download}`, 'ok');
  } catch (e) {
    progressBox(null);
    toast(`Export failed: ${e.message}`, 'error');
  }
}

async function uploadFile(file) {
  if (!file) return;
  progressBox(`Uploading ${file.name}…`, 0);
  try {
    const r = await docs.upload(file, (loaded, total) => {
      const f = total ? loaded / total : 0;
      progressBox(f < 1 ? `Uploading ${file.name}… ${Math.round(100 * f)}%` : `Unwrapping ${file.name} on the server…`, f);
    }, { seams: $('upload-seams').checked });
    docs.remember(r.id, r.name);
    progressBox(`Opening ${r.name}…`, 1);
    location.href = `/?doc=${r.id}${flat ? '&flat=1' : ''}`;
  } catch (e) {
    progressBox(null);
    toast(`Upload failed. ${e.message}${e.details ? ` (details: ${e.details})` : ''}`, 'error');
  }
}
$('btn-upload').onclick = () => $('file').click();
$('file').addEventListener('change', () => { uploadFile($('file').files[0]); $('file').value = ''; });
window.addEventListener('dragenter', (e) => { if ([...e.dataTransfer.types].includes('Files')) { app.menus.dragDepth++; $('drop').hidden = false; e.preventDefault(); } });
window.addEventListener('dragover', (e) => { if ([...e.dataTransfer.types].includes('Files')) e.preventDefault(); });
window.addEventListener('dragleave', () => { if (--app.menus.dragDepth <= 0) { app.menus.dragDepth = 0; $('drop').hidden = true; } });
window.addEventListener('drop', (e) => {
  e.preventDefault();
  app.menus.dragDepth = 0; $('drop').hidden = true;
  const f = e.dataTransfer.files && e.dataTransfer.files[0];
  if (f) uploadFile(f);
});
