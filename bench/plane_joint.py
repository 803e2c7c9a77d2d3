#!/usr/bin/env python3
"""Research prototype: the calibration refined jointly with the trajectory nodes and planar patches,
Gauss-Newton on point-to-plane residuals (bench/crb.py's model; docs/cost.md, "Refining on planes").

Needs a log and its noise-free twin (bench/plane_trajectory.py says how). Starts from the truth
plus --offset (x, y, z m, roll, pitch, yaw deg, scale), smooths the poses as plane_trajectory.py,
then estimates calibration, nodes every --node-spacing s (raw poses as measurements, a smoothness
prior) and patches together. --patches exact associates the returns with patches found on the
noise-free twin (flatness --flat-mm); noisy finds them on the noisy returns, ranges smoothed along
each scan (a quadratic Savitzky-Golay over 33 returns). --eiv S subtracts S^2 (n . b)^2 from each
squared residual: the least-squares bias of range noise along the beam. Prints the calibration's
error per iteration, and what is left of the true slow pose residual. The C++ refinement
(host/plane_refinement.cpp) is this estimator with a residual gate and association rounds.
"""
import argparse
import json
import math

import numpy as np
from scipy import sparse
from scipy.spatial.transform import Rotation, Slerp
import crb
from plane_trajectory import smooth_poses, matched_returns

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--exact", required=True)
ap.add_argument("--noisy", required=True)
ap.add_argument("--node-spacing", type=float, default=0.05)
ap.add_argument("--iterations", type=int, default=4)
ap.add_argument("--spline-weight", type=float, default=1e3)
ap.add_argument("--offset", default="0.01,-0.01,0.015,0.1,0.1,0.1,0.005")
ap.add_argument("--patches", choices=("exact", "noisy"), default="exact")
ap.add_argument("--flat-mm", type=float, default=2.0)
ap.add_argument("--patch", type=float, default=0.5)
ap.add_argument("--start-true-nodes", action="store_true")
ap.add_argument("--eiv", type=float, default=0.0, help="range noise for the errors-in-variables correction")
ap.add_argument("--no-nodes", action="store_true")
ap.add_argument("--weights", choices=("uniform", "model"), default="uniform")
a = ap.parse_args()

truth = json.load(open(f"{a.exact}/truth.json"))["calibration"]
off = [float(v) for v in a.offset.split(",")]
c = dict(truth)
for k, d in zip(("x", "y", "z", "roll", "pitch", "yaw", "scale"), off):
    c[k] += d
t_pose, pos_true, rot_true = crb.read_poses(f"{a.exact}/poses.txt")
_, pos_raw, rot_raw = crb.read_poses(f"{a.noisy}/poses.txt")
pos_s, rot_s = smooth_poses(pos_raw, rot_raw)
nodes = crb.Nodes(t_pose[0], t_pose[-1], a.node_spacing)
stamps, scans_exact = crb.read_scans(f"{a.exact}/scans.txt")
_, scans_noisy = crb.read_scans(f"{a.noisy}/scans.txt")
p_exact_L, p_L, scan_of = matched_returns(scans_exact, scans_noisy)
R_s = Slerp(t_pose, rot_s)(stamps)
t_s = np.stack([np.interp(stamps, t_pose, pos_s[:, i]) for i in range(3)], 1)
if a.patches == "exact":
    R_true = Slerp(t_pose, rot_true)(stamps).as_matrix()
    t_true = np.stack([np.interp(stamps, t_pose, pos_true[:, i]) for i in range(3)], 1)
    p_ref, _ = crb.project(truth, t_true[scan_of], R_true[scan_of], p_exact_L)
    patch, normals, centres = crb.planar_patches(p_ref, a.patch, 12, a.flat_mm)
