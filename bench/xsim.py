#!/usr/bin/env python3
"""A second, independent simulator (numpy), to check rqecal on logs it was not tuned on.

`rqecal simulate` and every default of `rqecal calibrate` grew up together. This one shares no
code with them and differs on purpose wherever the paper leaves a choice open:
- worlds: `hall` (a 24 x 14 x 4 m hall with round pillars and a mezzanine box), `street` (two
  rows of buildings of random sizes along a 40 m street, open sky), `yard` (boxes and posts on
  a ground plane, no walls), and three harder ones: `corridor` (2.5 m wide, 40 m long, with door
  recesses and cabinets: every wall parallel, so the tilt is weakly held), `atrium` (30 x 25 x
  10 m, most returns 8-15 m away) and `orchard` (rows of thin trunks on open ground); the
  platform keeps 5 cm from every solid (checked over the log);
- motion (`--motion`): `wander`, every axis a sum of five sinusoids of its own band and
  amplitudes (ours: three, with other amplitudes), or `loop`, an ellipse of 4 x 3 m driven round
  at about 0.6 m/s with roll, pitch, heave and a wobble in yaw (on a circle a lateral lever arm
  and the scale would move the points alike; the ellipse and the wobble keep them apart);
- the true calibration: the lidar behind and above the sensor, turned 180 degrees (drawn per
  seed), and a scale far from 1 (a monocular trajectory);
- timestamps: Unix times (1.7e9 s), the pose stream starting before the lidar's;
- pose noise: on the body side, R = R_true Exp(w), with the same 5 cm / 1 degree figures;
- the world frame: the loop's start is not the origin and the world's x is not the path's.
The sensor is the paper's (40 Hz, 240 degrees, 0.25 degree beams, 20 m, 5 cm range noise).

    bench/xsim.py --world hall --seed 1 --duration 20 --out DIR

writes DIR/poses.txt (TUM), DIR/scans.txt (rqecal's scan lines), DIR/truth.json and
DIR/init.txt (the start, 5 cm / 5 degrees / 10 % from the truth, signs drawn per seed).
"""
import argparse
import json
import os

import numpy as np
from scipy.spatial.transform import Rotation

T0 = 1.7e9  # Unix time of the log's start, s


