//! Cloud-to-cloud change, exact: for every point of timestep t the distance to its nearest
//! point of t−1 (a k-d tree, kiddo, near t−1; tight boxes, `hierarchy`, far from it), as
//! CloudCompare's C2C without its octree approximation.
//!
//! A cloud too large for one tree is cut into tiles over x and y. A tile's tree holds the
//! points of t−1 inside the tile grown by a halo; a point of the tile whose nearest neighbour
//! lies within the halo has its exact distance (every point of t−1 closer than the halo is in
//! the tree). The rest — points of new growth far from everything — are searched again in a
//! box grown by the largest distance found for them, which holds their true neighbours.

use super::cloud::{Cloud, CloudError};
use super::hierarchy::{Hierarchy, Scratch};
use crate::query::bbox::BoundingBox;
use kiddo::kd_tree::KdTree;
use kiddo::{Eytzinger, FlatVec, SquaredEuclidean};
use serde::Serialize;

/// How the reference cloud is cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tiling {
    /// Points of t−1 above which the cloud is tiled.
    pub max_points: u64,
    /// Margin of a tile's reference points (m).
    pub halo_m: f64,
}

/// The tree: kiddo's immutable layout with flat leaves of 32 points, which queried 2 M points
/// 1.3 times faster than its default (arenas of leaves) here, for the same build time.
type Tree = KdTree<f64, u32, Eytzinger, FlatVec<f64, u32, 3, 32>, 3, 32>;

/// A tree over reference points.
pub struct Reference(Tree);

impl Reference {
    /// Points near each other in memory (curve order, see `archive::points::curve_sorted`)
    /// build several times faster.
    pub fn build(points: &[[f64; 3]]) -> Result<Reference, String> {
        Tree::new_from_slice(points)
            .map(Reference)
            .map_err(|e| format!("k-d tree: {e}"))
    }

    /// The nearest reference point's index and squared distance.
    #[inline]
    pub fn nearest_item(&self, q: &[f64; 3]) -> (usize, f64) {
        let n = self
            .0
            .query(q)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (n.item as usize, n.distance)
    }

    /// `f` with the index of every reference point strictly closer than `radius_m` to `q`.
    #[inline]
    pub fn within_items(&self, q: &[f64; 3], radius_m: f64, mut f: impl FnMut(usize)) {
        self.0
            .query(q)
            .within::<SquaredEuclidean<f64>>(radius_m * radius_m)
            .unsorted()
            .exclusive_boundaries()
            .visit(|r| f(r.item as usize));
    }
}

/// Nearest distances to a cloud, exact, near it and far from it. Queries go in runs along
/// the curve: to the k-d tree while runs end near the cloud, to the hierarchy of tight boxes
/// (`Hierarchy`) while they end far from it, where the tree's loose cells cost most (a
/// 6 M-point timestep's new shoots: 1.2 M queries at 17–28 µs each in the tree, 2.2 µs in
/// the boxes). Near the cloud the tree is the faster of the two.
pub struct Nearest {
    /// None where memory is short (a tile): the boxes alone, 28 bytes a point less.
    tree: Option<Reference>,
    boxes: Hierarchy,
    /// A run whose farthest query is nearer than this (m²) hands the next run to the tree.
    near_m2: f64,
}

/// Queries a worker takes at a time: far queries cluster along the curve, so chunks are
/// small enough for the workers to share them out.
const NEAREST_CHUNK: usize = 4096;
/// Queries a run (its queries share one walk down the boxes).
const RUN: usize = 32;
/// Near runs between two tries of the slower way.
const TRY_OTHER_EVERY: usize = 16;
/// How many leaves' widths from the cloud a run may end and the next still go to the tree.
const NEAR_LEAVES: f64 = 2.0;

impl Nearest {
    /// Over `points`, sorted along the curve; with the k-d tree when `with_tree`.
    pub fn build(points: Vec<[f64; 3]>, with_tree: bool) -> Result<Nearest, String> {
        let tree = with_tree.then(|| Reference::build(&points)).transpose()?;
        let boxes = Hierarchy::new(points);
        let near_m = NEAR_LEAVES * boxes.leaf_diagonal_m();
        Ok(Nearest {
            tree,
            boxes,
            near_m2: near_m * near_m,
        })
    }

