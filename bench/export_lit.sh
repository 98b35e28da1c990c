#!/usr/bin/env bash
# A painted glTF's export against the original file, rendered lit in three.js (tests/e2e/tools/
# lit_compare.mjs): one stroke across the middle of the front view (tests/e2e/tools/stroke_for.mjs),
# painted magenta and again cyan so that the paint can be left out of the comparison. Prints one
# JSON line per asset: sizes, validator errors / warnings, lit PSNR per view outside the stroke.
#   bench/export_lit.sh [--size PX] ASSET...      (ASSET: a name under ../shared/meshes/gltf, no .glb)
# --size 128 / 64 (a quarter / an eighth of 512) shows what a viewer's mip levels make of the atlas.
set -euo pipefail
cd "$(dirname "$0")/.."
size=512
if [ "${1:-}" = "--size" ]; then size=$2; shift 2; fi
bin=${CHAMELEON_BIN:-build/chameleon}
meshes=${CHAMELEON_MESH_DIR:-../shared/meshes}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for name in "$@"; do
  src=$meshes/gltf/$name.glb
  node tests/e2e/tools/stroke_for.mjs "$src" > "$tmp/m.jsonl"
  node tests/e2e/tools/stroke_for.mjs "$src" --color '#00ffff' > "$tmp/c.jsonl"
  "$bin" paint "$src" "$tmp/m.jsonl" --export "$tmp/m.glb" > /dev/null
  "$bin" paint "$src" "$tmp/c.jsonl" --export "$tmp/c.glb" > /dev/null
  v=$(node tests/validate_gltf.mjs "$tmp/m.glb" | node -e 'let s="";process.stdin.on("data",d=>s+=d).on("end",()=>{const j=JSON.parse(s);console.log(JSON.stringify({errors:j.errors,warnings:j.warnings}))})')
  r=$(node tests/e2e/tools/lit_compare.mjs "$src" "$tmp/m.glb" --mask-from "$tmp/c.glb" --mask-dilate 2 --size "$size")
  node -e 'const [n,a,b,v,r]=process.argv.slice(1);const j=JSON.parse(r);console.log(JSON.stringify({asset:n,size_px:Number(process.argv[6]),input_bytes:+a,export_bytes:+b,validator:JSON.parse(v),lit_db:j.views.map(x=>x.psnr),min_db:j.min_psnr,painted_px:j.views.reduce((s,x)=>s+x.masked_px,0)}))' \
    "$name" "$(stat -c %s "$src")" "$(stat -c %s "$tmp/m.glb")" "$v" "$r" "$size"
done
