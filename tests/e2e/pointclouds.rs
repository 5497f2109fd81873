//! Point-cloud ingest over ../shared/data/pointclouds (every manifest file with its expected
//! outcome), against pye57 (through ../shared/tools/peer_e57_to_parquet.py) and laspy
//! (tests/reference/las_to_parquet.py), and over synthetic E57 files whose exact truth hash
//! make_big_e57.py writes. The reference comparisons need FLORARCH_PEERS_PYTHON (CI sets it).

use crate::common::*;
use polars::prelude::*;
use std::path::{Path, PathBuf};

fn e57(rel: &str) -> Option<PathBuf> {
    shared(&format!("data/pointclouds/e57/{rel}"))
}

fn run_json(cmd: &mut std::process::Command) -> serde_json::Value {
    let out = cmd.output().expect("runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.lines().last().expect("a JSON line")).expect("JSON")
}

fn ingest_pc(
    archive: &Path,
    format: &str,
    files: &[PathBuf],
    extra: &[&str],
) -> (i32, serde_json::Value) {
    let mut args: Vec<String> = vec!["--json".into(), "ingest".into(), format.into()];
    args.extend(files.iter().map(|f| f.display().to_string()));
    args.extend(["--site", "lab", "--timestep", "3"].map(String::from));
    args.extend(extra.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = florarch(archive, &refs);
    let report = serde_json::from_str(stdout(&o).trim())
        .unwrap_or_else(|e| panic!("{e}: stdout {} stderr {}", stdout(&o), stderr(&o)));
    (code(&o), report)
}

fn status_of<'a>(report: &'a serde_json::Value, file: &Path) -> &'a serde_json::Value {
    let name = florarch::util::normalize_path(file).display().to_string();
    report["sources"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["path"] == name.as_str())
        .unwrap_or_else(|| panic!("{name} not in report {report}"))
}

/// A query result read back through Parquet.
fn query_df(archive: &Path, sql: &str) -> DataFrame {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q.parquet");
    ok(
        archive,
        &[
            "query",
            sql,
            "--format",
            "parquet",
            "--out",
            out.to_str().unwrap(),
        ],
        0,
    );
    ParquetReader::new(std::fs::File::open(&out).unwrap())
        .finish()
        .unwrap()
}

fn sha(p: &Path) -> String {
    florarch::util::sha256_file(p).unwrap().0
}

