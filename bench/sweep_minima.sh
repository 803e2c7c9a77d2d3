#!/usr/bin/env bash
# The paper's single-parameter figure on each of its environments: `rqecal sweep` about the truth
# of a simulated log (the paper's sensor and noise, 20 s), and where each parameter's cost is
# lowest, refined by a parabola through the lowest sample and its two neighbours.
# Usage: bench/sweep_minima.sh OUT_DIR [seed=1] [duration_s=20] [thin=4] [rqecal sweep flags...]
#   writes OUT_DIR/<env>.png and OUT_DIR/<env>.csv, prints a Markdown table (needs python3).
#   SIMULATE_FLAGS: extra `rqecal simulate` flags, e.g. noise-free logs:
#     SIMULATE_FLAGS="--range-noise 0 --pose-noise-pos 0 --pose-noise-rot-deg 0" \
#       bench/sweep_minima.sh OUT 1 20 4 --smooth-poses 0 --smooth-ranges-deg 0
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: bench/sweep_minima.sh OUT_DIR [seed] [duration_s] [thin] [rqecal sweep flags...]}
seed=${2:-1}
duration=${3:-20}
thin=${4:-4}
shift $(($# < 4 ? $# : 4))
mkdir -p "$out"
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
echo "| env | x mm | y mm | z mm | roll ° | pitch ° | yaw ° | scale ×1e-3 |"
echo "|---|---|---|---|---|---|---|---|"
for env in room parking plane_city forest triangles; do
  # shellcheck disable=SC2086  # SIMULATE_FLAGS is a list of words
  build/rqecal simulate --env "$env" --seed "$seed" --duration "$duration" --out "$dir/$env" \
    ${SIMULATE_FLAGS:-} >/dev/null
  truth=$(python3 -c '
import json, sys
c = json.load(open(sys.argv[1]))["calibration"]
print(",".join(str(c[k]) for k in ("x", "y", "z")) + "," +
      ",".join(str(c[k]) for k in ("roll", "pitch", "yaw")) + "," + str(c["scale"]))
' "$dir/$env/truth.json")
  build/rqecal sweep --poses "$dir/$env/poses.txt" --scans "$dir/$env/scans.txt" \
    --calib "$truth" --thin "$thin" --steps 21 --span-translation 0.05 --span-rotation-deg 2 \
    --span-scale 0.05 --out "$dir/$env/sweep" "$@" >/dev/null
  cp "$dir/$env/sweep/sweep.png" "$out/$env.png"
  cp "$dir/$env/sweep/sweep.csv" "$out/$env.csv"
  python3 - "$env" "$out/$env.csv" <<'EOF'
import csv, sys
env, path = sys.argv[1], sys.argv[2]
rows = {}
for r in csv.DictReader(open(path)):
    rows.setdefault(r["parameter"], []).append((float(r["offset_display"]), float(r["cost"])))
# offset_display is in mm, degrees and percent; the table's scale column is 1e-3.
factor = {"scale": 10.0}
cells = []
for name in ("x", "y", "z", "roll", "pitch", "yaw", "scale"):
    s = sorted(rows[name])
    k = min(range(len(s)), key=lambda i: s[i][1])
    if 0 < k < len(s) - 1:
        (x0, y0), (x1, y1), (x2, y2) = s[k - 1], s[k], s[k + 1]
        d = (y0 - 2 * y1 + y2)
        v = x1 + 0.5 * (x1 - x0) * (y0 - y2) / d if d > 0 else x1
        cells.append("%+.3g" % (v * factor.get(name, 1.0)))
    else:
        cells.append("%+.3g (edge)" % (s[k][0] * factor.get(name, 1.0)))
print("| %s | %s |" % (env, " | ".join(cells)))
EOF
done
