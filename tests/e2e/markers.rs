//! Red-marker sequences (issue 5): the sequence of seed 0 and others made with
//! tests/tools/synth_markers.py (distractors, flicker, a fold), compared with their exact ground truth (gt.csv); bad frames;
//! re-ingest and a growing sequence; the track pictures.

use crate::common::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// gt.csv: (frame, marker id, x, y, visible).
fn ground_truth(dir: &Path) -> Vec<(i32, i32, f64, f64, bool)> {
    std::fs::read_to_string(dir.join("gt.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
                f[4] == "1",
            )
        })
        .collect()
}

/// marker_points of a sequence: (frame, marker id, order, x, y).
fn found(archive: &Path, sequence: &str) -> Vec<(i32, i32, i32, f64, f64)> {
    query_csv(
        archive,
        &format!(
            "SELECT frame, marker_id, \"order\", x_px, y_px FROM marker_points \
             WHERE sequence = '{sequence}' ORDER BY frame, \"order\""
        ),
        None,
    )
    .iter()
    .skip(1)
    .map(|l| {
        let f: Vec<&str> = l.split(',').collect();
        (
            f[0].parse().unwrap(),
            f[1].parse().unwrap(),
            f[2].parse().unwrap(),
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
        )
    })
    .collect()
}

/// What a sequence's markers score against its ground truth.
#[derive(Debug)]
struct Score {
    matched: usize,
    missed: usize,
    false_positives: usize,
    mean_error_px: f64,
    /// Frames whose markers, in polyline order, are the ground truth's in order.
    frames_in_order: usize,
    frames: usize,
    /// Our ids map to one ground-truth id each, the same in every frame.
    ids_stable: bool,
}

fn score(gt: &[(i32, i32, f64, f64, bool)], ours: &[(i32, i32, i32, f64, f64)]) -> Score {
    let d = |a: (f64, f64), b: (f64, f64)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    let frames: Vec<i32> = {
        let mut f: Vec<i32> = gt.iter().map(|g| g.0).collect();
        f.dedup();
        f
    };
    let (mut matched, mut missed, mut fp, mut err) = (0, 0, 0, 0.0);
    let mut in_order = 0;
    let mut id_map: HashMap<i32, i32> = HashMap::new();
    let mut ids_stable = true;
    for &f in &frames {
        let g: Vec<_> = gt.iter().filter(|g| g.0 == f).collect();
        let o: Vec<_> = ours.iter().filter(|o| o.0 == f).collect();
        let mut gt_ids_in_order = vec![];
        for m in &o {
            // The nearest ground-truth marker, hidden ones included (a detection of a half
            // hidden dot is not a false positive).
            let (best, e) = g
                .iter()
                .map(|g| (g, d((m.3, m.4), (g.2, g.3))))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            if e > 3.0 {
                fp += 1;
                continue;
            }
            if best.4 {
                matched += 1;
                err += e;
            }
            gt_ids_in_order.push(best.1);
            if *id_map.entry(m.1).or_insert(best.1) != best.1 {
                ids_stable = false;
            }
        }
        missed += g
            .iter()
            .filter(|g| g.4 && !o.iter().any(|m| d((m.3, m.4), (g.2, g.3)) <= 3.0))
            .count();
        if gt_ids_in_order.windows(2).all(|w| w[0] < w[1]) {
            in_order += 1;
        }
    }
    let mut targets: Vec<i32> = id_map.values().copied().collect();
    targets.sort();
    let n = targets.len();
    targets.dedup();
    ids_stable &= targets.len() == n;
    Score {
        matched,
        missed,
        false_positives: fp,
        mean_error_px: err / matched.max(1) as f64,
        frames_in_order: in_order,
        frames: frames.len(),
        ids_stable,
    }
}

