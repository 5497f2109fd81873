//! Plant traits from the skeleton of one timestep: tips, main-stem length and the height of
//! the first branching — or, where the structure does not define them, none and the reason.
//!
//! A trait is reported only when the skeleton it comes from does not depend on the scale it
//! was taken at: the skeleton is built at levels of [`LEVEL_VOXELS`] and again at each of
//! [`CHECK_LEVEL_VOXELS`] voxels, and every tip one of them finds reaching at least
//! [`FIRM_REACH`] times min_shoot beyond its fork must be found by all (within the shoots'
//! match distance). A branching plant sampled well gives the same tree at every scale; an
//! amorphous canopy, or a surface sampled so sparsely that voxel paths wander through it,
//! gives counts that jump with the scale (the bonsai fixture's 10, 19, 9, 17). Its nodes must be cross-sections of shoots: at most
//! [`MAX_WIDE_SHARE`] of its voxels may lie in nodes wider than a level is deep (a canopy's
//! surface cut by levels gives wide arcs). And the plant must be one piece: its largest
//! connected part must hold most of the voxels above the static region.

use super::skeleton::{Geodesic, Skeleton};
use serde::Serialize;

/// The level thickness of the skeleton (voxels).
pub const LEVEL_VOXELS: u32 = 3;
/// The other scales the skeleton must agree at.
pub const CHECK_LEVEL_VOXELS: [u32; 2] = [4, 5];
/// The least share of the voxels above the static region the plant's component must hold.
pub const MIN_PLANT_SHARE: f64 = 0.8;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantTraits {
    pub tips: u32,
    /// The longest geodesic path from the root (m).
    pub main_stem_m: f64,
    /// Height of the first fork above the root (m); None for an unbranched plant.
    pub first_branch_height_m: Option<f64>,
    pub plant_voxels: u64,
}

/// A timestep's skeleton and what it defines.
#[derive(Debug, Clone, PartialEq)]
pub struct Structure {
    pub skeleton: Skeleton,
    /// None when the structure does not define traits; `note` says why.
    pub traits: Option<PlantTraits>,
    pub note: Option<String>,
}

/// The skeleton and traits of a plant's voxels (those above the static region): one graph and
/// one set of geodesic distances, cut at every level thickness.
pub fn structure(graph: &Geodesic<'_>, min_shoot_m: f64) -> Structure {
    let sk = graph.skeleton(LEVEL_VOXELS, min_shoot_m);
    let share = sk.plant_voxels as f64 / sk.candidate_voxels as f64;
    let note = if share < MIN_PLANT_SHARE {
        Some(format!(
            "fragmented: the largest connected part holds {:.0} % of the {} voxels above the static region (at least {:.0} % needed): leave the scene out with --static-region, or take a coarser --voxel for this sampling",
            100.0 * share,
            sk.candidate_voxels,
            100.0 * MIN_PLANT_SHARE
        ))
    } else if wide_share(&sk) > MAX_WIDE_SHARE {
        Some(format!(
            "amorphous: {:.0} % of the skeleton's voxels are in nodes wider than a level is deep (radius over {} m): a surface or a canopy, not shoots; the structure does not define tips or forks",
            100.0 * wide_share(&sk),
            sk.level_m
        ))
    } else {
        let mut all = vec![sk.clone()];
        for level in CHECK_LEVEL_VOXELS {
            all.push(graph.skeleton(level, min_shoot_m));
        }
        let tips: Vec<usize> = all.iter().map(Skeleton::tips).collect();
        let within_m = super::shoots::match_m(all.iter().map(|s| s.level_m).fold(0.0, f64::max));
        let firm = FIRM_REACH * min_shoot_m;
        let agree = all
            .iter()
            .all(|a| all.iter().all(|b| tips_found_in(a, b, firm, within_m)));
        (!agree).then(|| {
            let levels: Vec<String> = std::iter::once(LEVEL_VOXELS)
                .chain(CHECK_LEVEL_VOXELS)
                .map(|l| l.to_string())
                .collect();
            let counts: Vec<String> = tips.iter().map(|t| t.to_string()).collect();
            format!(
                "amorphous: the skeleton has {} tips at levels {} voxels thick; the structure does not define tips or forks",
                counts.join(", "),
                levels.join(", ")
            )
        })
    };
    let traits = note.is_none().then(|| traits_of(&sk));
    Structure {
        skeleton: sk,
        traits,
        note,
    }
}

/// The largest share of the skeleton's voxels that may lie in wide nodes.
pub const MAX_WIDE_SHARE: f64 = 0.5;

/// The share of a skeleton's voxels in nodes whose radius exceeds the level thickness: parts
/// of a sheet (a canopy's surface, a leaf), not cross-sections of a shoot.
fn wide_share(sk: &Skeleton) -> f64 {
    let all: u64 = sk.nodes.iter().map(|n| u64::from(n.voxels)).sum();
    let wide: u64 = sk
        .nodes
        .iter()
        .filter(|n| n.radius_m > sk.level_m)
        .map(|n| u64::from(n.voxels))
        .sum();
    wide as f64 / all.max(1) as f64
}

/// How many times min_shoot a tip must reach beyond its fork for every scale to have to see
/// it (a young shoot near min_shoot is kept at one level thickness and pruned at another).
pub const FIRM_REACH: f64 = 2.0;

/// Whether every tip of `a` reaching `firm_m` beyond its fork has a tip of `b` within
/// `within_m`.
fn tips_found_in(a: &Skeleton, b: &Skeleton, firm_m: f64, within_m: f64) -> bool {
    a.tip_reach.iter().filter(|t| t.1 >= firm_m).all(|(p, _)| {
        b.tip_reach.iter().any(|(q, _)| {
            let d: f64 = (0..3).map(|i| (p[i] - q[i]).powi(2)).sum();
            d.sqrt() <= within_m
        })
    })
}

/// The traits a skeleton gives.
pub fn traits_of(sk: &Skeleton) -> PlantTraits {
    let children = sk.children();
    // First fork along the chain from the root.
    let mut at = 0usize;
    let first_branch_height_m = loop {
        match children[at].as_slice() {
            [] => break None,
            [one] => at = *one as usize,
            _ => break Some(sk.nodes[at].low_z_m - sk.root[2]),
        }
    };
    PlantTraits {
        tips: sk.tips() as u32,
        main_stem_m: sk.longest_path_m,
        first_branch_height_m,
        plant_voxels: sk.plant_voxels,
    }
}