else:
    from scipy.signal import savgol_filter
    sm = p_L.copy()
    sb = np.searchsorted(scan_of, np.arange(scan_of.max() + 2))
    for k in range(len(sb) - 1):
        idx = np.arange(sb[k], sb[k + 1])
        if len(idx) == 0: continue
        rr = np.linalg.norm(p_L[idx], axis=1)
        cuts = np.flatnonzero(np.abs(np.diff(rr)) > 0.3) + 1
        for seg in np.split(np.arange(len(idx)), cuts):
            if len(seg) >= 33:
                rs = savgol_filter(rr[seg], 33, 2)
                sm[idx[seg]] = p_L[idx[seg]] * (rs / rr[seg])[:, None]
    p_ref, _ = crb.project(c, t_s[scan_of], R_s.as_matrix()[scan_of], sm)
    patch, normals, centres = crb.planar_patches(p_ref, a.patch, 30, a.flat_mm)
keep = patch >= 0
print(f"returns {len(p_L)}, on patches {keep.sum()}, patches {len(normals)}")
patch, p_L, scan_of = patch[keep], p_L[keep], scan_of[keep]
n_patch = len(normals)

def residual_of(pos, rot):
    return np.concatenate([pos - pos_s, (rot * rot_s.inv()).as_rotvec()], 1)

H, b_true = nodes.normal_equations(t_pose, residual_of(pos_true, rot_true))
true_nodes = np.linalg.solve(H, b_true)
_, b_raw = nodes.normal_equations(t_pose, residual_of(pos_raw, rot_raw))
sigma = np.array([0.05] * 3 + [math.radians(1.0)] * 3)
D2 = np.diff(np.eye(nodes.count), 2, axis=0)
smoothness = D2.T @ D2
delta = np.zeros((nodes.count, 6))
if a.start_true_nodes: delta = true_nodes.copy()
lo, al = nodes.at(stamps)
lo_p, al_p = lo[scan_of], al[scan_of]
keys = ("x", "y", "z", "roll", "pitch", "yaw", "scale")
units = np.array([1e3] * 3 + [1] * 3 + [1e3])

def report(it):
    err = np.array([c[k] - truth[k] for k in keys]) * units
    left = delta - true_nodes
    rms = lambda v: np.sqrt((v ** 2).mean(0))
    print(f"it {it}: cal err x y z mm {err[:3].round(2)} rpy deg {err[3:6].round(4)} scale e-3 {err[6]:.3f} | "
          f"rot left {np.degrees(rms(left)[3:]).round(3)} of {np.degrees(rms(true_nodes)[3:]).round(3)}; "
          f"pos left {(1e3 * rms(left)[:3]).round(1)} of {(1e3 * rms(true_nodes)[:3]).round(1)}", flush=True)

