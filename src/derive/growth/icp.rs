//! Rigid point-to-plane ICP (Chen and Medioni), as PDAL's `filters.icp` and Open3D's
//! registration do it: normals of both clouds from their nearest neighbours, each step the
//! linearised least-squares motion that moves the source onto the target's tangent planes,
//! until the step is negligible.
//!
//! The clouds are registered at their own resolution: every point up to a budget, above it
//! an even stride through the points (the archive's curve order), never a grid. A grid's
//! one point per voxel (the occupancy voxel, say 1 cm) leaves each surface sampled at the
//! voxel, and the pairs' residuals are then the voxel's, not the scanner's: on a moved plant
//! pair that was 19 % of error in the aligned change (measured against Open3D, which
//! registers at full resolution).
//!
//! The result carries its uncertainty: the covariance of the six motion parameters from the
//! normal equations, σ² (JᵀJ)⁻¹ with σ² the residuals' variance, propagated to any point as
//! the standard deviation of its displacement.

use super::c2c::Reference;
use super::cloud::Rigid;
use crate::query::bbox::BoundingBox;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use serde::Serialize;

/// Settings of one registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Most points of each cloud registered (an even stride through more).
    pub max_points: usize,
    /// Pairs farther apart than this are not matched (m).
    pub max_pair_m: f64,
    pub max_iterations: u32,
    /// A step smaller than this ends the run (rad and m).
    pub tolerance: f64,
    /// So does an RMS that changed by less than this share (Open3D's relative RMSE), or
    /// that has not improved on its best by this share for a few small steps: pairs switching
    /// between equally near neighbours otherwise cycle in tiny steps.
    pub relative_rms: f64,
}

/// A registration's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Alignment {
    #[serde(skip)]
    pub transform: Rigid,
    pub rms_m: f64,
    pub iterations: u32,
    /// Source points registered, and pairs of them with the target at the end.
    pub points: usize,
    pub pairs: usize,
    #[serde(skip)]
    pub uncertainty: Option<Uncertainty>,
}

impl Alignment {
    /// The uncertainty over `bounds` (aligned frame; at the centre without them), None when
    /// the registration has none (an empty timestep).
    pub fn uncertainty_in(&self, bounds: Option<&BoundingBox>) -> Option<f64> {
        let u = self.uncertainty?;
        Some(bounds.map_or(u.at(u.centre.into()), |b| u.at_most_in(b)))
    }
}

/// The covariance of a registration's motion (rotation vector in rad, then translation in
/// m), linearised about `centre` (aligned frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uncertainty {
    pub covariance: Matrix6<f64>,
    pub centre: Vector3<f64>,
}

impl Uncertainty {
    /// A registration known exactly (the reference timestep's own).
    pub fn none() -> Uncertainty {
        Uncertainty {
            covariance: Matrix6::zeros(),
            centre: Vector3::zeros(),
        }
    }

    /// The standard deviation of the rotation (rad) and of the translation at the centre (m):
    /// the square roots of the traces of their blocks.
    pub fn sigmas(&self) -> (f64, f64) {
        let c = &self.covariance;
        let trace = |k: usize| {
            (c[(k, k)] + c[(k + 1, k + 1)] + c[(k + 2, k + 2)])
                .max(0.0)
                .sqrt()
        };
        (trace(0), trace(3))
    }

    /// The standard deviation of the displacement the registration gives point `q` (aligned
    /// frame, m): √trace(J Σ Jᵀ) with J = [−[q − centre]ₓ | I].
    pub fn at(&self, q: [f64; 3]) -> f64 {
        let d = v(q) - self.centre;
        let mut j = nalgebra::Matrix3x6::<f64>::zeros();
        // ω × d = −[d]ₓ ω
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&-d.cross_matrix());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        (j * self.covariance * j.transpose())
            .trace()
            .max(0.0)
            .sqrt()
    }

    /// The largest [`Uncertainty::at`] over the corners of a box (aligned frame): for a
    /// rigid motion's linearised error, the farthest points of a box are its corners.
    pub fn at_most_in(&self, b: &BoundingBox) -> f64 {
        b.corners()
            .into_iter()
            .map(|q| self.at(q))
            .fold(0.0, f64::max)
    }
}

/// A registration that cannot be done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IcpError {
    #[error("found {found} points in the static region after downsampling ({role}); ICP needs at least {needed}")]
    TooFewPoints {
        role: &'static str,
        found: usize,
        needed: usize,
    },
    #[error(
        "ICP did not converge in {iterations} iterations (last step {step:.3e}, RMS {rms_m:.6} m)"
    )]
    NoConvergence {
        iterations: u32,
        step: f64,
        rms_m: f64,
    },
    #[error("the static region does not fix every degree of freedom (a plane or a line?): ICP is degenerate")]
    Degenerate,
}

