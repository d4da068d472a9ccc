#!/usr/bin/env bash
# Builds voxcast and runs the whole test suite through CTest. Tests that need the real scans
# read them from ../shared/data and skip, saying so, where it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/build.sh
ctest --test-dir build --output-on-failure -j"$(nproc)" --timeout 600
