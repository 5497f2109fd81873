#!/usr/bin/env python3
"""points_vs_laz.py - the bytes of an archive's points against LAZ of the same points.

Usage:
  python points_vs_laz.py POINTS_DIR            # a points table folder of a one-ingest archive

It reads every Parquet file under POINTS_DIR (an archive with one ingest: all its
files are active), sums their bytes, and writes the same points, in the same row order, as
LAZ with laspy + lazrs at 0.1 mm (the archive's quantum), in two forms:

- "laz": what a lab would convert to (PDAL's E57 reader does the same): point format 2 with
  colour (0 without), intensity as 16 bits (a float intensity in [0, 1] times 65535);
- "laz_float_intensity": the same information as the archive (a float intensity kept as a
  float32 extra dimension, point format 7 or 6), when the points have a float intensity.

With row and column indices (a scanner grid), each is also written in the scanner's order
(scan, row, column): LAZ's best case, whose point-to-point prediction follows the grid.
Prints one JSON line: {"points", "florarch_bytes", "florarch_b_per_point", "laz": {name:
bytes per point}, "columns": {column: bytes per point}, "seconds"}.
"""
import argparse, glob, json, os, tempfile, time
T0 = time.perf_counter()
import laspy
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def floats(col):
    return col.cast(pa.float64()).to_numpy(zero_copy_only=False)


def laz_bytes(t, order, fmt, float_intensity, path):
    x, y, z = (floats(t[a]) for a in "xyz")
    h = laspy.LasHeader(point_format=fmt, version="1.4" if fmt >= 6 else "1.2")
    h.scales = [1e-4] * 3
    h.offsets = [float(np.floor(v.min())) for v in (x, y, z)]
    if float_intensity:
        h.add_extra_dim(laspy.ExtraBytesParams(name="intensity_f32", type=np.float32))
    las = laspy.LasData(h)
    las.x, las.y, las.z = x[order], y[order], z[order]
    if fmt in (2, 3, 7):
        for c in ("red", "green", "blue"):
            setattr(las, c, t[c].to_numpy(zero_copy_only=False).astype(np.uint16)[order])
    has_i = "intensity" in t.column_names and t["intensity"].null_count < t.num_rows
    if has_i and float_intensity:
        las.intensity_f32 = t["intensity"].to_numpy(zero_copy_only=False).astype(np.float32)[order]
    elif has_i:
        i = t["intensity"].to_numpy(zero_copy_only=False).astype(np.float64)
        if np.nanmax(i) <= 1.0:
            i = i * 65535
        las.intensity = np.clip(np.round(i), 0, 65535).astype(np.uint16)[order]
    las.write(path)
    return os.path.getsize(path)


def compare(points_dir):
    files = sorted(glob.glob(os.path.join(points_dir, "**", "*.parquet"), recursive=True))
    if not files:
        raise SystemExit(f"points_vs_laz.py: no Parquet files under {points_dir}")
    ours = sum(os.path.getsize(f) for f in files)
    cols = {}
    for f in files:
        m = pq.ParquetFile(f).metadata
        for g in range(m.num_row_groups):
            for c in range(m.num_columns):
                cc = m.row_group(g).column(c)
                cols[cc.path_in_schema] = cols.get(cc.path_in_schema, 0) + cc.total_compressed_size
    t = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    n = t.num_rows
    colour = all(c in t.column_names and t[c].null_count < n for c in ("red", "green", "blue"))
    float_i = "intensity" in t.column_names and t["intensity"].null_count < n and pa.types.is_floating(t["intensity"].type)
    orders = {"": np.arange(n)}
    if all(c in t.column_names and t[c].null_count == 0 for c in ("row_index", "column_index")):
        orders[" (scanner order)"] = np.lexsort(tuple(t[c].to_numpy() for c in ("column_index", "row_index", "scan_index")))
    laz = {}
    with tempfile.TemporaryDirectory() as d:
        for suffix, order in orders.items():
            laz["laz" + suffix] = laz_bytes(t, order, 2 if colour else 0, False, os.path.join(d, "a.laz")) / n
            if float_i:
                laz["laz_float_intensity" + suffix] = laz_bytes(t, order, 7 if colour else 6, True, os.path.join(d, "b.laz")) / n
    return {"points": n, "florarch_bytes": ours, "florarch_b_per_point": ours / n, "laz": laz,
            "columns": {k: v / n for k, v in sorted(cols.items(), key=lambda kv: -kv[1])}}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("points_dir")
    r = compare(p.parse_args().points_dir)
    r["seconds"] = round(time.perf_counter() - T0, 3)
    print(json.dumps(r))


if __name__ == "__main__":
    main()
