//! Characteristics of a grid, the coordinates of the formation space (§3.1): boundary length,
//! clusters per state, density per state, the largest open area, heterogeneity.

use super::ca::Grid;
use serde::Serialize;
use std::collections::BTreeMap;

/// 4-adjacent pairs of cells in different states, each pair of cells once: W·H horizontal and
/// W·H vertical pairs on a torus at least 3 wide and high (on a 2-wide torus the wrap pair is
/// the inner pair again and is not counted twice); only the pairs inside the grid when
/// `periodic` is false.
pub fn boundary_pairs(g: &Grid, periodic: bool) -> u64 {
    let (w, h) = (g.width, g.height);
    let mut n = 0;
    for y in 0..h {
        for x in 0..w {
            let c = g.get(x, y);
            if (x + 1 < w || (periodic && w > 2)) && c != g.get((x + 1) % w, y) {
                n += 1;
            }
            if (y + 1 < h || (periodic && h > 2)) && c != g.get(x, (y + 1) % h) {
                n += 1;
            }
        }
    }
    n
}

/// The marching-squares contour length at iso-level 0.5 of a binary grid on a torus, with
/// midpoint interpolation: √2/2 per corner cut, 1 per straight crossing, √2 per saddle.
pub fn marching_squares_length(g: &Grid) -> f64 {
    let (w, h) = (g.width, g.height);
    let mut len = 0.0;
    for y in 0..h {
        for x in 0..w {
            let a = g.get(x, y);
            let b = g.get((x + 1) % w, y);
            let c = g.get((x + 1) % w, (y + 1) % h);
            let d = g.get(x, (y + 1) % h);
            let k = a as u32 + b as u32 + c as u32 + d as u32;
            len += match k {
                1 | 3 => std::f64::consts::FRAC_1_SQRT_2,
                2 if a == c => std::f64::consts::SQRT_2,
                2 => 1.0,
                _ => 0.0,
            };
        }
    }
    len
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Cluster sizes per state (descending), 4- or 8-connected, on a torus when `periodic`.
pub fn clusters(g: &Grid, eight: bool, periodic: bool) -> BTreeMap<u8, Vec<usize>> {
    let (w, h) = (g.width as i64, g.height as i64);
    let mut parent: Vec<usize> = (0..g.cells.len()).collect();
    let offsets: &[(i64, i64)] = if eight {
        &[(1, 0), (0, 1), (1, 1), (1, -1)]
    } else {
        &[(1, 0), (0, 1)]
    };
    for y in 0..h {
        for x in 0..w {
            for &(dx, dy) in offsets {
                let (nx, ny) = (x + dx, y + dy);
                let (nx, ny) = if periodic {
                    (nx.rem_euclid(w), ny.rem_euclid(h))
                } else if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    continue;
                } else {
                    (nx, ny)
                };
                let (i, j) = ((y * w + x) as usize, (ny * w + nx) as usize);
                if g.cells[i] == g.cells[j] {
                    let (a, b) = (find(&mut parent, i), find(&mut parent, j));
                    if a != b {
                        parent[a] = b;
                    }
                }
            }
        }
    }
    let mut sizes: BTreeMap<usize, (u8, usize)> = BTreeMap::new();
    for i in 0..g.cells.len() {
        let r = find(&mut parent, i);
        sizes.entry(r).or_insert((g.cells[i], 0)).1 += 1;
    }
    let mut out: BTreeMap<u8, Vec<usize>> = BTreeMap::new();
    for (_, (state, n)) in sizes {
        out.entry(state).or_default().push(n);
    }
    for v in out.values_mut() {
        v.sort_unstable_by(|a, b| b.cmp(a));
    }
    out
}

/// Every characteristic of a grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Characteristics {
    pub boundary_pairs: u64,
    /// Binary grids only.
    pub marching_squares_length: Option<f64>,
    /// Clusters per state, 4-connected: count.
    pub clusters4: BTreeMap<u8, usize>,
    /// Clusters per state, 8-connected: count.
    pub clusters8: BTreeMap<u8, usize>,
    /// The size distribution: cluster sizes per state, largest first, 4- and 8-connected.
    pub cluster_sizes4: BTreeMap<u8, Vec<usize>>,
    pub cluster_sizes8: BTreeMap<u8, Vec<usize>>,
    /// Share of cells per state.
    pub density: BTreeMap<u8, f64>,
    /// Cells of the largest 4-connected area of state 0, the open (unoccupied) state.
    pub largest_open_area: usize,
    /// Share of 4-adjacent pairs in different states (0 uniform, 1 a perfect checkerboard).
    pub heterogeneity: f64,
}

