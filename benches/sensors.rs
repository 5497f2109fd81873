//! Sensor-log ingest benchmark (issue 4), side by side in one run: a wide HC-SR04 CSV from
//! tests/tools/make_big_csv.py into the archive (parse, validate, flag, write Delta, commit)
//! against tests/tools/peer_csv_long_parquet.py with polars and with DuckDB (wide to long
//! Parquet, no validation).
//!
//!     cargo bench --bench sensors      # FLORARCH_BENCH_CSV_ROWS=5000000 by default
//!
//! Needs the peers' venv (FLORARCH_PEERS_PYTHON, or the venv of
//! tests/tools/requirements-peers.txt) and /usr/bin/time for florarch's peak RSS. Prints a table and a JSON line.

use std::process::Command;

mod common;
use common::*;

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
    let _ = std::fs::remove_dir_all(&archive);
    let o = Command::new(bin)
        .arg("init")
        .arg("--archive")
        .arg(&archive)
        .output()
        .unwrap();
    assert!(o.status.success());
    let (ours_s, ours_mib, _) = timed(
        Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args(["ingest", "sensors"])
            .arg(&csv)
            .args(["--kind", "ultrasonic", "--json"]),
    );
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
    let mut peers = vec![];
    for engine in ["polars", "duckdb"] {
        let out = work.join(format!("peer_{engine}.parquet"));
        let o = Command::new(&py)
            .arg(tools.join("peer_csv_long_parquet.py"))
            .arg(&csv)
            .arg(&out)
            .args(["--engine", engine, "--threads", "2"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j = last_json(&o.stdout);
        peers.push((
            engine,
            j["seconds"].as_f64().unwrap(),
            j["peak_rss_kib"].as_f64().unwrap() / 1024.0,
            j["long_rows"].as_u64().unwrap(),
            j["out_bytes"].as_f64().unwrap() / 1e6,
        ));
    }
    let fastest = peers.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    println!("sensor ingest benchmark: {rows} wide rows ({csv_mb:.0} MB CSV)");
    println!(
        "  {:<28} {:>9} {:>10} {:>12} {:>10} {:>9}",
        "", "seconds", "peak MiB", "long rows", "out MB", "vs best"
    );
    println!(
        "  {:<28} {:>9.2} {:>10.0} {:>12} {:>10.1} {:>9.2}",
        "florarch ingest (validated)",
        ours_s,
        ours_mib,
        long_rows,
        archive_mb,
        ours_s / fastest
    );
    for (e, s, m, n, mb) in &peers {
        println!(
            "  {:<28} {:>9.2} {:>10.0} {:>12} {:>10.1} {:>9.2}",
            format!("peer {e}"),
            s,
            m,
            n,
            mb,
            s / fastest
        );
    }
    println!(
        "{}",
        serde_json::json!({
            "rows": rows, "long_rows": long_rows, "florarch_seconds": ours_s, "florarch_peak_mib": ours_mib,
            "florarch_archive_mb": archive_mb,
            "peers": peers.iter().map(|(e, s, m, n, mb)| serde_json::json!({"engine": e, "seconds": s, "peak_mib": m, "long_rows": n, "out_mb": mb})).collect::<Vec<_>>(),
            "ratio_to_fastest_peer": ours_s / fastest,
        })
    );
    let best = peers.iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    let one = |x: f64| (x, x, x);
    BenchResult {
        bench: "sensors",
        measure: "ingest of a 5 M-row wide CSV (validated, flagged, committed)",
        florarch: fig(one(ours_s), "s"),
        peer: Some((&format!("{} (wide to long Parquet)", best.0), fig(one(best.1), "s"))),
        ratio: Some(best.1 / ours_s),
        goal: Some("florarch within 1.5× of the faster peer's time (ratio ≥ 0.67)"),
        met: Some(ours_s / fastest <= 1.5),
        extra: serde_json::json!({"rows": rows, "rounds": 1, "peak_rss_mib": {"florarch": ours_mib, "peer": best.2}}),
    }
    .record();
}