# ---------------------------------------------------------------- worlds
# Axis-aligned boxes (lo, hi): a ray meets the nearest of its faces whether it starts inside (a
# room) or outside (a solid); vertical cylinders (x, y, radius, z_lo, z_hi); ground z = 0.
def make_world(name, rng):
    boxes, cylinders = [], []
    if name == 'hall':
        boxes.append((np.array([-12.0, -7.0, 0.0]), np.array([12.0, 7.0, 4.0])))
        for x in (-8.0, -3.5, 3.5, 8.0):
            for y in (-4.5, 4.5):
                cylinders.append((x + rng.uniform(-0.3, 0.3), y, rng.uniform(0.25, 0.4), 0, 4))
        boxes.append((np.array([6.0, -6.5, 0.0]), np.array([11.5, -4.5, 2.2])))
        boxes.append((np.array([-11.5, 4.0, 0.0]), np.array([-9.0, 6.5, 1.2])))
    elif name == 'street':
        for side in (-1, 1):
            x = -20.0
            while x < 20.0:
                w = rng.uniform(4, 9)
                depth = rng.uniform(6, 12)
                setback = rng.uniform(0, 1.5)
                y0 = side * (6.0 + setback)
                y1 = side * (6.0 + setback + depth)
                boxes.append((np.array([x, min(y0, y1), 0.0]),
                              np.array([x + w, max(y0, y1), rng.uniform(6, 20)])))
                x += w + rng.uniform(0.5, 3)
        for x in np.arange(-18, 18, 6.0):
            cylinders.append((x + rng.uniform(-1, 1), rng.choice([-5.2, 5.2]), 0.12, 0, 5))
    elif name == 'yard':
        for _ in range(14):
            c = rng.uniform(-12, 12, 2)
            while np.linalg.norm(c) < 7:
                c = rng.uniform(-12, 12, 2)
            half = rng.uniform(0.5, 2.0, 2)
            boxes.append((np.array([c[0] - half[0], c[1] - half[1], 0.0]),
                          np.array([c[0] + half[0], c[1] + half[1], rng.uniform(1, 4)])))
        for _ in range(10):
            c = rng.uniform(-10, 10, 2)
            while np.linalg.norm(c) < 6:
                c = rng.uniform(-10, 10, 2)
            cylinders.append((c[0], c[1], rng.uniform(0.1, 0.5), 0, rng.uniform(2, 5)))
    elif name == 'corridor':
        # A 2.5 m wide, 3 m high, 40 m long corridor along x (free space |y| < 1.25, 0 < z < 3),
        # built of solids: 0.5 m thick side walls with door recesses (1 m wide, 2.1 m high, 0.5 m
        # deep, a lintel above) and shallow cabinets (0.2 m deep) standing against them, end
        # walls at x = +-20, a ceiling slab.
        B = lambda lo, hi: boxes.append((np.array(lo, float), np.array(hi, float)))
        B([-21, -3, 3.0], [21, 3, 3.3])                      # ceiling slab
        B([-21, -3, 0.0], [-20, 3, 3.0])                     # end walls
        B([20, -3, 0.0], [21, 3, 3.0])
        for side in (-1, 1):
            inner, outer = 1.25, 1.75
            ylo = lambda a, b: (min(side * a, side * b), max(side * a, side * b))
            x = -20.0
            for slot in np.arange(-20.0, 20.0, 4.0):
                kind = rng.choice(['plain', 'door', 'cabinet'], p=[0.35, 0.35, 0.3])
                if kind == 'door' and -19 < slot < 16:
                    a = slot + rng.uniform(0.5, 2.5)
                    y0, y1 = ylo(inner, outer)
                    B([x, y0, 0], [a, y1, 3.0])              # wall up to the door
                    B([a, y0, 2.1], [a + 1.0, y1, 3.0])      # lintel
                    yb0, yb1 = ylo(outer, outer + 0.3)
                    B([a - 0.2, yb0, 0], [a + 1.2, yb1, 3.0])  # the recess's back (the door)
                    x = a + 1.0
                elif kind == 'cabinet':
                    a = slot + rng.uniform(0.3, 1.5)
                    yc0, yc1 = ylo(inner - 0.2, inner)
                    B([a, yc0, 0], [a + rng.uniform(0.8, 2.0), yc1, rng.uniform(0.9, 2.0)])
            y0, y1 = ylo(inner, outer)
            B([x, y0, 0], [20.0, y1, 3.0])                   # the wall's last stretch
    elif name == 'atrium':
        # A 30 x 25 x 10 m hall, nearly empty: four big pillars well away from the middle, a
        # gallery along one long wall at 4 m, a low counter far off; most returns 8-15 m away.
        boxes.append((np.array([-15.0, -12.5, 0.0]), np.array([15.0, 12.5, 10.0])))
        for x in (-9.0, 9.0):
            for y in (-8.0, 8.0):
                cylinders.append((x + rng.uniform(-0.5, 0.5), y + rng.uniform(-0.5, 0.5),
                                  rng.uniform(0.4, 0.6), 0, 10))
        boxes.append((np.array([-15.0, 9.5, 4.0]), np.array([15.0, 12.5, 4.4])))  # gallery
        boxes.append((np.array([-6.0, -11.5, 0.0]), np.array([6.0, -10.5, 1.1])))  # counter
    elif name == 'orchard':
        # Rows of thin trunks (r 0.1-0.2 m, 1.5-3 m tall) along x on open ground, rows 4 m apart
        # (y = +-2, +-6, +-10), trees ~3 m apart along a row with jitter; the platform drives
        # along the middle lane (|y| < 2); no walls.
        for y in (-10.0, -6.0, -2.0, 2.0, 6.0, 10.0):
            for x in np.arange(-30.0, 30.0, 3.0):
                if rng.uniform() < 0.08:
                    continue  # a missing tree
                cylinders.append((x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.15, 0.15),
                                  rng.uniform(0.1, 0.2), 0, rng.uniform(1.5, 3.0)))
    else:
        raise SystemExit(f"xsim.py: unknown world '{name}' "
                         "(hall, street, yard, corridor, atrium, orchard)")
    return boxes, cylinders


