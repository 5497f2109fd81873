//! The phase space of a small automaton: the successor of every configuration, its
//! attractors (cycles) with their periods and basins, and the configurations without a
//! predecessor (Garden of Eden), grouped by a characteristic (the formation-space mapping).
//!
//! Configuration `c` encodes cell i as base-s digit i. Memory is 8 bytes per configuration
//! (a packed successor array and a basin index) plus a bit: 5×5 binary (2^25) takes 270 MB.

use super::ca::{Grid, Rule, Stepper, Tie};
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
    crate::util::parallel_chunks_mut(&mut out, crate::util::cores().min(8), |start, part| {
        let mut st = Stepper::new(w, h, rule, 0);
        let (mut d, mut nx) = (vec![0u8; n], vec![0u8; n]);
        for (i, slot) in part.iter_mut().enumerate() {
            *slot = st.successor_code((start + i) as u64, &mut d, &mut nx) as u32;
        }
    });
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
    // The mapping by boundary length.
    let mut groups: BTreeMap<u64, (Group, std::collections::BTreeSet<u32>)> = BTreeMap::new();
    let s = rule.states as u64;
    let mut grid = Grid::new(w, h, vec![0; w * h]);
    for c in 0..total {
        let mut rest = c;
        for cell in grid.cells.iter_mut() {
            *cell = (rest % s) as u8;
            rest /= s;
        }
        let b = boundary_pairs(&grid, true);
        let e = groups.entry(b).or_insert_with(|| {
            (
                Group {
                    configurations: 0,
                    fixed_points: 0,
                    garden_of_eden: 0,
                    basins: 0,
                },
                Default::default(),
            )
        });
        e.0.configurations += 1;
        e.0.fixed_points += u64::from(succ[c as usize] as u64 == c);
        e.0.garden_of_eden += u64::from(eden(c as usize));
        e.1.insert(basin[c as usize]);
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
            .map(|(b, (mut g, set))| {
                g.basins = set.len();
                (b, g)
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::ca::{Boundary, Counting, Neighbourhood};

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
