//! An epoch's points in a uniform grid of cubic cells, for M3C2's fixed-radius searches.
//!
//! A cylinder 5 mm wide and 20 cm long crosses a scanned surface once or twice: a k-d tree
//! answers it as 20 overlapping balls, each descending the tree and scanning whole leaves
//! (on a 2 M-point plant pair about 50 points scanned for each one inside). The grid visits
//! only the cells the cylinder can reach, layer by layer along the axis's main direction,
//! and scans the points of the occupied ones: each point is tested once, with the same exact
//! test. Cells are ordered along a Morton curve, so neighbouring cells are near in memory.
//! Most cells a cylinder reaches are empty: a mask of the occupied cells of each block of
//! 4 × 4 × 4 answers those first (and skips a whole layer of the cylinder whose blocks are
//! empty). The mask's bits are the cells' Morton order within the block, so an occupied
//! cell's points are found by its rank among the block's occupied cells, with no hash.

use rustc_hash::FxHashMap;

/// Points sorted by cell, and where each occupied cell's points are.
pub struct CellGrid {
    cell_m: f64,
    /// 1 / `cell_m`: cells are found by a product (a division is several times slower).
    cells_per_m: f64,
    origin: [f64; 3],
    points: Vec<[f64; 3]>,
    cells: Cells,
    blocks: Blocks,
}

/// Where each occupied cell's points start.
enum Cells {
    /// Per block, the rank of its first occupied cell in `starts`; per occupied cell in the
    /// points' order, where its points start (and, last, the number of points).
    Ranked { first: Vec<u32>, starts: Vec<u32> },
    /// A grid too large for cell masks (or for the Morton code to order its blocks).
    Hashed(FxHashMap<[i32; 3], (u32, u32)>),
}

/// Which cells hold a point, by blocks of `side`³ cells over the cells from the origin to
/// the top: per block a mask of its 4 × 4 × 4 cells (or, on a grid too large for that, of
/// nothing finer than the block: all ones when it holds a point).
struct Blocks {
    side: i32,
    /// log2 of `side` (a cell's block is found by a shift: a division costs tens of cycles,
    /// and runs for every cell a cylinder visits).
    shift: u32,
    /// Cells along each axis.
    cells: [i32; 3],
    /// Blocks along each axis.
    dims: [usize; 3],
    masks: Vec<u64>,
}

/// Blocks at most: 32 MiB of masks.
const MAX_BLOCKS: usize = 1 << 22;

impl Blocks {
    fn new(cells: [i32; 3]) -> Blocks {
        let mut side = 4i32;
        let dims = |side: i32| cells.map(|n| (n as usize).div_ceil(side as usize).max(1));
        while dims(side).iter().product::<usize>() > MAX_BLOCKS {
            side *= 2;
        }
        let dims = dims(side);
        Blocks {
            side,
            shift: side.trailing_zeros(),
            cells,
            dims,
            masks: vec![0; dims.iter().product::<usize>()],
        }
    }

    /// The block of `cell`, and the cell's bit in its mask.
    #[inline]
    fn at(&self, cell: [i32; 3]) -> Option<(usize, u64)> {
        if (0..3).any(|a| cell[a] < 0 || cell[a] >= self.cells[a]) {
            return None;
        }
        let b = cell.map(|c| (c >> self.shift) as usize);
        let bit = if self.side == 4 {
            // The cell's Morton order within its block (x, y, z interleaved from bit 0).
            let [x, y, z] = cell;
            let order =
                (x & 1) | (y & 1) << 1 | (z & 1) << 2 | (x & 2) << 2 | (y & 2) << 3 | (z & 2) << 4;
            1 << order
        } else {
            u64::MAX
        };
        Some(((b[0] * self.dims[1] + b[1]) * self.dims[2] + b[2], bit))
    }

    /// Whether cells are ranked within their blocks: every block has a mask of cells, and the
    /// Morton code (21 bits an axis) keeps each block's cells together.
    fn ranked(&self) -> bool {
        self.side == 4 && self.cells.iter().all(|&n| n <= 1 << 21)
    }

    fn set(&mut self, cell: [i32; 3]) {
        if let Some((i, bit)) = self.at(cell) {
            self.masks[i] |= bit;
        }
    }

