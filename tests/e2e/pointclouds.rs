//! Point-cloud ingest over tests/data/pointclouds (every manifest file with its expected
//! outcome), against pye57 (through tests/tools/peer_e57_to_parquet.py) and laspy
//! (tests/reference/las_to_parquet.py); synthetic clouds are in pointclouds_synthetic.rs. The
//! reference comparisons run in the venv of tests/tools/requirements-peers.txt.

use crate::common::*;
use polars::prelude::*;
use std::path::{Path, PathBuf};

pub(super) fn e57(rel: &str) -> PathBuf {
    data(&format!("pointclouds/e57/{rel}"))
}

pub(super) fn run_json(cmd: &mut std::process::Command) -> serde_json::Value {
    let out = cmd.output().expect("runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.lines().last().expect("a JSON line")).expect("JSON")
}

pub(super) fn ingest_pc(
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

pub(super) fn status_of<'a>(report: &'a serde_json::Value, file: &Path) -> &'a serde_json::Value {
    let name = florarch::util::normalize_path(file).display().to_string();
    report["sources"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["path"] == name.as_str())
        .unwrap_or_else(|| panic!("{name} not in report {report}"))
}

/// A query result read back through Parquet.
pub(super) fn query_df(archive: &Path, sql: &str) -> DataFrame {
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

pub(super) fn sha(p: &Path) -> String {
    florarch::util::sha256_file(p).unwrap().0
}

/// Ingests point-cloud files with row groups of `rows` (small files then have enough of
/// them to see pruning); asserts success.
pub(super) fn ingest_small_groups(
    archive: &Path,
    format: &str,
    files: &[PathBuf],
    site: &str,
    rows: usize,
) {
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
pub(super) fn box_pruning(
    archive: &Path,
    min: &str,
    max: &str,
    site: Option<&str>,
) -> serde_json::Value {
    let mut args = vec!["--json", "box", "--min", min, "--max", max, "--stats-only"];
    if let Some(site) = site {
        args.extend(["--site", site, "--timestep", "1"]);
    }
    let v: serde_json::Value = serde_json::from_str(ok(archive, &args, 0).trim()).unwrap();
    v["pruning"].clone()
}

/// `reference` with its x, y, z as the archive stores them (the nearest 0.1 mm); panics if
/// that moves a coordinate by more than the stated bound (half the quantum).
pub(super) fn at_quantum(mut reference: DataFrame) -> DataFrame {
    use florarch::schema::metres;
    for c in ["x", "y", "z"] {
        let v = f64s(&reference, c);
        let q: Vec<f64> = v
            .iter()
            .map(|&m| metres::of_units(metres::units(m).unwrap()))
            .collect();
        for (a, b) in v.iter().zip(&q) {
            assert!(
                (a - b).abs() <= metres::max_error_m(*a),
                "{c}: {a} stored as {b}"
            );
        }
        reference.replace(c, Column::new(c.into(), q)).unwrap();
    }
    reference
}

pub(super) fn f64s(df: &DataFrame, c: &str) -> Vec<f64> {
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
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    let files: Vec<PathBuf> = MANIFEST.iter().map(|(f, _, _)| e57(f)).collect();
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
    let t = e57("pye57/translationWithoutRotation.e57");
    let pose = query_csv(
        &a,
        &format!("SELECT translation_x, translation_y, translation_z, rotation_w FROM scans WHERE source_sha256 = '{}'", sha(&t)),
        None,
    );
    assert_eq!(pose[1], "4.0,5.0,6.0,1.0");
    // Intensity stays raw per scan (PDAL A_B: maxima 0.873 and 257.9, not both 1.0); a scan
    // whose limits have min == max gets no NaN.
    let ab = e57("pdal/A_B.e57");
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
    let dims = e57("pdal/A_B_different_dims.e57");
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
    let pump = e57("pye57/pumpAVisualReferenceImage.e57");
    let dir = tempfile::tempdir().unwrap();
    let a = init(dir.path());
    // A truncated copy: the first half of pumpA.
    let bytes = std::fs::read(&pump).unwrap();
    let cut = dir.path().join("pump_cut.e57");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let bad = [
        (e57("cry-inc-e57/corrupt_crc.e57"), "checksum"),
        (e57("libE57Format-test-data/self_bad-crc.e57"), "checksum"),
        (
            e57("libE57Format-test-data/self_InvalidCVHeader.e57"),
            "scan 0",
        ),
        (cut.clone(), "truncated"),
    ];
    let good = e57("pdal/A_B.e57");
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
    let theirs = sort(at_quantum(
        ParquetReader::new(std::fs::File::open(reference).unwrap())
            .finish()
            .unwrap(),
    ));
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
    let (py, tools) = peers();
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
    let files: Vec<PathBuf> = cases.iter().map(|c| e57(c.0)).collect();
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
    let (py, _) = peers();
    let las_dir = data("pointclouds/las");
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
        let theirs = at_quantum(
            ParquetReader::new(std::fs::File::open(&out).unwrap())
                .finish()
                .unwrap(),
        );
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
