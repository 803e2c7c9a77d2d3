#!/usr/bin/env python3
"""Independent numpy/scipy implementation of the lidar calibration cost.

Serves as an oracle for the C++ tool and as its speed baseline.  Frames: G world,
C egomotion sensor, L lidar.  A lidar point projects to
    p_G = s * t_k + R_k (R_C_L p_L + t_C_L),   R_C_L = Rz(yaw) Ry(pitch) Rx(roll)
with T_G_C(k) = (R_k, t_k) interpolated at scan time + dt.  The cost is
    -sum_{i<=j, |x_i-x_j|<=r} N(x_i - x_j; Sigma_i + Sigma_j + 2 sigma^2 I).
Run with --self-test to check the vectorised sum against a brute-force loop.
"""
import argparse
import json
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

CHUNK = 2_000_000  # pairs per vectorised chunk (bounds memory)


# ---------------------------------------------------------------- file input
def load_poses(path):
    """TUM poses -> (times (K,), t (K,3), unit quaternions xyzw (K,4)), sorted by time."""
    rows = [l.split() for l in open(path) if l.strip() and not l.lstrip().startswith('#')]
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    a = a[np.argsort(a[:, 0], kind='stable')]
    q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
    return a[:, 0], a[:, 1:4], q


def load_scans(path):
    """Scans -> (scan stamps (S,), per-point scan index (M0,), lidar-frame points (M0,3)).

    Invalid returns (nan, inf, outside [range_min, range_max]) are dropped here since
    that does not depend on the calibration parameters.
    """
    stamps, idx, pts = [], [], []
    for line in open(path):
        if not line.strip() or line.lstrip().startswith('#'):
            continue
        v = np.array(line.split(), dtype=np.float64)
        tau, amin, ainc, rmin, rmax, r = v[0], v[1], v[2], v[3], v[4], v[5:]
        a = amin + ainc * np.arange(r.size)
        with np.errstate(invalid='ignore'):
            ok = np.isfinite(r) & (r >= rmin) & (r <= rmax)
        r, a = r[ok], a[ok]
        pts.append(np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1))
        idx.append(np.full(r.size, len(stamps), dtype=np.int64))
        stamps.append(tau)
    if not stamps:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
    return np.array(stamps), np.concatenate(idx), np.concatenate(pts)