    /// Whether a block holds a point among the cells from `lo` to `hi` (inclusive).
    fn any(&self, lo: [i32; 3], hi: [i32; 3]) -> bool {
        let range = |a: usize| {
            let l = lo[a].max(0);
            let h = hi[a].min(self.cells[a] - 1);
            (l >> self.shift) as usize..=(h.max(0) >> self.shift) as usize
        };
        if (0..3).any(|a| lo[a].max(0) > hi[a].min(self.cells[a] - 1)) {
            return false;
        }
        for x in range(0) {
            for y in range(1) {
                let row = (x * self.dims[1] + y) * self.dims[2];
                if range(2).any(|z| self.masks[row + z] != 0) {
                    return true;
                }
            }
        }
        false
    }
}

/// Positions along a cylinder's axis (m): their count, sum and sum of squares.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Sums {
    pub n: f64,
    pub t: f64,
    pub t2: f64,
}

/// Moments of points about a centre: their count, the sums of their offsets and of the
/// offsets' products (xx, xy, xz, yy, yz, zz).
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Moments {
    pub n: f64,
    pub s1: [f64; 3],
    pub s2: [f64; 6],
}

impl Moments {
    /// Adds offset `d` with weight `w` (1, or 0 for a point outside).
    #[inline]
    pub fn add(&mut self, d: [f64; 3], w: f64) {
        let [x, y, z] = d.map(|v| v * w);
        self.n += w;
        self.s1[0] += x;
        self.s1[1] += y;
        self.s1[2] += z;
        self.s2[0] += x * d[0];
        self.s2[1] += x * d[1];
        self.s2[2] += x * d[2];
        self.s2[3] += y * d[1];
        self.s2[4] += y * d[2];
        self.s2[5] += z * d[2];
    }
}

/// Points summed side by side, each lane with its own sums: a single running sum is a chain
/// of dependent additions that leaves the processor waiting (and its order of addition is
/// fixed, so the compiler may not split it).
const LANES: usize = 2;

/// A cylinder's sums, one per lane.
#[derive(Default)]
struct Lanes {
    n: [f64; LANES],
    t: [f64; LANES],
    t2: [f64; LANES],
}

impl Lanes {
    /// Adds point `q` to lane `l` when it is in the cylinder about `c` along `axis`.
    #[inline(always)]
    fn add(
        &mut self,
        l: usize,
        q: &[f64; 3],
        c: &[f64; 3],
        axis: &[f64; 3],
        r2: f64,
        reach_m: f64,
    ) {
        let v = [q[0] - c[0], q[1] - c[1], q[2] - c[2]];
        let t = v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2];
        let inside = (t.abs() < reach_m) & (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - t * t <= r2);
        let w = inside as u8 as f64;
        self.n[l] += w;
        self.t[l] += w * t;
        self.t2[l] += w * t * t;
    }

    fn sums(&self) -> Sums {
        Sums {
            n: self.n.iter().sum(),
            t: self.t.iter().sum(),
            t2: self.t2.iter().sum(),
        }
    }
}

/// Bounds are widened by this share of a cell against rounding; the exact tests decide.
const PAD: f64 = 1e-6;

/// Cells per axis a Morton key tells apart.
const MORTON_SPAN: i32 = 1 << 21;

/// The lowest 21 bits of three cell indices, interleaved.
fn morton(c: [i32; 3]) -> u64 {
    fn spread(v: i32) -> u64 {
        let mut x = (v as u32 as u64) & 0x1f_ffff;
        x = (x | x << 32) & 0x1f_0000_0000_ffff;
        x = (x | x << 16) & 0x1f_0000_ff00_00ff;
        x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
        x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
        (x | x << 2) & 0x1249_2492_4924_9249
    }
    spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2
}

