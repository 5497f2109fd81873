#!/usr/bin/env python3
"""check_delta_interop.py - read every Delta table under a folder with three engines and compare.

Usage:
  python check_delta_interop.py ARCHIVE_DIR [--content]
  python check_delta_interop.py ARCHIVE_DIR --make-fixture [--content]   # write test tables first

--make-fixture writes, with the deltalake package, ARCHIVE_DIR/sensors/readings (partitioned
by 'day', version 0 = create, version 1 = append) and ARCHIVE_DIR/markers/tracks (timestamp
column; version 1 appends with a new column via schema_mode="merge"), then checks the folder.

A Delta table is any folder holding _delta_log/ (folders inside a table are not searched).
Readers: (a) deltalake (delta-rs) DeltaTable.to_pyarrow_table(engine="datafusion"), (b) polars scan_delta,
(c) DuckDB delta_scan() with the delta extension loaded OFFLINE from the PyPI wheel
duckdb-extension-delta (must match the duckdb version; tests/tools/requirements-peers.txt pins both to 1.5.5).
If that extension cannot be loaded, (c) reads the table's current Parquet files as listed by
deltalake (read_parquet(..., hive_partitioning=true, union_by_name=true)) and says so: that
fallback ignores deletion vectors and column mapping (--duckdb-fallback forces it).
Compared per table: row count and the set of column names (order differences are reported,
not failures). --content also compares, per column, the null count and (numeric columns) the
sum, relative tolerance 1e-9. Prints a table, then one JSON line
{"tables":N,"agree":bool,"duckdb_mode":...,"disagreements":[...],"seconds","peak_rss_kib"};
exits 1 on any disagreement or reader error, 2 when no table is found.
"""
import argparse, glob, json, os, resource, sys, time
T0 = time.perf_counter()
import duckdb
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
from deltalake import DeltaTable


def find_tables(root):
    for d, dirs, _ in os.walk(root):
        if "_delta_log" in dirs:
            dirs[:] = []
            yield d
        dirs.sort()


def duckdb_con(force_fallback):
    con = duckdb.connect()
    try:
        if force_fallback:
            raise RuntimeError("--duckdb-fallback given")
        import duckdb_extension_delta
        base = os.path.dirname(duckdb_extension_delta.__file__)
        ext = os.path.join(base, "extensions", con.execute("PRAGMA version").fetchone()[0], "delta.duckdb_extension")
        if not os.path.exists(ext):
            found = glob.glob(os.path.join(base, "extensions", "*", "delta.duckdb_extension"))
            raise RuntimeError(f"no delta extension for this duckdb {duckdb.__version__} (wheel has {found})")
        con.execute(f"LOAD '{ext}'")
        return con, "delta_scan", None
    except Exception as e:  # noqa: BLE001 - report why and fall back
        return con, "parquet-fallback", f"{type(e).__name__}: {e}"


def summary(tab, content):
    s = dict(rows=tab.num_rows, columns=list(tab.column_names))
    if content:
        def total(col):
            if pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
                return pc.sum(col).as_py()
            if pa.types.is_decimal(col.type):  # metres as decimal(18,4): compared as floats
                v = pc.sum(col).as_py()
                return None if v is None else float(v)
            return None
        s["stats"] = {c: (tab[c].null_count, total(tab[c])) for c in tab.column_names}
    return s


def read_all(path, con, mode, content):
    out = {}
    def attempt(name, fn):
        try:
            out[name] = fn()
        except Exception as e:  # noqa: BLE001
            out[name] = dict(error=f"{type(e).__name__}: {str(e).splitlines()[0][:160]}")
    def delta():
        dt = DeltaTable(path)
        return dict(version=dt.version(), **summary(dt.to_pyarrow_table(engine="datafusion"), content))
    attempt("deltalake", delta)
    def polars():
        lf = pl.scan_delta(path)
        if content:
            return summary(lf.collect().to_arrow(), True)
        return dict(rows=lf.select(pl.len()).collect().item(), columns=lf.collect_schema().names())
    attempt("polars", polars)
    def duck():
        if mode == "delta_scan":
            src = f"delta_scan('{path}')"
        else:
            files = ", ".join(f"'{f}'" for f in DeltaTable(path).file_uris())
            src = f"read_parquet([{files}], hive_partitioning = true, union_by_name = true)"
        if content:
            return summary(con.execute(f"SELECT * FROM {src}").to_arrow_table(), True)
        return dict(rows=con.execute(f"SELECT count(*) FROM {src}").fetchone()[0],
                    columns=[r[0] for r in con.execute(f"DESCRIBE SELECT * FROM {src}").fetchall()])
    attempt("duckdb", duck)
    return out


