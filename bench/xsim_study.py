#!/usr/bin/env python3
"""rqecal calibrate on logs of the independent simulator (bench/xsim.py), beside the paper.

    bench/xsim_study.py --rqecal build/rqecal --worlds hall,street,yard --seeds 1,2,3 \\
        --duration 20 --out bench/results/xsim [-- extra calibrate flags]

Simulates each (world, seed) into OUT/logs/, calibrates it from its start (5 cm / 5 degrees /
10 % off) with rqecal's defaults plus the extra flags, and writes OUT.csv (one row a run) and
OUT.md (mean (std) absolute error per world, beside the paper's largest error of its five
environments).
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
PARAMS = ['x', 'y', 'z', 'roll', 'pitch', 'yaw', 'scale']
COLUMNS = ['x_mm', 'y_mm', 'z_mm', 'roll_deg', 'pitch_deg', 'yaw_deg', 'scale_1e3']
# The paper's mean absolute errors, the largest over its five environments (its Table).
PAPER_WORST = [4.6, 5.2, 5.2, 0.64, 0.18, 0.61, 1.2]


def errors(result, truth):
    """Absolute errors in the table's units: mm, degrees, relative scale x 1e-3."""
    out = []
    for k in PARAMS:
        e = result[k] - truth[k]
        out.append(abs(e) * 1000 if k in ('x', 'y', 'z') else
                   abs(e / truth[k]) * 1000 if k == 'scale' else abs(e))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rqecal', default='build/rqecal')
    ap.add_argument('--worlds', default='hall,street,yard')
    ap.add_argument('--seeds', default='1,2,3')
    ap.add_argument('--duration', type=float, default=20)
    ap.add_argument('--motion', default='wander', help='wander or loop (bench/xsim.py)')
    ap.add_argument('--out', required=True, help='OUT.csv, OUT.md and OUT/logs/')
    ap.add_argument('extra', nargs='*', help='flags passed on to rqecal calibrate (after --)')
    a = ap.parse_args()
    rows = []
    start = time.time()
    for world in a.worlds.split(','):
        for seed in [int(s) for s in a.seeds.split(',')]:
            log = os.path.join(a.out, 'logs', f'{world}_{a.motion}_{seed}')
            if not os.path.exists(os.path.join(log, 'truth.json')):
                subprocess.run([sys.executable, os.path.join(HERE, 'xsim.py'), '--world', world,
                                '--seed', str(seed), '--duration', str(a.duration),
                                '--motion', a.motion, '--out', log],
                               check=True)
            truth = json.load(open(os.path.join(log, 'truth.json')))
            init = open(os.path.join(log, 'init.txt')).read().strip()
            result_path = os.path.join(log, 'result.json')
            t0 = time.time()
            subprocess.run([a.rqecal, 'calibrate', '--poses', os.path.join(log, 'poses.txt'),
                            '--scans', os.path.join(log, 'scans.txt'), '--init', init,
                            '--quiet', '--out', result_path] + a.extra,
                           check=True, stdout=subprocess.DEVNULL)
            result = json.load(open(result_path))
            e = errors(result['calibration'], truth['calibration'])
            rows.append([world, seed] + e + [result['evaluations'], time.time() - t0])
            print(f'{world} {seed}: ' + ' '.join(f'{v:.3g}' for v in e) +
                  f", {result['evaluations']} evaluations, {time.time() - t0:.0f} s", flush=True)
    with open(a.out + '.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['world', 'seed'] + COLUMNS + ['evaluations', 'seconds'])
        for r in rows:
            w.writerow(r[:2] + [f'{v:.4g}' for v in r[2:9]] + [r[9], f'{r[10]:.1f}'])
    with open(a.out + '.md', 'w') as f:
        f.write('| world | runs | x mm | y mm | z mm | roll ° | pitch ° | yaw ° | scale ×1e-3 |\n')
        f.write('|---|---|---|---|---|---|---|---|---|\n')
        for world in a.worlds.split(',') + ['all']:
            e = np.array([r[2:9] for r in rows if world in ('all', r[0])])
            cells = [f'{m:.3g} ({s:.2g})' for m, s in zip(e.mean(0), e.std(0))]
            f.write(f'| {world} | {len(e)} | ' + ' | '.join(cells) + ' |\n')
        f.write('| the paper, worst of its five | | ' +
                ' | '.join(str(v) for v in PAPER_WORST) + ' |\n\n')
        extra = ' '.join(a.extra) if a.extra else 'none'
        f.write(f'Mean (std) absolute error over seeds {a.seeds}, {a.duration:g} s logs of '
                f'bench/xsim.py (motion {a.motion}); extra calibrate flags: {extra}; '
                f'{time.time() - start:.0f} s in all.\n')


if __name__ == '__main__':
    main()