/// The force log's reading at or before `t` (within 0.05 s), computed here independently.
fn force_at(force_csv: &Path, t: f64) -> Option<(f64, f64)> {
    let text = std::fs::read_to_string(force_csv).unwrap();
    let mut best = None;
    for l in text.lines().skip(1) {
        let f: Vec<f64> = l.split(',').map(|c| c.parse().unwrap()).collect();
        if f[0] <= t + 1e-9 && t - f[0] <= 0.05 {
            best = Some((f[2], f[1]));
        }
    }
    best
}

fn ingest_sequence(
    archive: &Path,
    dir: &Path,
    sequence: &str,
    extra: &[&str],
    want: i32,
) -> String {
    let d = dir.display().to_string();
    let mut args = vec!["ingest", "markers", &d, "--sequence", sequence];
    args.extend(extra);
    ok(archive, &args, want)
}

fn assert_goals(name: &str, s: &Score) {
    assert_eq!(s.missed, 0, "{name}: every visible marker found: {s:?}");
    assert!(s.matched > 0, "{name}: markers matched: {s:?}");
    assert_eq!(s.false_positives, 0, "{name}: no distractor taken: {s:?}");
    assert!(s.mean_error_px <= 0.2, "{name}: mean centroid error {s:?}");
    assert_eq!(
        s.frames_in_order, s.frames,
        "{name}: order along the braid: {s:?}"
    );
    assert!(
        s.ids_stable,
        "{name}: ids stable through the sequence: {s:?}"
    );
}

#[test]
fn synthetic_sequences_meet_the_accuracy_goals() {
    let (py, tools) = peers();
    let tool = tools.join("synth_markers.py");
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let cases: [(&str, &[&str]); 6] = [
        ("distractors", &["--seed", "4", "--distractors", "12"]),
        ("flicker", &["--seed", "3", "--flicker", "--frames", "14"]),
        ("fold", &["--seed", "2", "--fold"]),
        // A hairpin with both ends at the top, the other arm's end as near the first dot as
        // the next dot is (issue 19); dots half under the occluder from frame 6.
        (
            "fold-ends-up-0",
            &["--seed", "0", "--fold", "--markers", "20"],
        ),
        (
            "fold-ends-up-2",
            &["--seed", "2", "--fold", "--markers", "20"],
        ),
        (
            "all",
            &["--seed", "1", "--distractors", "12", "--flicker", "--fold"],
        ),
    ];
    for (name, args) in cases {
        let dir: PathBuf = t.path().join(name);
        let o = std::process::Command::new(&py)
            .arg(&tool)
            .arg(&dir)
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let force = dir.join("force.csv").display().to_string();
        ingest_sequence(
            &a,
            &dir,
            name,
            &[
                "--force-log",
                &force,
                "--fps",
                "5",
                "--start-offset",
                "2.37",
            ],
            0,
        );
        let s = score(&ground_truth(&dir), &found(&a, name));
        eprintln!("{name}: {s:?}");
        assert_goals(name, &s);
        // The load of each frame: the force log's reading at its time.
        let rows = query_csv(
            &a,
            &format!("SELECT frame, ts_s, force_n, displacement_mm, quality FROM marker_frames WHERE sequence = '{name}' ORDER BY frame"),
            None,
        );
        for l in rows.iter().skip(1) {
            let f: Vec<&str> = l.split(',').collect();
            let (frame, ts): (i32, f64) = (f[0].parse().unwrap(), f[1].parse().unwrap());
            assert!((ts - (2.37 + frame as f64 / 5.0)).abs() < 1e-9);
            let (force_n, disp) = force_at(&dir.join("force.csv"), ts).unwrap();
            assert_eq!(
                f[2].parse::<f64>().unwrap(),
                force_n,
                "{name} frame {frame}"
            );
            assert_eq!(f[3].parse::<f64>().unwrap(), disp, "{name} frame {frame}");
            assert_eq!(f[4], "0");
        }
    }
}

