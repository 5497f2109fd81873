//! Nightly pipelines over every reader (issue 13), through the binary: scan timesteps (E57
//! and LAS, site and timestep from the path), a marker load test with its force log, a stem
//! sequence with its baseline in its folder, and a sensor log — first run against the
//! fixtures' ground truth, a no-op second run, a new timestep, new frames, corrupt inputs
//! among good ones, bad placeholders, a missing force log, and a run killed half-way.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

const PIPELINE: &str = r#"archive = "archive"
settle_seconds = 0

[[source]]
name = "scans"
reader = "e57"
glob = "scans/{site}/t{timestep}/*.e57"

[[source]]
name = "scans-las"
reader = "las"
glob = "scans/{site}/t{timestep}/*.las"

[[source]]
name = "load-tests"
reader = "markers"
glob = "loadtests/{sequence}/"
force_log = "force.csv"
fps = 2
start_offset_s = 0.5
mm_per_px = 0.25

[[source]]
name = "stems"
reader = "stems"
glob = "stems/{plant}/"
baseline = "background.png"

[[source]]
name = "garden"
reader = "sensors"
glob = "sensors/*.csv"
kind = "ultrasonic"
device = "pi"
"#;

/// A drop folder with the fixtures of every kind and the pipeline over it.
pub(super) fn drop_folder(root: &Path) -> PathBuf {
    let d = root.join("drop");
    for kind in ["scans", "loadtests", "stems"] {
        copy_dir(&fixture(kind), &d.join(kind));
    }
    std::fs::create_dir_all(d.join("sensors")).unwrap();
    std::fs::copy(
        fixture("sensors/hcsr04/garden_20161107.csv"),
        d.join("sensors/garden_20161107.csv"),
    )
    .unwrap();
    std::fs::write(d.join("nightly.toml"), PIPELINE).unwrap();
    d
}

/// The drop folder of [`drop_folder`] after a first, clean run, and its archive.
fn ingested_once(root: &Path) -> (PathBuf, PathBuf) {
    let drop = drop_folder(root);
    assert_eq!(code(&run(&drop, &[])), 0);
    let a = drop.join("archive");
    (drop, a)
}

pub(super) fn run(drop: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(bin())
        .arg("run")
        .arg(drop.join("nightly.toml"))
        .args(extra)
        .env_remove("FLORARCH_ARCHIVE")
        .env_remove("FLORARCH_TEST_PAUSE_AT")
        .output()
        .unwrap()
}

/// What the archive holds, table by table, in a comparable form.
pub(super) fn content_all(a: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for sql in [
        "SELECT site, timestep, count(*) AS n, sum(x) AS sx FROM points GROUP BY site, timestep ORDER BY site, timestep",
        "SELECT sequence, frame, marker_count, force_n, displacement_mm FROM marker_frames ORDER BY sequence, frame",
        "SELECT sequence, frame, marker_id, x_px FROM marker_points ORDER BY sequence, frame, marker_id",
        "SELECT plant, frame, count(*) AS n FROM stem_tracks GROUP BY plant, frame ORDER BY plant, frame",
        "SELECT count(*) AS n FROM sensor_readings",
        "SELECT path, status, format FROM sources ORDER BY path",
    ] {
        out.extend(query_csv(a, sql, None));
    }
    out
}

fn truth_scans() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("truth/scans.json")).unwrap()).unwrap()
}

