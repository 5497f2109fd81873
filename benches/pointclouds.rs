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
    /// Coordinate storage alternatives measured on one data file of the run.
    storage: Vec<Storage>,
}

/// One way to store x, y, z: bytes per point (LZ4, as the archive writes `points`) and the
/// largest error, on the file's points and on the same points moved 1 km away.
#[derive(Debug, serde::Serialize)]
struct Storage {
    name: &'static str,
    bytes_per_point: f64,
    max_error_m: f64,
    max_error_1km_m: f64,
}

fn storage_alternatives(file: &Path) -> Vec<Storage> {
    use arrow::array::{Array, ArrayRef, Float32Array, Float64Array, Int32Array, RecordBatch};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::basic::{Compression, Encoding};
    use parquet::file::properties::WriterProperties;
    use std::sync::Arc;
    let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(file).unwrap())
        .unwrap()
        .build()
        .unwrap();
    let mut xyz: [Vec<f64>; 3] = [vec![], vec![], vec![]];
    for b in reader {
        let b = b.unwrap();
        for (i, c) in ["x", "y", "z"].iter().enumerate() {
            let a = b
                .column_by_name(c)
                .unwrap()
                .as_any()
                .downcast_ref::<Float64Array>()
                .unwrap();
            xyz[i].extend(a.values().iter());
        }
    }
    let n = xyz[0].len();
    let size = |cols: Vec<ArrayRef>, encoding: Option<Encoding>| -> f64 {
        let batch = RecordBatch::try_from_iter(["x", "y", "z"].into_iter().zip(cols)).unwrap();
        let mut props = WriterProperties::builder()
            .set_compression(Compression::LZ4_RAW)
            .set_dictionary_enabled(false);
        if let Some(e) = encoding {
            props = props.set_encoding(e);
        }
        let mut out = vec![];
        let mut w =
            parquet::arrow::ArrowWriter::try_new(&mut out, batch.schema(), Some(props.build()))
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        out.len() as f64 / n as f64
    };
    let f64s = |shift: f64| -> Vec<ArrayRef> {
        (0..3)
            .map(|i| {
                Arc::new(Float64Array::from_iter_values(
                    xyz[i].iter().map(|v| v + if i == 0 { shift } else { 0.0 }),
                )) as ArrayRef
            })
            .collect()
    };
    // f32 after subtracting an offset (the file's mean, as a per-scan offset would be).
    let offset: Vec<f64> = (0..3)
        .map(|i| xyz[i].iter().sum::<f64>() / n as f64)
        .collect();
    let f32_err = |shift: f64| -> f64 {
        (0..3)
            .flat_map(|i| {
                let o = offset[i];
                xyz[i].iter().map(move |v| {
                    let v = v + if i == 0 { shift } else { 0.0 };
                    ((((v - o) as f32) as f64 + o) - v).abs()
                })
            })
            .fold(0.0, f64::max)
    };
    let f32s: Vec<ArrayRef> = (0..3)
        .map(|i| {
            Arc::new(Float32Array::from_iter_values(
                xyz[i].iter().map(|v| (v - offset[i]) as f32),
            )) as ArrayRef
        })
        .collect();
    // Scaled integers at 0.1 mm (LAS style), offset as above.
    const SCALE: f64 = 1e-4;
    let i32_err = |shift: f64| -> f64 {
        (0..3)
            .flat_map(|i| {
                let o = offset[i];
                xyz[i].iter().map(move |v| {
                    let v = v + if i == 0 { shift } else { 0.0 };
                    ((((v - o) / SCALE).round() * SCALE + o) - v).abs()
                })
            })
            .fold(0.0, f64::max)
    };
    let i32s: Vec<ArrayRef> = (0..3)
        .map(|i| {
            Arc::new(Int32Array::from_iter_values(
                xyz[i]
                    .iter()
                    .map(|v| ((v - offset[i]) / SCALE).round() as i32),
            )) as ArrayRef
        })
        .collect();
    vec![
        Storage {
            name: "float64, byte-stream split (chosen)",
            bytes_per_point: size(f64s(0.0), Some(Encoding::BYTE_STREAM_SPLIT)),
            max_error_m: 0.0,
            max_error_1km_m: 0.0,
        },
        Storage {
            name: "float64, plain",
            bytes_per_point: size(f64s(0.0), None),
            max_error_m: 0.0,
            max_error_1km_m: 0.0,
        },
        Storage {
            name: "float32 after an offset, byte-stream split",
            bytes_per_point: size(f32s, Some(Encoding::BYTE_STREAM_SPLIT)),
            max_error_m: f32_err(0.0),
            max_error_1km_m: f32_err(1000.0),
        },
        Storage {
            name: "int32 at 0.1 mm after an offset, delta",
            bytes_per_point: size(i32s.clone(), Some(Encoding::DELTA_BINARY_PACKED)),
            max_error_m: i32_err(0.0),
            max_error_1km_m: i32_err(1000.0),
        },
        Storage {
            name: "int32 at 0.1 mm after an offset, plain",
            bytes_per_point: size(i32s, None),
            max_error_m: i32_err(0.0),
            max_error_1km_m: i32_err(1000.0),
        },
    ]
}

/// The largest data file of a table folder.
fn largest_parquet(dir: &Path) -> Option<PathBuf> {
    let mut best: Option<(u64, PathBuf)> = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        let cand = if p.is_dir() {
            largest_parquet(&p).map(|f| (std::fs::metadata(&f).unwrap().len(), f))
        } else if p.extension().is_some_and(|x| x == "parquet") {
            Some((e.metadata().unwrap().len(), p))
        } else {
            None
        };
        if let Some(c) = cand {
            if best.as_ref().is_none_or(|b| c.0 > b.0) {
                best = Some(c);
            }
        }
    }
    best.map(|b| b.1)
}

fn ingest(bin: &str, dir: &Path, file: &Path, measure_storage: bool) -> Ingest {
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
    let storage = if measure_storage {
        largest_parquet(&archive.join("points"))
            .map(|f| storage_alternatives(&f))
            .unwrap_or_default()
    } else {
        vec![]
    };
    let _ = std::fs::remove_dir_all(&archive);
    Ingest {
        seconds,
        peak_mib,
        points,
        archive_bytes,
        storage,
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
    println!("  coordinate storage, measured on one data file of the run:");
    for st in &ours.storage {
        println!(
            "    {:<44} {:>6.2} bytes/point  max error {:.1e} m, 1 km away {:.1e} m",
            st.name, st.bytes_per_point, st.max_error_m, st.max_error_1km_m
        );
    }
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
            "big": big_run, "storage": ours.storage,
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
