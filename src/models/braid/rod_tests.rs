//! Unit tests of the discrete rod against the closed-form elastica (Carlson's elliptic integrals).

use super::*;

/// Carlson's symmetric integrals by duplication (the reference's elliptic integrals).
fn carlson_rf(mut x: f64, mut y: f64, mut z: f64) -> f64 {
    loop {
        let (sx, sy, sz) = (x.sqrt(), y.sqrt(), z.sqrt());
        let l = sx * sy + sy * sz + sz * sx;
        (x, y, z) = ((x + l) / 4.0, (y + l) / 4.0, (z + l) / 4.0);
        let a = (x + y + z) / 3.0;
        let (dx, dy, dz) = (1.0 - x / a, 1.0 - y / a, 1.0 - z / a);
        if dx.abs().max(dy.abs()).max(dz.abs()) < 1e-4 {
            let (e2, e3) = (dx * dy - dz * dz, dx * dy * dz);
            return (1.0 - e2 / 10.0 + e3 / 14.0 + e2 * e2 / 24.0 - 3.0 * e2 * e3 / 44.0)
                / a.sqrt();
        }
    }
}

fn carlson_rd(mut x: f64, mut y: f64, mut z: f64) -> f64 {
    let (mut sum, mut fac) = (0.0, 1.0);
    loop {
        let (sx, sy, sz) = (x.sqrt(), y.sqrt(), z.sqrt());
        let l = sx * sy + sy * sz + sz * sx;
        sum += fac / (sz * (z + l));
        fac /= 4.0;
        (x, y, z) = ((x + l) / 4.0, (y + l) / 4.0, (z + l) / 4.0);
        let a = (x + y + 3.0 * z) / 5.0;
        let (dx, dy, dz) = (1.0 - x / a, 1.0 - y / a, 1.0 - z / a);
        if dx.abs().max(dy.abs()).max(dz.abs()) < 1e-4 {
            let ea = dx * dy;
            let eb = dz * dz;
            let (ec, ed, ee) = (ea - eb, ea - 6.0 * eb, ea - 6.0 * eb + 2.0 * (ea - eb));
            let s = 1.0
                + ed * (-3.0 / 14.0 + 9.0 / 88.0 * ed - 4.5 / 26.0 * dz * ee)
                + dz * (ee / 6.0 + dz * (-9.0 / 22.0 * ec + dz * 3.0 / 26.0 * ea));
            return 3.0 * sum + fac * s / (a * a.sqrt());
        }
    }
}

/// Incomplete elliptic integrals of the first and second kind, F(φ, k) and E(φ, k).
fn ellip_f(phi: f64, k: f64) -> f64 {
    let (s, c) = phi.sin_cos();
    s * carlson_rf(c * c, 1.0 - k * k * s * s, 1.0)
}

fn ellip_e(phi: f64, k: f64) -> f64 {
    let (s, c) = phi.sin_cos();
    let q = 1.0 - k * k * s * s;
    s * carlson_rf(c * c, q, 1.0) - k * k * s * s * s * carlson_rd(c * c, q, 1.0) / 3.0
}

#[test]
fn the_elliptic_integrals_match_tabulated_values() {
    let h = std::f64::consts::FRAC_PI_2;
    let k = std::f64::consts::FRAC_1_SQRT_2;
    assert!((ellip_f(h, k) - 1.854_074_677_301_372).abs() < 1e-13);
    assert!((ellip_e(h, k) - 1.350_643_881_047_675).abs() < 1e-13);
    // F(π/4, 0.5) and E(π/4, 0.5) (scipy's ellipkinc and ellipeinc, m = 0.25).
    assert!((ellip_f(h / 2.0, 0.5) - 0.804_366_101_232_065_4).abs() < 1e-12);
    assert!((ellip_e(h / 2.0, 0.5) - 0.767_195_985_711_122_6).abs() < 1e-12);
}

/// The closed-form tip of a cantilever of length 1 clamped along +x under a tip force
/// perpendicular to it, α = PL²/EI (Bisshopp & Drucker 1945): (x along the axis, deflection).
fn closed_form_tip(alpha: f64) -> (f64, f64) {
    let shape = |t0: f64| {
        let k = ((1.0 + t0.sin()) / 2.0).sqrt();
        let psi = (1.0 / (k * std::f64::consts::SQRT_2)).asin();
        (k, psi)
    };
    let f = |t0: f64| {
        let (k, psi) = shape(t0);
        ellip_f(std::f64::consts::FRAC_PI_2, k) - ellip_f(psi, k) - alpha.sqrt()
    };
    // θ₀ by bisection: f falls from √α-ish to −√α as θ₀ goes from 0 to π/2.
    let (mut lo, mut hi) = (1e-12, std::f64::consts::FRAC_PI_2 - 1e-12);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let t0 = 0.5 * (lo + hi);
    let (k, psi) = shape(t0);
    let x = (2.0 * t0.sin() / alpha).sqrt();
    let e = ellip_e(std::f64::consts::FRAC_PI_2, k) - ellip_e(psi, k);
    (x, 1.0 - 2.0 / alpha.sqrt() * e)
}

