"""Independent reference for the LAS tests: laspy (with lazrs) reads a LAS/LAZ/COPC file and
writes its points to Parquet with scale and offset applied.

usage: python las_to_parquet.py IN.las OUT.parquet
Prints one JSON line: points, version, point_format, has_gps_time, has_rgb.
"""
import json
import sys

import laspy
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def main(src, out):
    las = laspy.read(src)
    cols = {
        "x": np.asarray(las.x, dtype=np.float64),
        "y": np.asarray(las.y, dtype=np.float64),
        "z": np.asarray(las.z, dtype=np.float64),
        "intensity": np.asarray(las.intensity, dtype=np.float32),
        "classification": np.asarray(las.classification, dtype=np.int16),
        "return_number": np.asarray(las.return_number, dtype=np.int16),
        "return_count": np.asarray(las.number_of_returns, dtype=np.int16),
    }
    dims = set(las.point_format.dimension_names)
    if "gps_time" in dims:
        cols["gps_time"] = np.asarray(las.gps_time, dtype=np.float64)
    if "red" in dims:
        for c in ("red", "green", "blue"):
            cols[c] = np.asarray(las[c], dtype=np.int32)
    pq.write_table(pa.table(cols), out)
    print(json.dumps({
        "points": int(len(las.points)),
        "version": f"{las.header.version.major}.{las.header.version.minor}",
        "point_format": int(las.point_format.id),
        "has_gps_time": "gps_time" in dims,
        "has_rgb": "red" in dims,
    }))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
