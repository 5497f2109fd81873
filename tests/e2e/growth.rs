//! Growth histories end to end (issue 17): synthetic scan timesteps with exact truth
//! (tests/tools/synth_growth.py; tests/tools/make_growth_pair.py) as LAS files through
//! `ingest las`, `derive growth`, the renders and `formation evaluate --site`, against
//! independent references: scipy's cKDTree (peer_c2c_scipy.py) for cloud-to-cloud change,
//! numpy for voxel counts, scipy's ConvexHull for the hull.

use crate::common::*;
use std::path::{Path, PathBuf};

pub(crate) const STATIC: &str = "--static-region=-0.5,-0.5,-0.05:0.5,0.5,0.125";

pub(crate) fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/synth_growth.py")
}

/// Synthetic timesteps into `dir` (synth_growth.py `args`), ingested as site `site`.
pub(crate) fn synth_site(
    py: &str,
    dir: &Path,
    a: &Path,
    site: &str,
    args: &[&str],
) -> serde_json::Value {
    let s = script();
    let mut all: Vec<&std::ffi::OsStr> = vec![s.as_os_str(), dir.as_os_str()];
    all.extend(args.iter().map(std::ffi::OsStr::new));
    run_py(py, &all);
    ingest_timesteps(dir, a, site);
    serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap_or("{}".into()))
        .unwrap()
}

pub(crate) fn ingest_timesteps(dir: &Path, a: &Path, site: &str) {
    let mut k = 0;
    while dir.join(format!("t{k}")).is_dir() {
        let las = dir.join(format!("t{k}/plant.las")).display().to_string();
        ok(
            a,
            &[
                "ingest",
                "las",
                "--site",
                site,
                "--timestep",
                &k.to_string(),
                &las,
            ],
            0,
        );
        k += 1;
    }
}

fn json(a: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    serde_json::from_str(&ok(a, &all, 0)).unwrap()
}

/// The site's growth_metrics rows as JSON objects, by timestep.
pub(crate) fn metrics(a: &Path, site: &str) -> Vec<serde_json::Value> {
    let out = ok(
        a,
        &[
            "query",
            "--format",
            "json",
            &format!("SELECT * FROM growth_metrics WHERE site = '{site}' ORDER BY timestep"),
        ],
        0,
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    v.as_array().unwrap().clone()
}

pub(crate) fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} is {}", v[k]))
}

/// The archive's points of one timestep as a Parquet file (what the peers read).
pub(crate) fn export_points(a: &Path, site: &str, t: i32, out: &Path) {
    ok(
        a,
        &[
            "query",
            "--format",
            "parquet",
            "--out",
            &out.display().to_string(),
            &format!("SELECT x, y, z FROM points WHERE site = '{site}' AND timestep = {t}"),
        ],
        0,
    );
}

/// numpy and scipy on the exported points: occupied voxels, grown/lost voxels, hull.
const VOXEL_REFERENCE: &str = r#"
import json, sys
import numpy as np, pyarrow.parquet as pq
from scipy.spatial import ConvexHull
def load(p):
    t = pq.read_table(p); return np.column_stack([t[c].to_numpy() for c in "xyz"])
voxel = float(sys.argv[3])
a, b = load(sys.argv[1]), load(sys.argv[2])
va = {tuple(v) for v in np.floor(a / voxel).astype(np.int64)}
vb = {tuple(v) for v in np.floor(b / voxel).astype(np.int64)}
h = ConvexHull(b)
print(json.dumps(dict(voxels_a=len(va), voxels_b=len(vb), grown=len(vb - va), lost=len(va - vb),
                      hull_volume=h.volume, hull_area=h.area)))
"#;

