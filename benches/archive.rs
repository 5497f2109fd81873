//! Archive benchmarks (issue 2): one archive commit of 1 row and of 1 M rows; a selective
//! query against a full scan over 20 M readings; verify throughput.
//!
//!     cargo bench --bench archive            # FLORARCH_BENCH_ROWS=20000000 by default
//!
//! Prints a table and one JSON line. Figures are medians of repeated runs in this one process.

use florarch::archive::{verify, Archive, AsOf, SourceOutcome, SourceRecord, Txn, TxnOptions};
use florarch::ingest::sensors::{Reading, ReadingsBuilder};
use florarch::query;
use std::time::{Duration, Instant};

mod common;
use common::{fig, median_range, BenchResult};

const NS: i64 = 1_000_000_000;
const T0: i64 = 1_478_502_000 * NS;

fn opts(op: &str) -> TxnOptions {
    TxnOptions {
        operation: op.into(),
        command: format!("bench {op}"),
        lock_timeout: Duration::from_secs(10),
    }
}

/// `n` readings of 8 sensors at 1 s cadence starting `start_s` seconds after T0.
fn batch(start_s: i64, n: usize, sha: &str) -> arrow::array::RecordBatch {
    let mut b = ReadingsBuilder::new("bench-pi", "ultrasonic");
    let names = ["S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8"];
    for i in 0..n {
        let s = start_s + (i / 8) as i64;
        let v = 500.0 + ((i * 7919) % 3000) as f64;
        b.push(&Reading {
            ts_ns: T0 + s * NS,
            ts_source: "host_wall",
            sensor_id: names[i % 8],
            quantity: "distance",
            value: Some(v),
            unit: "mm",
            raw_value: Some(v / 10.0),
            quality: 0,
            seq: (i / 8) as i64,
            label: None,
            source_line: (i / 8) as i64 + 2,
            conversion: None,
        });
    }
    b.finish(sha).unwrap()
}

fn record(sha: &str) -> SourceRecord {
    SourceRecord {
        sha256: sha.into(),
        path: "bench".into(),
        bytes: 0,
        mtime_ns: None,
        format: "bench".into(),
        kind: "ultrasonic".into(),
        outcome: SourceOutcome::Ingested,
        error: None,
        rows: 0,
        quarantined: 0,
        tables: vec![],
        ingested_ns: 0,
    }
}

/// One archive commit of `batches` (each `rows` readings); returns seconds (begin to commit).
async fn commit(archive: &Archive, tag: &str, start_s: i64, rows: usize, batches: usize) -> f64 {
    let sha = format!("{tag:0>64}");
    let prepared: Vec<_> = (0..batches)
        .map(|k| batch(start_s + (k * rows / 8) as i64, rows, &sha))
        .collect();
    let t = Instant::now();
    let mut txn = Txn::begin(archive, opts("bench")).await.unwrap();
    let mut stage = txn.stage();
    for b in prepared {
        txn.write(&mut stage, "sensor_readings", b).await.unwrap();
    }
    txn.accept(stage, record(&sha)).await.unwrap();
    txn.commit().await.unwrap();
    t.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time_query(archive: &Archive, rt: &tokio::runtime::Runtime, sql: &str) -> (f64, String) {
    let mut times = vec![];
    let mut shown = String::new();
    for _ in 0..3 {
        let t = Instant::now();
        let snap = archive.snapshot(&AsOf::Head).unwrap();
        let plans = rt.block_on(query::plan(&snap, sql)).unwrap();
        let df = query::execute(&plans, sql, &[]).unwrap();
        times.push(t.elapsed().as_secs_f64());
        shown = format!("{:?}", df.get_row(0).unwrap().0);
    }
    (median(times), shown)
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kib| kib / 1024.0)
        .unwrap_or(0.0)
}