/// The first `n` frames of the shared sequence copied into `dir`.
fn copy_frames(src: &Path, dir: &Path, frames: std::ops::Range<usize>) {
    std::fs::create_dir_all(dir).unwrap();
    for k in frames {
        let name = format!("frame_{k:03}.jpg");
        std::fs::copy(src.join(&name), dir.join(&name)).unwrap();
    }
}

#[test]
fn a_growing_sequence_keeps_its_ids_and_a_rerun_is_a_no_op() {
    let src = synth_markers_seed0();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir = t.path().join("frames");
    copy_frames(&src, &dir, 0..6);
    ingest_sequence(&a, &dir, "s0", &[], 0);
    copy_frames(&src, &dir, 6..10);
    let out = ingest_sequence(&a, &dir, "s0", &["--mm-per-px", "0.5"], 0);
    assert_eq!(out.matches("already in the archive").count(), 6, "{out}");
    assert_eq!(out.matches(": ingested,").count(), 4, "{out}");
    let s = score(&ground_truth(&src), &found(&a, "s0"));
    eprintln!("synth-seed0: {s:?}");
    assert_goals("synth-seed0", &s);
    let out = ingest_sequence(&a, &dir, "s0", &[], 0);
    assert!(
        out.contains("nothing new; the archive is unchanged"),
        "{out}"
    );
    // Without a force log or frame times: no load, and the flag says why.
    let q = query_csv(&a, "SELECT DISTINCT quality FROM marker_frames", None);
    assert_eq!(q[1..], ["1".to_string()]);
    // Scale: x_mm = x_px x 0.5 where it was given (the frames of the second run).
    let mm = scalar(
        &a,
        "SELECT max(abs(x_mm - 0.5 * x_px)) FROM marker_points WHERE frame >= 6",
        None,
    );
    assert!(mm < 1e-9);
    // The track pictures: one per frame, the frame's size.
    let pics = t.path().join("pics");
    let p = pics.display().to_string();
    ok(
        &a,
        &["render", "tracks", "--sequence", "s0", "--out", &p],
        0,
    );
    let mut drawn: Vec<PathBuf> = std::fs::read_dir(&pics)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    drawn.sort();
    assert_eq!(drawn.len(), 10);
    let img = image::open(&drawn[0]).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1280, 720));
    // The polyline is drawn in green where the frame had none.
    let green = img.pixels().filter(|p| p.0 == [40, 230, 60]).count();
    assert!(green > 500, "{green} green pixels");
}

