//! A plant's skeleton from the voxels of one timestep: a tree of nodes with xyz and radius.
//!
//! The plant is the largest 26-connected component of the occupied voxels (above the static
//! region when one is given); its root is its lowest voxel. Geodesic distances from the root
//! (Dijkstra over voxel centres) are cut into levels `level_voxels` voxels thick; the
//! connected parts of each level are the nodes, each attached to the part of the level below
//! it touches most (the level-set skeleton of Verroust and Lazarus). At a fork the branch
//! reaching farthest continues; another reaching less than `min_shoot_m` beyond the nearest
//! voxel of the fork's part is surface noise: it and what hangs from it are pruned.

use super::voxels::{VoxelGrid, VoxelSet};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};

/// One node: a connected part of a level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Node {
    /// The node it hangs from (an index into `Skeleton::nodes`); None for the root.
    pub parent: Option<u32>,
    /// The centroid of the part's voxel centres (m).
    pub xyz: [f64; 3],
    /// The RMS distance of the part's voxel centres from the line through the node and its
    /// parent (across the branch; all directions for the root) (m).
    pub radius_m: f64,
    /// The level: geodesic distance from the root in units of the level thickness.
    pub level: u32,
    pub voxels: u32,
    /// The centre of the part's voxel farthest from the root along the plant (m).
    pub far: [f64; 3],
    /// That voxel's geodesic distance from the root (m).
    pub far_m: f64,
    /// The part's lowest voxel centre's z (m).
    pub low_z_m: f64,
}

/// The skeleton of one timestep's plant; nodes in breadth-first order from the root (node 0),
/// so a parent always comes before its children.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub nodes: Vec<Node>,
    /// The level thickness (m).
    pub level_m: f64,
    /// The root voxel's centre (m).
    pub root: [f64; 3],
    /// The longest geodesic path from the root (m).
    pub longest_path_m: f64,
    /// Voxels of the plant's component, and of every voxel above the static region.
    pub plant_voxels: u64,
    pub candidate_voxels: u64,
    /// Each tip's farthest voxel and how far the tip reaches beyond the nearest voxel of the
    /// fork it leaves (the root for the main shoot) (m); empty when read back from rows.
    pub tip_reach: Vec<([f64; 3], f64)>,
}

impl Skeleton {
    /// The children of every node.
    pub fn children(&self) -> Vec<Vec<u32>> {
        let mut c = vec![vec![]; self.nodes.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            if let Some(p) = n.parent {
                c[p as usize].push(i as u32);
            }
        }
        c
    }

    /// A skeleton from its stored nodes (the `skeletons` table's rows of a timestep): what
    /// [`super::shoots::shoots`] needs; the root is the lowest point under node 0 and the
    /// voxel counts are those of the kept nodes.
    pub fn from_nodes(nodes: Vec<Node>, level_m: f64) -> Skeleton {
        let root = nodes
            .first()
            .map_or([0.0; 3], |n| [n.xyz[0], n.xyz[1], n.low_z_m]);
        let voxels = nodes.iter().map(|n| u64::from(n.voxels)).sum();
        Skeleton {
            longest_path_m: nodes.iter().map(|n| n.far_m).fold(0.0, f64::max),
            nodes,
            level_m,
            root,
            plant_voxels: voxels,
            candidate_voxels: voxels,
            tip_reach: vec![],
        }
    }

    /// Nodes without children.
    pub fn tips(&self) -> usize {
        self.children().iter().filter(|c| c.is_empty()).count()
    }
}

/// The 26 neighbour offsets and their lengths in voxels.
fn offsets() -> Vec<([i64; 3], f64)> {
    (0..27)
        .map(|i| [i % 3 - 1, i / 3 % 3 - 1, i / 9 - 1])
        .filter(|d| d != &[0, 0, 0])
        .map(|d| (d, ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64).sqrt()))
        .collect()
}

/// A plant's voxel graph and geodesic distances: what every level thickness cuts the same.
pub struct Geodesic<'a> {
    grid: &'a VoxelGrid,
    plant: &'a VoxelSet,
    /// Each voxel's neighbours, as (index, length in m): `adjacent[start[i]..start[i + 1]]`.
    start: Vec<usize>,
    adjacent: Vec<(u32, f32)>,
    comp: Vec<u32>,
    /// Components (26-connected), the largest of them and its voxels.
    components: usize,
    main: u32,
    main_size: usize,
    root: usize,
    dist: Vec<f64>,
}