#[test]
fn change_and_volumes_equal_scipy_and_numpy_and_tiles_change_nothing() {
    let (py, tools) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let (t0, t1) = growth_pair(d.path(), 150_000, 3);
    let las = d.path().join("pair");
    let pair = format!("{},{}", t0.display(), t1.display());
    run_py(
        &py,
        &[
            script().as_os_str(),
            las.as_os_str(),
            "--pair".as_ref(),
            pair.as_ref(),
        ],
    );
    ingest_timesteps(&las, &a, "tree");
    // The same archive, derived again with tiles of 20 k reference points.
    let tiled = d.path().join("tiled");
    copy_dir(&a, &tiled);
    let v = json(
        &a,
        &["derive", "growth", "--site", "tree", "--voxel", "0.01"],
    );
    assert_eq!(v["derive"]["timesteps_computed"], 2);
    json(
        &tiled,
        &[
            "derive",
            "growth",
            "--site",
            "tree",
            "--voxel",
            "0.01",
            "--tile-points",
            "20000",
        ],
    );
    let (e0, e1) = (d.path().join("e0.parquet"), d.path().join("e1.parquet"));
    export_points(&a, "tree", 0, &e0);
    export_points(&a, "tree", 1, &e1);
    let peer: serde_json::Value = serde_json::from_str(&run_py(
        &py,
        &[
            tools.join("peer_c2c_scipy.py").as_os_str(),
            e0.as_os_str(),
            e1.as_os_str(),
            "--workers".as_ref(),
            "2".as_ref(),
        ],
    ))
    .unwrap();
    let rows = metrics(&a, "tree");
    let tiled_rows = metrics(&tiled, "tree");
    assert_eq!(rows.len(), 2);
    assert!(rows[0]["c2c_mean_m"].is_null() && rows[0]["grown_volume_m3"].is_null());
    let r = &rows[1];
    assert_eq!(f(r, "points"), peer["count"].as_f64().unwrap());
    for (ours, theirs) in [
        ("c2c_mean_m", "mean"),
        ("c2c_median_m", "median"),
        ("c2c_p95_m", "p95"),
        ("c2c_max_m", "max"),
    ] {
        let (o, p) = (f(r, ours), peer[theirs].as_f64().unwrap());
        assert!((o - p).abs() <= 1e-9, "{ours}: {o} against scipy's {p}");
        let t = f(&tiled_rows[1], ours);
        assert!((t - o).abs() <= 1e-12, "{ours}: tiled {t} against {o}");
    }
    // Growth reaches out of the old cloud: the largest change is a new shoot's length.
    assert!(f(r, "c2c_max_m") > 0.01);
    let reference: serde_json::Value = serde_json::from_str(&run_py(
        &py,
        &[
            "-c".as_ref(),
            VOXEL_REFERENCE.as_ref(),
            e0.as_os_str(),
            e1.as_os_str(),
            "0.01".as_ref(),
        ],
    ))
    .unwrap();
    let v3 = 1e-6;
    assert_eq!(
        f(&rows[0], "occupied_voxels"),
        reference["voxels_a"].as_f64().unwrap()
    );
    assert_eq!(
        f(r, "occupied_voxels"),
        reference["voxels_b"].as_f64().unwrap()
    );
    assert!((f(r, "grown_volume_m3") - reference["grown"].as_f64().unwrap() * v3).abs() < 1e-12);
    assert!((f(r, "lost_volume_m3") - reference["lost"].as_f64().unwrap() * v3).abs() < 1e-12);
    // The hull to the voxel: the occupied voxels' hull holds scipy's, by less than its area
    // times a voxel's diagonal.
    let (hull, exact, area) = (
        f(r, "hull_volume_m3"),
        reference["hull_volume"].as_f64().unwrap(),
        reference["hull_area"].as_f64().unwrap(),
    );
    assert!(
        hull >= exact * (1.0 - 1e-9) && hull <= exact + area * 0.01 * 3f64.sqrt(),
        "{hull} against {exact} (area {area})"
    );
    for k in [
        "occupied_voxels",
        "grown_volume_m3",
        "hull_volume_m3",
        "tips",
    ] {
        assert_eq!(rows[1][k], tiled_rows[1][k], "{k}");
    }
    // M3C2 in the archive equals `florarch m3c2` of the exported timesteps (one core point
    // per 1 cm voxel of t0, the other parameters at their defaults), and tiles change nothing.
    let m = json(
        &a,
        &[
            "m3c2",
            e0.to_str().unwrap(),
            e1.to_str().unwrap(),
            "--core-spacing",
            "0.01",
        ],
    );
    let s = &m["summary"];
    assert!(rows[0]["m3c2_core_points"].is_null());
    assert_eq!(f(r, "m3c2_core_points"), f(s, "core_points"));
    for (ours, theirs) in [
        ("m3c2_significant_share", "significant_share"),
        ("m3c2_mean_significant_m", "mean_significant_m"),
        ("m3c2_lod_median_m", "lod_median_m"),
    ] {
        let (o, p) = (f(r, ours), f(s, theirs));
        assert!(
            (o - p).abs() <= 1e-12,
            "{ours}: {o} against the command's {p}"
        );
        let t = f(&tiled_rows[1], ours);
        assert!((t - o).abs() <= 1e-12, "{ours}: tiled {t} against {o}");
    }
    assert!((f(r, "m3c2_grown_area_m2") - f(s, "grown") * 1e-4).abs() < 1e-12);
    assert_eq!(f(r, "m3c2_registration_error_m"), 0.0);
    let n = scalar(
        &a,
        "SELECT count(*) FROM growth_change WHERE site = 'tree' AND timestep = 1 AND significant",
        None,
    );
    assert_eq!(n, f(s, "significant"));
}

