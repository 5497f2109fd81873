#!/usr/bin/env python3
"""peer_m3c2_py4dgeo.py - M3C2 by py4dgeo 1.2 on two Parquet point files, the peer of `florarch m3c2`.

Usage:
  python peer_m3c2_py4dgeo.py EARLIER.parquet LATER.parquet CORE.parquet OUT.parquet
         [--normal-radius 0.01[,0.02...]] [--cyl-radius 0.005] [--max-depth 0.1]
         [--registration-error 0] [--orientation 0,0,1] [--search-tree kdtree|octree]

EARLIER and LATER hold x, y, z float64; the core points are the x, y, z of CORE (say the
--out file of `florarch m3c2`, so both use the same ones). Threads: OMP_NUM_THREADS (py4dgeo
runs its loops with OpenMP). OUT gets, per core point in CORE's order: normal_x/y/z (py4dgeo's
multi-scale normals, oriented by --orientation), distance_m, lod_m, spread1_m, spread2_m,
count1, count2 (NaN where py4dgeo gives NaN, and where it has no normal: fewer than 3 points
within every normal radius, where it leaves the normal at zero and measures along that). --search-tree: py4dgeo's radius search (its
default is the k-d tree; with several normal radii py4dgeo 1.2's k-d tree search does not clear
its result between radii, so the second radius sees the first one's points twice: the octree's
does, and gives the multi-scale normals as documented). Prints one JSON line: {"core_points",
"seconds" (M3C2 only, epochs built), "load_seconds", "peak_rss_kib"}.
"""
import argparse, json, os, resource, time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import py4dgeo


def xyz(path):
    t = pq.read_table(path, columns=["x", "y", "z"])
    return np.ascontiguousarray(np.column_stack([t[c].to_numpy() for c in ("x", "y", "z")]), dtype=np.float64)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("earlier"); ap.add_argument("later"); ap.add_argument("core"); ap.add_argument("out")
    ap.add_argument("--normal-radius", default="0.01")
    ap.add_argument("--cyl-radius", type=float, default=0.005)
    ap.add_argument("--max-depth", type=float, default=0.1)
    ap.add_argument("--registration-error", type=float, default=0.0)
    ap.add_argument("--orientation", default="0,0,1")
    ap.add_argument("--search-tree", default="kdtree", choices=["kdtree", "octree"])
    a = ap.parse_args()
    t0 = time.perf_counter()
    e1, e2, core = xyz(a.earlier), xyz(a.later), xyz(a.core)
    load = time.perf_counter() - t0
    py4dgeo.set_py4dgeo_logfile(os.devnull)  # it logs to ./py4dgeo.log otherwise
    py4dgeo.Epoch.set_default_radius_search_tree(a.search_tree)
    t1 = time.perf_counter()
    ep1, ep2 = py4dgeo.Epoch(e1), py4dgeo.Epoch(e2)
    m = py4dgeo.M3C2(
        epochs=(ep1, ep2),
        corepoints=core,
        normal_radii=tuple(float(r) for r in a.normal_radius.split(",")),
        cyl_radius=a.cyl_radius,
        max_distance=a.max_depth,
        registration_error=a.registration_error,
        orientation_vector=np.array([float(v) for v in a.orientation.split(",")]),
    )
    distances, u = m.run()
    seconds = time.perf_counter() - t1
    normals = np.array(m.directions())
    # Where no radius gives a planarity above 0 (fewer than 3 points), py4dgeo leaves the
    # normal as allocated (zeros) and measures along it: no normal, so no change.
    undefined = np.linalg.norm(normals, axis=1) < 0.5
    normals[undefined] = np.nan
    distances = np.where(undefined, np.nan, distances)
    for k in ("lodetection", "spread1", "spread2"):
        u[k] = np.where(undefined, np.nan, u[k])
    pq.write_table(pa.table({
        "normal_x": normals[:, 0], "normal_y": normals[:, 1], "normal_z": normals[:, 2],
        "distance_m": distances, "lod_m": u["lodetection"],
        "spread1_m": u["spread1"], "spread2_m": u["spread2"],
        "count1": u["num_samples1"].astype(np.int64), "count2": u["num_samples2"].astype(np.int64),
    }), a.out)
    print(json.dumps(dict(core_points=len(core), undefined_normals=int(undefined.sum()), seconds=round(seconds, 3), load_seconds=round(load, 3),
                          peak_rss_kib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)))


if __name__ == "__main__":
    main()
