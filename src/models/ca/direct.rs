//! The direct count: every cell's neighbourhood as a list of (cell, times counted), counted
//! cell by cell. It is the plain statement of the rule — the reference the fast counts of
//! [`super::window`] are tested against — and the path for the one case they do not cover
//! (von Neumann windows counted once per distinct cell on a torus narrower than the window).

use super::{decide, Boundary, Counting, Neighbourhood, Rule, StepStats};

/// The cells cell (x, y) counts, with multiplicity: (cell index, times counted).
pub fn neighbourhood(
    width: usize,
    height: usize,
    rule: &Rule,
    x: usize,
    y: usize,
) -> Vec<(usize, u32)> {
    let r = rule.radius as i64;
    let (w, h) = (width as i64, height as i64);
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
pub(super) struct Direct {
    rule: Rule,
    neighbours: Vec<Vec<(usize, u32)>>,
    counts: Vec<u32>,
}

impl Direct {
    pub(super) fn new(width: usize, height: usize, rule: Rule) -> Direct {
        let neighbours = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| neighbourhood(width, height, &rule, x, y))
            .collect();
        Direct {
            rule,
            neighbours,
            counts: vec![0; rule.states as usize],
        }
    }

    /// The next state of cell `i` and whether it had a tie.
    pub(super) fn next_cell(&mut self, cells: &[u8], i: usize, seed: u64, step: u64) -> (u8, bool) {
        self.counts.iter_mut().for_each(|c| *c = 0);
        for &(j, m) in &self.neighbours[i] {
            self.counts[cells[j] as usize] += m;
        }
        decide(&self.counts, cells[i], self.rule.tie, seed, step, i)
    }

    pub(super) fn step_into(
        &mut self,
        cur: &[u8],
        next: &mut [u8],
        seed: u64,
        step: u64,
    ) -> StepStats {
        let mut stats = StepStats::default();
        for (i, out) in next.iter_mut().enumerate() {
            let (v, tied) = self.next_cell(cur, i, seed, step);
            *out = v;
            stats.changed += (v != cur[i]) as usize;
            stats.ties += tied as usize;
        }
        stats
    }
}