/// Residual of our world-to-first transform against the truth's: (degrees, metres).
pub(crate) fn residual(ours: &str, truth: &serde_json::Value) -> (f64, f64) {
    let m: Vec<Vec<f64>> = serde_json::from_str(ours).unwrap();
    let t: Vec<Vec<f64>> = serde_json::from_value(truth.clone()).unwrap();
    // ours · truth⁻¹ (truth is rigid: its inverse is [Rᵀ, −Rᵀt]).
    let rt = |i: usize, j: usize| t[j][i];
    let ti: Vec<f64> = (0..3)
        .map(|i| -(0..3).map(|j| rt(i, j) * t[j][3]).sum::<f64>())
        .collect();
    let mut r = [[0.0; 3]; 3];
    let mut tr = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = (0..3).map(|k| m[i][k] * rt(k, j)).sum();
        }
        tr[i] = (0..3).map(|k| m[i][k] * ti[k]).sum::<f64>() + m[i][3];
    }
    let trace = r[0][0] + r[1][1] + r[2][2];
    let angle = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    (
        angle,
        (tr[0] * tr[0] + tr[1] * tr[1] + tr[2] * tr[2]).sqrt(),
    )
}

#[test]
fn icp_undoes_a_known_motion_and_traits_count_the_shoots() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let truth = synth_site(
        &py,
        &d.path().join("pot"),
        &a,
        "pot",
        &[
            "--seed",
            "5",
            "--shoots",
            "1,3,5",
            "--motion",
            "0.6,-0.4,1.5,9,-6,4",
        ],
    );
    ok(
        &a,
        &[
            "derive", "growth", "--site", "pot", "--align", "icp", STATIC,
        ],
        0,
    );
    let rows = metrics(&a, "pot");
    let steps = truth["timesteps"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for (r, t) in rows.iter().zip(steps) {
        let (angle, shift) = residual(r["align_matrix_json"].as_str().unwrap(), &t["to_first"]);
        assert!(
            angle < 0.05 && shift < 0.0005,
            "timestep {}: {angle}° {shift} m",
            r["timestep"]
        );
        assert_eq!(r["tips"], t["tips"], "timestep {}", r["timestep"]);
        let fork = f(r, "first_branch_height_m") - t["first_fork_height_m"].as_f64().unwrap();
        assert!(fork.abs() < 0.03, "first fork off by {fork}");
        let stem = f(r, "main_stem_m") / t["longest_path_m"].as_f64().unwrap();
        assert!((0.95..1.05).contains(&stem), "main stem ratio {stem}");
        assert!(r["align"] == "icp" && f(r, "align_rms_m") < 0.002);
    }
    // Moved scenes compare in the first one's frame: old parts change by the sampling only.
    assert!(
        f(&rows[1], "c2c_median_m") < 0.002,
        "{}",
        rows[1]["c2c_median_m"]
    );
    // Without alignment the motion shows up as change everywhere.
    let plain = d.path().join("plain");
    copy_dir(&a, &plain);
    ok(&plain, &["derive", "growth", "--site", "pot"], 0);
    assert!(f(&metrics(&plain, "pot")[1], "c2c_median_m") > 0.004);
}

