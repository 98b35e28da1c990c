#!/usr/bin/env bash
# Sets up, builds and runs Chameleon on its embedded default: the sample model, a local data
# folder (./data) and http://127.0.0.1:8080. Extra arguments go to `chameleon serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
MESHES=${CHAMELEON_MESH_DIR:-../shared/meshes}
exec build/chameleon serve --host 127.0.0.1 --port 8080 --data data --web web_client \
  --sample "$MESHES/bunny-npm-lowres.obj" "$@"