impl CellGrid {
    /// The grid of `points` in cells of `cell_m`.
    pub fn new(mut points: Vec<[f64; 3]>, cell_m: f64) -> Result<CellGrid, String> {
        if points.len() > u32::MAX as usize {
            return Err(format!(
                "{} points: at most {} per tile",
                points.len(),
                u32::MAX
            ));
        }
        let mut origin = [f64::MAX; 3];
        let mut top = [f64::MIN; 3];
        for p in &points {
            for a in 0..3 {
                origin[a] = origin[a].min(p[a]);
                top[a] = top[a].max(p[a]);
            }
        }
        if points.is_empty() {
            origin = [0.0; 3];
            top = [0.0; 3];
        }
        if (0..3).any(|a| (top[a] - origin[a]) / cell_m >= i32::MAX as f64 / 2.0) {
            return Err(format!(
                "the points span more than {} cells of {cell_m} m",
                i32::MAX / 2
            ));
        }
        // As `cell_of` finds the top point's cell, so that it is inside.
        let top_cell =
            [0, 1, 2].map(|a| ((top[a] - origin[a]) * (1.0 / cell_m)).floor() as i32 + 1);
        let blocks = Blocks::new(top_cell);
        let mut grid = CellGrid {
            cell_m,
            cells_per_m: 1.0 / cell_m,
            origin,
            points: Vec::new(),
            cells: if blocks.ranked() {
                Cells::Ranked {
                    first: vec![u32::MAX; blocks.masks.len()],
                    starts: Vec::new(),
                }
            } else {
                Cells::Hashed(FxHashMap::default())
            },
            blocks,
        };
        // `top_cell` is one past the last cell on each axis.
        if top_cell.iter().all(|&c| c <= MORTON_SPAN) {
            // Each cell its own key: half the sort's memory of (key, cell).
            crate::util::par_sort_by_cached_key(&mut points, || (), |_, p| morton(grid.cell_of(p)));
        } else {
            crate::util::par_sort_by_cached_key(
                &mut points,
                || (),
                |_, p| {
                    let c = grid.cell_of(p);
                    (morton(c), c)
                },
            );
        }
        let mut start = 0usize;
        while start < points.len() {
            let c = grid.cell_of(&points[start]);
            let mut end = start + 1;
            while end < points.len() && grid.cell_of(&points[end]) == c {
                end += 1;
            }
            grid.blocks.set(c);
            match &mut grid.cells {
                Cells::Ranked { first, starts } => {
                    let (b, _) = grid.blocks.at(c).expect("a point's cell is in the grid");
                    if first[b] == u32::MAX {
                        first[b] = starts.len() as u32;
                    }
                    starts.push(start as u32);
                }
                Cells::Hashed(cells) => {
                    cells.insert(c, (start as u32, end as u32));
                }
            }
            start = end;
        }
        if let Cells::Ranked { starts, .. } = &mut grid.cells {
            starts.push(points.len() as u32);
        }
        grid.points = points;
        Ok(grid)
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The points, in the grid's order.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The points, the grid given up.
    pub fn into_points(self) -> Vec<[f64; 3]> {
        self.points
    }

    fn cell_of(&self, p: &[f64; 3]) -> [i32; 3] {
        [0, 1, 2].map(|a| ((p[a] - self.origin[a]) * self.cells_per_m).floor() as i32)
    }

    /// The cell index along axis `a` of coordinate `v`, clamped to what an i32 holds.
    #[inline]
    fn index(&self, v: f64, a: usize) -> i32 {
        // Truncated and stepped down below zero: `f64::floor` is a library call on the
        // baseline x86-64 (no SSE4.1), and this runs several times a cylinder layer.
        let x = ((v - self.origin[a]) * self.cells_per_m).clamp(i32::MIN as f64, i32::MAX as f64);
        let t = x as i32;
        t - i32::from((t as f64) > x)
    }

    /// The points of one cell (none for an empty one).
    #[inline]
    fn cell(&self, cell: [i32; 3]) -> &[[f64; 3]] {
        let Some((b, bit)) = self.blocks.at(cell) else {
            return &[];
        };
        let mask = self.blocks.masks[b];
        if mask & bit == 0 {
            return &[];
        }
        let (start, end) = match &self.cells {
            Cells::Ranked { first, starts } => {
                let k = (first[b] + (mask & (bit - 1)).count_ones()) as usize;
                (starts[k], starts[k + 1])
            }
            Cells::Hashed(cells) => match cells.get(&cell) {
                Some(&range) => range,
                None => return &[],
            },
        };
        &self.points[start as usize..end as usize]
    }

    /// The moments about `c` of the points strictly closer than `radius_m` to it (the k-d
    /// tree's test: the squared distance, summed x, y, z, below the squared radius), summed
    /// without a branch as in [`CellGrid::cylinder`].
    pub fn ball(&self, c: &[f64; 3], radius_m: f64) -> Moments {
        let mut m = Moments::default();
        let r2 = radius_m * radius_m;
        let g = self.cell_m;
        let pad = radius_m + PAD * g;
        let lo = [0, 1, 2].map(|a| self.index(c[a] - pad, a));
        let hi = [0, 1, 2].map(|a| self.index(c[a] + pad, a));
        // The squared distance from c to the cell's box along one axis.
        let gap = |i: i32, a: usize| {
            let low = self.origin[a] + i as f64 * g;
            (low - c[a]).max(c[a] - low - g).max(0.0).powi(2)
        };
        for x in lo[0]..=hi[0] {
            let gx = gap(x, 0);
            for y in lo[1]..=hi[1] {
                let gxy = gx + gap(y, 1);
                if gxy > pad * pad {
                    continue;
                }
                for z in lo[2]..=hi[2] {
                    if gxy + gap(z, 2) > pad * pad {
                        continue;
                    }
                    for q in self.cell([x, y, z]) {
                        let d = [q[0] - c[0], q[1] - c[1], q[2] - c[2]];
                        let w = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < r2) as u8 as f64;
                        m.add(d, w);
                    }
                }
            }
        }
        m
    }

