#!/usr/bin/env bash
# Sets up a fresh Debian 12 machine, builds rqecal and runs every test (OpenCL on PoCL).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DRQECAL_BUILD_TESTS=ON -DRQECAL_BUILD_BENCH=ON
cmake --build build -j "$(nproc)"
ctest --test-dir build --output-on-failure --no-tests=error -j "$(nproc)"