for it in range(a.iterations + 1):
    report(it)
    if it == a.iterations:
        break
    s = c["scale"]
    d = nodes.value(delta, stamps)
    R_k = (Rotation.from_rotvec(d[:, 3:]) * R_s).as_matrix()
    t_k = t_s + d[:, :3]
    R = R_k[scan_of]
    p, Rq = crb.project(c, t_k[scan_of], R, p_L)
    if it == 0:
        order = np.argsort(patch, kind="stable")
        bounds = np.searchsorted(patch[order], np.arange(n_patch + 1))
        for P in range(n_patch):
            q = p[order[bounds[P]:bounds[P + 1]]]
            centres[P] = q.mean(0)
            normals[P] = np.linalg.eigh(np.cov((q - centres[P]).T))[1][:, 0]
    n = normals[patch]
    rel = p - centres[patch]
    r = (n * rel).sum(1)
    if a.weights == "model":
        t_CL = np.array([c["x"], c["y"], c["z"]])
        beam = Rq - np.einsum("nij,j->ni", R, t_CL)
        beam /= np.linalg.norm(beam, axis=1, keepdims=True)
        w = 1 / (0.05 * np.abs((beam * n).sum(1)).clip(0.3)) ** 2
    else:
        w = np.full(len(p), 1 / 0.05 ** 2)
    dR = crb.rpy_derivatives(math.radians(c["roll"]), math.radians(c["pitch"]), math.radians(c["yaw"]))
    Jc = np.empty((len(p), 7))
    Jc[:, 0:3] = np.einsum("ni,nij->nj", n, R)
    for j in range(3):
        Jc[:, 3 + j] = (n * np.einsum("nij,nj->ni", R, p_L @ dR[j].T)).sum(1)
    Jc[:, 6] = (n * t_k[scan_of]).sum(1)
    per_node = np.concatenate([s * n, np.cross(Rq, n)], 1)
    u1, u2 = crb.tangent_basis(normals)
    nx = 6 * nodes.count
    np_ = 3 * n_patch
    cols = np.concatenate([6 * lo_p[:, None] + np.arange(6), 6 * (lo_p + 1)[:, None] + np.arange(6),
                           nx + 3 * patch[:, None] + np.arange(3), nx + np_ + np.arange(7)[None].repeat(len(p), 0)], 1)
    vals = np.concatenate([per_node * (1 - al_p)[:, None], per_node * al_p[:, None],
                           np.stack([-np.ones(len(p)), (u1[patch] * rel).sum(1), (u2[patch] * rel).sum(1)], 1), Jc], 1)
    J = sparse.csr_matrix((vals.ravel(), (np.repeat(np.arange(len(p)), 22), cols.ravel())),
                          shape=(len(p), nx + np_ + 7))
    A = (J.T @ sparse.diags(w) @ J).tocsc()
    g = -(J.T @ (w * r))
    if a.eiv > 0:
        R_CL = crb.rpy_matrix(math.radians(c["roll"]), math.radians(c["pitch"]), math.radians(c["yaw"]))
        uL = p_L / np.linalg.norm(p_L, axis=1, keepdims=True)
        bw = np.einsum("nij,nj->ni", R, uL @ R_CL.T)
        gg = (bw * n).sum(1)
        per_node_g = np.concatenate([np.zeros((len(p), 3)), np.cross(bw, n)], 1)
        Gc = np.zeros((len(p), 7))
        for j in range(3):
            Gc[:, 3 + j] = (n * np.einsum("nij,nj->ni", R, uL @ dR[j].T)).sum(1)
        gvals = np.concatenate([per_node_g * (1 - al_p)[:, None], per_node_g * al_p[:, None],
                                np.stack([np.zeros(len(p)), (u1[patch] * bw).sum(1), (u2[patch] * bw).sum(1)], 1), Gc], 1)
        G = sparse.csr_matrix((gvals.ravel(), (np.repeat(np.arange(len(p)), 22), cols.ravel())), shape=J.shape)
        g = g + a.eiv ** 2 * (G.T @ (w * gg))
    Mbase = sparse.csr_matrix(H + a.spline_weight * smoothness)
    wk = 1 / sigma ** 2 * (1e8 if a.no_nodes else 1)
    Mfull = sparse.kron(Mbase, sparse.diags(wk))
    Pfull = sparse.block_diag([Mfull, sparse.csr_matrix((np_ + 7, np_ + 7))]).tocsc()
    A = A + Pfull
    g[:nx] += (0 if a.no_nodes else (b_raw / sigma ** 2).ravel()) - Mfull @ delta.ravel()
    xs = np.r_[np.arange(nx), nx + np_ + np.arange(7)]
    ps = nx + np.arange(np_)
    A = A.tocsr()
    Axx = A[xs][:, xs].toarray()
    Axp = A[xs][:, ps].tocsr()
    App = A[ps][:, ps]
    blocks = []
    for P in range(n_patch):
        b = App[3 * P:3 * P + 3, 3 * P:3 * P + 3].toarray() + 1e-9 * np.eye(3)
        blocks.append(np.linalg.inv(b))
    Ainv = sparse.block_diag(blocks).tocsr()
    K = (Axp @ Ainv)
    S = Axx - (K @ Axp.T).toarray()
    gx, gp = g[xs], g[ps]
    sx = np.linalg.solve(S + 1e-9 * np.eye(len(xs)), gx - K @ gp)
    sp = Ainv @ (gp - Axp.T @ sx)
    step = np.zeros(A.shape[0])
    step[xs] = sx
    step[ps] = sp
    delta += step[:nx].reshape(nodes.count, 6)
    dp = step[nx:nx + np_].reshape(n_patch, 3)
    centres += dp[:, 0:1] * normals
    normals += dp[:, 1:2] * u1 + dp[:, 2:3] * u2
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dc = step[nx + np_:]
    for j, k in enumerate(keys):
        c[k] += math.degrees(dc[j]) if 3 <= j < 6 else dc[j]