/// Fewest downsampled points a registration accepts.
pub const MIN_POINTS: usize = 30;
/// Steps without a better RMS, each below [`SMALL_STEP`] (rad, m), that end a cycling run.
const STALLED_STEPS: u32 = 5;
const SMALL_STEP: f64 = 1e-4;
const NORMAL_NEIGHBOURS: usize = 12;
const MAX_SURFACE_VARIATION: f64 = 0.02;
/// cos 20°: the largest angle between the normals of a pair.
const MIN_NORMAL_COSINE: f64 = 0.94;

/// At most `max_points` of `points`: all of them, or every k-th (the first of each k). The
/// archive's points are in Hilbert-curve order, so a stride samples space evenly (in a
/// scanner's own order it could alias with the scan lines).
pub fn sample(points: &[[f64; 3]], max_points: usize) -> Vec<[f64; 3]> {
    let stride = points.len().div_ceil(max_points.max(1)).max(1);
    points.iter().step_by(stride).copied().collect()
}

/// Unit normals of `points` from their nearest neighbours (least-variance direction); None
/// where the neighbourhood is no plane (an edge, a corner: surface variation λ₀/Σλ above
/// [`MAX_SURFACE_VARIATION`]), whose pairs would pull the fit off.
fn normals(points: &[[f64; 3]]) -> Vec<Option<Vector3<f64>>> {
    let tree: ImmutableKdTree<f64, 3> =
        ImmutableKdTree::new_from_slice(points).expect("fewer than 2^32 points");
    let k = std::num::NonZeroUsize::new(NORMAL_NEIGHBOURS.min(points.len())).expect("k ≥ 1");
    points
        .iter()
        .map(|p| {
            let near = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            let c = near
                .iter()
                .fold(Vector3::zeros(), |s, n| s + v(points[n.item as usize]))
                / near.len() as f64;
            let cov = near.iter().fold(Matrix3::zeros(), |s, n| {
                let d = v(points[n.item as usize]) - c;
                s + d * d.transpose()
            });
            let e = cov.symmetric_eigen();
            let i = e.eigenvalues.imin();
            let total = e.eigenvalues.sum();
            (total > 0.0 && e.eigenvalues[i] / total <= MAX_SURFACE_VARIATION)
                .then(|| e.eigenvectors.column(i).into_owned())
        })
        .collect()
}