    /// The positions along `axis` (a unit vector) of the points whose distance to the axis
    /// through `c` is at most `radius_m` and whose position is strictly within ±`reach_m`:
    /// their count, sum and sum of squares. Summed without a branch (a point inside adds
    /// itself, one outside zeros): about half the points scanned are inside, and a branch on
    /// that would mispredict about as often as not.
    pub fn cylinder(&self, c: &[f64; 3], axis: &[f64; 3], radius_m: f64, reach_m: f64) -> Sums {
        let mut lanes = Lanes::default();
        let g = self.cell_m;
        let r2 = radius_m * radius_m;
        // How far a point off the axis can be along each coordinate.
        let e = axis.map(|v| radius_m * (1.0 - v * v).max(0.0).sqrt() + PAD * g);
        // Layers across the axis's main direction k; the other two, i and j, within a layer.
        let k = (0..3)
            .max_by(|&a, &b| axis[a].abs().total_cmp(&axis[b].abs()))
            .unwrap_or(2);
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        let extent = reach_m * axis[k].abs() + e[k];
        // A cell whose centre is farther from the axis than this holds no point of it.
        let near = radius_m + g * (3f64.sqrt() / 2.0 + PAD);
        let mut cell = [0i32; 3];
        for layer in self.index(c[k] - extent, k)..=self.index(c[k] + extent, k) {
            let low = self.origin[k] + layer as f64 * g;
            let (t0, t1) = (
                (low - e[k] - c[k]) / axis[k],
                (low + g + e[k] - c[k]) / axis[k],
            );
            let (t0, t1) = (t0.min(t1).max(-reach_m), t0.max(t1).min(reach_m));
            if t0 > t1 {
                continue;
            }
            let range = |a: usize| {
                let (u, v) = (c[a] + t0 * axis[a], c[a] + t1 * axis[a]);
                (
                    self.index(u.min(v) - e[a], a),
                    self.index(u.max(v) + e[a], a),
                )
            };
            let ((i0, i1), (j0, j1)) = (range(i), range(j));
            // Far from the surface a whole layer's cells are in empty blocks.
            let (mut lo, mut hi) = ([layer; 3], [layer; 3]);
            (lo[i], hi[i], lo[j], hi[j]) = (i0, i1, j0, j1);
            if !self.blocks.any(lo, hi) {
                continue;
            }
            cell[k] = layer;
            for ci in i0..=i1 {
                cell[i] = ci;
                for cj in j0..=j1 {
                    cell[j] = cj;
                    let centre = [0, 1, 2].map(|a| self.origin[a] + (cell[a] as f64 + 0.5) * g);
                    let v = [0, 1, 2].map(|a| centre[a] - c[a]);
                    let t = v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2];
                    if v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - t * t > near * near {
                        continue;
                    }
                    let points = self.cell(cell);
                    let mut pairs = points.chunks_exact(LANES);
                    for pair in &mut pairs {
                        for (l, q) in pair.iter().enumerate() {
                            lanes.add(l, q, c, axis, r2, reach_m);
                        }
                    }
                    for q in pairs.remainder() {
                        lanes.add(0, q, c, axis, r2, reach_m);
                    }
                }
            }
        }
        lanes.sums()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn cloud(seed: u64, n: usize) -> Vec<[f64; 3]> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.random_range(-0.05..0.05)))
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    /// What a scan of every point finds.
    fn brute(
        points: &[[f64; 3]],
        c: &[f64; 3],
        axis: &[f64; 3],
        radius: f64,
        reach: f64,
    ) -> (Moments, Sums) {
        let (mut m, mut s) = (Moments::default(), Sums::default());
        for q in points {
            let d = [q[0] - c[0], q[1] - c[1], q[2] - c[2]];
            if (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)
                < radius * radius
            {
                m.add(d, 1.0);
            }
            let t = d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2];
            if t.abs() < reach && d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - t * t <= radius * radius
            {
                s.n += 1.0;
                s.t += t;
                s.t2 += t * t;
            }
        }
        (m, s)
    }

    fn assert_same(got: (Moments, Sums), want: (Moments, Sums)) {
        let (gm, gs) = got;
        let (wm, ws) = want;
        assert_eq!((gm.n, gs.n), (wm.n, ws.n));
        assert!(close(gs.t, ws.t) && close(gs.t2, ws.t2), "{gs:?} {ws:?}");
        for k in 0..3 {
            assert!(close(gm.s1[k], wm.s1[k]), "{gm:?} {wm:?}");
        }
        for k in 0..6 {
            assert!(close(gm.s2[k], wm.s2[k]), "{gm:?} {wm:?}");
        }
    }

    #[test]
    fn balls_and_cylinders_find_exactly_what_a_scan_of_every_point_finds() {
        let points = cloud(7, 20_000);
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        for cell_m in [0.002, 0.005, 0.013] {
            let grid = CellGrid::new(points.clone(), cell_m).unwrap();
            assert_eq!(grid.points().len(), points.len());
            assert!(matches!(grid.cells, Cells::Ranked { .. }));
            for _ in 0..200 {
                let c = [0, 1, 2].map(|_| rng.random_range(-0.06..0.06));
                let mut axis = [0, 1, 2].map(|_| rng.random_range(-1.0..1.0f64));
                let norm = axis.iter().map(|v| v * v).sum::<f64>().sqrt();
                axis = axis.map(|v| v / norm);
                let (radius, reach) =
                    (rng.random_range(0.001..0.02), rng.random_range(0.001..0.08));
                let got = (
                    grid.ball(&c, radius),
                    grid.cylinder(&c, &axis, radius, reach),
                );
                assert_same(got, brute(&points, &c, &axis, radius, reach));
            }
        }
        // Axis-aligned cylinders (one layer direction, zero spread across it).
        let grid = CellGrid::new(points.clone(), 0.005).unwrap();
        for axis in [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]] {
            let got = grid.cylinder(&[0.0; 3], &axis, 0.01, 0.05);
            assert_eq!(got.n, brute(&points, &[0.0; 3], &axis, 0.01, 0.05).1.n);
            assert!(got.n > 100.0);
        }
    }

    #[test]
    fn a_grid_too_large_for_cell_masks_still_finds_every_point() {
        let mut points = cloud(9, 2_000);
        points.push([50.0, 50.0, 50.0]);
        let grid = CellGrid::new(points.clone(), 0.005).unwrap();
        assert!(grid.blocks.side > 4);
        let axis = [0.6, 0.0, 0.8];
        for c in [[0.0; 3], [0.01, -0.02, 0.03], [50.0, 50.0, 49.99]] {
            let got = (grid.ball(&c, 0.02), grid.cylinder(&c, &axis, 0.02, 0.05));
            assert_same(got, brute(&points, &c, &axis, 0.02, 0.05));
        }
        // Masks of cells, but more cells along x than the Morton code orders (21 bits): the
        // cells are hashed.
        // (A thin rod: a few blocks across.)
        let mut points: Vec<[f64; 3]> = cloud(10, 2_000)
            .into_iter()
            .map(|p| [p[0], p[1] * 0.03, p[2] * 0.03])
            .collect();
        points.push([2_100.0, 0.0, 0.0]);
        let grid = CellGrid::new(points.clone(), 0.001).unwrap();
        assert!(grid.blocks.side == 4 && matches!(grid.cells, Cells::Hashed(_)));
        for c in [[0.0; 3], [0.01, -0.001, 0.001], [2_100.0, 0.0, 0.001]] {
            let got = (grid.ball(&c, 0.003), grid.cylinder(&c, &axis, 0.003, 0.05));
            assert_same(got, brute(&points, &c, &axis, 0.003, 0.05));
        }
        assert!(grid.cylinder(&[0.0; 3], &axis, 0.003, 0.05).n > 10.0);
    }

    #[test]
    fn an_empty_grid_finds_nothing() {
        let grid = CellGrid::new(Vec::new(), 0.01).unwrap();
        assert_eq!(grid.ball(&[0.0; 3], 1.0), Moments::default());
        assert_eq!(
            grid.cylinder(&[0.0; 3], &[0.0, 0.0, 1.0], 1.0, 1.0),
            Sums::default()
        );
    }
}
