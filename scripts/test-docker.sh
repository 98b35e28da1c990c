#!/usr/bin/env bash
# Builds both images (docker/Dockerfile.cpu, docker/Dockerfile.nvidia) from this checkout and
# smoke-tests them: the CPU image serves the sample and an uploaded document to the Node snapshot
# client, and a painted document survives `docker restart`; then the cluster of
# docker/cluster/compose.yml (PostgreSQL, two servers, nginx) serves a document through nginx.
# Not part of the default test command: it needs a Docker daemon and a long first build.
#
#   bash scripts/test-docker.sh          (as root on Debian 12; prints the times it took)
#
# Where no daemon runs, it starts one of its own (no iptables, no bridge: every container uses
# the host's network), and where there is no debian:12 image and no registry to pull one from,
# it makes one with debootstrap.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
t_start=$(date +%s)
say() { printf '[test-docker %4ss] %s\n' "$(( $(date +%s) - t_start ))" "$*"; }

need=()
for p in docker.io debootstrap docker-compose; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  say "installing ${need[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

state=${CHAMELEON_DOCKER_STATE:-/var/tmp/chameleon-docker}
mkdir -p "$state"
export DOCKER_HOST=${DOCKER_HOST:-unix://$state/docker.sock}
if ! docker info >/dev/null 2>&1; then
  say "starting dockerd ($state)"
  dockerd --data-root "$state/data" --exec-root "$state/exec" --pidfile "$state/docker.pid" \
    -H "$DOCKER_HOST" --iptables=false --ip-masq=false --bridge=none > "$state/dockerd.log" 2>&1 &
  for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  docker info >/dev/null 2>&1 || { tail -20 "$state/dockerd.log"; exit 1; }
fi

if ! docker image inspect debian:12 >/dev/null 2>&1; then
  if ! docker pull debian:12 >/dev/null 2>&1; then
    say "no debian:12 to pull: debootstrap --variant=minbase bookworm"
    rm -rf "$state/rootfs"
    mirror=$(sed -n 's/^URIs: *//p' /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -1)
    debootstrap --variant=minbase bookworm "$state/rootfs" ${mirror:+"$mirror"} > "$state/debootstrap.log" 2>&1
    tar -C "$state/rootfs" -c . | docker import - debian:12 > /dev/null
    rm -rf "$state/rootfs"
  fi
fi

# The web client's three.js files, vendored on the host (no node in the images).
if [ ! -f web_client/vendor/three/build/three.module.js ]; then
  [ -d node_modules/three ] || npm install --no-audit --no-fund --loglevel=error
  sh web_client/vendor.sh
fi
[ -d node_modules/ws ] || npm install --no-audit --no-fund --loglevel=error
mesh_dir=${CHAMELEON_MESH_DIR:-$root/../shared/meshes}
cp "$mesh_dir/bunny-npm-lowres.obj" docker/sample/

for kind in cpu nvidia; do
  t=$(date +%s)
  docker build --network host -f "docker/Dockerfile.$kind" -t "chameleon:$kind" . > "$state/build-$kind.log" 2>&1 ||
    { tail -30 "$state/build-$kind.log"; exit 1; }
  say "built chameleon:$kind in $(( $(date +%s) - t )) s, $(docker image inspect -f '{{.Size}}' chameleon:$kind | awk '{printf "%.0f MB", $1/1e6}')"
done

# ---- one server --------------------------------------------------------------------------------
port=18080
docker rm -f chameleon-smoke >/dev/null 2>&1 || true
docker volume rm chameleon-smoke-data >/dev/null 2>&1 || true
run_server() {
  docker run -d --name chameleon-smoke --network host -v chameleon-smoke-data:/var/lib/chameleon chameleon:cpu \
    chameleon serve --host 127.0.0.1 --port $port --data /var/lib/chameleon --web /usr/share/chameleon/web_client \
    --sample /usr/share/chameleon/sample/bunny-npm-lowres.obj > /dev/null
}
wait_http() {
  for _ in $(seq 1 60); do curl -sf "http://127.0.0.1:$1/" > /dev/null && return 0; sleep 0.5; done
  return 1
}
cleanup() {
  docker rm -f chameleon-smoke > /dev/null 2>&1 || true
  docker-compose -f docker/cluster/compose.yml down -v > /dev/null 2>&1 || true
}
trap cleanup EXIT
run_server
wait_http $port || { docker logs chameleon-smoke; exit 1; }
say "serving: $(docker logs chameleon-smoke 2>&1 | head -1)"
node tests/node/snapshot_client.mjs $port "$mesh_dir/bunny-npm-lowres.obj"
id=$(curl -sf -X POST -H "Content-Type: application/octet-stream" --data-binary @"$mesh_dir/bunny-npm-lowres.obj" "http://127.0.0.1:$port/api/documents?name=bunny.obj" |
  sed -n 's/.*"id":"\([0-9a-f]*\)".*/\1/p')
[ -n "$id" ] || { echo "upload failed"; exit 1; }
node tests/node/snapshot_client.mjs $port "$mesh_dir/bunny-npm-lowres.obj" "$id"   # paints: a dunk, its undo
before=$(curl -sf "http://127.0.0.1:$port/api/documents/$id")
docker restart chameleon-smoke > /dev/null
wait_http $port || { docker logs chameleon-smoke; exit 1; }
after=$(curl -sf "http://127.0.0.1:$port/api/documents/$id")
[ "$(echo "$before" | sed -n 's/.*"seq":\([0-9]*\).*/\1/p')" = "$(echo "$after" | sed -n 's/.*"seq":\([0-9]*\).*/\1/p')" ] ||
  { echo "the document changed across docker restart: $before / $after"; exit 1; }
node tests/node/snapshot_client.mjs $port "$mesh_dir/bunny-npm-lowres.obj" "$id"   # the restored state hashes right
say "one server: sample and document served, painted document kept across docker restart ($after)"
docker rm -f chameleon-smoke > /dev/null

# ---- the cluster -----------------------------------------------------------------------------
t=$(date +%s)
docker-compose -f docker/cluster/compose.yml up -d --build > "$state/compose.log" 2>&1 || { tail -30 "$state/compose.log"; exit 1; }
wait_http 8090 || { docker-compose -f docker/cluster/compose.yml logs | tail -40; exit 1; }
for _ in $(seq 1 60); do
  id=$(curl -sf -X POST -H "Content-Type: application/octet-stream" --data-binary @"$mesh_dir/bunny-npm-lowres.obj" "http://127.0.0.1:8090/api/documents?name=bunny.obj" |
    sed -n 's/.*"id":"\([0-9a-f]*\)".*/\1/p') && [ -n "$id" ] && break
  sleep 1
done
[ -n "$id" ] || { docker-compose -f docker/cluster/compose.yml logs | tail -40; exit 1; }
node tests/node/snapshot_client.mjs 8090 "$mesh_dir/bunny-npm-lowres.obj" "$id"
say "cluster (PostgreSQL + s1 + s2 + nginx) up in $(( $(date +%s) - t )) s; a document uploaded and painted through nginx"
say "all passed"
