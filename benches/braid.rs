//! Braid calibration benchmark (issue 19): `florarch calibrate braid` on a load test of 200
//! frames and 30 markers (tests/tools/synth_braid.py: an independent elastica, rendered and
//! ingested through `ingest markers`), as a process, 5 rounds; medians and ranges of the wall
//! time and of the fit alone, and the stiffness found against the true one. No public code
//! fits this model (the reference document asks for it), so there is no peer to run beside it.
//!
//!     cargo bench --bench braid
//!
//! The frames are made once into $FLORARCH_BRAID_BENCH_DIR (default
//! /tmp/florarch-bench-braid; seeded, reused when present). Needs the peers' venv.

use std::path::Path;
use std::process::Command;

mod common;
use common::*;

const ROUNDS: usize = 5;
const ARGS: [&str; 14] = [
    "--markers",
    "30",
    "--up",
    "150",
    "--down",
    "49",
    "--peak-alpha",
    "6",
    "--noise",
    "0.02",
    "--seed",
    "11",
    "--height",
    "720",
];

fn main() {
    let dir = std::path::PathBuf::from(
        std::env::var("FLORARCH_BRAID_BENCH_DIR").unwrap_or("/tmp/florarch-bench-braid".into()),
    );
    let frames = dir.join("frames");
    let stamp = frames.join("args.txt");
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(&ARGS.join(" ")) {
        let _ = std::fs::remove_dir_all(&dir);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/synth_braid.py");
        let t = std::time::Instant::now();
        let o = Command::new(python())
            .arg(&script)
            .arg(&frames)
            .args(ARGS)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::write(&stamp, ARGS.join(" ")).unwrap();
        eprintln!("frames made in {:.0} s", t.elapsed().as_secs_f64());
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(frames.join("meta.json")).unwrap()).unwrap();
    let bin = env!("CARGO_BIN_EXE_florarch");
    let archive = dir.join("archive");
    let _ = std::fs::remove_dir_all(&archive);
    let run = |args: &[&str]| {
        let o = Command::new(bin)
            .arg("--archive")
            .arg(&archive)
            .args(args)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        o.stdout
    };
    run(&["init"]);
    let (f, force) = (frames.display().to_string(), frames.join("force.csv"));
    let force = force.display().to_string();
    run(&[
        "ingest",
        "markers",
        &f,
        "--sequence",
        "bench",
        "--force-log",
        &force,
        "--fps",
        "5",
        "--start-offset",
        "0",
        "--mm-per-px",
        "0.5",
        "--start",
        "bottom",
    ]);
    let (mut wall, mut fit, mut rss, mut last) = (vec![], vec![], vec![], None);
    for _ in 0..ROUNDS {
        let mut cmd = Command::new(bin);
        cmd.arg("--archive").arg(&archive).args([
            "--json",
            "calibrate",
            "braid",
            "--sequence",
            "bench",
        ]);
        let (seconds, peak_mib, out) = timed(&mut cmd);
        let v = last_json(&out);
        wall.push(seconds);
        rss.push(peak_mib);
        fit.push(v["seconds"].as_f64().unwrap());
        last = Some(v);
    }
    let v = last.unwrap();
    let truth = meta["ei_n_mm2"].as_f64().unwrap();
    let ei = v["ei_n_mm2"].as_f64().unwrap();
    let (w, wlo, whi) = median_range(wall);
    let (s, slo, shi) = median_range(fit);
    let (m, _, _) = median_range(rss);
    println!(
        "braid calibration, {} frames ({} used) x {} markers, release, {ROUNDS} rounds:",
        meta["frames"], v["frames_used"], meta["markers"]
    );
    println!("  calibrate braid (process, archive read and commit): {w:.2} s ({wlo:.2}-{whi:.2}), peak RSS {m:.0} MiB");
    println!(
        "  the fit alone: {s:.2} s ({slo:.2}-{shi:.2}); goal under 2 s: {}",
        if s < 2.0 { "met" } else { "NOT met" }
    );
    // The goal is the fit's (issue 19); the process's wall, archive read and commit
    // included, goes beside it.
    BenchResult {
        bench: "braid",
        measure: "calibrate braid, 200 frames × 30 markers: the fit",
        florarch: fig((s, slo, shi), "s"),
        peer: None,
        ratio: None,
        goal: Some("< 2 s"),
        met: Some(s < 2.0),
        extra: serde_json::json!({"rounds": ROUNDS, "process_wall_s": fig((w, wlo, whi), "s"),
            "peak_rss_mib": m, "ei_error_percent": 100.0 * (ei / truth - 1.0)}),
    }
    .record();
    println!(
        "  EI {ei:.5e} against {truth:.5e} ({:+.3} %), set {:.4} against {}, rms {:.3} mm",
        100.0 * (ei / truth - 1.0),
        v["residual_fraction"].as_f64().unwrap_or(f64::NAN),
        meta["set"],
        v["rms_mm"].as_f64().unwrap()
    );
}
