//! Shoots with identities and the §3.3 morphology (issue 37, items 3 and 4): a synthetic
//! plant whose shoots persist and grow (tests/tools/synth_growth.py --grow, exact truth per
//! shoot) through `ingest las` and `derive growth` into the `skeletons` and `shoots` tables;
//! the bonsai of the main job, whose amorphous canopy defines no tips; and the morphology
//! columns of `growth_metrics` against numpy and scipy.

use crate::common::*;
use crate::growth::{export_points, f, ingest_timesteps, metrics, script, synth_site, STATIC};
use serde_json::Value;
use std::collections::BTreeMap;

/// The voxel the shoots are measured at: a length is good to about a voxel at each end, so
/// the shortest shoot (14 cm) spans 20.
const VOXEL: &str = "0.007";

fn rows(a: &std::path::Path, sql: &str) -> Vec<Value> {
    let out = ok(a, &["query", "--format", "json", sql], 0);
    serde_json::from_str::<Value>(&out)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

fn xyz(v: &Value, prefix: &str) -> [f64; 3] {
    ["x", "y", "z"].map(|c| v[format!("{prefix}{c}_m")].as_f64().unwrap())
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn shoots_keep_their_ids_through_every_timestep_and_their_lengths_are_true() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    let dir = d.path().join("plant");
    let s = script();
    run_py(
        &py,
        &[
            s.as_os_str(),
            dir.as_os_str(),
            "--grow".as_ref(),
            "--shoots".as_ref(),
            "1,2,3,4".as_ref(),
            "--seed".as_ref(),
            "3".as_ref(),
        ],
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    // Timesteps 0-2 first, then 3: the rerun keeps 0-2 and their shoots' ids.
    let last = dir.join("t3");
    let aside = d.path().join("t3-later");
    std::fs::rename(&last, &aside).unwrap();
    ingest_timesteps(&dir, &a, "plant");
    let derive = [
        "derive", "growth", "--site", "plant", STATIC, "--voxel", VOXEL,
    ];
    ok(&a, &derive, 0);
    let before = rows(&a, "SELECT * FROM shoots ORDER BY timestep, shoot_id");
    std::fs::rename(&aside, &last).unwrap();
    let las = last.join("plant.las").display().to_string();
    ok(
        &a,
        &["ingest", "las", "--site", "plant", "--timestep", "3", &las],
        0,
    );
    let out = ok(
        &a,
        &[
            "--json", "derive", "growth", "--site", "plant", STATIC, "--voxel", VOXEL,
        ],
        0,
    );
    let report: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(report["derive"]["timesteps_kept"], 3, "{report}");
    let shoots = rows(&a, "SELECT * FROM shoots ORDER BY timestep, shoot_id");
    let again: Vec<&Value> = shoots
        .iter()
        .filter(|r| r["timestep"].as_i64() < Some(3))
        .collect();
    let strip = |r: &Value| {
        let mut r = r.clone();
        r.as_object_mut().unwrap().remove("archive_version_read");
        r
    };
    assert_eq!(
        again.iter().map(|r| strip(r)).collect::<Vec<_>>(),
        before.iter().map(strip).collect::<Vec<_>>(),
        "the kept timesteps' shoots are those derived before"
    );
    // Each row is the true shoot whose tip is nearest; the map from ids to true ids is one to
    // one through every timestep.
    let mut id_of: BTreeMap<i64, i64> = BTreeMap::new();
    let steps = truth["timesteps"].as_array().unwrap();
    assert!(shoots.iter().all(|r| r["status"] != "lost"), "{shoots:?}");
    for step in steps {
        let t = step["timestep"].as_i64().unwrap();
        let mine: Vec<&Value> = shoots.iter().filter(|r| r["timestep"] == t).collect();
        let want = step["shoots"].as_array().unwrap();
        assert_eq!(mine.len(), want.len(), "timestep {t}: {mine:?}");
        for r in &mine {
            let tip = xyz(r, "tip_");
            let w = want
                .iter()
                .min_by(|p, q| {
                    let tp = |v: &Value| {
                        let a = v["tip"].as_array().unwrap();
                        [0, 1, 2].map(|i| a[i].as_f64().unwrap())
                    };
                    dist(tip, tp(p)).total_cmp(&dist(tip, tp(q)))
                })
                .unwrap();
            let wt: Vec<f64> = w["tip"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let off = dist(tip, [wt[0], wt[1], wt[2]]);
            assert!(
                off < 0.015,
                "timestep {t}: tip {tip:?} is {off} m from the nearest true one"
            );
            let id = r["shoot_id"].as_i64().unwrap();
            let true_id = w["shoot_id"].as_i64().unwrap();
            assert_eq!(
                *id_of.entry(id).or_insert(true_id),
                true_id,
                "timestep {t}: id {id} changed shoots"
            );
            let length = f(r, "length_m") / w["length_m"].as_f64().unwrap();
            assert!(
                (0.95..1.05).contains(&length),
                "timestep {t}, shoot {true_id}: length {} against {} ({length})",
                r["length_m"],
                w["length_m"]
            );
            assert_eq!(
                r["first_seen"], w["first_seen"],
                "timestep {t}, shoot {true_id}"
            );
            let status = if w["first_seen"] == t {
                "new"
            } else {
                "continued"
            };
            assert_eq!(r["status"], status, "timestep {t}, shoot {true_id}");
            // The side shoots branch from the main shoot.
            match w["parent_id"].as_i64() {
                None => assert!(r["parent_id"].is_null()),
                Some(p) => assert_eq!(id_of.get(&r["parent_id"].as_i64().unwrap()), Some(&p)),
            }
        }
    }
    let ids: std::collections::BTreeSet<i64> = id_of.values().copied().collect();
    assert_eq!(ids.len(), id_of.len(), "two ids for one shoot: {id_of:?}");
    // growth_metrics counts them; the skeleton's nodes hang from earlier nodes.
    for (r, step) in metrics(&a, "plant").iter().zip(steps) {
        assert!(r["traits_note"].is_null(), "{}", r["traits_note"]);
        assert_eq!(r["shoots"], step["tips"]);
        assert_eq!(r["tips"], step["tips"]);
    }
    let nodes = rows(
        &a,
        "SELECT timestep, node, parent_node, radius_m FROM skeletons ORDER BY timestep, node",
    );
    // Stem 1 cm, shoots 5 mm: the typical node within a voxel of them.
    let mut radii: Vec<f64> = nodes.iter().map(|n| f(n, "radius_m")).collect();
    radii.sort_by(f64::total_cmp);
    let median = radii[radii.len() / 2];
    assert!((0.004..0.015).contains(&median), "median radius {median}");
    for n in &nodes {
        match n["parent_node"].as_i64() {
            None => assert_eq!(n["node"], 0),
            Some(p) => assert!(p < n["node"].as_i64().unwrap()),
        }
        // Joints with a branch are wider; none is a sheet.
        assert!(f(n, "radius_m") < 0.03, "{n}");
    }
}

#[test]
fn the_bonsai_canopy_defines_no_tips_and_says_why() {
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    for k in 0..4 {
        let kind = if k == 3 { "las" } else { "e57" };
        let file = fixture(&format!("scans/bonsai/t0{k}/bonsai_t0{k}.{kind}"));
        let (file, k) = (file.display().to_string(), k.to_string());
        ok(
            &a,
            &["ingest", kind, &file, "--site", "bonsai", "--timestep", &k],
            0,
        );
    }
    // The main job's settings (pipelines/example.toml).
    ok(
        &a,
        &[
            "derive", "growth", "--site", "bonsai", "--voxel", "0.01", "--cell", "0.05",
        ],
        0,
    );
    let rows = metrics(&a, "bonsai");
    assert_eq!(rows.len(), 4);
    for r in &rows {
        assert!(r["tips"].is_null() && r["shoots"].is_null(), "{r}");
        let note = r["traits_note"].as_str().unwrap();
        assert!(
            note.starts_with("fragmented") || note.starts_with("amorphous"),
            "{note}"
        );
    }
    // With the pot left out as the static scene and a coarser voxel, the canopy is one piece,
    // and still no shoots: its nodes are arcs of a surface.
    let region = "--static-region=-0.2,-0.2,-0.15:0.2,0.2,0.005";
    ok(
        &a,
        &[
            "derive", "growth", "--site", "bonsai", "--voxel", "0.02", region,
        ],
        0,
    );
    for r in &metrics(&a, "bonsai") {
        let note = r["traits_note"].as_str().unwrap_or_else(|| panic!("{r}"));
        assert!(note.starts_with("amorphous"), "{note}");
    }
    assert_eq!(scalar(&a, "SELECT count(*) FROM shoots", None), 0.0);
    assert!(scalar(&a, "SELECT count(*) FROM skeletons", None) > 0.0);
}

/// numpy and scipy on the exported points: the §3.3 morphology of the voxels above `above`.
const MORPHOLOGY_REFERENCE: &str = r#"
import json, sys
import numpy as np, pyarrow.parquet as pq
from scipy import ndimage
from scipy.spatial import ConvexHull
t = pq.read_table(sys.argv[1]); p = np.column_stack([t[c].to_numpy() for c in "xyz"])
voxel, above = float(sys.argv[2]), float(sys.argv[3])
idx = np.unique(np.floor(p / voxel).astype(np.int64), axis=0)
idx = idx[(idx[:, 2] + 0.5) * voxel > above]
lo = idx.min(0)
g = np.zeros(idx.max(0) - lo + 3, bool)
g[tuple((idx - lo + 1).T)] = True
lab, count = ndimage.label(g, structure=np.ones((3, 3, 3)))
sizes = np.bincount(lab.ravel())[1:]
faces = sum(int(np.count_nonzero(np.diff(g.astype(np.int8), axis=a))) for a in range(3))
_, counts = np.unique(np.floor_divide(idx, 5), axis=0, return_counts=True)
local = counts / 125.0
corner = np.array([[i & 1, i >> 1 & 1, i >> 2 & 1] for i in range(8)])
corners = np.unique((idx[:, None, :] + corner[None]).reshape(-1, 3), axis=0)
hull = ConvexHull(corners.astype(float)).volume * voxel ** 3
# Free boxes of a given size (voxels; the bounding box is under 64 voxels on every axis, so
# the cells are voxels): whether one fits, by a summed-volume table.
occ = g[1:-1, 1:-1, 1:-1].astype(np.int64)
sat = np.zeros(np.array(occ.shape) + 1, np.int64)
sat[1:, 1:, 1:] = occ.cumsum(0).cumsum(1).cumsum(2)
def fits(b):
    b = [int(v) for v in b]
    if any(v < 1 or v > s for v, s in zip(b, occ.shape)):
        return False
    X, Y, Z = b
    total = (sat[X:, Y:, Z:] - sat[:-X, Y:, Z:] - sat[X:, :-Y, Z:] - sat[X:, Y:, :-Z]
             + sat[:-X, :-Y, Z:] + sat[:-X, Y:, :-Z] + sat[X:, :-Y, :-Z] - sat[:-X, :-Y, :-Z])
    return bool((total == 0).any())
box = [round(float(v) / voxel) for v in sys.argv[4].split(",")]
grown = [fits([box[i] + (i == a) for i in range(3)]) for a in range(3)]
print(json.dumps(dict(voxels=len(idx), clusters=int(count), largest=int(sizes.max()), faces=faces,
                      span=[int(v) for v in occ.shape], box_fits=fits(box), grown_fits=grown,
                      local_mean=float(local.mean()), heterogeneity=float(local.std() / local.mean()),
                      hull=hull)))
"#;

#[test]
fn morphology_equals_numpy_and_scipy_on_every_timestep() {
    let (py, _) = peers();
    let d = tempfile::tempdir().unwrap();
    let a = init(d.path());
    synth_site(
        &py,
        &d.path().join("pot"),
        &a,
        "pot",
        &["--seed", "5", "--shoots", "1,3", "--points", "30000"],
    );
    ok(&a, &["derive", "growth", "--site", "pot", STATIC], 0);
    let rows = metrics(&a, "pot");
    assert_eq!(rows.len(), 2);
    let script = d.path().join("morphology.py");
    std::fs::write(&script, MORPHOLOGY_REFERENCE).unwrap();
    for r in &rows {
        let t = r["timestep"].as_i64().unwrap() as i32;
        let pts = d.path().join(format!("t{t}.parquet"));
        export_points(&a, "pot", t, &pts);
        let free_box = ["x", "y", "z"].map(|a| f(r, &format!("morph_free_box_{a}_m")).to_string());
        let out = run_py(
            &py,
            &[
                script.as_os_str(),
                pts.as_os_str(),
                "0.01".as_ref(),
                "0.125".as_ref(),
                free_box.join(",").as_ref(),
            ],
        );
        let want: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let n = want["voxels"].as_f64().unwrap();
        let close = |k: &str, w: f64, tol: f64| {
            let g = f(r, k);
            assert!(
                (g - w).abs() <= tol * w.abs().max(1.0),
                "timestep {t}: {k} {g} against {w}"
            );
        };
        close("morph_clusters", want["clusters"].as_f64().unwrap(), 0.0);
        close(
            "morph_largest_cluster_share",
            want["largest"].as_f64().unwrap() / n,
            1e-12,
        );
        close(
            "morph_boundary_m2",
            want["faces"].as_f64().unwrap() * 1e-4,
            1e-9,
        );
        close(
            "morph_density_local_mean",
            want["local_mean"].as_f64().unwrap(),
            1e-9,
        );
        close(
            "morph_heterogeneity",
            want["heterogeneity"].as_f64().unwrap(),
            1e-9,
        );
        let hull = want["hull"].as_f64().unwrap();
        close("morph_density_global", n * 1e-6 / hull, 1e-9);
        close("morph_residual_m3", hull - n * 1e-6, 1e-9);
        // The largest free box is free, and no box one voxel longer on any axis is.
        let span = want["span"].as_array().unwrap();
        assert!(
            span.iter().all(|s| s.as_i64() < Some(64)),
            "cells are voxels: {span:?}"
        );
        assert!(f(r, "morph_free_box_m3") > 0.0, "timestep {t}");
        assert_eq!(
            want["box_fits"], true,
            "timestep {t}: the box {free_box:?} is not free"
        );
        assert_eq!(
            want["grown_fits"],
            serde_json::json!([false, false, false]),
            "timestep {t}"
        );
    }
}
