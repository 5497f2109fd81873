//! The majority-rule cellular automaton of §3.1 (PyCX's `ca-majority.py` and its options).
//!
//! Each cell takes the most frequent state in its neighbourhood (the cell included), all cells
//! at once. The window is Moore (|dx|, |dy| ≤ r) or von Neumann (|dx| + |dy| ≤ r); on a
//! periodic grid narrower than the window, `Counting::Wrap` counts a cell once per offset
//! that reaches it (PyCX's modular indexing) and `Counting::Distinct` once. With a fixed
//! boundary, offsets outside the grid count nothing.

mod direct;
pub use direct::neighbourhood;
#[cfg(test)]
mod tests;
mod window;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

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
#[serde(rename_all = "snake_case")]
pub enum Neighbourhood {
    Moore,
    VonNeumann,
}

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
#[serde(rename_all = "snake_case")]
pub enum Counting {
    Wrap,
    Distinct,
}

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
#[serde(rename_all = "snake_case")]
pub enum Boundary {
    Periodic,
    Fixed,
}

/// How a tie between the most frequent states is broken.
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

/// What one step did: cells that changed, and cells whose most frequent states were tied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepStats {
    pub changed: usize,
    pub ties: usize,
}

/// The draw that breaks a tie among `tied` states at `cell` in `step`: a hash of the run's
/// seed, the step and the cell (a counter-based generator), so that any split of the grid
/// between threads, and the direct count, draw the same.
pub(super) fn tie_draw(seed: u64, step: u64, cell: usize, tied: usize) -> usize {
    let mut z = seed
        ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (cell as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    // splitmix64's finaliser: every input bit reaches every output bit.
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (((z >> 32) * tied as u64) >> 32) as usize
}

/// A cell's next state from its counts per state, and whether the most frequent were tied.
pub(super) fn decide(
    counts: &[u32],
    own: u8,
    tie: Tie,
    seed: u64,
    step: u64,
    cell: usize,
) -> (u8, bool) {
    let max = *counts.iter().max().expect("at least one state");
    let tied = counts.iter().filter(|&&c| c == max).count();
    let lowest = counts
        .iter()
        .position(|&c| c == max)
        .expect("max is present") as u8;
    if tied == 1 {
        return (lowest, false);
    }
    let next = match tie {
        Tie::Lowest => lowest,
        Tie::Keep if counts[own as usize] == max => own,
        Tie::Keep => lowest,
        Tie::Random => {
            let k = tie_draw(seed, step, cell, tied);
            counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c == max)
                .nth(k)
                .expect("k < tied")
                .0 as u8
        }
    };
    (next, true)
}

enum Counter {
    Window(Box<window::Window>),
    Direct(direct::Direct),
}

/// Steps one grid shape under one rule: by window counts (`window`) wherever they apply,
/// else by the direct count (`direct`).
pub struct Stepper {
    width: usize,
    height: usize,
    states: u8,
    seed: u64,
    step_no: u64,
    threads: usize,
    counter: Counter,
}

impl Stepper {
    /// The fast stepper (window counts where they apply), on one thread.
    pub fn new(width: usize, height: usize, rule: Rule, seed: u64) -> Stepper {
        let counter = if window::applies(&rule, width, height) {
            Counter::Window(Box::new(window::Window::new(width, height, rule)))
        } else {
            Counter::Direct(direct::Direct::new(width, height, rule))
        };
        Stepper::with(width, height, rule.states, seed, counter)
    }

    /// The reference: every cell's neighbourhood counted cell by cell.
    pub fn direct(width: usize, height: usize, rule: Rule, seed: u64) -> Stepper {
        let counter = Counter::Direct(direct::Direct::new(width, height, rule));
        Stepper::with(width, height, rule.states, seed, counter)
    }

    fn with(width: usize, height: usize, states: u8, seed: u64, counter: Counter) -> Stepper {
        Stepper {
            width,
            height,
            states,
            seed,
            step_no: 0,
            threads: 1,
            counter,
        }
    }

    /// Splits large grids' rows between `threads` threads (the result does not depend on it).
    pub fn threads(mut self, threads: usize) -> Stepper {
        self.threads = threads.max(1);
        self
    }

