//! Marker benchmark (issues 5 and 14), side by side in one run: florarch against
//! tests/tools/peer_markers_opencv.py (OpenCV: HSV threshold, open,
//! connectedComponentsWithStats, greedy ordering) on the same synth_markers.py frames, at 720p
//! (JPEG) and 1080p (PNG).
//!
//! Both sides do the same per-frame work as separate processes, one cold pass each: decode a
//! frame (timed apart), find its dots and order them into the braid's polyline from the top
//! (florarch: `detect` + `order`, its beam search; the peer: greedy nearest neighbour), and
//! write every dot to a CSV. Both CSVs are scored by one script (benches/score_markers.py,
//! the peer's own metric, checked against the peer's figures on the peer's CSV), so both
//! report their centroid error and ordered frames. Rounds alternate which side runs first;
//! medians and ranges. Then the whole `florarch ingest markers` (frames in parallel, tracking,
//! archive commit), florarch alone.
//!
//!     cargo bench --bench markers
//!
//! Needs the peers' venv (FLORARCH_PEERS_PYTHON, or the venv of tests/tools/requirements-peers.txt).

use florarch::ingest::markers::detect::{detect, DetectOptions};
use florarch::ingest::markers::order::{order, Start};
use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

mod common;
use common::*;

const ROUNDS: usize = 5;
/// Set in the child process: the frame folder it runs florarch's per-frame work on.
const CHILD: &str = "FLORARCH_BENCH_MARKERS_CHILD";
const OURS_CSV: &str = "florarch_markers.csv";

fn frames(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut f: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("frame_")
                && p.extension().is_some_and(|e| e == "jpg" || e == "png")
        })
        .collect();
    f.sort();
    f
}

/// The child: florarch's per-frame work, one pass, the peer's JSON fields.
fn child(dir: &Path) {
    let mut out = std::io::BufWriter::new(std::fs::File::create(dir.join(OURS_CSV)).unwrap());
    writeln!(out, "frame,order,x_px,y_px,area").unwrap();
    let (mut decode_s, mut work_s) = (vec![], vec![]);
    let paths = frames(dir);
    for (f, p) in paths.iter().enumerate() {
        let t = Instant::now();
        let img = image::open(p).unwrap().to_rgb8();
        let t1 = Instant::now();
        let dots = detect(&img, &DetectOptions::default());
        let pts: Vec<(f64, f64)> = dots.iter().map(|d| (d.x_px, d.y_px)).collect();
        let polyline = order(&pts, Start::Top);
        let t2 = Instant::now();
        decode_s.push((t1 - t).as_secs_f64());
        work_s.push((t2 - t1).as_secs_f64());
        for (k, &i) in polyline.iter().enumerate() {
            let d = &dots[i];
            writeln!(out, "{f},{k},{:.4},{:.4},{}", d.x_px, d.y_px, d.area_px).unwrap();
        }
    }
    out.flush().unwrap();
    let mean_ms = |v: &[f64]| v.iter().sum::<f64>() * 1e3 / v.len() as f64;
    println!(
        "{}",
        serde_json::json!({"frames": paths.len(), "ms_per_frame": mean_ms(&work_s),
                           "decode_ms_per_frame": mean_ms(&decode_s)})
    );
}

/// One side's figures over the rounds.
#[derive(Default)]
struct Side {
    ms: Vec<f64>,
    decode_ms: Vec<f64>,
    rss_mib: Vec<f64>,
    score: serde_json::Value,
}

impl Side {
    fn run(&mut self, cmd: &mut Command) {
        let (_, rss, stdout) = timed(cmd);
        let j = last_json(&stdout);
        self.ms.push(j["ms_per_frame"].as_f64().unwrap());
        self.decode_ms
            .push(j["decode_ms_per_frame"].as_f64().unwrap());
        self.rss_mib.push(rss);
        if j.get("mean_err_px").is_some() {
            self.score = j;
        }
    }
}

fn show((m, lo, hi): (f64, f64, f64)) -> String {
    format!("{m:.2} ({lo:.2}–{hi:.2})")
}

