#!/usr/bin/env bash
# Scaling sweep: `rqecal cost --repeat 2` on simulated room logs of growing length (0.25° beams,
# 40 Hz: ~38,000 points per second): the cold first evaluation's time, the second's and its
# pairs/s, and the process's peak memory, per backend:
#   grid        the OpenCL device grid in double (the default of `rqecal cost`)
#   grid-float  the same grid with --precision float (calibrate's default, --precision auto)
#   flann       the host FLANN pair list, summed by the OpenCL kernel
#   cpu         the plain C++ reference (FLANN pair list, host sum)
# The two FLANN rows store every pair (8 bytes each), so they run only up to max_list_points.
# Usage: bench/scaling.sh [max_list_points=800000]   Prints a Markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
max_list=${1:-800000}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
echo "| log s | points | pairs | backend | cold s | second s | pairs/s | peak RSS MiB |"
echo "|---|---|---|---|---|---|---|---|"
for duration in 0.26 1 4 10 26 60; do
  build/rqecal simulate --env room --seed 1 --duration "$duration" --out "$dir" >/dev/null
  args=(--poses "$dir/poses.txt" --scans "$dir/scans.txt" --calib 0.1,-0.05,0.2,2,-3,5,1
        --radius 0.15 --sigma 0.05 --json)
  points=0
  for variant in grid grid-float flann cpu; do
    case $variant in
      grid) flags=(--backend opencl --neighbours grid --precision double) ;;
      grid-float) flags=(--backend opencl --neighbours grid --precision float) ;;
      flann) flags=(--backend opencl --neighbours flann) ;;
      cpu) flags=(--backend cpu) ;;
    esac
    if [[ $variant == flann || $variant == cpu ]] && [ "$points" -gt "$max_list" ]; then continue; fi
    out=$( { /usr/bin/time -f "RSS %M" build/rqecal cost "${args[@]}" "${flags[@]}" --repeat 2; } 2>&1 )
    points=$(sed -n 's/.*"points": \([0-9]*\).*/\1/p' <<<"$out")
    pairs=$(sed -n 's/.*"pairs": \([0-9]*\).*/\1/p' <<<"$out")
    seconds=$(sed -n 's/.*"seconds": \([0-9.e-]*\).*/\1/p' <<<"$out")
    cold=$(sed -n 's/.*"first_seconds": \([0-9.e-]*\).*/\1/p' <<<"$out")
    rss=$(sed -n 's/^RSS \([0-9]*\)/\1/p' <<<"$out")
    rate=$(awk -v p="$pairs" -v s="$seconds" 'BEGIN { printf "%.0f M", p / s / 1e6 }')
    echo "| $duration | $points | $pairs | $variant | $cold | $seconds | $rate | $((rss / 1024)) |"
  done
done
