#!/usr/bin/env bash
# Scaling sweep: one cold evaluation (`rqecal cost`) on simulated room logs of growing length
# (0.25° beams, 40 Hz: ~38,000 points per second), time and peak memory per backend.
# Usage: bench/scaling.sh [max_cpu_points=800000]   Prints a Markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
max_cpu=${1:-800000}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
echo "| log s | points | pairs | backend | seconds | peak RSS MiB |"
echo "|---|---|---|---|---|---|"
for duration in 0.26 1 4 10 26 60; do
  build/rqecal simulate --env room --seed 1 --duration "$duration" --out "$dir" >/dev/null
  args=(--poses "$dir/poses.txt" --scans "$dir/scans.txt" --calib 0.1,-0.05,0.2,2,-3,5,1
        --radius 0.15 --sigma 0.05 --json)
  points=0
  for backend in opencl cpu; do
    # The reference backend keeps every pair (8 bytes each): only on the smaller logs.
    if [ "$backend" = cpu ] && [ "$points" -gt "$max_cpu" ]; then continue; fi
    out=$( { /usr/bin/time -f "RSS %M" build/rqecal cost "${args[@]}" --backend "$backend"; } 2>&1 )
    points=$(sed -n 's/.*"points": \([0-9]*\).*/\1/p' <<<"$out")
    pairs=$(sed -n 's/.*"pairs": \([0-9]*\).*/\1/p' <<<"$out")
    seconds=$(sed -n 's/.*"seconds": \([0-9.e-]*\).*/\1/p' <<<"$out")
    rss=$(sed -n 's/^RSS \([0-9]*\)/\1/p' <<<"$out")
    echo "| $duration | $points | $pairs | $backend | $seconds | $((rss / 1024)) |"
  done
done