impl<'a> Geodesic<'a> {
    /// The graph of the voxels `plant` of `grid` (those above the static region), its largest
    /// component and the distances from that component's lowest voxel; None without voxels.
    pub fn of(grid: &'a VoxelGrid, plant: &'a VoxelSet) -> Option<Geodesic<'a>> {
        if plant.is_empty() {
            return None;
        }
        let n = plant.len();
        let offsets = offsets();
        let mut start = Vec::with_capacity(n + 1);
        let mut adjacent: Vec<(u32, f32)> = Vec::with_capacity(8 * n);
        for i in 0..n {
            start.push(adjacent.len());
            for (d, len) in &offsets {
                if let Some(j) =
                    VoxelGrid::neighbour(plant.0[i], *d).and_then(|k| plant.position(k))
                {
                    adjacent.push((j as u32, (len * grid.size_m) as f32));
                }
            }
        }
        start.push(adjacent.len());
        let around = |i: usize| &adjacent[start[i]..start[i + 1]];
        // Components; keep the largest.
        let mut comp = vec![u32::MAX; n];
        let mut sizes = vec![];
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
                for &(j, _) in around(i) {
                    if comp[j as usize] == u32::MAX {
                        comp[j as usize] = c;
                        stack.push(j as usize);
                    }
                }
            }
            sizes.push(size);
        }
        let main = (0..sizes.len()).max_by_key(|&c| sizes[c])? as u32;
        // Keys sort by z first: the first voxel of the component is its lowest.
        let root = (0..n).find(|&i| comp[i] == main)?;
        let dist = geodesic(n, root, around);
        Some(Geodesic {
            grid,
            plant,
            main_size: sizes[main as usize],
            components: sizes.len(),
            start,
            adjacent,
            comp,
            main,
            root,
            dist,
        })
    }

    pub fn grid(&self) -> &VoxelGrid {
        self.grid
    }

    pub fn voxels(&self) -> &VoxelSet {
        self.plant
    }

    /// The number of 26-connected components and the largest's voxels.
    pub fn components(&self) -> (usize, usize) {
        (self.components, self.main_size)
    }

    fn around(&self, i: usize) -> &[(u32, f32)] {
        &self.adjacent[self.start[i]..self.start[i + 1]]
    }

    /// The skeleton at levels `level_voxels` thick, branches reaching less than
    /// `min_shoot_m` beyond their fork pruned.
    pub fn skeleton(&self, level_voxels: u32, min_shoot_m: f64) -> Skeleton {
        let (grid, plant, comp, main, root, dist) = (
            self.grid, self.plant, &self.comp, self.main, self.root, &self.dist,
        );
        let n = plant.len();
        let centre = |i: usize| grid.centre(grid.unkey(plant.0[i]));
        let around = |i: usize| self.around(i);
        let longest_path_m = dist
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .fold(0.0, f64::max);
        // Level parts, found by flood fill within a level.
        let level_m = f64::from(level_voxels) * grid.size_m;
        let level = |d: f64| (d / level_m).floor() as u32;
        let mut part = vec![u32::MAX; n];
        let mut parts: Vec<Part> = vec![];
        for s in 0..n {
            if comp[s] != main || part[s] != u32::MAX {
                continue;
            }
            let p = parts.len() as u32;
            let l = level(dist[s]);
            let mut stack = vec![s];
            part[s] = p;
            let mut acc = Part::new(l);
            while let Some(i) = stack.pop() {
                acc.add(centre(i), dist[i]);
                for &(j, _) in around(i) {
                    let j = j as usize;
                    if part[j] == u32::MAX && comp[j] == main && level(dist[j]) == l {
                        part[j] = p;
                        stack.push(j);
                    }
                }
            }
            parts.push(acc);
        }
        // Parent of a part: the part of the level below it touches most (ties: the lower index).
        let m = parts.len();
        let mut touches: HashMap<(u32, u32), u32> = HashMap::new();
        for i in 0..n {
            if comp[i] != main {
                continue;
            }
            let pi = part[i];
            for &(j, _) in around(i) {
                let pj = part[j as usize];
                if parts[pj as usize].level + 1 == parts[pi as usize].level {
                    *touches.entry((pi, pj)).or_default() += 1;
                }
            }
        }
        let mut parent = vec![u32::MAX; m];
        let mut best = vec![0u32; m];
        let mut sorted: Vec<_> = touches.into_iter().collect();
        sorted.sort_unstable();
        for ((c, p), count) in sorted {
            if count > best[c as usize] {
                best[c as usize] = count;
                parent[c as usize] = p;
            }
        }
        // Reach of every part: the farthest geodesic distance below it, children before parents.
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by_key(|&p| Reverse(parts[p].level));
        let mut reach: Vec<f64> = parts.iter().map(|p| p.far_m).collect();
        for &p in &order {
            if parent[p] != u32::MAX {
                let q = parent[p] as usize;
                reach[q] = reach[q].max(reach[p]);
            }
        }
        // At a fork, the child reaching farthest continues; another is kept when it reaches
        // min_shoot_m beyond the nearest voxel of the fork's part (a length in metres, the same
        // at every level thickness).
        let mut candidates: Vec<Vec<usize>> = vec![vec![]; m];
        for p in 0..m {
            if parent[p] != u32::MAX {
                candidates[parent[p] as usize].push(p);
            }
        }
        let mut children: Vec<Vec<usize>> = vec![vec![]; m];
        for (q, kids) in candidates.iter().enumerate() {
            let first = kids
                .iter()
                .copied()
                .max_by(|&a, &b| reach[a].total_cmp(&reach[b]).then(b.cmp(&a)));
            for &p in kids {
                if Some(p) == first || reach[p] - parts[q].near_m >= min_shoot_m {
                    children[q].push(p);
                }
            }
        }
        // The kept tree, breadth first from the root's part.
        let root_part = part[root] as usize;
        let mut index = vec![u32::MAX; m];
        let mut bfs = vec![root_part];
        index[root_part] = 0;
        let mut at = 0;
        while at < bfs.len() {
            let p = bfs[at];
            at += 1;
            for &c in &children[p] {
                index[c] = bfs.len() as u32;
                bfs.push(c);
            }
        }
        // Each tip and its reach beyond its fork.
        let mut tip_reach = vec![];
        for &p in &bfs {
            if !children[p].is_empty() {
                continue;
            }
            let mut q = p;
            while q != root_part && children[q].len() < 2 {
                q = parent[q] as usize;
            }
            let fork_m = if children[q].len() >= 2 {
                parts[q].near_m
            } else {
                0.0
            };
            tip_reach.push((parts[p].far, parts[p].far_m - fork_m));
        }
        let nodes = bfs
            .iter()
            .map(|&p| {
                let up = (p != root_part).then(|| index[parent[p] as usize]);
                let a = &parts[p];
                let xyz = a.centroid();
                let axis = up.map(|q| {
                    let c = parts[bfs[q as usize]].centroid();
                    let d = [xyz[0] - c[0], xyz[1] - c[1], xyz[2] - c[2]];
                    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    d.map(|v| v / len)
                });
                Node {
                    parent: up,
                    xyz,
                    radius_m: a.radius_across(axis),
                    level: a.level,
                    voxels: a.count as u32,
                    far: a.far,
                    far_m: a.far_m,
                    low_z_m: a.low_z,
                }
            })
            .collect();
        Skeleton {
            nodes,
            level_m,
            root: centre(root),
            longest_path_m,
            plant_voxels: self.main_size as u64,
            candidate_voxels: n as u64,
            tip_reach,
        }
    }
}

