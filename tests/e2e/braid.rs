//! The braid model end to end (issue 19): load tests rendered as frames from an elastica solved
//! independently in Python (tests/tools/synth_braid.py, scipy), through `ingest markers`, the
//! archive, `calibrate braid` and `render braid-fit`; settling histories through `calibrate
//! braid-settling`; bad load tests refused with nothing written.

use crate::common::*;
use std::path::{Path, PathBuf};

/// Runs the generator into `dir` with `args`; returns its meta.json.
pub fn synth(py: &str, tools: &Path, dir: &Path, args: &[&str]) -> serde_json::Value {
    let script = tools.join("synth_braid.py");
    let o = std::process::Command::new(py)
        .arg(&script)
        .arg(dir)
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap()
}

pub fn ingest_load_test(a: &Path, dir: &Path, sequence: &str) {
    let force = dir.join("force.csv").display().to_string();
    let d = dir.display().to_string();
    ok(
        a,
        &[
            "ingest",
            "markers",
            &d,
            "--sequence",
            sequence,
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
        ],
        0,
    );
}

fn json(a: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    serde_json::from_str(&ok(a, &all, 0)).unwrap()
}

fn distinct_ids(a: &Path, sequence: &str) -> f64 {
    scalar(
        a,
        &format!(
            "SELECT count(DISTINCT marker_id) FROM marker_points WHERE sequence = '{sequence}'"
        ),
        None,
    )
}

#[test]
fn stiffness_and_set_are_recovered_from_frames_of_an_independent_elastica() {
    let (py, tools) = peers();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir: PathBuf = t.path().join("load");
    let meta = synth(
        &py,
        &tools,
        &dir,
        &[
            "--noise", "0.02", "--up", "30", "--down", "15", "--set", "0.15", "--seed", "3",
        ],
    );
    ingest_load_test(&a, &dir, "load");
    assert_eq!(distinct_ids(&a, "load"), 16.0, "one id per marker");
    let v = json(&a, &["calibrate", "braid", "--sequence", "load"]);
    let ei = meta["ei_n_mm2"].as_f64().unwrap();
    let got = v["ei_n_mm2"].as_f64().unwrap();
    assert!((got / ei - 1.0).abs() < 0.01, "EI {got} against {ei}: {v}");
    let ci = v["ei_ci95_n_mm2"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() < got && got < ci[1].as_f64().unwrap());
    let set = v["residual_fraction"].as_f64().unwrap();
    assert!((set - 0.15).abs() < 0.01, "set {set}");
    // Frame 1's load (1.28 N / 30) is under --unloaded-n 0.05: 29 loading frames.
    assert_eq!(v["frames_used"], 44);
    assert_eq!(
        (v["loading_frames"].as_u64(), v["unloading_frames"].as_u64()),
        (Some(29), Some(15))
    );
    assert_eq!(v["archive_version_read"], 1);
    assert!(v["rms_mm"].as_f64().unwrap() < 1.0, "{v}");
    assert_eq!(v["frames"].as_array().unwrap().len(), 44);
    // One calibration_runs row naming the version it read.
    let rows = query_csv(
        &a,
        "SELECT model, objective, archive_version_read, fitness FROM calibration_runs",
        None,
    );
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert!(rows[1].starts_with("braid,load_test,1,"), "{rows:?}");
    // Text output: a line per frame with its rms, then the summary.
    let text = ok(
        &a,
        &["calibrate", "braid", "--sequence", "load", "--as-of", "1"],
        0,
    );
    assert_eq!(text.lines().filter(|l| l.starts_with("frame ")).count(), 44);
    assert!(
        text.contains("load: EI 1.9") || text.contains("load: EI 2.0"),
        "{text}"
    );
    assert!(text.contains("read archive version 1)"), "{text}");
    // Pictures: one per frame, and the loop.
    let out = t.path().join("fit");
    let o = out.display().to_string();
    ok(
        &a,
        &["render", "braid-fit", "--sequence", "load", "--out", &o],
        0,
    );
    let pngs = std::fs::read_dir(&out).unwrap().count();
    assert_eq!(pngs, 45, "every frame after the reference, frame 1 too");
    let loop_png = t.path().join("loop.png");
    let l = loop_png.display().to_string();
    ok(
        &a,
        &["render", "braid-fit", "--sequence", "load", "--out", &l],
        0,
    );
    let img = image::open(&loop_png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (900, 760));
    let coloured = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    assert!(coloured([210, 30, 40]) > 200, "loading drawn");
    assert!(coloured([230, 140, 20]) > 200, "unloading drawn");
}

