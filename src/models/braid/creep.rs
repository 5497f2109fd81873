//! Settling under self-weight (Fig. 46): tip deflection over time fitted by two creep laws,
//! chosen between by AIC.
//!
//! - Burgers (a Maxwell and a Kelvin–Voigt element in series, under a constant load):
//!   δ(t) = δ₀ + a (1 − e^(−t/τ)) + b t.
//! - Power law (Findley): δ(t) = δ₀ + a tⁿ.
//!
//! Each is started from the best point of a grid over its one nonlinear parameter (τ or n,
//! where the rest is a linear least-squares problem), then refined by Levenberg–Marquardt.

use super::lsq::{self, NotConverged};
use serde::Serialize;

/// A creep law fitted to a deflection history (times in days, deflections in mm).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LawFit {
    pub law: &'static str,
    /// Named parameters: burgers d0_mm, a_mm, tau_days, b_mm_per_day; power d0_mm, a_mm, n.
    pub params: Vec<(&'static str, f64)>,
    pub rss_mm2: f64,
    pub rms_mm: f64,
    /// Akaike's criterion, n ln(RSS/n) + 2k; and with the small-sample correction.
    pub aic: f64,
    pub aicc: f64,
}

impl LawFit {
    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.iter().find(|p| p.0 == name).map(|p| p.1)
    }
}

/// Both laws and the one AIC prefers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Settling {
    pub records: usize,
    pub burgers: LawFit,
    pub power: LawFit,
    pub chosen: &'static str,
    /// exp((AIC_min − AIC_other)/2): how likely the other law is, relative to the chosen one.
    pub other_relative_likelihood: f64,
}

/// Why settling could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettlingError {
    #[error(
        "{0} records of the braid; fitting both creep laws needs at least 6 at distinct times"
    )]
    TooFew(usize),
    #[error("the {law} law: {source}")]
    Fit {
        law: &'static str,
        source: NotConverged,
    },
}

pub fn burgers(p: &[f64], t: f64) -> f64 {
    p[0] + p[1] * (1.0 - (-t / p[2]).exp()) + p[3] * t
}

pub fn power(p: &[f64], t: f64) -> f64 {
    p[0] + p[1] * t.max(0.0).powf(p[2])
}

/// Linear least squares of `y` on the columns `x` (few columns; normal equations).
fn linear(cols: &[Vec<f64>], y: &[f64]) -> Option<(Vec<f64>, f64)> {
    let k = cols.len();
    let a = nalgebra::DMatrix::from_fn(y.len(), k, |i, j| cols[j][i]);
    let b = nalgebra::DVector::from_column_slice(y);
    let svd = a.clone().svd(true, true);
    let x = svd.solve(&b, 1e-12).ok()?;
    let r = &a * &x - b;
    Some((x.iter().copied().collect(), r.norm_squared()))
}

fn criteria(rss: f64, n: usize, k: usize) -> (f64, f64) {
    let nf = n as f64;
    let aic = nf * (rss.max(1e-300) / nf).ln() + 2.0 * k as f64;
    let aicc = aic + 2.0 * (k * (k + 1)) as f64 / (n as f64 - k as f64 - 1.0).max(1.0);
    (aic, aicc)
}