#[test]
fn one_pipeline_over_every_reader_matches_the_truth_and_runs_again_as_a_no_op() {
    let t = tempfile::tempdir().unwrap();
    let drop = drop_folder(t.path());
    let a = drop.join("archive");
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 0, "{}\n{}", stdout(&o), stderr(&o));
    let r = report(&o);
    assert_eq!(r["archive_version"], 1);
    let st = statuses(&r);
    assert!(st.iter().all(|(_, s)| s == "ingested"), "{st:?}");
    // 4 scan files, force log + 6 frames, baseline + 4 frames, 1 sensor log.
    assert_eq!(st.len(), 4 + 7 + 5 + 1, "{st:?}");

    // Scans: per timestep the valid points and their world bounds and sums of the truth.
    let truth = truth_scans();
    let rows = query_csv(
        &a,
        "SELECT timestep, count(*), min(x), max(x), min(y), max(y), min(z), max(z), sum(x), sum(y), sum(z) \
         FROM points WHERE site = 'bonsai' GROUP BY timestep ORDER BY timestep",
        None,
    );
    assert_eq!(rows.len(), 5, "{rows:?}");
    for (k, line) in rows.iter().skip(1).enumerate() {
        let f: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let step = &truth["timesteps"][k];
        assert_eq!(f[0] as usize, k);
        assert_eq!(f[1] as u64, step["valid"].as_u64().unwrap(), "timestep {k}");
        for i in 0..3 {
            let near = |got: f64, want: &serde_json::Value, tol: f64| {
                let want = want.as_f64().unwrap();
                assert!((got - want).abs() <= tol, "timestep {k}: {got} vs {want}");
            };
            // Stored to the nearest 0.1 mm: each point at most half of it from the truth.
            let half =
                |m: &serde_json::Value| florarch::schema::metres::max_error_m(m.as_f64().unwrap());
            let (lo, hi) = (&step["world_min"][i], &step["world_max"][i]);
            near(f[2 + 2 * i], lo, half(lo));
            near(f[3 + 2 * i], hi, half(hi));
            near(
                f[8 + i],
                &step["world_sum"][i],
                half(hi).max(half(lo)) * f[1],
            );
        }
    }
    let scans = query_csv(
        &a,
        "SELECT timestep, count(*) FROM scans GROUP BY timestep ORDER BY timestep",
        None,
    );
    assert_eq!(scans[1..], ["0,2", "1,2", "2,2", "3,1"]);

    // Load test: every marker where the truth has it, each frame's load from the force log.
    let gt = std::fs::read_to_string(fixture("truth/loadtest_braid-a.csv")).unwrap();
    let got = query_csv(
        &a,
        "SELECT p.frame, p.\"order\", p.x_px, p.y_px, f.force_n, f.displacement_mm FROM marker_points p \
         JOIN marker_frames f ON p.sequence = f.sequence AND p.frame = f.frame \
         WHERE p.sequence = 'braid-a' ORDER BY p.frame, p.\"order\"",
        None,
    );
    let want: Vec<Vec<f64>> = gt
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(got.len() - 1, want.len(), "{got:?}");
    for (g, w) in got.iter().skip(1).zip(&want) {
        let g: Vec<f64> = g.split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!((g[0], g[1]), (w[0], w[1]), "frame and order");
        let err = ((g[2] - w[2]).powi(2) + (g[3] - w[3]).powi(2)).sqrt();
        assert!(err < 0.3, "frame {} marker {}: {err} px off", w[0], w[1]);
        assert_eq!((g[4], g[5]), (w[6], w[5]), "frame {}: load", w[0]);
    }

    // Stems: frames 0-3 by their names, the baseline beside them not counted; tips near truth.
    let tips = query_csv(
        &a,
        "SELECT frame, tip_x_px, tip_y_px FROM stem_frames WHERE plant = 'ivy' ORDER BY frame",
        None,
    );
    let truth_tips = std::fs::read_to_string(fixture("truth/stems_ivy.csv")).unwrap();
    assert_eq!(tips.len(), 5, "{tips:?}");
    for (g, w) in tips.iter().skip(1).zip(truth_tips.lines().skip(1)) {
        let g: Vec<f64> = g.split(',').map(|v| v.parse().unwrap()).collect();
        let w: Vec<f64> = w.split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(g[0], w[0]);
        let err = ((g[1] - w[1]).powi(2) + (g[2] - w[2]).powi(2)).sqrt();
        assert!(err < 2.5, "stem frame {}: tip {err} px off", w[0]);
    }
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM sensor_readings", None),
        480.0
    );

    // The summary names every part of the night.
    let s = ok(&a, &["summary"], 0);
    for want in [
        "points per scan timestep",
        "load-test frames",
        "plant stems per frame",
        "bonsai",
        "braid-a",
        "ivy",
    ] {
        assert!(s.contains(want), "{want}: {s}");
    }

    // A second run reads nothing: every file and frame unchanged, no archive version.
    let before = content_all(&a);
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    assert!(r["archive_version"].is_null(), "{r}");
    assert!(
        statuses(&r).iter().all(|(_, s)| s == "unchanged"),
        "{:?}",
        statuses(&r)
    );
    assert_eq!(content_all(&a), before);
}