#[test]
fn reruns_keep_what_did_not_change_and_bad_input_names_the_option() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    synth_site(
        &py,
        &d.path().join("s"),
        &a,
        "s",
        &["--seed", "2", "--shoots", "2,3", "--points", "30000"],
    );
    let first = json(&a, &["derive", "growth", "--site", "s"]);
    let v1 = first["version"].as_u64().unwrap();
    let before = metrics(&a, "s");
    // The same archive version again: nothing stale, nothing committed.
    let again = json(&a, &["derive", "growth", "--site", "s"]);
    assert_eq!(again["version"].as_u64(), Some(v1));
    assert_eq!(again["derive"]["timesteps_computed"], 0);
    // A new timestep: only it is derived; the earlier rows stay as they were.
    let more = d.path().join("more");
    run_py(
        &py,
        &[
            script().as_os_str(),
            more.as_os_str(),
            "--seed".as_ref(),
            "9".as_ref(),
            "--shoots".as_ref(),
            "4".as_ref(),
            "--points".as_ref(),
            "30000".as_ref(),
        ],
    );
    let las = more.join("t0/plant.las").display().to_string();
    ok(
        &a,
        &["ingest", "las", "--site", "s", "--timestep", "2", &las],
        0,
    );
    let third = json(&a, &["derive", "growth", "--site", "s"]);
    assert_eq!(third["derive"]["timesteps_computed"], 1);
    assert_eq!(third["derive"]["timesteps_kept"], 2);
    let after = metrics(&a, "s");
    assert_eq!(&after[..2], &before[..], "kept rows are unchanged");
    assert_eq!(after[2]["archive_version_read"].as_u64(), Some(v1 + 1));
    assert!(!after[2]["c2c_mean_m"].is_null());
    // Bad input: exit 2, the option named, nothing committed.
    let head = json(&a, &["log"]).as_array().map(|l| l.len());
    for (args, says) in [
        (vec!["--site", "nowhere"], "--site"),
        (vec!["--site", "s", "--voxel", "0"], "--voxel"),
        (vec!["--site", "s", "--voxel", "-0.01"], "--voxel"),
        (vec!["--site", "s", "--crop", "1,2:3"], "--crop"),
        (
            vec!["--site", "s", "--static-region", "0,0,0"],
            "--static-region",
        ),
        (vec!["--site", "s", "--align", "icp"], "--static-region"),
        (
            vec![
                "--site",
                "s",
                "--align",
                "icp",
                "--static-region=5,5,5:6,6,6",
            ],
            "found 0",
        ),
    ] {
        let mut all = vec!["derive", "growth"];
        all.extend(args.iter().copied());
        let o = florarch(&a, &all);
        assert_eq!(code(&o), 2, "{all:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{all:?}: {}", stderr(&o));
    }
    assert!(stderr(&florarch(&a, &["derive", "growth", "--site", "nowhere"])).contains("sites: s"));
    assert_eq!(json(&a, &["log"]).as_array().map(|l| l.len()), head);
    // A crop holding nothing: points 0 and nulls, not a crash.
    let empty = d.path().join("empty");
    copy_dir(&a, &empty);
    ok(
        &empty,
        &["derive", "growth", "--site", "s", "--crop", "5,5,5:6,6,6"],
        0,
    );
    for r in metrics(&empty, "s") {
        assert_eq!(r["points"], 0);
        for k in [
            "c2c_mean_m",
            "hull_volume_m3",
            "max_height_m",
            "tips",
            "x_min_m",
        ] {
            assert!(r[k].is_null(), "{k}: {}", r[k]);
        }
    }
}

