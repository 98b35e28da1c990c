// Who is here: the others' 3D cursors (a dot on the model with a name label) and the list.
import * as THREE from 'three';

const dotGeometry = new THREE.SphereGeometry(1, 16, 12);
const ringGeometry = new THREE.RingGeometry(1.4, 2.0, 32);

export class Presence {
  constructor(scene, labelsEl, listEl, countEl) {
    this.scene = scene;
    this.labelsEl = labelsEl;
    this.listEl = listEl;
    this.countEl = countEl;
    this.others = new Map();   // client -> {client, user, name, color, cursor, group, label, li}
    this.me = { name: '', color: '#ffffff' };
    this.renderList();
  }

  setMe(name, color) { this.me = { name, color }; this.renderList(); }

  set(j) {
    let o = this.others.get(j.client);
    if (!o) {
      o = { client: j.client, user: j.user, name: 'Someone', color: '#cccccc', cursor: null };
      const group = new THREE.Group();
      const dot = new THREE.Mesh(dotGeometry, new THREE.MeshBasicMaterial({ color: 0xffffff }));
      const ring = new THREE.Mesh(ringGeometry, new THREE.MeshBasicMaterial({ color: 0xffffff, transparent: true, opacity: 0.85, depthTest: false, side: THREE.DoubleSide }));
      ring.renderOrder = 10;
      group.add(dot, ring);
      group.visible = false;
      o.group = group; o.dot = dot; o.ring = ring;
      this.scene.add(group);
      o.label = document.createElement('div');
      o.label.className = 'label';
      o.label.hidden = true;
      this.labelsEl.appendChild(o.label);
      this.others.set(j.client, o);
    }
    if (typeof j.name === 'string') o.name = j.name || 'Someone';
    if (typeof j.color === 'string') o.color = j.color;
    if ('cursor' in j) o.cursor = Array.isArray(j.cursor) && j.cursor.length === 3 ? j.cursor : null;
    o.dot.material.color.set(o.color);
    o.ring.material.color.set(o.color);
    o.label.textContent = o.name;
    o.label.style.background = o.color;
    this.renderList();
  }

  remove(client) {
    const o = this.others.get(client);
    if (!o) return;
    this.scene.remove(o.group);
    o.dot.material.dispose(); o.ring.material.dispose();
    o.label.remove();
    this.others.delete(client);
    this.renderList();
  }

  clear() { for (const c of [...this.others.keys()]) this.remove(c); }

  flash(client) {
    const o = this.others.get(client);
    if (!o || !o.li) return;
    o.li.classList.add('painting');
    clearTimeout(o.flashTimer);
    o.flashTimer = setTimeout(() => o.li && o.li.classList.remove('painting'), 1200);
  }

  // Places cursors and labels for the current camera.
  update(camera, rig, radius) {
    const s = radius * 0.012;
    const v = new THREE.Vector3();
    for (const o of this.others.values()) {
      if (!o.cursor) { o.group.visible = false; o.label.hidden = true; continue; }
      o.group.visible = true;
      o.group.position.set(o.cursor[0], o.cursor[1], o.cursor[2]);
      o.group.scale.setScalar(s);
      o.ring.quaternion.copy(camera.quaternion);
      v.copy(o.group.position).project(camera);
      if (v.z < -1 || v.z > 1) { o.label.hidden = true; continue; }
      o.label.hidden = false;
      o.label.style.left = ((v.x + 1) / 2 * rig.width).toFixed(1) + 'px';
      o.label.style.top = ((1 - v.y) / 2 * rig.height).toFixed(1) + 'px';
    }
  }

  list() {
    return [...this.others.values()].map((o) => ({ client: o.client, user: o.user, name: o.name, color: o.color, cursor: o.cursor }));
  }

  renderList() {
    const ul = this.listEl;
    ul.innerHTML = '';
    const add = (name, color, you) => {
      const li = document.createElement('li');
      const dot = document.createElement('span');
      dot.className = 'dot';
      dot.style.background = color;
      const n = document.createElement('span');
      n.textContent = name;
      li.append(dot, n);
      if (you) { const y = document.createElement('span'); y.className = 'you'; y.textContent = '(you)'; li.append(y); }
      ul.appendChild(li);
      return li;
    };
    add(this.me.name, this.me.color, true);
    for (const o of this.others.values()) o.li = add(o.name, o.color, false);
    this.countEl.textContent = String(1 + this.others.size);
  }
}