    /// Over a whole cloud, in any order: sorted along the curve, with the k-d tree.
    pub fn whole(mut points: Vec<[f64; 3]>) -> Result<Nearest, String> {
        crate::archive::points::sort_along_curve(&mut points);
        let nearest = Nearest::build(points, true)?;
        crate::util::release_free_memory();
        Ok(nearest)
    }

    /// Distances (m) of `queries` (best in curve order), on `threads` threads.
    pub fn distances(&self, queries: &[[f64; 3]], threads: usize) -> Vec<f64> {
        let chunks = queries.len().div_ceil(NEAREST_CHUNK);
        crate::util::parallel(chunks, threads, |c| {
            let part = &queries[c * NEAREST_CHUNK..((c + 1) * NEAREST_CHUNK).min(queries.len())];
            let mut scratch = Scratch::default();
            let mut found: Vec<(usize, f64)> = Vec::with_capacity(part.len());
            let mut near = true;
            // Which is faster near the cloud depends on the data (tree 0.4 µs a query and boxes
            // 0.6 on the 2 M-point pair, 0.9 and 0.6 on the 6 M-point site): each near run
            // takes the one whose last runs took less a query, the other tried now and then.
            let mut cost_ns = [0.0f64; 2];
            let mut near_runs = 0usize;
            for run in part.chunks(RUN) {
                let at = found.len();
                let started = std::time::Instant::now();
                let by_boxes = !near || self.tree.is_none() || {
                    let cheaper = (cost_ns[1] < cost_ns[0]) as usize;
                    near_runs += 1;
                    let pick = if near_runs % TRY_OTHER_EVERY < 2 {
                        near_runs % 2
                    } else {
                        cheaper
                    };
                    pick == 1
                };
                if by_boxes {
                    let hint = found.last().map_or(0, |f| f.0);
                    self.boxes.nearest_run(run, hint, &mut found, &mut scratch);
                } else {
                    let tree = self.tree.as_ref().expect("a tree when not by boxes");
                    found.extend(run.iter().map(|q| tree.nearest_item(q)));
                }
                if near {
                    let ns = started.elapsed().as_nanos() as f64 / run.len() as f64;
                    let c = &mut cost_ns[by_boxes as usize];
                    *c = if *c == 0.0 { ns } else { 0.75 * *c + 0.25 * ns };
                }
                near = found[at..].iter().all(|f| f.1 <= self.near_m2);
            }
            found.iter().map(|f| f.1.sqrt()).collect::<Vec<f64>>()
        })
        .concat()
    }
}

/// Mean, median, 95th percentile and maximum of the distances (percentiles as numpy's
/// default: linear interpolation between the closest ranks).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub count: u64,
    pub mean_m: f64,
    pub median_m: f64,
    pub p95_m: f64,
    pub max_m: f64,
}

/// The summary of `d` (reordered in place); None when empty.
pub fn summarize(d: &mut [f64]) -> Option<Summary> {
    if d.is_empty() {
        return None;
    }
    let n = d.len();
    // Pairwise sums keep the mean's rounding at numpy's level.
    fn pairwise(v: &[f64]) -> f64 {
        if v.len() <= 128 {
            v.iter().sum()
        } else {
            let (a, b) = v.split_at(v.len() / 2);
            pairwise(a) + pairwise(b)
        }
    }
    let mean_m = pairwise(d) / n as f64;
    let max_m = d.iter().copied().fold(f64::MIN, f64::max);
    let mut pct = |q: f64| -> f64 {
        let rank = q / 100.0 * (n - 1) as f64;
        let lo = rank.floor() as usize;
        let t = rank - lo as f64;
        let (_, a, rest) = d.select_nth_unstable_by(lo, f64::total_cmp);
        let a = *a;
        if t == 0.0 || rest.is_empty() {
            return a;
        }
        let b = rest.iter().copied().fold(f64::MAX, f64::min);
        // numpy's _lerp: from the nearer end.
        if t >= 0.5 {
            b - (b - a) * (1.0 - t)
        } else {
            a + (b - a) * t
        }
    };
    let median_m = pct(50.0);
    let p95_m = pct(95.0);
    Some(Summary {
        count: n as u64,
        mean_m,
        median_m,
        p95_m,
        max_m,
    })
}