#[test]
fn bad_frames_are_quarantined_and_the_rest_proceeds() {
    let src = synth_markers_seed0();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir = t.path().join("frames");
    copy_frames(&src, &dir, 0..5);
    // Frame 2 cut in half, frame 3 not an image, frame 5 another size.
    let f2 = dir.join("frame_002.jpg");
    let bytes = std::fs::read(&f2).unwrap();
    std::fs::write(&f2, &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(dir.join("frame_003.jpg"), b"not a jpeg").unwrap();
    image::RgbImage::new(640, 360)
        .save(dir.join("frame_005.png"))
        .unwrap();
    // A force log that ends before the frames' times: no load, flagged.
    let force = t.path().join("force.csv");
    std::fs::write(
        &force,
        "time_s,displacement_mm,force_N\n0.00,0.0,0.0\n0.02,0.01,0.5\n",
    )
    .unwrap();
    let fl = force.display().to_string();
    let out = ingest_sequence(
        &a,
        &dir,
        "bad",
        &["--force-log", &fl, "--fps", "5", "--start-offset", "10"],
        1,
    );
    for (frame, what) in [(2, "frame 2"), (3, "frame 3"), (5, "frame 5")] {
        let line = out
            .lines()
            .find(|l| l.contains(&format!("frame_{frame:03}")))
            .unwrap_or_else(|| panic!("no line for frame {frame}: {out}"));
        assert!(line.contains("rejected") && line.contains(what), "{line}");
    }
    assert!(
        out.contains("640x360 px, the sequence's frames 1280x720 px"),
        "{out}"
    );
    let q = query_csv(
        &a,
        "SELECT locator, reason FROM quarantine ORDER BY locator",
        None,
    );
    assert_eq!(q.len(), 4, "{q:?}");
    assert!(
        q[1].starts_with("frame 2,") && q[3].starts_with("frame 5,"),
        "{q:?}"
    );
    let frames = query_csv(
        &a,
        "SELECT frame, force_n, quality FROM marker_frames ORDER BY frame",
        None,
    );
    assert_eq!(
        frames[1..],
        ["0,,2".to_string(), "1,,2".into(), "4,,2".into()]
    );
    // The good frames' markers are all there.
    let n = scalar(&a, "SELECT count(*) FROM marker_points", None);
    let want = ground_truth(&src)
        .iter()
        .filter(|g| [0, 1, 4].contains(&g.0) && g.4)
        .count();
    assert_eq!(n as usize, want);
}

/// Issue 19's case: a load test of 16 frames at 2 frames per second over a 0–2 N ramp, the tip
/// moving up to most of the 40 px dot spacing between frames from a standing start
/// (tests/tools/synth_braid.py: a braid bending as an elastica). Every dot keeps the id of its
/// marker, in order along the braid.
#[test]
fn ids_follow_the_braid_when_a_ramp_moves_the_tip_most_of_a_spacing_a_frame() {
    let (py, tools) = peers();
    let t = tempfile::tempdir().unwrap();
    let a = init(t.path());
    let dir = t.path().join("ramp");
    let script = tools.join("synth_braid.py");
    let args = [
        "--markers",
        "16",
        "--length-mm",
        "300",
        "--ei",
        "70588",
        "--peak-alpha",
        "2.55",
        "--up",
        "15",
        "--down",
        "0",
        "--fps",
        "2",
        "--width",
        "720",
        "--height",
        "720",
    ];
    let o = std::process::Command::new(&py)
        .arg(&script)
        .arg(&dir)
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // gt.csv: frame, marker_id, x_px, y_px, x_mm, y_mm, drawn.
    let gt: Vec<(i32, i32, f64, f64)> = std::fs::read_to_string(dir.join("gt.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    let at = |f: i32, m: i32| {
        gt.iter()
            .find(|g| g.0 == f && g.1 == m)
            .map(|g| (g.2, g.3))
            .unwrap()
    };
    let step = |f: i32| {
        let (p, q) = (at(f - 1, 15), at(f, 15));
        (p.0 - q.0).hypot(p.1 - q.1)
    };
    let spacing = 300.0 / 15.0 / 0.5;
    let fastest = (1..16).map(step).fold(0.0, f64::max);
    assert!(
        fastest > 0.8 * spacing && fastest < spacing,
        "the tip's largest step {fastest:.1} px"
    );
    assert!(
        step(1) > 0.5 * spacing,
        "from a standing start: {:.1} px",
        step(1)
    );
    let force = dir.join("force.csv").display().to_string();
    ingest_sequence(
        &a,
        &dir,
        "ramp",
        &[
            "--force-log",
            &force,
            "--fps",
            "2",
            "--start-offset",
            "0",
            "--start",
            "bottom",
        ],
        0,
    );
    let ours = found(&a, "ramp");
    assert_eq!(ours.len(), 16 * 16, "every dot found");
    for (frame, id, order, x, y) in ours {
        let (gx, gy) = at(frame, id);
        assert!(
            (gx - x).hypot(gy - y) < 1.0,
            "frame {frame}: id {id} is the marker it names"
        );
        assert_eq!(order, id, "frame {frame}: order along the braid");
    }
    let loads = query_csv(
        &a,
        "SELECT max(force_n) FROM marker_frames WHERE sequence = 'ramp'",
        None,
    );
    assert!(
        (loads[1].parse::<f64>().unwrap() - 2.0).abs() < 1e-3,
        "a 0–2 N ramp: {loads:?}"
    );
}
