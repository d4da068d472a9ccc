#!/usr/bin/env bash
# Installs the build dependencies (as root; a no-op when present) and builds voxcast into
# build/ with the release preset.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/install-deps.sh
cmake --preset release >/dev/null
cmake --build build -j"$(nproc)"
