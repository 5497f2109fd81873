//! Point-cloud ingest benchmark (issue 3), side by side in one run on a synthetic FARO-like E57
//! from tests/tools/make_big_e57.py (3 scans, 20 % invalid points):
//!
//! - florarch ingest e57: file to committed archive version (decode in parallel, Hilbert-order
//!   external sort, Parquet + Delta commit), wall time and peak RSS of the process;
//! - the peer, pye57 + pyarrow (what a Python user would write), given as many processes as
//!   florarch has cores (benches/peer_e57_processes.py: the shared peer's own per-scan code in
//!   a process pool, a Parquet file per scan), and as tests/tools/peer_e57_to_parquet.py
//!   alone in one process;
//! - the e57 crate's own iteration over the same file in this process, the scans shared by as
//!   many threads (raw values: the decode floor; and the simple iterator), and on one thread.
//!
//! - the bytes of the points table against LAZ of the same points (tests/tools/points_vs_laz.py:
//!   laspy + lazrs at 0.1 mm, the archive's quantum), for the E57's points and for the growth
//!   pair's later timestep (make_growth_pair.py, 2 M points, as LAS at 0.1 mm).
//!
//! Then a larger file (FLORARCH_BENCH_BIG_POINTS, default 100 M; 0 skips it) through florarch
//! only, to show that peak RSS does not grow with the point count.
//!
//!     cargo bench --bench pointclouds    # FLORARCH_BENCH_POINTS=20000000 by default
//!
//! All are run FLORARCH_BENCH_REPEAT times (default 3), alternated; medians are reported
//! with their ranges.
//!
//! Generated files are kept in $FLORARCH_BENCH_DIR (default /tmp/florarch-bench-points) and
//! reused. Needs the peers' venv and /usr/bin/time. Prints a table and a JSON line.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

mod common;
use common::*;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// The median (the mean of the middle two for an even count).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn make_e57(py: &str, tools: &Path, dir: &Path, points: usize) -> PathBuf {
    let file = dir.join(format!("big_{points}.e57"));
    if !file.exists() || !file.with_extension("truth.json").exists() {
        let partial = dir.join(format!("partial_{points}.e57"));
        let o = Command::new(py)
            .arg(tools.join("make_big_e57.py"))
            .arg(&partial)
            .args([
                "--points",
                &points.to_string(),
                "--scans",
                "3",
                "--seed",
                "7",
            ])
            .args(["--chunk", "100000"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::rename(
            partial.with_extension("truth.json"),
            file.with_extension("truth.json"),
        )
        .unwrap();
        std::fs::rename(&partial, &file).unwrap();
    }
    file
}

/// The e57 crate's iteration over every scan, the scans shared by `threads` threads (each
/// with a reader of its own, as florarch decodes): (seconds, records).
fn crate_floor(file: &Path, raw: bool, threads: usize) -> (f64, u64) {
    let start = Instant::now();
    let scans = e57::E57Reader::from_file(file).unwrap().pointclouds().len();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let n: u64 = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut reader = e57::E57Reader::from_file(file).unwrap();
                    let clouds = reader.pointclouds();
                    let (mut n, mut sink) = (0u64, 0.0f64);
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= scans {
                            break;
                        }
                        let pc = &clouds[i];
                        if raw {
                            for p in reader.pointcloud_raw(pc).unwrap() {
                                if let Some(e57::RecordValue::Double(v)) = p.unwrap().first() {
                                    sink += v;
                                }
                                n += 1;
                            }
                        } else {
                            for p in reader.pointcloud_simple(pc).unwrap() {
                                if let e57::CartesianCoordinate::Valid { x, .. } =
                                    p.unwrap().cartesian
                                {
                                    sink += x;
                                }
                                n += 1;
                            }
                        }
                    }
                    std::hint::black_box(sink);
                    n
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).sum()
    });
    (start.elapsed().as_secs_f64(), n)
}