/// Fits both laws to `(t_days, deflection_mm)`.
pub fn fit(records: &[(f64, f64)]) -> Result<Settling, SettlingError> {
    let mut times: Vec<f64> = records.iter().map(|r| r.0).collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    if records.len() < 6 || times.len() < 6 {
        return Err(SettlingError::TooFew(records.len()));
    }
    let span = times[times.len() - 1] - times[0];
    let (t, y): (Vec<f64>, Vec<f64>) = records.iter().map(|r| (r.0 - times[0], r.1)).unzip();
    let n = t.len();
    let ones = vec![1.0; n];
    // Burgers: τ on a log grid from a thousandth of the span to ten spans.
    let mut best: Option<(f64, Vec<f64>)> = None;
    for g in 0..=60 {
        let tau = span * 10f64.powf(-3.0 + 4.0 * g as f64 / 60.0);
        let kv: Vec<f64> = t.iter().map(|&x| 1.0 - (-x / tau).exp()).collect();
        if let Some((c, rss)) = linear(&[ones.clone(), kv, t.clone()], &y) {
            if best.as_ref().is_none_or(|b| rss < b.0) {
                best = Some((rss, vec![c[0], c[1], tau.ln(), c[2]]));
            }
        }
    }
    let start = best.map(|b| b.1).unwrap_or(vec![0.0, 0.0, span.ln(), 0.0]);
    let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-9);
    let res = |p: &[f64]| {
        let q = [p[0], p[1], p[2].exp(), p[3]];
        Some(
            t.iter()
                .zip(&y)
                .map(|(&x, &v)| burgers(&q, x) - v)
                .collect(),
        )
    };
    let b = lsq::fit(
        &res,
        &start,
        &[1e-6 * scale, 1e-6 * scale, 1e-6, 1e-6 * scale / span],
    )
    .map_err(|source| SettlingError::Fit {
        law: "burgers",
        source,
    })?;
    let (aic, aicc) = criteria(b.rss, n, 4);
    let burgers_fit = LawFit {
        law: "burgers",
        params: vec![
            ("d0_mm", b.params[0]),
            ("a_mm", b.params[1]),
            ("tau_days", b.params[2].exp()),
            ("b_mm_per_day", b.params[3]),
        ],
        rss_mm2: b.rss,
        rms_mm: (b.rss / n as f64).sqrt(),
        aic,
        aicc,
    };
    // Power law: n on a grid over (0, 1.5].
    let mut best: Option<(f64, Vec<f64>)> = None;
    for g in 1..=75 {
        let e = 0.02 * g as f64;
        let tn: Vec<f64> = t.iter().map(|&x| x.powf(e)).collect();
        if let Some((c, rss)) = linear(&[ones.clone(), tn], &y) {
            if best.as_ref().is_none_or(|b| rss < b.0) {
                best = Some((rss, vec![c[0], c[1], e]));
            }
        }
    }
    let start = best.map(|b| b.1).unwrap_or(vec![0.0, 0.0, 0.5]);
    let res = |p: &[f64]| {
        (p[2] > 0.0).then(|| t.iter().zip(&y).map(|(&x, &v)| power(p, x) - v).collect())
    };
    let p = lsq::fit(&res, &start, &[1e-6 * scale, 1e-6 * scale, 1e-6]).map_err(|source| {
        SettlingError::Fit {
            law: "power",
            source,
        }
    })?;
    let (aic, aicc) = criteria(p.rss, n, 3);
    let power_fit = LawFit {
        law: "power",
        params: vec![
            ("d0_mm", p.params[0]),
            ("a_mm", p.params[1]),
            ("n", p.params[2]),
        ],
        rss_mm2: p.rss,
        rms_mm: (p.rss / n as f64).sqrt(),
        aic,
        aicc,
    };
    let (chosen, other) = if burgers_fit.aic < power_fit.aic {
        ("burgers", power_fit.aic - burgers_fit.aic)
    } else {
        ("power", burgers_fit.aic - power_fit.aic)
    };
    Ok(Settling {
        records: n,
        burgers: burgers_fit,
        power: power_fit,
        chosen,
        other_relative_likelihood: (-other / 2.0).exp(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn history(law: &str, p: &[f64], seed: u64) -> Vec<(f64, f64)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 0.05).unwrap();
        (0..30)
            .map(|i| {
                // Counted from the first record (fabrication), as `fit` counts.
                let jitter = if i == 0 {
                    0.0
                } else {
                    rng.random_range(0.0..0.2)
                };
                let t = 180.0 * (i as f64 / 29.0).powf(1.5) + jitter;
                let v = if law == "burgers" {
                    burgers(p, t)
                } else {
                    power(p, t)
                };
                (t, v + noise.sample(&mut rng))
            })
            .collect()
    }

    #[test]
    fn each_law_is_recovered_and_chosen_for_histories_it_made() {
        for (law, truth, seed) in [
            ("burgers", vec![0.5, 12.0, 20.0, 0.05], 1),
            ("burgers", vec![0.0, 25.0, 45.0, 0.02], 2),
            ("power", vec![0.3, 4.0, 0.35], 3),
            ("power", vec![0.0, 1.5, 0.6], 4),
        ] {
            let s = fit(&history(law, &truth, seed)).unwrap();
            assert_eq!(s.chosen, law, "{law} {truth:?}: {s:?}");
            let f = if law == "burgers" {
                &s.burgers
            } else {
                &s.power
            };
            assert!(f.rms_mm < 0.07, "{law}: rms {}", f.rms_mm);
            let key = if law == "burgers" { "tau_days" } else { "n" };
            let want = truth[2];
            let got = f.param(key).unwrap();
            assert!(
                (got - want).abs() < 0.15 * want,
                "{law}: {key} {got} against {want}"
            );
        }
    }

    #[test]
    fn too_few_records_are_refused() {
        let h: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        assert_eq!(fit(&h), Err(SettlingError::TooFew(5)));
    }
}
