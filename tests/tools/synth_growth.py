#!/usr/bin/env python3
"""synth_growth.py - scan timesteps of a growing plant in a pot with exact truth, as LAS files.

Usage:
  python synth_growth.py OUT [--seed 0] [--shoots 2,3,4] [--points 60000]
                         [--motion RX,RY,RZ,TX,TY,TZ] [--grow] [--pair T0.parquet,T1.parquet [--copies N]] [--scale M]

Timestep k (OUT/t{k}/plant.las) is a floor (0.8 x 0.8 m), a pot (cylinder r 0.1 m, 0.12 m
high) and a target box on the floor (the static scene), and a plant: a vertical stem from the
pot's top and `shoots[k]` side shoots (each tip a shoot; the stem's apex one more), sampled on
their surfaces with Gaussian noise. Timestep k > 0 is the whole scene moved by the rigid motion
--motion (degrees about x, y, z applied in that order, then mm) k times: what ICP on the static
region must undo. With --grow the shoots persist and grow from timestep to timestep (see
growing_plant), and truth.json lists each shoot's id, length and tip. --pair converts make_growth_pair.py's two Parquet files instead: OUT/t0 and
OUT/t1 hold them unchanged (with --copies N, N copies of each 3 m apart along x: a site of
N trees, as the poplar recording's 8).

LAS 1.2, point format 0, scale --scale m (default 1e-6; the archive then stores the points to
0.1 mm: compare against the archive's points, not these floats). OUT/truth.json: per timestep the tips, the height of
the first fork above the stem's base, the longest stem-to-tip path, and the motion as a 4x4
world-to-first-timestep matrix.
"""
import argparse, json, os, struct
import numpy as np

SCALE = 1e-6


