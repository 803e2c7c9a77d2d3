#!/usr/bin/env python3
"""The Cramer-Rao bound of the Sim(3) calibration on one simulated log: the smallest error
covariance any unbiased estimator can reach from the same lidar returns and the same noisy
poses, given the noise figures.

The model, linearised at the truth (so it needs the log simulated without noise):
- each lidar return lies on a surface, modelled as planar patches (voxels of --patch m, split
  until planar) whose offset and tilt are unknown (3 parameters each): the map is not given;
- its range has white noise of --range-noise m along the beam, so its residual across the
  patch has std range_noise * |b . n|;
- the true trajectory is the truth plus an unknown correction, linear between nodes every
  --node-spacing s, 6 per node (position in the world, rotation on the left); the noisy poses
  (at the log's own stamps) observe it with white noise of --pose-noise-pos m and --pose-noise-rot-deg
  per axis, which is the only prior on the nodes;
- the calibration (x, y, z, roll, pitch, yaw, scale) has no prior.

The patches are eliminated one by one and the rest inverted: the calibration's block of the
inverse is the bound. Prints its inverse's square roots (the bound on each parameter's std) and
sqrt(2/pi) times them (the mean absolute error of a Gaussian estimate of that std), beside the
paper's mean absolute errors. Needs numpy and scipy.
"""
import argparse
import json
import math
import subprocess
import sys
import tempfile

import numpy as np
from scipy import sparse
from scipy.spatial.transform import Rotation, Slerp

PAPER = {  # mean absolute error: x y z mm, roll pitch yaw deg, scale 1e-3
    "room": (2.8, 3.1, 5.2, 0.22, 0.051, 0.24, 0.33),
    "parking": (4.5, 4.8, 5.2, 0.37, 0.11, 0.37, 1.2),
    "plane_city": (4.1, 5.2, 4.0, 0.38, 0.18, 0.35, 0.69),
    "forest": (4.6, 3.9, 2.9, 0.32, 0.074, 0.35, 0.73),
    "triangles": (3.0, 2.9, 4.6, 0.64, 0.10, 0.61, 0.47),
}
NAMES = ("x mm", "y mm", "z mm", "roll deg", "pitch deg", "yaw deg", "scale 1e-3")
UNITS = np.array([1e3, 1e3, 1e3, 180 / math.pi, 180 / math.pi, 180 / math.pi, 1e3])


def read_poses(path):
    rows = np.loadtxt(path, comments="#")
    return rows[:, 0], rows[:, 1:4], Rotation.from_quat(rows[:, 4:8])


def read_scans(path):
    stamps, points = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            v = np.array(line.split(), dtype=float)
            t, a0, da, rmin, rmax, r = v[0], v[1], v[2], v[3], v[4], v[5:]
            a = a0 + da * np.arange(len(r))
            ok = np.isfinite(r) & (r >= rmin) & (r <= rmax)
            stamps.append(t)
            points.append(np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]),
                                    np.zeros(ok.sum())], axis=1))
    return np.array(stamps), points


def rpy_matrix(roll, pitch, yaw):
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


def project(c, t, R, p_L):
    """World points s t + R (R_CL p_L + t_CL) of calibration c (m, deg), and R (R_CL p_L + t_CL)."""
    R_CL = rpy_matrix(math.radians(c["roll"]), math.radians(c["pitch"]), math.radians(c["yaw"]))
    q = p_L @ R_CL.T + np.array([c["x"], c["y"], c["z"]])
    Rq = np.einsum("nij,nj->ni", R, q)
    return c["scale"] * t + Rq, Rq


def rpy_derivatives(roll, pitch, yaw, h=1e-7):
    """dR/droll, dR/dpitch, dR/dyaw of R = Rz(yaw) Ry(pitch) Rx(roll), central differences."""
    out = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        a, b = np.array([roll, pitch, yaw]) + e, np.array([roll, pitch, yaw]) - e
        out.append((rpy_matrix(*a) - rpy_matrix(*b)) / (2 * h))
    return out


