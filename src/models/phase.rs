//! The phase space of a small automaton: the successor of every configuration, its
//! attractors (cycles) with their periods and basins, and the configurations without a
//! predecessor (Garden of Eden), grouped by a characteristic (the formation-space mapping).
//!
//! Configuration `c` encodes cell i as base-s digit i. Memory is 8 bytes per configuration
//! (a packed successor array and a basin index) plus a bit: 5×5 binary (2^25) takes 270 MB.

use super::ca::{neighbourhood, Grid, Rule, Stepper, Tie};
use super::characteristics::boundary_pairs;
use serde::Serialize;
use std::collections::BTreeMap;

/// Configurations enumerated at most (the packed arrays use u32 indices).
pub const MAX_CONFIGURATIONS: u64 = 1 << 30;

/// One group of the formation-space mapping: the configurations with one boundary length.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Group {
    pub configurations: u64,
    pub fixed_points: u64,
    pub garden_of_eden: u64,
    /// Attractors whose basins hold configurations of this group.
    pub basins: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseSpace {
    pub width: usize,
    pub height: usize,
    pub rule: Rule,
    pub configurations: u64,
    pub attractors: usize,
    pub fixed_points: u64,
    pub cycles_by_period: BTreeMap<u32, usize>,
    /// Basin sizes, largest first.
    pub basin_sizes: Vec<u64>,
    pub garden_of_eden: u64,
    /// Configurations grouped by boundary length (4-adjacent differing pairs on the torus).
    pub by_boundary_pairs: BTreeMap<u64, Group>,
}

fn successors(w: usize, h: usize, rule: Rule) -> Vec<u32> {
    let n = w * h;
    let total = (rule.states as u64).pow(n as u32);
    let mut out = vec![0u32; total as usize];
    let binary = (rule.states == 2).then(|| Binary::new(w, h, rule));
    crate::pool::parallel_chunks_mut(&mut out, crate::pool::cores(), 1, |start, part| {
        if let Some(b) = &binary {
            b.successors(start as u64, part);
            return;
        }
        let mut st = Stepper::direct(w, h, rule, 0);
        let (mut d, mut nx) = (vec![0u8; n], vec![0u8; n]);
        for (i, slot) in part.iter_mut().enumerate() {
            *slot = st.successor_code((start + i) as u64, &mut d, &mut nx) as u32;
        }
    });
    out
}

/// A binary automaton by bit operations: a configuration is a word whose bit i is cell i, a
/// cell's count of ones is the popcount of the word under the masks of its neighbourhood (one
/// mask per bit of the times a cell is counted), and the boundary length is four popcounts.
struct Binary {
    /// Per cell: (mask, weight) pairs, and the window's size with multiplicity.
    cells: Vec<(Vec<(u32, u32)>, u32)>,
    /// Per offset j − i of a boundary pair (i, j): the cells i of such pairs.
    pairs: Vec<(i64, u32)>,
    keep: bool,
}

impl Binary {
    fn new(w: usize, h: usize, rule: Rule) -> Binary {
        let cells = (0..w * h)
            .map(|i| {
                let nb = neighbourhood(w, h, &rule, i % w, i / w);
                let size = nb.iter().map(|e| e.1).sum();
                let top = nb.iter().map(|e| e.1).max().unwrap_or(0);
                let masks = (0..32 - top.leading_zeros())
                    .map(|b| {
                        let mask = nb
                            .iter()
                            .filter(|e| e.1 >> b & 1 == 1)
                            .fold(0u32, |m, e| m | 1 << e.0);
                        (mask, 1 << b)
                    })
                    .filter(|m| m.0 != 0)
                    .collect();
                (masks, size)
            })
            .collect();
        let mut pairs: Vec<(i64, u32)> = Vec::new();
        for (i, j) in boundary_pair_cells(w, h) {
            let d = j as i64 - i as i64;
            match pairs.iter_mut().find(|p| p.0 == d) {
                Some(p) => p.1 |= 1 << i,
                None => pairs.push((d, 1 << i)),
            }
        }
        Binary {
            cells,
            pairs,
            keep: rule.tie == Tie::Keep,
        }
    }

