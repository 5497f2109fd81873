//! Nearest points for queries far from a dense cloud: a hierarchy of tight boxes over the
//! cloud's points in curve order, searched a run of queries at a time.
//!
//! Why not the k-d tree alone: a k-d tree's cells are the space between split planes, so a
//! leaf of a scanned surface reaches far out into the empty space beside it. A query a few
//! centimetres off a surface scanned at 0.4 mm then visits every leaf whose cell its ball
//! touches: 17–28 µs a query on the 18-timestep bench site, whose new shoots are 1.2 M such
//! queries a timestep. Here each box is the bounds of its points, so a search leaves a
//! surface's boxes once they are farther than the best point found: 2.2 µs a query there.
//!
//! The boxes are those of consecutive points along the curve (a linear bounding-volume
//! hierarchy), so building it is one pass: [`LEAF`] points a leaf, [`FAN`] boxes a parent.
//! A run of queries near each other along the curve shares one walk: the nearest point of
//! its middle query, found best first, bounds every query's distance; the leaves within that
//! bound of the run's box are gathered once, nearest first, and each query scans those that
//! can still hold a nearer point.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Points per leaf.
const LEAF: usize = 16;
/// Leaves each side of a run's first bound along the curve, scanned for every query.
const NEIGHBOURS: usize = 1;
/// Children per box above the leaves.
const FAN: usize = 8;

/// Bounds of points: min then max per axis.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    min: [f64; 3],
    max: [f64; 3],
}

impl Bounds {
    const EMPTY: Bounds = Bounds {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };

    fn add(&mut self, b: &Bounds) {
        for i in 0..3 {
            self.min[i] = self.min[i].min(b.min[i]);
            self.max[i] = self.max[i].max(b.max[i]);
        }
    }

    /// Squared distance from `q` to the box, never more than the computed squared distance to
    /// any point inside it (each axis's difference rounds monotonically).
    #[inline]
    fn squared_distance(&self, q: &[f64; 3]) -> f64 {
        let mut s = 0.0;
        for i in 0..3 {
            let v = (self.min[i] - q[i]).max(q[i] - self.max[i]).max(0.0);
            s += v * v;
        }
        s
    }

    /// Squared distance between two boxes, never more than that of any point of one to any
    /// point of the other.
    #[inline]
    fn squared_distance_to(&self, b: &Bounds) -> f64 {
        let mut s = 0.0;
        for i in 0..3 {
            let v = (self.min[i] - b.max[i])
                .max(b.min[i] - self.max[i])
                .max(0.0);
            s += v * v;
        }
        s
    }
}

/// A box on the search's queue, nearest first.
#[derive(Debug, Clone, Copy)]
struct Pending {
    squared_m2: f64,
    level: u32,
    index: u32,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> Ordering {
        other.squared_m2.total_cmp(&self.squared_m2)
    }
}

/// A search's queue, stack and leaves, kept between runs so they are allocated once per
/// worker.
#[derive(Default)]
pub struct Scratch {
    heap: BinaryHeap<Pending>,
    stack: Vec<(usize, usize)>,
    leaves: Vec<(f64, usize)>,
}

/// The hierarchy over points in curve order (see `archive::points::sort_along_curve`).
pub struct Hierarchy {
    points: Vec<[f64; 3]>,
    /// `levels[0]` the leaves' boxes, each level above a box per [`FAN`] boxes below, the
    /// last at most [`FAN`] boxes.
    levels: Vec<Vec<Bounds>>,
}

impl Hierarchy {
    pub fn new(mut points: Vec<[f64; 3]>) -> Hierarchy {
        // Kept while the queries run: not with the spare room of a vector grown by doubling.
        points.shrink_to_fit();
        let leaves: Vec<Bounds> = points
            .chunks(LEAF)
            .map(|c| {
                let mut b = Bounds::EMPTY;
                for p in c {
                    b.add(&Bounds { min: *p, max: *p });
                }
                b
            })
            .collect();
        let mut levels = vec![leaves];
        while levels.last().is_some_and(|l| l.len() > FAN) {
            let below = levels.last().expect("a level");
            let above = below
                .chunks(FAN)
                .map(|c| {
                    let mut b = Bounds::EMPTY;
                    c.iter().for_each(|x| b.add(x));
                    b
                })
                .collect();
            levels.push(above);
        }
        Hierarchy { points, levels }
    }

    /// The point at `index` (the order given to [`Hierarchy::new`]).
    #[cfg(test)]
    fn point(&self, index: usize) -> [f64; 3] {
        self.points[index]
    }