pub(crate) fn pixels(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

#[test]
fn renders_and_recorded_growth_in_the_formation_space() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    synth_site(
        &py,
        &d.path().join("r"),
        &a,
        "r",
        &["--seed", "4", "--shoots", "1,4", "--points", "30000"],
    );
    ok(
        &a,
        &["derive", "growth", "--site", "r", "--cell", "0.02"],
        0,
    );
    let out = |n: &str| d.path().join(n).display().to_string();
    let v = json(
        &a,
        &[
            "render",
            "heightmap",
            "--site",
            "r",
            "--timestep",
            "1",
            "--out",
            &out("h.png"),
        ],
    );
    assert!(v["cells"].as_u64().unwrap() > 100);
    let h = pixels(&d.path().join("h.png"));
    assert_eq!(h.dimensions(), (1000, 820));
    // The ramp's ends: viridis' yellow (the tallest cells) is drawn.
    assert!(h.pixels().any(|p| p[0] > 200 && p[1] > 200 && p[2] < 80));
    ok(
        &a,
        &[
            "render",
            "growth",
            "--site",
            "r",
            "--from",
            "0",
            "--to",
            "1",
            "--out",
            &out("g.png"),
        ],
        0,
    );
    let g = pixels(&d.path().join("g.png"));
    let red = g.pixels().filter(|p| p.0 == [215, 35, 35]).count();
    assert!(red > 500, "new shoots show red: {red} pixels");
    ok(
        &a,
        &["render", "timeline", "--site", "r", "--out", &out("t.png")],
        0,
    );
    let t = pixels(&d.path().join("t.png"));
    assert_eq!(t.dimensions(), (1000, 1000));
    // M3C2's significant share is a series of its own (its teal markers).
    assert!(t.pixels().any(|p| p.0 == [20, 150, 150]));
    let missing = florarch(
        &a,
        &[
            "render",
            "heightmap",
            "--site",
            "r",
            "--timestep",
            "7",
            "--out",
            &out("x.png"),
        ],
    );
    assert_eq!(code(&missing), 2);
    assert!(stderr(&missing).contains("timestep 7"));
    // Recorded growth among simulated runs.
    ok(
        &a,
        &[
            "formation",
            "simulate",
            "--states",
            "2",
            "--radius",
            "1",
            "--size",
            "30",
            "--steps",
            "30",
            "--runs",
            "4",
            "--seed",
            "1",
        ],
        0,
    );
    let read = json(&a, &["log"]).as_array().unwrap().len() as u64 - 1;
    // Read by tag: the placements record it beside the version.
    ok(&a, &["tag", "ca-runs"], 0);
    let e = json(
        &a,
        &[
            "formation",
            "evaluate",
            "--site",
            "r",
            "--timestep",
            "1",
            "--radius",
            "1",
            "--as-of",
            "ca-runs",
        ],
    );
    assert_eq!(e["tag_read"], "ca-runs");
    assert_eq!(e["archive_version_read"].as_u64(), Some(read));
    assert_eq!(e["runs"], 4);
    // Beside the raster's 2-D characteristics, the timestep's 3-D morphology as derived.
    let row = &metrics(&a, "r")[1];
    for k in [
        "density_global",
        "heterogeneity",
        "clusters",
        "boundary_m2",
        "free_box_m3",
    ] {
        let want = f(row, &format!("morph_{k}"));
        assert_eq!(
            e["morphology"][k].as_f64(),
            Some(want),
            "{k}: {}",
            e["morphology"]
        );
    }
    let placed = scalar(
        &a,
        &format!("SELECT count(*) FROM growth_placements WHERE site = 'r' AND timestep = 1 AND archive_version_read = {read} AND tag_read = 'ca-runs'"),
        None,
    );
    assert_eq!(placed as usize, e["placements"].as_array().unwrap().len());
}

