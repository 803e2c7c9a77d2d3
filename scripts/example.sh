#!/usr/bin/env bash
# Sets up a fresh Debian 12 machine, builds rqecal and calibrates the bundled example log.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release > /dev/null
cmake --build build -j "$(nproc)" --target rqecal_cli
ex=examples/room
build/rqecal calibrate --poses $ex/poses.txt --scans $ex/scans.txt \
  --init "$(cat $ex/init.txt)" \
  --out build/room_calibration.json
echo "truth (x,y,z m; roll,pitch,yaw deg; scale): $(cat $ex/truth.txt)"
