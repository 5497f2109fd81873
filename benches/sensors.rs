//! Sensor-log ingest benchmark (issue 4), side by side in one run: a wide HC-SR04 CSV from
//! tests/tools/make_big_csv.py into the archive (parse, validate, flag, write Delta, commit)
//! against tests/tools/peer_csv_long_parquet.py with polars and with DuckDB (wide to long
//! Parquet, no validation). Three rounds (FLORARCH_BENCH_ROUNDS), each side a process pinned
//! to the same two cores (`taskset`), timed from outside, the first side turning each round.
//! Two results: the time (goal ≤ 1.0× polars') and the bytes of the same readings (the
//! `sensor_readings` folder against polars' file; goal ≤ 1.5×).
//!
//!     cargo bench --bench sensors      # FLORARCH_BENCH_CSV_ROWS=5000000 by default
//!
//! Needs the peers' venv (FLORARCH_PEERS_PYTHON, or the venv of
//! tests/tools/requirements-peers.txt), /usr/bin/time for the peak RSS and taskset. Prints a table and a JSON line.

use std::process::Command;

mod common;
use common::*;

/// The cores every side may use.
const THREADS: usize = 2;

fn main() {
    let rows: usize = std::env::var("FLORARCH_BENCH_CSV_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5_000_000);
    let tools = tools();
    let py = python();
    let work = std::env::temp_dir().join("florarch-bench-sensors");
    std::fs::create_dir_all(&work).unwrap();
    let csv = work.join(format!("big_{rows}.csv"));
    if !csv.exists() {
        let o = Command::new(&py)
            .arg(tools.join("make_big_csv.py"))
            .arg(&csv)
            .args(["--rows", &rows.to_string()])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let csv_mb = std::fs::metadata(&csv).unwrap().len() as f64 / 1e6;
    let bin = env!("CARGO_BIN_EXE_florarch");
    let archive = work.join("archive");
    let rounds: usize = std::env::var("FLORARCH_BENCH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    // Every side a process on the same two cores (florarch sizes its pools by the cores it
    // may use; the peers are told `--threads 2` too), timed from outside the same way, the
    // side that goes first turning from round to round.
    let pinned = |program: &str| {
        let mut c = Command::new("taskset");
        c.args(["--cpu-list", &format!("0-{}", THREADS - 1), program]);
        c
    };
    let engines = ["polars", "duckdb"];
    let mut walls: Vec<Vec<f64>> = vec![vec![]; 1 + engines.len()];
    let mut rss: Vec<Vec<f64>> = vec![vec![]; 1 + engines.len()];
    let mut peer_json: Vec<serde_json::Value> = vec![serde_json::Value::Null; engines.len()];
    for round in 0..rounds {
        for k in 0..=engines.len() {
            let side = (k + round) % (1 + engines.len());
            let (secs, mib) = if side == 0 {
                let _ = std::fs::remove_dir_all(&archive);
                let o = Command::new(bin)
                    .arg("init")
                    .arg("--archive")
                    .arg(&archive)
                    .output()
                    .unwrap();
                assert!(o.status.success());
                let (secs, mib, _) = timed(
                    pinned(bin)
                        .arg("--archive")
                        .arg(&archive)
                        .args(["ingest", "sensors"])
                        .arg(&csv)
                        .args(["--kind", "ultrasonic", "--json"]),
                );
                (secs, mib)
            } else {
                let engine = engines[side - 1];
                let out = work.join(format!("peer_{engine}.parquet"));
                let (secs, mib, stdout) = timed(
                    pinned(&py)
                        .arg(tools.join("peer_csv_long_parquet.py"))
                        .arg(&csv)
                        .arg(&out)
                        .args(["--engine", engine, "--threads", &THREADS.to_string()]),
                );
                peer_json[side - 1] = last_json(&stdout);
                (secs, mib)
            };
            walls[side].push(secs);
            rss[side].push(mib);
        }
    }
    let long_rows = {
        let o = Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args([
                "query",
                "SELECT count(*) AS n FROM sensor_readings",
                "--format",
                "json",
            ])
            .output()
            .unwrap();
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()[0]["n"]
            .as_u64()
            .unwrap()
    };
    let archive_mb = walk_bytes(&archive.join("sensor_readings")) as f64 / 1e6;
    let ours = median_range(walls[0].clone());
    let ours_mib = median_range(rss[0].clone()).0;
    let peers: Vec<_> = engines
        .iter()
        .enumerate()
        .map(|(i, engine)| {
            let j = &peer_json[i];
            assert_eq!(
                j["long_rows"].as_u64(),
                Some(long_rows),
                "{engine} wrote other rows than florarch: {j}"
            );
            (
                *engine,
                median_range(walls[i + 1].clone()),
                median_range(rss[i + 1].clone()).0,
                j["out_bytes"].as_f64().unwrap() / 1e6,
            )
        })
        .collect();
    let show = |(m, lo, hi): (f64, f64, f64)| format!("{m:.2} ({lo:.2}–{hi:.2})");
    let polars = peers[0].1;
    println!(
        "sensor ingest benchmark: {rows} wide rows ({csv_mb:.0} MB CSV), {rounds} rounds, each side a process on {THREADS} cores timed from outside"
    );
    println!(
        "  {:<28} {:>20} {:>10} {:>12} {:>10} {:>10}",
        "", "seconds", "peak MiB", "long rows", "out MB", "vs polars"
    );
    println!(
        "  {:<28} {:>20} {:>10.0} {:>12} {:>10.1} {:>10.2}",
        "florarch ingest (validated)",
        show(ours),
        ours_mib,
        long_rows,
        archive_mb,
        ours.0 / polars.0
    );
    for (e, t, m, mb) in &peers {
        println!(
            "  {:<28} {:>20} {:>10.0} {:>12} {:>10.1} {:>10.2}",
            format!("peer {e}"),
            show(*t),
            m,
            long_rows,
            mb,
            t.0 / polars.0
        );
    }
    println!(
        "{}",
        serde_json::json!({
            "rows": rows, "rounds": rounds, "threads": THREADS, "long_rows": long_rows,
            "florarch_seconds": ours, "florarch_peak_mib": ours_mib, "florarch_archive_mb": archive_mb,
            "peers": peers.iter().map(|(e, t, m, mb)| serde_json::json!({"engine": e, "seconds": t, "peak_mib": m, "out_mb": mb})).collect::<Vec<_>>(),
            "ratio_to_polars": ours.0 / polars.0,
        })
    );
    BenchResult {
        bench: "sensors",
        measure: "ingest of a 5 M-row wide CSV (validated, flagged, committed), against polars",
        florarch: fig(ours, "s"),
        peer: Some(("polars streaming (wide to long Parquet)", fig(polars, "s"))),
        ratio: Some(ours.0 / polars.0),
        goal: Some("florarch's time ≤ 1.0× polars'"),
        met: Some(ours.0 <= polars.0),
        extra: serde_json::json!({"rows": rows, "rounds": rounds, "threads": THREADS,
            "duckdb_s": fig(peers[1].1, "s"),
            "peak_rss_mib": {"florarch": ours_mib, "polars": peers[0].2, "duckdb": peers[1].2},
            "bytes_mb": {"florarch": archive_mb, "polars": peers[0].3, "duckdb": peers[1].3}}),
    }
    .record();
    // The bytes of the same readings: the table (16 columns with lineage, its Delta log too)
    // against polars' 3-column file. The same in every round, so one figure.
    let bytes = |mb: f64| fig((mb, mb, mb), "MB");
    BenchResult {
        bench: "sensors",
        measure: "sensor_readings bytes of a 5 M-row wide CSV's readings, against polars' long Parquet (zstd)",
        florarch: bytes(archive_mb),
        peer: Some(("polars (ts, sensor_id, value)", bytes(peers[0].3))),
        ratio: Some(archive_mb / peers[0].3),
        goal: Some("≤ 1.5× polars' file"),
        met: Some(archive_mb <= 1.5 * peers[0].3),
        extra: serde_json::json!({"rows": rows, "long_rows": long_rows,
            "bytes_per_reading": archive_mb * 1e6 / long_rows as f64,
            "duckdb_mb": peers[1].3}),
    }
    .record();
}