#[test]
fn stiffness_is_recovered_at_bends_past_90_degrees_with_two_markers_hidden() {
    let (py, tools) = peers();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir: PathBuf = t.path().join("bend");
    let meta = synth(
        &py,
        &tools,
        &dir,
        &[
            "--markers",
            "12",
            "--peak-alpha",
            "8",
            "--pull-angle-deg",
            "25",
            "--hide",
            "4,8",
            "--noise",
            "0.02",
            "--up",
            "40",
            "--down",
            "20",
            "--seed",
            "5",
        ],
    );
    let bend = meta["tip_bend_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .fold(0.0, f64::max);
    assert!(bend > 90.0, "the tip turns past 90°: {bend}");
    ingest_load_test(&a, &dir, "bend");
    assert_eq!(
        distinct_ids(&a, "bend"),
        12.0,
        "ids kept through the hidden markers"
    );
    let v = json(
        &a,
        &[
            "calibrate",
            "braid",
            "--sequence",
            "bend",
            "--pull-angle-deg",
            "25",
        ],
    );
    let ei = meta["ei_n_mm2"].as_f64().unwrap();
    let got = v["ei_n_mm2"].as_f64().unwrap();
    assert!((got / ei - 1.0).abs() < 0.05, "EI {got} against {ei}");
    let loaded: Vec<u64> = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["force_n"].as_f64().unwrap() > 0.0)
        .map(|f| f["markers"].as_u64().unwrap())
        .collect();
    assert!(
        loaded.iter().all(|&m| m == 10),
        "hidden markers absent from the fit: {loaded:?}"
    );
}

#[test]
fn settling_histories_choose_the_creep_law_that_made_them() {
    let (py, tools) = peers();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    // Distinct seeds: identical first frames would be one source, ingested once.
    let cases = [
        ("burgers", "1"),
        ("burgers", "2"),
        ("power", "3"),
        ("power", "4"),
    ];
    // The four histories rendered side by side.
    std::thread::scope(|s| {
        for (law, seed) in cases {
            let dir = t.path().join(format!("{law}{seed}"));
            let (py, tools) = (&py, &tools);
            s.spawn(move || {
                let records = if seed == "1" || seed == "3" {
                    "16"
                } else {
                    "22"
                };
                synth(
                    py,
                    tools,
                    &dir,
                    &["--settle", law, "--records", records, "--seed", seed],
                );
            });
        }
    });
    for (law, seed) in cases {
        let name = format!("{law}{seed}");
        let dir = t.path().join(&name);
        let (d, times) = (dir.display().to_string(), dir.join("frame_times.csv"));
        let times = times.display().to_string();
        ok(
            &a,
            &[
                "ingest",
                "markers",
                &d,
                "--sequence",
                &name,
                "--frame-times",
                &times,
                "--mm-per-px",
                "0.5",
                "--start",
                "bottom",
            ],
            0,
        );
        let v = json(&a, &["calibrate", "braid-settling", "--sequence", &name]);
        assert_eq!(v["chosen"], law, "{name}: {v}");
        let fit = &v[law]["params"];
        let shape = if law == "burgers" {
            (fit[2][1].as_f64().unwrap(), 25.0) // tau_days
        } else {
            (fit[2][1].as_f64().unwrap(), 0.4) // n
        };
        assert!((shape.0 / shape.1 - 1.0).abs() < 0.1, "{name}: {v}");
        assert_eq!(v["records_skipped"], 0);
    }
    let n = scalar(
        &a,
        "SELECT count(*) FROM calibration_runs WHERE objective = 'settling'",
        None,
    );
    assert_eq!(n, 4.0);
}

