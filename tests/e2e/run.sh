#!/usr/bin/env bash
# Browser end-to-end tests: starts `chameleon serve` on a free port with a fresh data folder, runs
# tests/e2e/*.test.mjs in Debian's Chromium through npm playwright-core, stops the server.
# Prints "N passed, M failed" last; exits non-zero on any failure.
#   tests/e2e/run.sh [FILTER]
# Environment: CHAMELEON_BIN (default: build/chameleon, else the newest build*/chameleon),
# CHAMELEON_MESH_DIR (default ../shared/meshes), CHROMIUM (/usr/bin/chromium),
# CHAMELEON_SHOTS (a folder to keep the screenshots in).
set -u
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
cd "$root"

fail() { echo "e2e: $*" >&2; echo "0 passed, 1 failed"; exit 1; }

bin=${CHAMELEON_BIN:-}
if [ -z "$bin" ]; then
  if [ -x build/chameleon ]; then bin=build/chameleon
  else bin=$(ls -t build*/chameleon 2>/dev/null | head -n 1); fi
fi
[ -n "$bin" ] && [ -x "$bin" ] || fail "no chameleon binary (build it, or set CHAMELEON_BIN)"
export CHAMELEON_BIN="$bin"
export CHAMELEON_MESH_DIR=${CHAMELEON_MESH_DIR:-$root/../shared/meshes}
sample=$CHAMELEON_MESH_DIR/bunny-npm-lowres.obj
[ -f "$sample" ] || fail "no test meshes at $CHAMELEON_MESH_DIR (set CHAMELEON_MESH_DIR)"
[ -x "${CHROMIUM:-/usr/bin/chromium}" ] || fail "no Chromium at ${CHROMIUM:-/usr/bin/chromium}"
if [ ! -d node_modules/playwright-core ] || [ ! -d node_modules/three ] || [ ! -d node_modules/pngjs ] || [ ! -d node_modules/three-mesh-bvh ]; then
  npm install --no-audit --no-fund >/dev/null 2>&1 || fail "npm install failed (playwright-core, three, three-mesh-bvh, pngjs are needed)"
fi
web_client/vendor.sh || fail "could not put three.js under web_client/vendor"

data=$(mktemp -d /tmp/chameleon-e2e.XXXXXX)
log=$data/server.log
port=$(node -e 'const s=require("net").createServer();s.listen(0,"127.0.0.1",()=>{console.log(s.address().port);s.close()})')
"$bin" serve --host 127.0.0.1 --port "$port" --data "$data/docs" --web web_client --sample "$sample" >"$log" 2>&1 &
pid=$!
cleanup() { kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; rm -rf "$data"; }
trap cleanup EXIT
for _ in $(seq 1 100); do
  curl -sf "http://127.0.0.1:$port/api/documents/sample" >/dev/null 2>&1 && break
  kill -0 "$pid" 2>/dev/null || { cat "$log" >&2; fail "the server exited"; }
  sleep 0.2
done
curl -sf "http://127.0.0.1:$port/api/documents/sample" >/dev/null || { cat "$log" >&2; fail "the server did not come up on port $port"; }

CHAMELEON_URL="http://127.0.0.1:$port" node tests/e2e/run.mjs "$@" | tee "$data/out.txt"
rc=${PIPESTATUS[0]}
if [ "$rc" -ne 0 ]; then
  echo "--- server log (last 30 lines)"; tail -n 30 "$log"
  last=$(tail -n 1 "$data/out.txt")
  case "$last" in *" passed, "*" failed") echo "$last" ;; *) echo "0 passed, 1 failed" ;; esac
fi
exit "$rc"