struct Ingest {
    seconds: f64,
    peak_mib: f64,
    points: u64,
    archive_bytes: u64,
    /// The points table against LAZ of the same points (tests/tools/points_vs_laz.py).
    laz: serde_json::Value,
}

/// The bytes of `archive`'s points against LAZ of the same points, in their order and (for a
/// scanner grid) in the scanner's (tests/tools/points_vs_laz.py).
fn against_laz(archive: &Path) -> serde_json::Value {
    last_json(&must(
        Command::new(python())
            .arg(tools().join("points_vs_laz.py"))
            .arg(archive.join("points")),
    ))
}

/// The growth pair's later timestep (tests/tools/make_growth_pair.py, 2 M points, seed 0) as
/// LAS at 0.1 mm, ingested: its points table against LAZ of the same points. The pair's
/// points are in the order they were sampled (a random one); LAZ in the archive's curve order
/// is reported beside it.
fn growth_pair_against_laz(bin: &str, dir: &Path) -> serde_json::Value {
    let pair = dir.join("pair");
    std::fs::create_dir_all(&pair).unwrap();
    let (t0, t1) = (pair.join("t0.parquet"), pair.join("t1.parquet"));
    let las = pair.join("las/t1/plant.las");
    if !las.exists() {
        must(
            Command::new(python())
                .arg(tools().join("make_growth_pair.py"))
                .args([&t0, &t1])
                .args(["--points", "2000000", "--seed", "0"]),
        );
        // The project's LAS writer, at the 0.1 mm a lab's LAS of it would have.
        let both = format!("{},{}", t0.display(), t1.display());
        must(
            Command::new(python())
                .arg(tools().join("synth_growth.py"))
                .arg(pair.join("las"))
                .args(["--pair", &both, "--scale", "0.0001"]),
        );
    }
    let laz = las.with_extension("laz");
    if !laz.exists() {
        // The source as a lab would keep it: the same LAS, compressed (laspy + lazrs).
        must(Command::new(python()).arg("-c").arg(format!(
            "import laspy; laspy.read({:?}).write({:?})",
            las.display().to_string(),
            laz.display().to_string()
        )));
    }
    let archive = pair.join("archive");
    let _ = std::fs::remove_dir_all(&archive);
    must(Command::new(bin).arg("--archive").arg(&archive).arg("init"));
    must(
        Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args(["ingest", "las", "--site", "pair", "--timestep", "1"])
            .arg(&las),
    );
    let mut r = against_laz(&archive);
    let source_laz = std::fs::metadata(&laz).unwrap().len() as f64;
    r["source_laz_b_per_point"] = serde_json::json!(source_laz / r["points"].as_f64().unwrap());
    let _ = std::fs::remove_dir_all(&archive);
    r
}

fn ingest(bin: &str, dir: &Path, file: &Path, measure_bytes: bool) -> Ingest {
    let archive = dir.join("archive");
    let _ = std::fs::remove_dir_all(&archive);
    let o = Command::new(bin)
        .arg("--archive")
        .arg(&archive)
        .arg("init")
        .output()
        .unwrap();
    assert!(o.status.success());
    let (seconds, peak_mib, _) = timed(
        Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args(["ingest", "e57"])
            .arg(file)
            .args(["--site", "bench", "--timestep", "1"]),
    );
    let o = Command::new(bin)
        .arg("--archive")
        .arg(&archive)
        .args([
            "query",
            "SELECT count(*) AS n FROM points",
            "--format",
            "json",
        ])
        .output()
        .unwrap();
    let points = serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()[0]["n"]
        .as_u64()
        .unwrap();
    let archive_bytes = walk_bytes(&archive.join("points"));
    let laz = if measure_bytes {
        against_laz(&archive)
    } else {
        serde_json::Value::Null
    };
    let _ = std::fs::remove_dir_all(&archive);
    Ingest {
        seconds,
        peak_mib,
        points,
        archive_bytes,
        laz,
    }
}