#[test]
fn bad_load_tests_are_refused_saying_what_to_do_and_write_nothing() {
    let (py, tools) = peers();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    // Each sequence its own images: one image is one source, ingested once.
    let small = |seed: &str| -> (PathBuf, String) {
        let dir = t.path().join(format!("small{seed}"));
        let args = ["--markers", "8", "--up", "3", "--down", "1", "--seed", seed];
        synth(&py, &tools, &dir, &args);
        let f = dir.join("force.csv").display().to_string();
        (dir, f)
    };
    let two = t.path().join("two");
    synth(
        &py,
        &tools,
        &two,
        &["--markers", "2", "--up", "2", "--down", "0"],
    );
    // No scale, no force log, no unloaded frame, two markers.
    let (d, f) = small("1");
    let s = d.display().to_string();
    let no_scale = [
        "ingest",
        "markers",
        &s,
        "--sequence",
        "noscale",
        "--force-log",
        &f,
        "--fps",
        "5",
        "--start-offset",
        "0",
    ];
    ok(&a, &no_scale, 0);
    let (d, _) = small("2");
    let s = d.display().to_string();
    let no_load = [
        "ingest",
        "markers",
        &s,
        "--sequence",
        "noload",
        "--mm-per-px",
        "0.5",
    ];
    ok(&a, &no_load, 0);
    let (small, f) = small("3");
    let loaded = t.path().join("loaded");
    std::fs::create_dir_all(&loaded).unwrap();
    for k in 1..4 {
        let n = format!("frame_{k:03}.png");
        std::fs::copy(small.join(&n), loaded.join(&n)).unwrap();
    }
    let l = loaded.display().to_string();
    ok(
        &a,
        &[
            "ingest",
            "markers",
            &l,
            "--sequence",
            "loaded",
            "--force-log",
            &f,
            "--fps",
            "5",
            "--start-offset",
            "0",
            "--mm-per-px",
            "0.5",
        ],
        0,
    );
    ingest_load_test(&a, &two, "two");
    let good = t.path().join("good");
    synth(
        &py,
        &tools,
        &good,
        &["--markers", "8", "--up", "3", "--down", "1", "--seed", "4"],
    );
    ingest_load_test(&a, &good, "good");
    // The fixture's load test: six records half a second apart of a braid being stretched,
    // which no creep law fits.
    let stretch = fixture("loadtests/braid-a");
    let (sd, sf) = (
        stretch.display().to_string(),
        stretch.join("force.csv").display().to_string(),
    );
    let fixture_args = [
        "ingest",
        "markers",
        &sd,
        "--sequence",
        "stretch",
        "--force-log",
        &sf,
        "--fps",
        "2",
        "--start-offset",
        "0.5",
        "--mm-per-px",
        "0.25",
    ];
    ok(&a, &fixture_args, 0);
    let before = query_csv(&a, "SELECT count(*) FROM calibration_runs", None);
    let version = ok(&a, &["log"], 0);
    for (args, says) in [
        (vec!["--sequence", "noscale"], "--mm-per-px"),
        (vec!["--sequence", "noload"], "--force-log"),
        (vec!["--sequence", "loaded"], "no unloaded reference frame"),
        (vec!["--sequence", "two"], "at least 3"),
        (vec!["--sequence", "nosuch"], "no frames"),
        (
            vec!["--sequence", "good", "--attach-mm", "900"],
            "--attach-mm 900",
        ),
        (
            vec!["--sequence", "good", "--unloaded-n=-1"],
            "--unloaded-n",
        ),
        (vec!["--sequence", "good", "--regions", "0"], "--regions"),
        (
            vec!["--sequence", "good", "--unloaded-n", "100"],
            "no loaded frame",
        ),
    ] {
        let mut all = vec!["calibrate", "braid"];
        all.extend(args.iter());
        let o = florarch(&a, &all);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    let o = florarch(&a, &["calibrate", "braid-settling", "--sequence", "noload"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("--frame-times"), "{}", stderr(&o));
    // A fit that does not converge says so.
    let o = florarch(
        &a,
        &["calibrate", "braid-settling", "--sequence", "stretch"],
    );
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("did not converge"), "{}", stderr(&o));
    assert_eq!(
        query_csv(&a, "SELECT count(*) FROM calibration_runs", None),
        before
    );
    assert_eq!(ok(&a, &["log"], 0), version, "nothing committed");
}