fn main() {
    let total: usize = std::env::var("FLORARCH_BENCH_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000_000);
    let dir = tempfile::tempdir().unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (archive, _) = rt
        .block_on(Archive::init(dir.path().join("a"), "bench init"))
        .unwrap();

    let one: Vec<f64> = (0..7)
        .map(|i| rt.block_on(commit(&archive, &format!("a{i}"), i, 1, 1)))
        .collect();
    let million: Vec<f64> = (0..3)
        .map(|i| {
            rt.block_on(commit(
                &archive,
                &format!("b{i}"),
                10_000 + i * 200_000,
                1_000_000,
                1,
            ))
        })
        .collect();
    // The 20 M-reading table: one commit of 1 M-row batches spanning about 29 days.
    let rest = total.saturating_sub(3_000_000);
    let bulk = rt.block_on(commit(
        &archive,
        "c",
        1_000_000,
        1_000_000,
        rest / 1_000_000,
    ));
    let bulk_rows = (rest / 1_000_000) * 1_000_000;
    let rows = 7 + 3_000_000 + bulk_rows;

    // 1 % of the time range of the bulk commit (8 readings per second).
    let span_s = (bulk_rows / 8) as i64;
    let lo = T0 + (1_000_000 + span_s / 2) * NS;
    let hi = lo + span_s / 100 * NS;
    let selective = format!("SELECT count(*) AS n, avg(value) AS mm FROM sensor_readings WHERE ts_ns >= {lo} AND ts_ns < {hi}");
    let full = "SELECT count(*) AS n, avg(value) AS mm FROM sensor_readings".to_string();
    let (t_sel, r_sel) = time_query(&archive, &rt, &selective);
    let (t_full, r_full) = time_query(&archive, &rt, &full);
    let v = rt.block_on(verify::verify(&archive, &AsOf::Head)).unwrap();
    assert!(v.problems.is_empty());

    println!("archive benchmark ({rows} readings in sensor_readings)");
    println!(
        "  commit of 1 row          median {:8.1} ms   (7 runs)",
        median(one.clone()) * 1e3
    );
    println!(
        "  commit of 1 M rows       median {:8.1} ms   (3 runs, {:.2} M rows/s)",
        median(million.clone()) * 1e3,
        1.0 / median(million.clone())
    );
    println!(
        "  commit of {} M rows      {:8.1} s      ({:.2} M rows/s)",
        rest / 1_000_000,
        bulk,
        (rest / 1_000_000) as f64 / bulk
    );
    println!(
        "  query, 1 % time range    median {:8.1} ms   -> {r_sel}",
        t_sel * 1e3
    );
    println!(
        "  query, full scan         median {:8.1} ms   -> {r_full}",
        t_full * 1e3
    );
    println!("  selective / full         {:8.3}", t_sel / t_full);
    println!(
        "  verify                   {:8.1} MB in {:.2} s = {:.0} MB/s ({} files)",
        v.bytes as f64 / 1e6,
        v.seconds,
        v.mb_per_s,
        v.files
    );
    println!("  peak RSS                 {:8.0} MiB", peak_rss_mib());
    println!(
        "{}",
        serde_json::json!({
            "rows": rows, "commit_1row_ms": median(one.clone()) * 1e3, "commit_1m_ms": median(million.clone()) * 1e3,
            "bulk_commit_s": bulk, "query_selective_ms": t_sel * 1e3, "query_full_ms": t_full * 1e3,
            "selective_over_full": t_sel / t_full, "verify_mb_per_s": v.mb_per_s, "verify_mb": v.bytes as f64 / 1e6,
            "peak_rss_mib": peak_rss_mib(),
        })
    );
    for (measure, runs) in [
        ("commit of 1 row", &one),
        ("commit of 1 M readings", &million),
    ] {
        BenchResult {
            bench: "archive",
            measure,
            florarch: fig(median_range(runs.clone()), "s"),
            peer: None,
            ratio: None,
            goal: None,
            met: None,
            extra: serde_json::json!({"runs": runs.len(), "rows": rows}),
        }
        .record();
    }
}