def planar_patches(p, size, min_points, flat_mm, levels=3):
    """Patch index per point (-1: none): voxels of `size`, split in eight until the points are
    planar (smallest principal std under flat_mm); normals and centres per patch."""
    patch = np.full(len(p), -1)
    normals, centres = [], []
    todo = [(np.arange(len(p)), size)]
    for level in range(levels):
        nxt = []
        for idx, s in todo:
            keys = np.floor(p[idx] / s).astype(np.int64)
            _, inverse = np.unique(keys, axis=0, return_inverse=True)
            inverse = inverse.reshape(-1)
            order = np.argsort(inverse, kind="stable")
            bounds = np.flatnonzero(np.diff(inverse[order])) + 1
            for group in np.split(idx[order], bounds):
                if len(group) < min_points:
                    continue
                q = p[group]
                c = q.mean(0)
                w, V = np.linalg.eigh(np.cov((q - c).T))
                if math.sqrt(max(w[0], 0)) * 1e3 <= flat_mm:
                    patch[group] = len(normals)
                    normals.append(V[:, 0])
                    centres.append(c)
                elif level + 1 < levels:
                    nxt.append((group, s / 2))
        todo = nxt
    return patch, np.array(normals), np.array(centres)


class Nodes:
    """Values linear between nodes `spacing` s apart from t0."""

    def __init__(self, t0, t1, spacing):
        self.t0, self.spacing = t0, spacing
        self.count = int(math.ceil((t1 - t0) / spacing)) + 1

    def at(self, times):  # (left node, weight of the right one)
        u = (times - self.t0) / self.spacing
        lo = np.minimum(np.floor(u).astype(int), self.count - 2)
        return lo, u - lo

    def value(self, values, times):
        lo, al = self.at(times)
        return (1 - al)[:, None] * values[lo] + al[:, None] * values[lo + 1]

    def normal_equations(self, times, values):
        """H = sum h h^T and b = sum h v^T of the hat functions h at `times`."""
        lo, al = self.at(times)
        H = np.zeros((self.count, self.count))
        for i, j, w in ((lo, lo, (1 - al) ** 2), (lo + 1, lo + 1, al ** 2),
                        (lo, lo + 1, (1 - al) * al), (lo + 1, lo, (1 - al) * al)):
            np.add.at(H, (i, j), w)
        b = np.zeros((self.count, values.shape[1]))
        np.add.at(b, lo, (1 - al)[:, None] * values)
        np.add.at(b, lo + 1, al[:, None] * values)
        return H, b


def tangent_basis(normals):
    """Two unit vectors across each unit normal, orthogonal to it and to each other."""
    helper = np.where(np.abs(normals[:, 0:1]) < 0.9, [[1, 0, 0]], [[0, 1, 0]])
    u1 = np.cross(normals, helper)
    u1 /= np.linalg.norm(u1, axis=1, keepdims=True)
    return u1, np.cross(normals, u1)