/// What the change computation needs of the reference cloud.
pub struct Previous<'a> {
    pub cloud: &'a Cloud,
    pub rows: u64,
    /// Bounds of its points (aligned frame), if known.
    pub bounds: Option<BoundingBox>,
}

/// The distance of every point of `cur` to `prev`, `on_cur` called with every point of `cur`
/// exactly once (so one pass also accumulates its occupancy).
pub fn change(
    prev: &Previous<'_>,
    cur: &Cloud,
    cur_rows: u64,
    cur_bounds: Option<BoundingBox>,
    tiling: Tiling,
    threads: usize,
    mut on_cur: impl FnMut(&[[f64; 3]]) -> Result<(), CloudError>,
) -> Result<Vec<f64>, CloudError> {
    let tree_err = |m: String| CloudError {
        path: prev.cloud.files.first().cloned().unwrap_or_default(),
        message: m,
    };
    let (Some(pb), Some(cb)) = (prev.bounds, cur_bounds) else {
        // One side has no points: no distances, but `cur` is still seen whole.
        cur.for_each_batch(None, threads, |b| on_cur(b))?;
        return Ok(vec![]);
    };
    if prev.rows <= tiling.max_points {
        let refs = Vec::with_capacity(prev.rows as usize);
        let refs = prev.cloud.collect_into(None, threads, refs)?;
        let reference = Nearest::whole(refs).map_err(tree_err)?;
        // One per point of `cur`, allocated once.
        let mut distances = Vec::with_capacity(cur_rows as usize);
        cur.for_each_batch(None, threads, |b| {
            on_cur(b)?;
            distances.extend(reference.distances(b, threads));
            Ok(())
        })?;
        return Ok(distances);
    }
    // Tiles over the union of both boxes, about max_points reference points each.
    let all = BoundingBox {
        min: std::array::from_fn(|i| pb.min[i].min(cb.min[i])),
        max: std::array::from_fn(|i| pb.max[i].max(cb.max[i])),
    };
    let mut distances = Vec::with_capacity(cur_rows as usize);
    let (wx, wy) = (
        (all.max[0] - all.min[0]).max(1e-9),
        (all.max[1] - all.min[1]).max(1e-9),
    );
    let (nx, ny) = tile_counts(prev.rows, tiling.max_points, wx, wy);
    let (tx, ty) = (wx / nx as f64, wy / ny as f64);
    let tile_of = |p: &[f64; 3]| {
        let ix = (((p[0] - all.min[0]) / tx).floor() as isize).clamp(0, nx as isize - 1) as usize;
        let iy = (((p[1] - all.min[1]) / ty).floor() as isize).clamp(0, ny as isize - 1) as usize;
        (ix, iy)
    };
    let z = (f64::MIN, f64::MAX);
    for iy in 0..ny {
        for ix in 0..nx {
            // Closed on every side; the half-open split is `tile_of`'s.
            let edge = |i: usize, n: usize, lo: f64, w: f64, first: f64, last: f64| {
                (
                    if i == 0 { first } else { lo + i as f64 * w },
                    if i + 1 == n {
                        last
                    } else {
                        lo + (i + 1) as f64 * w
                    },
                )
            };
            let (x0, x1) = edge(ix, nx, all.min[0], tx, f64::MIN, f64::MAX);
            let (y0, y1) = edge(iy, ny, all.min[1], ty, f64::MIN, f64::MAX);
            // Grown by a hair: a point on an edge (common, coordinates being multiples of
            // 0.1 mm) may be `tile_of` this tile while rounding puts it just outside the
            // edge computed here; `tile_of` alone decides which tile a point is in.
            let tile = BoundingBox {
                min: [x0, y0, z.0],
                max: [x1, y1, z.1],
            }
            .grown(EDGE_SLACK * tx.max(ty));
            let mut queries: Vec<[f64; 3]> = Vec::new();
            cur.for_each_batch(Some(&tile), threads, |b| {
                let mine: Vec<[f64; 3]> = b
                    .iter()
                    .copied()
                    .filter(|p| tile_of(p) == (ix, iy))
                    .collect();
                on_cur(&mine)?;
                queries.extend(mine);
                Ok(())
            })?;
            if queries.is_empty() {
                continue;
            }
            let mut refs = prev
                .cloud
                .collect(Some(&tile.grown(tiling.halo_m)), threads)?;
            crate::archive::points::sort_along_curve(&mut refs);
            let mut far: Vec<([f64; 3], f64)> = Vec::new();
            if refs.is_empty() {
                far.extend(queries.iter().map(|q| (*q, f64::INFINITY)));
            } else {
                // Tiles are for clouds too large to hold twice: the boxes alone (on the
                // 20 M-point pair as fast as with the tree, and 65 MiB less at the peak).
                let reference = Nearest::build(refs, false).map_err(tree_err)?;
                let d = reference.distances(&queries, threads);
                for (q, d) in queries.iter().zip(d) {
                    if d <= tiling.halo_m {
                        distances.push(d);
                    } else {
                        far.push((*q, d));
                    }
                }
            }
            drop(queries);
            if !far.is_empty() {
                distances.extend(resolve_far(prev.cloud, &far, threads).map_err(|e| match e {
                    Far::Cloud(c) => c,
                    Far::Tree(m) => tree_err(m),
                })?);
            }
            crate::util::release_free_memory();
        }
    }
    Ok(distances)
}

