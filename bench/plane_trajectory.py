#!/usr/bin/env python3
"""Research prototype: the slow pose residual of smoothed poses estimated by Gauss-Newton on
point-to-plane residuals (bench/crb.py's model), to see how much of it an estimator of the
trajectory can take out (docs/cost.md, "The pose correction against the bound").

It needs a log and its noise-free twin (the same rqecal simulate --seed, noise set to 0): the
twin gives the true residual and associates each return with a planar patch. The calibration is
held at the truth. The poses are smoothed (a quartic Savitzky-Golay over +-0.4 s), then a
correction on nodes every --node-spacing s (position and rotation, 6 a node) is estimated
jointly with the patches (offset and tilt, 3 each), under a prior from --prior:
- raw: the raw poses observe the corrected trajectory with white noise (5 cm, 1 deg per axis);
- smoothed: each node independently N(0, 0.11 deg, 5.5 mm), what smoothing leaves;
- spline: the raw poses as in raw, and --spline-weight / sigma^2 on each node's second
  difference (smoothness).
Prints, per iteration, the rms over the nodes of the true residual and of what is left of it.
Needs numpy and scipy; about 30 s a run on two cores.
"""
import argparse
import json
import math

import numpy as np
from scipy import sparse
from scipy.signal import savgol_filter
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation, Slerp

import crb


def smooth_poses(pos, rot, window=161):
    """Quartic Savitzky-Golay over `window` poses, on positions and sign-continuous quaternions."""
    q = rot.as_quat()
    for k in range(1, len(q)):
        if np.dot(q[k], q[k - 1]) < 0:
            q[k] = -q[k]
    q = savgol_filter(q, window, 4, axis=0, mode="interp")
    return (savgol_filter(pos, window, 4, axis=0, mode="interp"),
            Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True)))


