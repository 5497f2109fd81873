//! A grown structure's 2-D occupancy and its aggregate morphology (§3.3 of D3.1), so that
//! `vmc evolve --objective morphology` can steer the VMC towards a spatial quality rather than
//! a height or a count.
//!
//! The modules are drawn into square cells of [`CELL_MODULES`] over a frame that holds any
//! structure of the setup's size (a module is one length long, so nothing of `m` modules
//! reaches farther than `m` from the foot): x in [−m, m], y in [0, m]. A cell is occupied when
//! its centre is within [`HALF_WIDTH_MODULES`] of a module's axis. The measures are the
//! formation space's characteristics of that grid (`models::characteristics`, the ones
//! `formation evaluate` reports), in module lengths:
//!
//! - `density`: occupied cells / cells of the frame;
//! - `boundary`: 4-adjacent occupied–free pairs of cells × the cell edge (the outline's length);
//! - `heterogeneity`: the share of 4-adjacent pairs in different states;
//! - `open-areas`: the free regions (4-connected) the structure divides the frame into;
//! - `largest-open-area`: the largest free region's area (module lengths²).

use super::robot::{point_segment, Robot, CLEARANCE};
use crate::ca::Grid;
use crate::characteristics::characteristics;
use serde::{Deserialize, Serialize};

/// A cell's edge, in module lengths.
pub const CELL_MODULES: f64 = 0.25;
/// A module's half width: half the clearance two modules keep.
pub const HALF_WIDTH_MODULES: f64 = CLEARANCE / 2.0;

/// A measure of the occupancy, one of the module header's.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::EnumMessage,
)]
#[strum(serialize_all = "kebab-case")]
#[serde(rename_all = "kebab-case")]
pub enum Measure {
    Density,
    Boundary,
    Heterogeneity,
    OpenAreas,
    LargestOpenArea,
}

/// What a morphology objective asks of a structure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    pub measure: Measure,
    /// The value to come near (fitness −|measure − target|); none: the more the better.
    pub target: Option<f64>,
    /// Modules to grow to, the base included (in uniform light).
    pub modules: usize,
}

impl Goal {
    /// The fitness of `robot`, grown to `self.modules`.
    pub fn fitness(&self, robot: &Robot) -> f64 {
        let m = measure(&occupancy(&segments(robot), self.modules), self.measure);
        match self.target {
            Some(t) => -(m - t).abs(),
            None => m,
        }
    }
}

/// The axes of a robot's modules, foot to top.
pub fn segments(robot: &Robot) -> Vec<([f64; 2], [f64; 2])> {
    robot.modules.iter().map(|m| (m.p, m.q)).collect()
}

/// The occupancy of `segments` in the frame of a structure of `modules` modules: state 1
/// where a module is, row 0 at the ground.
pub fn occupancy(segments: &[([f64; 2], [f64; 2])], modules: usize) -> Grid {
    let reach = modules.max(1) as f64;
    let (width, height) = (
        (2.0 * reach / CELL_MODULES).round() as usize,
        (reach / CELL_MODULES).round() as usize,
    );
    let mut cells = vec![0u8; width * height];
    let x0 = -reach;
    // A cell's index along an axis, clamped into the frame.
    let index = |v: f64, n: usize| (v / CELL_MODULES).floor().clamp(0.0, n as f64 - 1.0) as usize;
    for &(a, b) in segments {
        // Only the cells around the module can be within its half width.
        let lo = |k: usize| a[k].min(b[k]) - HALF_WIDTH_MODULES;
        let hi = |k: usize| a[k].max(b[k]) + HALF_WIDTH_MODULES;
        for y in index(lo(1), height)..=index(hi(1), height) {
            for x in index(lo(0) - x0, width)..=index(hi(0) - x0, width) {
                let centre = [
                    x0 + (x as f64 + 0.5) * CELL_MODULES,
                    (y as f64 + 0.5) * CELL_MODULES,
                ];
                if point_segment(centre, a, b) <= HALF_WIDTH_MODULES {
                    cells[y * width + x] = 1;
                }
            }
        }
    }
    Grid::new(width, height, cells)
}

/// `what` of an occupancy grid (module lengths).
pub fn measure(grid: &Grid, what: Measure) -> f64 {
    let c = characteristics(grid, 2, false);
    match what {
        Measure::Density => c.density[&1],
        Measure::Boundary => c.boundary_pairs as f64 * CELL_MODULES,
        Measure::Heterogeneity => c.heterogeneity,
        Measure::OpenAreas => c.clusters4[&0] as f64,
        Measure::LargestOpenArea => c.largest_open_area as f64 * CELL_MODULES * CELL_MODULES,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_upright_module_pair_fills_a_known_rectangle() {
        // A rod 2 lengths tall at x = 0: the two columns of cells whose centres are 0.125
        // from it, 8 rows up; the cells past its ends are 0.177 away, outside 0.15.
        let g = occupancy(&[([0.0, 0.0], [0.0, 1.0]), ([0.0, 1.0], [0.0, 2.0])], 4);
        assert_eq!((g.width, g.height), (32, 16));
        let occupied: Vec<(usize, usize)> = (0..g.height)
            .flat_map(|y| (0..g.width).map(move |x| (x, y)))
            .filter(|&(x, y)| g.get(x, y) == 1)
            .collect();
        let want: Vec<(usize, usize)> = (0..8).flat_map(|y| [(15, y), (16, y)]).collect();
        assert_eq!(occupied, want);
        assert_eq!(measure(&g, Measure::Density), 16.0 / 512.0);
        // The outline of a 2 × 8 block on the ground: 2 + 8 + 8 cells (the ground is the
        // frame's edge, not a boundary).
        assert_eq!(measure(&g, Measure::Boundary), 18.0 * CELL_MODULES);
        assert_eq!(measure(&g, Measure::OpenAreas), 1.0);
        assert_eq!(
            measure(&g, Measure::LargestOpenArea),
            (512.0 - 16.0) * CELL_MODULES * CELL_MODULES
        );
        let pairs = 31.0 * 16.0 + 32.0 * 15.0;
        assert_eq!(measure(&g, Measure::Heterogeneity), 18.0 / pairs);
    }

    #[test]
    fn an_arch_divides_the_open_space_and_a_target_scores_the_distance() {
        // Two posts and a lintel enclose a free region under the arch.
        let arch = [
            ([-1.0, 0.0], [-1.0, 2.0]),
            ([-1.0, 2.0], [1.0, 2.0]),
            ([1.0, 2.0], [1.0, 0.0]),
        ];
        let g = occupancy(&arch, 4);
        assert_eq!(measure(&g, Measure::OpenAreas), 2.0);
        // Nothing of a structure is lost at the frame's edge: a module reaching sideways as
        // far as `modules` allows stays inside.
        let g = occupancy(&[([0.0, 0.0], [-3.9, 0.2])], 4);
        assert!(g.get(0, 0) == 1 || g.get(1, 0) == 1);
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(3);
        let robot = Robot::new(&mut rng);
        let m = measure(&occupancy(&segments(&robot), 10), Measure::Boundary);
        assert!(m > 0.0);
        let goal = |target| Goal {
            measure: Measure::Boundary,
            target,
            modules: 10,
        };
        assert_eq!(goal(None).fitness(&robot), m);
        assert!((goal(Some(m + 2.0)).fitness(&robot) + 2.0).abs() < 1e-12);
    }
}