# Free space: for the new worlds, the solids the platform and the lidar must keep out of.
ROOMS = {'hall': 0, 'atrium': 0}  # the index of the box that is a room (inside is free)


def clearance(p, world, name):
    """Distance from point p to the nearest solid (negative: inside one), for the checks."""
    boxes, cylinders = world
    d = p[2]  # the ground
    for i, (lo, hi) in enumerate(boxes):
        if ROOMS.get(name) == i:
            d = min(d, np.min(p - lo), np.min(hi - p))
        else:
            out = np.maximum(np.maximum(lo - p, p - hi), 0)
            dist = np.linalg.norm(out) if out.any() else -np.min(np.minimum(p - lo, hi - p))
            d = min(d, dist)
    for cx, cy, r, z_lo, z_hi in cylinders:
        if z_lo <= p[2] <= z_hi:
            d = min(d, np.hypot(p[0] - cx, p[1] - cy) - r)
    return d


def cast(origin, dirs, world, range_max):
    """Ranges from `origin` along unit `dirs` (N,3) to the nearest surface; inf for none."""
    boxes, cylinders = world
    best = np.full(len(dirs), np.inf)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -origin[2] / dirs[:, 2]  # the ground, z = 0
        best = np.where((t > 1e-6) & (t < best), t, best)
        for lo, hi in boxes:
            # Every face: the plane's hit, kept where it lies within the face's bounds.
            for axis in range(3):
                for bound in (lo[axis], hi[axis]):
                    t = (bound - origin[axis]) / dirs[:, axis]
                    p = origin + t[:, None] * dirs
                    ok = t > 1e-6
                    for other in range(3):
                        if other != axis:
                            ok &= (p[:, other] >= lo[other]) & (p[:, other] <= hi[other])
                    best = np.where(ok & (t < best), t, best)
        for cx, cy, radius, z_lo, z_hi in cylinders:
            ox, oy = origin[0] - cx, origin[1] - cy
            a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
            b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
            c = ox * ox + oy * oy - radius * radius
            disc = b * b - 4 * a * c
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
            z = origin[2] + t * dirs[:, 2]
            ok = (disc >= 0) & (t > 1e-6) & (z >= z_lo) & (z <= z_hi)
            best = np.where(ok & (t < best), t, best)
    best[best > range_max] = np.inf
    return best


# ---------------------------------------------------------------- motion
class Loop:
    """An ellipse driven at constant angular rate, with tilt, heave and a wobble in yaw."""

    def __init__(self, rng, world):
        self.a, self.b = 4.0, 3.0
        self.rate = 2 * np.pi / rng.uniform(35, 45)  # one loop in ~40 s: ~0.6 m/s
        self.phase = rng.uniform(0, 2 * np.pi)
        self.centre = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), 1.2])
        if world == 'street':
            self.a, self.b = 10.0, 2.0  # along the street
        f = rng.uniform(0.15, 0.45, 6)  # Hz: roll, pitch, heave, yaw wobble, sway, surge
        p = rng.uniform(0, 2 * np.pi, 6)
        amp = np.array([np.radians(8), np.radians(8), 0.25, np.radians(12), 0.3, 0.3])
        self.f, self.p, self.amp = f, p, amp * rng.uniform(0.7, 1.0, 6)

    def wobble(self, t, k):
        return self.amp[k] * np.sin(2 * np.pi * self.f[k] * t + self.p[k])

    def pose(self, t):
        u = self.phase + self.rate * t
        pos = self.centre + np.array([self.a * np.cos(u) + self.wobble(t, 5),
                                      self.b * np.sin(u) + self.wobble(t, 4),
                                      self.wobble(t, 2)])
        heading = np.arctan2(self.b * np.cos(u), -self.a * np.sin(u)) + self.wobble(t, 3)
        R = Rotation.from_euler('ZYX', [heading, self.wobble(t, 1), self.wobble(t, 0)])
        return R, pos


