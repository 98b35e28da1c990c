#!/bin/sh
# Puts the npm three.js files the client imports under web_client/vendor/three/ (the server serves
# only --web DIR, and refuses symlinks that lead out of it, so they are hard links or copies).
#   web_client/vendor.sh            (after `npm install` at the repository root)
set -e
here=$(cd "$(dirname "$0")" && pwd)
src=${THREE_DIR:-$here/../node_modules/three}
[ -f "$src/build/three.module.js" ] || { echo "vendor.sh: $src has no three.js (run npm install)" >&2; exit 1; }
dst=$here/vendor/three
rm -rf "$dst"
mkdir -p "$dst/build" "$dst/examples/jsm/libs/draco"
put() { ln -f "$1" "$2" 2>/dev/null || cp -f "$1" "$2"; }
put "$src/build/three.module.js" "$dst/build/three.module.js"
put "$src/build/three.core.js" "$dst/build/three.core.js"
put "$src/LICENSE" "$dst/LICENSE"
for f in draco_decoder.wasm draco_wasm_wrapper.js; do
  put "$src/examples/jsm/libs/draco/$f" "$dst/examples/jsm/libs/draco/$f"
done
# The lit view (model.js): three.js's glTF loader makes a document's materials (LOOK) as it would
# for the file; RoomEnvironment is the studio light.
mkdir -p "$dst/examples/jsm/loaders" "$dst/examples/jsm/utils" "$dst/examples/jsm/environments"
put "$src/examples/jsm/loaders/GLTFLoader.js" "$dst/examples/jsm/loaders/GLTFLoader.js"
for f in BufferGeometryUtils.js SkeletonUtils.js; do put "$src/examples/jsm/utils/$f" "$dst/examples/jsm/utils/$f"; done
put "$src/examples/jsm/environments/RoomEnvironment.js" "$dst/examples/jsm/environments/RoomEnvironment.js"
# Marked edges as wide lines with an outline (edges.js).
mkdir -p "$dst/examples/jsm/lines"
for f in LineSegments2.js LineSegmentsGeometry.js LineMaterial.js; do put "$src/examples/jsm/lines/$f" "$dst/examples/jsm/lines/$f"; done
# three-mesh-bvh: bounding-volume hierarchies for the client's ray casts (one ES module file).
bvh=${BVH_DIR:-$here/../node_modules/three-mesh-bvh}
[ -f "$bvh/build/index.module.js" ] || { echo "vendor.sh: $bvh has no three-mesh-bvh (run npm install)" >&2; exit 1; }
mkdir -p "$here/vendor/three-mesh-bvh"
put "$bvh/build/index.module.js" "$here/vendor/three-mesh-bvh/index.module.js"
put "$bvh/LICENSE" "$here/vendor/three-mesh-bvh/LICENSE"