def write_las(path, pts, copies=1, spacing=0.0, scale=SCALE):
    """pts, and copies - 1 more of it shifted by `spacing` m along x each (a site of several
    plants), written a copy at a time."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    lo = np.floor(pts.min(axis=0))
    span = np.array([spacing * (copies - 1), 0, 0])
    assert ((pts.max(axis=0) + span - lo) / scale).max() < 2**31, "scene too large for the scale"
    hi_b, lo_b = np.full(3, -np.inf), np.full(3, np.inf)
    with open(path, "wb") as f:
        f.write(bytes(227))
        for c in range(copies):
            q = np.round((pts + c * np.array([spacing, 0, 0]) - lo) / scale).astype(np.int64)
            rec = np.zeros(len(pts), dtype=[("x", "<i4"), ("y", "<i4"), ("z", "<i4"), ("i", "<u2"),
                                             ("bits", "u1"), ("cls", "u1"), ("ang", "i1"),
                                             ("ud", "u1"), ("src", "<u2")])
            rec["x"], rec["y"], rec["z"] = q[:, 0], q[:, 1], q[:, 2]
            rec["i"], rec["bits"], rec["cls"] = 1000, 0b001001, 1
            stored = q * scale + lo
            hi_b, lo_b = np.maximum(hi_b, stored.max(axis=0)), np.minimum(lo_b, stored.min(axis=0))
            f.write(rec.tobytes())
        n = len(pts) * copies
        header = struct.pack(
            "<4sHHIHH8sBB32s32sHHHIIBHI5I3d3d6d",
            b"LASF", 0, 0, 0, 0, 0, bytes(8), 1, 2, b"synth_growth".ljust(32, b"\0"),
            b"synth_growth.py".ljust(32, b"\0"), 1, 2017, 227, 227, 0, 0, 20, n,
            n, 0, 0, 0, 0, scale, scale, scale, *lo,
            hi_b[0], lo_b[0], hi_b[1], lo_b[1], hi_b[2], lo_b[2])
        f.seek(0)
        f.write(header)


def cylinder(rng, a, d, length, r, n, noise):
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(d, helper); e1 /= np.linalg.norm(e1); e2 = np.cross(d, e1)
    u, phi = rng.random(n) * length, rng.uniform(0, 2 * np.pi, n)
    p = a + u[:, None] * d + r * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    return p + rng.normal(0, noise, p.shape)


def static_scene(rng, n, noise):
    nf, npot, nbox = n // 2, n // 3, n - n // 2 - n // 3
    floor = np.column_stack([rng.uniform(-0.4, 0.4, nf), rng.uniform(-0.4, 0.4, nf), np.zeros(nf)])
    floor = floor[np.hypot(floor[:, 0], floor[:, 1]) > 0.1]           # under the pot: unseen
    pot = cylinder(rng, np.array([0, 0, 0.0]), np.array([0, 0, 1.0]), 0.12, 0.1, npot, noise)
    # A 0.12 x 0.06 x 0.08 m box at (0.22, -0.2): faces sampled by area.
    size, corner = np.array([0.12, 0.06, 0.08]), np.array([0.16, -0.23, 0.0])
    faces = []
    for axis in range(3):
        for side in (0.0, 1.0):
            if axis == 2 and side == 0.0:
                continue
            m = nbox // 5
            f = rng.random((m, 3)) * size
            f[:, axis] = side * size[axis]
            faces.append(corner + f)
    box = np.vstack(faces) + rng.normal(0, noise, (5 * (nbox // 5), 3))
    return np.vstack([floor, pot, box])


def plant(rng, shoots, n, noise):
    base, stem_len = np.array([0, 0, 0.12]), 0.6
    pieces = [(base, np.array([0, 0, 1.0]), stem_len, 0.01)]
    heights = np.linspace(0.2, 0.45, max(shoots, 1))[:shoots]
    longest = stem_len
    for i, h in enumerate(heights):
        az = 2 * np.pi * i / max(shoots, 1) * 0.75 + 0.3
        tilt = np.deg2rad(50)
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        length = 0.16 + 0.04 * rng.random()
        pieces.append((base + np.array([0, 0, h]), d, length, 0.005))
        longest = max(longest, h + length)
    area = np.array([p[2] * p[3] for p in pieces])
    counts = np.maximum((n * area / area.sum()).astype(int), 1)
    pts = np.vstack([cylinder(rng, a, d, L, r, c, noise) for (a, d, L, r), c in zip(pieces, counts)])
    first_fork = float(heights[0]) if shoots else None
    return pts, dict(tips=shoots + 1, first_fork_height_m=first_fork, longest_path_m=longest)


def growing_plant(rng, k, born, n, noise):
    """Timestep k of a plant whose shoots persist: shoot i (born at timestep born[i]) keeps its
    height and azimuth (golden angle), starts 14 cm long, grows 4 cm and droops 2 degrees per timestep; the stem
    grows 5 cm. Truth per shoot: id (0 the stem, i + 1 side shoot i), length from the stem's
    axis, tip, the timestep first seen."""
    base = np.array([0, 0, 0.12])
    stem_len = 0.55 + 0.05 * k
    pieces = [(base, np.array([0, 0, 1.0]), stem_len, 0.01)]
    shoots = [dict(shoot_id=0, parent_id=None, length_m=stem_len, first_seen=0,
                   tip=(base + [0, 0, stem_len]).tolist())]
    heights = np.linspace(0.18, 0.36, max(len(born), 1))
    for i, b in enumerate(born):
        if b > k:
            continue
        az, tilt = np.deg2rad(137.5 * i + 20), np.deg2rad(50 + 2 * (k - b))
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        length, a = 0.14 + 0.04 * (k - b), base + np.array([0, 0, heights[i]])
        pieces.append((a, d, length, 0.005))
        shoots.append(dict(shoot_id=i + 1, parent_id=0, length_m=length, first_seen=int(b),
                           tip=(a + length * d).tolist()))
    area = np.array([p[2] * p[3] for p in pieces])
    counts = np.maximum((n * area / area.sum()).astype(int), 1)
    pts = np.vstack([cylinder(rng, a, d, L, r, c, noise) for (a, d, L, r), c in zip(pieces, counts)])
    first = min((h for h, b in zip(heights, born) if b <= k), default=None)
    return pts, dict(tips=len(shoots), first_fork_height_m=first,
                     longest_path_m=stem_len, shoots=shoots)


def rotation(deg):
    rx, ry, rz = np.deg2rad(deg)
    X = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    Y = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    Z = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1]])
    return Z @ Y @ X


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out"); ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shoots", default="2,3,4"); ap.add_argument("--points", type=int, default=60000)
    ap.add_argument("--motion", default="0,0,0,0,0,0"); ap.add_argument("--noise", type=float, default=0.0003)
    ap.add_argument("--pair"); ap.add_argument("--copies", type=int, default=1)
    ap.add_argument("--scale", type=float, default=SCALE)
    ap.add_argument("--grow", action="store_true",
                    help="shoots persist and grow: --shoots gives the count per timestep (non-decreasing)")
    a = ap.parse_args()
    if a.pair:
        import pyarrow.parquet as pq
        for k, path in enumerate(a.pair.split(",")):
            t = pq.read_table(path, columns=["x", "y", "z"])
            pts = np.column_stack([t[c].to_numpy() for c in "xyz"])
            del t
            write_las(os.path.join(a.out, f"t{k}", "plant.las"), pts, a.copies, 3.0, a.scale)
        return
    rng = np.random.default_rng(a.seed)
    m = [float(v) for v in a.motion.split(",")]
    R1, t1 = rotation(m[:3]), np.array(m[3:]) / 1000.0
    truth = dict(seed=a.seed, timesteps=[])
    R, t = np.eye(3), np.zeros(3)
    counts = [int(s) for s in a.shoots.split(",")]
    born = [next(k for k, c in enumerate(counts) if c > i) for i in range(max(counts))]
    for k, shoots in enumerate(counts):
        scene = static_scene(rng, a.points // 3, a.noise)
        if a.grow:
            p, info = growing_plant(rng, k, born, a.points - len(scene), a.noise)
        else:
            p, info = plant(rng, shoots, a.points - len(scene), a.noise)
        pts = np.vstack([scene, p]) @ R.T + t                          # scanned in frame k
        write_las(os.path.join(a.out, f"t{k}", "plant.las"), pts, scale=a.scale)
        inv = np.eye(4); inv[:3, :3] = R.T; inv[:3, 3] = -R.T @ t       # back to timestep 0
        truth["timesteps"].append(dict(timestep=k, points=len(pts), **info, to_first=inv.tolist()))
        R, t = R1 @ R, R1 @ t + t1
    with open(os.path.join(a.out, "truth.json"), "w") as f:
        json.dump(truth, f, indent=1)


if __name__ == "__main__":
    main()