class Wander:
    """Every axis a sum of five sinusoids (0.03-0.6 Hz, amplitudes falling with frequency):
    +-1.5 m in x and y, +-0.25 m in z, +-10 degrees in roll and pitch, +-45 in yaw."""

    def __init__(self, rng, world):
        peaks = [1.5, 1.5, 0.25, np.radians(10), np.radians(10), np.radians(45)]
        if world == 'street':
            peaks[0] = 6.0  # along the street
        if world in ('corridor', 'orchard'):
            peaks[0] = 6.0  # along the corridor / the lane
            peaks[1] = 0.45 if world == 'corridor' else 1.0  # across it
        self.f = rng.uniform(0.03, 0.6, (6, 5))
        self.p = rng.uniform(0, 2 * np.pi, (6, 5))
        w = 1 / (1 + 5 * self.f)
        self.amp = np.array(peaks)[:, None] * w / w.sum(1, keepdims=True)
        self.centre = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), 1.2])
        if world in ('corridor', 'orchard'):
            self.centre[1] = rng.uniform(-0.15, 0.15)

    def pose(self, t):
        v = (self.amp * np.sin(2 * np.pi * self.f * t + self.p)).sum(1)
        R = Rotation.from_euler('ZYX', [v[5], v[4], v[3]])
        return R, self.centre + v[:3]


