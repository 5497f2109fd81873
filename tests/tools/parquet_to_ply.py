#!/usr/bin/env python3
"""parquet_to_ply.py - x, y, z (float64) of a Parquet point file as a binary PLY file.

Usage:
  python parquet_to_ply.py IN.parquet OUT.ply

CloudCompare as Debian builds it reads no LAS and no Parquet: the growth benchmark gives it
the same points as binary little-endian PLY with double x, y, z (its reader keeps doubles).
"""
import sys
import numpy as np
import pyarrow.parquet as pq


def main():
    src, dst = sys.argv[1], sys.argv[2]
    t = pq.read_table(src, columns=["x", "y", "z"])
    pts = np.column_stack([t[c].to_numpy().astype("<f8", copy=False) for c in "xyz"])
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(pts)}\n"
              "property double x\nproperty double y\nproperty double z\nend_header\n")
    with open(dst, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(pts).tobytes())


if __name__ == "__main__":
    main()