def bound(log, a):
    """The bound for the log in folder `log` under the noise figures of `a`: a dict."""
    truth = json.load(open(f"{log}/truth.json"))
    c = truth["calibration"]
    env = truth.get("env") or truth.get("world")  # rqecal simulate's, or bench/xsim.py's
    noise = (truth.get("poses", {}).get("noise_pos"), truth.get("poses", {}).get("noise_rot_deg"),
             truth.get("lidar", {}).get("range_noise"))
    if any(noise):
        sys.exit(f"{log}: simulated with noise; the bound linearises at the truth")
    t_pose, pos, rot = read_poses(f"{log}/poses.txt")
    stamps, scans = read_scans(f"{log}/scans.txt")
    s = c["scale"]
    dR = rpy_derivatives(math.radians(c["roll"]), math.radians(c["pitch"]), math.radians(c["yaw"]))

    slerp = Slerp(t_pose, rot)
    R_k = slerp(stamps).as_matrix()
    t_k = np.stack([np.interp(stamps, t_pose, pos[:, i]) for i in range(3)], axis=1)

    counts = np.array([len(q) for q in scans])
    scan_of = np.repeat(np.arange(len(scans)), counts)
    p_L = np.concatenate(scans)
    R = R_k[scan_of]
    p_G, Rq = project(c, t_k[scan_of], R, p_L)
    beam = Rq - np.einsum("nij,j->ni", R, np.array([c["x"], c["y"], c["z"]]))
    beam /= np.linalg.norm(beam, axis=1, keepdims=True)

    patch, normals, centres = planar_patches(p_G, a.patch, a.patch_min_points, a.flat_mm)
    keep = patch >= 0
    n_all = len(p_G)
    patch, p_G, R, Rq, beam, scan_of, p_L = (x[keep] for x in (patch, p_G, R, Rq, beam, scan_of, p_L))
    n = normals[patch]
    sigma = a.range_noise * np.maximum(np.abs((beam * n).sum(1)), a.min_incidence)
    w = 1 / sigma ** 2

    # Calibration columns: d r / d (x, y, z, roll, pitch, yaw, scale) of r = n . p_G.
    Jc = np.empty((len(p_G), 7))
    Jc[:, 0:3] = np.einsum("ni,nij->nj", n, R)                      # n . R_k e_j
    for j in range(3):
        Jc[:, 3 + j] = (n * np.einsum("nij,nj->ni", R, p_L @ dR[j].T)).sum(1)
    Jc[:, 6] = (n * t_k[scan_of]).sum(1)
    if a.check:  # the calibration columns against central differences of the projection
        for j, (key, h) in enumerate((("x", 1e-4), ("y", 1e-4), ("z", 1e-4), ("roll", 1e-3),
                                      ("pitch", 1e-3), ("yaw", 1e-3), ("scale", 1e-4))):
            hi, lo_ = dict(c), dict(c)
            hi[key] += h
            lo_[key] -= h
            scale = math.radians(1) if key in ("roll", "pitch", "yaw") else 1
            d = (n * (project(hi, t_k[scan_of], R, p_L)[0] - project(lo_, t_k[scan_of], R, p_L)[0])).sum(1)
            d /= 2 * h * scale
            print(f"check {key}: max |numeric - analytic| {np.abs(d - Jc[:, j]).max():.3g} "
                  f"(column max {np.abs(Jc[:, j]).max():.3g})")

    # Node columns: the correction at the scan's stamp, linear between nodes.
    nodes = Nodes(t_pose[0], t_pose[-1], a.node_spacing)
    n_nodes = nodes.count
    lo, alpha = nodes.at(stamps[scan_of])
    per_node = np.concatenate([s * n, np.cross(Rq, n)], axis=1)   # d r / d (dt, dtheta)
    n_cal, n_x = 7, 7 + 6 * n_nodes
    rows = np.arange(len(p_G))
    cols, vals = [np.repeat(np.arange(7)[None], len(p_G), 0)], [Jc]
    for node, h in ((lo, 1 - alpha), (lo + 1, alpha)):
        cols.append(n_cal + 6 * node[:, None] + np.arange(6)[None])
        vals.append(per_node * h[:, None])
    Jx = sparse.csr_matrix((np.concatenate(vals, 1).ravel(),
                            (np.repeat(rows, 19), np.concatenate(cols, 1).ravel())),
                           shape=(len(p_G), n_x))
    # Patch columns: offset and two tilts, r = n . (p - c) + a1 u1 . (p - c) + a2 u2 . (p - c) - d.
    n_patch = len(normals)
    u1, u2 = tangent_basis(normals)
    rel = p_G - centres[patch]
    Jp_vals = np.stack([-np.ones(len(p_G)), (u1[patch] * rel).sum(1), (u2[patch] * rel).sum(1)], 1)
    Jp = sparse.csr_matrix((Jp_vals.ravel(), (np.repeat(rows, 3), (3 * patch[:, None] + np.arange(3)).ravel())),
                           shape=(len(p_G), 3 * n_patch))

    W = sparse.diags(w)
    Fxx = (Jx.T @ W @ Jx).toarray()
    Fpx = (Jp.T @ W @ Jx).tocsr()
    Fpp = (Jp.T @ W @ Jp).tocsr()
    # The nodes' prior: each noisy pose observes the correction at its stamp.
    H, _ = nodes.normal_equations(t_pose, np.zeros((len(t_pose), 1)))
    prior = [1 / (a.pose_noise_pos / s) ** 2] * 3 + [1 / math.radians(a.pose_noise_rot_deg) ** 2] * 3
    F_nodes = np.zeros((6 * n_nodes, 6 * n_nodes))
    for k in range(6):
        idx = 6 * np.arange(n_nodes) + k
        F_nodes[np.ix_(idx, idx)] = prior[k] * H
    if a.node_prior_rot_deg > 0:  # an independent prior per node instead (research)
        F_nodes = np.diag(np.tile([1 / (a.node_prior_pos_mm * 1e-3 / s) ** 2] * 3 +
                                  [1 / math.radians(a.node_prior_rot_deg) ** 2] * 3, n_nodes))
    Fxx[n_cal:, n_cal:] += F_nodes
    # Eliminate each patch (3 x 3 blocks; a tiny prior keeps a patch seen along one line finite).
    S = Fxx.copy()
    eps = 1e-9 * np.abs(Fpp.diagonal()).max()
    for P in range(n_patch):
        b = slice(3 * P, 3 * P + 3)
        A = Fpp[b, b].toarray() + eps * np.eye(3)
        B = Fpx[b].toarray()
        nz = np.flatnonzero(np.abs(B).sum(0))
        Bn = B[:, nz]
        S[np.ix_(nz, nz)] -= Bn.T @ np.linalg.solve(A, Bn)
    full = np.linalg.inv(S)
    std = np.sqrt(np.diag(full)[:7]) * UNITS
    std[6] /= s  # the scale's error relative to it
    # One parameter alone, the other six known (what a single-parameter sweep's minimum sees).
    alone = UNITS / np.sqrt(np.diag(np.linalg.inv(full[:7, :7])))
    alone[6] /= s
    mae = std * math.sqrt(2 / math.pi)
    # What the returns tell of the trajectory: the nodes' posterior std (rms over the nodes),
    # position mm and rotation deg about the world's x, y, z, beside their prior's.
    node_var = np.diag(full)[n_cal:].reshape(n_nodes, 6).mean(0)
    prior_var = np.diag(np.linalg.inv(F_nodes)).reshape(n_nodes, 6).mean(0)
    to_units = np.array([1e3 * s] * 3 + [180 / math.pi] * 3)
    return {"env": env, "points": int(len(p_G)), "points_all": int(n_all),
            "patches": int(n_patch), "nodes": n_nodes, "std": std, "mean_abs": mae, "std_alone": alone,
            "node_std": np.sqrt(node_var) * to_units, "node_prior_std": np.sqrt(prior_var) * to_units}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", help="folder of one log simulated without noise")
    ap.add_argument("--rqecal", help="the rqecal binary: simulate noise-free logs and bound each")
    ap.add_argument("--envs", default="room,parking,plane_city,forest,triangles")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20)
    ap.add_argument("--out", help="with --rqecal: write <out>.csv and <out>.md")
    ap.add_argument("--simulate-args", default="",
                    help="with --rqecal: more flags for rqecal simulate, e.g. "
                         "'--motion-rotation-deg 30'")
    ap.add_argument("--pose-noise-pos", type=float, default=0.05)
    ap.add_argument("--pose-noise-rot-deg", type=float, default=1.0)
    ap.add_argument("--range-noise", type=float, default=0.05)
    ap.add_argument("--node-spacing", type=float, default=0.125)
    ap.add_argument("--node-prior-rot-deg", type=float, default=0,
                    help="research: an independent prior of this std on each node's rotation "
                         "(and --node-prior-pos-mm on its position) instead of the poses', e.g. "
                         "what smoothing left of the noise, so that the posterior says what the "
                         "returns add to smoothed poses")
    ap.add_argument("--node-prior-pos-mm", type=float, default=5.5)
    ap.add_argument("--patch", type=float, default=0.5, help="largest patch edge, m")
    ap.add_argument("--patch-min-points", type=int, default=12)
    ap.add_argument("--flat-mm", type=float, default=2.0)
    ap.add_argument("--min-incidence", type=float, default=0.05,
                    help="floor on |b . n|, so a grazing return is not noise-free across")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--check", action="store_true", help="check the Jacobian numerically")
    a = ap.parse_args()

    if a.log:
        one(bound(a.log, a), a)
        return
    if not a.rqecal or not a.out:
        ap.error("give --log, or --rqecal and --out")
    study(a)


