//! Rigid point-to-plane ICP (Chen and Medioni), as PDAL's `filters.icp` and Open3D's
//! registration do it: both clouds downsampled to voxel centroids, normals of the target from
//! its nearest neighbours, each step the linearised least-squares motion that moves the
//! source onto the target's tangent planes, until the step is negligible.

use super::c2c::Reference;
use super::cloud::Rigid;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use serde::Serialize;
use std::collections::HashMap;

/// Settings of one registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Voxel of the downsampled copies (m).
    pub voxel_m: f64,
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
    pub pairs: usize,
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

/// One point per voxel: the one nearest the voxel's centroid. A real point, not the
/// centroid itself, which on a curved surface or an edge lies off the surface, by an amount
/// that changes as the scene moves through the grid.
pub fn downsample(points: &[[f64; 3]], voxel_m: f64) -> Vec<[f64; 3]> {
    let key = |p: &[f64; 3]| p.map(|v| (v / voxel_m).floor() as i64);
    let mut cells: HashMap<[i64; 3], ([f64; 3], u32)> = HashMap::new();
    for p in points {
        let e = cells.entry(key(p)).or_insert(([0.0; 3], 0));
        for a in 0..3 {
            e.0[a] += p[a];
        }
        e.1 += 1;
    }
    let mut nearest: HashMap<[i64; 3], ([f64; 3], f64)> = HashMap::new();
    for p in points {
        let k = key(p);
        let (s, n) = cells[&k];
        let d: f64 = (0..3).map(|a| (p[a] - s[a] / n as f64).powi(2)).sum();
        let e = nearest.entry(k).or_insert((*p, f64::INFINITY));
        if d < e.1 {
            *e = (*p, d);
        }
    }
    let mut out: Vec<[f64; 3]> = nearest.into_values().map(|(p, _)| p).collect();
    // Hash order is random: sort so a run is repeatable.
    out.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    out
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
    let mut best: Option<(f64, Rigid, u32, usize)> = None;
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
            // Both ends on planes that agree: a point near an edge paired with the other
            // face's points would pull the fit along the edge.
            let (Some(n), Some(ns)) = (target_normals[j], ns) else {
                continue;
            };
            if (t.r * ns).dot(&n).abs() < MIN_NORMAL_COSINE {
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
        let x = a.cholesky().ok_or(IcpError::Degenerate)?.solve(&b);
        let w = Vector3::new(x[0], x[1], x[2]);
        let dt = Vector3::new(x[3], x[4], x[5]);
        if best.is_none_or(|b| rms < b.0 * (1.0 - o.relative_rms)) {
            best = Some((rms, t, it, pairs));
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
            let (rms_m, transform, iterations, pairs) = best.expect("set above");
            return Ok(Alignment {
                transform,
                rms_m,
                iterations,
                pairs,
            });
        }
        if step < o.tolerance || settled {
            return Ok(Alignment {
                transform: t,
                rms_m: rms,
                iterations: it,
                pairs,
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

    fn options(voxel_m: f64) -> IcpOptions {
        IcpOptions {
            voxel_m,
            max_pair_m: 0.1,
            max_iterations: 60,
            tolerance: 1e-9,
            relative_rms: 1e-7,
        }
    }

    #[test]
    fn recovers_a_known_rigid_motion() {
        let target = downsample(&corner(1, 200_000), 0.02);
        let truth = Rigid {
            r: Rotation3::from_euler_angles(
                0.4f64.to_radians(),
                -0.7f64.to_radians(),
                1.5f64.to_radians(),
            )
            .into_inner(),
            t: Vector3::new(0.012, -0.007, 0.004),
        };
        // The second timestep: other samples, moved by `truth`.
        let moved: Vec<[f64; 3]> = corner(2, 200_000).iter().map(|p| truth.apply(*p)).collect();
        let source = downsample(&moved, 0.02);
        let o = options(0.02);
        let a = register(&source, &target, Rigid::identity(), &o).unwrap();
        // The found motion undoes `truth`.
        let residual = a.transform.after(&truth);
        assert!(residual.angle_deg() < 0.05, "{}", residual.angle_deg());
        assert!(residual.t.norm() < 0.0005, "{}", residual.t.norm());
        assert!(a.iterations > 1 && a.rms_m < 0.005, "{a:?}");
    }

    #[test]
    fn a_run_out_of_iterations_is_an_error_not_a_result() {
        let target = downsample(&corner(1, 100_000), 0.02);
        let moved: Vec<[f64; 3]> = corner(2, 100_000)
            .iter()
            .map(|p| [p[0] + 0.01, p[1] - 0.02, p[2] + 0.005])
            .collect();
        let o = IcpOptions {
            max_iterations: 1,
            ..options(0.02)
        };
        let r = register(&downsample(&moved, 0.02), &target, Rigid::identity(), &o);
        assert!(
            matches!(r, Err(IcpError::NoConvergence { iterations: 1, .. })),
            "{r:?}"
        );
    }

    #[test]
    fn a_plane_alone_is_degenerate_and_few_points_are_named() {
        let floor: Vec<[f64; 3]> = corner(3, 40_000)
            .into_iter()
            .filter(|p| p[2] == 0.0)
            .collect();
        let d = downsample(&floor, 0.05);
        let o = options(0.05);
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