/// Sequences whose frames are all archived are decided by stat alone only while their
/// companion files (force log, baseline) are archived as they are; otherwise their reader
/// decides, as before: a touched force log changes nothing, a deleted one is an error naming
/// it, and a touched frame is found a copy of itself.
#[test]
fn archived_sequences_report_as_their_reader_does_when_their_companions_change() {
    let t = tempfile::tempdir().unwrap();
    let (drop, a) = ingested_once(t.path());
    let seq = drop.join("loadtests/braid-a");
    let frames = |r: &serde_json::Value| -> Vec<(String, String)> {
        statuses(r)
            .into_iter()
            .filter(|(n, _)| n.starts_with("frame_"))
            .collect()
    };
    let marker_rows_before = marker_rows(&a);
    assert!(marker_rows_before.len() > 10, "{marker_rows_before:?}");

    // The force log rewritten with its own content (a new mtime): the reader reads it, and
    // every frame is still unchanged; nothing is committed.
    let force = std::fs::read(seq.join("force.csv")).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(seq.join("force.csv"), &force).unwrap();
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    assert!(r["archive_version"].is_null(), "{r}");
    let f = frames(&r);
    assert!(
        f.len() >= 10 && f.iter().all(|(_, s)| s == "unchanged"),
        "{f:?}"
    );

    // The force log deleted: the sequence's reader cannot open, and says so.
    std::fs::remove_file(seq.join("force.csv")).unwrap();
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let r = report(&o);
    let errors: Vec<&str> = r["sources"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["error"].as_str())
        .collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(
        errors[0].contains("loadtests/braid-a") && errors[0].contains("force.csv"),
        "{errors:?}"
    );
    std::fs::write(seq.join("force.csv"), &force).unwrap();

    // A frame touched (same content, new mtime): hashed and found in the archive, a copy of
    // itself, and unchanged from then on.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let frame = std::fs::read(seq.join("frame_000.png")).unwrap();
    std::fs::write(seq.join("frame_000.png"), &frame).unwrap();
    let r = report(&run(&drop, &["--json"]));
    let f = frames(&r);
    assert!(
        f.contains(&("frame_000.png".into(), "skipped".into())),
        "{f:?}"
    );
    let r = report(&run(&drop, &["--json"]));
    assert!(frames(&r).iter().all(|(_, s)| s == "unchanged"), "{r}");
    // The frames' rows are what they were: nothing read twice.
    assert_eq!(marker_rows(&a), marker_rows_before);
}

fn marker_rows(a: &Path) -> Vec<String> {
    let mut out = query_csv(
        a,
        "SELECT sequence, frame, force_n FROM marker_frames ORDER BY sequence, frame",
        None,
    );
    out.extend(query_csv(
        a,
        "SELECT plant, frame, count(*) AS n FROM stem_tracks GROUP BY plant, frame ORDER BY plant, frame",
        None,
    ));
    out
}

/// A copy of a PNG frame with one pixel changed: other content, still a good frame.
fn altered_frame(from: &Path, to: &Path) {
    let mut img = image::open(from).unwrap().to_rgb8();
    let p = img.get_pixel_mut(1, 1);
    p[0] = p[0].wrapping_add(3);
    img.save(to).unwrap();
}

#[test]
fn a_new_timestep_and_new_frames_are_ingested_alone_and_tracking_resumes() {
    let t = tempfile::tempdir().unwrap();
    let (drop, a) = ingested_once(t.path());
    // Timestep 4: the LAS of timestep 3 with another creation day (other content).
    let t4 = drop.join("scans/bonsai/t04");
    std::fs::create_dir_all(&t4).unwrap();
    let mut las = std::fs::read(drop.join("scans/bonsai/t03/bonsai_t03.las")).unwrap();
    las[90] = 2; // file creation day of year
    std::fs::write(t4.join("bonsai_t04.las"), las).unwrap();
    // Frame 6 of the load test: frame 5 with one pixel changed.
    let seq = drop.join("loadtests/braid-a");
    altered_frame(&seq.join("frame_005.png"), &seq.join("frame_006.png"));
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    let ingested: Vec<String> = statuses(&r)
        .into_iter()
        .filter(|(_, s)| s == "ingested")
        .map(|(n, _)| n)
        .collect();
    assert_eq!(ingested, ["bonsai_t04.las", "frame_006.png"]);
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM points WHERE timestep = 4", None),
        scalar(&a, "SELECT count(*) FROM points WHERE timestep = 3", None)
    );
    // Tracking resumed from the archived frame 5: each marker keeps its id.
    let ids = query_csv(
        &a,
        "SELECT a.marker_id, b.marker_id FROM marker_points a JOIN marker_points b \
         ON a.sequence = b.sequence AND a.\"order\" = b.\"order\" WHERE a.frame = 5 AND b.frame = 6 ORDER BY a.marker_id",
        None,
    );
    assert_eq!(ids.len(), 9, "{ids:?}");
    for l in &ids[1..] {
        let (x, y) = l.split_once(',').unwrap();
        assert_eq!(x, y, "{ids:?}");
    }
}