    #[inline(always)]
    fn successor(&self, c: u32) -> u32 {
        let mut next = 0u32;
        for (i, (masks, size)) in self.cells.iter().enumerate() {
            let ones: u32 = masks.iter().map(|&(m, k)| (c & m).count_ones() * k).sum();
            let bit = match (2 * ones).cmp(size) {
                std::cmp::Ordering::Greater => 1,
                std::cmp::Ordering::Less => 0,
                std::cmp::Ordering::Equal => (self.keep as u32) & (c >> i),
            };
            next |= bit << i;
        }
        next
    }

    fn successors(&self, start: u64, out: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("popcnt") {
            // SAFETY: the CPU has the instruction, as just checked.
            unsafe { self.successors_popcnt(start, out) };
            return;
        }
        self.successors_plain(start, out);
    }

    /// The same loop compiled with the popcount instruction.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "popcnt")]
    unsafe fn successors_popcnt(&self, start: u64, out: &mut [u32]) {
        self.successors_plain(start, out)
    }

    #[inline(always)]
    fn successors_plain(&self, start: u64, out: &mut [u32]) {
        for (k, slot) in out.iter_mut().enumerate() {
            *slot = self.successor((start + k as u64) as u32);
        }
    }

    /// 4-adjacent pairs in different states, as `characteristics::boundary_pairs` counts them.
    fn boundary(&self, c: u32) -> u64 {
        self.pairs
            .iter()
            .map(|&(d, mask)| {
                let moved = if d >= 0 { c >> d } else { c << -d };
                ((c ^ moved) & mask).count_ones() as u64
            })
            .sum()
    }
}

/// The (i, j) cells of the 4-adjacent pairs `boundary_pairs` counts on a periodic grid.
fn boundary_pair_cells(w: usize, h: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w || w > 2 {
                out.push((i, y * w + (x + 1) % w));
            }
            if y + 1 < h || h > 2 {
                out.push((i, ((y + 1) % h) * w + x));
            }
        }
    }
    out.retain(|(i, j)| i != j);
    out
}

/// Why a phase space cannot be enumerated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PhaseError {
    #[error("the phase space needs a deterministic tie rule: keep or lowest")]
    RandomTies,
    #[error(
        "{states}^{cells} configurations is more than the {MAX_CONFIGURATIONS} enumerated at most"
    )]
    TooLarge { states: u8, cells: usize },
}