def one(b, a):
    std, mae, env = b["std"], b["mean_abs"], b["env"]
    if a.json:
        print(json.dumps({**b, "log": a.log, "node_spacing": a.node_spacing, "std": dict(zip(NAMES, std.tolist())),
                          "mean_abs": dict(zip(NAMES, mae.tolist())),
                          "std_alone": dict(zip(NAMES, b["std_alone"].tolist())),
                          "node_std": b["node_std"].tolist(),
                          "node_prior_std": b["node_prior_std"].tolist()}))
        return
    print(f"{env}: {b['points']} of {b['points_all']} returns on {b['patches']} planar patches, "
          f"{b['nodes']} nodes {a.node_spacing} s apart; pose noise {a.pose_noise_pos} m / "
          f"{a.pose_noise_rot_deg} deg, range noise {a.range_noise} m")
    print(f"{'':22s}" + "".join(f"{h:>12s}" for h in NAMES))
    print(f"{'bound, std':22s}" + "".join(f"{x:12.4g}" for x in std))
    print(f"{'bound, mean abs':22s}" + "".join(f"{x:12.4g}" for x in mae))
    print(f"{'bound, std, alone':22s}" + "".join(f"{x:12.4g}" for x in b["std_alone"]))
    if env in PAPER:
        print(f"{'paper, mean abs':22s}" + "".join(f"{x:12.4g}" for x in PAPER[env]))
    print("trajectory nodes, rms std: position x y z mm, rotation about x y z deg")
    print(f"{'  prior (poses)':22s}" + "".join(f"{x:12.4g}" for x in b["node_prior_std"]))
    print(f"{'  posterior':22s}" + "".join(f"{x:12.4g}" for x in b["node_std"]))


