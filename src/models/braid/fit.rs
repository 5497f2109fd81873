//! A load test fitted: the rod through the reference frame's markers, its bending stiffness
//! from the loading frames' marker positions, the residual deformation from the unloading
//! frames'.
//!
//! Residual deformation is a set: after the peak the rod's rest shape has moved a fraction ρ of
//! the way from the reference to the peak's shape, ψ' = ψ + ρ (φ_peak − ψ); the unloading
//! frames bend that rest shape with the same EI, and at no load it stays ρ of the peak's
//! deflection away from the reference (position 3 of Fig. 47).

use super::lsq::{self, NotConverged};
use super::rod::{PointLoad, Rod, Shape, Xy};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// One frame's markers (id, position in mm) and load.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub frame: i32,
    pub force_n: f64,
    pub markers: Vec<(i32, Xy)>,
}

/// How the load test is set up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoadSetup {
    /// Arc length of the string's attachment from the base (None: the last marker).
    pub attach_mm: Option<f64>,
    /// Direction the string pulls in, in the markers' mm coordinates (0° = +x).
    pub pull_angle_deg: f64,
    /// Frames at or below this load are unloaded.
    pub unloaded_n: f64,
    /// Regions of the rod (equal arc lengths from the base) with their own EI.
    pub regions: usize,
    /// Self-weight per mm of rod, acting along +y (down in image coordinates); 0 for none.
    pub weight_n_per_mm: f64,
    /// Segments of the discrete rod (about; a whole number per marker interval).
    pub segments: usize,
    /// Worker threads over the frames.
    #[serde(skip, default = "crate::pool::cores")]
    pub threads: usize,
}

impl Default for LoadSetup {
    fn default() -> Self {
        LoadSetup {
            attach_mm: None,
            pull_angle_deg: 0.0,
            unloaded_n: 0.05,
            regions: 1,
            weight_n_per_mm: 0.0,
            segments: 120,
            threads: crate::pool::cores(),
        }
    }
}

/// How one frame is fitted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameFit {
    pub frame: i32,
    pub force_n: f64,
    /// loading (up to the peak load) or unloading (after it).
    pub phase: &'static str,
    pub markers: usize,
    pub rms_mm: f64,
}

/// What the fit found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BraidFit {
    /// EI of the whole rod (the first region's with several).
    pub ei_n_mm2: f64,
    pub ei_ci95_n_mm2: [f64; 2],
    pub ei_by_region_n_mm2: Vec<f64>,
    pub ei_ci95_by_region_n_mm2: Vec<[f64; 2]>,
    /// ρ, null without unloading frames.
    pub residual_fraction: Option<f64>,
    pub residual_fraction_ci95: Option<[f64; 2]>,
    /// Tip displacement from the reference at no load after the test (ρ's set).
    pub residual_tip_mm: Option<f64>,
    pub rms_mm: f64,
    pub frames_used: usize,
    pub loading_frames: usize,
    pub unloading_frames: usize,
    pub reference_frame: i32,
    pub peak_frame: i32,
    pub peak_force_n: f64,
    pub length_mm: f64,
    pub attach_mm: f64,
    pub evaluations: usize,
    pub frames: Vec<FrameFit>,
}

/// Why a load test cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("the reference frame {frame} has {found} markers; the rod needs at least 3")]
    TooFewMarkers { frame: i32, found: usize },
    #[error("no loaded frame (load above {unloaded_n} N) after the reference frame {frame}")]
    NoLoaded { frame: i32, unloaded_n: f64 },
    #[error("--attach-mm {attach_mm} is not on the rod (0 to {length_mm:.3} mm from the base)")]
    AttachOff { attach_mm: f64, length_mm: f64 },
    #[error("--regions {0} must be 1 or more, and at most the marker intervals")]
    Regions(usize),
    #[error("no equilibrium of the rod for frame {0}")]
    NoEquilibrium(i32),
    #[error("fitting {what}: {source}")]
    NotConverged {
        what: &'static str,
        source: NotConverged,
    },
}

/// The rod of a reference frame: its nodes, where its markers and its attachment are.
#[derive(Debug, Clone)]
pub struct Model {
    pub rod: Rod,
    /// Reference marker ids in order from the base, and each one's node.
    pub marker_ids: Vec<i32>,
    pub marker_node: Vec<usize>,
    pub attach_node: usize,
    pub attach_mm: f64,
    /// Region of each segment.
    region: Vec<usize>,
    pull: Xy,
}