/// Ingests point-cloud files with row groups of `rows` (small files then have enough of
/// them to see pruning); asserts success.
fn ingest_small_groups(archive: &Path, format: &str, files: &[PathBuf], site: &str, rows: usize) {
    let o = std::process::Command::new(bin())
        .arg("--archive")
        .arg(archive)
        .args(["ingest", format])
        .args(files)
        .args(["--site", site, "--timestep", "1"])
        .env("FLORARCH_ROW_GROUP_ROWS", rows.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

/// `florarch --json box ... --stats-only`: the `pruning` figures of a box.
fn box_pruning(archive: &Path, min: &str, max: &str, site: Option<&str>) -> serde_json::Value {
    let mut args = vec!["--json", "box", "--min", min, "--max", max, "--stats-only"];
    if let Some(site) = site {
        args.extend(["--site", site, "--timestep", "1"]);
    }
    let v: serde_json::Value = serde_json::from_str(ok(archive, &args, 0).trim()).unwrap();
    v["pruning"].clone()
}

fn f64s(df: &DataFrame, c: &str) -> Vec<f64> {
    df.column(c)
        .unwrap()
        .cast(&DataType::Float64)
        .unwrap()
        .f64()
        .unwrap()
        .into_no_null_iter()
        .collect()
}

/// Per scan (records, points, direction_only, invalid) as the manifest describes each file
/// (counts the manifest leaves open as pye57 reads them).
type Scans = &'static [(i64, i64, i64, i64)];

const MANIFEST: &[(&str, Scans, &str)] = &[
    ("cry-inc-e57/bunnyDouble.e57", &[(30571, 30571, 0, 0)], ""),
    ("cry-inc-e57/bunnyFloat.e57", &[(30571, 30571, 0, 0)], ""),
    ("cry-inc-e57/bunnyInt19.e57", &[(30571, 30571, 0, 0)], ""),
    ("cry-inc-e57/bunnyInt21.e57", &[(30571, 30571, 0, 0)], ""),
    ("cry-inc-e57/bunnyInt24.e57", &[(30571, 30571, 0, 0)], ""),
    ("cry-inc-e57/bunnyInt32.e57", &[(30571, 30571, 0, 0)], ""),
    (
        "cry-inc-e57/cartesian_invalid_state_single.e57",
        &[(3, 1, 1, 1)],
        "",
    ),
    ("cry-inc-e57/empty.e57", &[], ""),
    ("cry-inc-e57/empty_pc.e57", &[(0, 0, 0, 0)], ""),
    (
        "cry-inc-e57/tinyCartesianFloatRgb.e57",
        &[(2090, 2090, 0, 0)],
        "",
    ),
    ("cry-inc-e57/tiny_pc_and_images.e57", &[(2, 2, 0, 0)], ""),
    ("cry-inc-e57/tiny_spherical.e57", &[(360, 180, 180, 0)], ""),
    (
        "cry-inc-e57/tiny_pc_with_extension.e57",
        &[(1, 1, 0, 0)],
        "normal",
    ),
    ("cry-inc-e57/las2e57_no_images_tag.e57", &[], ""),
    ("cry-inc-e57/no_ext_namespace.e57", &[], "classification"),
    (
        "libE57Format-test-data/self_ColouredCubeDouble.e57",
        &[(7680, 7680, 0, 0)],
        "",
    ),
    (
        "libE57Format-test-data/self_ColouredCubeFloat.e57",
        &[(7680, 7680, 0, 0)],
        "",
    ),
    (
        "libE57Format-test-data/self_ZeroPoints.e57",
        &[(0, 0, 0, 0)],
        "",
    ),
    (
        "libE57Format-test-data/self_PinholeImageWithDistortionParameters.e57",
        &[],
        "",
    ),
    ("pdal/A_B.e57", &[(2, 2, 0, 0), (4, 4, 0, 0)], ""),
    (
        "pdal/A_B_different_dims.e57",
        &[(1, 1, 0, 0), (1, 1, 0, 0)],
        "",
    ),
    ("pdal/A_merged_B.e57", &[(6, 6, 0, 0)], ""),
    (
        "pye57/pumpAVisualReferenceImage.e57",
        &[(155201, 155201, 0, 0)],
        "",
    ),
    ("pye57/testWithNormals.e57", &[(2, 2, 0, 0)], "normal"),
    ("pye57/translationWithoutRotation.e57", &[(4, 4, 0, 0)], ""),
];

#[test]
fn e57_manifest_files_have_their_expected_scans() {
    let Some(_) = e57("pye57/pumpAVisualReferenceImage.e57") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let files: Vec<PathBuf> = MANIFEST.iter().map(|(f, _, _)| e57(f).unwrap()).collect();
    let (status, report) = ingest_pc(
        &a,
        "e57",
        &files,
        &["--captured-at", "2016-05-10T09:00:00Z"],
    );
    assert_eq!(status, 0, "{report}");
    for ((rel, scans, not_stored), file) in MANIFEST.iter().zip(&files) {
        let s = status_of(&report, file);
        assert!(
            matches!(s["status"].as_str(), Some("ingested" | "empty")),
            "{rel}: {s}"
        );
        let got = query_df(
            &a,
            &format!(
                "SELECT scan_index, records, points, direction_only, invalid, fields_not_stored, captured_at_ns FROM scans WHERE source_sha256 = '{}' ORDER BY scan_index",
                sha(file)
            ),
        );
        if scans.is_empty() && !rel.contains("las2e57") && !rel.contains("no_ext") {
            assert_eq!(got.height(), 0, "{rel}");
            continue;
        }
        if !scans.is_empty() {
            assert_eq!(got.height(), scans.len(), "{rel}: {got}");
            for (i, want) in scans.iter().enumerate() {
                let row = |c: &str| f64s(&got, c)[i] as i64;
                assert_eq!(
                    (
                        row("records"),
                        row("points"),
                        row("direction_only"),
                        row("invalid")
                    ),
                    *want,
                    "{rel} scan {i}"
                );
            }
            assert_eq!(f64s(&got, "captured_at_ns")[0], 1_462_870_800e9, "{rel}");
        }
        let points: i64 = scans.iter().map(|s| s.1).sum();
        let stored = scalar(
            &a,
            &format!(
                "SELECT count(*) FROM points WHERE source_sha256 = '{}'",
                sha(file)
            ),
            None,
        ) as i64;
        if !scans.is_empty() {
            assert_eq!(stored, points, "{rel}");
        }
        if !not_stored.is_empty() {
            let ns = got
                .column("fields_not_stored")
                .unwrap()
                .str()
                .unwrap()
                .get(0)
                .unwrap()
                .to_string();
            assert!(
                ns.to_lowercase().contains(not_stored),
                "{rel}: fields not stored '{ns}'"
            );
        }
    }
    // Four images of tiny_pc_and_images and pumpA's visual reference are listed, not dropped.
    let kinds = query_csv(
        &a,
        "SELECT kind, format, width_px FROM scan_images ORDER BY kind, width_px",
        None,
    );
    assert!(
        kinds.contains(&"visual_reference,jpeg,3072".to_string()),
        "{kinds:?}"
    );
    for k in ["pinhole", "spherical", "cylindrical"] {
        assert!(
            kinds.iter().any(|l| l.starts_with(k)),
            "{k} missing: {kinds:?}"
        );
    }
    // A pose without rotation translates by (4, 5, 6).
    let t = e57("pye57/translationWithoutRotation.e57").unwrap();
    let pose = query_csv(
        &a,
        &format!("SELECT translation_x, translation_y, translation_z, rotation_w FROM scans WHERE source_sha256 = '{}'", sha(&t)),
        None,
    );
    assert_eq!(pose[1], "4.0,5.0,6.0,1.0");
    // Intensity stays raw per scan (PDAL A_B: maxima 0.873 and 257.9, not both 1.0); a scan
    // whose limits have min == max gets no NaN.
    let ab = e57("pdal/A_B.e57").unwrap();
    let maxima = f64s(
        &query_df(&a, &format!("SELECT max(intensity) AS m FROM points WHERE source_sha256 = '{}' GROUP BY scan_index ORDER BY scan_index", sha(&ab))),
        "m",
    );
    assert!(
        (maxima[0] - 0.873).abs() < 1e-3 && (maxima[1] - 257.9).abs() < 0.1,
        "{maxima:?}"
    );
    let intensity = query_df(
        &a,
        "SELECT intensity FROM points WHERE intensity IS NOT NULL",
    );
    assert!(intensity.height() > 155_000);
    assert!(f64s(&intensity, "intensity").iter().all(|v| v.is_finite()));
    // No colour invented from intensity: scans without colour have null colour.
    let dims = e57("pdal/A_B_different_dims.e57").unwrap();
    let colour = query_csv(
        &a,
        &format!("SELECT scan_index, count(red) AS c, count(intensity) AS i FROM points WHERE source_sha256 = '{}' GROUP BY scan_index ORDER BY scan_index", sha(&dims)),
        None,
    );
    assert_eq!(
        colour[1..],
        ["0,0,1".to_string(), "1,1,0".to_string()],
        "{colour:?}"
    );
}

#[test]
fn broken_e57_files_are_rejected_alone() {
    let Some(pump) = e57("pye57/pumpAVisualReferenceImage.e57") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    // A truncated copy: the first half of pumpA.
    let bytes = std::fs::read(&pump).unwrap();
    let cut = dir.path().join("pump_cut.e57");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let bad = [
        (e57("cry-inc-e57/corrupt_crc.e57").unwrap(), "checksum"),
        (
            e57("libE57Format-test-data/self_bad-crc.e57").unwrap(),
            "checksum",
        ),
        (
            e57("libE57Format-test-data/self_InvalidCVHeader.e57").unwrap(),
            "scan 0",
        ),
        (cut.clone(), "truncated"),
    ];
    let good = e57("pdal/A_B.e57").unwrap();
    let mut files: Vec<PathBuf> = bad.iter().map(|b| b.0.clone()).collect();
    files.insert(2, good.clone());
    let (status, report) = ingest_pc(&a, "e57", &files, &[]);
    assert_eq!(status, 1, "{report}");
    for (file, what) in &bad {
        let s = status_of(&report, file);
        assert_eq!(s["status"], "rejected", "{s}");
        let err = s["error"].as_str().unwrap();
        let shown = florarch::util::normalize_path(file).display().to_string();
        assert!(
            err.contains(&shown) && err.to_lowercase().contains(what),
            "{err}"
        );
        // Nothing of a rejected file is committed but its source row and the reason.
        let sha = sha(file);
        for t in ["points", "scans", "scan_images"] {
            assert_eq!(
                scalar(
                    &a,
                    &format!("SELECT count(*) FROM {t} WHERE source_sha256 = '{sha}'"),
                    None
                ),
                0.0
            );
        }
        let q = query_csv(&a, &format!("SELECT count(*) FROM quarantine WHERE source_sha256 = '{sha}' AND reason LIKE 'file rejected%'"), None);
        assert_eq!(q[1], "1");
    }
    assert_eq!(status_of(&report, &good)["status"], "ingested");
    assert_eq!(scalar(&a, "SELECT count(*) FROM points", None), 6.0);
    // Re-ingesting is a no-op; the same name with other content is a new source.
    let (status, again) = ingest_pc(&a, "e57", &[good.clone()], &[]);
    assert_eq!(
        (status, status_of(&again, &good)["status"].as_str()),
        (0, Some("skipped"))
    );
    assert!(again["archive_version"].is_null());
    let renamed = dir.path().join("pump_cut.e57");
    std::fs::copy(&good, &renamed).unwrap();
    let (status, new) = ingest_pc(&a, "e57", &[renamed.clone()], &[]);
    assert_eq!(
        (status, status_of(&new, &renamed)["status"].as_str()),
        (0, Some("skipped")),
        "same content as A_B"
    );
    std::fs::copy(&pump, &renamed).unwrap();
    let (status, new) = ingest_pc(&a, "e57", &[renamed.clone()], &[]);
    assert_eq!(
        (status, status_of(&new, &renamed)["status"].as_str()),
        (0, Some("ingested"))
    );
    assert_eq!(
        scalar(&a, "SELECT count(*) FROM points", None),
        6.0 + 155201.0
    );
}

/// Our points of `file` against the peer's, sorted the same way: counts, coordinates within
/// 1e-6 m, and the value ranges of intensity and colour.
fn compare_points(archive: &Path, file: &Path, reference: &Path, columns: &[&str]) {
    let sort = |df: DataFrame| {
        df.sort(["x", "y", "z"], SortMultipleOptions::default())
            .unwrap()
    };
    let ours = sort(query_df(
        archive,
        &format!(
            "SELECT x, y, z, intensity, red, green, blue FROM points WHERE source_sha256 = '{}'",
            sha(file)
        ),
    ));
    let theirs = sort(
        ParquetReader::new(std::fs::File::open(reference).unwrap())
            .finish()
            .unwrap(),
    );
    assert_eq!(ours.height(), theirs.height(), "{}", file.display());
    for c in ["x", "y", "z"] {
        let (a, b) = (f64s(&ours, c), f64s(&theirs, c));
        let worst = a
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{}: {c} differs by {worst}", file.display());
    }
    for c in columns {
        let range = |df: &DataFrame| {
            let v = f64s(df, c);
            (
                v.iter().cloned().fold(f64::INFINITY, f64::min),
                v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            )
        };
        assert_eq!(
            range(&ours),
            range(&theirs),
            "{}: {c} range",
            file.display()
        );
    }
}

#[test]
fn e57_points_match_pye57() {
    let Some((py, tools)) = peers() else { return };
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let cases: &[(&str, &[&str])] = &[
        (
            "pye57/pumpAVisualReferenceImage.e57",
            &["intensity", "red", "green", "blue"],
        ),
        ("pye57/translationWithoutRotation.e57", &[]),
        ("cry-inc-e57/bunnyInt19.e57", &[]),
        ("cry-inc-e57/bunnyDouble.e57", &[]),
        ("cry-inc-e57/tiny_spherical.e57", &[]),
        (
            "cry-inc-e57/tinyCartesianFloatRgb.e57",
            &["red", "green", "blue"],
        ),
        (
            "libE57Format-test-data/self_ColouredCubeFloat.e57",
            &["red", "green", "blue"],
        ),
        ("pdal/A_B.e57", &["intensity"]),
        ("pdal/A_moved_B.e57", &[]),
    ];
    let files: Vec<PathBuf> = cases.iter().map(|c| e57(c.0).unwrap()).collect();
    assert_eq!(ingest_pc(&a, "e57", &files, &[]).0, 0);
    for ((_, cols), file) in cases.iter().zip(&files) {
        let out = dir.path().join("peer.parquet");
        run_json(
            std::process::Command::new(&py)
                .arg(tools.join("peer_e57_to_parquet.py"))
                .arg(file)
                .arg(&out),
        );
        compare_points(&a, file, &out, cols);
    }
}

#[test]
fn las_files_match_laspy() {
    let Some((py, _)) = peers() else { return };
    let Some(las_dir) = shared("data/pointclouds/las") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let mut files: Vec<PathBuf> = glob::glob(&format!("{}/*/*", las_dir.display()))
        .unwrap()
        .map(|p| p.unwrap())
        .collect();
    files.sort();
    let (status, report) = ingest_pc(&a, "las", &files, &[]);
    assert_eq!(status, 0, "{report}");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/las_to_parquet.py");
    for file in &files {
        let out = dir.path().join("laspy.parquet");
        let meta = run_json(
            std::process::Command::new(&py)
                .arg(&script)
                .arg(file)
                .arg(&out),
        );
        let s = status_of(&report, file);
        let version = meta["version"].as_str().unwrap();
        assert!(
            s["format"].as_str().unwrap().ends_with(version),
            "{s} vs laspy {meta}"
        );
        let theirs = ParquetReader::new(std::fs::File::open(&out).unwrap())
            .finish()
            .unwrap();
        let mut cols = vec![
            "x",
            "y",
            "z",
            "intensity",
            "classification",
            "return_number",
            "return_count",
        ];
        if meta["has_gps_time"].as_bool().unwrap() {
            cols.push("gps_time");
        }
        if meta["has_rgb"].as_bool().unwrap() {
            cols.extend(["red", "green", "blue"]);
        }
        let ours = query_df(
            &a,
            &format!(
                "SELECT {} FROM points WHERE source_sha256 = '{}'",
                cols.join(", "),
                sha(file)
            ),
        );
        assert_eq!(ours.height(), theirs.height(), "{}", file.display());
        if ours.height() == 0 {
            continue;
        }
        let by: Vec<&str> = cols.clone();
        let sort = |df: DataFrame| df.sort(by.clone(), SortMultipleOptions::default()).unwrap();
        let (ours, theirs) = (sort(ours), sort(theirs));
        for c in &cols {
            let (o, t) = (f64s(&ours, c), f64s(&theirs, c));
            let worst = o
                .iter()
                .zip(&t)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "{}: {c} differs by {worst}", file.display());
        }
        let format = scalar(&a, &format!("SELECT count(*) FROM scans WHERE source_sha256 = '{}' AND header_json LIKE '%\"point_format\":{}%'", sha(file), meta["point_format"]), None);
        assert_eq!(format, 1.0, "{}", file.display());
    }
    let copc = query_csv(&a, "SELECT format FROM scans WHERE format = 'copc'", None);
    assert_eq!(copc.len(), 2, "{copc:?}");
}

/// sha256 of rint(world * 1e6) as little-endian int64, rows [x, y, z], in the file's order
/// (make_big_e57.py writes scans in order, each column by column).
fn truth_hash(df: &DataFrame) -> String {
    use sha2::{Digest, Sha256};
    let (x, y, z) = (f64s(df, "x"), f64s(df, "y"), f64s(df, "z"));
    let mut h = Sha256::new();
    for i in 0..x.len() {
        for v in [x[i], y[i], z[i]] {
            h.update(((v * 1e6).round_ties_even() as i64).to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

#[test]
fn synthetic_e57_matches_its_truth_and_boxes_prune_row_groups() {
    let Some((py, tools)) = peers() else { return };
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
            truth["sha256_world_um"].as_str().unwrap(),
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
    let Some(pump) = e57("pye57/pumpAVisualReferenceImage.e57") else {
        return;
    };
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
    let Some(las) = shared("data/pointclouds/las/pdal/simple.las") else {
        return;
    };
    let laz = shared("data/pointclouds/las/pdal/simple.laz").unwrap();
    let good = shared("data/pointclouds/las/pdal/100-points.las").unwrap();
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
    let Some(pump) = e57("pye57/pumpAVisualReferenceImage.e57") else {
        return;
    };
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