def compare(res):
    if any("error" in r for r in res.values()):
        return ["reader error: " + ", ".join(k for k, r in res.items() if "error" in r)]
    ref, bad = res["deltalake"], []
    for k, r in res.items():
        if r["rows"] != ref["rows"]: bad.append(f"{k} rows {r['rows']} != {ref['rows']}")
        if set(r["columns"]) != set(ref["columns"]): bad.append(f"{k} columns {sorted(r['columns'])} != {sorted(ref['columns'])}")
        for c, (nulls, tot) in r.get("stats", {}).items():
            rn, rt = ref["stats"].get(c, (None, None))
            if nulls != rn or (tot is not None and (rt is None or abs(tot - rt) > 1e-9 * max(1.0, abs(rt)))):
                bad.append(f"{k} column {c}: nulls/sum {nulls}/{tot} != {rn}/{rt}")
    return bad


def make_fixture(root):
    from datetime import datetime, timezone
    from deltalake import write_deltalake
    day = pa.table({"ts": pa.array([1609583229, 1609583246, 1609669700], pa.int64()), "sensor_id": ["HCSR04_001", "HCSR04_002", "HCSR04_001"],
                    "value": [53.25, 54.19, 23.33], "day": ["2021-01-02", "2021-01-02", "2021-01-03"]})
    write_deltalake(os.path.join(root, "sensors", "readings"), day, partition_by=["day"], mode="overwrite")
    write_deltalake(os.path.join(root, "sensors", "readings"), day.slice(0, 2), partition_by=["day"], mode="append")
    ts = pa.array([datetime(2021, 1, 2, 10, 27, 9, tzinfo=timezone.utc)] * 2, pa.timestamp("us", tz="UTC"))
    v0 = pa.table({"frame": pa.array([0, 1], pa.int32()), "marker_id": pa.array([3, 3], pa.int32()), "t": ts, "x_px": [1.5, 2.5]})
    write_deltalake(os.path.join(root, "markers", "tracks"), v0, mode="overwrite")
    write_deltalake(os.path.join(root, "markers", "tracks"), v0.append_column("y_px", pa.array([7.0, None])),
                    mode="append", schema_mode="merge")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("archive"); ap.add_argument("--content", action="store_true")
    ap.add_argument("--make-fixture", action="store_true")
    ap.add_argument("--duckdb-fallback", action="store_true", help="skip the extension (tests the fallback)")
    a = ap.parse_args()
    if a.make_fixture:
        make_fixture(a.archive)
    con, mode, why = duckdb_con(a.duckdb_fallback)
    if why:
        print(f"NOTE: DuckDB delta extension unavailable ({why}); DuckDB reads deltalake's Parquet file list instead")
    tables = list(find_tables(a.archive)); problems = []
    print(f"{'table':40s} {'reader':10s} {'ver':>4s} {'rows':>10s}  columns / note")
    for t in tables:
        res = read_all(t, con, mode, a.content)
        rel = os.path.relpath(t, a.archive)
        for k, r in res.items():
            print(f"{rel[-40:]:40s} {k:10s} {str(r.get('version', '')):>4s} {str(r.get('rows', '-')):>10s}  "
                  f"{r.get('error') or ','.join(r['columns'])}")
        bad = compare(res)
        orders = {tuple(r["columns"]) for r in res.values() if "columns" in r}
        if len(orders) > 1 and not bad:
            print(f"{'':40s} note: column order differs between readers (not a failure)")
        problems += [f"{rel}: {b}" for b in bad]
    agree = not problems
    print(json.dumps(dict(tables=len(tables), agree=agree, duckdb_mode=mode, deltalake=__import__("deltalake").__version__,
                          polars=pl.__version__, duckdb=duckdb.__version__, disagreements=problems,
                          seconds=round(time.perf_counter() - T0, 3),
                          peak_rss_kib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)))
    sys.stdout.flush()
    # Not through the interpreter's teardown, which deltalake's runtime threads can abort
    # ("terminate called without an active exception", delta-io/delta-rs#2184).
    os._exit(2 if not tables else (0 if agree else 1))


if __name__ == "__main__":
    main()
