#!/usr/bin/env bash
# The whole test suite: installs what it needs, builds, runs every test (GoogleTest through
# ctest, Node and headless-Chromium tests registered in ctest too).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cd "${BUILD_DIR:-build}"
ctest --output-on-failure --timeout 900
