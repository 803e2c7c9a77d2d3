#!/usr/bin/env python3
"""Two studies of the same logs, run by run: did a change move the absolute errors?

    bench/paired.py --base bench/results/paper_study.csv --test OTHER.csv

Both CSVs as paper_study or xsim_study write them (env or world, seed, x_mm ... scale_1e3,
absolute errors). Over the runs found in both, per environment and over all: each column's mean
absolute error before and after, and the mean change with its standard error. An environment's
runs are independent seeds; over all environments the runs of one seed share its trajectory
draw, so there the standard error is over the seeds' mean changes. Prints a Markdown table.
"""
import argparse
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bound_ratio import COLUMNS, read_runs  # noqa: E402


def mean(values):
    return sum(values) / len(values)


def standard_error(values):
    if len(values) < 2:
        return float("nan")
    m = mean(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1) / len(values))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True)
    ap.add_argument("--test", required=True)
    a = ap.parse_args()
    errors = [err for _, err, _ in COLUMNS]
    base, test = read_runs(a.base, errors), read_runs(a.test, errors)
    runs = sorted(set(base) & set(test))
    if not runs:
        raise SystemExit(f"paired.py: no run (env, seed) is in both {a.base} and {a.test}")
    envs = sorted({env for env, _ in runs})
    print(f"{len(runs)} runs in both {a.base} (before) and {a.test} (after); each cell: "
          "before → after mean absolute error, and the change ± its standard error\n")
    print("| env | runs | " + " | ".join(name for name, _, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 2) + "|")
    for env in envs + ["all"]:
        group = [k for k in runs if env in ("all", k[0])]
        cells = []
        for _, err, _ in COLUMNS:
            change = {k: abs(test[k][err]) - abs(base[k][err]) for k in group}
            if env == "all":
                seeds = sorted({seed for _, seed in group})
                se = standard_error([mean([change[k] for k in group if k[1] == s]) for s in seeds])
            else:
                se = standard_error(list(change.values()))
            before = mean([abs(base[k][err]) for k in group])
            after = mean([abs(test[k][err]) for k in group])
            cells.append(f"{before:.3g} → {after:.3g} ({mean(list(change.values())):+.2g} ± "
                         f"{se:.1g})")
        print(f"| {env} | {len(group)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
