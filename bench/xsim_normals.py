#!/usr/bin/env python3
"""How range noise changes the plane kernel's normals: a noisy bench/xsim.py log against the same
beams without range noise, both projected at the truth (docs/cost.md, "The independent
simulator's floor is the normals' range noise").

    bench/xsim.py --world street --seed 1 --pose-noise-pos 0 --pose-noise-rot-deg 0 --out NOISY
    bench/xsim.py --world street --seed 1 --pose-noise-pos 0 --pose-noise-rot-deg 0 \\
        --range-noise 0 --out CLEAN
    bench/xsim_normals.py NOISY CLEAN [--no-smoothing]

For each radius: the share of sampled returns with a normal (the flatness test of
CostOptions::plane_flatness, 0.1), the share that changes class, and the angle between the two
normals. Ranges are smoothed as calibrate's default does (a quadratic over +-4 degrees of the
same surface), then every 3rd return is kept; the poses must be noise-free (the truth).
"""
import argparse
import json

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation


def smooth(r, ok, step, half=np.radians(4), jump=0.15):
    """Each return's range from a quadratic fit over its scan's returns within +-half on the same
    surface (ranges within `jump`), where at least 5 are (LidarLog::smoothed_ranges)."""
    n, m = len(r), int(round(half / step))
    rr = np.where(ok, r, np.nan)
    offsets = np.arange(-m, m + 1)
    idx = np.arange(n)[:, None] + offsets[None, :]
    inside = (idx >= 0) & (idx < n)
    rj = rr[np.clip(idx, 0, n - 1)]
    use = inside & np.isfinite(rj) & (np.abs(rj - rr[:, None]) <= jump)
    u = np.broadcast_to(offsets * step, use.shape)
    f = np.stack([np.ones_like(u), u, u * u], -1) * use[..., None]
    a = np.einsum('nki,nkj->nij', f, f)
    b = np.einsum('nki,nk->ni', f, np.nan_to_num(rj))
    good = ok & (use.sum(1) >= 5)
    c = np.zeros((n, 3))
    c[good] = np.linalg.solve(a[good], b[good][..., None])[..., 0]
    out = r.copy()
    keep = good & (c[:, 0] > 0)
    out[keep] = c[keep, 0]
    return out


def cloud(log, smoothing):
    """World points at the truth and a (scan, beam) id per return."""
    poses = np.loadtxt(log + '/poses.txt')
    t = json.load(open(log + '/truth.json'))['calibration']
    r_cl = Rotation.from_euler('ZYX', [t['yaw'], t['pitch'], t['roll']], degrees=True)
    t_cl = np.array([t['x'], t['y'], t['z']])
    points, ids = [], []
    with open(log + '/scans.txt') as f:
        for k, line in enumerate(l for l in f if not l.startswith('#')):
            v = line.split()
            stamp, a0, step = float(v[0]), float(v[1]), float(v[2])
            r = np.array([float(x) for x in v[5:]])
            j = np.argmin(np.abs(poses[:, 0] - stamp))
            r_gc = Rotation.from_quat(poses[j, 4:8])
            t_gc = poses[j, 1:4] * t['scale']
            ok = np.isfinite(r) & (r <= float(v[4])) & (r >= float(v[3]))
            if smoothing:
                r = smooth(r, ok, step)
            angle = a0 + step * np.arange(len(r))
            p_l = np.stack([r * np.cos(angle), r * np.sin(angle), 0 * r], 1)[ok]
            points.append(t_gc + r_gc.apply(r_cl.apply(p_l) + t_cl))
            ids.append(k * 100000 + np.nonzero(ok)[0])
    return np.concatenate(points), np.concatenate(ids)


def normals(p, queries, radius, flatness=0.1):
    """The least principal axis of each query's neighbours within radius (itself excluded),
    where they are at least 5 and pass the flatness test; else zero."""
    tree = cKDTree(p)
    out = np.zeros((len(queries), 3))
    for q, near in zip(queries, tree.query_ball_point(p[queries], radius)):
        near = [i for i in near if i != q]
        if len(near) < 5:
            continue
        d = p[near] - p[near].mean(0)
        w, v = np.linalg.eigh(d.T @ d / len(near))
        if w[0] <= flatness * w[1]:
            out[np.searchsorted(queries, q)] = v[:, 0]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('noisy')
    ap.add_argument('clean')
    ap.add_argument('--no-smoothing', action='store_true')
    ap.add_argument('--radii', default='0.2121,0.42,0.63', help='m')
    ap.add_argument('--every', type=int, default=40, help='sample every n-th return')
    a = ap.parse_args()
    pn, idn = cloud(a.noisy, not a.no_smoothing)
    pc, idc = cloud(a.clean, not a.no_smoothing)
    _, i, j = np.intersect1d(idn, idc, return_indices=True)
    pn, pc = pn[i][::3], pc[j][::3]  # the same returns, every 3rd (--thin 3)
    queries = np.arange(0, len(pn), a.every)
    print(f'{len(pn)} returns, {len(queries)} sampled')
    for radius in [float(x) for x in a.radii.split(',')]:
        nn, nc = normals(pn, queries, radius), normals(pc, queries, radius)
        has_n, has_c = nn.any(1), nc.any(1)
        both = has_n & has_c
        cos = np.abs((nn[both] * nc[both]).sum(1))
        angle = np.degrees(np.arccos(np.clip(cos, 0, 1)))
        walls = np.abs(nc[both][:, 2]) < 0.3
        # The walls' vertical tilt: the noisy normal turned to the clean one's side.
        side = np.sign((nn[both] * nc[both]).sum(1))
        dz = np.degrees(nn[both][walls, 2] * side[walls] - nc[both][walls, 2])
        print(f'within {radius} m: with a normal {has_n.mean():.3f} noisy / {has_c.mean():.3f} '
              f'clean, changing class {np.mean(has_n != has_c):.3f}; angle median '
              f'{np.median(angle):.2f} deg, walls mean {angle[walls].mean():.2f} deg; walls '
              f'vertical component change mean {dz.mean():+.3f} deg, rms '
              f'{np.sqrt((dz ** 2).mean()):.2f} deg')


if __name__ == '__main__':
    main()