/// The skeleton of the voxels `plant` of `grid` (those above the static region); None when
/// there are none.
pub fn skeleton(
    grid: &VoxelGrid,
    plant: &VoxelSet,
    level_voxels: u32,
    min_shoot_m: f64,
) -> Option<Skeleton> {
    Some(Geodesic::of(grid, plant)?.skeleton(level_voxels, min_shoot_m))
}

/// Geodesic distances from `root` over the graph `around` gives (m); infinite where unreached.
fn geodesic<'a>(n: usize, root: usize, around: impl Fn(usize) -> &'a [(u32, f32)]) -> Vec<f64> {
    let mut dist = vec![f64::INFINITY; n];
    dist[root] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Reverse((Ordered(0.0), root)));
    while let Some(Reverse((Ordered(d), i))) = heap.pop() {
        if d > dist[i] {
            continue;
        }
        for &(j, w) in around(i) {
            let (j, e) = (j as usize, d + f64::from(w));
            if e < dist[j] {
                dist[j] = e;
                heap.push(Reverse((Ordered(e), j)));
            }
        }
    }
    dist
}

/// A part's sums as it is flood-filled.
struct Part {
    level: u32,
    count: f64,
    sum: [f64; 3],
    /// Σ v vᵀ, row-major.
    outer: [f64; 9],
    far: [f64; 3],
    far_m: f64,
    /// The least geodesic distance of its voxels (m).
    near_m: f64,
    low_z: f64,
}

impl Part {
    fn new(level: u32) -> Part {
        Part {
            level,
            count: 0.0,
            sum: [0.0; 3],
            outer: [0.0; 9],
            far: [0.0; 3],
            far_m: f64::NEG_INFINITY,
            near_m: f64::INFINITY,
            low_z: f64::INFINITY,
        }
    }

    fn add(&mut self, v: [f64; 3], dist_m: f64) {
        self.count += 1.0;
        for a in 0..3 {
            self.sum[a] += v[a];
            for b in 0..3 {
                self.outer[3 * a + b] += v[a] * v[b];
            }
        }
        if dist_m > self.far_m {
            self.far_m = dist_m;
            self.far = v;
        }
        self.near_m = self.near_m.min(dist_m);
        self.low_z = self.low_z.min(v[2]);
    }

    fn centroid(&self) -> [f64; 3] {
        self.sum.map(|s| s / self.count)
    }

    /// RMS distance from the line through the centroid along `axis` (from the centroid when
    /// None): √(tr C − uᵀCu) with C the covariance.
    fn radius_across(&self, axis: Option<[f64; 3]>) -> f64 {
        let c = self.centroid();
        let cov = |a: usize, b: usize| self.outer[3 * a + b] / self.count - c[a] * c[b];
        let trace = cov(0, 0) + cov(1, 1) + cov(2, 2);
        let along = axis
            .filter(|u| u.iter().all(|v| v.is_finite()))
            .map_or(0.0, |u| {
                (0..3)
                    .flat_map(|a| (0..3).map(move |b| (a, b)))
                    .map(|(a, b)| u[a] * cov(a, b) * u[b])
                    .sum()
            });
        (trace - along).max(0.0).sqrt()
    }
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