#[test]
fn a_corrupt_scan_and_a_corrupt_frame_are_rejected_alone_with_their_place() {
    let t = tempfile::tempdir().unwrap();
    let drop = drop_folder(t.path());
    let a = drop.join("archive");
    // Timestep 5: a truncated E57 file; frame 7 of the load test: a truncated PNG.
    let t5 = drop.join("scans/bonsai/t05");
    std::fs::create_dir_all(&t5).unwrap();
    let e57 = std::fs::read(drop.join("scans/bonsai/t00/bonsai_t00.e57")).unwrap();
    std::fs::write(t5.join("bonsai_t05.e57"), &e57[..e57.len() / 2]).unwrap();
    let seq = drop.join("loadtests/braid-a");
    let png = std::fs::read(seq.join("frame_005.png")).unwrap();
    std::fs::write(seq.join("frame_007.png"), &png[..png.len() / 3]).unwrap();
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let r = report(&o);
    let sources = r["sources"].as_array().unwrap();
    let by_name = |n: &str| {
        sources
            .iter()
            .find(|s| s["path"].as_str().unwrap().ends_with(n))
            .unwrap_or_else(|| panic!("{n} not in {r}"))
    };
    let bad_scan = by_name("bonsai_t05.e57");
    assert_eq!(bad_scan["status"], "rejected");
    assert!(
        bad_scan["error"]
            .as_str()
            .unwrap()
            .contains("bonsai_t05.e57"),
        "{bad_scan}"
    );
    let bad_frame = by_name("frame_007.png");
    assert_eq!(bad_frame["status"], "rejected");
    let e = bad_frame["error"].as_str().unwrap();
    assert!(e.contains("frame_007.png") && e.contains("frame 7"), "{e}");
    // Everything else is committed; the rejections are in quarantine with their reason.
    let st = statuses(&r);
    assert_eq!(
        st.iter().filter(|(_, s)| s == "ingested").count(),
        17,
        "{st:?}"
    );
    assert_eq!(scalar(&a, "SELECT count(*) FROM marker_frames", None), 6.0);
    assert_eq!(
        scalar(&a, "SELECT count(DISTINCT timestep) FROM points", None),
        4.0
    );
    let q = query_csv(
        &a,
        "SELECT table_name, locator, reason FROM quarantine ORDER BY table_name",
        None,
    );
    assert_eq!(q.len(), 3, "{q:?}");
    assert!(
        q[1].starts_with("marker_frames,frame 7,frame rejected"),
        "{q:?}"
    );
    assert!(q[2].starts_with("points,"), "{q:?}");
}

