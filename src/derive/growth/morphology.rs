//! Aggregate morphology of one timestep's occupancy (§3.3 of D3.1): local and global density,
//! heterogeneity, clusters, boundary surface and residual occupiable space, from the occupied
//! voxels above the static region (the artifact, not the scene it stands in).
//!
//! With n occupied voxels of edge v:
//! - global density = n·v³ / V_hull, V_hull the convex hull of the voxels' corners;
//! - local density of a window (cubes of [`WINDOW_VOXELS`] voxels on the site's grid) =
//!   occupied voxels in it / WINDOW_VOXELS³; the mean over windows holding any, and the
//!   heterogeneity = their standard deviation / their mean (coefficient of variation);
//! - clusters: 26-connected components of occupied voxels, their count and the largest's share;
//! - boundary = faces between an occupied and a free voxel × v² (m²);
//! - residual space = V_hull − n·v³ (m³), the free volume inside the hull;
//! - the largest free box: the axis-aligned box of most volume inside the voxels' bounding box
//!   with no occupied voxel in it, on cells of max(v, extent / [`BOX_CELLS`]) per axis (a cell
//!   is free when no occupied voxel touches it), so a site of any size costs the same.

use super::skeleton::Geodesic;
use super::voxels::{hull_volume_of_voxels, VoxelGrid};
use rustc_hash::FxHashMap;

/// The edge of a local-density window (voxels).
pub const WINDOW_VOXELS: i64 = 5;
/// The most cells per axis the largest free box is searched on.
pub const BOX_CELLS: i64 = 64;

/// The morphology of one timestep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Morphology {
    pub voxels: u64,
    pub density_global: Option<f64>,
    pub density_local_mean: f64,
    pub heterogeneity: f64,
    pub clusters: u64,
    pub largest_cluster_share: f64,
    pub boundary_m2: f64,
    pub residual_m3: Option<f64>,
    /// The largest free box's edges (m) and volume (m³).
    pub free_box_m: [f64; 3],
    pub free_box_m3: f64,
}

/// The morphology of a plant's voxels (those above the static region), its components those
/// of its geodesic graph.
pub fn morphology(graph: &Geodesic<'_>) -> Morphology {
    let (grid, set) = (graph.grid(), graph.voxels());
    let n = set.len();
    let v = grid.size_m;
    let occupied_m3 = n as f64 * v.powi(3);
    let hull_m3 = hull_volume_of_voxels(grid, set);
    let index: Vec<[i64; 3]> = set.0.iter().map(|&k| grid.unkey(k)).collect();
    // Local density over windows.
    let mut windows: FxHashMap<[i64; 3], u32> = FxHashMap::default();
    for i in &index {
        *windows
            .entry(i.map(|c| c.div_euclid(WINDOW_VOXELS)))
            .or_default() += 1;
    }
    let cube = (WINDOW_VOXELS * WINDOW_VOXELS * WINDOW_VOXELS) as f64;
    let local: Vec<f64> = windows.values().map(|&c| f64::from(c) / cube).collect();
    let mean = local.iter().sum::<f64>() / local.len() as f64;
    let var = local.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / local.len() as f64;
    // Boundary faces and clusters.
    let faces = [
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, 0, 1],
        [0, 0, -1],
    ];
    let mut boundary = 0u64;
    for &k in &set.0 {
        for d in faces {
            if VoxelGrid::neighbour(k, d)
                .and_then(|j| set.position(j))
                .is_none()
            {
                boundary += 1;
            }
        }
    }
    let (clusters, largest) = graph.components();
    let (free_box_m, free_box_m3) = largest_free_box(&index, v);
    Morphology {
        voxels: n as u64,
        density_global: hull_m3.filter(|h| *h > 0.0).map(|h| occupied_m3 / h),
        density_local_mean: mean,
        heterogeneity: if mean > 0.0 { var.sqrt() / mean } else { 0.0 },
        clusters: clusters as u64,
        largest_cluster_share: largest as f64 / n as f64,
        boundary_m2: boundary as f64 * v * v,
        residual_m3: hull_m3.map(|h| (h - occupied_m3).max(0.0)),
        free_box_m,
        free_box_m3,
    }
}

