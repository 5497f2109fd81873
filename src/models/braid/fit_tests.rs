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
