//! M3C2 (Lague, Brodu and Leroux 2013): per core point, the signed change between two
//! epochs along the local surface normal, with its 95 % level of detection.
//!
//! The formulas are py4dgeo 1.2's (`lib/directions.cpp`, `lib/distances.cpp`), so that the two
//! agree to rounding:
//!
//! - the normal at a core point is the eigenvector of the smallest eigenvalue of the
//!   covariance (n − 1) of epoch 1's points strictly within the normal radius; of several
//!   radii, the one of highest planarity (λ₂ − λ₁)/λ₃ (ascending λ), and none when no radius
//!   gives a planarity above 0 (fewer than 3 points, or all on a line); its sign makes it
//!   point along the orientation vector (+z by default) or towards the scanner;
//! - the cylinder around the normal through the core point has the cylinder radius and
//!   reaches the maximum depth on both sides (at least the radius); a point is in it when its
//!   distance to the axis is at most the radius and its position along the axis is strictly
//!   inside. (py4dgeo cuts the cylinder into segments, each open at both ends: with an even
//!   number of them the core point lies on the boundary of the middle two and is counted
//!   twice or not at all, as the rounding falls. florarch counts it once.)
//! - the distance is the difference of the two cylinders' mean positions along the normal
//!   (later minus earlier), the spreads their standard deviations along it (n − 1), and the
//!   level of detection 1.96 · (√(σ₁²/n₁ + σ₂²/n₂) + registration error) — Lague's eq. (1)
//!   and py4dgeo's code, which put the registration error inside the 1.96;
//! - a cylinder with no point gives no distance (NaN), one with a single point no spread and
//!   no level of detection; a change is significant when |distance| > level of detection.
//!
//! Searches go through a grid of cells one cylinder radius wide (`grid`): a cylinder visits
//! the cells it can reach, a normal's ball those within its radius; a normal radius of more
//! than three cells is searched in a k-d tree instead. Core points are searched in curve
//! order.

pub mod files;
mod grid;
pub mod tiles;

use super::c2c::Reference;
use grid::{CellGrid, Moments, Sums};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::Serialize;

/// How normals are signed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Orientation {
    /// Along this vector (py4dgeo's `orientation_vector`; +z by default).
    Vector([f64; 3]),
    /// Towards this point (a scanner's origin).
    Towards([f64; 3]),
}

/// What M3C2 computes with.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct M3c2Params {
    /// Radii of the normal's neighbourhood (m); with several, the most planar is used.
    pub normal_radii_m: Vec<f64>,
    /// Radius of the projection cylinder (m).
    pub cyl_radius_m: f64,
    /// How far the cylinder reaches along the normal on each side (m; py4dgeo's
    /// `max_distance`).
    pub max_depth_m: f64,
    /// The registration error of the two epochs (m), added to the level of detection.
    pub registration_error_m: f64,
    pub orientation: Orientation,
}

/// The 95 % quantile of the standard normal, as Lague et al. and py4dgeo use it.
pub const Z95: f64 = 1.96;

/// An epoch: its points in a grid of cells, and a k-d tree of them when a normal radius is
/// too wide for the grid.
pub struct Epoch {
    grid: CellGrid,
    tree: Option<Reference>,
}

/// A ball wider than this many cells is searched in the k-d tree (a ball visits about
/// (2 · this + 1)³ cells).
const BALL_CELLS: f64 = 3.0;

impl Epoch {
    /// The searches M3C2 with `p` makes in `points`.
    pub fn new(points: Vec<[f64; 3]>, p: &M3c2Params) -> Result<Epoch, String> {
        let grid = CellGrid::new(points, p.cyl_radius_m)?;
        let wide = p
            .normal_radii_m
            .iter()
            .any(|&r| r > BALL_CELLS * p.cyl_radius_m);
        let tree = if wide && !grid.points().is_empty() {
            Some(Reference::build(grid.points())?)
        } else {
            None
        };
        Ok(Epoch { grid, tree })
    }

