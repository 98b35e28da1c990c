#!/usr/bin/env bash
# Installs everything Chameleon needs on Debian 12 (run as root), then builds it.
# Idempotent: packages already present are skipped quickly.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(
  build-essential cmake pkg-config git
  libboost-dev nlohmann-json3-dev libglm-dev libdraco-dev libembree-dev
  libegl-dev libgl-dev libgles-dev libopengl-dev libgl1-mesa-dri libegl-mesa0
  libpng-dev libstb-dev libsqlite3-dev libgtest-dev libpq-dev libcurl4-openssl-dev
  postgresql nginx-light
  chromium assimp-utils clang libclang-rt-14-dev python3
)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# Node.js may come from another packaging (npm bundled with nodejs): ask for the commands.
command -v node >/dev/null 2>&1 || missing+=(nodejs)
command -v npm >/dev/null 2>&1 || missing+=(npm)
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# Browser client (three.js) and Node test tools, pinned in package.json.
if [ ! -f node_modules/.chameleon-installed ] || [ package.json -nt node_modules/.chameleon-installed ]; then
  npm install --no-audit --no-fund --loglevel=error
  touch node_modules/.chameleon-installed
fi
# The server serves only web_client/: put the three.js files it imports there (git-ignored).
sh web_client/vendor.sh

BUILD_DIR=${BUILD_DIR:-build}
# Warnings are errors in this build (gcc 12 on Debian 12); CHAMELEON_WERROR=OFF turns that off.
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCHAMELEON_WITH_NET=ON -DCHAMELEON_WITH_EXPORT=ON \
  -DCHAMELEON_WERROR="${CHAMELEON_WERROR:-ON}" > /dev/null
cmake --build "$BUILD_DIR" -j2
