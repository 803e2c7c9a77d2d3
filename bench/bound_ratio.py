#!/usr/bin/env python3
"""A study's errors run by run against the Cramer-Rao bound of the same logs.

    bench/bound_ratio.py --study bench/results/paper_study.csv \\
        --bound bench/results/crb_paper.csv

--study: a CSV of paper_study or xsim_study (env or world, seed, x_mm ... scale_1e3, absolute
errors); --bound: a CSV of bench/crb.py --out (env, seed, std_x_mm ... std_scale_1e-3). For each
column, over the runs found in both: the runs' mean absolute error, the bound's (sqrt(2/pi) x its
std, averaged), their ratio with a 90 % interval from resampling the seeds (an environment's runs
of one seed share its trajectory and pose noise, so the seeds are the independent draws), and the
rms of error / bound std, which is 1 for an efficient unbiased estimator. Prints a Markdown table.
"""
import argparse
import csv
import math
import os
import random
import sys

COLUMNS = [("x mm", "x_mm", "std_x_mm"), ("y mm", "y_mm", "std_y_mm"), ("z mm", "z_mm", "std_z_mm"),
           ("roll °", "roll_deg", "std_roll_deg"), ("pitch °", "pitch_deg", "std_pitch_deg"),
           ("yaw °", "yaw_deg", "std_yaw_deg"), ("scale ×1e-3", "scale_1e3", "std_scale_1e-3")]
MEAN_ABS = math.sqrt(2 / math.pi)  # a Gaussian's mean absolute value over its std


def read_runs(path, columns):
    """{(env, seed): {column: value}} of a CSV, or SystemExit naming the file and line."""
    runs, tool = {}, os.path.basename(sys.argv[0])
    try:
        f = open(path, newline="")
    except OSError as e:
        raise SystemExit(f"{tool}: {path}: {e.strerror}")
    with f:
        reader = csv.DictReader(f)
        env = "env" if "env" in (reader.fieldnames or []) else "world"
        missing = [c for c in [env, "seed"] + columns if c not in (reader.fieldnames or [])]
        if missing:
            raise SystemExit(f"{tool}: {path}: no column {', '.join(missing)}")
        for row in reader:
            try:
                runs[(row[env], int(row["seed"]))] = {c: float(row[c]) for c in columns}
            except (TypeError, ValueError):
                raise SystemExit(f"{tool}: {path}:{reader.line_num}: not a number in "
                                 f"seed or {', '.join(columns)}")
    return runs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--study", required=True)
    ap.add_argument("--bound", required=True)
    a = ap.parse_args()
    study = read_runs(a.study, [err for _, err, _ in COLUMNS])
    bound = read_runs(a.bound, [std for _, _, std in COLUMNS])
    runs = sorted(set(study) & set(bound))
    if not runs:
        raise SystemExit(f"bound_ratio.py: no run (env, seed) is in both {a.study} and {a.bound}")
    seeds = sorted({seed for _, seed in runs})
    by_seed = {seed: [k for k in runs if k[1] == seed] for seed in seeds}
    rng = random.Random(1)
    resamples = [[k for seed in rng.choices(seeds, k=len(seeds)) for k in by_seed[seed]]
                 for _ in range(2000)]

    def ratio(sample, err, std):
        return (sum(abs(study[k][err]) for k in sample) /
                (MEAN_ABS * sum(bound[k][std] for k in sample)))

    lines = {"mean abs error": [], "bound, mean abs": [], "ratio": [],
             "ratio, 90 % over seeds": [], "rms(error / bound std)": []}
    for _, err, std in COLUMNS:
        mean_error = sum(abs(study[k][err]) for k in runs) / len(runs)
        mean_bound = MEAN_ABS * sum(bound[k][std] for k in runs) / len(runs)
        lines["mean abs error"].append(f"{mean_error:.3g}")
        lines["bound, mean abs"].append(f"{mean_bound:.3g}")
        lines["ratio"].append(f"{ratio(runs, err, std):.2f}")
        r = sorted(ratio(sample, err, std) for sample in resamples)
        low, high = r[len(r) // 20], r[len(r) - 1 - len(r) // 20]
        lines["ratio, 90 % over seeds"].append(f"{low:.2f}–{high:.2f}")
        rms = math.sqrt(sum((study[k][err] / bound[k][std]) ** 2 for k in runs) / len(runs))
        lines["rms(error / bound std)"].append(f"{rms:.2f}")
    print(f"{len(runs)} runs of {a.study} with a bound in {a.bound}\n")
    print("| | " + " | ".join(name for name, _, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name, cells in lines.items():
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