/// How much a tile's box is grown beyond its edges, per metre of tile width (far more than
/// the rounding of an edge, far less than any point spacing).
const EDGE_SLACK: f64 = 1e-9;

/// Tiles over x and y of a `wx` × `wy` area holding `rows` reference points: about
/// `max_points` each (half as many again as that would need, as the points are not spread
/// evenly), near-square.
pub fn tile_counts(rows: u64, max_points: u64, wx: f64, wy: f64) -> (usize, usize) {
    let tiles = rows.div_ceil(max_points.max(1)) as f64 * 1.5;
    let nx = ((tiles * wx / wy).sqrt().ceil() as usize).clamp(1, 4096);
    let ny = (tiles / nx as f64).ceil().max(1.0) as usize;
    (nx, ny)
}

enum Far {
    Cloud(CloudError),
    Tree(String),
}

/// Exact distances of points whose neighbour lies beyond the halo: their true neighbour is
/// within the distance found (or anywhere, when none was).
fn resolve_far(prev: &Cloud, far: &[([f64; 3], f64)], threads: usize) -> Result<Vec<f64>, Far> {
    let reach = far.iter().map(|f| f.1).fold(0.0f64, f64::max);
    let within = reach.is_finite().then(|| {
        BoundingBox {
            min: std::array::from_fn(|i| far.iter().map(|f| f.0[i]).fold(f64::MAX, f64::min)),
            max: std::array::from_fn(|i| far.iter().map(|f| f.0[i]).fold(f64::MIN, f64::max)),
        }
        .grown(reach)
    });
    let mut refs = prev.collect(within.as_ref(), threads).map_err(Far::Cloud)?;
    crate::archive::points::sort_along_curve(&mut refs);
    let reference = Nearest::build(refs, true).map_err(Far::Tree)?;
    let queries: Vec<[f64; 3]> = far.iter().map(|f| f.0).collect();
    Ok(reference.distances(&queries, threads))
}

/// A plain cloud-to-cloud run between two Parquet files (x, y, z float64), as
/// `florarch c2c` and the benchmark run it: each phase timed.
#[derive(Debug, Clone, Serialize)]
pub struct FilesReport {
    pub count_reference: u64,
    pub summary: Option<Summary>,
    pub load_seconds: f64,
    pub build_seconds: f64,
    /// Queries only (the compared file's decoding excluded).
    pub query_seconds: f64,
    pub threads: usize,
}

/// Points of the compared file sorted and queried together.
const QUERY_CHUNK: usize = 1 << 22;

