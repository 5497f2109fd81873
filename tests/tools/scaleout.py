#!/usr/bin/env python3
"""Read one pinned archive version with a distributed engine, through `florarch manifest`.

    scaleout.py dask|spark MANIFEST.json

MANIFEST.json is `florarch manifest --as-of V` output. The engine reads exactly the Parquet
files the manifest lists (nothing else in the table folders: files of later versions, or
removed by compaction, are there too), adds each file's partition values as columns, and
computes two results at that version:

- the mean reading per device, sensor and day (sensor_readings; nulls skipped, as SQL AVG);
- the number of points per site and timestep, and their lowest and highest z in metres
  (points; the coordinates are decimal(18,4), which both engines read as metres).

Prints one JSON object: {"engine", "archive_version", "daily_means": [[device, sensor, day,
mean], ...], "point_counts": [[site, timestep, n, z_min_m, z_max_m], ...]}, rows sorted.

Dask runs on a LocalCluster of 2 worker processes (one thread each); Spark runs local[2].
"""

import json
import sys
from urllib.parse import unquote, urlparse

# Arrow type names as `florarch manifest` writes them -> (pyarrow cast, Spark SQL type).
TYPES = {
    "Boolean": ("bool", "boolean"),
    "Int16": ("int16", "smallint"),
    "Int32": ("int32", "int"),
    "Int64": ("int64", "bigint"),
    "Float32": ("float32", "float"),
    "Float64": ("float64", "double"),
    "Utf8": ("string", "string"),
    "Date32": ("date32", "date"),
    "Decimal128(18, 4)": ("decimal128(18, 4)", "decimal(18,4)"),
}


def local_path(uri):
    u = urlparse(uri)
    if u.scheme != "file":
        sys.exit(f"scaleout.py: {uri}: only file:// URIs are read here")
    return unquote(u.path)


def table(manifest, name):
    for t in manifest["tables"]:
        if t["table"] == name:
            return t
    sys.exit(f"scaleout.py: the manifest has no table {name}")


def file_columns(t):
    """Columns stored in the Parquet files: the table's columns but its partition columns."""
    return [(c, ty) for c, ty in t["columns"] if c not in t["partition_by"]]


def rows_sorted(daily, counts):
    daily = sorted(
        [d, s, day, None if m is None or m != m else float(m)] for d, s, day, m in daily
    )
    counts = sorted([site, int(ts), int(n), float(lo), float(hi)] for site, ts, n, lo, hi in counts)
    return daily, counts


def run_dask(manifest):
    import dask
    import dask.dataframe as dd
    import pyarrow as pa
    import pyarrow.parquet as pq
    from dask.distributed import Client, LocalCluster

    def read(uri, parts, t, wanted):
        """One file as pandas: its stored columns, then its partition values, typed."""
        stored = [c for c, _ in file_columns(t) if c in wanted]
        tab = pq.read_table(local_path(uri), columns=stored)
        types = dict(t["columns"])
        for c in t["partition_by"]:
            if c in wanted:
                arr = pa.array([parts[c]] * tab.num_rows, pa.string())
                tab = tab.append_column(c, arr.cast(TYPES[types[c]][0]))
        # Days as datetime64, not Python dates: Dask would turn an object column into strings.
        # Metres as floats: pandas would hold decimals as Python objects.
        for i, f in enumerate(tab.schema):
            if pa.types.is_decimal(f.type):
                tab = tab.set_column(i, f.name, tab.column(i).cast(pa.float64()))
        return tab.select(wanted).to_pandas(date_as_object=False)

    def frame(name, wanted):
        t = table(manifest, name)
        parts = [
            dask.delayed(read)(f["uri"], f["partition_values"], t, wanted) for f in t["files"]
        ]
        return dd.from_delayed(parts)

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster, Client(
        cluster
    ):
        r = frame("sensor_readings", ["device_id", "sensor_id", "date", "value"])
        means = r.groupby(["device_id", "sensor_id", "date"])["value"].mean().compute()
        p = frame("points", ["site", "timestep", "z"])
        counts = p.groupby(["site", "timestep"])["z"].agg(["count", "min", "max"]).compute()
    daily = [(d, s, day.date().isoformat(), m) for (d, s, day), m in means.items()]
    return rows_sorted(
        daily, [(site, ts, r["count"], r["min"], r["max"]) for (site, ts), r in counts.iterrows()]
    )


def run_spark(manifest):
    from functools import reduce

    from pyspark.sql import SparkSession
    from pyspark.sql import functions as F

    spark = (
        SparkSession.builder.master("local[2]")
        .appName("florarch-scaleout")
        .config("spark.ui.enabled", "false")
        .config("spark.sql.shuffle.partitions", "2")
        .config("spark.sql.session.timeZone", "UTC")
        .getOrCreate()
    )
    spark.sparkContext.setLogLevel("ERROR")

    def frame(name):
        """The pinned files, read with the table's schema, one read per partition."""
        t = table(manifest, name)
        schema = ", ".join(f"`{c}` {TYPES[ty][1]}" for c, ty in file_columns(t))
        types = dict(t["columns"])
        groups = {}
        for f in t["files"]:
            key = tuple(f["partition_values"][c] for c in t["partition_by"])
            groups.setdefault(key, []).append(f["uri"])
        frames = []
        for key, uris in sorted(groups.items()):
            df = spark.read.schema(schema).parquet(*uris)
            for c, v in zip(t["partition_by"], key):
                df = df.withColumn(c, F.lit(v).cast(TYPES[types[c]][1]))
            frames.append(df)
        return reduce(lambda a, b: a.unionByName(b), frames)

    try:
        r = frame("sensor_readings")
        means = r.groupBy("device_id", "sensor_id", "date").agg(F.avg("value").alias("m"))
        daily = [
            (x.device_id, x.sensor_id, x.date.isoformat(), x.m) for x in means.collect()
        ]
        p = frame("points")
        z = p.groupBy("site", "timestep").agg(
            F.count("*").alias("n"), F.min("z").alias("lo"), F.max("z").alias("hi")
        )
        counts = [(x.site, x.timestep, x.n, x.lo, x.hi) for x in z.collect()]
    finally:
        spark.stop()
    return rows_sorted(daily, counts)


def main():
    if len(sys.argv) != 3 or sys.argv[1] not in ("dask", "spark"):
        sys.exit(__doc__)
    engine, path = sys.argv[1], sys.argv[2]
    with open(path) as f:
        manifest = json.load(f)
    daily, counts = (run_dask if engine == "dask" else run_spark)(manifest)
    print(
        json.dumps(
            {
                "engine": engine,
                "archive_version": manifest["archive_version"],
                "daily_means": daily,
                "point_counts": counts,
            }
        )
    )


if __name__ == "__main__":
    main()
