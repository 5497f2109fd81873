//! The majority-rule cellular automaton of §3.1 (PyCX's `ca-majority.py` and its options).
//!
//! Each cell takes the most frequent state in its neighbourhood (the cell included), all cells
//! at once. The window is Moore (|dx|, |dy| ≤ r) or von Neumann (|dx| + |dy| ≤ r); on a
//! periodic grid narrower than the window, `Counting::Wrap` counts a cell once per offset
//! that reaches it (PyCX's modular indexing) and `Counting::Distinct` once. With a fixed
//! boundary, offsets outside the grid count nothing.

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Neighbourhood {
    Moore,
    VonNeumann,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Counting {
    Wrap,
    Distinct,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Boundary {
    Periodic,
    Fixed,
}

/// How a tie between the most frequent states is broken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Tie {
    /// Uniformly at random among the tied states (seeded), as PyCX does.
    Random,
    /// The cell's own state if it is among the tied, else the lowest tied.
    Keep,
    /// The lowest tied state.
    Lowest,
}

/// A setup of the automaton.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rule {
    pub states: u8,
    pub radius: u32,
    pub neighbourhood: Neighbourhood,
    pub counting: Counting,
    pub boundary: Boundary,
    pub tie: Tie,
}

/// A W×H grid of states, row-major (cell `y * width + x`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grid {
    pub width: usize,
    pub height: usize,
    pub cells: Vec<u8>,
}

impl Grid {
    pub fn new(width: usize, height: usize, cells: Vec<u8>) -> Grid {
        assert_eq!(
            cells.len(),
            width * height,
            "a grid holds width x height cells"
        );
        Grid {
            width,
            height,
            cells,
        }
    }

    /// Uniformly random states from a seeded generator.
    pub fn random(width: usize, height: usize, states: u8, seed: u64) -> Grid {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let cells = (0..width * height)
            .map(|_| rng.random_range(0..states))
            .collect();
        Grid {
            width,
            height,
            cells,
        }
    }

    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.cells[y * self.width + x]
    }
}

/// The cells each cell counts, with multiplicity: (cell index, times counted).
fn neighbourhood(g: &Grid, rule: &Rule, x: usize, y: usize) -> Vec<(usize, u32)> {
    let r = rule.radius as i64;
    let (w, h) = (g.width as i64, g.height as i64);
    let mut out: Vec<(usize, u32)> = Vec::new();
    for dy in -r..=r {
        for dx in -r..=r {
            if rule.neighbourhood == Neighbourhood::VonNeumann && dx.abs() + dy.abs() > r {
                continue;
            }
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            let (nx, ny) = match rule.boundary {
                Boundary::Periodic => (nx.rem_euclid(w), ny.rem_euclid(h)),
                Boundary::Fixed if nx < 0 || ny < 0 || nx >= w || ny >= h => continue,
                Boundary::Fixed => (nx, ny),
            };
            let i = (ny * w + nx) as usize;
            match out.iter_mut().find(|e| e.0 == i) {
                Some(e) if rule.counting == Counting::Wrap => e.1 += 1,
                Some(_) => {}
                None => out.push((i, 1)),
            }
        }
    }
    out
}

/// The neighbourhoods of every cell, computed once per grid shape and rule.
pub struct Stepper {
    rule: Rule,
    width: usize,
    height: usize,
    neighbours: Vec<Vec<(usize, u32)>>,
    rng: rand::rngs::StdRng,
}

