// Documents this browser created or opened (localStorage; ids are capabilities, the server has no
// listing), uploads with progress, downloads with progress.
const KEY = 'chameleon.docs';

function list() {
  try { return JSON.parse(localStorage.getItem(KEY) || '[]').filter((d) => d && typeof d.id === 'string'); } catch (e) { return []; }
}
function save(l) { try { localStorage.setItem(KEY, JSON.stringify(l.slice(0, 50))); } catch (e) { /* ignore */ } }

export function remember(id, name) {
  const l = list().filter((d) => d.id !== id);
  l.unshift({ id, name: name || id, at: Date.now() });
  save(l);
}
export function forget(id) { save(list().filter((d) => d.id !== id)); }
// A name for a new document that none of this browser's documents has: "Duck", then "Duck (2)" …
export function freshName(name) {
  const taken = new Set(list().map((d) => d.name));
  if (!taken.has(name)) return name;
  for (let i = 2; ; i++) if (!taken.has(`${name} (${i})`)) return `${name} (${i})`;
}

function ago(t) {
  const s = (Date.now() - t) / 1000;
  if (s < 60) return 'just now';
  if (s < 3600) return Math.round(s / 60) + ' min ago';
  if (s < 86400) return Math.round(s / 3600) + ' h ago';
  return Math.round(s / 86400) + ' d ago';
}

export function renderList(el, current, onDelete = null) {
  el.innerHTML = '';
  const l = list();
  if (!l.length) {
    const e = document.createElement('div');
    e.className = 'empty';
    e.textContent = 'No documents yet. Upload a model to start one.';
    el.appendChild(e);
    return;
  }
  for (const d of l) {
    const b = document.createElement('button');
    b.className = 'menu-item' + (d.id === current ? ' current' : '');
    const name = document.createElement('span');
    name.textContent = d.name;
    const when = document.createElement('small');
    when.textContent = d.id === 'sample' ? 'sample' : ago(d.at);
    b.append(name, when);
    b.onclick = () => { location.href = '/?doc=' + encodeURIComponent(d.id) + location.search.replace(/^\?/, '&').replace(/&doc=[^&]*/g, ''); };
    if (d.id !== 'sample' && onDelete) {
      // Delete, after a confirmation (the sample cannot be deleted).
      const x = document.createElement('span');
      x.className = 'del';
      x.title = 'Delete this document';
      x.textContent = '×';
      x.setAttribute('role', 'button');
      x.onclick = (e) => { e.stopPropagation(); onDelete(d); };
      b.append(x);
    }
    el.appendChild(b);
  }
}

// Byte counts in a reason read as sizes: "at most 268435456 bytes" -> "at most 256 MiB".
const sized = (s) => s.replace(/(\d{6,}) bytes/g, (_, n) => {
  const b = Number(n);
  return b >= 1 << 30 ? `${+(b / 2 ** 30).toFixed(1)} GiB` : `${+(b / 2 ** 20).toFixed(1)} MiB`;
});
// An upload's refusal in words a painter reads; the code and status stay in `details`.
function uploadError(xhr, file) {
  let j = null;
  try { j = JSON.parse(xhr.responseText || ''); } catch (e) { /* not JSON */ }
  const reason = j && j.reason ? sized(j.reason) : '';
  const code = (j && j.code) || '';
  let words;
  if (!xhr.status) words = 'the server could not be reached. Check the connection and try again.';
  else if (code === 'too_large' || xhr.status === 413) words = `${file.name} is too large for this server${reason ? ': ' + reason : ''}.`;
  else if (code === 'bad_mesh') words = `${file.name} could not be opened as a 3D model${reason ? ': ' + reason : ''}.`;
  else if (xhr.status === 503 || code === 'unavailable') words = 'the server is busy or full just now. Try again in a moment.';
  else words = reason || `the server answered ${xhr.status} ${xhr.statusText}.`;
  const e = new Error(words.charAt(0).toUpperCase() + words.slice(1));
  e.details = xhr.status ? `${code ? code + ', ' : ''}HTTP ${xhr.status}` : '';
  return e;
}

// seams: the model's UV seams become boundary edges (PROTOCOL.md §9.1, ?seams=1).
export function upload(file, onProgress, { seams = false } = {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    // The title: the file's name without its extension, numbered when this browser has it already.
    const title = freshName(file.name.replace(/\.[^.]*$/, '') || file.name);
    xhr.open('POST', '/api/documents?name=' + encodeURIComponent(file.name) + '&title=' + encodeURIComponent(title) + (seams ? '&seams=1' : ''));
    xhr.setRequestHeader('Content-Type', 'application/octet-stream');
    xhr.upload.onprogress = (e) => onProgress?.(e.loaded, e.lengthComputable ? e.total : file.size);
    xhr.upload.onload = () => onProgress?.(file.size, file.size);
    xhr.onload = () => {
      if (xhr.status === 201 || xhr.status === 200) {
        try { resolve(JSON.parse(xhr.responseText)); } catch (e) { reject(new Error('the server answered with something that is not JSON')); }
      } else reject(uploadError(xhr, file));
    };
    xhr.onerror = () => reject(uploadError(xhr, file));
    xhr.send(file);
  });
}

export function download(url, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open('GET', url);
    xhr.responseType = 'blob';
    xhr.onprogress = (e) => onProgress?.(e.loaded, e.lengthComputable ? e.total : 0);
    xhr.onload = async () => {
      if (xhr.status === 200) return resolve(xhr.response);
      let text = '';
      try { text = await xhr.response.text(); } catch (e) { /* ignore */ }
      let msg = `HTTP ${xhr.status}`;
      try { const j = JSON.parse(text); if (j.reason) msg = `${j.reason} (${j.code})`; } catch (e) { /* ignore */ }
      reject(new Error(msg));
    };
    xhr.onerror = () => reject(new Error('the connection failed'));
    xhr.send();
  });
}
