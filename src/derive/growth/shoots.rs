//! Shoots from a skeleton, and their identities across timesteps.
//!
//! A skeleton's shoots: from the root, the main shoot follows at every fork the child that
//! reaches farthest along the plant; every other child starts a shoot of its own whose parent
//! is the shoot it leaves (apical dominance, as quantitative structure models decompose a
//! tree). A side shoot starts where its axis, followed back from its first nodes, meets its
//! parent's; its length runs from there through its nodes to the tip, the end of its farthest
//! voxel along the last node's direction.
//!
//! Identities: a shoot of timestep t continues a shoot of the last timestep whose tip lies on
//! its path (within [`match_m`]) at least half the old length from its start; pairs are taken
//! nearest first. A shoot continued by none is new and gets the next id; one that continues
//! none is recorded as lost at t, once.

use super::skeleton::Skeleton;
use serde::Serialize;

/// One shoot of one timestep.
#[derive(Debug, Clone, PartialEq)]
pub struct Shoot {
    /// The index of its parent shoot in the timestep's list (parents come first).
    pub parent: Option<usize>,
    /// Where it leaves its parent (the root for the main shoot) (m).
    pub start: [f64; 3],
    /// Its path: the start, the node centroids, the tip (m).
    pub path: Vec<[f64; 3]>,
    pub length_m: f64,
}

impl Shoot {
    pub fn tip(&self) -> [f64; 3] {
        *self.path.last().expect("a path has its start")
    }
}

/// How a shoot stands at a timestep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    New,
    Continued,
    Lost,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::New => "new",
            Status::Continued => "continued",
            Status::Lost => "lost",
        }
    }
}

/// A row of the `shoots` table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShootRow {
    pub timestep: i32,
    pub shoot_id: u32,
    pub parent_id: Option<u32>,
    /// None for a lost shoot.
    pub length_m: Option<f64>,
    /// The tip; a lost shoot's last.
    pub tip: [f64; 3],
    pub first_seen: i32,
    pub status: Status,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn unit(a: [f64; 3]) -> Option<[f64; 3]> {
    let n = norm(a);
    (n > 0.0).then(|| a.map(|v| v / n))
}
fn along(a: [f64; 3], u: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] + s * u[0], a[1] + s * u[1], a[2] + s * u[2]]
}

/// The length of a polyline.
fn polyline_m(path: &[[f64; 3]]) -> f64 {
    path.windows(2).map(|w| norm(sub(w[1], w[0]))).sum()
}

/// The length of a shoot's path through every other node: level-set centroids jitter across
/// the shoot by a fraction of a voxel, and a polyline through all of them adds that zigzag.
fn smooth_length_m(path: &[[f64; 3]]) -> f64 {
    let n = path.len();
    let mut kept: Vec<[f64; 3]> = path
        .iter()
        .enumerate()
        .filter(|(i, _)| *i == 0 || *i == n - 1 || i % 2 == 0)
        .map(|(_, p)| *p)
        .collect();
    kept.dedup();
    polyline_m(&kept)
}