# ---------------------------------------------------------------- log
def simulate(world_name, seed, duration, out, noise_pos=0.05, noise_rot_deg=1.0, scale=None,
             yaw=None, motion_name='wander', range_noise=0.05, noise_seed=None):
    rng = np.random.default_rng(seed)
    # The range and pose noise from their own generator where noise_seed is given: the same
    # world, motion and truth under other noise draws (Monte Carlo over the noise alone).
    noise_rng = rng if noise_seed is None else np.random.default_rng([seed, noise_seed])
    world = make_world(world_name, rng)
    motion = (Wander if motion_name == 'wander' else Loop)(rng, world_name)
    # The world frame of the egomotion sensor: turned and moved from the simulator's.
    G_R_W = Rotation.from_euler('z', rng.uniform(-np.pi, np.pi))
    G_t_W = rng.uniform(-50, 50, 3)
    drawn_scale = float(rng.choice([0.35, 2.8]) * rng.uniform(0.9, 1.1))  # metres per unit
    scale = drawn_scale if scale is None else scale
    truth = {'x': -0.15 + rng.uniform(-0.05, 0.05), 'y': rng.uniform(-0.05, 0.05),
             'z': 0.3 + rng.uniform(-0.05, 0.05), 'roll': rng.uniform(-4, 4),
             'pitch': rng.uniform(-4, 4), 'yaw': 180 + rng.uniform(-6, 6), 'scale': scale}
    if yaw is not None:
        truth['yaw'] = yaw
    R_C_L = Rotation.from_euler('ZYX', [truth['yaw'], truth['pitch'], truth['roll']],
                                degrees=True)
    t_C_L = np.array([truth['x'], truth['y'], truth['z']])
    # Free space: the body and the lidar keep clear of every solid over the whole log.
    clear = []
    for k in range(int(duration * 40) + 1):
        R, pos = motion.pose(k / 40.0)
        for p in (pos, pos + R.apply(t_C_L)):
            clear.append(clearance(p, world, world_name))
    min_clear = float(min(clear))
    if min_clear < 0.05:
        raise SystemExit(f'xsim.py: {world_name} seed {seed}: the platform comes within '
                         f'{min_clear:.3f} m of a surface (or inside one)')

    fov, step, range_max = np.radians(240), np.radians(0.25), 20.0
    n_beams = int(round(fov / step)) + 1
    angles = -fov / 2 + step * np.arange(n_beams)
    dirs_L = np.stack([np.cos(angles), np.sin(angles), np.zeros(n_beams)], axis=1)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, 'scans.txt'), 'w') as f:
        f.write('# xsim.py scans: t angle_min angle_increment range_min range_max ranges\n')
        for k in range(int(duration * 40) + 1):
            t = k / 40.0
            R, pos = motion.pose(t)
            origin = pos + R.apply(t_C_L)
            ranges = cast(origin, (R * R_C_L).apply(dirs_L), world, range_max)
            ranges = ranges + range_noise * noise_rng.standard_normal(n_beams)
            text = ' '.join('nan' if not np.isfinite(r) else f'{r:.4f}' for r in ranges)
            f.write(f'{T0 + t:.6f} {-fov / 2:.10f} {step:.12f} 0.1 {range_max} {text}\n')
    with open(os.path.join(out, 'poses.txt'), 'w') as f:
        f.write('# timestamp tx ty tz qx qy qz qw\n')
        for j in range(-100, int(duration * 200) + 101):
            t = j / 200.0
            R, pos = motion.pose(t)
            R = R * Rotation.from_rotvec(np.radians(noise_rot_deg) * noise_rng.standard_normal(3))
            pos = pos + noise_pos * noise_rng.standard_normal(3)
            p = (G_R_W.apply(pos) + G_t_W) / scale
            q = (G_R_W * R).as_quat()
            f.write(f'{T0 + t:.6f} {p[0]:.7f} {p[1]:.7f} {p[2]:.7f} '
                    f'{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n')
    sign = rng.choice([-1.0, 1.0], 7)
    init = [truth['x'] + 0.05 * sign[0], truth['y'] + 0.05 * sign[1], truth['z'] + 0.05 * sign[2],
            truth['roll'] + 5 * sign[3], truth['pitch'] + 5 * sign[4], truth['yaw'] + 5 * sign[5],
            scale * (1 + 0.1 * sign[6])]
    with open(os.path.join(out, 'init.txt'), 'w') as f:
        f.write(','.join(f'{v:.9g}' for v in init) + '\n')
    with open(os.path.join(out, 'truth.json'), 'w') as f:
        json.dump({'calibration': truth, 'world': world_name, 'seed': seed, 'motion': motion_name,
                   'duration': duration, 'init': init, 'min_clearance_m': min_clear}, f,
                  indent=2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--world', default='hall', help='hall, street, yard, corridor, atrium or orchard')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--noise-seed', type=int,
                    help="seed of the range and pose noise alone (default: --seed's own draws); "
                         "the world, motion and truth stay --seed's (the start's signs differ)")
    ap.add_argument('--duration', type=float, default=20, help='s')
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--pose-noise-pos', type=float, default=0.05, help='m, per pose and axis')
    ap.add_argument('--pose-noise-rot-deg', type=float, default=1.0, help='per pose and axis')
    ap.add_argument('--range-noise', type=float, default=0.05,
                    help='m, per return (the same draws scaled: 0 keeps the scans otherwise)')
    ap.add_argument('--scale', type=float, help='true scale, m per unit (default: drawn)')
    ap.add_argument('--yaw', type=float, help='true yaw, degrees (default: drawn near 180)')
    ap.add_argument('--motion', default='wander', choices=['wander', 'loop'],
                    help='wander: sinusoids on every axis; loop: an ellipse driven round, '
                         'with tilt, heave and a wobble in yaw')
    a = ap.parse_args()
    simulate(a.world, a.seed, a.duration, a.out, a.pose_noise_pos, a.pose_noise_rot_deg,
             a.scale, a.yaw, a.motion, a.range_noise, a.noise_seed)


if __name__ == '__main__':
    main()