    /// One synchronous update of `cur` into `next`.
    pub fn step_into(&mut self, cur: &[u8], next: &mut [u8]) -> StepStats {
        assert_eq!(cur.len(), self.width * self.height);
        assert_eq!(next.len(), cur.len());
        self.step_no += 1;
        let (seed, step) = (self.seed, self.step_no);
        match &mut self.counter {
            Counter::Window(w) => w.step_into(cur, next, seed, step, self.threads),
            Counter::Direct(d) => d.step_into(cur, next, seed, step),
        }
    }

    /// One synchronous update.
    pub fn step(&mut self, g: &Grid) -> Grid {
        assert_eq!((g.width, g.height), (self.width, self.height));
        let mut next = vec![0; g.cells.len()];
        self.step_into(&g.cells, &mut next);
        Grid::new(g.width, g.height, next)
    }

    /// The successor of a configuration given as base-`states` digits (cell i = digit i).
    pub fn successor_code(&mut self, code: u64, digits: &mut [u8], next: &mut [u8]) -> u64 {
        let s = self.states as u64;
        let mut c = code;
        for d in digits.iter_mut() {
            *d = (c % s) as u8;
            c /= s;
        }
        self.step_into(digits, next);
        next.iter().rev().fold(0u64, |acc, &d| acc * s + d as u64)
    }
}

/// Periods up to this are recognised (the grids of the last this many steps are kept).
pub const MAX_PERIOD: usize = 8;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// A grid that maps to itself (period 1).
    FixedPoint,
    /// A grid that returned after `period` steps, 2 to [`MAX_PERIOD`].
    Cycle,
    /// `steps` updates without a steady state.
    StepLimit,
}

/// How a run went and ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEnd {
    pub steps: usize,
    pub ending: Ending,
    /// The first step whose grid repeated the grid `period` steps before, the repetition
    /// being certain to go on: the rule is deterministic there (no ties with random
    /// tie-breaking in the steps of the cycle).
    pub steady_at: Option<usize>,
    pub period: Option<u32>,
    pub changes_per_step: Vec<usize>,
    /// Cells whose most frequent states were tied, per step.
    pub ties_per_step: Vec<usize>,
}

/// Runs `steps` updates, stopping at a steady state when `stop_at_steady`; large grids'
/// rows split between `threads`.
pub fn run_with(
    g: &Grid,
    rule: Rule,
    steps: usize,
    seed: u64,
    stop_at_steady: bool,
    threads: usize,
) -> (Grid, RunEnd) {
    let mut st = Stepper::new(g.width, g.height, rule, seed).threads(threads);
    let mut end = RunEnd {
        steps: 0,
        ending: Ending::StepLimit,
        steady_at: None,
        period: None,
        changes_per_step: vec![],
        ties_per_step: vec![],
    };
    // The grids before the current one, newest first: the candidates for a repeat.
    let mut history: std::collections::VecDeque<Vec<u8>> = std::collections::VecDeque::new();
    let mut cur = g.cells.clone();
    let mut next = vec![0u8; cur.len()];
    for t in 1..=steps {
        let stats = st.step_into(&cur, &mut next);
        end.changes_per_step.push(stats.changed);
        end.ties_per_step.push(stats.ties);
        end.steps = t;
        if end.steady_at.is_none() {
            let period = if stats.changed == 0 {
                Some(1)
            } else {
                history.iter().position(|h| *h == next).map(|i| i + 2)
            };
            // With random ties a repeat is only certain when no step of it had a tie.
            let certain = |p: usize| {
                rule.tie != Tie::Random || end.ties_per_step.iter().rev().take(p).all(|&n| n == 0)
            };
            if let Some(p) = period.filter(|&p| certain(p)) {
                end.steady_at = Some(t);
                end.period = Some(p as u32);
                end.ending = if p == 1 {
                    Ending::FixedPoint
                } else {
                    Ending::Cycle
                };
                if stop_at_steady {
                    std::mem::swap(&mut cur, &mut next);
                    break;
                }
            }
        }
        // `cur` joins the history; the oldest grid's buffer is reused for the next step.
        let spare = if history.len() + 1 >= MAX_PERIOD {
            history.pop_back()
        } else {
            None
        };
        let old = std::mem::replace(&mut cur, next);
        history.push_front(old);
        next = spare.unwrap_or_else(|| vec![0u8; cur.len()]);
    }
    (Grid::new(g.width, g.height, cur), end)
}

/// [`run_with`] on one thread.
pub fn run(g: &Grid, rule: Rule, steps: usize, seed: u64, stop_at_steady: bool) -> (Grid, RunEnd) {
    run_with(g, rule, steps, seed, stop_at_steady, 1)
}
