//! Point-cloud ingest over synthetic E57 files whose exact truth hash make_big_e57.py writes:
//! the points equal their truth, boxes prune row groups and return exactly the points inside,
//! a killed ingest leaves nothing behind, and truncated LAS/LAZ files are rejected alone.

use crate::common::*;
use crate::pointclouds::{
    box_pruning, e57, f64s, ingest_pc, ingest_small_groups, query_df, run_json, sha, status_of,
};
use polars::prelude::*;
use std::path::Path;

/// sha256 of rint(world * 1e4) (the archive's 0.1 mm) as little-endian int64, rows [x, y, z],
/// in the file's order (make_big_e57.py writes scans in order, each column by column).
fn truth_hash(df: &DataFrame) -> String {
    use sha2::{Digest, Sha256};
    let (x, y, z) = (f64s(df, "x"), f64s(df, "y"), f64s(df, "z"));
    let mut h = Sha256::new();
    for i in 0..x.len() {
        for v in [x[i], y[i], z[i]] {
            h.update(((v * 1e4).round_ties_even() as i64).to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

#[test]
fn synthetic_e57_matches_its_truth_and_boxes_prune_row_groups() {
    let (py, tools) = peers();
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let mut files = vec![];
    for (name, extra) in [("cart.e57", vec![]), ("sph.e57", vec!["--spherical"])] {
        let f = dir.path().join(name);
        let mut cmd = std::process::Command::new(&py);
        cmd.arg(tools.join("make_big_e57.py")).arg(&f);
        cmd.args(["--points", "300000", "--scans", "3", "--seed", "11"])
            .args(&extra);
        run_json(&mut cmd);
        files.push(f);
    }
    // Small row groups, so that a file of this size has enough of them to see pruning.
    ingest_small_groups(&a, "e57", &files, "synthetic", 4096);
    for f in &files {
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(f.with_extension("truth.json")).unwrap())
                .unwrap();
        let df = query_df(
            &a,
            &format!("SELECT x, y, z FROM points WHERE source_sha256 = '{}' ORDER BY scan_index, column_index, row_index", sha(f)),
        );
        assert_eq!(
            truth_hash(&df),
            truth["sha256_world_q4"].as_str().unwrap(),
            "{}",
            f.display()
        );
        let scans = query_df(&a, &format!("SELECT records, points, invalid FROM scans WHERE source_sha256 = '{}' ORDER BY scan_index", sha(f)));
        for (i, s) in truth["scans"].as_array().unwrap().iter().enumerate() {
            assert_eq!(f64s(&scans, "records")[i], s["records"].as_f64().unwrap());
            assert_eq!(f64s(&scans, "points")[i], s["valid"].as_f64().unwrap());
            assert_eq!(f64s(&scans, "invalid")[i], s["invalid"].as_f64().unwrap());
        }
    }
    // Boxes around points of scan 0 of the first file, each grown to hold ~1 % of the scan.
    let sha0 = sha(&files[0]);
    let scan_points = scalar(
        &a,
        &format!("SELECT count(*) FROM points WHERE source_sha256 = '{sha0}' AND scan_index = 0"),
        None,
    );
    let scan0 = query_df(&a, &format!("SELECT x, y, z, row_index, column_index FROM points WHERE source_sha256 = '{sha0}' AND scan_index = 0 ORDER BY column_index, row_index"));
    let (px, py_, pz) = (f64s(&scan0, "x"), f64s(&scan0, "y"), f64s(&scan0, "z"));
    let (rows, cols) = (f64s(&scan0, "row_index"), f64s(&scan0, "column_index"));
    let centres: Vec<usize> = (0..px.len())
        .filter(|&i| rows[i] as i64 % 37 == 5 && cols[i] as i64 % 101 == 7)
        .collect();
    let mut fractions = vec![];
    for &i in centres.iter().step_by((centres.len() / 8).max(1)).take(8) {
        let (cx, cy, cz) = (px[i], py_[i], pz[i]);
        let count_in = |h: f64| {
            (0..px.len())
                .filter(|&j| {
                    (px[j] - cx).abs() <= h && (py_[j] - cy).abs() <= h && (pz[j] - cz).abs() <= h
                })
                .count() as f64
        };
        let (mut lo, mut hi) = (0.0, 4.0);
        for _ in 0..16 {
            let mid = (lo + hi) / 2.0;
            if count_in(mid) < 0.01 * scan_points {
                lo = mid
            } else {
                hi = mid
            }
        }
        let h = hi;
        let held = count_in(h) / scan_points;
        assert!((0.008..0.02).contains(&held), "box holds {held}");
        let min = format!("{},{},{}", cx - h, cy - h, cz - h);
        let max = format!("{},{},{}", cx + h, cy + h, cz + h);
        let p = &box_pruning(&a, &min, &max, Some("synthetic"));
        let fraction = p["row_groups_needed"].as_f64().unwrap() / p["row_groups"].as_f64().unwrap();
        eprintln!(
            "box {i}: holds {:.2} % of scan 0, needs {} of {} row groups",
            held * 100.0,
            p["row_groups_needed"],
            p["row_groups"]
        );
        fractions.push(fraction);
    }
    // A box on the boundary of a large curve cell needs the groups on both sides: typical
    // boxes need under 10 %, none more than 20 %.
    assert!(fractions.len() >= 4);
    let mean = fractions.iter().sum::<f64>() / fractions.len() as f64;
    let mut sorted = fractions.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        mean < 0.10 && median < 0.10,
        "mean {mean}, median {median}: {fractions:?}"
    );
    assert!(sorted.iter().all(|f| *f < 0.20), "{fractions:?}");
}

#[test]
fn a_killed_point_cloud_ingest_leaves_nothing_and_the_next_run_completes() {
    let pump = e57("pye57/pumpAVisualReferenceImage.e57");
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let args = [
        "--archive",
        a.to_str().unwrap(),
        "ingest",
        "e57",
        pump.to_str().unwrap(),
        "--site",
        "lab",
        "--timestep",
        "1",
    ];
    // Small runs, so the kill lands while sorted runs are spilled to the scratch folder.
    let mut child = std::process::Command::new(bin())
        .args(args)
        .env("FLORARCH_ROW_GROUP_ROWS", "8192")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let scratch = a.join(".florarch-tmp");
    let start = std::time::Instant::now();
    while !scratch.exists() && start.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM points", None),
        0.0,
        "nothing committed"
    );
    let o = florarch(&a, &args[2..]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        !scratch.exists() || std::fs::read_dir(&scratch).unwrap().next().is_none(),
        "scratch cleaned"
    );
    assert_eq!(scalar(&a, "SELECT count(*) FROM points", None), 155_201.0);
    assert_eq!(scalar(&a, "SELECT count(*) FROM scans", None), 1.0);
    ok(&a, &["verify"], 0);
}

#[test]
fn truncated_las_and_laz_files_are_rejected_alone() {
    let las = data("pointclouds/las/pdal/simple.las");
    let laz = data("pointclouds/las/pdal/simple.laz");
    let good = data("pointclouds/las/pdal/100-points.las");
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let cut = |src: &Path, name: &str| {
        let bytes = std::fs::read(src).unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        p
    };
    let (cut_las, cut_laz) = (cut(&las, "cut.las"), cut(&laz, "cut.laz"));
    let (status, report) = ingest_pc(
        &a,
        "las",
        &[cut_las.clone(), good.clone(), cut_laz.clone()],
        &[],
    );
    assert_eq!(status, 1, "{report}");
    let err = status_of(&report, &cut_las)["error"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(
        err.contains("cut.las") && err.contains("truncated: the header declares 1065 points"),
        "{err}"
    );
    let err = status_of(&report, &cut_laz)["error"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(
        err.contains("cut.laz") && err.contains("truncated"),
        "{err}"
    );
    assert_eq!(status_of(&report, &good)["status"], "ingested");
    assert_eq!(scalar(&a, "SELECT count(*) FROM points", None), 100.0);
}

#[test]
fn box_returns_exactly_the_points_inside() {
    let pump = e57("pye57/pumpAVisualReferenceImage.e57");
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    ingest_small_groups(&a, "e57", &[pump.clone()], "pump", 8192);
    let b = query_df(&a, "SELECT min(x) AS x0, max(x) AS x1, min(y) AS y0, max(y) AS y1, min(z) AS z0, max(z) AS z1 FROM points");
    let v = |c: &str| f64s(&b, c)[0];
    // The lower-x quarter of the scan's extent, full in y and z.
    let x_cut = v("x0") + (v("x1") - v("x0")) / 4.0;
    let min = format!("{},{},{}", v("x0"), v("y0"), v("z0"));
    let max = format!("{},{},{}", x_cut, v("y1"), v("z1"));
    let want = scalar(
        &a,
        &format!("SELECT count(*) FROM points WHERE x <= {x_cut:?}"),
        None,
    );
    let out = ok(
        &a,
        &[
            "box", "--min", &min, "--max", &max, "--site", "pump", "--format", "json",
        ],
        0,
    );
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(rows.len() as f64, want);
    assert!(rows.iter().all(|r| r["x"].as_f64().unwrap() <= x_cut));
    let p = &box_pruning(&a, &min, &max, None);
    assert_eq!(p["rows"].as_f64().unwrap(), 155_201.0);
    let needed = p["row_groups_needed"].as_f64().unwrap() / p["row_groups"].as_f64().unwrap();
    // A quarter of the extent needs a fraction of the row groups, not all of them.
    assert!(needed < 0.6, "{p}");
    // Another site reads nothing.
    assert_eq!(
        box_pruning(&a, &min, &max, Some("elsewhere"))["row_groups"],
        0
    );
}
