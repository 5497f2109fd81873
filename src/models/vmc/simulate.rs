//! One growth: the VMC steers the modular robot, one module every `steps_per_module` steps at
//! the growable leaf richest in resource (§3.2.2).

use super::controller::{Controller, Reading};
use super::params::{Params, Settings};
use super::robot::Robot;
use super::world::Environment;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Random impulses at the base.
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
pub enum Impulse {
    None,
    Low,
    /// Three times as strong as low (§3.2.4).
    High,
}

impl Impulse {
    /// Sideways acceleration of a shake, in g.
    pub fn strength(self) -> f64 {
        match self {
            Impulse::None => 0.0,
            Impulse::Low => 0.15,
            Impulse::High => 0.45,
        }
    }
}

/// The setup of one growth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    pub environment: Environment,
    pub impulse: Impulse,
    /// Modules to grow to, the base included.
    pub modules: usize,
    /// Controller steps between two growths (§3.2.2: 150).
    pub steps_per_module: usize,
    pub settings: Settings,
}

impl Setup {
    pub fn new(environment: Environment, modules: usize) -> Setup {
        Setup {
            environment,
            impulse: Impulse::None,
            modules,
            steps_per_module: 150,
            settings: Settings::default(),
        }
    }
}

/// What a growth gives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub modules: usize,
    /// Of the highest point of any module, in module lengths.
    pub height: f64,
    /// Branching modules with both extension points free.
    pub childless_modules: usize,
    /// Light summed over the leaves (free extension points).
    pub light: f64,
    pub collapsed: bool,
    /// Growths that failed on an obstacle (the leaf then stops producing Successin).
    pub blocked: usize,
    /// Controller steps simulated (those skipped because the state stood still included).
    pub steps: usize,
    pub seed: u64,
}

/// How the leaf that grows is chosen.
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
pub enum Choice {
    /// The VMC's: the growable leaf with the most resource.
    Richest,
    /// A growable leaf drawn uniformly (a history no controller steered, for comparison).
    Random,
}

/// A growth event: at `step`, leaf `leaf` (a node of the controller, numbered in the order
/// the nodes appeared) was chosen and grew, or was blocked by an obstacle; `readings` are
/// those of every node at that moment, when the growth was recorded (else empty).
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub step: usize,
    pub leaf: usize,
    pub grew: bool,
    pub readings: Vec<Reading>,
}

/// A grown structure, for rendering and histories.
#[derive(Debug, Clone)]
pub struct Grown {
    pub outcome: Outcome,
    pub robot: Robot,
    pub controller: Controller,
    /// Module of every inner node, (module, extension point) of every leaf.
    pub place: Vec<Place>,
    pub events: Vec<Event>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Place {
    Module(usize),
    Slot(usize, u8),
}

/// Grows one structure; the same seed gives the same structure.
pub fn grow(params: Params, setup: &Setup, seed: u64) -> Grown {
    grow_with(params, setup, seed, Choice::Richest, false)
}

/// Grows one structure choosing leaves by `choice`; with `record`, every event keeps the
/// readings of every node (for a history).
pub fn grow_with(params: Params, setup: &Setup, seed: u64, choice: Choice, record: bool) -> Grown {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut robot = Robot::new(&mut rng);
    robot.settle();
    let mut controller = Controller::new(params, setup.settings);
    let mut place = vec![Place::Module(0), Place::Slot(0, 0)];
    let mut events = vec![];
    read_sensors(&robot, &mut controller, &place, setup.environment);
    let mut steps = 0;
    let mut blocked = 0;
    let attempts = 4 * setup.modules;
    for _ in 0..attempts {
        if robot.modules.len() >= setup.modules {
            break;
        }
        controller.advance(setup.steps_per_module);
        steps += setup.steps_per_module;
        let chosen = match choice {
            Choice::Richest => controller.richest_leaf(),
            Choice::Random => {
                let growable: Vec<usize> = controller
                    .leaves()
                    .filter(|&i| !controller.blocked[i])
                    .collect();
                (!growable.is_empty()).then(|| growable[rng.random_range(0..growable.len())])
            }
        };
        let Some(leaf) = chosen else {
            break;
        };
        let Place::Slot(module, slot) = place[leaf] else {
            unreachable!("leaves sit at extension points")
        };
        let grew = robot.fits(module, slot, setup.environment);
        events.push(Event {
            step: steps,
            leaf,
            grew,
            readings: if record {
                controller.reading.clone()
            } else {
                vec![]
            },
        });
        if grew {
            let new = robot.attach(module, slot, &mut rng);
            let first = controller.grow(leaf, 2);
            place[leaf] = Place::Module(new);
            place.push(Place::Slot(new, 0));
            place.push(Place::Slot(new, 1));
            debug_assert_eq!(place.len(), first + 2);
            robot.settle();
            if setup.impulse != Impulse::None && rng.random_bool(0.5) {
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                robot.impulse(side * setup.impulse.strength());
            }
            read_sensors(&robot, &mut controller, &place, setup.environment);
        } else {
            controller.blocked[leaf] = true;
            blocked += 1;
        }
    }
    let light = controller
        .leaves()
        .map(|i| match place[i] {
            Place::Slot(m, s) => {
                let [x, y] = robot.slot_point(m, s);
                setup.environment.light(x, y)
            }
            Place::Module(_) => 0.0,
        })
        .sum();
    let outcome = Outcome {
        modules: robot.modules.len(),
        height: robot.height(),
        childless_modules: robot.childless(),
        light,
        collapsed: robot.collapsed,
        blocked,
        steps,
        seed,
    };
    Grown {
        outcome,
        robot,
        controller,
        place,
        events,
    }
}

fn read_sensors(robot: &Robot, c: &mut Controller, place: &[Place], env: Environment) {
    for (i, p) in place.iter().enumerate() {
        c.reading[i] = match *p {
            Place::Module(m) => {
                let [x, y] = robot.modules[m].q;
                Reading {
                    acc: 0.0,
                    light: env.light(x, y),
                }
            }
            Place::Slot(m, s) => {
                let [x, y] = robot.slot_point(m, s);
                Reading {
                    acc: robot.slot_acc(m, s),
                    light: env.light(x, y),
                }
            }
        };
    }
}
