//! Voxel occupancy and height maps of one timestep, accumulated batch by batch: occupied
//! voxels (a sorted set of packed keys, so consecutive timesteps compare by merging), bounds,
//! centroid, the points a convex hull needs, and per height-map cell the highest and lowest
//! point and the count.
//!
//! Voxels and cells are anchored on a grid shared by every timestep of a site (its origin a
//! multiple of the voxel size), so "new in t" and "gone from t−1" compare the same voxels.

use std::collections::HashMap;

/// Bits per axis of a packed voxel key: ±2^20 voxels around the origin (±10 km at 1 cm).
const AXIS_BITS: u32 = 21;
const AXIS_OFFSET: i64 = 1 << (AXIS_BITS - 1);
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

/// A site's voxel grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    pub size_m: f64,
    /// Voxel index of the origin on every axis.
    pub origin: [i64; 3],
}

/// A point too far from the site's origin to be keyed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("point ({x}, {y}, {z}) lies more than 2^20 voxels from the site's grid origin")]
pub struct OutOfGrid {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl VoxelGrid {
    /// A grid of `size_m` voxels whose origin is near `min` (the site's lower corner).
    pub fn new(size_m: f64, min: [f64; 3]) -> VoxelGrid {
        VoxelGrid {
            size_m,
            origin: min.map(|v| (v / size_m).floor() as i64),
        }
    }

    #[inline]
    pub fn index(&self, p: [f64; 3]) -> [i64; 3] {
        p.map(|v| (v / self.size_m).floor() as i64)
    }

    #[inline]
    pub fn key(&self, p: [f64; 3]) -> Result<u64, OutOfGrid> {
        let i = self.index(p);
        let mut k = 0u64;
        for a in 0..3 {
            let v = i[a] - self.origin[a] + AXIS_OFFSET;
            if !(0..(1 << AXIS_BITS)).contains(&v) {
                return Err(OutOfGrid {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                });
            }
            // z highest: keys sort by height first.
            k |= (v as u64) << (AXIS_BITS * a as u32);
        }
        Ok(k)
    }

    /// Voxel index of a key.
    #[inline]
    pub fn unkey(&self, k: u64) -> [i64; 3] {
        std::array::from_fn(|a| {
            ((k >> (AXIS_BITS * a as u32)) & AXIS_MASK) as i64 - AXIS_OFFSET + self.origin[a]
        })
    }

    /// Centre of a voxel (m).
    pub fn centre(&self, i: [i64; 3]) -> [f64; 3] {
        i.map(|v| (v as f64 + 0.5) * self.size_m)
    }

    pub fn voxel_volume_m3(&self) -> f64 {
        self.size_m.powi(3)
    }

    /// The key of the voxel at index offset `d` from key `k`.
    #[inline]
    pub fn neighbour(k: u64, d: [i64; 3]) -> Option<u64> {
        let mut out = 0u64;
        for a in 0..3 {
            let shift = AXIS_BITS * a as u32;
            let v = ((k >> shift) & AXIS_MASK) as i64 + d[a];
            if !(0..(1 << AXIS_BITS)).contains(&v) {
                return None;
            }
            out |= (v as u64) << shift;
        }
        Some(out)
    }
}

/// A set of voxel keys, sorted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoxelSet(pub Vec<u64>);

impl VoxelSet {
    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    #[inline]
    pub fn position(&self, k: u64) -> Option<usize> {
        self.0.binary_search(&k).ok()
    }

    /// Keys of `self` not in `other` (a merge of the two sorted sets).
    pub fn count_not_in(&self, other: &VoxelSet) -> usize {
        let (a, b) = (&self.0, &other.0);
        let (mut i, mut j, mut n) = (0, 0, 0);
        while i < a.len() {
            if j >= b.len() || a[i] < b[j] {
                n += 1;
                i += 1;
            } else if a[i] == b[j] {
                i += 1;
                j += 1;
            } else {
                j += 1;
            }
        }
        n
    }

    /// Keys of `self` not in `other`.
    pub fn not_in(&self, other: &VoxelSet) -> Vec<u64> {
        self.0
            .iter()
            .copied()
            .filter(|k| other.position(*k).is_none())
            .collect()
    }
}

/// Keys gathered unsorted, sorted and deduplicated whenever they double.
#[derive(Debug, Default)]
struct KeyBuffer {
    keys: Vec<u64>,
    sorted: usize,
}

impl KeyBuffer {
    #[inline]
    fn push(&mut self, k: u64) {
        // Consecutive points (curve order) mostly share a voxel.
        if self.keys.last() != Some(&k) {
            self.keys.push(k);
            if self.keys.len() >= (2 * self.sorted).max(1 << 22) {
                self.compact();
            }
        }
    }