    /// Its points, in the grid's order.
    pub fn points(&self) -> &[[f64; 3]] {
        self.grid.points()
    }

    /// Its points (in the grid's order), the searches given up.
    pub fn into_points(self) -> Vec<[f64; 3]> {
        self.grid.into_points()
    }

    /// The moments about `q` of the points strictly closer than `radius_m` to it.
    #[inline]
    fn moments(&self, q: &[f64; 3], radius_m: f64) -> Moments {
        match &self.tree {
            Some(tree) if radius_m > BALL_CELLS * self.grid.cell_m() => {
                let (points, mut m) = (self.grid.points(), Moments::default());
                tree.within_items(q, radius_m, |i| {
                    let p = points[i];
                    m.add([p[0] - q[0], p[1] - q[1], p[2] - q[2]], 1.0)
                });
                m
            }
            _ => self.grid.ball(q, radius_m),
        }
    }
}

/// The change at one core point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreChange {
    /// The unit normal (NaN when undefined).
    pub normal: [f64; 3],
    /// Later minus earlier along the normal (m); NaN without a normal or with an empty
    /// cylinder.
    pub distance_m: f64,
    /// The 95 % level of detection (m); NaN when a cylinder holds fewer than 2 points.
    pub lod_m: f64,
    pub spread1_m: f64,
    pub spread2_m: f64,
    pub count1: u32,
    pub count2: u32,
}

impl CoreChange {
    pub fn significant(&self) -> bool {
        self.distance_m.abs() > self.lod_m
    }

    fn undefined() -> CoreChange {
        CoreChange {
            normal: [f64::NAN; 3],
            distance_m: f64::NAN,
            lod_m: f64::NAN,
            spread1_m: f64::NAN,
            spread2_m: f64::NAN,
            count1: 0,
            count2: 0,
        }
    }
}

/// Core points per unit of work handed to a thread.
const CHUNK: usize = 2048;

/// M3C2 at every core point, on `threads` threads; results in the core points' order.
pub fn m3c2(
    core: &[[f64; 3]],
    earlier: &Epoch,
    later: &Epoch,
    p: &M3c2Params,
    threads: usize,
) -> Vec<CoreChange> {
    // Searched in curve order, neighbours after neighbours: the trees' memory is then read in
    // order (several times faster than the file's order, often random).
    let mut order: Vec<(usize, [f64; 3])> = core.iter().copied().enumerate().collect();
    crate::archive::points::sort_along_curve_by(&mut order, |o| o.1);
    let chunks = order.len().div_ceil(CHUNK);
    let found = crate::util::parallel(chunks, threads, |k| {
        order[k * CHUNK..((k + 1) * CHUNK).min(order.len())]
            .iter()
            .map(|(_, c)| at(c, earlier, later, p))
            .collect::<Vec<_>>()
    });
    let mut out = vec![CoreChange::undefined(); core.len()];
    for ((i, _), change) in order.iter().zip(found.into_iter().flatten()) {
        out[*i] = change;
    }
    out
}

fn at(c: &[f64; 3], earlier: &Epoch, later: &Epoch, p: &M3c2Params) -> CoreChange {
    let Some(n) = normal(c, earlier, p) else {
        return CoreChange::undefined();
    };
    let one = cylinder(c, &n, earlier, p);
    let two = cylinder(c, &n, later, p);
    let (spread1_m, spread2_m) = (spread(&one), spread(&two));
    let distance_m = if one.n == 0.0 || two.n == 0.0 {
        f64::NAN
    } else {
        two.t / two.n - one.t / one.n
    };
    let lod_m = Z95
        * ((spread1_m.powi(2) / one.n + spread2_m.powi(2) / two.n).sqrt() + p.registration_error_m);
    CoreChange {
        normal: n,
        distance_m,
        lod_m,
        spread1_m,
        spread2_m,
        count1: one.n as u32,
        count2: two.n as u32,
    }
}