impl Model {
    /// The rod through `reference` (markers in order from the base).
    pub fn new(reference: &[(i32, Xy)], setup: &LoadSetup, frame: i32) -> Result<Model, FitError> {
        let m = reference.len();
        if m < 3 {
            return Err(FitError::TooFewMarkers { frame, found: m });
        }
        let mut arc = vec![0.0];
        for w in reference.windows(2) {
            let d = (w[1].1 .0 - w[0].1 .0).hypot(w[1].1 .1 - w[0].1 .1);
            arc.push(arc.last().expect("starts with 0") + d);
        }
        let length = arc[m - 1];
        let attach = setup.attach_mm.unwrap_or(length);
        if !(attach > 0.0 && attach <= length * (1.0 + 1e-12)) {
            return Err(FitError::AttachOff {
                attach_mm: attach,
                length_mm: length,
            });
        }
        if setup.regions == 0 || setup.regions > m - 1 {
            return Err(FitError::Regions(setup.regions));
        }
        let sub = setup.segments.div_ceil(m - 1).max(1);
        let (mut nodes, mut node_arc, mut marker_node) = (vec![reference[0].1], vec![0.0], vec![0]);
        for j in 0..m - 1 {
            let (a, b) = (reference[j].1, reference[j + 1].1);
            for k in 1..=sub {
                let f = k as f64 / sub as f64;
                nodes.push((a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1)));
                node_arc.push(arc[j] + f * (arc[j + 1] - arc[j]));
            }
            marker_node.push(nodes.len() - 1);
        }
        // A node where the string is tied.
        let attach_node = match node_arc.iter().position(|&s| (s - attach).abs() < 1e-9) {
            Some(i) => i,
            None => {
                let i = node_arc.partition_point(|&s| s < attach);
                let f = (attach - node_arc[i - 1]) / (node_arc[i] - node_arc[i - 1]);
                let (a, b) = (nodes[i - 1], nodes[i]);
                nodes.insert(i, (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1)));
                node_arc.insert(i, attach);
                for n in marker_node.iter_mut().filter(|n| **n >= i) {
                    *n += 1;
                }
                i
            }
        };
        let mut rod = Rod::through(&nodes, 1.0);
        rod.weight_n = rod
            .length_mm
            .iter()
            .map(|h| h * setup.weight_n_per_mm)
            .collect();
        let region = (0..rod.segments())
            .map(|k| {
                let mid = 0.5 * (node_arc[k] + node_arc[k + 1]);
                ((mid / length * setup.regions as f64) as usize).min(setup.regions - 1)
            })
            .collect();
        let a = setup.pull_angle_deg.to_radians();
        Ok(Model {
            rod,
            marker_ids: reference.iter().map(|r| r.0).collect(),
            marker_node,
            attach_node,
            attach_mm: attach,
            region,
            pull: (a.cos(), a.sin()),
        })
    }

    /// The rod with stiffness `ei` per region (relieved of its weight, see [`Rod::relieved`])
    /// and rest shape moved `rho` towards `peak`.
    pub fn rod(&self, ei: &[f64], set: Option<(f64, &Shape)>) -> Rod {
        let mut rod = self.rod.clone();
        rod.ei_n_mm2 = self.region.iter().map(|&r| ei[r]).collect();
        // The reference was recorded under the braid's weight: its rest shape is relieved of it.
        if rod.weight_n.iter().any(|w| *w > 0.0) {
            if let Ok(relieved) = rod.relieved(&[]) {
                rod = relieved;
            }
        }
        if let Some((rho, peak)) = set {
            for (rest, phi) in rod.rest_rad.iter_mut().zip(&peak.angle_rad) {
                *rest += rho * (phi - *rest);
            }
        }
        rod
    }

    pub fn load(&self, force_n: f64) -> PointLoad {
        PointLoad {
            node: self.attach_node,
            force_n: (force_n * self.pull.0, force_n * self.pull.1),
        }
    }

    /// Each marker's (id, position) in `shape`.
    pub fn markers(&self, shape: &Shape) -> Vec<(i32, Xy)> {
        self.marker_ids
            .iter()
            .zip(&self.marker_node)
            .map(|(&id, &n)| (id, shape.nodes_mm[n]))
            .collect()
    }

    /// Residuals (model − observed, x then y) of the markers `o` shows.
    fn residuals(&self, shape: &Shape, o: &Observation, out: &mut Vec<f64>) {
        for &(id, p) in &o.markers {
            if let Some(k) = self.marker_ids.iter().position(|&m| m == id) {
                let q = shape.nodes_mm[self.marker_node[k]];
                out.push(q.0 - p.0);
                out.push(q.1 - p.1);
            }
        }
    }
}

/// Equilibria of many frames, each continued from its last solution (its clamp moment, as f64
/// bits; NaN: none yet), solved on `threads` workers.
struct Frames<'a> {
    model: &'a Model,
    obs: Vec<&'a Observation>,
    last_m0: Vec<AtomicU64>,
    threads: usize,
}

impl<'a> Frames<'a> {
    fn new(model: &'a Model, obs: Vec<&'a Observation>, threads: usize) -> Self {
        let last_m0 = (0..obs.len())
            .map(|_| AtomicU64::new(f64::NAN.to_bits()))
            .collect();
        Frames {
            model,
            obs,
            last_m0,
            threads,
        }
    }