fn score(py: &str, dir: &Path, csv: &Path) -> serde_json::Value {
    let o = Command::new(py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/score_markers.py"))
        .arg(dir)
        .arg(csv)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    last_json(&o.stdout)
}

/// The whole command, florarch alone: ms per frame, wall, commit included.
fn command_ms(dir: &Path, work: &Path) -> f64 {
    let bin = env!("CARGO_BIN_EXE_florarch");
    let archive = work.join("archive");
    let _ = std::fs::remove_dir_all(&archive);
    let init = Command::new(bin)
        .arg("init")
        .arg("--archive")
        .arg(&archive)
        .output()
        .unwrap();
    assert!(init.status.success());
    let t = Instant::now();
    let o = Command::new(bin)
        .arg("--archive")
        .arg(&archive)
        .args(["ingest", "markers"])
        .arg(dir)
        .args(["--sequence", "bench"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    t.elapsed().as_secs_f64() * 1e3 / frames(dir).len() as f64
}

fn main() {
    if let Ok(dir) = std::env::var(CHILD) {
        return child(Path::new(&dir));
    }
    let tools = tools();
    let py = python();
    let work = std::env::temp_dir().join("florarch-bench-markers");
    std::fs::create_dir_all(&work).unwrap();
    let me = std::env::current_exe().unwrap();
    let sets: [(&str, &[&str]); 2] = [
        ("720p JPEG, 24 markers", &["--frames", "20", "--seed", "0"]),
        (
            "1080p PNG, 40 markers",
            &[
                "--frames",
                "10",
                "--seed",
                "0",
                "--width",
                "1920",
                "--height",
                "1080",
                "--png",
                "--markers",
                "40",
            ],
        ),
    ];
    let mut json = vec![];
    println!(
        "markers: ms per frame, find dots + order them (decode apart), one cold pass per process,"
    );
    println!(
        "median (range) of {ROUNDS} alternated rounds; errors scored by benches/score_markers.py"
    );
    for (name, args) in sets {
        let dir = work.join(name.split(',').next().unwrap().replace(' ', "_"));
        if !dir.join("gt.csv").exists() {
            let o = Command::new(&py)
                .arg(tools.join("synth_markers.py"))
                .arg(&dir)
                .args(args)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let (mut ours, mut plain, mut weighted) =
            (Side::default(), Side::default(), Side::default());
        for round in 0..ROUNDS {
            let peer = |side: &mut Side, w: bool| {
                let mut c = Command::new(&py);
                c.arg(tools.join("peer_markers_opencv.py")).arg(&dir);
                if w {
                    c.arg("--weighted");
                }
                side.run(&mut c);
                let kept = dir.join(if w {
                    "opencv_weighted.csv"
                } else {
                    "opencv_plain.csv"
                });
                std::fs::rename(dir.join("opencv_markers.csv"), kept).unwrap();
            };
            let florarch = |side: &mut Side| side.run(Command::new(&me).env(CHILD, &dir));
            if round % 2 == 0 {
                florarch(&mut ours);
                peer(&mut plain, false);
                peer(&mut weighted, true);
            } else {
                peer(&mut weighted, true);
                peer(&mut plain, false);
                florarch(&mut ours);
            }
        }
        // One scorer for both sides; on the peer's CSVs it must agree with the peer's figures.
        for (side, csv) in [
            (&plain, "opencv_plain.csv"),
            (&weighted, "opencv_weighted.csv"),
        ] {
            let ours_of_peer = score(&py, &dir, &dir.join(csv));
            let peer_own = &side.score;
            assert!(
                (ours_of_peer["mean_err_px"].as_f64().unwrap()
                    - peer_own["mean_err_px"].as_f64().unwrap())
                .abs()
                    < 1e-3
                    && ours_of_peer["matched"] == peer_own["matched"]
                    && ours_of_peer["order_ok_frames"] == peer_own["order_ok_frames"],
                "score_markers.py disagrees with the peer on {csv}: {ours_of_peer} vs {peer_own}"
            );
        }
        ours.score = score(&py, &dir, &dir.join(OURS_CSV));
        let cmd = command_ms(&dir, &work);
        let (o, p, w) = (
            median_range(ours.ms.clone()),
            median_range(plain.ms.clone()),
            median_range(weighted.ms.clone()),
        );
        println!("  {name}");
        for (label, side, m) in [
            ("florarch", &ours, o),
            ("OpenCV", &plain, p),
            ("OpenCV weighted", &weighted, w),
        ] {
            let s = &side.score;
            println!(
                "    {label:<16} {:>22} ms  decode {:>6.2} ms  {:>4.0} MiB  matched {} missed {} FP {}  error mean {} p95 {} max {} px  ordered {}/{}",
                show(m),
                median_range(side.decode_ms.clone()).0,
                median_range(side.rss_mib.clone()).0,
                s["matched"], s["missed"], s["false_positives"], s["mean_err_px"], s["p95_err_px"], s["max_err_px"],
                s["order_ok_frames"], s["frames"],
            );
        }
        println!(
            "    florarch / OpenCV time: {:.2} (plain), {:.2} (weighted centroid); whole `ingest markers`: {cmd:.2} ms per frame",
            o.0 / p.0,
            o.0 / w.0
        );
        json.push(serde_json::json!({
            "set": name, "rounds": ROUNDS,
            "florarch_ms": o, "opencv_ms": p, "opencv_weighted_ms": w,
            "florarch_decode_ms": median_range(ours.decode_ms.clone()).0,
            "opencv_decode_ms": median_range(plain.decode_ms.clone()).0,
            "florarch_score": ours.score, "opencv_score": plain.score, "opencv_weighted_score": weighted.score,
            "florarch_command_ms_per_frame": cmd,
        }));
        BenchResult {
            bench: "markers",
            measure: &format!("marker detection and ordering per frame, {name}"),
            florarch: fig(o, "ms"),
            peer: Some(("OpenCV (peer_markers_opencv.py)", fig(p, "ms"))),
            ratio: Some(p.0 / o.0),
            // Issue 41: at most half of OpenCV's time (its speed at least twice).
            goal: Some("florarch's time ≤ 0.5× OpenCV's (ratio ≥ 2)"),
            met: Some(p.0 / o.0 >= 2.0),
            extra: serde_json::json!({"rounds": ROUNDS, "florarch_error_px": ours.score["mean_err_px"],
                "opencv_error_px": plain.score["mean_err_px"], "ingest_ms_per_frame": cmd}),
        }
        .record();
    }
    println!("{}", serde_json::Value::Array(json));
}