# ---------------------------------------------------------------- geometry
def rot_rpy(roll, pitch, yaw):
    """Rz(yaw) Ry(pitch) Rx(roll), angles in radians."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def quat_to_rot(q):
    """Stacked unit quaternions (n,4) in xyzw order -> rotation matrices (n,3,3)."""
    x, y, z, w = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)


def interpolate_poses(times, t, q, query):
    """Poses at query times (linear translation, shortest-path slerp).

    Returns (valid mask, t (n,3), R (n,3,3)) for the queries inside [times[0], times[-1]].
    """
    valid = (query >= times[0]) & (query <= times[-1]) if times.size >= 1 else np.zeros(query.shape, bool)
    qt = query[valid]
    if times.size == 1:
        return valid, np.repeat(t, qt.size, 0), quat_to_rot(np.repeat(q, qt.size, 0))
    k = np.clip(np.searchsorted(times, qt, side='right') - 1, 0, times.size - 2)
    dtk = times[k + 1] - times[k]
    u = np.where(dtk > 0, (qt - times[k]) / np.where(dtk > 0, dtk, 1.0), 0.0)[:, None]
    tr = (1 - u) * t[k] + u * t[k + 1]
    q0, q1 = q[k], q[k + 1].copy()
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1                      # shortest path
    dot = np.abs(dot)[:, None]
    th = np.arccos(np.clip(dot, -1.0, 1.0))
    lin = dot > 1 - 1e-10                  # nearly identical: lerp avoids 0/0
    sth = np.where(lin, 1.0, np.sin(th))
    w0 = np.where(lin, 1 - u, np.sin((1 - u) * th) / sth)
    w1 = np.where(lin, u, np.sin(u * th) / sth)
    qi = w0 * q0 + w1 * q1
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    return valid, tr, quat_to_rot(qi)


def project(poses, scans, calib, dt, sp, sr):
    """World points (M,3), covariances as 6 columns xx,yy,zz,xy,xz,yz (M,6), scans used."""
    times, tpos, quat = poses
    stamps, sidx, pl = scans
    x, y, z, roll, pitch, yaw, s = calib
    Rcl, tcl = rot_rpy(roll, pitch, yaw), np.array([x, y, z])
    valid, tk, Rk = interpolate_poses(times, tpos, quat, stamps + dt)
    slot = np.cumsum(valid) - 1            # scan index -> row in tk/Rk
    keep = valid[sidx]
    row = slot[sidx[keep]]
    qc = pl[keep] @ Rcl.T + tcl            # q = R_C_L p_L + t_C_L
    u = np.einsum('nij,nj->ni', Rk[row], qc)  # R_k q
    X = s * tk[row] + u
    return X, point_cov(u, s, sp, sr), int(valid.sum())


def point_cov(u, s, sp, sr):
    """Sigma = J Q J^T as 6 columns xx,yy,zz,xy,xz,yz, for u = R_k q (n,3).

    J Q J^T = s^2 sp^2 I + sr^2 [u]x [u]x^T  with  [u]x [u]x^T = |u|^2 I - u u^T.
    """
    diag = s * s * sp * sp + sr * sr * np.sum(u * u, axis=1)
    sig = np.empty((u.shape[0], 6))
    for c, (a, b) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
        sig[:, c] = (diag if a == b else 0.0) - sr * sr * u[:, a] * u[:, b]
    return sig


# ---------------------------------------------------------------- cost
def gauss(d, S):
    """N(d; S) for stacked d (n,3) and symmetric S as 6 columns (n,6), closed-form adjugate."""
    a, b, c, e, f, g = S.T                 # xx yy zz xy xz yz
    A00, A11, A22 = b * c - g * g, a * c - f * f, a * b - e * e
    A01, A02, A12 = f * g - e * c, e * g - b * f, e * f - a * g
    det = a * A00 + e * A01 + f * A02
    dx, dy, dz = d.T
    quad = (A00 * dx * dx + A11 * dy * dy + A22 * dz * dz
            + 2 * (A01 * dx * dy + A02 * dx * dz + A12 * dy * dz)) / det
    return np.exp(-0.5 * quad) / np.sqrt((2 * np.pi) ** 3 * det)


def pair_sum(X, sig, r, sigma):
    """(sum over i<=j, sum over i<j, sum over i==j, number of i<j pairs) within radius r."""
    iso = np.array([1, 1, 1, 0, 0, 0]) * 2 * sigma * sigma
    pairs = cKDTree(X).query_pairs(r, output_type='ndarray')
    cross = 0.0
    for k in range(0, len(pairs), CHUNK):
        i, j = pairs[k:k + CHUNK, 0], pairs[k:k + CHUNK, 1]
        cross += gauss(X[i] - X[j], sig[i] + sig[j] + iso).sum()
    selfs = gauss(np.zeros_like(X), 2 * sig + iso).sum()
    return cross + selfs, cross, selfs, len(pairs)


def evaluate(poses, scans, calib, dt, r, sigma, sp, sr):
    t0 = time.perf_counter()
    X, sig, used = project(poses, scans, calib, dt, sp, sr)
    total, cross, selfs, npairs = pair_sum(X, sig, r, sigma)
    secs = time.perf_counter() - t0
    M = X.shape[0]
    ent = float(-np.log((2 * cross + selfs) / M ** 2)) if M else None  # null in JSON
    return dict(points=M, pairs=npairs, sum=total, cost=-total, entropy=ent, seconds=secs,
                scans_used=used, scans_dropped=int(scans[0].size - used))


# ---------------------------------------------------------------- self-test
def self_test():
    rng = np.random.default_rng(12345)
    M, r, sigma, s, sp, sr = 300, 0.35, 0.05, 1.3, 0.02, np.radians(2.0)
    X = rng.uniform(0, 1, (M, 3))
    # random per-point covariance built exactly as J Q J^T, to check the closed form too
    u = rng.normal(0, 2, (M, 3))
    Q = np.diag([sp * sp] * 3 + [sr * sr] * 3)
    full = []
    for v in u:
        J = np.hstack([s * np.eye(3), -np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])])
        full.append(J @ Q @ J.T)
    full = np.array(full)
    sig = point_cov(u, s, sp, sr)
    assert np.allclose(sig, full[:, [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]], rtol=1e-13, atol=1e-18)
    fast, _, _, npairs = pair_sum(X, sig, r, sigma)
    brute, nb = 0.0, 0
    for i in range(M):
        for j in range(i, M):
            d = X[i] - X[j]
            if np.linalg.norm(d) > r:
                continue
            nb += i < j
            S = full[i] + full[j] + 2 * sigma * sigma * np.eye(3)
            brute += np.exp(-0.5 * d @ np.linalg.solve(S, d)) / np.sqrt((2 * np.pi) ** 3 * np.linalg.det(S))
    rel = abs(fast - brute) / abs(brute)
    print(f'pair sum: vectorised {fast:.15g}  brute {brute:.15g}  rel diff {rel:.2e}  pairs {npairs}/{nb}')
    assert rel < 1e-12 and npairs == nb
    # interpolation: midpoint of yaw 0 and yaw 90 deg must be yaw 45 deg, translation halfway
    qz = np.array([[0, 0, 0, 1], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    ok, tr, R = interpolate_poses(np.array([0., 1.]), np.array([[0., 0, 0], [2., 4, 6]]), qz,
                                  np.array([0.5, 1.5]))
    yaw = np.degrees(np.arctan2(R[0, 1, 0], R[0, 0, 0]))
    print(f'interp: yaw {yaw:.12f} deg  t {tr[0]}  valid {ok}')
    assert ok.tolist() == [True, False] and abs(yaw - 45) < 1e-12
    assert np.allclose(R[0], rot_rpy(0, 0, np.pi / 4), atol=1e-15) and np.allclose(tr[0], [1, 2, 3])
    print('self-test OK')


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--poses')
    p.add_argument('--scans')
    p.add_argument('--calib', help='x,y,z,roll,pitch,yaw,scale (angles in degrees)')
    p.add_argument('--time-offset', type=float, default=0.0)
    p.add_argument('--radius', type=float)
    p.add_argument('--sigma', type=float, default=0.05)
    p.add_argument('--pose-sigma-pos', type=float, default=0.0)
    p.add_argument('--pose-sigma-rot-deg', type=float, default=0.0)
    p.add_argument('--self-test', action='store_true')
    a = p.parse_args()
    if a.self_test:
        return self_test()
    if not (a.poses and a.scans and a.calib and a.radius is not None):
        p.error('--poses, --scans, --calib and --radius are required')
    c = [float(v) for v in a.calib.split(',')]
    if len(c) != 7:
        p.error('--calib needs 7 comma-separated values')
    calib = c[:3] + [np.radians(v) for v in c[3:6]] + [c[6]]
    res = evaluate(load_poses(a.poses), load_scans(a.scans), calib, a.time_offset, a.radius,
                   a.sigma, a.pose_sigma_pos, np.radians(a.pose_sigma_rot_deg))
    json.dump(res, sys.stdout)
    print()


if __name__ == '__main__':
    main()