#[test]
fn bad_placeholders_and_a_missing_force_log_name_their_path_and_the_rest_proceeds() {
    let t = tempfile::tempdir().unwrap();
    let drop = drop_folder(t.path());
    let a = drop.join("archive");
    // A timestep folder whose name is not a number, and a sequence without its force log.
    let odd = drop.join("scans/bonsai/t1x");
    std::fs::create_dir_all(&odd).unwrap();
    std::fs::copy(
        drop.join("scans/bonsai/t00/bonsai_t00.e57"),
        odd.join("x.e57"),
    )
    .unwrap();
    let seq = drop.join("loadtests/braid-b");
    std::fs::create_dir_all(&seq).unwrap();
    altered_frame(
        &drop.join("loadtests/braid-a/frame_000.png"),
        &seq.join("frame_000.png"),
    );
    let o = run(&drop, &["--json"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let r = report(&o);
    let errors: Vec<&str> = r["sources"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["status"] == "rejected")
        .map(|s| s["error"].as_str().unwrap())
        .collect();
    assert_eq!(errors.len(), 2, "{errors:?}");
    assert!(
        errors
            .iter()
            .any(|e| e.contains("t1x/x.e57") && e.contains("{timestep} is '1x'")),
        "{errors:?}"
    );
    assert!(
        errors
            .iter()
            .any(|e| e.contains("loadtests/braid-b") && e.contains("force.csv")),
        "{errors:?}"
    );
    assert_eq!(
        scalar(&a, "SELECT count(DISTINCT timestep) FROM points", None),
        4.0
    );
    assert_eq!(scalar(&a, "SELECT count(*) FROM marker_frames", None), 6.0);
}

#[test]
fn pipeline_files_for_every_reader_are_checked_before_anything_runs() {
    let t = tempfile::tempdir().unwrap();
    let drop = drop_folder(t.path());
    let cases = [
        // (change, line, message part)
        (
            (
                "glob = \"loadtests/{sequence}/\"",
                "glob = \"loadtests/{sequence}\"",
            ),
            17,
            "end the glob with '/'",
        ),
        (
            (
                "baseline = \"background.png\"",
                "baseline = \"background.png\"\nfps = 3",
            ),
            28,
            "does not take 'fps'",
        ),
        (
            (
                "glob = \"scans/{site}/t{timestep}/*.e57\"",
                "glob = \"scans/bonsai/t{timestep}/*.e57\"",
            ),
            4,
            "needs site",
        ),
        (
            ("glob = \"stems/{plant}/\"", "glob = \"stems/{plnt}/\""),
            26,
            "placeholder {plnt}",
        ),
        (
            ("reader = \"las\"", "reader = \"ply\""),
            11,
            "available: sensors, e57, las, markers, stems",
        ),
    ];
    for ((from, to), line, part) in cases {
        let text = PIPELINE.replace(from, to);
        assert_ne!(text, PIPELINE, "{from}");
        std::fs::write(drop.join("nightly.toml"), text).unwrap();
        let o = run(&drop, &[]);
        assert_eq!(code(&o), 2, "{to}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(&format!("nightly.toml:{line}:")) && e.contains(part),
            "{to}: {e}"
        );
        assert!(
            !drop.join("archive").exists(),
            "{to}: an archive was created"
        );
    }
}

#[test]
fn a_run_over_scans_killed_half_way_is_invisible_and_the_next_run_repairs() {
    let t = tempfile::tempdir().unwrap();
    // The reference: the same drop run without interruption.
    let reference = drop_folder(&t.path().join("ref"));
    assert_eq!(code(&run(&reference, &[])), 0);
    let want = content_all(&reference.join("archive"))
        .into_iter()
        .map(|l| l.replace(&reference.display().to_string(), "DROP"))
        .collect::<Vec<_>>();
    for point in [
        "after-commit:points",
        "after-commit:marker_points",
        "before-log",
    ] {
        let root = t.path().join(point.replace(':', "-"));
        let drop = drop_folder(&root);
        let a = drop.join("archive");
        ok(&a, &["init"], 0);
        let pipeline = drop.join("nightly.toml");
        killed_at(
            &["run".as_ref(), pipeline.as_os_str()],
            point,
            &root.join("paused"),
        );
        assert_eq!(
            scalar(&a, "SELECT count(*) FROM points", None),
            0.0,
            "killed at {point}"
        );
        assert_eq!(
            scalar(&a, "SELECT count(*) FROM sources", None),
            0.0,
            "killed at {point}"
        );
        ok(&a, &["verify"], 0);
        let o = run(&drop, &[]);
        assert_eq!(code(&o), 0, "killed at {point}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("repaired"),
            "killed at {point}: {}",
            stderr(&o)
        );
        let got: Vec<String> = content_all(&a)
            .into_iter()
            .map(|l| l.replace(&drop.display().to_string(), "DROP"))
            .collect();
        assert_same(&got, &want, &format!("killed at {point}"));
        ok(&a, &["verify"], 0);
    }
}
