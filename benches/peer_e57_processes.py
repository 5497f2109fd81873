"""The pye57 + pyarrow peer (tests/tools/peer_e57_to_parquet.py) given as many processes as
florarch has cores: scans are read in a process pool, each worker converting one scan with the
shared peer's own read_scan and writing it as one Parquet file of a dataset folder (as a Python
user with several cores would), so the peer decodes in parallel as florarch does.

    python peer_e57_processes.py IN.e57 OUT_DIR [--processes N]

Prints one JSON line: points, scans, processes, seconds, peak_rss_kib (the largest process)."""
import argparse, json, os, resource, sys, time

T0 = time.perf_counter()


def convert(job):
    tools, inp, out, i = job
    sys.path.insert(0, tools)
    import pyarrow.parquet as pq
    import pye57
    from peer_e57_to_parquet import read_scan
    tab, _ = read_scan(pye57.E57(inp), i, False)
    if tab is None:
        return 0
    pq.write_table(tab, os.path.join(out, f"scan-{i}.parquet"), compression="zstd")
    return tab.num_rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inp"); ap.add_argument("out")
    ap.add_argument("--processes", type=int, default=os.cpu_count())
    ap.add_argument("--tools", default=os.environ.get("FLORARCH_TOOLS", ""))
    a = ap.parse_args()
    sys.path.insert(0, a.tools)
    import pye57
    from multiprocessing import Pool
    os.makedirs(a.out, exist_ok=True)
    scans = pye57.E57(a.inp).scan_count
    with Pool(a.processes) as pool:
        points = sum(pool.map(convert, [(a.tools, a.inp, a.out, i) for i in range(scans)], chunksize=1))
    rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
              resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    print(json.dumps(dict(points=points, scans=scans, processes=a.processes,
                          seconds=round(time.perf_counter() - T0, 3), peak_rss_kib=rss)))


if __name__ == "__main__":
    main()