fn main() {
    let points = env_usize("FLORARCH_BENCH_POINTS", 20_000_000);
    let big = env_usize("FLORARCH_BENCH_BIG_POINTS", 100_000_000);
    let tools = tools();
    let py = python();
    let dir = PathBuf::from(
        std::env::var("FLORARCH_BENCH_DIR").unwrap_or_else(|_| "/tmp/florarch-bench-points".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let file = make_e57(&py, &tools, &dir, points);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(file.with_extension("truth.json")).unwrap())
            .unwrap();
    let valid = truth["valid"].as_u64().unwrap();
    let e57_bytes = std::fs::metadata(&file).unwrap().len();
    let bin = env!("CARGO_BIN_EXE_florarch");

    // Rounds of all four side by side, alternated, and their medians: this machine's speed
    // drifts by 10-20 % between runs a minute apart.
    let rounds = env_usize("FLORARCH_BENCH_REPEAT", 3).max(1);
    let (mut ours_s, mut peer_s, mut raw_s, mut simple_s) = (vec![], vec![], vec![], vec![]);
    let (mut peer_par_s, mut raw1_s) = (vec![], vec![]);
    let (mut ours_mib, mut peer_mib, mut peer_par_mib) = (0.0f64, 0.0f64, 0.0f64);
    // florarch decodes on every core; the peer and the floor get as many.
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut ours = None;
    for round in 0..rounds {
        let o = ingest(bin, &dir, &file, round == 0);
        assert_eq!(o.points, valid, "florarch stored every valid point");
        ours_s.push(o.seconds);
        ours_mib = ours_mib.max(o.peak_mib);
        ours.get_or_insert(o);
        let out = dir.join("peer.parquet");
        let (s, mib, peer_out) = timed(
            Command::new(&py)
                .arg(tools.join("peer_e57_to_parquet.py"))
                .arg(&file)
                .arg(&out),
        );
        let peer = last_json(&peer_out);
        assert_eq!(peer["points"].as_u64().unwrap(), valid);
        let _ = std::fs::remove_file(&out);
        peer_s.push(s);
        peer_mib = peer_mib.max(mib);
        // The same peer with as many processes as florarch has threads (fair), and alone.
        let parts = dir.join("peer-parts");
        let _ = std::fs::remove_dir_all(&parts);
        let (s, mib, out2) = timed(
            Command::new(&py)
                .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/peer_e57_processes.py"))
                .arg(&file)
                .arg(&parts)
                .args(["--processes", &cores.to_string()])
                .arg("--tools")
                .arg(&tools),
        );
        assert_eq!(last_json(&out2)["points"].as_u64().unwrap(), valid);
        let _ = std::fs::remove_dir_all(&parts);
        peer_par_s.push(s);
        peer_par_mib = peer_par_mib.max(mib);
        let (s, n) = crate_floor(&file, true, cores);
        assert_eq!(n, points as u64);
        raw_s.push(s);
        let (s, n) = crate_floor(&file, true, 1);
        assert_eq!(n, points as u64);
        raw1_s.push(s);
        let (s, n) = crate_floor(&file, false, cores);
        assert_eq!(n, points as u64);
        simple_s.push(s);
    }
    let mut ours = ours.expect("one round at least");
    let spread = |v: &[f64]| {
        let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        format!("{lo:.2}-{hi:.2}")
    };
    let spreads = [
        spread(&ours_s),
        spread(&peer_s),
        spread(&raw_s),
        spread(&simple_s),
        spread(&peer_par_s),
        spread(&raw1_s),
    ];
    let lohi = |v: &[f64]| {
        let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
        (lo, v.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
    };
    let (ours_range, peer_range, raw_range) = (lohi(&ours_s), lohi(&peer_par_s), lohi(&raw_s));
    ours.seconds = median(&mut ours_s);
    ours.peak_mib = ours_mib;
    let (peer_s, raw_s, simple_s, peer_par_s, raw1_s) = (
        median(&mut peer_s),
        median(&mut raw_s),
        median(&mut simple_s),
        median(&mut peer_par_s),
        median(&mut raw1_s),
    );

    // Throughput counts records of the file (valid or not): every one is decoded.
    let rate = |s: f64| points as f64 / s / 1e6;
    println!(
        "point-cloud ingest benchmark: {points} records, 3 scans, {valid} valid ({:.0} MB E57)",
        e57_bytes as f64 / 1e6
    );
    println!("  medians of {rounds} alternated rounds (range in brackets)");
    println!(
        "  {:<44} {:>8} {:>13} {:>10} {:>10} {:>10}",
        "", "seconds", "range", "M rec/s", "peak MiB", "vs ours"
    );
    let row = |name: &str, s: f64, range: &str, mib: Option<f64>| {
        println!(
            "  {:<44} {:>8.2} {:>13} {:>10.2} {:>10} {:>10.2}",
            name,
            s,
            format!("[{range}]"),
            rate(s),
            mib.map(|m| format!("{m:.0}")).unwrap_or_else(|| "-".into()),
            ours.seconds / s
        );
    };
    row(
        "florarch ingest e57 (file to commit)",
        ours.seconds,
        &spreads[0],
        Some(ours.peak_mib),
    );
    let par = format!("peer pye57 + pyarrow, {cores} processes");
    row(&par, peer_par_s, &spreads[4], Some(peer_par_mib));
    row(
        "peer pye57 + pyarrow, 1 process",
        peer_s,
        &spreads[1],
        Some(peer_mib),
    );
    let floor = format!("e57 crate raw iteration, {cores} threads (floor)");
    row(&floor, raw_s, &spreads[2], None);
    row(
        "e57 crate raw iteration, 1 thread",
        raw1_s,
        &spreads[5],
        None,
    );
    let simple = format!("e57 crate simple iteration, {cores} threads");
    row(&simple, simple_s, &spreads[3], None);
    println!(
        "  archive {:.1} bytes/point vs E57 {:.1} bytes/record ({:.1} per valid point)",
        ours.archive_bytes as f64 / valid as f64,
        e57_bytes as f64 / points as f64,
        e57_bytes as f64 / valid as f64
    );
    let pair = growth_pair_against_laz(bin, &dir);
    let b = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let e57_laz = b(&ours.laz["laz"], "laz (scanner order)");
    let e57_laz_f32 = b(&ours.laz["laz"], "laz_float_intensity (scanner order)");
    let e57_ours = b(&ours.laz, "florarch_b_per_point");
    println!(
        "  points table {e57_ours:.2} B/point; LAZ of the same points at 0.1 mm in the scanner's \
         order {e57_laz:.2} (16-bit intensity), {e57_laz_f32:.2} (float intensity kept), in the \
         archive's order {:.2} / {:.2}",
        b(&ours.laz["laz"], "laz"),
        b(&ours.laz["laz"], "laz_float_intensity")
    );
    let (pair_ours, pair_laz) = (
        b(&pair, "florarch_b_per_point"),
        b(&pair, "source_laz_b_per_point"),
    );
    println!(
        "  growth pair (2 M points, LAS at 0.1 mm): points table {pair_ours:.2} B/point, \
         its LAZ {pair_laz:.2}, LAZ in the archive's order {:.2}",
        b(&pair["laz"], "laz")
    );
    let mut big_run = serde_json::Value::Null;
    if big > 0 {
        let big_file = make_e57(&py, &tools, &dir, big);
        let b = ingest(bin, &dir, &big_file, false);
        println!(
            "  florarch, {big} records: {:.1} s, {:.2} M rec/s, peak {:.0} MiB ({} points)",
            b.seconds,
            big as f64 / b.seconds / 1e6,
            b.peak_mib,
            b.points
        );
        big_run = serde_json::json!({"records": big, "seconds": b.seconds, "peak_mib": b.peak_mib, "points": b.points});
    }
    println!(
        "{}",
        serde_json::json!({
            "records": points, "valid": valid, "e57_bytes": e57_bytes,
            "florarch": {"seconds": ours.seconds, "peak_mib": ours.peak_mib, "archive_bytes": ours.archive_bytes},
            "cores": cores,
            "peer": {"seconds": peer_par_s, "peak_mib": peer_par_mib, "processes": cores},
            "peer_one_process": {"seconds": peer_s, "peak_mib": peer_mib},
            "crate_raw_seconds": raw_s, "crate_raw_one_thread_seconds": raw1_s,
            "crate_simple_seconds": simple_s, "rounds": rounds,
            "ranges_s": {"florarch": spreads[0], "peer": spreads[4], "peer_one_process": spreads[1], "crate_raw": spreads[2], "crate_raw_one_thread": spreads[5], "crate_simple": spreads[3]},
            "throughput_vs_peer": peer_par_s / ours.seconds,
            "throughput_vs_peer_one_process": peer_s / ours.seconds,
            "throughput_vs_decode_floor": raw_s / ours.seconds,
            "big": big_run, "laz": ours.laz, "growth_pair_laz": pair,
        })
    );
    let with = |m: f64, (lo, hi): (f64, f64)| (m, lo, hi);
    BenchResult {
        bench: "pointclouds",
        measure: "E57 ingest, 20 M records in 3 posed scans, file to committed version",
        florarch: fig(with(ours.seconds, ours_range), "s"),
        peer: Some((
            &format!("pye57 + pyarrow, {cores} processes"),
            fig(with(peer_par_s, peer_range), "s"),
        )),
        ratio: Some(peer_par_s / ours.seconds),
        goal: Some("florarch ≥ 2× the peer's throughput"),
        met: Some(peer_par_s / ours.seconds >= 2.0),
        extra: serde_json::json!({"records": points, "rounds": rounds, "peak_rss_mib": ours.peak_mib}),
    }
    .record();
    let bytes = |m: f64| fig((m, m, m), "B/point");
    BenchResult {
        bench: "pointclouds",
        measure: "points table bytes of the E57 bench's points, against LAZ of the same points (0.1 mm, scanner order, float intensity kept)",
        florarch: bytes(e57_ours),
        peer: Some(("LAZ (laspy + lazrs), float32 intensity as an extra dimension", bytes(e57_laz_f32))),
        ratio: Some(e57_ours / e57_laz_f32),
        goal: Some("≤ 1.0× LAZ"),
        met: Some(e57_ours <= e57_laz_f32),
        extra: serde_json::json!({"records": points, "laz": ours.laz}),
    }
    .record();
    BenchResult {
        bench: "pointclouds",
        measure: "points table bytes of the growth pair's 2 M points (LAS at 0.1 mm), against the same LAS as LAZ",
        florarch: bytes(pair_ours),
        peer: Some(("LAZ (laspy + lazrs) of the source LAS", bytes(pair_laz))),
        ratio: Some(pair_ours / pair_laz),
        goal: Some("≤ 1.0× LAZ"),
        met: Some(pair_ours <= pair_laz),
        extra: pair.clone(),
    }
    .record();
    BenchResult {
        bench: "pointclouds",
        measure: "E57 ingest against the e57 crate's raw iteration (the decode floor)",
        florarch: fig(with(ours.seconds, ours_range), "s"),
        peer: Some(("e57 crate raw iteration", fig(with(raw_s, raw_range), "s"))),
        ratio: Some(raw_s / ours.seconds),
        goal: Some("florarch ≥ 70 % of the floor's throughput (ratio ≥ 0.7)"),
        met: Some(raw_s / ours.seconds >= 0.7),
        extra: serde_json::json!({"records": points, "rounds": rounds}),
    }
    .record();
}