def study(a):
    """Each environment's seeds simulated without noise, the bound's mean absolute error
    averaged over them (the ensemble's expected mean absolute error), beside the paper's."""
    rows, table = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for env in a.envs.split(","):
            maes = []
            for seed in range(1, a.seeds + 1):
                log = f"{tmp}/{env}_{seed}"
                subprocess.run([a.rqecal, "simulate", "--env", env, "--seed", str(seed),
                                "--duration", str(a.duration), "--pose-noise-pos", "0",
                                "--pose-noise-rot-deg", "0", "--range-noise", "0", "--out", log,
                                *a.simulate_args.split()],
                               check=True, stdout=subprocess.DEVNULL)
                b = bound(log, a)
                maes.append(b["mean_abs"])
                rows.append([env, seed, b["points"], b["points_all"], b["patches"],
                             *b["std"].round(5).tolist()])
                print(f"{env} seed {seed}: " + ", ".join(f"{x:.3g}" for x in b["mean_abs"]),
                      file=sys.stderr)
            table.append((env, np.mean(maes, 0)))
    with open(f"{a.out}.csv", "w") as f:
        f.write("env,seed,points,points_all,patches," +
                ",".join("std_" + h.replace(" ", "_") for h in NAMES) + "\n")
        for r in rows:
            f.write(",".join(str(x) for x in r) + "\n")
    with open(f"{a.out}.md", "w") as f:
        f.write("| env | x mm | y mm | z mm | roll ° | pitch ° | yaw ° | scale ×1e-3 |\n")
        f.write("|---|---|---|---|---|---|---|---|\n")
        for env, m in table:
            paper = PAPER.get(env, [float("nan")] * 7)
            f.write(f"| {env} | " + " | ".join(f"{x:.3g} / {y:.3g}" for x, y in zip(m, paper)) + " |\n")
        f.write(f"\nEach cell: the Cramer-Rao bound's mean absolute error (sqrt(2/pi) x its std, "
                f"averaged over {a.seeds} seeds) / the paper's mean absolute error. "
                f"{a.duration:g} s logs, white pose noise {a.pose_noise_pos} m / {a.pose_noise_rot_deg} deg "
                f"per pose, range noise {a.range_noise} m, nodes {a.node_spacing} s "
                f"apart, patches up to {a.patch} m (bench/crb.py"
                + (f"; simulate {a.simulate_args}" if a.simulate_args else "") + ").\n")
    print(open(f"{a.out}.md").read())

if __name__ == "__main__":
    main()