/// The normal at `c` from `epoch`'s points within each normal radius: the most planar one.
pub fn normal(c: &[f64; 3], epoch: &Epoch, p: &M3c2Params) -> Option<[f64; 3]> {
    let toward = match p.orientation {
        Orientation::Vector(v) => Vector3::from(v),
        Orientation::Towards(o) => Vector3::from(o) - Vector3::from(*c),
    };
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for &r in &p.normal_radii_m {
        // Sums about the core point: the products stay small, the covariance exact.
        let Moments { n: nf, s1, s2 } = epoch.moments(c, r);
        // Two points define no plane (their covariance's planarity is 0 but for rounding).
        if nf < 3.0 {
            continue;
        }
        let (s1, mean) = (Vector3::from(s1), Vector3::from(s1) / nf);
        let sums = Matrix3::new(
            s2[0], s2[1], s2[2], s2[1], s2[3], s2[4], s2[2], s2[4], s2[5],
        );
        let cov = (sums - mean * s1.transpose()) / (nf - 1.0);
        let eig = SymmetricEigen::new(cov);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let [l0, l1, l2] = order.map(|i| eig.eigenvalues[i]);
        let planarity = (l1 - l0) / l2;
        if planarity > best.map_or(0.0, |b| b.0) {
            let e = eig.eigenvectors.column(order[0]).into_owned();
            let sign = if e.dot(&toward) < 0.0 { -1.0 } else { 1.0 };
            best = Some((planarity, e * sign));
        }
    }
    best.map(|(_, e)| [e.x, e.y, e.z])
}

/// The standard deviation (n − 1) of a cylinder's positions; NaN for fewer than 2 points,
/// as py4dgeo's 0/0. From the sums (positions are within ±depth of the core point, spreads
/// rarely below a thousandth of that: about 10 of 16 digits remain).
fn spread(s: &Sums) -> f64 {
    if s.n < 2.0 {
        f64::NAN
    } else {
        ((s.t2 - s.t * s.t / s.n).max(0.0) / (s.n - 1.0)).sqrt()
    }
}

/// The points of `epoch` in the cylinder through `c` along `axis`: within the cylinder
/// radius of it, strictly within the maximum depth (at least the radius) along it.
fn cylinder(c: &[f64; 3], axis: &[f64; 3], epoch: &Epoch, p: &M3c2Params) -> Sums {
    let reach = p.max_depth_m.max(p.cyl_radius_m);
    epoch.grid.cylinder(c, axis, p.cyl_radius_m, reach)
}