impl Stepper {
    pub fn new(width: usize, height: usize, rule: Rule, seed: u64) -> Stepper {
        let g = Grid::new(width, height, vec![0; width * height]);
        let neighbours = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| neighbourhood(&g, &rule, x, y))
            .collect();
        Stepper {
            rule,
            width,
            height,
            neighbours,
            rng: rand::rngs::StdRng::seed_from_u64(seed),
        }
    }

    /// The next state of one cell from the states of all cells.
    fn next_cell(&mut self, cells: &[u8], i: usize, counts: &mut [u32]) -> u8 {
        counts.iter_mut().for_each(|c| *c = 0);
        for &(j, m) in &self.neighbours[i] {
            counts[cells[j] as usize] += m;
        }
        let max = *counts.iter().max().expect("at least one state");
        let tied = counts.iter().filter(|&&c| c == max).count();
        let lowest = counts
            .iter()
            .position(|&c| c == max)
            .expect("max is present") as u8;
        if tied == 1 {
            return lowest;
        }
        match self.rule.tie {
            Tie::Lowest => lowest,
            Tie::Keep if counts[cells[i] as usize] == max => cells[i],
            Tie::Keep => lowest,
            Tie::Random => {
                let k = self.rng.random_range(0..tied);
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c == max)
                    .nth(k)
                    .expect("k < tied")
                    .0 as u8
            }
        }
    }

    /// One synchronous update.
    pub fn step(&mut self, g: &Grid) -> Grid {
        assert_eq!((g.width, g.height), (self.width, self.height));
        let mut counts = vec![0u32; self.rule.states as usize];
        let cells = (0..g.cells.len())
            .map(|i| self.next_cell(&g.cells, i, &mut counts))
            .collect();
        Grid::new(g.width, g.height, cells)
    }

    /// The successor of a configuration given as base-`states` digits (cell i = digit i).
    pub fn successor_code(&mut self, code: u64, digits: &mut [u8], next: &mut [u8]) -> u64 {
        let s = self.rule.states as u64;
        let mut c = code;
        for d in digits.iter_mut() {
            *d = (c % s) as u8;
            c /= s;
        }
        let mut counts = vec![0u32; s as usize];
        for (i, out) in next.iter_mut().enumerate() {
            *out = self.next_cell(digits, i, &mut counts);
        }
        next.iter().rev().fold(0u64, |acc, &d| acc * s + d as u64)
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEnd {
    pub steps: usize,
    /// The first step after which the grid no longer changed (a fixed point).
    pub fixed_at: Option<usize>,
    /// The first step that returned to the grid of two steps before while still changing.
    pub period2_at: Option<usize>,
    /// 1 for a fixed point, 2 for a two-cycle, none if neither was reached.
    pub period: Option<u32>,
    pub changes_per_step: Vec<usize>,
}

/// Runs `steps` updates (stopping early at a fixed point when `stop_at_steady`).
pub fn run(g: &Grid, rule: Rule, steps: usize, seed: u64, stop_at_steady: bool) -> (Grid, RunEnd) {
    let mut st = Stepper::new(g.width, g.height, rule, seed);
    let (mut cur, mut prev): (Grid, Option<Grid>) = (g.clone(), None);
    let mut end = RunEnd {
        steps: 0,
        fixed_at: None,
        period2_at: None,
        period: None,
        changes_per_step: vec![],
    };
    for t in 1..=steps {
        let next = st.step(&cur);
        let changed = next
            .cells
            .iter()
            .zip(&cur.cells)
            .filter(|(a, b)| a != b)
            .count();
        end.changes_per_step.push(changed);
        end.steps = t;
        if end.fixed_at.is_none() && changed == 0 {
            end.fixed_at = Some(t);
        }
        if end.period2_at.is_none() && changed > 0 && prev.as_ref() == Some(&next) {
            end.period2_at = Some(t);
        }
        prev = Some(std::mem::replace(&mut cur, next));
        if stop_at_steady
            && (end.fixed_at.is_some() || (end.period2_at.is_some() && rule.tie != Tie::Random))
        {
            break;
        }
    }
    end.period = match (end.fixed_at, end.period2_at) {
        (Some(_), _) => Some(1),
        (None, Some(_)) => Some(2),
        _ => None,
    };
    (cur, end)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(states: u8, radius: u32, counting: Counting, tie: Tie) -> Rule {
        Rule {
            states,
            radius,
            neighbourhood: Neighbourhood::Moore,
            counting,
            boundary: Boundary::Periodic,
            tie,
        }
    }

    #[test]
    fn wrap_counting_on_a_2x2_torus_counts_cells_as_pycx_does() {
        // r = 1 on 2x2: a cell counts itself once, its two orthogonal neighbours twice each
        // and the diagonal cell four times (9 offsets).
        let g = Grid::new(2, 2, vec![0, 0, 0, 1]);
        let n = neighbourhood(&g, &rule(2, 1, Counting::Wrap, Tie::Keep), 0, 0);
        let mut m: Vec<u32> = n.iter().map(|e| e.1).collect();
        m.sort();
        assert_eq!(m, vec![1, 2, 2, 4]);
        let d = neighbourhood(&g, &rule(2, 1, Counting::Distinct, Tie::Keep), 0, 0);
        assert!(d.iter().all(|e| e.1 == 1) && d.len() == 4);
    }

    #[test]
    fn majority_and_ties() {
        // 3x3 torus, r = 1: every cell sees all 9 cells; 5 ones win.
        let g = Grid::new(3, 3, vec![1, 1, 1, 1, 1, 0, 0, 0, 0]);
        let (end, _) = run(&g, rule(2, 1, Counting::Wrap, Tie::Random), 1, 0, false);
        assert!(end.cells.iter().all(|&c| c == 1));
        // distinct counting on 2x2 with two of each: a tie everywhere.
        let g = Grid::new(2, 2, vec![0, 1, 1, 0]);
        let mut st = Stepper::new(2, 2, rule(2, 1, Counting::Distinct, Tie::Keep), 0);
        assert_eq!(st.step(&g), g, "keep: every cell keeps its state");
        let mut st = Stepper::new(2, 2, rule(2, 1, Counting::Distinct, Tie::Lowest), 0);
        assert!(st.step(&g).cells.iter().all(|&c| c == 0));
    }

    #[test]
    fn the_box_filter_equals_the_direct_count() {
        for (w, h, s, r) in [
            (7, 5, 3, 1),
            (6, 6, 2, 2),
            (3, 4, 4, 3),
            (2, 2, 2, 1),
            (9, 8, 5, 5),
        ] {
            let g = Grid::random(w, h, s, (w * h + r) as u64);
            let rl = rule(s, r as u32, Counting::Wrap, Tie::Lowest);
            let mut a = Stepper::new(w, h, rl, 0);
            let direct = {
                let mut counts = vec![0u32; s as usize];
                let cells = (0..g.cells.len())
                    .map(|i| a.next_cell(&g.cells, i, &mut counts))
                    .collect();
                Grid::new(w, h, cells)
            };
            assert_eq!(a.step(&g), direct, "{w}x{h} s={s} r={r}");
        }
    }

    #[test]
    fn seeded_runs_repeat() {
        let g = Grid::random(30, 30, 3, 7);
        let r = rule(3, 1, Counting::Wrap, Tie::Random);
        assert_eq!(run(&g, r, 20, 5, false), run(&g, r, 20, 5, false));
        assert_ne!(run(&g, r, 20, 5, false).0, run(&g, r, 20, 6, false).0);
    }

    #[test]
    fn successor_codes_match_steps() {
        let r = rule(3, 1, Counting::Wrap, Tie::Lowest);
        let mut st = Stepper::new(3, 2, r, 0);
        let (mut d, mut n) = (vec![0u8; 6], vec![0u8; 6]);
        for code in [0u64, 17, 400, 728] {
            let next = st.successor_code(code, &mut d, &mut n);
            let digits: Vec<u8> = (0..6).map(|i| ((code / 3u64.pow(i)) % 3) as u8).collect();
            let stepped = st.step(&Grid::new(3, 2, digits));
            let want = stepped
                .cells
                .iter()
                .rev()
                .fold(0u64, |a, &c| a * 3 + c as u64);
            assert_eq!(next, want);
        }
    }
}
