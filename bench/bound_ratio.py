#!/usr/bin/env python3
"""A study's errors run by run against the Cramer-Rao bound of the same logs.

    bench/bound_ratio.py --study bench/results/paper_study.csv --bound bench/results/crb_paper.csv

--study: a CSV of paper_study or xsim_study (env or world, seed, x_mm ... scale_1e3, absolute
errors); --bound: a CSV of bench/crb.py --out (env, seed, std_x_mm ... std_scale_1e-3). For each
column, over the runs found in both: the runs' mean absolute error, the bound's (sqrt(2/pi) x its
std, averaged), their ratio with a 90 % interval from resampling the seeds (an environment's runs of one seed
share its trajectory and pose noise, so the seeds are the independent draws), and the rms of
error / bound std, which is 1 for an efficient unbiased estimator. Prints a Markdown table.
"""
import argparse
import csv
import math
import random

COLUMNS = [("x mm", "x_mm", "std_x_mm"), ("y mm", "y_mm", "std_y_mm"), ("z mm", "z_mm", "std_z_mm"),
           ("roll °", "roll_deg", "std_roll_deg"), ("pitch °", "pitch_deg", "std_pitch_deg"),
           ("yaw °", "yaw_deg", "std_yaw_deg"), ("scale ×1e-3", "scale_1e3", "std_scale_1e-3")]


def rows_by_run(path):
    with open(path, newline="") as f:
        return {(r.get("env") or r["world"], int(r["seed"])): r for r in csv.DictReader(f)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--study", required=True)
    ap.add_argument("--bound", required=True)
    a = ap.parse_args()
    study, bound = rows_by_run(a.study), rows_by_run(a.bound)
    runs = sorted(set(study) & set(bound))
    if not runs:
        raise SystemExit(f"bound_ratio.py: no run (env, seed) is in both {a.study} and {a.bound}")
    print(f"{len(runs)} runs of {a.study} with a bound in {a.bound}\n")
    print("| | " + " | ".join(name for name, _, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    seeds = sorted({seed for _, seed in runs})
    by_seed = {seed: [k for k in runs if k[1] == seed] for seed in seeds}
    rng = random.Random(1)
    resamples = [[k for seed in rng.choices(seeds, k=len(seeds)) for k in by_seed[seed]]
                 for _ in range(2000)]
    lines = {"mean abs error": [], "bound, mean abs": [], "ratio": [], "ratio, 90 % over seeds": [],
             "rms(error / bound std)": []}
    for _, err, std in COLUMNS:
        e = [abs(float(study[k][err])) for k in runs]
        s = [float(bound[k][std]) for k in runs]
        mean_e = sum(e) / len(e)
        mean_b = math.sqrt(2 / math.pi) * sum(s) / len(s)
        lines["mean abs error"].append(f"{mean_e:.3g}")
        lines["bound, mean abs"].append(f"{mean_b:.3g}")
        lines["ratio"].append(f"{mean_e / mean_b:.2f}")
        ratios = sorted(
            sum(abs(float(study[k][err])) for k in sample) /
            (math.sqrt(2 / math.pi) * sum(float(bound[k][std]) for k in sample)) for sample in resamples)
        lines["ratio, 90 % over seeds"].append(
            f"{ratios[len(ratios) // 20]:.2f}–{ratios[len(ratios) - 1 - len(ratios) // 20]:.2f}")
        lines["rms(error / bound std)"].append(
            f"{math.sqrt(sum((x / y) ** 2 for x, y in zip(e, s)) / len(e)):.2f}")
    for name, cells in lines.items():
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
