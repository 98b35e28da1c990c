#!/usr/bin/env bash
# A painted glTF's export against the original file, rendered lit in Blender (Debian `blender`,
# its own glTF importer, Cycles on the CPU: bench/blender_render.py). As bench/export_lit.sh:
# one stroke, painted magenta and again cyan; where those two renders differ is the paint, left
# out, and so is the background (transparent). Prints one JSON line per asset with the PSNR over
# the model's pixels outside the stroke.
#   bench/blender_lit.sh ASSET...      (needs: apt-get install blender python3-numpy)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${CHAMELEON_BIN:-build/chameleon}
meshes=${CHAMELEON_MESH_DIR:-../shared/meshes}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
render() { blender -b --factory-startup --python-exit-code 1 -P bench/blender_render.py -- "$1" "$2" 256 "$3" 128 > "$tmp/blender.log" 2>&1; }
for name in "$@"; do
  rm -f "$tmp"/*.png
  src=$meshes/gltf/$name.glb
  node tests/e2e/tools/stroke_for.mjs "$src" > "$tmp/m.jsonl"
  node tests/e2e/tools/stroke_for.mjs "$src" --color '#00ffff' > "$tmp/c.jsonl"
  "$bin" paint "$src" "$tmp/m.jsonl" --export "$tmp/m.glb" > /dev/null
  "$bin" paint "$src" "$tmp/c.jsonl" --export "$tmp/c.glb" > /dev/null
  if ! { render "$src" "$tmp/o.png" "$src" && render "$tmp/m.glb" "$tmp/m.png" "$src" && render "$tmp/c.glb" "$tmp/c.png" "$src"; }; then
    # Debian's Blender has no Draco decoder (libextern_draco.so): such files do not import.
    why=$(grep -m1 -E "Error|error" "$tmp/blender.log" | head -c 200 | tr '"' "'")
    echo "{\"asset\":\"$name\",\"error\":\"blender could not render it: $why\"}"
    continue
  fi
  node -e '
    const fs = require("fs"), { PNG } = require("pngjs");
    const [o, m, c] = process.argv.slice(1, 4).map((f) => PNG.sync.read(fs.readFileSync(f)));
    const w = o.width, h = o.height, n = w * h, mask = new Uint8Array(n);
    for (let i = 0; i < n; i++) for (let k = 0; k < 3; k++) if (Math.abs(m.data[4 * i + k] - c.data[4 * i + k]) > 8) mask[i] = 1;
    const grown = mask.slice();
    for (let y = 0; y < h; y++) for (let x = 0; x < w; x++) if (mask[y * w + x])
      for (let dy = -2; dy <= 2; dy++) for (let dx = -2; dx <= 2; dx++) { const X = x + dx, Y = y + dy; if (X >= 0 && Y >= 0 && X < w && Y < h) grown[Y * w + X] = 1; }
    let se = 0, cnt = 0, painted = 0;
    for (let i = 0; i < n; i++) { if (!o.data[4 * i + 3] && !m.data[4 * i + 3]) continue; if (grown[i]) { painted++; continue; } cnt++; for (let k = 0; k < 3; k++) { const d = o.data[4 * i + k] - m.data[4 * i + k]; se += d * d; } }
    const psnr = se === 0 ? 99 : Math.min(99, 10 * Math.log10(255 * 255 / (se / (3 * cnt))));
    console.log(JSON.stringify({ asset: process.argv[4], blender_lit_db: Math.round(psnr * 100) / 100, painted_px: painted, compared_px: cnt }));
  ' "$tmp/o.png" "$tmp/m.png" "$tmp/c.png" "$name"
done
