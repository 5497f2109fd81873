//! Alignment accurate by default (issue 37, item 2): a plant pair whose second timestep is
//! moved by a known motion of about 2° and 2 cm (tests/tools/synth_growth.py, the same
//! samples as an unmoved pair), registered with every default of `derive growth --align icp`
//! left alone, against the unmoved truth and against Open3D's point-to-plane ICP on the same
//! static region (tests/tools/peer_icp_open3d.py).

use crate::common::*;
use crate::growth::{export_points, f, metrics, residual, synth_site, STATIC};

/// Degrees about x, y, z, then mm: 1.98° and 20.1 mm.
const MOTION: &str = "1.2,-0.9,1.3,12,-14,8";

#[test]
fn defaults_undo_a_two_degree_two_centimetre_motion_as_open3d_does() {
    let (py, tools) = peers();
    let d = tempfile::tempdir().unwrap();
    // Two archives: the first timesteps are the same file, which one archive ingests once.
    std::fs::create_dir(d.path().join("unmoved")).unwrap();
    let (unmoved, a) = (init(&d.path().join("unmoved")), init(d.path()));
    let common = ["--seed", "7", "--shoots", "2,3"];
    let still = [&common[..], &["--motion", "0,0,0,0,0,0"]].concat();
    synth_site(&py, &d.path().join("still"), &unmoved, "still", &still);
    let moved = [&common[..], &["--motion", MOTION]].concat();
    let truth = synth_site(&py, &d.path().join("moved"), &a, "moved", &moved);
    ok(&unmoved, &["derive", "growth", "--site", "still"], 0);
    ok(
        &a,
        &[
            "derive", "growth", "--site", "moved", "--align", "icp", STATIC,
        ],
        0,
    );
    let (want, got) = (&metrics(&unmoved, "still")[1], &metrics(&a, "moved")[1]);
    // The aligned change is the unmoved change.
    for k in ["c2c_mean_m", "c2c_p95_m", "c2c_max_m"] {
        let off = f(got, k) / f(want, k) - 1.0;
        eprintln!(
            "{k}: aligned {} against unmoved {} ({:+.4} %)",
            f(got, k),
            f(want, k),
            100.0 * off
        );
        assert!(off.abs() < 0.005, "{k} {:.3} % off", 100.0 * off);
    }
    // The motion is recovered.
    let to_first = &truth["timesteps"][1]["to_first"];
    let (angle_deg, shift_m) = residual(got["align_matrix_json"].as_str().unwrap(), to_first);
    eprintln!("florarch: {angle_deg:.5}°, {:.4} mm off the motion ({} iterations, {} of {} points paired, RMS {} m)", shift_m * 1000.0, got["align_iterations"], got["align_pairs"], got["align_points"], got["align_rms_m"]);
    assert!(
        angle_deg < 0.01 && shift_m < 0.0001,
        "{angle_deg}° {shift_m} m"
    );
    // Every static point registered (fewer than the budget), most of them paired.
    let points = f(got, "align_points");
    assert!(
        points > 10_000.0 && f(got, "align_pairs") > 0.5 * points,
        "{got}"
    );
    // Its uncertainty is stated, and is what M3C2's level of detection adds (the first
    // timestep is the reference: 0).
    let u = f(got, "align_uncertainty_m");
    assert!(u > 0.0 && u < 0.0001, "uncertainty {u}");
    assert_eq!(f(&metrics(&a, "moved")[0], "align_uncertainty_m"), 0.0);
    assert!((f(got, "m3c2_registration_error_m") - u).abs() < 1e-12);
    assert!(
        f(got, "align_sigma_rotation_deg") < 0.01 && f(got, "align_sigma_translation_m") < 0.0001
    );
    // Open3D on the same static region, at full resolution too.
    let (t0, t1) = (d.path().join("t0.parquet"), d.path().join("t1.parquet"));
    export_points(&a, "moved", 0, &t0);
    export_points(&a, "moved", 1, &t1);
    let region = STATIC.replace("--static-region=", "--box=");
    let out = run_py(
        &py,
        &[
            tools.join("peer_icp_open3d.py").as_os_str(),
            t1.as_os_str(),
            t0.as_os_str(),
            std::ffi::OsStr::new(&region),
        ],
    );
    let peer: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let (peer_angle, peer_shift) = residual(&peer["matrix"].to_string(), to_first);
    eprintln!(
        "Open3D: {peer_angle:.5}°, {:.4} mm off the motion ({} source points, {:.2} s)",
        peer_shift * 1000.0,
        peer["source_points"],
        f(&peer, "seconds")
    );
    // Both register the same static points: florarch's count is Open3D's.
    assert_eq!(points as u64, peer["source_points"].as_u64().unwrap());
    // florarch is about as close to the truth as Open3D (or both are far inside the goal).
    assert!(
        angle_deg <= 2.0 * peer_angle + 0.002 && shift_m <= 2.0 * peer_shift + 0.00002,
        "florarch {angle_deg}° {shift_m} m, Open3D {peer_angle}° {peer_shift} m"
    );
}
