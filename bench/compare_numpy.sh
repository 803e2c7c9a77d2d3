#!/usr/bin/env bash
# One cost evaluation of rqecal (both backends) beside the independent numpy/scipy
# implementation (bench/numpy_cost.py), on the same simulated room log, measured in one run.
# Usage: bench/compare_numpy.sh [duration_s=20] [beam_deg=0.25]
# Needs numpy and scipy (python3-numpy python3-scipy, or pip): $PYTHON, else the first of
# python3 and /usr/bin/python3 that imports them.
set -euo pipefail
cd "$(dirname "$0")/.."
has_numpy() { "$1" -c 'import numpy, scipy' 2>/dev/null; }
if [ -z "${PYTHON:-}" ]; then
  for candidate in python3 /usr/bin/python3; do
    if has_numpy "$candidate"; then PYTHON=$candidate; break; fi
  done
fi
if [ -z "${PYTHON:-}" ] || ! has_numpy "$PYTHON"; then
  echo "compare_numpy.sh: no python3 with numpy and scipy (apt-get install python3-numpy python3-scipy, or set PYTHON)" >&2
  exit 1
fi
duration=${1:-20}
beam=${2:-0.25}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
build/rqecal simulate --env room --seed 1 --duration "$duration" --beam-deg "$beam" --out "$dir" >/dev/null
args=(--poses "$dir/poses.txt" --scans "$dir/scans.txt" --calib 0.1,-0.05,0.2,2,-3,5,1
      --radius 0.15 --sigma 0.05)
# numpy's seconds are one evaluation's (projection, tree, sum); rqecal's first evaluation is the
# cold one to set beside it (the device's buffers and first launch), its second the warm one.
seconds() { "$PYTHON" -c 'import json,sys; d=json.load(sys.stdin); print(d.get("first_seconds", d["seconds"]), d["seconds"], d["points"], d["pairs"], repr(d["cost"]))'; }
read -r np_s _ points pairs np_cost < <("$PYTHON" bench/numpy_cost.py "${args[@]}" | seconds)
read -r grid_s grid_w _ grid_pairs grid_cost < <(build/rqecal cost "${args[@]}" --backend opencl --repeat 2 --json | seconds)
read -r list_s list_w _ _ list_cost < <(build/rqecal cost "${args[@]}" --backend opencl --neighbours flann --repeat 2 --json | seconds)
read -r cpu_s cpu_w _ _ cpu_cost < <(build/rqecal cost "${args[@]}" --backend cpu --repeat 2 --json | seconds)
echo "log: room ${duration} s, ${beam} deg beams: ${points} points, ${pairs} pairs (rqecal: ${grid_pairs})"
printf '%-34s %9s %9s %9s %9s  %s\n' "implementation" "cold s" "speed-up" "second s" "speed-up" "cost"
for row in "numpy/scipy (cKDTree)|$np_s|$np_s|$np_cost" "rqecal opencl, device grid|$grid_s|$grid_w|$grid_cost" \
           "rqecal opencl, FLANN pair list|$list_s|$list_w|$list_cost" "rqecal cpu reference (FLANN)|$cpu_s|$cpu_w|$cpu_cost"; do
  IFS='|' read -r name s w c <<<"$row"
  printf '%-34s %9.3f %8.1fx %9.3f %8.1fx  %s\n' "$name" "$s" "$("$PYTHON" -c "print($np_s/$s)")" \
    "$w" "$("$PYTHON" -c "print($np_s/$w)")" "$c"
done