    /// Forgets the last solutions (the next solve scans every equilibrium).
    fn forget(&self) {
        for m in &self.last_m0 {
            m.store(f64::NAN.to_bits(), Ordering::Relaxed);
        }
    }

    fn shape(&self, k: usize, rod: &Rod) -> Option<Shape> {
        let load = [self.model.load(self.obs[k].force_n)];
        let guess = f64::from_bits(self.last_m0[k].load(Ordering::Relaxed));
        let s = if guess.is_nan() {
            rod.solve(&load)
        } else {
            rod.solve_near(&load, guess)
        }
        .ok()?;
        self.last_m0[k].store(s.clamp_moment_n_mm.to_bits(), Ordering::Relaxed);
        Some(s)
    }

    fn residuals(&self, rod: &Rod) -> Option<Vec<f64>> {
        let per_frame = crate::pool::parallel(self.obs.len(), self.threads, |k| {
            let s = self.shape(k, rod)?;
            let mut out = Vec::with_capacity(2 * self.obs[k].markers.len());
            self.model.residuals(&s, self.obs[k], &mut out);
            Some(out)
        });
        let mut out = Vec::new();
        for r in per_frame {
            out.extend_from_slice(&r?);
        }
        Some(out)
    }
}

fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|v| v * v).sum()
}

fn rms(r: &[f64]) -> f64 {
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2).max(1) as f64).sqrt()
}

/// Fits a load test: `reference` (unloaded, markers in order from the base) and the frames
/// after it.
pub fn fit(
    reference: &Observation,
    frames: &[Observation],
    setup: &LoadSetup,
) -> Result<BraidFit, FitError> {
    let model = Model::new(&reference.markers, setup, reference.frame)?;
    let peak = frames
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.force_n.total_cmp(&b.1.force_n).then(b.0.cmp(&a.0)))
        .map(|p| p.0)
        .filter(|&p| frames[p].force_n > setup.unloaded_n)
        .ok_or(FitError::NoLoaded {
            frame: reference.frame,
            unloaded_n: setup.unloaded_n,
        })?;
    let loading: Vec<&Observation> = frames[..=peak]
        .iter()
        .filter(|o| o.force_n > setup.unloaded_n)
        .collect();
    let unloading: Vec<&Observation> = frames[peak + 1..].iter().collect();
    let k = setup.regions;
    // EI: a start from a grid over α = F L²/EI on a few frames, then all loading frames.
    let scale = frames[peak].force_n * model.attach_mm.powi(2);
    let few: Vec<&Observation> = (0..12)
        .map(|i| loading[i * (loading.len() - 1) / 11])
        .collect();
    let coarse = Frames::new(&model, few, setup.threads);
    let mut start = scale.ln();
    let mut best = f64::INFINITY;
    for g in 0..=40 {
        // Stiff to soft, each grid point continued from the last.
        let ln_ei = scale.ln() + (4.0 - 8.0 * g as f64 / 40.0) * std::f64::consts::LN_10 / 2.0;
        if let Some(r) = coarse.residuals(&model.rod(&vec![ln_ei.exp(); k], None)) {
            let ss = sum_sq(&r);
            if ss < best {
                (best, start) = (ss, ln_ei);
            }
        }
    }
    let loaded = Frames::new(&model, loading.clone(), setup.threads);
    let residuals = |p: &[f64]| {
        let ei: Vec<f64> = p.iter().map(|v| v.exp()).collect();
        loaded.residuals(&model.rod(&ei, None))
    };
    let ei_fit = lsq::fit(&residuals, &vec![start; k], &vec![1e-5; k]).map_err(|source| {
        FitError::NotConverged {
            what: "the bending stiffness",
            source,
        }
    })?;
    let ei: Vec<f64> = ei_fit.params.iter().map(|v| v.exp()).collect();
    let ci: Vec<[f64; 2]> = ei_fit
        .params
        .iter()
        .zip(&ei_fit.std_err)
        .map(|(p, se)| [(p - 1.96 * se).exp(), (p + 1.96 * se).exp()])
        .collect();
    let loaded_rod = model.rod(&ei, None);
    let peak_shape = loaded_rod
        .solve(&[model.load(frames[peak].force_n)])
        .map_err(|_| FitError::NoEquilibrium(frames[peak].frame))?;
    let mut evaluations = ei_fit.evaluations;
    // ρ from the unloading frames, EI held.
    let (rho, rho_ci) = if unloading.is_empty() {
        (None, None)
    } else {
        let after = Frames::new(&model, unloading.clone(), setup.threads);
        let residuals = |p: &[f64]| after.residuals(&model.rod(&ei, Some((p[0], &peak_shape))));
        let mut start = (f64::INFINITY, 0.0);
        for g in 0..=12 {
            let rho = g as f64 * 0.05;
            let ss = residuals(&[rho]).map_or(f64::INFINITY, |v| sum_sq(&v));
            if ss < start.0 {
                start = (ss, rho);
            }
        }
        let start = start.1;
        after.forget();
        let f =
            lsq::fit(&residuals, &[start], &[1e-5]).map_err(|source| FitError::NotConverged {
                what: "the residual deformation",
                source,
            })?;
        evaluations += f.evaluations;
        let (r, se) = (f.params[0], f.std_err[0]);
        (Some(r), Some([r - 1.96 * se, r + 1.96 * se]))
    };
    // Per frame, with the fitted parameters.
    let set_rod = rho.map(|r| model.rod(&ei, Some((r, &peak_shape))));
    let mut per_frame = Vec::new();
    let mut all = Vec::new();
    for (phase, obs, rod) in [
        ("loading", &loading, &loaded_rod),
        (
            "unloading",
            &unloading,
            set_rod.as_ref().unwrap_or(&loaded_rod),
        ),
    ] {
        let frames = Frames::new(&model, obs.clone(), 1);
        for (i, o) in obs.iter().enumerate() {
            let s = frames
                .shape(i, rod)
                .ok_or(FitError::NoEquilibrium(o.frame))?;
            let mut r = Vec::new();
            model.residuals(&s, o, &mut r);
            all.extend_from_slice(&r);
            per_frame.push(FrameFit {
                frame: o.frame,
                force_n: o.force_n,
                phase,
                markers: r.len() / 2,
                rms_mm: rms(&r),
            });
        }
    }
    let residual_tip_mm = set_rod.as_ref().and_then(|rod| {
        let s = rod.solve(&[]).ok()?;
        let (a, b) = (*s.nodes_mm.last()?, *model.rod.rest_nodes_mm().last()?);
        Some((a.0 - b.0).hypot(a.1 - b.1))
    });
    Ok(BraidFit {
        ei_n_mm2: ei[0],
        ei_ci95_n_mm2: ci[0],
        ei_by_region_n_mm2: ei.clone(),
        ei_ci95_by_region_n_mm2: ci,
        residual_fraction: rho,
        residual_fraction_ci95: rho_ci,
        residual_tip_mm,
        rms_mm: rms(&all),
        frames_used: per_frame.len(),
        loading_frames: loading.len(),
        unloading_frames: unloading.len(),
        reference_frame: reference.frame,
        peak_frame: frames[peak].frame,
        peak_force_n: frames[peak].force_n,
        length_mm: *model.rod.arc_mm().last().expect("a rod has nodes"),
        attach_mm: model.attach_mm,
        evaluations,
        frames: per_frame,
    })
}

