//! Unit tests of the majority rule: the window counts against the direct count, ties, runs.

use super::direct::neighbourhood;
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
    let n = neighbourhood(2, 2, &rule(2, 1, Counting::Wrap, Tie::Keep), 0, 0);
    let mut m: Vec<u32> = n.iter().map(|e| e.1).collect();
    m.sort();
    assert_eq!(m, vec![1, 2, 2, 4]);
    let d = neighbourhood(2, 2, &rule(2, 1, Counting::Distinct, Tie::Keep), 0, 0);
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

/// Every counting mode, neighbourhood, boundary and tie rule, on random grids from narrower
/// than the window to wider: the window counts give the direct count's grids and statistics,
/// step after step (random ties included: both draw from the same counter-based generator).
#[test]
fn the_window_counts_equal_the_direct_count() {
    let mut cases = 0;
    for (w, h) in [
        (1, 1),
        (2, 2),
        (2, 5),
        (3, 4),
        (7, 5),
        (9, 8),
        (16, 11),
        (40, 23),
    ] {
        for states in [2u8, 3, 5] {
            for radius in [0u32, 1, 2, 3, 5] {
                for neighbourhood in [Neighbourhood::Moore, Neighbourhood::VonNeumann] {
                    for counting in [Counting::Wrap, Counting::Distinct] {
                        for boundary in [Boundary::Periodic, Boundary::Fixed] {
                            for tie in [Tie::Random, Tie::Keep, Tie::Lowest] {
                                let rl = Rule {
                                    states,
                                    radius,
                                    neighbourhood,
                                    counting,
                                    boundary,
                                    tie,
                                };
                                let seed = (w * 131 + h * 17 + radius as usize) as u64;
                                let mut g = Grid::random(w, h, states, seed);
                                let mut fast = Stepper::new(w, h, rl, seed);
                                let mut direct = Stepper::direct(w, h, rl, seed);
                                for t in 0..4 {
                                    let (mut a, mut b) = (vec![0; w * h], vec![0; w * h]);
                                    let sa = fast.step_into(&g.cells, &mut a);
                                    let sb = direct.step_into(&g.cells, &mut b);
                                    assert_eq!((&a, sa), (&b, sb), "{w}x{h} {rl:?} step {t}");
                                    g = Grid::new(w, h, a);
                                }
                                cases += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    assert_eq!(cases, 8 * 3 * 5 * 2 * 2 * 2 * 3);
}

#[test]
fn rows_split_between_threads_give_the_same_grids() {
    for neighbourhood in [Neighbourhood::Moore, Neighbourhood::VonNeumann] {
        let rl = Rule {
            neighbourhood,
            ..rule(4, 3, Counting::Wrap, Tie::Random)
        };
        let g = Grid::random(300, 251, 4, 3);
        let one = run_with(&g, rl, 3, 9, false, 1);
        let three = run_with(&g, rl, 3, 9, false, 3);
        assert_eq!(one, three, "{neighbourhood:?}");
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
fn tie_draws_are_uniform() {
    let mut seen = [0u32; 3];
    for cell in 0..30_000 {
        seen[tie_draw(11, 4, cell, 3)] += 1;
    }
    assert!(
        seen.iter().all(|&n| (9_400..10_600).contains(&n)),
        "{seen:?}"
    );
}

#[test]
fn a_run_with_open_ties_is_not_steady_until_they_are_gone() {
    // Binary, r = 1, distinct counting on a 2x2 torus: every cell sees the 4 cells, so a
    // half-and-half grid is tied everywhere. With random ties a step may change nothing
    // and the next change everything: not a fixed point.
    let g = Grid::new(2, 2, vec![0, 1, 1, 0]);
    let rl = rule(2, 1, Counting::Distinct, Tie::Random);
    let (last, end) = run(&g, rl, 50, 3, true);
    // It ends in all 0 or all 1 (no ties left) and says so, or runs to the limit tied.
    match end.ending {
        Ending::FixedPoint => {
            assert!(last.cells.iter().all(|&c| c == last.cells[0]));
            let t = end.steady_at.unwrap();
            assert_eq!(end.ties_per_step[t - 1], 0);
            assert_eq!(end.steps, t, "it stopped there");
        }
        other => panic!("expected a fixed point within 50 steps, got {other:?}: {end:?}"),
    }
    // The same grid under Keep is a fixed point at once.
    let (_, end) = run(&g, rule(2, 1, Counting::Distinct, Tie::Keep), 50, 3, true);
    assert_eq!(
        (end.ending, end.steady_at, end.period),
        (Ending::FixedPoint, Some(1), Some(1))
    );
}

#[test]
fn cycles_are_found_with_their_period() {
    // A checkerboard under the von Neumann r = 1 window flips every step: each cell sees
    // itself and four cells of the other state.
    let g = Grid::new(4, 4, (0..16).map(|i| ((i % 4 + i / 4) % 2) as u8).collect());
    let vn = Rule {
        neighbourhood: Neighbourhood::VonNeumann,
        ..rule(2, 1, Counting::Wrap, Tie::Keep)
    };
    let (_, end) = run(&g, vn, 20, 0, true);
    assert_eq!(
        (end.ending, end.period),
        (Ending::Cycle, Some(2)),
        "{end:?}"
    );
    assert_eq!(end.steady_at, Some(2));
    // Without stopping, a run goes to its limit but keeps the first steady step.
    let (_, end) = run(&g, vn, 20, 0, false);
    assert_eq!((end.steps, end.steady_at), (20, Some(2)));
    // A random 40x40 grid under random ties with 4 states: ties everywhere at first, and the
    // run is not called steady while a step has a tie.
    let g = Grid::random(40, 40, 4, 2);
    let (_, end) = run(&g, rule(4, 1, Counting::Wrap, Tie::Random), 30, 1, true);
    if let Some(t) = end.steady_at {
        let p = end.period.unwrap() as usize;
        assert!(
            end.ties_per_step[t - p..t].iter().all(|&n| n == 0),
            "{end:?}"
        );
    } else {
        assert_eq!((end.ending, end.steps), (Ending::StepLimit, 30));
    }
}

#[test]
fn successor_codes_match_steps() {
    let r = rule(3, 1, Counting::Wrap, Tie::Lowest);
    let mut st = Stepper::direct(3, 2, r, 0);
    let (mut d, mut n) = (vec![0u8; 6], vec![0u8; 6]);
    for code in [0u64, 17, 400, 728] {
        let next = st.successor_code(code, &mut d, &mut n);
        let digits: Vec<u8> = (0..6).map(|i| ((code / 3u64.pow(i)) % 3) as u8).collect();
        let stepped = Stepper::new(3, 2, r, 0).step(&Grid::new(3, 2, digits));
        let want = stepped
            .cells
            .iter()
            .rev()
            .fold(0u64, |a, &c| a * 3 + c as u64);
        assert_eq!(next, want);
    }
}