    fn compact(&mut self) {
        self.keys.sort_unstable();
        self.keys.dedup();
        self.sorted = self.keys.len();
    }

    fn finish(mut self) -> VoxelSet {
        self.compact();
        self.keys.shrink_to_fit();
        VoxelSet(self.keys)
    }
}

/// One height-map cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    pub z_max_m: f64,
    pub z_min_m: f64,
    pub points: u64,
}

/// The extreme points of voxel columns along each axis: every point of the cloud lies within
/// one voxel of their convex hull, so the hull of these is the cloud's hull to the voxel.
#[derive(Debug, Default)]
struct HullCandidates {
    columns: [HashMap<(i64, i64), ([f64; 3], [f64; 3])>; 3],
}

impl HullCandidates {
    #[inline]
    fn push(&mut self, i: [i64; 3], p: [f64; 3]) {
        for (axis, columns) in self.columns.iter_mut().enumerate() {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            columns
                .entry((i[a], i[b]))
                .and_modify(|(lo, hi)| {
                    if p[axis] < lo[axis] {
                        *lo = p;
                    }
                    if p[axis] > hi[axis] {
                        *hi = p;
                    }
                })
                .or_insert((p, p));
        }
    }

    fn points(self) -> Vec<[f64; 3]> {
        let mut v: Vec<[f64; 3]> = self
            .columns
            .into_iter()
            .flat_map(|c| c.into_values().flat_map(|(lo, hi)| [lo, hi]))
            .collect();
        v.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        v.dedup();
        v
    }
}

/// What one pass over a timestep's points accumulates.
#[derive(Debug)]
pub struct Accumulator {
    grid: VoxelGrid,
    cell_m: f64,
    keys: KeyBuffer,
    points: u64,
    sum: [f64; 3],
    min: [f64; 3],
    max: [f64; 3],
    hull: HullCandidates,
    cells: HashMap<(i32, i32), Cell>,
    /// Lowest z inside the static region, if one is given.
    static_region: Option<crate::query::bbox::BoundingBox>,
    static_min_z: f64,
    static_points: u64,
}

/// The occupancy of one timestep.
#[derive(Debug, Clone)]
pub struct Occupancy {
    pub points: u64,
    pub voxels: VoxelSet,
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub centroid: [f64; 3],
    pub hull_volume_m3: Option<f64>,
    /// Lowest z of the static region's points, or of the cloud (None without points).
    pub base_z_m: Option<f64>,
    pub static_points: u64,
    /// Height-map cells by (cell_x, cell_y), sorted.
    pub cells: Vec<((i32, i32), Cell)>,
}

impl Accumulator {
    pub fn new(
        grid: VoxelGrid,
        cell_m: f64,
        static_region: Option<crate::query::bbox::BoundingBox>,
    ) -> Accumulator {
        Accumulator {
            grid,
            cell_m,
            keys: KeyBuffer::default(),
            points: 0,
            sum: [0.0; 3],
            min: [f64::MAX; 3],
            max: [f64::MIN; 3],
            hull: HullCandidates::default(),
            cells: HashMap::new(),
            static_region,
            static_min_z: f64::MAX,
            static_points: 0,
        }
    }

    pub fn push(&mut self, batch: &[[f64; 3]]) -> Result<(), OutOfGrid> {
        for &p in batch {
            self.keys.push(self.grid.key(p)?);
            self.hull.push(self.grid.index(p), p);
            self.points += 1;
            for a in 0..3 {
                self.sum[a] += p[a];
                self.min[a] = self.min[a].min(p[a]);
                self.max[a] = self.max[a].max(p[a]);
            }
            let c = (
                (p[0] / self.cell_m).floor() as i32,
                (p[1] / self.cell_m).floor() as i32,
            );
            self.cells
                .entry(c)
                .and_modify(|cell| {
                    cell.z_max_m = cell.z_max_m.max(p[2]);
                    cell.z_min_m = cell.z_min_m.min(p[2]);
                    cell.points += 1;
                })
                .or_insert(Cell {
                    z_max_m: p[2],
                    z_min_m: p[2],
                    points: 1,
                });
            if self.static_region.is_some_and(|b| b.contains(p)) {
                self.static_points += 1;
                self.static_min_z = self.static_min_z.min(p[2]);
            }
        }
        Ok(())
    }