/// For every point of `compared`, the distance to the nearest point of `reference`; the
/// compared file is streamed a batch at a time.
pub fn between_files(
    reference: &std::path::Path,
    compared: &std::path::Path,
    threads: usize,
) -> Result<FilesReport, CloudError> {
    crate::util::in_pool(threads, || files_on_pool(reference, compared, threads))
}

fn files_on_pool(
    reference: &std::path::Path,
    compared: &std::path::Path,
    threads: usize,
) -> Result<FilesReport, CloudError> {
    let cloud = |p: &std::path::Path| Cloud {
        site: String::new(),
        timestep: 0,
        files: vec![p.to_path_buf()],
        transform: super::cloud::Rigid::identity(),
        crop: None,
    };
    let t0 = std::time::Instant::now();
    let refs = cloud(reference).collect(None, threads)?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let mut refs = refs;
    crate::archive::points::sort_along_curve(&mut refs);
    let count_reference = refs.len() as u64;
    let tree = Nearest::build(refs, true).map_err(|m| CloudError {
        path: reference.to_path_buf(),
        message: m,
    })?;
    let build_seconds = t1.elapsed().as_secs_f64();
    let mut d = Vec::new();
    let mut query_seconds = 0.0;
    // Queries in chunks of 4 M points, each in curve order (the file's order is the user's).
    let mut chunk: Vec<[f64; 3]> = Vec::new();
    let mut query = |chunk: &mut Vec<[f64; 3]>| {
        let t = std::time::Instant::now();
        crate::archive::points::sort_along_curve(chunk);
        d.extend(tree.distances(chunk, threads));
        chunk.clear();
        query_seconds += t.elapsed().as_secs_f64();
    };
    cloud(compared).for_each_batch(None, threads, |b| {
        chunk.extend_from_slice(b);
        if chunk.len() >= QUERY_CHUNK {
            query(&mut chunk);
        }
        Ok(())
    })?;
    query(&mut chunk);
    Ok(FilesReport {
        count_reference,
        summary: summarize(&mut d),
        load_seconds,
        build_seconds,
        query_seconds,
        threads,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_as_numpy() {
        // numpy: percentile([1,2,3,4], 50) = 2.5, 95 -> 3.85; mean 2.5.
        let mut d = vec![4.0, 1.0, 3.0, 2.0];
        let s = summarize(&mut d).unwrap();
        assert_eq!((s.mean_m, s.median_m, s.max_m), (2.5, 2.5, 4.0));
        assert!((s.p95_m - 3.85).abs() < 1e-15);
        let mut one = vec![7.0];
        let s = summarize(&mut one).unwrap();
        assert_eq!((s.median_m, s.p95_m), (7.0, 7.0));
        assert!(summarize(&mut []).is_none());
    }

    #[test]
    fn nearest_distances_equal_brute_force_near_and_far() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        use rand::{Rng, SeedableRng};
        // A dense, thin patch, as a scanned surface; queries on it and up to 0.3 m above it
        // (new shoots), in curve order so that near and far ones come in runs.
        let mut pts: Vec<[f64; 3]> = (0..20_000)
            .map(|_| {
                [
                    rng.random::<f64>(),
                    rng.random::<f64>(),
                    1e-3 * rng.random::<f64>(),
                ]
            })
            .collect();
        crate::archive::points::sort_along_curve(&mut pts);
        let mut qs: Vec<[f64; 3]> = (0..6000)
            .map(|k| {
                let z = if k % 3 == 0 {
                    0.3 * rng.random::<f64>()
                } else {
                    0.0
                };
                [rng.random::<f64>(), rng.random::<f64>(), z]
            })
            .collect();
        crate::archive::points::sort_along_curve(&mut qs);
        let both = Nearest::build(pts.clone(), true).unwrap().distances(&qs, 2);
        let boxes = Nearest::build(pts.clone(), false)
            .unwrap()
            .distances(&qs, 2);
        assert_eq!(both, boxes);
        assert_eq!(both.len(), qs.len());
        for (q, d) in qs.iter().zip(both) {
            let brute = pts
                .iter()
                .map(|p| {
                    let (x, y, z) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    x * x + y * y + z * z
                })
                .fold(f64::MAX, f64::min)
                .sqrt();
            assert_eq!(d, brute, "query {q:?}");
        }
    }
}
