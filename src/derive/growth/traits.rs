//! Plant traits from the voxels of one timestep: tips, main-stem length and the height of the
//! first branching.
//!
//! The plant is the largest 26-connected component of the occupied voxels (above the static
//! region when one is given); its root is its lowest voxel. Geodesic distances from the root
//! (Dijkstra over voxel centres) are cut into levels a few voxels thick; the connected parts
//! of each level are the nodes of a skeleton tree, each attached to the part of the level
//! below it touches (the level-set skeleton of Verroust and Lazarus). A branch shorter than
//! `min_shoot_m` beyond its fork is surface noise and is not a shoot.

use super::voxels::{VoxelGrid, VoxelSet};
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantTraits {
    pub tips: u32,
    /// The longest geodesic path from the root (m).
    pub main_stem_m: f64,
    /// Height of the first fork above the root (m); None for an unbranched plant.
    pub first_branch_height_m: Option<f64>,
    pub plant_voxels: u64,
}

/// The traits of the voxels `set` of `grid` whose centres lie above `above_z` (all if None).
pub fn traits(
    grid: &VoxelGrid,
    set: &VoxelSet,
    above_z: Option<f64>,
    min_shoot_m: f64,
) -> Option<PlantTraits> {
    let keys: Vec<u64> = set
        .0
        .iter()
        .copied()
        .filter(|&k| above_z.is_none_or(|z| grid.centre(grid.unkey(k))[2] > z))
        .collect();
    if keys.is_empty() {
        return None;
    }
    let plant = VoxelSet(keys);
    let n = plant.len();
    let offsets: Vec<[i64; 3]> = (0..27)
        .map(|i| [i % 3 - 1, i / 3 % 3 - 1, i / 9 - 1])
        .filter(|d| d != &[0, 0, 0])
        .collect();
    let neighbours = |i: usize, out: &mut Vec<(usize, f64)>| {
        out.clear();
        for d in &offsets {
            if let Some(j) = VoxelGrid::neighbour(plant.0[i], *d).and_then(|k| plant.position(k)) {
                let len = ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64).sqrt();
                out.push((j, len * grid.size_m));
            }
        }
    };
    // Components; keep the largest.
    let mut comp = vec![u32::MAX; n];
    let mut sizes = vec![];
    let mut buf = Vec::new();
    for s in 0..n {
        if comp[s] != u32::MAX {
            continue;
        }
        let c = sizes.len() as u32;
        let mut stack = vec![s];
        comp[s] = c;
        let mut size = 0usize;
        while let Some(i) = stack.pop() {
            size += 1;
            neighbours(i, &mut buf);
            for &(j, _) in &buf {
                if comp[j] == u32::MAX {
                    comp[j] = c;
                    stack.push(j);
                }
            }
        }
        sizes.push(size);
    }
    let main = (0..sizes.len()).max_by_key(|&c| sizes[c])? as u32;
    // Keys sort by z first: the first voxel of the component is its lowest.
    let root = (0..n).find(|&i| comp[i] == main)?;
    // Geodesic distances.
    let mut dist = vec![f64::INFINITY; n];
    dist[root] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Reverse((Ordered(0.0), root)));
    while let Some(Reverse((Ordered(d), i))) = heap.pop() {
        if d > dist[i] {
            continue;
        }
        neighbours(i, &mut buf);
        for &(j, w) in &buf {
            if d + w < dist[j] {
                dist[j] = d + w;
                heap.push(Reverse((Ordered(d + w), j)));
            }
        }
    }
    let main_stem_m = dist
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    // Level parts: a voxel's level, and parts found by flood fill within a level.
    let level_m = 3.0 * grid.size_m;
    let level = |d: f64| (d / level_m).floor() as i64;
    let mut part = vec![u32::MAX; n];
    let mut parts: Vec<(i64, f64)> = vec![]; // (level, lowest z)
    for s in 0..n {
        if comp[s] != main || part[s] != u32::MAX {
            continue;
        }
        let p = parts.len() as u32;
        let l = level(dist[s]);
        let mut stack = vec![s];
        part[s] = p;
        let mut low = f64::MAX;
        while let Some(i) = stack.pop() {
            low = low.min(grid.centre(grid.unkey(plant.0[i]))[2]);
            neighbours(i, &mut buf);
            for &(j, _) in &buf {
                if part[j] == u32::MAX && comp[j] == main && level(dist[j]) == l {
                    part[j] = p;
                    stack.push(j);
                }
            }
        }
        parts.push((l, low));
    }
    // Parent of a part: the part of the level below it touches most.
    let m = parts.len();
    let mut parent = vec![usize::MAX; m];
    let mut touches: std::collections::HashMap<(usize, usize), u32> = Default::default();
    for i in 0..n {
        if comp[i] != main {
            continue;
        }
        let pi = part[i] as usize;
        neighbours(i, &mut buf);
        for &(j, _) in &buf {
            let pj = part[j] as usize;
            if parts[pj].0 + 1 == parts[pi].0 {
                *touches.entry((pi, pj)).or_default() += 1;
            }
        }
    }
    let mut best = vec![0u32; m];
    for (&(c, p), &count) in &touches {
        if count > best[c] || (count == best[c] && p < parent[c]) {
            best[c] = count;
            parent[c] = p;
        }
    }
    // Reach of every part: the deepest level below it, children before parents.
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by_key(|&p| Reverse(parts[p].0));
    let mut deepest: Vec<i64> = parts.iter().map(|p| p.0).collect();
    for &p in &order {
        if parent[p] != usize::MAX {
            deepest[parent[p]] = deepest[parent[p]].max(deepest[p]);
        }
    }
    let min_levels = (min_shoot_m / level_m).ceil() as i64;
    let mut children: Vec<Vec<usize>> = vec![vec![]; m];
    for p in 0..m {
        if parent[p] != usize::MAX && deepest[p] - parts[parent[p]].0 >= min_levels {
            children[parent[p]].push(p);
        }
    }
    let root_part = part[root] as usize;
    // Tips: leaves of the pruned skeleton under the root.
    let mut tips = 0u32;
    let mut stack = vec![root_part];
    while let Some(p) = stack.pop() {
        if children[p].is_empty() {
            tips += 1;
        }
        stack.extend(&children[p]);
    }
    // First fork along the chain from the root.
    let root_z = grid.centre(grid.unkey(plant.0[root]))[2];
    let mut at = root_part;
    let first_branch_height_m = loop {
        match children[at].as_slice() {
            [] => break None,
            [one] => at = *one,
            _ => break Some(parts[at].1 - root_z),
        }
    };
    Some(PlantTraits {
        tips,
        main_stem_m,
        first_branch_height_m,
        plant_voxels: sizes[main as usize] as u64,
    })
}

/// A total order on distances for the heap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ordered(f64);
impl Eq for Ordered {}
impl PartialOrd for Ordered {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Ordered {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0)
    }
}
