// Draco decoder from three's own package (examples/jsm/libs/draco/), loaded once on the main
// thread. The MESH frame is MESH_SEQUENTIAL_ENCODING: decoded face i is the document's face i.
const BASE = new URL('../vendor/three/examples/jsm/libs/draco/', import.meta.url);
let modulePromise = null;

function loadScript(url) {
  return new Promise((resolve, reject) => {
    const s = document.createElement('script');
    s.src = url;
    s.onload = resolve;
    s.onerror = () => reject(new Error('could not load the Draco decoder (' + url + ')'));
    document.head.appendChild(s);
  });
}

export function dracoModule() {
  if (!modulePromise) {
    modulePromise = (async () => {
      const [, wasm] = await Promise.all([
        loadScript(new URL('draco_wasm_wrapper.js', BASE).href),
        fetch(new URL('draco_decoder.wasm', BASE)).then((r) => {
          if (!r.ok) throw new Error('could not load draco_decoder.wasm (HTTP ' + r.status + ')');
          return r.arrayBuffer();
        }),
      ]);
      return new Promise((resolve) => {
        // The module is promise-like; wrap it so that resolving does not chase its `then`.
        /* global DracoDecoderModule */
        DracoDecoderModule({ wasmBinary: wasm, onModuleLoaded: (m) => resolve({ m }) });
      }).then((w) => w.m);
    })();
  }
  return modulePromise;
}

// bytes: Int8Array of the Draco bitstream. Returns {positions: Float32Array(3N), index: Uint32Array(3F),
// attributes: Map(unique id -> {array: Float32Array(nc N), nc})} (every attribute but POSITION:
// a glTF's normals, tangents, UV sets and colours, which LOOK names, §9.3).
export async function decodeMesh(bytes, faces, points) {
  const M = await dracoModule();
  const decoder = new M.Decoder();
  const mesh = new M.Mesh();
  try {
    const status = decoder.DecodeArrayToMesh(bytes, bytes.byteLength, mesh);
    if (!status.ok() || mesh.ptr === 0) throw new Error('Draco: ' + status.error_msg());
    const F = mesh.num_faces(), N = mesh.num_points();
    if (F !== faces) throw new Error(`Draco mesh has ${F} faces, the server said ${faces}`);
    if (points !== undefined && N !== points) throw new Error(`Draco mesh has ${N} points, the server said ${points}`);
    let ptr = M._malloc(12 * F);
    decoder.GetTrianglesUInt32Array(mesh, 12 * F, ptr);
    const index = new Uint32Array(M.HEAPF32.buffer, ptr, 3 * F).slice();
    M._free(ptr);
    const attr = decoder.GetAttribute(mesh, decoder.GetAttributeId(mesh, M.POSITION));
    ptr = M._malloc(12 * N);
    decoder.GetAttributeDataArrayForAllPoints(mesh, attr, M.DT_FLOAT32, 12 * N, ptr);
    const positions = new Float32Array(M.HEAPF32.buffer, ptr, 3 * N).slice();
    M._free(ptr);
    const attributes = new Map();
    for (let i = 0; i < mesh.num_attributes(); i++) {
      const a = decoder.GetAttribute(mesh, i);
      if (a.attribute_type() === M.POSITION) continue;
      const nc = a.num_components(), bytesN = 4 * nc * N;
      ptr = M._malloc(bytesN);
      decoder.GetAttributeDataArrayForAllPoints(mesh, a, M.DT_FLOAT32, bytesN, ptr);
      attributes.set(a.unique_id(), { array: new Float32Array(M.HEAPF32.buffer, ptr, nc * N).slice(), nc });
      M._free(ptr);
    }
    return { positions, index, attributes };
  } finally {
    M.destroy(mesh);
    M.destroy(decoder);
  }
}
