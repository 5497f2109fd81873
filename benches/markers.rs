//! Marker-tracking benchmark (issue 5), side by side in one run: milliseconds per frame of
//! florarch's detection + ordering against ../shared/tools/peer_markers_opencv.py (OpenCV:
//! HSV threshold, open, connectedComponentsWithStats, greedy ordering) on the same frames, at
//! 720p (JPEG) and 1080p (PNG), made with ../shared/tools/synth_markers.py. Decoding is timed
//! apart, as the peer does; then the whole `florarch ingest markers` (frames in parallel,
//! archive commit included).
//!
//!     cargo bench --bench markers
//!
//! Needs the peers' venv (FLORARCH_PEERS_PYTHON, or ~/.cache/florarch-peers from setup-peers.sh).

use florarch::ingest::markers::detect::{detect, DetectOptions};
use florarch::ingest::markers::order::Start;
use florarch::ingest::markers::track::Tracker;
use std::process::Command;
use std::time::Instant;

mod common;
use common::*;

struct Ours {
    detect_ms: f64,
    decode_ms: f64,
    markers: usize,
}

fn ours(dir: &std::path::Path) -> Ours {
    let mut frames: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg" || e == "png"))
        .collect();
    frames.sort();
    let (mut detect_s, mut decode_s, mut markers) = (0.0, 0.0, 0);
    // Three passes, the best kept (the machine is shared): per frame, decode, then detect and
    // order (the tracker orders the first frame, then follows ids).
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let mut tracker = Tracker::new(Start::Top);
        let (mut d_s, mut dec_s, mut m) = (0.0, 0.0, 0);
        for f in &frames {
            let t = Instant::now();
            let img = image::open(f).unwrap().to_rgb8();
            dec_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let dots = detect(&img, &DetectOptions::default());
            let pts: Vec<(f64, f64)> = dots.iter().map(|d| (d.x_px, d.y_px)).collect();
            let tr = tracker.frame(&pts);
            d_s += t.elapsed().as_secs_f64();
            m += tr.ids.len();
        }
        if d_s < best {
            best = d_s;
            (detect_s, decode_s, markers) = (d_s, dec_s, m);
        }
    }
    let n = frames.len() as f64;
    Ours {
        detect_ms: detect_s * 1e3 / n,
        decode_ms: decode_s * 1e3 / n,
        markers,
    }
}

fn main() {
    let tools = shared().join("tools");
    let py = python();
    let work = std::env::temp_dir().join("florarch-bench-markers");
    std::fs::create_dir_all(&work).unwrap();
    let bin = env!("CARGO_BIN_EXE_florarch");
    let mut rows = vec![];
    for (name, args) in [
        (
            "720p JPEG, 24 markers",
            vec!["--frames", "20", "--seed", "0"],
        ),
        (
            "1080p PNG, 40 markers",
            vec![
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
    ] {
        let dir = work.join(name.split(',').next().unwrap().replace(' ', "_"));
        if !dir.join("gt.csv").exists() {
            let o = Command::new(&py)
                .arg(tools.join("synth_markers.py"))
                .arg(&dir)
                .args(&args)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let mut peer = vec![];
        for weighted in [false, true] {
            let mut c = Command::new(&py);
            c.arg(tools.join("peer_markers_opencv.py")).arg(&dir);
            if weighted {
                c.arg("--weighted");
            }
            let o = c.output().unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let j = last_json(&o.stdout);
            peer.push((
                j["ms_per_frame"].as_f64().unwrap(),
                j["decode_ms_per_frame"].as_f64().unwrap_or(f64::NAN),
                j["mean_err_px"]
                    .as_f64()
                    .or(j["mean_error_px"].as_f64())
                    .unwrap_or(f64::NAN),
            ));
        }
        let us = ours(&dir);
        // The whole command: frames decoded in parallel, rows committed.
        let archive = work.join("archive");
        let _ = std::fs::remove_dir_all(&archive);
        assert!(Command::new(bin)
            .arg("init")
            .arg("--archive")
            .arg(&archive)
            .output()
            .unwrap()
            .status
            .success());
        let t = Instant::now();
        let o = Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args(["ingest", "markers"])
            .arg(&dir)
            .args(["--sequence", "bench"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let frames = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "jpg" || x == "png")
            })
            .count();
        let command_ms = t.elapsed().as_secs_f64() * 1e3 / frames as f64;
        rows.push((name, us, peer, command_ms));
    }
    println!("marker tracking benchmark (ms per frame; detection + ordering, decode apart)");
    println!(
        "  {:<24} {:>16} {:>14} {:>16} {:>16} {:>18}",
        "",
        "florarch detect",
        "florarch dec",
        "OpenCV detect",
        "OpenCV weighted",
        "florarch command"
    );
    let mut json = vec![];
    for (name, us, peer, command_ms) in &rows {
        println!(
            "  {:<24} {:>16.2} {:>14.2} {:>16.2} {:>16.2} {:>18.2}",
            name, us.detect_ms, us.decode_ms, peer[0].0, peer[1].0, command_ms
        );
        println!(
            "  {:<24} ratio to OpenCV: {:.2} (plain), {:.2} (weighted); OpenCV decode {:.2} ms; {} markers tracked",
            "",
            us.detect_ms / peer[0].0,
            us.detect_ms / peer[1].0,
            peer[0].1,
            us.markers
        );
        json.push(serde_json::json!({
            "set": name, "florarch_detect_ms": us.detect_ms, "florarch_decode_ms": us.decode_ms,
            "opencv_ms": peer[0].0, "opencv_weighted_ms": peer[1].0, "opencv_decode_ms": peer[0].1,
            "florarch_command_ms_per_frame": command_ms,
        }));
    }
    println!("{}", serde_json::Value::Array(json));
}