/// One core point per voxel of `spacing_m`: the point nearest the voxel's centre (the first
/// of equals), in the order the voxels are first met.
pub fn subsample(points: &[[f64; 3]], spacing_m: f64) -> Vec<[f64; 3]> {
    let mut best: rustc_hash::FxHashMap<[i64; 3], (usize, f64)> = Default::default();
    let mut order = Vec::new();
    for (k, q) in points.iter().enumerate() {
        let cell = q.map(|v| (v / spacing_m).floor() as i64);
        let d2: f64 = (0..3)
            .map(|i| (q[i] - (cell[i] as f64 + 0.5) * spacing_m).powi(2))
            .sum();
        match best.entry(cell) {
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert((k, d2));
                order.push(cell);
            }
            std::collections::hash_map::Entry::Occupied(mut e) => {
                if d2 < e.get().1 {
                    e.insert((k, d2));
                }
            }
        }
    }
    order.iter().map(|cell| points[best[cell].0]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn params() -> M3c2Params {
        M3c2Params {
            normal_radii_m: vec![0.02],
            cyl_radius_m: 0.01,
            max_depth_m: 0.05,
            registration_error_m: 0.0,
            orientation: Orientation::Vector([0.0, 0.0, 1.0]),
        }
    }

    /// A 0.2 m square of `n` points at height z, with Gaussian noise of `noise` m.
    fn patch(seed: u64, n: usize, z: f64, noise: f64) -> Vec<[f64; 3]> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let g = Normal::new(0.0, noise).unwrap();
        (0..n)
            .map(|_| {
                [
                    rng.random::<f64>() * 0.2,
                    rng.random::<f64>() * 0.2,
                    z + g.sample(&mut rng),
                ]
            })
            .collect()
    }

    /// The same sums by looking at every point.
    fn brute(c: &[f64; 3], n: &[f64; 3], pts: &[[f64; 3]], p: &M3c2Params) -> (u32, f64) {
        let reach = p.max_depth_m.max(p.cyl_radius_m);
        let (mut count, mut sum) = (0u32, 0.0);
        for q in pts {
            let v = [q[0] - c[0], q[1] - c[1], q[2] - c[2]];
            let t = v[0] * n[0] + v[1] * n[1] + v[2] * n[2];
            let radial = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - t * t;
            if t.abs() < reach && radial <= p.cyl_radius_m.powi(2) {
                count += 1;
                sum += t;
            }
        }
        (count, sum / count as f64)
    }

    #[test]
    fn a_patch_moved_along_its_normal_measures_the_offset_and_the_traced_cylinder_is_exact() {
        let p = params();
        // Noise 0.2 mm, about 300 points a cylinder: a mean's standard error is 0.016 mm.
        let one = patch(1, 40_000, 0.0, 0.0002);
        let two = patch(2, 40_000, 0.012, 0.0002);
        let (e1, e2) = (
            Epoch::new(one.clone(), &p).unwrap(),
            Epoch::new(two.clone(), &p).unwrap(),
        );
        let core: Vec<[f64; 3]> = one[..400]
            .iter()
            .copied()
            .filter(|q| (0.03..0.17).contains(&q[0]) && (0.03..0.17).contains(&q[1]))
            .collect();
        let got = m3c2(&core, &e1, &e2, &p, 2);
        for (c, g) in core.iter().zip(&got) {
            assert!(g.normal[2] > 0.99, "{g:?}");
            assert!((g.distance_m - 0.012).abs() < 1e-4, "{g:?}");
            assert!(g.significant());
            for (pts, count) in [(&one, g.count1), (&two, g.count2)] {
                assert_eq!(brute(c, &g.normal, pts, &p).0, count);
            }
            let (_, m1) = brute(c, &g.normal, &one, &p);
            let (_, m2) = brute(c, &g.normal, &two, &p);
            assert!((g.distance_m - (m2 - m1)).abs() < 1e-12);
        }
    }

    /// Two samplings of one plane (noise 0.5 mm, about 80 points a cylinder): the share of
    /// core points found significant is the 5 % the 95 % level promises (over 30 pairs, for
    /// enough independent cylinders; a little more for the spreads' own uncertainty), and
    /// about none with a 0.1 mm registration error.
    #[test]
    fn an_unmoved_patch_is_significant_at_the_promised_five_percent() {
        let mut p = params();
        let (mut significant, mut with_reg, mut total) = (0, 0, 0);
        for seed in 0..30 {
            let one = patch(100 + 2 * seed, 10_000, 0.0, 0.0005);
            let two = patch(101 + 2 * seed, 10_000, 0.0, 0.0005);
            let core: Vec<[f64; 3]> = one
                .iter()
                .copied()
                .filter(|q| (0.03..0.17).contains(&q[0]) && (0.03..0.17).contains(&q[1]))
                .take(100)
                .collect();
            let (e1, e2) = (Epoch::new(one, &p).unwrap(), Epoch::new(two, &p).unwrap());
            p.registration_error_m = 0.0;
            let got = m3c2(&core, &e1, &e2, &p, 2);
            significant += got.iter().filter(|g| g.significant()).count();
            total += got.len();
            p.registration_error_m = 0.0001;
            with_reg += m3c2(&core, &e1, &e2, &p, 2)
                .iter()
                .filter(|g| g.significant())
                .count();
        }
        let rate = significant as f64 / total as f64;
        eprintln!("false-positive rate {rate:.4} ({significant} of {total}); with a registration error of 0.1 mm {with_reg}");
        assert!((0.035..0.065).contains(&rate), "{rate}");
        assert!(with_reg * 1000 < total, "{with_reg} of {total}");
    }

    #[test]
    fn an_empty_cylinder_has_no_distance_and_a_single_point_no_level_of_detection() {
        let p = params();
        let one = patch(3, 5_000, 0.0, 0.0005);
        let e1 = Epoch::new(one.clone(), &p).unwrap();
        let nothing = Epoch::new(vec![], &p).unwrap();
        let g = m3c2(&one[..5], &e1, &nothing, &p, 1);
        assert!(g
            .iter()
            .all(|g| g.distance_m.is_nan() && g.count2 == 0 && !g.significant()));
        let single = Epoch::new(vec![[one[0][0], one[0][1], 0.01]], &p).unwrap();
        let g = m3c2(&one[..1], &e1, &single, &p, 1)[0];
        assert_eq!(g.count2, 1);
        assert!(g.distance_m.is_finite() && g.lod_m.is_nan() && !g.significant());
        // Too few points within the normal radius: no normal, nothing else.
        let sparse = Epoch::new(one[..2].to_vec(), &p).unwrap();
        let g = m3c2(&one[..1], &sparse, &e1, &p, 1)[0];
        assert!(g.normal[0].is_nan() && g.distance_m.is_nan());
    }

    #[test]
    fn normals_point_along_the_orientation_or_towards_the_scanner() {
        let mut p = params();
        let one = patch(4, 20_000, 0.0, 0.0002);
        let e = Epoch::new(one, &p).unwrap();
        let c = [0.1, 0.1, 0.0];
        assert!(normal(&c, &e, &p).unwrap()[2] > 0.999);
        p.orientation = Orientation::Vector([0.0, 0.0, -1.0]);
        assert!(normal(&c, &e, &p).unwrap()[2] < -0.999);
        p.orientation = Orientation::Towards([0.1, 0.1, -5.0]);
        assert!(normal(&c, &e, &p).unwrap()[2] < -0.999);
    }

    #[test]
    fn a_wide_normal_radius_searches_the_tree_and_finds_what_the_grid_finds() {
        let mut p = params();
        p.normal_radii_m = vec![0.05];
        let one = patch(5, 20_000, 0.0, 0.0005);
        let e = Epoch::new(one, &p).unwrap();
        assert!(e.tree.is_some());
        for c in [[0.1, 0.1, 0.0], [0.02, 0.15, 0.001], [0.3, 0.3, 0.0]] {
            for r in [0.012, 0.05] {
                let (by_tree, by_grid) = (e.moments(&c, r), e.grid.ball(&c, r));
                assert_eq!(by_tree.n, by_grid.n);
                let sums = |m: &Moments| [m.s1.to_vec(), m.s2.to_vec()].concat();
                for (a, b) in sums(&by_tree).iter().zip(sums(&by_grid)) {
                    assert!(
                        (a - b).abs() < 1e-12 * (1.0 + a.abs()),
                        "{by_tree:?} {by_grid:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_voxel_subsample_keeps_one_point_per_voxel_nearest_its_centre() {
        let pts = [
            [0.01, 0.01, 0.01],
            [0.05, 0.05, 0.05],
            [0.15, 0.0, 0.0],
            [0.11, 0.0, 0.0],
        ];
        assert_eq!(
            subsample(&pts, 0.1),
            vec![[0.05, 0.05, 0.05], [0.15, 0.0, 0.0]]
        );
    }
}