fn straight(segments: usize, length_mm: f64, ei: f64) -> Rod {
    let nodes: Vec<Xy> = (0..=segments)
        .map(|i| (length_mm * i as f64 / segments as f64, 0.0))
        .collect();
    Rod::through(&nodes, ei)
}

#[test]
fn a_tip_loaded_cantilever_matches_the_closed_form_elastica_within_a_tenth_of_a_percent() {
    let (length, ei) = (300.0, 2.0e5);
    for alpha in [0.2, 1.0, 3.0, 6.0, 10.0] {
        let p = alpha * ei / (length * length);
        let rod = straight(120, length, ei);
        let shape = rod
            .solve(&[PointLoad {
                node: 120,
                force_n: (0.0, -p),
            }])
            .expect("an equilibrium");
        let tip = shape.nodes_mm[120];
        let (x, d) = closed_form_tip(alpha);
        let err = ((tip.0 / length - x).powi(2) + (-tip.1 / length - d).powi(2)).sqrt();
        let reach = (x * x + d * d).sqrt();
        assert!(
            err < 1e-3 * reach,
            "α {alpha}: tip ({:.5}, {:.5}) against ({x:.5}, {d:.5}), error {:.2e} of the tip",
            tip.0 / length,
            -tip.1 / length,
            err / reach
        );
        if alpha >= 10.0 {
            assert!(shape.angle_rad[119] < -1.3, "a bend near 90°");
        }
    }
}

#[test]
fn the_discrete_rod_converges_to_the_elastica_as_segments_shrink() {
    let (length, ei, alpha) = (1.0, 1.0, 4.0);
    let (x, d) = closed_form_tip(alpha);
    let err = |n: usize| {
        let s = straight(n, length, ei)
            .solve(&[PointLoad {
                node: n,
                force_n: (0.0, -alpha),
            }])
            .unwrap();
        let t = s.nodes_mm[n];
        ((t.0 - x).powi(2) + (-t.1 - d).powi(2)).sqrt()
    };
    let (e20, e40) = (err(20), err(40));
    // Second order: halving the segments quarters the error.
    assert!(e40 < e20 / 3.0, "errors {e20:.2e} then {e40:.2e}");
}

#[test]
fn a_rod_with_no_load_keeps_its_rest_shape_and_a_load_does_work() {
    let nodes: Vec<Xy> = (0..=10)
        .map(|i| {
            let s = i as f64 * 0.1;
            (20.0 * s.sin(), -30.0 * s)
        })
        .collect();
    let rod = Rod::through(&nodes, 5e3);
    let rest = rod.solve(&[]).unwrap();
    for (a, b) in rest.nodes_mm.iter().zip(&nodes) {
        assert!((a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9);
    }
    let loaded = rod
        .solve(&[PointLoad {
            node: 10,
            force_n: (3.0, 0.0),
        }])
        .unwrap();
    assert!(loaded.nodes_mm[10].0 > rest.nodes_mm[10].0 + 1.0);
    assert!(
        loaded.energy_n_mm < 0.0,
        "the load's work exceeds the stored energy"
    );
    // Arc length is kept (inextensible).
    let len = |s: &Shape| {
        s.nodes_mm
            .windows(2)
            .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
            .sum::<f64>()
    };
    assert!((len(&loaded) - len(&rest)).abs() < 1e-9);
}

#[test]
fn self_weight_bends_a_horizontal_cantilever_as_the_small_deflection_formula_says() {
    // δ = wL⁴/8EI for a uniform load w (N/mm), when the deflection is small.
    let (length, ei, w) = (100.0, 1e7, 0.01);
    let mut rod = straight(100, length, ei);
    rod.weight_n = vec![w * length / 100.0; 100];
    rod.gravity = (0.0, -1.0);
    let s = rod.solve(&[]).unwrap();
    let want = w * length.powi(4) / (8.0 * ei);
    let got = -s.nodes_mm[100].1;
    assert!((got - want).abs() < 2e-3 * want, "{got} against {want}");
}

#[test]
fn a_point_load_within_the_rod_leaves_the_part_beyond_it_straight() {
    let rod = straight(40, 200.0, 1e5);
    let s = rod
        .solve(&[PointLoad {
            node: 20,
            force_n: (0.0, 8.0),
        }])
        .unwrap();
    for i in 20..40 {
        assert!((s.angle_rad[i] - s.angle_rad[19]).abs() < 1e-12);
    }
    assert!(s.angle_rad[19] > 0.3);
}