/// The largest axis-aligned box free of the voxels `index` (of edge `v`) inside their
/// bounding box, on cells of at least a voxel and at most [`BOX_CELLS`] per axis: its edges
/// (m) and volume (m³). For every pair of a bottom and a top cell layer, the columns free
/// through all layers between form a 2-D grid, whose largest free rectangle is found by the
/// histogram-and-stack method: O(nz² · nx · ny).
fn largest_free_box(index: &[[i64; 3]], v: f64) -> ([f64; 3], f64) {
    let lo: [i64; 3] = std::array::from_fn(|a| index.iter().map(|i| i[a]).min().unwrap_or(0));
    let hi: [i64; 3] = std::array::from_fn(|a| index.iter().map(|i| i[a]).max().unwrap_or(0));
    let span: [i64; 3] = std::array::from_fn(|a| hi[a] - lo[a] + 1);
    // Voxels per cell on each axis, and cells per axis.
    let per: [i64; 3] = span.map(|s| (s + BOX_CELLS - 1) / BOX_CELLS);
    let cells: [usize; 3] = std::array::from_fn(|a| ((span[a] + per[a] - 1) / per[a]) as usize);
    let [nx, ny, nz] = cells;
    let mut occupied = vec![false; nx * ny * nz];
    for i in index {
        let c: [usize; 3] = std::array::from_fn(|a| ((i[a] - lo[a]) / per[a]) as usize);
        occupied[(c[2] * ny + c[1]) * nx + c[0]] = true;
    }
    let mut best = (0usize, [0usize; 3]);
    let mut free = vec![true; nx * ny];
    let mut heights = vec![0usize; nx];
    for z0 in 0..nz {
        free.fill(true);
        for z1 in z0..nz {
            for (f, o) in free
                .iter_mut()
                .zip(&occupied[z1 * nx * ny..(z1 + 1) * nx * ny])
            {
                *f &= !o;
            }
            let layers = z1 - z0 + 1;
            // Largest rectangle of free columns: rows of y, histograms along x.
            heights.fill(0);
            for y in 0..ny {
                for x in 0..nx {
                    heights[x] = if free[y * nx + x] { heights[x] + 1 } else { 0 };
                }
                let (area, w, h) = largest_rectangle(&heights);
                if area * layers > best.0 {
                    best = (area * layers, [w, h, layers]);
                }
            }
        }
    }
    let edges: [f64; 3] = std::array::from_fn(|a| best.1[a] as f64 * per[a] as f64 * v);
    (edges, edges[0] * edges[1] * edges[2])
}

/// The largest rectangle under a histogram: (area, width, height).
fn largest_rectangle(heights: &[usize]) -> (usize, usize, usize) {
    let mut stack: Vec<(usize, usize)> = vec![]; // (start, height)
    let mut best = (0, 0, 0);
    for (i, &h) in heights.iter().chain(std::iter::once(&0)).enumerate() {
        let mut start = i;
        while let Some(&(s, top)) = stack.last() {
            if top < h {
                break;
            }
            stack.pop();
            let width = i - s;
            if top * width > best.0 {
                best = (top * width, width, top);
            }
            start = s;
        }
        stack.push((start, h));
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::derive::growth::voxels::VoxelSet;

    fn set_of(grid: &VoxelGrid, cells: impl Iterator<Item = [i64; 3]>) -> VoxelSet {
        let mut keys: Vec<u64> = cells.map(|i| grid.key(grid.centre(i)).unwrap()).collect();
        keys.sort_unstable();
        keys.dedup();
        VoxelSet(keys)
    }

    fn cube(lo: [i64; 3], n: i64) -> impl Iterator<Item = [i64; 3]> {
        (0..n * n * n).map(move |i| [lo[0] + i % n, lo[1] + i / n % n, lo[2] + i / (n * n)])
    }

    #[test]
    fn a_solid_cube_is_dense_one_cluster_and_has_no_free_space() {
        let grid = VoxelGrid::new(0.1, [0.0; 3]);
        let set = set_of(&grid, cube([0, 0, 0], 10));
        let m = morphology(&Geodesic::of(&grid, &set).unwrap());
        assert_eq!((m.voxels, m.clusters), (1000, 1));
        assert!((m.density_global.unwrap() - 1.0).abs() < 1e-12);
        assert!((m.density_local_mean - 1.0).abs() < 1e-12 && m.heterogeneity.abs() < 1e-12);
        assert!((m.boundary_m2 - 6.0).abs() < 1e-9, "{}", m.boundary_m2);
        assert!(m.residual_m3.unwrap().abs() < 1e-9);
        assert_eq!(m.free_box_m3, 0.0);
    }

    #[test]
    fn a_hollow_shell_holds_its_room_and_two_cubes_are_two_clusters() {
        let grid = VoxelGrid::new(0.1, [0.0; 3]);
        // A 10-voxel shell one voxel thick: an 8 × 8 × 8 room inside.
        let shell = cube([0, 0, 0], 10).filter(|i| i.iter().any(|&c| c == 0 || c == 9));
        let set = set_of(&grid, shell);
        let m = morphology(&Geodesic::of(&grid, &set).unwrap());
        assert_eq!(m.voxels, 1000 - 512);
        assert_eq!(m.free_box_m.map(|e| (e * 10.0).round() as i64), [8, 8, 8]);
        assert!((m.residual_m3.unwrap() - 0.512).abs() < 1e-9);
        // Outer faces and the room's: 6 · 100 + 6 · 64 faces of 0.01 m².
        assert!((m.boundary_m2 - (600.0 + 384.0) * 0.01).abs() < 1e-9);
        let two = cube([0, 0, 0], 3).chain(cube([5, 0, 0], 3));
        let set = set_of(&grid, two);
        let m = morphology(&Geodesic::of(&grid, &set).unwrap());
        assert_eq!(m.clusters, 2);
        assert!((m.largest_cluster_share - 0.5).abs() < 1e-12);
        // Between them a free slab 2 voxels wide, 3 deep and 3 high.
        assert_eq!(m.free_box_m.map(|e| (e * 10.0).round() as i64), [2, 3, 3]);
        // Windows of 5: the first holds 27 voxels, the second (x 5..9) 27.
        assert!((m.density_local_mean - 27.0 / 125.0).abs() < 1e-12);
    }

    #[test]
    fn the_largest_rectangle_under_a_histogram() {
        assert_eq!(largest_rectangle(&[2, 1, 5, 6, 2, 3]), (10, 2, 5));
        assert_eq!(largest_rectangle(&[0, 0]), (0, 0, 0));
        assert_eq!(largest_rectangle(&[3, 3, 3]), (9, 3, 3));
    }
}