/// A frame's predicted shape and its markers (id, position).
pub type Prediction = (Shape, Vec<(i32, Xy)>);

/// What a prediction takes of a fit: a fresh one's, or a committed one's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted<'a> {
    pub ei_by_region_n_mm2: &'a [f64],
    pub residual_fraction: Option<f64>,
    pub peak_frame: i32,
    pub peak_force_n: f64,
}

impl BraidFit {
    pub fn fitted(&self) -> Fitted<'_> {
        Fitted {
            ei_by_region_n_mm2: &self.ei_by_region_n_mm2,
            residual_fraction: self.residual_fraction,
            peak_frame: self.peak_frame,
            peak_force_n: self.peak_force_n,
        }
    }
}

/// Predicted shapes of `frames` under the fitted parameters (for renders): each frame's
/// polyline of nodes and its markers.
pub fn predict(
    reference: &Observation,
    frames: &[Observation],
    setup: &LoadSetup,
    fit: &Fitted<'_>,
) -> Result<Vec<Prediction>, FitError> {
    let model = Model::new(&reference.markers, setup, reference.frame)?;
    let rod = model.rod(fit.ei_by_region_n_mm2, None);
    let peak = rod
        .solve(&[model.load(fit.peak_force_n)])
        .map_err(|_| FitError::NoEquilibrium(fit.peak_frame))?;
    let set = fit
        .residual_fraction
        .map(|r| model.rod(fit.ei_by_region_n_mm2, Some((r, &peak))));
    let mut after_peak = false;
    frames
        .iter()
        .map(|o| {
            let r = if after_peak {
                set.as_ref().unwrap_or(&rod)
            } else {
                &rod
            };
            after_peak |= o.frame == fit.peak_frame;
            let s = r
                .solve(&[model.load(o.force_n)])
                .map_err(|_| FitError::NoEquilibrium(o.frame))?;
            let m = model.markers(&s);
            Ok((s, m))
        })
        .collect()
}

#[cfg(test)]
#[path = "fit_tests.rs"]
mod tests;
