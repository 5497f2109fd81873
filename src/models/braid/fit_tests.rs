//! Unit tests of the braid fit: load tests made with a finer rod, fitted back (EI, the set).

use super::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// A load test made with a finer rod than the fit's: a slightly curved upright braid of 16
/// markers 12 mm apart, pulled sideways at its tip up to `peak_n` and back, with a set `rho`
/// after the peak; marker noise σ `noise_mm`; `hide` markers hidden in every loaded frame.
fn load_test(
    ei: f64,
    peak_n: f64,
    rho: f64,
    noise_mm: f64,
    hide: &[i32],
) -> (Observation, Vec<Observation>) {
    let centre: Vec<Xy> = (0..=300)
        .map(|i| {
            let s = i as f64 / 300.0 * 180.0;
            (50.0 + 4.0 * (s / 60.0).sin(), 250.0 - s)
        })
        .collect();
    let fine = Rod::through(&centre, ei);
    let pull = PointLoad {
        node: 300,
        force_n: (peak_n, 0.0),
    };
    let peak = fine.solve(&[pull]).unwrap();
    let mut set = fine.clone();
    for (r, p) in set.rest_rad.iter_mut().zip(&peak.angle_rad) {
        *r += rho * (p - *r);
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let noise = Normal::new(0.0, noise_mm.max(1e-12)).unwrap();
    let markers = |s: &Shape, hidden: &[i32], rng: &mut rand::rngs::StdRng| -> Vec<(i32, Xy)> {
        (0..16)
            .filter(|id| !hidden.contains(id))
            .map(|id| {
                let p = s.nodes_mm[id as usize * 20];
                (id, (p.0 + noise.sample(rng), p.1 + noise.sample(rng)))
            })
            .collect()
    };
    let reference = Observation {
        frame: 0,
        force_n: 0.0,
        markers: markers(&fine.solve(&[]).unwrap(), &[], &mut rng),
    };
    let mut frames = vec![];
    for f in 1..=40 {
        let up = f <= 20;
        let force = peak_n
            * if up {
                f as f64 / 20.0
            } else {
                (40 - f) as f64 / 20.0
            };
        let rod = if up { &fine } else { &set };
        let s = rod
            .solve(&[PointLoad {
                node: 300,
                force_n: (force, 0.0),
            }])
            .unwrap();
        let hidden = if force > 0.0 { hide } else { &[] };
        frames.push(Observation {
            frame: f,
            force_n: force,
            markers: markers(&s, hidden, &mut rng),
        });
    }
    (reference, frames)
}

/// The unloaded reference and 20 frames of `rod` pulled at its tip along x by up to
/// `peak_n` (negative: the other way), 16 noise-free markers every 20 nodes.
fn tip_ramp(rod: &Rod, rest: &Shape, peak_n: f64) -> (Observation, Vec<Observation>) {
    let markers = |s: &Shape| -> Vec<(i32, Xy)> {
        (0..16)
            .map(|id| (id, s.nodes_mm[id as usize * 20]))
            .collect()
    };
    let reference = Observation {
        frame: 0,
        force_n: 0.0,
        markers: markers(rest),
    };
    let frames = (1..=20)
        .map(|f| {
            let force = peak_n * f as f64 / 20.0;
            let s = rod
                .solve(&[PointLoad {
                    node: 300,
                    force_n: (force, 0.0),
                }])
                .unwrap();
            Observation {
                frame: f,
                force_n: force.abs(),
                markers: markers(&s),
            }
        })
        .collect();
    (reference, frames)
}

#[test]
fn stiffness_and_set_are_recovered_from_a_load_test_at_a_large_bend() {
    // α = F L²/EI = 4 at the peak: the tip turns by about 75°.
    let ei = 4.0e4;
    let (reference, frames) = load_test(ei, 4.0 * ei / 180.0f64.powi(2), 0.2, 0.0, &[]);
    let fit = fit(&reference, &frames, &LoadSetup::default()).unwrap();
    // The reference's marker polyline is a chord approximation of the curved rod.
    assert!(
        (fit.ei_n_mm2 / ei - 1.0).abs() < 0.01,
        "EI {} against {ei}",
        fit.ei_n_mm2
    );
    let rho = fit.residual_fraction.unwrap();
    assert!((rho - 0.2).abs() < 0.01, "ρ {rho}");
    assert!(fit.residual_tip_mm.unwrap() > 10.0);
    assert!(fit.ei_ci95_n_mm2[0] < fit.ei_n_mm2 && fit.ei_n_mm2 < fit.ei_ci95_n_mm2[1]);
    assert_eq!((fit.loading_frames, fit.unloading_frames), (20, 20));
    assert_eq!(fit.peak_frame, 20);
    assert!(fit.rms_mm < 0.5, "rms {}", fit.rms_mm);
}

#[test]
fn noise_and_hidden_markers_leave_the_stiffness_within_a_few_percent() {
    let ei = 2.5e4;
    let peak = 5.0 * ei / 180.0f64.powi(2);
    let (reference, frames) = load_test(ei, peak, 0.0, 0.3, &[7, 12]);
    let fit = fit(&reference, &frames, &LoadSetup::default()).unwrap();
    assert!(
        (fit.ei_n_mm2 / ei - 1.0).abs() < 0.02,
        "EI {} against {ei}",
        fit.ei_n_mm2
    );
    let [lo, hi] = fit.ei_ci95_n_mm2;
    assert!(
        lo < fit.ei_n_mm2 && fit.ei_n_mm2 < hi && hi / lo < 1.1,
        "{lo} {hi}"
    );
    assert!(fit
        .frames
        .iter()
        .filter(|f| f.force_n > 0.0)
        .all(|f| f.markers == 14));
}

#[test]
fn a_load_test_without_a_load_or_markers_is_refused() {
    let (reference, frames) = load_test(1e4, 1.0, 0.0, 0.0, &[]);
    let unloaded: Vec<Observation> = frames
        .iter()
        .map(|o| Observation {
            force_n: 0.01,
            ..o.clone()
        })
        .collect();
    assert!(matches!(
        fit(&reference, &unloaded, &LoadSetup::default()),
        Err(FitError::NoLoaded { frame: 0, .. })
    ));
    let two = Observation {
        markers: reference.markers[..2].to_vec(),
        ..reference.clone()
    };
    assert!(matches!(
        fit(&two, &frames, &LoadSetup::default()),
        Err(FitError::TooFewMarkers { frame: 0, found: 2 })
    ));
    let far = LoadSetup {
        attach_mm: Some(500.0),
        ..LoadSetup::default()
    };
    assert!(matches!(
        fit(&reference, &frames, &far),
        Err(FitError::AttachOff { .. })
    ));
}

#[test]
fn two_regions_of_different_stiffness_are_told_apart() {
    // A braid twice as stiff in its lower half (fibreglass rods end halfway), 16 markers.
    let centre: Vec<Xy> = (0..=300)
        .map(|i| (50.0, 250.0 - i as f64 / 300.0 * 180.0))
        .collect();
    let mut fine = Rod::through(&centre, 1.0);
    let (lower, upper) = (6.0e4, 3.0e4);
    fine.ei_n_mm2 = (0..300)
        .map(|k| if k < 150 { lower } else { upper })
        .collect();
    let peak = 3.0 * upper / 180.0f64.powi(2);
    let (reference, frames) = tip_ramp(&fine, &fine.solve(&[]).unwrap(), peak);
    let setup = LoadSetup {
        regions: 2,
        ..LoadSetup::default()
    };
    let fit = fit(&reference, &frames, &setup).unwrap();
    let ei = &fit.ei_by_region_n_mm2;
    assert!(
        (ei[0] / lower - 1.0).abs() < 0.02,
        "lower {} against {lower}",
        ei[0]
    );
    assert!(
        (ei[1] / upper - 1.0).abs() < 0.02,
        "upper {} against {upper}",
        ei[1]
    );
    // One region for the whole braid fits worse.
    let one = super::fit(&reference, &frames, &LoadSetup::default()).unwrap();
    assert!(
        one.rms_mm > 5.0 * fit.rms_mm,
        "{} against {}",
        one.rms_mm,
        fit.rms_mm
    );
}

#[test]
fn a_leaning_braid_under_its_own_weight_is_fitted_with_the_weight_counted_once() {
    // A straight braid leaning 35° from upright (y grows downwards, gravity along +y),
    // 0.004 N/mm; the reference is its shape under its weight alone.
    let lean = 35f64.to_radians();
    let centre: Vec<Xy> = (0..=300)
        .map(|i| {
            let s = i as f64 / 300.0 * 180.0;
            (50.0 + s * lean.sin(), 250.0 - s * lean.cos())
        })
        .collect();
    let ei = 3.0e4;
    let w = 0.004;
    let mut truth = Rod::through(&centre, ei);
    truth.weight_n = truth.length_mm.iter().map(|h| h * w).collect();
    let rest = truth.solve(&[]).unwrap();
    let sag = (rest.nodes_mm[300].0 - centre[300].0).hypot(rest.nodes_mm[300].1 - centre[300].1);
    assert!(sag > 5.0, "the weight bends it: {sag} mm");
    // Pulled towards −x: along 180°.
    let peak = 2.0 * ei / 180.0f64.powi(2);
    let (reference, frames) = tip_ramp(&truth, &rest, -peak);
    let setup = LoadSetup {
        pull_angle_deg: 180.0,
        weight_n_per_mm: w,
        ..LoadSetup::default()
    };
    let with = fit(&reference, &frames, &setup).unwrap();
    assert!(
        (with.ei_n_mm2 / ei - 1.0).abs() < 0.01,
        "EI {} against {ei}",
        with.ei_n_mm2
    );
    let without = fit(
        &reference,
        &frames,
        &LoadSetup {
            weight_n_per_mm: 0.0,
            ..setup
        },
    )
    .unwrap();
    assert!(
        (without.ei_n_mm2 / ei - 1.0).abs() > 3.0 * (with.ei_n_mm2 / ei - 1.0).abs(),
        "leaving the weight out is worse: {} against {}",
        without.ei_n_mm2,
        with.ei_n_mm2
    );
}
