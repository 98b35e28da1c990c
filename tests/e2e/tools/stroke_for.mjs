// A camera framing a glTF scene and one horizontal stroke across its middle, as an OPS.jsonl line
// for `chameleon paint` (the scene's box from its nodes and its POSITION bounds).
//   node tests/e2e/tools/stroke_for.mjs FILE.glb [--color '#ff00ff'] [--view front|right|left|back|top] [--radius 25] [--camera OUT.json]
import fs from 'node:fs';
import * as THREE from 'three';

export function sceneBox(json) {
  const box = new THREE.Box3();
  const local = (n) => {
    const m = new THREE.Matrix4();
    if (n.matrix) return m.fromArray(n.matrix);
    return m.compose(new THREE.Vector3(...(n.translation || [0, 0, 0])), new THREE.Quaternion(...(n.rotation || [0, 0, 0, 1])),
      new THREE.Vector3(...(n.scale || [1, 1, 1])));
  };
  const visit = (i, parent) => {
    const n = json.nodes[i];
    const w = parent.clone().multiply(local(n));
    if (n.mesh !== undefined)
      for (const p of json.meshes[n.mesh].primitives) {
        const a = json.accessors[p.attributes.POSITION];
        for (let c = 0; c < 8; c++)
          box.expandByPoint(new THREE.Vector3(...[0, 1, 2].map((k) => ((c >> k) & 1 ? a.max[k] : a.min[k]))).applyMatrix4(w));
      }
    for (const c of n.children || []) visit(c, w);
  };
  const scene = (json.scenes || [{ nodes: json.nodes.map((_, i) => i) }])[json.scene || 0];
  for (const r of scene.nodes) visit(r, new THREE.Matrix4());
  return box;
}

export function glbJson(bytes) {
  const len = bytes.readUInt32LE(12);
  return JSON.parse(bytes.subarray(20, 20 + len).toString('utf8'));
}

export function cameraFor(json, view = 'front', width = 800, height = 600) {
  const box = sceneBox(json);
  const c = box.getCenter(new THREE.Vector3());
  const r = box.getSize(new THREE.Vector3()).length() / 2;
  const dirs = { front: [0, 0, 1], back: [0, 0, -1], right: [1, 0, 0], left: [-1, 0, 0], top: [0, 1, 0.001] };
  const cam = new THREE.PerspectiveCamera(45, width / height, r * 0.1, r * 10);
  cam.position.copy(c).addScaledVector(new THREE.Vector3(...dirs[view]).normalize(), r * 2.5);
  cam.lookAt(c);
  cam.updateMatrixWorld();
  cam.updateProjectionMatrix();
  return { view: cam.matrixWorldInverse.toArray(), proj: cam.projectionMatrix.toArray(), width, height };
}

if (import.meta.url === `file://${process.argv[1]}`) {
  const args = process.argv.slice(2);
  const opt = (k, d) => { const i = args.indexOf(k); return i >= 0 ? args[i + 1] : d; };
  const json = glbJson(fs.readFileSync(args[0]));
  const camera = cameraFor(json, opt('--view', 'front'));
  if (opt('--camera')) fs.writeFileSync(opt('--camera'), JSON.stringify(camera));
  const points = Array.from({ length: 21 }, (_, i) => [300 + i * 10, 300]);
  console.log(JSON.stringify({ op: 'stroke', camera, points, radius: Number(opt('--radius', 25)), color: opt('--color', '#ff00ff'), opacity: 1 }));
}
