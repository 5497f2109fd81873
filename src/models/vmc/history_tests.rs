//! Unit tests of growth histories: events recorded, checked, replayed and calibrated.

use super::calibrate::{assess, calibrate, Calibration};
use super::history::{events_of, GrowthEvent, GrowthOutcome, Replay};
use super::search::{Optimizer, Search};
use super::simulate::{grow_with, Choice, Setup};
use super::world::Environment;
use super::Params;

fn history_in(env: Environment, choice: Choice, modules: usize, seed: u64) -> Vec<GrowthEvent> {
    let setup = Setup::new(env, modules);
    let grown = grow_with(Params::HAND_SET, &setup, seed, choice, true);
    events_of("t", &grown)
}

fn history(choice: Choice, modules: usize, seed: u64) -> Vec<GrowthEvent> {
    history_in(Environment::HalfShadow, choice, modules, seed)
}

#[test]
fn a_simulated_history_replays_to_the_choices_the_controller_made() {
    for seed in 0..4 {
        let events = history(Choice::Richest, 30, seed);
        assert!(events.len() >= 29, "{}", events.len());
        let replay = Replay::new(&events).expect("a simulated history is valid");
        let setup = Setup::new(Environment::HalfShadow, 30);
        let choices = replay.replay(Params::HAND_SET, setup.settings, setup.steps_per_module);
        assert_eq!(choices.len(), events.len());
        for (c, e) in choices.iter().zip(&events) {
            assert_eq!(c.observed_leaf, e.leaf);
            assert_eq!(c.predicted_leaf, e.leaf, "seed {seed} event {}", e.event);
        }
        // Other parameters predict other choices somewhere.
        let other = Params {
            rho_light: 0.5,
            omega_acc: -0.6,
            ..Params::HAND_SET
        };
        let a = assess(&replay.replay(other, setup.settings, 150), 0.01, |_| true);
        assert!(a.accuracy < 1.0, "{a:?}");
    }
}

#[test]
fn a_history_that_names_leaves_that_do_not_exist_is_refused_with_the_event() {
    let events = history(Choice::Richest, 8, 1);
    let mut bad = events.clone();
    bad[3].leaf = 999;
    let e = Replay::new(&bad).unwrap_err();
    assert_eq!(e.event, 3);
    assert!(e.message.contains("leaf 999 does not exist"), "{e}");

    let mut bad = events.clone();
    bad[2].leaf = 0; // the root is not a leaf
    assert!(Replay::new(&bad)
        .unwrap_err()
        .message
        .contains("not a leaf"));

    let mut bad = events.clone();
    bad[4].nodes.remove(1);
    let e = Replay::new(&bad).unwrap_err();
    assert_eq!(e.event, 4);

    let mut bad = events.clone();
    let last = bad[5].nodes.last_mut().unwrap();
    last.parent = Some(0);
    assert!(Replay::new(&bad).is_err());

    let mut bad = events.clone();
    bad.remove(2);
    assert!(Replay::new(&bad)
        .unwrap_err()
        .message
        .contains("follows event 1"));

    let mut bad = events;
    bad[1].outcome = GrowthOutcome::Blocked;
    assert!(
        Replay::new(&bad).is_err(),
        "a blocked leaf cannot make new nodes"
    );
}

#[test]
fn calibration_recovers_a_known_history_and_finds_nothing_in_random_choices() {
    let c = Calibration {
        search: Search {
            optimizer: Optimizer::Cmaes,
            generations: 100,
            ..Search::CALIBRATION
        },
        runs: 4,
        seed: 5,
        holdout_share: 0.25,
        settings: Setup::new(Environment::HalfShadow, 1).settings,
        steps_per_module: 150,
        threads: 2,
    };
    let best = |fits: Vec<super::calibrate::Fitted>| {
        fits.into_iter()
            .max_by(|a, b| a.train.log_likelihood.total_cmp(&b.train.log_likelihood))
            .unwrap()
    };
    // In shadow: in light the hand-set parameters saturate every lit leaf's S at 1, and
    // choices among equals go by leaf order, which no parameters predict.
    let known = Replay::new(&history_in(Environment::Shadow, Choice::Richest, 40, 2)).unwrap();
    let fit = best(calibrate(&known, &c));
    assert!(fit.held_out.events >= 5, "{:?}", fit.held_out);
    assert!(fit.held_out.accuracy >= 0.9, "CMA-ES: {:?}", fit.held_out);
    // The GA at the same budget.
    let ga = Calibration {
        search: Search {
            optimizer: Optimizer::Ga,
            ..c.search
        },
        ..c
    };
    let fit = best(calibrate(&known, &ga));
    assert!(fit.held_out.accuracy >= 0.9, "GA: {:?}", fit.held_out);
    let random = Replay::new(&history_in(Environment::Shadow, Choice::Random, 40, 2)).unwrap();
    for f in calibrate(&random, &c) {
        assert!(
            f.held_out.accuracy <= f.held_out.chance_accuracy + 0.25,
            "{:?}",
            f.held_out
        );
    }
}
