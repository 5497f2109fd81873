#!/usr/bin/env python3
"""compare_m3c2.py - florarch's M3C2 rows against py4dgeo's, row by row (numpy).

Usage:
  python compare_m3c2.py OURS.parquet THEIRS.parquet

OURS is the --out file of `florarch m3c2`, THEIRS that of peer_m3c2_py4dgeo.py on the same
core points (one row each, in the same order). Prints one JSON line: rows, the rows whose
distance (lod) is NaN on one side only, the share of distances (lods) equal within 1e-6 m
(NaN on both sides counts as equal), the rows whose significance differs, py4dgeo's
significant and NaN counts, the smallest |cos| between the normals, the rows whose counts
differ and the largest difference of a distance defined on both sides.
"""
import json, sys

import numpy as np
import pyarrow.parquet as pq

ours, theirs = pq.read_table(sys.argv[1]).to_pandas(), pq.read_table(sys.argv[2]).to_pandas()
d1, d2 = ours["distance_m"].to_numpy(float), theirs["distance_m"].to_numpy(float)
l1, l2 = ours["lod_m"].to_numpy(float), theirs["lod_m"].to_numpy(float)
close = lambda a, b: (np.isnan(a) & np.isnan(b)) | (np.abs(a - b) <= 1e-6)
sig2 = np.abs(d2) > l2
both = ~np.isnan(d1) & ~np.isnan(d2)
n1 = ours[["normal_x", "normal_y", "normal_z"]].to_numpy(float)
n2 = theirs[["normal_x", "normal_y", "normal_z"]].to_numpy(float)
print(json.dumps(dict(
    rows=len(ours), peer_rows=len(theirs),
    nan_differs=int((np.isnan(d1) != np.isnan(d2)).sum()),
    lod_nan_differs=int((np.isnan(l1) != np.isnan(l2)).sum()),
    distance_close=float(close(d1, d2).mean()), lod_close=float(close(l1, l2).mean()),
    significant_differs=int((ours["significant"].to_numpy() != sig2).sum()),
    significant=int(sig2.sum()), nan=int(np.isnan(d2).sum()),
    normal_min_dot=float(np.nanmin(np.abs((n1 * n2).sum(axis=1)))),
    counts_differ=int(((ours["count1"].to_numpy() != theirs["count1"].to_numpy()) |
                       (ours["count2"].to_numpy() != theirs["count2"].to_numpy())).sum()),
    max_abs_distance=float(np.nanmax(np.abs(d1[both] - d2[both]))) if both.any() else 0.0,
)))
