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

    /// The voxels whose centres lie above `z` (all of them if None): the artifact above its
    /// static scene, which the skeleton and the morphology read.
    pub fn above(&self, grid: &VoxelGrid, z: Option<f64>) -> VoxelSet {
        match z {
            None => self.clone(),
            Some(z) => VoxelSet(
                self.0
                    .iter()
                    .copied()
                    .filter(|&k| grid.centre(grid.unkey(k))[2] > z)
                    .collect(),
            ),
        }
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
            cells: HashMap::new(),
            static_region,
            static_min_z: f64::MAX,
            static_points: 0,
        }
    }

    pub fn push(&mut self, batch: &[[f64; 3]]) -> Result<(), OutOfGrid> {
        for &p in batch {
            self.keys.push(self.grid.key(p)?);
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
        let mut cells: Vec<_> = self.cells.into_iter().collect();
        cells.sort_by_key(|(k, _)| *k);
        let base_z_m = if self.static_points > 0 {
            Some(self.static_min_z)
        } else {
            (n > 0).then_some(self.min[2])
        };
        let voxels = self.keys.finish();
        Occupancy {
            points: n,
            hull_volume_m3: hull_volume_of_voxels(&self.grid, &voxels),
            voxels,
            min: self.min,
            max: self.max,
            centroid: self.sum.map(|s| s / n.max(1) as f64),
            base_z_m,
            static_points: self.static_points,
            cells,
        }
    }
}

/// The volume of the convex hull of the occupied voxels (their corners): it holds every point
/// and exceeds the points' hull by less than a voxel on each face. Keys sort by height, so a
/// slab of voxels comes at once; a corner that is a vertex of the 3-D hull is a vertex of the
/// 2-D hull of its slab's face (it is extreme in some direction, so within its plane too), so
/// the 3-D hull is taken of those few corners, in memory of one slab at a time.
pub fn hull_volume_of_voxels(grid: &VoxelGrid, set: &VoxelSet) -> Option<f64> {
    let mut corners: Vec<[i64; 3]> = Vec::new();
    let mut slab: Vec<(i64, i64)> = Vec::new();
    let mut at = 0;
    while at < set.len() {
        let iz = grid.unkey(set.0[at])[2];
        slab.clear();
        while at < set.len() {
            let i = grid.unkey(set.0[at]);
            if i[2] != iz {
                break;
            }
            // The four corners of the voxel's footprint.
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                slab.push((i[0] + dx, i[1] + dy));
            }
            at += 1;
        }
        for (x, y) in hull_2d(&mut slab) {
            corners.push([x, y, iz]);
            corners.push([x, y, iz + 1]);
        }
    }
    hull_volume_on_grid(&corners).map(|v| v * grid.voxel_volume_m3())
}

/// The volume of the convex hull of integer points, exact (in cubed grid units): the hull's
/// triangles from `chull`, their tetrahedra summed in integers, so that neither the order of
/// its faces nor how it splits coplanar ones changes a digit.
pub fn hull_volume_on_grid(points: &[[i64; 3]]) -> Option<f64> {
    if points.len() < 4 {
        return None;
    }
    let lo: [i64; 3] = std::array::from_fn(|a| points.iter().map(|p| p[a]).min().expect("points"));
    let pts: Vec<Vec<f64>> = points
        .iter()
        .map(|p| (0..3).map(|a| (p[a] - lo[a]) as f64).collect())
        .collect();
    let hull = chull::ConvexHullWrapper::try_new(&pts, None).ok()?;
    let (vertices, triangles) = hull.vertices_indices();
    let at = |i: usize| -> [i128; 3] { std::array::from_fn(|a| vertices[i][a].round() as i128) };
    let six_v: i128 = triangles
        .chunks_exact(3)
        .map(|t| {
            let (a, b, c) = (at(t[0]), at(t[1]), at(t[2]));
            a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0])
        })
        .sum();
    let v = six_v.unsigned_abs() as f64 / 6.0;
    (v > 0.0).then_some(v)
}

/// The vertices of the convex hull of grid points (Andrew's monotone chain: integers, so
/// exact), counter-clockwise; `pts` is sorted and deduplicated in place.
fn hull_2d(pts: &mut Vec<(i64, i64)>) -> Vec<(i64, i64)> {
    pts.sort_unstable();
    pts.dedup();
    if pts.len() < 3 {
        return pts.clone();
    }
    let cross = |o: (i64, i64), a: (i64, i64), b: (i64, i64)| {
        (a.0 - o.0) as i128 * (b.1 - o.1) as i128 - (a.1 - o.1) as i128 * (b.0 - o.0) as i128
    };
    let mut hull: Vec<(i64, i64)> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(i64, i64)>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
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
    fn the_voxel_hull_is_exact_for_voxel_shapes() {
        // An L of voxels in one slab plus a voxel above its corner: the hull of the corners.
        let g = VoxelGrid::new(1.0, [0.0; 3]);
        let mut keys: Vec<u64> = [
            [0, 0, 0],
            [1, 0, 0],
            [2, 0, 0],
            [0, 1, 0],
            [0, 2, 0],
            [0, 0, 1],
        ]
        .iter()
        .map(|i: &[i64; 3]| g.key(i.map(|v| v as f64 + 0.5)).unwrap())
        .collect();
        keys.sort_unstable();
        let v = hull_volume_of_voxels(&g, &VoxelSet(keys)).unwrap();
        // The slab-by-slab corners give the hull of all the voxels' corners.
        let mut all = vec![];
        for (x, y, z) in [
            (0, 0, 0),
            (1, 0, 0),
            (2, 0, 0),
            (0, 1, 0),
            (0, 2, 0),
            (0, 0, 1),
        ] {
            for c in 0..8 {
                all.push([x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1)]);
            }
        }
        assert_eq!(v, hull_volume_on_grid(&all).unwrap());
        // The slab alone is a prism of area 7 (the 3×3 square less the triangle (1,3)-(3,3)-
        // (3,1)); the voxel above adds less than the 7 a second slab would.
        assert!(v > 7.0 && v < 14.0, "{v}");
        // A unit cube of corners: 1.
        let cube: Vec<[i64; 3]> = (0..8).map(|c| [c & 1, c >> 1 & 1, c >> 2 & 1]).collect();
        assert_eq!(hull_volume_on_grid(&cube), Some(1.0));
        let mut sq = vec![(0, 0), (2, 0), (1, 1), (2, 2), (0, 2), (1, 0)];
        assert_eq!(hull_2d(&mut sq), vec![(0, 0), (2, 0), (2, 2), (0, 2)]);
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
        // The voxels' hull: x 0..0.25, y 0..0.15, z 0..0.35 (whole voxels).
        let hull = o.hull_volume_m3.unwrap();
        assert!((hull - 0.25 * 0.15 * 0.35).abs() < 1e-12, "{hull}");
        // x 0.005..0.205 in 5 cm voxels: 0..=4; y 0..=2; z 0..=6.
        assert_eq!(o.voxels.len(), 5 * 3 * 7);
        assert_eq!(o.cells.len(), 3 * 2);
        let (_, c) = o.cells[0];
        assert_eq!((c.z_min_m, c.z_max_m), (at(0), at(30)));
        assert!((o.centroid[2] - 0.155).abs() < 1e-12);
        assert_eq!(o.base_z_m, Some(at(0)));
    }
}