/// Enumerates the phase space (deterministic tie rules only).
pub fn enumerate(w: usize, h: usize, rule: Rule) -> Result<PhaseSpace, PhaseError> {
    if rule.tie == Tie::Random {
        return Err(PhaseError::RandomTies);
    }
    let total = (rule.states as u64)
        .checked_pow((w * h) as u32)
        .filter(|&t| t <= MAX_CONFIGURATIONS)
        .ok_or(PhaseError::TooLarge {
            states: rule.states,
            cells: w * h,
        })?;
    let succ = successors(w, h, rule);
    const UNKNOWN: u32 = u32::MAX;
    const ON_PATH: u32 = u32::MAX - 1;
    let mut basin = vec![UNKNOWN; total as usize];
    let mut has_pred = vec![0u64; (total as usize).div_ceil(64)];
    for &s in &succ {
        has_pred[s as usize / 64] |= 1 << (s % 64);
    }
    let mut periods: Vec<u32> = Vec::new();
    let mut path: Vec<u32> = Vec::new();
    for start in 0..total as u32 {
        if basin[start as usize] != UNKNOWN {
            continue;
        }
        path.clear();
        let mut c = start;
        while basin[c as usize] == UNKNOWN {
            basin[c as usize] = ON_PATH;
            path.push(c);
            c = succ[c as usize];
        }
        let id = if basin[c as usize] == ON_PATH {
            // A new cycle: from c round to c.
            let id = periods.len() as u32;
            let mut len = 1;
            let mut x = succ[c as usize];
            while x != c {
                len += 1;
                x = succ[x as usize];
            }
            periods.push(len);
            id
        } else {
            basin[c as usize]
        };
        for &p in &path {
            basin[p as usize] = id;
        }
    }
    let mut sizes = vec![0u64; periods.len()];
    for &b in &basin {
        sizes[b as usize] += 1;
    }
    let mut cycles_by_period = BTreeMap::new();
    for &p in &periods {
        *cycles_by_period.entry(p).or_insert(0) += 1;
    }
    let fixed_points = succ
        .iter()
        .enumerate()
        .filter(|(i, &s)| *i as u32 == s)
        .count() as u64;
    let eden = |c: usize| has_pred[c / 64] & (1 << (c % 64)) == 0;
    let garden_of_eden = (0..total as usize).filter(|&c| eden(c)).count() as u64;
    // The mapping by boundary length: per length, the configurations, fixed points and
    // Garden-of-Eden configurations, and a bit per attractor whose basin it meets.
    let words = periods.len().div_ceil(64);
    let mut groups: BTreeMap<u64, (Group, Vec<u64>)> = BTreeMap::new();
    let s = rule.states as u64;
    let binary = (rule.states == 2).then(|| Binary::new(w, h, rule));
    let mut grid = Grid::new(w, h, vec![0; w * h]);
    let mut last: Option<(u64, (Group, Vec<u64>))> = None;
    for c in 0..total {
        let b = match &binary {
            Some(bin) => bin.boundary(c as u32),
            None => {
                let mut rest = c;
                for cell in grid.cells.iter_mut() {
                    *cell = (rest % s) as u8;
                    rest /= s;
                }
                boundary_pairs(&grid, true)
            }
        };
        // Consecutive configurations often share a length: keep that group at hand.
        if last.as_ref().is_none_or(|l| l.0 != b) {
            if let Some((k, g)) = last.take() {
                groups.insert(k, g);
            }
            let g = groups.remove(&b).unwrap_or_else(|| {
                let empty = Group {
                    configurations: 0,
                    fixed_points: 0,
                    garden_of_eden: 0,
                    basins: 0,
                };
                (empty, vec![0u64; words])
            });
            last = Some((b, g));
        }
        let (_, (g, met)) = last.as_mut().expect("set above");
        g.configurations += 1;
        g.fixed_points += u64::from(succ[c as usize] as u64 == c);
        g.garden_of_eden += u64::from(eden(c as usize));
        let id = basin[c as usize] as usize;
        met[id / 64] |= 1 << (id % 64);
    }
    if let Some((k, g)) = last.take() {
        groups.insert(k, g);
    }
    let mut basin_sizes = sizes;
    basin_sizes.sort_unstable_by(|a, b| b.cmp(a));
    Ok(PhaseSpace {
        width: w,
        height: h,
        rule,
        configurations: total,
        attractors: periods.len(),
        fixed_points,
        cycles_by_period,
        basin_sizes,
        garden_of_eden,
        by_boundary_pairs: groups
            .into_iter()
            .map(|(b, (mut g, met))| {
                g.basins = met.iter().map(|w| w.count_ones() as usize).sum();
                (b, g)
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ca::{Boundary, Counting, Neighbourhood};

    fn rule(tie: Tie, counting: Counting) -> Rule {
        Rule {
            states: 2,
            radius: 1,
            neighbourhood: Neighbourhood::Moore,
            counting,
            boundary: Boundary::Periodic,
            tie,
        }
    }

    /// The bit operations against the direct count and `boundary_pairs`, for every counting
    /// mode, neighbourhood, boundary and deterministic tie rule, on shapes from 1 to 5 wide.
    #[test]
    fn binary_bit_operations_equal_the_direct_count() {
        for (w, h) in [(1, 3), (2, 2), (2, 3), (3, 3), (4, 2), (5, 5)] {
            for radius in [0, 1, 2, 3] {
                for neighbourhood in [Neighbourhood::Moore, Neighbourhood::VonNeumann] {
                    for counting in [Counting::Wrap, Counting::Distinct] {
                        for boundary in [Boundary::Periodic, Boundary::Fixed] {
                            for tie in [Tie::Keep, Tie::Lowest] {
                                let r = Rule {
                                    radius,
                                    neighbourhood,
                                    boundary,
                                    ..rule(tie, counting)
                                };
                                let b = Binary::new(w, h, r);
                                let mut st = Stepper::direct(w, h, r, 0);
                                let (mut d, mut nx) = (vec![0u8; w * h], vec![0u8; w * h]);
                                let n = 1u64 << (w * h);
                                for c in (0..n).step_by((n as usize / 300).max(1)) {
                                    let want = st.successor_code(c, &mut d, &mut nx);
                                    assert_eq!(
                                        b.successor(c as u32) as u64,
                                        want,
                                        "{w}x{h} {r:?} {c}"
                                    );
                                    let g = Grid::new(w, h, d.clone());
                                    assert_eq!(
                                        b.boundary(c as u32),
                                        boundary_pairs(&g, true),
                                        "{w}x{h} {c}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_2x2_binary_automaton() {
        // Figures of the PyCX-style peer (wrap counting, keep): 16 configurations, 6
        // attractors (4 fixed points, 2 two-cycles), basins 5, 5, 2, 2, 1, 1, 8 Garden of Eden.
        let p = enumerate(2, 2, rule(Tie::Keep, Counting::Wrap)).unwrap();
        assert_eq!(p.configurations, 16);
        assert_eq!(p.attractors, 6);
        assert_eq!(p.fixed_points, 4);
        assert_eq!(p.cycles_by_period, BTreeMap::from([(1, 4), (2, 2)]));
        assert_eq!(p.basin_sizes, vec![5, 5, 2, 2, 1, 1]);
        assert_eq!(p.garden_of_eden, 8);
    }

    #[test]
    fn the_4x4_binary_automaton() {
        let p = enumerate(4, 4, rule(Tie::Keep, Counting::Wrap)).unwrap();
        assert_eq!(p.configurations, 65_536);
        assert_eq!(p.attractors, 954);
        assert_eq!(p.cycles_by_period, BTreeMap::from([(1, 188), (2, 766)]));
        assert_eq!(&p.basin_sizes[..2], &[28_813, 28_813]);
        assert_eq!(p.garden_of_eden, 54_848);
        assert_eq!(
            p.by_boundary_pairs
                .values()
                .map(|g| g.configurations)
                .sum::<u64>(),
            65_536
        );
    }

    #[test]
    fn distinct_counting_with_keep_reproduces_fig_6() {
        // §3.1.5, Fig. 6: two equal basins lead to all dark and all light; the fixed points
        // without predecessors fall into boundary lengths 2 (the stripes) and 4 (the
        // checkerboards).
        let p = enumerate(2, 2, rule(Tie::Keep, Counting::Distinct)).unwrap();
        assert_eq!(p.basin_sizes, vec![5, 5, 1, 1, 1, 1, 1, 1]);
        assert_eq!(p.fixed_points, 8);
        let isolated = |b: u64| p.by_boundary_pairs[&b].fixed_points;
        assert_eq!((isolated(2), isolated(4)), (4, 2));
        assert_eq!(
            p.by_boundary_pairs[&0].fixed_points, 2,
            "all dark and all light"
        );
        assert_eq!(
            p.by_boundary_pairs[&2].garden_of_eden + p.by_boundary_pairs[&4].garden_of_eden,
            8
        );
    }

    #[test]
    fn random_ties_are_refused() {
        assert!(enumerate(2, 2, rule(Tie::Random, Counting::Wrap)).is_err());
    }
}