#[test]
fn the_main_job_derives_the_bonsai_growth_and_a_rerun_changes_nothing() {
    // pipelines/example.toml as it is, beside a link to the fixtures (its paths are relative).
    let d = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir(d.path().join("pipelines")).unwrap();
    std::fs::copy(
        root.join("pipelines/example.toml"),
        d.path().join("pipelines/example.toml"),
    )
    .unwrap();
    std::os::unix::fs::symlink(root.join("fixtures"), d.path().join("fixtures")).unwrap();
    let pipeline = d
        .path()
        .join("pipelines/example.toml")
        .display()
        .to_string();
    let a = d.path().join("archive");
    // Exit 1: the sensor fixtures' quarantined lines, on purpose.
    let o = florarch(&a, &["run", &pipeline]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stdout(&o).contains("derived growth"), "{}", stdout(&o));
    let rows = metrics(&a, "bonsai");
    assert_eq!(rows.len(), 4);
    assert!(rows[0]["c2c_mean_m"].is_null() && !rows[3]["c2c_mean_m"].is_null());
    for r in &rows {
        assert_eq!(r["archive_version_read"].as_u64(), Some(1));
        assert!(f(r, "points") > 1000.0 && f(r, "occupied_volume_m3") > 0.0);
    }
    assert!(ok(&a, &["summary"], 0).contains("growth per site and timestep"));
    let o = florarch(&a, &["run", &pipeline]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(metrics(&a, "bonsai"), rows);
}

#[test]
fn a_pipeline_naming_a_site_not_scanned_yet_still_commits_the_rest() {
    let d = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let pipeline = d.path().join("p.toml");
    std::fs::write(
        &pipeline,
        format!(
            "archive = \"archive\"\nsettle_seconds = 0\n\n[[source]]\nname = \"scans\"\nreader = \"las\"\nglob = \"{}/fixtures/scans/{{site}}/t{{timestep}}/*.las\"\n\n[[derive]]\nname = \"growth\"\nsite = \"poplar\"\n\n[[derive]]\nname = \"growth\"\nsite = \"bonsai\"\n",
            root.display()
        ),
    )
    .unwrap();
    let a = d.path().join("archive");
    let p = pipeline.display().to_string();
    let o = florarch(&a, &["--json", "run", &p]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r = report(&o);
    assert_eq!(
        r["skipped_derivations"],
        serde_json::json!(["growth of site poplar: no scans of it yet"]),
        "{r}"
    );
    assert_eq!(r["derived"].as_array().unwrap().len(), 1);
    assert_eq!(metrics(&a, "bonsai").len(), 1);
    assert!(scalar(&a, "SELECT count(*) FROM points", None) > 1000.0);
}

/// Every column of a site's rows but those that name the run or the version read.
fn derived_rows(a: &Path, table: &str, site: &str) -> Vec<serde_json::Value> {
    let out = ok(
        a,
        &[
            "query",
            "--format",
            "json",
            &format!(
                "SELECT * EXCLUDE (archive_version_read) FROM {table} WHERE site = '{site}' \
                 ORDER BY timestep, x, y, z"
            ),
        ],
        0,
    );
    serde_json::from_str::<serde_json::Value>(&out)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

/// Held pairs (each timestep read once, its M3C2 grid carried to the next pair) give the rows
/// of a tile-by-tile derivation, which reads every tile from the files; and so does a pair
/// whose earlier timestep was kept from an earlier run (read again, alone).
#[test]
fn held_timesteps_give_the_rows_tiles_and_reruns_give() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("s");
    run_py(
        &py,
        &[
            script().as_os_str(),
            dir.as_os_str(),
            "--seed".as_ref(),
            "6".as_ref(),
            "--shoots".as_ref(),
            "1,2,4".as_ref(),
            "--points".as_ref(),
            "30000".as_ref(),
        ],
    );
    let whole = init(d.path());
    ingest_timesteps(&dir, &whole, "s");
    let tiled = d.path().join("tiled");
    copy_dir(&whole, &tiled);
    // Timesteps 0-1 derived first, then 2 alone against the kept 1.
    let rerun = d.path().join("rerun");
    let aside = d.path().join("t2-later");
    std::fs::rename(dir.join("t2"), &aside).unwrap();
    ok(&rerun, &["init"], 0);
    ingest_timesteps(&dir, &rerun, "s");
    let first = json(&rerun, &["derive", "growth", "--site", "s"]);
    assert_eq!(first["derive"]["timesteps_computed"], 2);
    std::fs::rename(&aside, dir.join("t2")).unwrap();
    ingest_timesteps(&dir, &rerun, "s");
    let second = json(&rerun, &["derive", "growth", "--site", "s"]);
    assert_eq!(second["derive"]["timesteps_computed"], 1);
    let v = json(&whole, &["derive", "growth", "--site", "s"]);
    assert_eq!(v["derive"]["timesteps_computed"], 3);
    json(
        &tiled,
        &["derive", "growth", "--site", "s", "--tile-points", "5000"],
    );
    let rows = metrics(&whole, "s");
    assert_eq!(rows.len(), 3);
    // The third timestep has a new shoot: change beyond the halo, significant M3C2.
    assert!(f(&rows[2], "c2c_max_m") > 0.05, "{}", rows[2]["c2c_max_m"]);
    assert!(f(&rows[2], "m3c2_significant_share") > 0.0);
    let changes = derived_rows(&whole, "growth_change", "s");
    assert!(changes.iter().any(|r| r["timestep"] == 2));
    // Tiles sum in another order (the centroid; a normal's covariance over a tile's grid, of
    // which an ill-conditioned one moves its normal by 1e-9), and so does a rerun whose points
    // files were compacted in between: within py4dgeo's 1e-6.
    for other in [&tiled, &rerun] {
        let tolerance = 1e-6;
        let theirs = metrics(other, "s");
        assert_eq!(theirs.len(), rows.len());
        for (ours, theirs) in rows.iter().zip(&theirs) {
            for (k, v) in ours.as_object().unwrap() {
                // The fingerprints name each archive's own files.
                if ![
                    "archive_version_read",
                    "points_fingerprint",
                    "previous_fingerprint",
                ]
                .contains(&k.as_str())
                {
                    let at = format!("{}: timestep {}, {k}", other.display(), ours["timestep"]);
                    assert_close(v, &theirs[k], tolerance, &at);
                }
            }
        }
        let their_changes = derived_rows(other, "growth_change", "s");
        assert_eq!(their_changes.len(), changes.len());
        for (i, (ours, theirs)) in changes.iter().zip(&their_changes).enumerate() {
            for (k, v) in ours.as_object().unwrap() {
                let at = format!("{}: growth_change row {i}, {k}", other.display());
                assert_close(v, &theirs[k], tolerance, &at);
            }
        }
    }
}

/// Equal values, numbers within `tolerance` of each other (relative, at least 1 m).
fn assert_close(ours: &serde_json::Value, theirs: &serde_json::Value, tolerance: f64, at: &str) {
    match (ours.as_f64(), theirs.as_f64()) {
        (Some(a), Some(b)) if tolerance > 0.0 => assert!(
            (a - b).abs() <= tolerance * a.abs().max(1.0),
            "{at}: {a} against {b}"
        ),
        _ => assert_eq!(ours, theirs, "{at}"),
    }
}