    /// The median diagonal of a leaf's box (m): the scale below which a k-d tree's query
    /// stays cheap.
    pub fn leaf_diagonal_m(&self) -> f64 {
        let mut d: Vec<f64> = self.levels[0]
            .iter()
            .map(|b| {
                (0..3)
                    .map(|i| (b.max[i] - b.min[i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect();
        if d.is_empty() {
            return 0.0;
        }
        let mid = d.len() / 2;
        *d.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// The nearest point to each of `queries`, pushed to `out` as its index and squared
    /// distance (m²). The queries are best a short run along the curve: they share one walk
    /// down the boxes. `hint`, a point believed near them (the previous run's nearest),
    /// bounds the walk. Nothing is pushed when there are no points.
    pub fn nearest_run(
        &self,
        queries: &[[f64; 3]],
        hint: usize,
        out: &mut Vec<(usize, f64)>,
        scratch: &mut Scratch,
    ) {
        let Some(top) = self.levels.len().checked_sub(1) else {
            return;
        };
        if self.points.is_empty() || queries.is_empty() {
            return;
        }
        let first = out.len();
        // The middle query's nearest bounds every query's distance: an upper bound, near the
        // true one for queries near each other.
        let (centre, _) = self.nearest_one(&queries[queries.len() / 2], hint, &mut scratch.heap);
        let p = self.points[centre];
        let hint_leaf = centre / LEAF;
        // Its leaf and the leaves beside it along the curve tighten each query's bound.
        let around = hint_leaf.saturating_sub(NEIGHBOURS)
            ..(hint_leaf + NEIGHBOURS + 1).min(self.levels[0].len());
        let mut run = Bounds::EMPTY;
        for q in queries {
            run.add(&Bounds { min: *q, max: *q });
            let mut best = (centre, squared(q, &p));
            for leaf in around.clone() {
                self.scan(leaf, q, &mut best);
            }
            out.push(best);
        }
        let reach = out[first..].iter().map(|b| b.1).fold(0.0, f64::max);
        // Every leaf the run's box comes within `reach` of: each query's nearest is in one.
        let (stack, leaves) = (&mut scratch.stack, &mut scratch.leaves);
        stack.clear();
        leaves.clear();
        stack.extend((0..self.levels[top].len()).map(|i| (top, i)));
        while let Some((level, i)) = stack.pop() {
            let d = self.levels[level][i].squared_distance_to(&run);
            if d > reach {
                continue;
            }
            if level == 0 {
                leaves.push((d, i));
                continue;
            }
            let end = ((i + 1) * FAN).min(self.levels[level - 1].len());
            stack.extend((i * FAN..end).map(|c| (level - 1, c)));
        }
        leaves.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for (q, best) in queries.iter().zip(&mut out[first..]) {
            for &(d, leaf) in leaves.iter() {
                // No leaf from here on is nearer to this query than its best.
                if d >= best.1 {
                    break;
                }
                if !around.contains(&leaf) && self.levels[0][leaf].squared_distance(q) < best.1 {
                    self.scan(leaf, q, best);
                }
            }
        }
    }

    /// The nearest point to `q`, best first: boxes in order of their distance, until the
    /// next box is farther than the best point found. `hint` bounds it from the start.
    #[inline]
    fn nearest_one(
        &self,
        q: &[f64; 3],
        hint: usize,
        heap: &mut BinaryHeap<Pending>,
    ) -> (usize, f64) {
        let hint = hint.min(self.points.len() - 1);
        let mut best = (hint, squared(q, &self.points[hint]));
        heap.clear();
        let top = self.levels.len() - 1;
        for (i, b) in self.levels[top].iter().enumerate() {
            heap.push(Pending {
                squared_m2: b.squared_distance(q),
                level: top as u32,
                index: i as u32,
            });
        }
        while let Some(p) = heap.pop() {
            if p.squared_m2 >= best.1 {
                break;
            }
            let i = p.index as usize;
            if p.level == 0 {
                self.scan(i, q, &mut best);
                continue;
            }
            let below = &self.levels[p.level as usize - 1];
            let end = ((i + 1) * FAN).min(below.len());
            for (c, b) in below.iter().enumerate().take(end).skip(i * FAN) {
                let d = b.squared_distance(q);
                if d < best.1 {
                    heap.push(Pending {
                        squared_m2: d,
                        level: p.level - 1,
                        index: c as u32,
                    });
                }
            }
        }
        best
    }

    /// `best` improved by the points of leaf `leaf`.
    #[inline]
    fn scan(&self, leaf: usize, q: &[f64; 3], best: &mut (usize, f64)) {
        let start = leaf * LEAF;
        let end = (start + LEAF).min(self.points.len());
        let mut d = [f64::INFINITY; LEAF];
        for (d, x) in d.iter_mut().zip(&self.points[start..end]) {
            *d = squared(q, x);
        }
        for (k, &d) in d.iter().enumerate() {
            if d < best.1 {
                *best = (start + k, d);
            }
        }
    }
}

/// Squared distance, summed in the order kiddo sums it.
#[inline]
fn squared(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn nearest_equals_brute_force_near_and_far() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        // A dense patch of a plane, and runs of queries on it, just off it and far above it.
        let mut pts: Vec<[f64; 3]> = (0..5000)
            .map(|_| {
                [
                    rng.random::<f64>(),
                    rng.random::<f64>(),
                    0.001 * rng.random::<f64>(),
                ]
            })
            .collect();
        crate::archive::points::sort_along_curve(&mut pts);
        let h = Hierarchy::new(pts.clone());
        let mut scratch = Scratch::default();
        let (mut hint, mut out) = (0, vec![]);
        for k in 0..60 {
            let z = [0.0, 0.01, 0.3, 3.0][k % 4];
            let (x, y) = (rng.random::<f64>() * 1.4 - 0.2, rng.random::<f64>());
            // A run of ten near each other, as along the curve, or spread (k a multiple of 5).
            let spread = if k % 5 == 0 { 1.0 } else { 0.01 };
            let run: Vec<[f64; 3]> = (0..10)
                .map(|_| {
                    [
                        x + spread * rng.random::<f64>(),
                        y + spread * rng.random::<f64>(),
                        z,
                    ]
                })
                .collect();
            out.clear();
            h.nearest_run(&run, hint, &mut out, &mut scratch);
            assert_eq!(out.len(), run.len());
            for (q, &(i, d)) in run.iter().zip(&out) {
                let brute = pts.iter().map(|p| squared(q, p)).fold(f64::MAX, f64::min);
                assert_eq!(d, brute, "query {q:?}");
                assert_eq!(squared(q, &h.point(i)), d);
            }
            // The next run's hint, which may lie far from it: the result is still exact.
            hint = out[0].0;
        }
        out.clear();
        Hierarchy::new(vec![]).nearest_run(&[[0.0; 3]], 0, &mut out, &mut scratch);
        assert!(out.is_empty());
    }
}