    pub fn finish(self) -> Occupancy {
        let n = self.points;
        let candidates = self.hull.points();
        let mut cells: Vec<_> = self.cells.into_iter().collect();
        cells.sort_by_key(|(k, _)| *k);
        let base_z_m = if self.static_points > 0 {
            Some(self.static_min_z)
        } else {
            (n > 0).then_some(self.min[2])
        };
        Occupancy {
            points: n,
            voxels: self.keys.finish(),
            min: self.min,
            max: self.max,
            centroid: self.sum.map(|s| s / n.max(1) as f64),
            hull_volume_m3: hull_volume(&candidates),
            base_z_m,
            static_points: self.static_points,
            cells,
        }
    }
}

/// The volume of the convex hull of `points` (None when they span no volume).
pub fn hull_volume(points: &[[f64; 3]]) -> Option<f64> {
    if points.len() < 4 {
        return None;
    }
    // Centred, so the hull's arithmetic does not lose digits to far coordinates.
    let c: [f64; 3] =
        std::array::from_fn(|a| points.iter().map(|p| p[a]).sum::<f64>() / points.len() as f64);
    let pts: Vec<Vec<f64>> = points
        .iter()
        .map(|p| (0..3).map(|a| p[a] - c[a]).collect())
        .collect();
    let hull = chull::ConvexHullWrapper::try_new(&pts, None).ok()?;
    let v = hull.volume();
    (v.is_finite() && v > 0.0).then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_sort_by_height() {
        let g = VoxelGrid::new(0.01, [500_000.0, 4_200_000.0, 100.0]);
        let p = [500_003.456, 4_200_010.001, 101.5];
        let k = g.key(p).unwrap();
        assert_eq!(g.unkey(k), g.index(p));
        let higher = g.key([500_000.0, 4_200_000.0, 101.6]).unwrap();
        assert!(higher > k, "z is the most significant axis");
        assert!(g.key([0.0, 0.0, 0.0]).is_err(), "far from the origin");
        let n = VoxelGrid::neighbour(k, [1, -1, 0]).unwrap();
        let i = g.index(p);
        assert_eq!(g.unkey(n), [i[0] + 1, i[1] - 1, i[2]]);
    }

    #[test]
    fn sets_compare_by_merging() {
        let a = VoxelSet(vec![1, 3, 5, 7]);
        let b = VoxelSet(vec![3, 4, 7, 9]);
        assert_eq!(a.count_not_in(&b), 2);
        assert_eq!(b.count_not_in(&a), 2);
        assert_eq!(a.not_in(&b), vec![1, 5]);
        let mut kb = KeyBuffer::default();
        for k in [5u64, 5, 1, 9, 1, 5] {
            kb.push(k);
        }
        assert_eq!(kb.finish().0, vec![1, 5, 9]);
    }

    #[test]
    fn a_box_of_points_has_its_volume_and_height_map() {
        // A 0.2 × 0.1 × 0.3 m box sampled on a 1 cm lattice, off the voxel boundaries.
        let mut pts = vec![];
        let at = |i: i32| i as f64 * 0.01 + 0.005;
        for i in 0..=20 {
            for j in 0..=10 {
                for k in 0..=30 {
                    pts.push([at(i), at(j), at(k)]);
                }
            }
        }
        let g = VoxelGrid::new(0.05, [0.0; 3]);
        let mut acc = Accumulator::new(g, 0.1, None);
        acc.push(&pts).unwrap();
        let o = acc.finish();
        assert_eq!(o.points, pts.len() as u64);
        let hull = o.hull_volume_m3.unwrap();
        assert!((hull - 0.2 * 0.1 * 0.3).abs() < 1e-12, "{hull}");
        // x 0.005..0.205 in 5 cm voxels: 0..=4; y 0..=2; z 0..=6.
        assert_eq!(o.voxels.len(), 5 * 3 * 7);
        assert_eq!(o.cells.len(), 3 * 2);
        let (_, c) = o.cells[0];
        assert_eq!((c.z_min_m, c.z_max_m), (at(0), at(30)));
        assert!((o.centroid[2] - 0.155).abs() < 1e-12);
        assert_eq!(o.base_z_m, Some(at(0)));
    }
}