/// The distance from `p` to a polyline and the arc length at the nearest point.
fn nearest_on(path: &[[f64; 3]], p: [f64; 3]) -> (f64, f64) {
    let mut best = (f64::INFINITY, 0.0);
    let mut arc = 0.0;
    for w in path.windows(2) {
        let d = sub(w[1], w[0]);
        let len2 = dot(d, d);
        let t = if len2 > 0.0 {
            (dot(sub(p, w[0]), d) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let dist = norm(sub(p, along(w[0], d, t)));
        if dist < best.0 {
            best = (dist, arc + t * len2.sqrt());
        }
        arc += len2.sqrt();
    }
    if path.len() == 1 {
        best = (norm(sub(p, path[0])), 0.0);
    }
    best
}

/// The parameter s in [0, s_max] of the point of the ray `c − s·u` nearest to segment [a, b],
/// and that distance.
fn ray_to_segment(c: [f64; 3], u: [f64; 3], s_max: f64, a: [f64; 3], b: [f64; 3]) -> (f64, f64) {
    // Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9), with
    // the ray as the segment from c to c − s_max·u.
    let d1 = u.map(|v| -v * s_max);
    let d2 = sub(b, a);
    let r = sub(c, a);
    let (aa, ee, ff) = (dot(d1, d1), dot(d2, d2), dot(d2, r));
    let (cc, bb) = (dot(d1, r), dot(d1, d2));
    let denom = aa * ee - bb * bb;
    let mut s = if denom > 1e-18 {
        ((bb * ff - cc * ee) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = if ee > 0.0 { (bb * s + ff) / ee } else { 0.0 };
    if t < 0.0 {
        t = 0.0;
        s = (-cc / aa).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((bb - cc) / aa).clamp(0.0, 1.0);
    }
    let p = along(c, d1, s);
    let q = along(a, d2, t);
    (s * s_max, norm(sub(p, q)))
}

/// A parent's node wider than this times its median radius is a joint with a branch.
const JOINT_WIDENING: f64 = 1.15;

/// How far back along `c − s·u` (s in [0, s_max]) the ray comes nearest to a polyline.
fn back_to_path(c: [f64; 3], u: [f64; 3], s_max: f64, path: &[[f64; 3]]) -> f64 {
    let mut best = (f64::INFINITY, 0.0);
    for w in path.windows(2) {
        let (s, d) = ray_to_segment(c, u, s_max, w[0], w[1]);
        if d < best.0 {
            best = (d, s);
        }
    }
    best.1
}

/// The line through points by least squares: their centroid and principal direction; None
/// for fewer than two.
fn fit_line(pts: &[[f64; 3]]) -> Option<([f64; 3], [f64; 3])> {
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let c: [f64; 3] = std::array::from_fn(|a| pts.iter().map(|p| p[a]).sum::<f64>() / n);
    let cov = nalgebra::Matrix3::from_fn(|a, b| {
        pts.iter()
            .map(|p| (p[a] - c[a]) * (p[b] - c[b]))
            .sum::<f64>()
            / n
    });
    let eig = cov.symmetric_eigen();
    let k = eig.eigenvalues.imax();
    let v = eig.eigenvectors.column(k);
    unit([v[0], v[1], v[2]]).map(|v| (c, v))
}

/// The s of the point of the line `c − s·u` nearest to the line `a + t·v` (unit directions);
/// None when they are near parallel.
fn back_to_line(c: [f64; 3], u: [f64; 3], a: [f64; 3], v: [f64; 3]) -> Option<f64> {
    let w = sub(c, a);
    let b = dot(u, v);
    let det = 1.0 - b * b;
    (det > 1e-3).then(|| (dot(u, w) - b * dot(v, w)) / det)
}

/// The direction of a shoot's first points: the line fitted to them, pointing from the first
/// to the last.
fn first_direction(pts: &[[f64; 3]]) -> Option<[f64; 3]> {
    let (_, v) = fit_line(pts)?;
    let forward = sub(pts[pts.len() - 1], pts[0]);
    Some(if dot(v, forward) < 0.0 {
        v.map(|x| -x)
    } else {
        v
    })
}

/// A shoot's nodes, and where it leaves its parent: (parent shoot, fork node).
type Chain = (Vec<usize>, Option<(usize, usize)>);

/// The shoots of a skeleton, the main shoot first, parents before children.
pub fn shoots(sk: &Skeleton) -> Vec<Shoot> {
    let n = sk.nodes.len();
    if n == 0 {
        return vec![];
    }
    let children = sk.children();
    // The farthest any node's subtree reaches along the plant; children come after parents.
    let mut reach: Vec<f64> = sk.nodes.iter().map(|x| x.far_m).collect();
    for i in (1..n).rev() {
        let p = sk.nodes[i].parent.expect("only the root has no parent") as usize;
        reach[p] = reach[p].max(reach[i]);
    }
    // Each shoot's nodes, following the farthest-reaching child.
    let mut chains: Vec<Chain> = vec![];
    let mut todo = vec![(0usize, None)];
    while let Some((first, from)) = todo.pop() {
        let me = chains.len();
        let mut chain = vec![first];
        let mut at = first;
        loop {
            let mut kids: Vec<usize> = children[at].iter().map(|&c| c as usize).collect();
            if kids.is_empty() {
                break;
            }
            kids.sort_by(|&a, &b| reach[b].total_cmp(&reach[a]).then(a.cmp(&b)));
            // Side shoots in reverse so the stack gives them in order.
            for &k in kids[1..].iter().rev() {
                todo.push((k, Some((me, at))));
            }
            at = kids[0];
            chain.push(at);
        }
        chains.push((chain, from));
        // Depth first: a parent's side shoots before the next sibling's (todo is a stack).
    }
    let xyz = |i: usize| sk.nodes[i].xyz;
    let mut out: Vec<Shoot> = Vec::with_capacity(chains.len());
    for (chain, from) in &chains {
        let pts: Vec<[f64; 3]> = chain.iter().map(|&i| xyz(i)).collect();
        // The direction of its first nodes (of its node and the tip's farthest voxel for a
        // shoot of one: that voxel sits on the tip's rim, where the voxel metric ends it).
        let mut ahead = pts.clone();
        if ahead.len() == 1 {
            ahead.push(sk.nodes[chain[0]].far);
        }
        let u = first_direction(&ahead[..ahead.len().min(4)]);
        let start = match (from, u) {
            // The main shoot starts at the root's height on its axis.
            (None, Some(u)) if u[2].abs() > 0.1 => {
                along(pts[0], u, (sk.nodes[0].low_z_m - pts[0][2]) / u[2])
            }
            (None, _) => [pts[0][0], pts[0][1], sk.nodes[0].low_z_m],
            (Some((ps, fork)), u) => {
                let parent: &Shoot = &out[*ps];
                let fork_xyz = xyz(*fork);
                let u = u.or_else(|| unit(sub(pts[0], fork_xyz)));
                match u {
                    Some(u) => {
                        let s_max = norm(sub(pts[0], fork_xyz)) + 2.0 * sk.level_m;
                        // The parent's axis near the fork: a line fitted to its nodes there
                        // but those a branch's base widens (joints drag the centroid aside).
                        let pnodes = &chains[*ps].0;
                        let mut radii: Vec<f64> =
                            pnodes.iter().map(|&i| sk.nodes[i].radius_m).collect();
                        radii.sort_by(f64::total_cmp);
                        let typical = radii[radii.len() / 2];
                        let window = s_max + 2.0 * sk.level_m;
                        let near: Vec<[f64; 3]> = pnodes
                            .iter()
                            .filter(|&&i| sk.nodes[i].radius_m <= JOINT_WIDENING * typical)
                            .map(|&i| xyz(i))
                            .filter(|p| norm(sub(*p, fork_xyz)) <= window)
                            .collect();
                        let s = fit_line(&near)
                            .and_then(|(a, v)| back_to_line(pts[0], u, a, v))
                            .unwrap_or_else(|| back_to_path(pts[0], u, s_max, &parent.path));
                        along(pts[0], u, -s.clamp(0.0, s_max))
                    }
                    None => fork_xyz,
                }
            }
        };
        // The tip: the last node's farthest voxel, along the last direction.
        let last = *chain.last().expect("a chain has a node");
        let end = pts[pts.len() - 1];
        let before = if pts.len() > 1 {
            pts[pts.len() - 2]
        } else {
            start
        };
        let tail = unit(sub(end, before))
            .map(|v| dot(sub(sk.nodes[last].far, end), v).max(0.0))
            .unwrap_or(0.0);
        let tip = unit(sub(end, before)).map_or(end, |v| along(end, v, tail));
        let mut path = vec![start];
        path.extend(&pts);
        path.push(tip);
        out.push(Shoot {
            parent: from.map(|(p, _)| p),
            start,
            length_m: smooth_length_m(&path),
            path,
        });
    }
    out
}

/// The tolerance a continued shoot's old tip may lie off its new path: two levels, at least
/// 2 cm (m).
pub fn match_m(level_m: f64) -> f64 {
    (2.0 * level_m).max(0.02)
}

/// A shoot being followed.
#[derive(Debug, Clone)]
struct Followed {
    id: u32,
    parent_id: Option<u32>,
    first_seen: i32,
    tip: [f64; 3],
    length_m: f64,
}

/// Identities of shoots through timesteps: `steps` are (timestep, its shoots) in order, only
/// the timesteps whose structure defines shoots.
pub fn track(steps: &[(i32, Vec<Shoot>)], match_m: f64) -> Vec<ShootRow> {
    let mut rows = vec![];
    let mut last: Vec<Followed> = vec![];
    let mut next_id = 0u32;
    for (t, shoots) in steps {
        let mut pairs = vec![];
        for (a, old) in last.iter().enumerate() {
            for (b, s) in shoots.iter().enumerate() {
                let (d, arc) = nearest_on(&s.path, old.tip);
                if d <= match_m && arc >= 0.5 * old.length_m {
                    pairs.push((d, a, b));
                }
            }
        }
        pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
        let mut of_old = vec![None; last.len()];
        let mut of_new: Vec<Option<usize>> = vec![None; shoots.len()];
        for (_, a, b) in pairs {
            if of_old[a].is_none() && of_new[b].is_none() {
                of_old[a] = Some(b);
                of_new[b] = Some(a);
            }
        }
        let mut ids = vec![0u32; shoots.len()];
        let mut now = Vec::with_capacity(shoots.len());
        for (b, s) in shoots.iter().enumerate() {
            let (id, first_seen, status) = match of_new[b] {
                Some(a) => (last[a].id, last[a].first_seen, Status::Continued),
                None => {
                    next_id += 1;
                    (next_id - 1, *t, Status::New)
                }
            };
            ids[b] = id;
            let parent_id = s.parent.map(|p| ids[p]);
            rows.push(ShootRow {
                timestep: *t,
                shoot_id: id,
                parent_id,
                length_m: Some(s.length_m),
                tip: s.tip(),
                first_seen,
                status,
            });
            now.push(Followed {
                id,
                parent_id,
                first_seen,
                tip: s.tip(),
                length_m: s.length_m,
            });
        }
        for (a, old) in last.iter().enumerate() {
            if of_old[a].is_none() {
                rows.push(ShootRow {
                    timestep: *t,
                    shoot_id: old.id,
                    parent_id: old.parent_id,
                    length_m: None,
                    tip: old.tip,
                    first_seen: old.first_seen,
                    status: Status::Lost,
                });
            }
        }
        last = now;
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::derive::growth::skeleton;
    use crate::derive::growth::voxels::{VoxelGrid, VoxelSet};

    /// The voxels of tubes (start, unit direction, length, radius) sampled on their surfaces.
    fn tubes(grid: &VoxelGrid, parts: &[([f64; 3], [f64; 3], f64, f64)]) -> VoxelSet {
        let mut keys = vec![];
        for &(a, d, len, r) in parts {
            let helper = if d[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let e1 = unit(cross(d, helper)).unwrap();
            let e2 = cross(d, e1);
            for i in 0..=(len / 0.002) as usize {
                for k in 0..24 {
                    let phi = k as f64 * std::f64::consts::TAU / 24.0;
                    let (c, s) = (r * phi.cos(), r * phi.sin());
                    let p = std::array::from_fn(|j| {
                        a[j] + 0.002 * i as f64 * d[j] + c * e1[j] + s * e2[j]
                    });
                    keys.push(grid.key(p).unwrap());
                }
            }
        }
        keys.sort_unstable();
        keys.dedup();
        VoxelSet(keys)
    }

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    #[test]
    fn a_stem_with_a_branch_gives_two_shoots_of_their_lengths() {
        let grid = VoxelGrid::new(0.005, [-1.0, -1.0, -1.0]);
        let tilt = 50f64.to_radians();
        let d = [tilt.sin(), 0.0, tilt.cos()];
        let set = tubes(
            &grid,
            &[
                ([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.6, 0.01),
                ([0.0, 0.0, 0.3], d, 0.2, 0.005),
            ],
        );
        let sk = skeleton::skeleton(&grid, &set, 3, 0.05).unwrap();
        assert_eq!(sk.tips(), 2);
        let s = shoots(&sk);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].parent, s[1].parent), (None, Some(0)));
        assert!((s[0].length_m - 0.6).abs() < 0.01, "{}", s[0].length_m);
        assert!((s[1].length_m - 0.2).abs() < 0.01, "{}", s[1].length_m);
        let tip = s[1].tip();
        let want = [0.2 * d[0], 0.0, 0.3 + 0.2 * d[2]];
        assert!(norm(sub(tip, want)) < 0.01, "{tip:?}");
        // Rebuilt from its rows' nodes, the skeleton gives the same shoots.
        let back = Skeleton::from_nodes(sk.nodes.clone(), sk.level_m);
        assert_eq!(shoots(&back), s);
    }

    fn shoot(parent: Option<usize>, path: &[[f64; 3]]) -> Shoot {
        Shoot {
            parent,
            start: path[0],
            path: path.to_vec(),
            length_m: polyline_m(path),
        }
    }

    #[test]
    fn ids_follow_tips_along_paths_and_new_and_lost_shoots_are_recorded() {
        let main = |top: f64| shoot(None, &[[0.0, 0.0, 0.0], [0.0, 0.0, top]]);
        let side = |reach: f64| shoot(Some(0), &[[0.0, 0.0, 0.2], [reach, 0.0, 0.2 + reach]]);
        let late = shoot(Some(0), &[[0.0, 0.0, 0.5], [0.0, 0.1, 0.6]]);
        let steps = vec![
            (0, vec![main(0.5), side(0.1)]),
            // The new shoot sprouts at the old apex: it does not continue the main shoot,
            // whose old tip lies at its start.
            (1, vec![main(0.6), side(0.15), late.clone()]),
            (2, vec![main(0.7), late]),
        ];
        let rows = track(&steps, 0.02);
        let at = |t: i32| -> Vec<(u32, Option<u32>, Status, i32)> {
            rows.iter()
                .filter(|r| r.timestep == t)
                .map(|r| (r.shoot_id, r.parent_id, r.status, r.first_seen))
                .collect()
        };
        use Status::*;
        assert_eq!(at(0), [(0, None, New, 0), (1, Some(0), New, 0)]);
        assert_eq!(
            at(1),
            [
                (0, None, Continued, 0),
                (1, Some(0), Continued, 0),
                (2, Some(0), New, 1)
            ]
        );
        assert_eq!(
            at(2),
            [
                (0, None, Continued, 0),
                (2, Some(0), Continued, 1),
                (1, Some(0), Lost, 0)
            ]
        );
        let lost = rows.iter().find(|r| r.status == Lost).unwrap();
        assert_eq!((lost.length_m, lost.tip), (None, [0.15, 0.0, 0.35]));
    }
}