#[inline]
fn v(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// The motion that takes `source` onto `target` (both downsampled already), starting from
/// `start`.
pub fn register(
    source: &[[f64; 3]],
    target: &[[f64; 3]],
    start: Rigid,
    o: &IcpOptions,
) -> Result<Alignment, IcpError> {
    // About the target's centroid: rotations about a far origin (georeferenced scans) would
    // mix into the translations and spoil the normal equations.
    let n = target.len().max(1) as f64;
    let c = target.iter().fold(Vector3::zeros(), |s, p| s + v(*p)) / n;
    let local = |ps: &[[f64; 3]]| -> Vec<[f64; 3]> {
        ps.iter()
            .map(|p| [p[0] - c.x, p[1] - c.y, p[2] - c.z])
            .collect()
    };
    let start_local = Rigid {
        r: start.r,
        t: start.r * c + start.t - c,
    };
    let mut a = register_local(&local(source), &local(target), start_local, o)?;
    a.transform = Rigid {
        r: a.transform.r,
        t: a.transform.t - a.transform.r * c + c,
    };
    if let Some(u) = &mut a.uncertainty {
        u.centre = c;
    }
    Ok(a)
}

fn register_local(
    source: &[[f64; 3]],
    target: &[[f64; 3]],
    start: Rigid,
    o: &IcpOptions,
) -> Result<Alignment, IcpError> {
    for (role, n) in [("source", source.len()), ("target", target.len())] {
        if n < MIN_POINTS {
            return Err(IcpError::TooFewPoints {
                role,
                found: n,
                needed: MIN_POINTS,
            });
        }
    }
    let tree = Reference::build(target).map_err(|_| IcpError::Degenerate)?;
    let target_normals = normals(target);
    let source_normals = normals(source);
    let mut t = start;
    let max_pair2 = o.max_pair_m * o.max_pair_m;
    let (mut rms, mut step) = (f64::NAN, f64::INFINITY);
    let mut last_rms = f64::INFINITY;
    // The best state seen, and for how many small steps it has not been beaten.
    let mut best: Option<(f64, Rigid, u32, usize, Option<Uncertainty>)> = None;
    let mut stalled = 0u32;
    for it in 1..=o.max_iterations {
        let mut a = Matrix6::<f64>::zeros();
        let mut b = Vector6::<f64>::zeros();
        let (mut sq, mut pairs) = (0.0, 0usize);
        for (p, ns) in source.iter().zip(&source_normals) {
            let s = t.apply(*p);
            let (j, d2) = tree.nearest_item(&s);
            if d2 > max_pair2 {
                continue;
            }
            // The target end on a plane, and the source end on none (an edge) or on one
            // that agrees: a point of one face paired with the other face's points would
            // pull the fit along the edge. (Requiring a source plane too dropped the
            // points near edges and left the fit 0.007° off on a moved pot, against 0.002°.)
            let Some(n) = target_normals[j] else {
                continue;
            };
            if ns.is_some_and(|ns| (t.r * ns).dot(&n).abs() < MIN_NORMAL_COSINE) {
                continue;
            }
            let r = (v(s) - v(target[j])).dot(&n);
            let c = v(s).cross(&n);
            let jac = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
            a += jac * jac.transpose();
            b -= jac * r;
            sq += r * r;
            pairs += 1;
        }
        if pairs < MIN_POINTS {
            return Err(IcpError::TooFewPoints {
                role: "pairs within reach",
                found: pairs,
                needed: MIN_POINTS,
            });
        }
        rms = (sq / pairs as f64).sqrt();
        let e = a.symmetric_eigen();
        let (lo, hi) = (e.eigenvalues.min(), e.eigenvalues.max());
        if !(lo > hi * 1e-10) {
            return Err(IcpError::Degenerate);
        }
        let cholesky = a.cholesky().ok_or(IcpError::Degenerate)?;
        let x = cholesky.solve(&b);
        // σ² (JᵀJ)⁻¹, about the local origin (the target's centroid).
        let uncertainty = (pairs > 6).then(|| Uncertainty {
            covariance: cholesky.inverse() * (sq / (pairs - 6) as f64),
            centre: Vector3::zeros(),
        });
        let w = Vector3::new(x[0], x[1], x[2]);
        let dt = Vector3::new(x[3], x[4], x[5]);
        if best.is_none_or(|b| rms < b.0 * (1.0 - o.relative_rms)) {
            best = Some((rms, t, it, pairs, uncertainty));
            stalled = 0;
        } else {
            stalled += 1;
        }
        t = Rigid {
            r: Rotation3::new(w).into_inner(),
            t: dt,
        }
        .after(&t);
        step = w.norm().max(dt.norm());
        let settled = (last_rms - rms).abs() <= o.relative_rms * rms;
        last_rms = rms;
        if stalled >= STALLED_STEPS && step < SMALL_STEP {
            let (rms_m, transform, iterations, pairs, uncertainty) = best.expect("set above");
            return Ok(Alignment {
                transform,
                rms_m,
                iterations,
                points: source.len(),
                pairs,
                uncertainty,
            });
        }
        if step < o.tolerance || settled {
            return Ok(Alignment {
                transform: t,
                rms_m: rms,
                iterations: it,
                points: source.len(),
                pairs,
                uncertainty,
            });
        }
    }
    Err(IcpError::NoConvergence {
        iterations: o.max_iterations,
        step,
        rms_m: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A floor and two walls (a room's corner) and a pot: every motion changes them.
    pub(crate) fn corner(seed: u64, n: usize) -> Vec<[f64; 3]> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let (u, w): (f64, f64) = (rng.random(), rng.random());
                match i % 4 {
                    0 => [u * 2.0 - 1.0, w * 2.0 - 1.0, 0.0],
                    1 => [-1.0, u * 2.0 - 1.0, w],
                    2 => [u * 2.0 - 1.0, -1.0, w],
                    _ => {
                        let a = u * std::f64::consts::TAU;
                        [0.3 + 0.15 * a.cos(), 0.2 + 0.15 * a.sin(), w * 0.25]
                    }
                }
            })
            .collect()
    }

    fn options() -> IcpOptions {
        IcpOptions {
            max_points: 50_000,
            max_pair_m: 0.1,
            max_iterations: 60,
            tolerance: 1e-9,
            relative_rms: 1e-7,
        }
    }

    /// `corner` with Gaussian noise of `noise_m`, moved by `motion`.
    fn scan(seed: u64, n: usize, noise_m: f64, motion: &Rigid) -> Vec<[f64; 3]> {
        use rand_distr::{Distribution, Normal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed + 1000);
        let noise = Normal::new(0.0, noise_m).unwrap();
        corner(seed, n)
            .into_iter()
            .map(|p| motion.apply(p.map(|v| v + noise.sample(&mut rng))))
            .collect()
    }

    /// About 2° and 2 cm.
    fn truth() -> Rigid {
        Rigid {
            r: Rotation3::from_euler_angles(
                0.8f64.to_radians(),
                -1.1f64.to_radians(),
                1.4f64.to_radians(),
            )
            .into_inner(),
            t: Vector3::new(0.012, -0.014, 0.006),
        }
    }

    #[test]
    fn recovers_a_known_rigid_motion_at_full_resolution() {
        // Other samples of the scene, with 0.3 mm of noise, moved by `truth`.
        let target = scan(1, 20_000, 0.0003, &Rigid::identity());
        let source = scan(2, 20_000, 0.0003, &truth());
        let a = register(
            &sample(&source, 50_000),
            &target,
            Rigid::identity(),
            &options(),
        )
        .unwrap();
        // The found motion undoes `truth`.
        let residual = a.transform.after(&truth());
        assert!(residual.angle_deg() < 0.01, "{}", residual.angle_deg());
        assert!(residual.t.norm() < 0.0001, "{}", residual.t.norm());
        assert!(a.iterations > 1 && a.rms_m < 0.001, "{a:?}");
        assert_eq!((a.points, sample(&source, 5_000).len()), (20_000, 5_000));
        let u = a.uncertainty.unwrap();
        let (rotation, translation) = u.sigmas();
        assert!(
            rotation > 0.0 && rotation < 0.01f64.to_radians(),
            "{rotation}"
        );
        assert!(translation > 0.0 && translation < 0.0001, "{translation}");
        // Farther from the centre the same rotation moves points more.
        assert!(u.at([2.0, 2.0, 1.0]) > u.at(u.centre.into()));
        let b = BoundingBox {
            min: [-1.0; 3],
            max: [1.0; 3],
        };
        assert!(u.at_most_in(&b) >= u.at([0.5, 0.5, 0.5]));
    }

    /// Over independent scans, the errors of a far corner's displacement are about as large
    /// as the uncertainty says: their RMS in units of the predicted σ is near 1.
    #[test]
    fn the_uncertainty_is_the_size_of_the_errors() {
        let q = [1.0, 1.0, 1.0];
        let mut z2 = Vec::new();
        for seed in 0..6 {
            let target = scan(10 + 2 * seed, 6_000, 0.001, &Rigid::identity());
            let source = scan(11 + 2 * seed, 6_000, 0.001, &truth());
            let a = register(&source, &target, Rigid::identity(), &options()).unwrap();
            let moved_back = a.transform.apply(truth().apply(q));
            let error = (v(moved_back) - v(q)).norm();
            z2.push((error / a.uncertainty.unwrap().at(q)).powi(2));
        }
        let z = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
        eprintln!("errors in units of the predicted sigma: RMS {z:.2}");
        assert!((0.3..3.0).contains(&z), "{z}");
    }

    #[test]
    fn a_run_out_of_iterations_is_an_error_not_a_result() {
        // A stride of 5: `corner` deals its points to the four surfaces in turn.
        let target = sample(&corner(1, 20_000), 4_000);
        let moved: Vec<[f64; 3]> = corner(2, 20_000)
            .iter()
            .map(|p| [p[0] + 0.01, p[1] - 0.02, p[2] + 0.005])
            .collect();
        let o = IcpOptions {
            max_iterations: 1,
            ..options()
        };
        let r = register(&sample(&moved, 4_000), &target, Rigid::identity(), &o);
        assert!(
            matches!(r, Err(IcpError::NoConvergence { iterations: 1, .. })),
            "{r:?}"
        );
    }

    #[test]
    fn a_sample_keeps_every_point_up_to_the_budget_then_an_even_stride() {
        let pts: Vec<[f64; 3]> = (0..10).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert_eq!(sample(&pts, 10), pts);
        assert_eq!(sample(&pts, 100), pts);
        let got: Vec<f64> = sample(&pts, 4).iter().map(|p| p[0]).collect();
        assert_eq!(got, [0.0, 3.0, 6.0, 9.0]);
    }

    #[test]
    fn a_plane_alone_is_degenerate_and_few_points_are_named() {
        let floor: Vec<[f64; 3]> = corner(3, 40_000)
            .into_iter()
            .filter(|p| p[2] == 0.0)
            .collect();
        let d = sample(&floor, 2_000);
        let o = options();
        assert_eq!(
            register(&d, &d, Rigid::identity(), &o),
            Err(IcpError::Degenerate)
        );
        let few = &d[..5];
        assert!(matches!(
            register(few, &d, Rigid::identity(), &o),
            Err(IcpError::TooFewPoints { found: 5, .. })
        ));
    }
}