pub fn characteristics(g: &Grid, states: u8, periodic: bool) -> Characteristics {
    let b = boundary_pairs(g, periodic);
    let (w, h) = (g.width as u64, g.height as u64);
    let pairs = if periodic {
        2 * w * h
    } else {
        (w - 1) * h + w * (h - 1)
    };
    let c4 = clusters(g, false, periodic);
    let c8 = clusters(g, true, periodic);
    let n = g.cells.len() as f64;
    Characteristics {
        boundary_pairs: b,
        marching_squares_length: (states == 2 && periodic).then(|| marching_squares_length(g)),
        clusters4: (0..states)
            .map(|s| (s, c4.get(&s).map_or(0, Vec::len)))
            .collect(),
        clusters8: (0..states)
            .map(|s| (s, c8.get(&s).map_or(0, Vec::len)))
            .collect(),
        density: (0..states)
            .map(|s| (s, g.cells.iter().filter(|&&c| c == s).count() as f64 / n))
            .collect(),
        largest_open_area: c4.get(&0).and_then(|v| v.first().copied()).unwrap_or(0),
        cluster_sizes4: c4.clone(),
        cluster_sizes8: c8.clone(),
        heterogeneity: if pairs == 0 {
            0.0
        } else {
            b as f64 / pairs as f64
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a torus 2 cells wide the wrap pair of a row is its inner pair again: counted once
    /// here (the reference document's Fig. 6 gives the 2x2 stripes length 2, the
    /// checkerboards 4), twice by numpy's `g != roll(g)` (the peer's W·H + W·H pairs).
    #[test]
    fn a_2_wide_torus_counts_each_pair_of_cells_once() {
        let stripes = Grid::new(2, 2, vec![0, 1, 0, 1]);
        let checker = Grid::new(2, 2, vec![0, 1, 1, 0]);
        assert_eq!(boundary_pairs(&stripes, true), 2);
        assert_eq!(boundary_pairs(&checker, true), 4);
        // 2 wide, 4 high: the rolled count doubles the horizontal pairs only.
        let g = Grid::new(2, 4, vec![0, 1, 1, 1, 0, 0, 1, 0]);
        let rolled = |dx: usize, dy: usize| {
            (0..4)
                .flat_map(|y| (0..2).map(move |x| (x, y)))
                .filter(|&(x, y)| g.get(x, y) != g.get((x + dx) % 2, (y + dy) % 4))
                .count() as u64
        };
        let (horizontal, vertical) = (rolled(1, 0), rolled(0, 1));
        assert_eq!((horizontal, vertical), (4, 6));
        assert_eq!(boundary_pairs(&g, true), horizontal / 2 + vertical);
    }

    #[test]
    fn on_small_known_grids() {
        // A vertical stripe on a 4x4 torus: two straight boundaries of 4 cells each.
        let g = Grid::new(4, 4, (0..16).map(|i| u8::from(i % 4 < 2)).collect());
        assert_eq!(boundary_pairs(&g, true), 8);
        assert_eq!(boundary_pairs(&g, false), 4);
        assert!((marching_squares_length(&g) - 8.0).abs() < 1e-12);
        let c = characteristics(&g, 2, true);
        assert_eq!(c.clusters4[&0], 1);
        assert_eq!(c.largest_open_area, 8);
        assert_eq!(c.heterogeneity, 0.25);
        // A checkerboard: every pair differs; 8-connected the diagonals join.
        let g = Grid::new(4, 4, (0..16).map(|i| ((i % 4 + i / 4) % 2) as u8).collect());
        let c = characteristics(&g, 2, true);
        assert_eq!(c.heterogeneity, 1.0);
        assert_eq!(c.clusters4[&1], 8);
        assert_eq!(c.clusters8[&1], 1);
        assert_eq!(c.cluster_sizes4[&1], vec![1; 8]);
        assert_eq!(c.cluster_sizes8[&0], vec![8]);
        // one dark cell: a diamond of four corner cuts
        let mut cells = vec![0u8; 16];
        cells[5] = 1;
        let g = Grid::new(4, 4, cells);
        assert!(
            (marching_squares_length(&g) - 4.0 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12
        );
    }
}
