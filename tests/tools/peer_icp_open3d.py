#!/usr/bin/env python3
"""peer_icp_open3d.py - Open3D's point-to-plane ICP of one timestep's static region onto another's.

Usage:
  python peer_icp_open3d.py SOURCE.parquet TARGET.parquet --box=MINX,MINY,MINZ:MAXX,MAXY,MAXZ
                            [--normal-radius 0.01] [--max-nn 30] [--max-pair 0.03]

SOURCE and TARGET hold x, y, z (florarch's exported points). Both are cut to the box (the
static region, in each file's own frame, as florarch cuts them when ICP starts from the
identity), at full resolution; the target's normals by Open3D's `estimate_normals` with a
hybrid search (radius, max neighbours), then `registration_icp` with
`TransformationEstimationPointToPlane` and a maximum correspondence distance, from the
identity. Prints one JSON line: the 4x4 source-to-target matrix as rows, the points of each
side, Open3D's fitness and inlier RMSE, and the seconds of the registration alone.
"""
import argparse, json, time
import numpy as np
import pyarrow.parquet as pq
import open3d as o3d


def load(path, lo, hi):
    t = pq.read_table(path, columns=["x", "y", "z"])
    p = np.column_stack([t[c].to_numpy() for c in "xyz"])
    keep = np.all((p >= lo) & (p <= hi), axis=1)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(p[keep])
    return cloud


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source"); ap.add_argument("target"); ap.add_argument("--box", required=True)
    ap.add_argument("--normal-radius", type=float, default=0.01)
    ap.add_argument("--max-nn", type=int, default=30)
    ap.add_argument("--max-pair", type=float, default=0.03)
    a = ap.parse_args()
    lo, hi = (np.array([float(v) for v in side.split(",")]) for side in a.box.split(":"))
    source, target = load(a.source, lo, hi), load(a.target, lo, hi)
    started = time.perf_counter()
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=a.normal_radius, max_nn=a.max_nn))
    result = o3d.pipelines.registration.registration_icp(
        source, target, a.max_pair, np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=100))
    seconds = time.perf_counter() - started
    print(json.dumps(dict(matrix=np.asarray(result.transformation).tolist(),
                          source_points=len(source.points), target_points=len(target.points),
                          fitness=result.fitness, inlier_rmse=result.inlier_rmse,
                          seconds=seconds)))


if __name__ == "__main__":
    main()