def matched_returns(scans_exact, scans_noisy):
    """The returns both logs have, per scan (a noisy range can leave the window)."""
    pe, pn, scan_of = [], [], []
    for k, (a, b) in enumerate(zip(scans_exact, scans_noisy)):
        if len(a) != len(b):
            ang_a, ang_b = np.round(np.arctan2(a[:, 1], a[:, 0]), 6), np.round(np.arctan2(b[:, 1], b[:, 0]), 6)
            common = np.intersect1d(ang_a, ang_b)
            a, b = a[np.isin(ang_a, common)], b[np.isin(ang_b, common)]
        pe.append(a)
        pn.append(b)
        scan_of.append(np.full(len(a), k))
    return np.concatenate(pe), np.concatenate(pn), np.concatenate(scan_of)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--exact", required=True, help="the noise-free log's folder")
    ap.add_argument("--noisy", required=True, help="the noisy log's folder (the same seed)")
    ap.add_argument("--node-spacing", type=float, default=0.05)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--prior", choices=("raw", "smoothed", "spline"), default="spline")
    ap.add_argument("--spline-weight", type=float, default=1e3)
    ap.add_argument("--min-incidence", type=float, default=1.0,
                    help="floor on |b . n| in a return's std 5 cm x |b . n| (1: all alike)")
    ap.add_argument("--synthetic", action="store_true",
                    help="replace the smoothed poses by the truth less a random error linear "
                         "between the nodes, and the noisy scans by the exact ones: the model holds")
    a = ap.parse_args()

    c = json.load(open(f"{a.exact}/truth.json"))["calibration"]
    s = c["scale"]
    t_pose, pos_true, rot_true = crb.read_poses(f"{a.exact}/poses.txt")
    t_noisy, pos_raw, rot_raw = crb.read_poses(f"{a.noisy if not a.synthetic else a.exact}/poses.txt")
    if not np.allclose(t_pose, t_noisy):
        raise SystemExit("the two logs' poses have other stamps: not twins")
    nodes = crb.Nodes(t_pose[0], t_pose[-1], a.node_spacing)
    if a.synthetic:
        rng = np.random.default_rng(7)
        error = np.concatenate([rng.normal(0, 5.5e-3, (nodes.count, 3)),
                                rng.normal(0, math.radians(0.11), (nodes.count, 3))], 1)
        e = nodes.value(error, t_pose)
        pos_s, rot_s = pos_true - e[:, :3], Rotation.from_rotvec(-e[:, 3:]) * rot_true
    else:
        pos_s, rot_s = smooth_poses(pos_raw, rot_raw)

    stamps, scans_exact = crb.read_scans(f"{a.exact}/scans.txt")
    _, scans_noisy = crb.read_scans(f"{a.exact if a.synthetic else a.noisy}/scans.txt")
    p_exact_L, p_L, scan_of = matched_returns(scans_exact, scans_noisy)
    R_true = Slerp(t_pose, rot_true)(stamps).as_matrix()
    t_true = np.stack([np.interp(stamps, t_pose, pos_true[:, i]) for i in range(3)], 1)
    p_exact, _ = crb.project(c, t_true[scan_of], R_true[scan_of], p_exact_L)
    patch, normals, centres = crb.planar_patches(p_exact, 0.5, 12, 2.0)
    keep = patch >= 0
    patch, p_L, scan_of = patch[keep], p_L[keep], scan_of[keep]
    n_patch = len(normals)

    def residual_of(pos, rot):  # world-frame (position, rotation vector) from the smoothed poses
        return np.concatenate([pos - pos_s, (rot * rot_s.inv()).as_rotvec()], 1)

    H, b_true = nodes.normal_equations(t_pose, residual_of(pos_true, rot_true))
    true_nodes = np.linalg.solve(H, b_true)
    _, b_raw = nodes.normal_equations(t_pose, residual_of(pos_raw, rot_raw))
    sigma = np.array([0.05 / s] * 3 + [math.radians(1.0)] * 3)  # the raw poses' white noise
    D2 = np.diff(np.eye(nodes.count), 2, axis=0)
    smoothness = D2.T @ D2

    delta = np.zeros((nodes.count, 6))
    R_s = Slerp(t_pose, rot_s)(stamps)
    t_s = np.stack([np.interp(stamps, t_pose, pos_s[:, i]) for i in range(3)], 1)
    lo, al = nodes.at(stamps)
    t_CL = np.array([c["x"], c["y"], c["z"]])
    for iteration in range(a.iterations + 1):
        left = delta - true_nodes
        rms = lambda v: np.sqrt((v ** 2).mean(0))  # noqa: E731
        print(f"iteration {iteration}: rotation true {np.degrees(rms(true_nodes)[3:]).round(4)} "
              f"left {np.degrees(rms(left)[3:]).round(4)} deg about world x, y, z; position true "
              f"{(1e3 * s * rms(true_nodes)[:3]).round(2)} left {(1e3 * s * rms(left)[:3]).round(2)} mm",
              flush=True)
        if iteration == a.iterations:
            break
        d = nodes.value(delta, stamps)
        R_k = (Rotation.from_rotvec(d[:, 3:]) * R_s).as_matrix()
        p, Rq = crb.project(c, (t_s + d[:, :3])[scan_of], R_k[scan_of], p_L)
        if iteration == 0:  # the patches fitted to the returns as first projected
            for P in range(n_patch):
                q = p[patch == P]
                centres[P] = q.mean(0)
                normals[P] = np.linalg.eigh(np.cov((q - centres[P]).T))[1][:, 0]
        n = normals[patch]
        rel = p - centres[patch]
        r = (n * rel).sum(1)
        beam = Rq - np.einsum("nij,j->ni", R_k[scan_of], t_CL)
        beam /= np.linalg.norm(beam, axis=1, keepdims=True)
        w = 1 / (0.05 * np.maximum(np.abs((beam * n).sum(1)), a.min_incidence)) ** 2
        per_node = np.concatenate([s * n, np.cross(Rq, n)], 1)
        u1, u2 = crb.tangent_basis(normals)
        nx = 6 * nodes.count
        lo_p, al_p = lo[scan_of], al[scan_of]
        cols = np.concatenate([6 * lo_p[:, None] + np.arange(6), 6 * (lo_p + 1)[:, None] + np.arange(6),
                               nx + 3 * patch[:, None] + np.arange(3)], 1)
        vals = np.concatenate([per_node * (1 - al_p)[:, None], per_node * al_p[:, None],
                               np.stack([-np.ones(len(p)), (u1[patch] * rel).sum(1),
                                         (u2[patch] * rel).sum(1)], 1)], 1)
        J = sparse.csr_matrix((vals.ravel(), (np.repeat(np.arange(len(p)), 15), cols.ravel())),
                              shape=(len(p), nx + 3 * n_patch))
        A = (J.T @ sparse.diags(w) @ J).tolil()
        g = -(J.T @ (w * r))
        for k in range(6):
            idx = 6 * np.arange(nodes.count) + k
            if a.prior == "smoothed":
                std = 5.5e-3 / s if k < 3 else math.radians(0.11)
                M, target = np.eye(nodes.count) / std ** 2, np.zeros(nodes.count)
            else:
                M = (H + (a.spline_weight * smoothness if a.prior == "spline" else 0)) / sigma[k] ** 2
                target = b_raw[:, k] / sigma[k] ** 2
            A[np.ix_(idx, idx)] = A[np.ix_(idx, idx)].toarray() + M
            g[idx] += target - M @ delta[:, k]
        step = spsolve(A.tocsc() + 1e-9 * sparse.identity(A.shape[0]), g)
        delta += step[:nx].reshape(nodes.count, 6)
        dp = step[nx:].reshape(n_patch, 3)
        centres += dp[:, 0:1] * normals
        normals += dp[:, 1:2] * u1 + dp[:, 2:3] * u2
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)


if __name__ == "__main__":
    main()
