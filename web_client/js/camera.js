// Camera: the mesh never moves, the camera does (PROTOCOL.md §2). Virtual trackball rotation
// about a target point, pan, zoom (wheel, pinch) toward the cursor, and the preset views of §6.
import * as THREE from 'three';

const FOV = 35;

export const PRESETS = {
  front: { dir: [0, 0, 1], up: [0, 1, 0] },
  back: { dir: [0, 0, -1], up: [0, 1, 0] },
  left: { dir: [-1, 0, 0], up: [0, 1, 0] },
  right: { dir: [1, 0, 0], up: [0, 1, 0] },
  top: { dir: [0, 1, 0], up: [0, 0, -1] },
  bottom: { dir: [0, -1, 0], up: [0, 0, 1] },
};
// The same views of a Z-up model (a document's "up" setting, §6): front looks along +Y.
const PRESETS_Z = {
  front: { dir: [0, -1, 0], up: [0, 0, 1] },
  back: { dir: [0, 1, 0], up: [0, 0, 1] },
  left: { dir: [-1, 0, 0], up: [0, 0, 1] },
  right: { dir: [1, 0, 0], up: [0, 0, 1] },
  top: { dir: [0, 0, 1], up: [0, 1, 0] },
  bottom: { dir: [0, 0, -1], up: [0, -1, 0] },
};

// PROTOCOL.md §6: a PerspectiveCamera(35°, W/H, near, far) at c + d dir looking at c, with
// d = r / sin(θ/2), θ = min(vertical, horizontal fov); near = max(d − 1.5 r, 0.01 d), far = d + 1.5 r.
function presetDistance(radius, width, height, zoom = 1) {
  const halfV = THREE.MathUtils.degToRad(FOV) / 2;
  const halfH = Math.atan(Math.tan(halfV) * width / height);
  return radius / Math.sin(Math.min(halfV, halfH)) / Math.max(zoom, 1e-3);
}

export class CameraRig {
  constructor(camera) {
    this.camera = camera;
    this.target = new THREE.Vector3();
    this.distance = 1;
    this.centre = new THREE.Vector3();
    this.radius = 1;
    this.width = 1;
    this.height = 1;
    this.onChange = null;
    this.version = 0;   // bumped on every change of view (or size)
    this.up = 'y';      // the document's up axis: which preset table applies
  }

  setModel(centre, radius) { this.centre.copy(centre); this.radius = radius; }

  setSize(w, h) {
    if (w === this.width && h === this.height) return;
    this.width = w; this.height = h;
    this.camera.aspect = w / h;
    this.updateClip();
    this.changed();
  }

  preset(name) {
    const p = (this.up === 'z' ? PRESETS_Z : PRESETS)[name];
    if (!p) return false;
    const c = this.camera;
    const d = presetDistance(this.radius, this.width, this.height);
    c.position.set(this.centre.x + d * p.dir[0], this.centre.y + d * p.dir[1], this.centre.z + d * p.dir[2]);
    c.up.set(p.up[0], p.up[1], p.up[2]);
    c.lookAt(this.centre);
    this.target.copy(this.centre);
    this.distance = d;
    c.fov = FOV;
    c.aspect = this.width / this.height;
    c.near = Math.max(d - 1.5 * this.radius, 0.01 * d);
    c.far = d + 1.5 * this.radius;
    c.updateProjectionMatrix();
    c.updateMatrixWorld(true);
    this.changed();
    return true;
  }

  // Places the camera at target + distance along its own +Z, keeping its orientation.
  place() {
    const c = this.camera;
    const back = new THREE.Vector3(0, 0, 1).applyQuaternion(c.quaternion);
    c.position.copy(this.target).addScaledVector(back, this.distance);
    c.up.set(0, 1, 0).applyQuaternion(c.quaternion);
    this.updateClip();
    c.updateMatrixWorld(true);
    this.changed();
  }

  updateClip() {
    const c = this.camera;
    const fwd = new THREE.Vector3(0, 0, -1).applyQuaternion(c.quaternion);
    const dc = fwd.dot(new THREE.Vector3().subVectors(this.centre, c.position));
    c.near = Math.max(dc - 1.5 * this.radius, 0.01 * this.distance, 1e-5 * this.radius);
    c.far = Math.max(dc + 1.5 * this.radius, c.near * 2);
    c.updateProjectionMatrix();
  }

  changed() { this.version++; this.onChange?.(); }

  // Bell's virtual trackball: a sphere in the middle, a hyperbolic sheet outside it.
  ballPoint(x, y) {
    const R = Math.min(this.width, this.height) / 2;
    const px = (x - this.width / 2) / R, py = (this.height / 2 - y) / R;
    const d2 = px * px + py * py;
    const z = d2 <= 0.5 ? Math.sqrt(1 - d2) : 0.5 / Math.sqrt(d2);
    return new THREE.Vector3(px, py, z).normalize();
  }

  rotate(x0, y0, x1, y1) {
    const a = this.ballPoint(x0, y0), b = this.ballPoint(x1, y1);
    const axis = new THREE.Vector3().crossVectors(a, b);
    const len = axis.length();
    if (len < 1e-9) return;
    const angle = Math.atan2(len, a.dot(b)) * 1.6;
    // The model turns by +angle about axis in eye space: the camera turns the other way.
    const q = new THREE.Quaternion().setFromAxisAngle(axis.divideScalar(len), -angle);
    this.camera.quaternion.multiply(q).normalize();
    this.place();
  }

  worldPerPixel() {
    return 2 * this.distance * Math.tan(THREE.MathUtils.degToRad(FOV) / 2) / this.height;
  }

  pan(dx, dy) {
    const k = this.worldPerPixel();
    const q = this.camera.quaternion;
    const right = new THREE.Vector3(1, 0, 0).applyQuaternion(q), up = new THREE.Vector3(0, 1, 0).applyQuaternion(q);
    this.target.addScaledVector(right, -dx * k).addScaledVector(up, dy * k);
    this.place();
  }

  // Zooms by `factor` (< 1 closer) keeping the point under (x, y) in place on screen: `at`, the
  // model point there when there is one (the camera moves along the ray through it, so it stays
  // exactly under the cursor), else the point of the target's plane.
  zoom(factor, x = this.width / 2, y = this.height / 2, at = null) {
    const nd = THREE.MathUtils.clamp(this.distance * factor, this.radius * 0.02, this.radius * 40);
    const s = nd / this.distance;
    if (s === 1) return;
    if (at) {
      const c = this.camera;
      c.position.sub(at).multiplyScalar(s).add(at);
      this.target.sub(at).multiplyScalar(s).add(at);
      this.distance = nd;
      this.updateClip();
      c.updateMatrixWorld(true);
      this.changed();
      return;
    }
    const k = this.worldPerPixel();
    const q = this.camera.quaternion;
    const right = new THREE.Vector3(1, 0, 0).applyQuaternion(q), up = new THREE.Vector3(0, 1, 0).applyQuaternion(q);
    const p = this.target.clone().addScaledVector(right, (x - this.width / 2) * k).addScaledVector(up, (this.height / 2 - y) * k);
    this.target.sub(p).multiplyScalar(s).add(p);
    this.distance = nd;
    this.place();
  }

  // The camera as every operation carries it (§2).
  wire() {
    const c = this.camera;
    c.updateMatrixWorld(true);
    return {
      view: Array.from(c.matrixWorldInverse.elements),
      proj: Array.from(c.projectionMatrix.elements),
      width: this.width, height: this.height,
    };
  }
}
