//! Unit tests of the VMC: the controller, the robot and a growth.

use super::controller::{Controller, Reading};
use super::params::{Consumption, Params, Settings, UpdateOrder, VesselLaw};
use super::simulate::{grow, Setup};
use super::world::Environment;

/// The IGP script's rule set, written plainly from its equations: every node computes its new
/// S from its children's S of the last step; every vessel moves towards its child's S of the
/// last step; every node passes max(0, R − 1) of its last R to its children by the new
/// vessels; then all nodes take their new S and R at once. The root's R stays constant.
struct PlainNode {
    children: Vec<usize>,
    light: f64,
    s: f64,
    r: f64,
    v: f64,
}

struct PlainIgp {
    nodes: Vec<PlainNode>,
    omega_const: f64,
    omega_sensor: f64,
    rho_const: f64,
    rho_sensor: f64,
    competition: f64,
    alpha: f64,
}

impl PlainIgp {
    fn step(&mut self) {
        let n = self.nodes.len();
        let mut new_s = vec![0.0; n];
        for i in 0..n {
            let node = &self.nodes[i];
            if node.children.is_empty() {
                let s = self.omega_const + self.omega_sensor * node.light;
                new_s[i] = s.max(0.0).min(1.0);
            } else {
                let mut total = 0.0;
                for &c in &node.children {
                    total += self.nodes[c].s;
                }
                let rate = (self.rho_const + self.rho_sensor * node.light)
                    .min(1.0)
                    .max(0.0);
                new_s[i] = total * rate;
            }
        }
        for i in 0..n {
            for k in 0..self.nodes[i].children.len() {
                let c = self.nodes[i].children[k];
                let expected = self.nodes[c].s.powf(self.competition);
                let v = self.nodes[c].v;
                self.nodes[c].v = v + self.alpha * (expected - v);
            }
        }
        let mut new_r: Vec<f64> = self.nodes.iter().map(|x| x.r).collect();
        for i in 0..n {
            let kids = self.nodes[i].children.clone();
            if kids.is_empty() {
                continue;
            }
            let mut total_v = 0.0;
            for &c in &kids {
                total_v += self.nodes[c].v;
            }
            let left = (self.nodes[i].r - 1.0).max(0.0);
            for &c in &kids {
                new_r[c] = if total_v > 0.0 {
                    left * self.nodes[c].v / total_v
                } else {
                    left * 1.0 / kids.len() as f64
                };
            }
        }
        for i in 0..n {
            self.nodes[i].s = new_s[i];
            self.nodes[i].r = new_r[i];
        }
    }
}

#[test]
fn the_controller_steps_a_three_level_tree_as_the_igp_rules_do() {
    // IGP: one sensor (here light), S clamped to [0, 1], vessel law A with a competition
    // exponent, a fixed consumption of 1 per node, synchronous updates.
    let params = Params {
        omega_const: 0.1,
        omega_acc: 0.0,
        omega_light: 0.9,
        rho_const: 0.7,
        rho_light: 0.2,
        alpha: 0.3,
        beta: 0.0,
        c: 0.0,
        competition: 1.5,
    };
    let settings = Settings {
        vessel_law: VesselLaw::A,
        update_order: UpdateOrder::Level,
        root_resource: 10.0,
        consumption: Consumption::Fixed(1.0),
        initial_vessel: 0.0,
    };
    // root → 1 → {2, 3}; 2 → {4, 5}; 3 → {6, 7, 8} (IGP grows three children).
    let mut fast = Controller::new(params, settings);
    fast.grow(1, 2);
    fast.grow(2, 2);
    fast.grow(3, 3);
    let lights = [0.5, 0.3, 0.8, 0.1, 0.95, 0.2, 0.6, 0.05, 0.4];
    for (i, &light) in lights.iter().enumerate() {
        fast.reading[i] = Reading { acc: 0.7, light };
    }
    let children: [Vec<usize>; 9] = [
        vec![1],
        vec![2, 3],
        vec![4, 5],
        vec![6, 7, 8],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
    ];
    let mut plain = PlainIgp {
        nodes: (0..9)
            .map(|i| PlainNode {
                children: children[i].clone(),
                light: lights[i],
                s: 0.0,
                r: if i == 0 { 10.0 } else { 0.0 },
                v: 0.0,
            })
            .collect(),
        omega_const: 0.1,
        omega_sensor: 0.9,
        rho_const: 0.7,
        rho_sensor: 0.2,
        competition: 1.5,
        alpha: 0.3,
    };
    for step in 0..60 {
        fast.step();
        plain.step();
        for (i, p) in plain.nodes.iter().enumerate() {
            for (what, a, b) in [("S", fast.s[i], p.s), ("R", fast.r[i], p.r)] {
                assert!(
                    (a - b).abs() <= 1e-12,
                    "step {step} node {i} {what}: {a} vs {b}"
                );
            }
            if i > 0 {
                assert!((fast.v[i] - p.v).abs() <= 1e-12, "step {step} node {i} V");
            }
        }
    }
    // The richest leaf is the plain rules' richest too, and it got something.
    let plain_best = (4..9)
        .max_by(|&a, &b| plain.nodes[a].r.total_cmp(&plain.nodes[b].r))
        .unwrap();
    assert_eq!(fast.richest_leaf(), Some(plain_best));
    assert!(plain.nodes[plain_best].r > 0.1);
}

#[test]
fn a_sweep_settles_to_the_closed_form_successin_and_a_full_split_of_resource() {
    let settings = Settings {
        update_order: UpdateOrder::Sweep,
        consumption: Consumption::Fraction(0.0),
        ..Settings::default()
    };
    let mut c = Controller::new(Params::HAND_SET, settings);
    c.grow(1, 2);
    c.grow(3, 2);
    for i in 0..c.len() {
        c.reading[i] = Reading {
            acc: 0.1 * i as f64,
            light: 0.2,
        };
    }
    // Vessel law B with c = 0.25 and α = 1 settles into a two-cycle one ulp wide, so
    // `advance` must take every one of its steps' parity into account.
    let mut stepped = c.clone();
    for n in [1, 2, 7, 150, 151] {
        let mut fast = c.clone();
        fast.advance(n);
        for _ in 0..n {
            stepped.step();
        }
        assert_eq!(
            (&fast.s, &fast.v, &fast.r),
            (&stepped.s, &stepped.v, &stepped.r),
            "{n} steps"
        );
        stepped = c.clone();
    }
    c.advance(500);
    let p = Params::HAND_SET;
    let leaf = |i: usize| {
        (p.omega_const + p.omega_acc * 0.1 * i as f64 + p.omega_light * 0.2).clamp(0.0, 1.0)
    };
    let rho = p.rho_const + p.rho_light * 0.2;
    assert!((c.s[3] - rho * (leaf(4) + leaf(5))).abs() < 1e-15);
    // With nothing consumed the leaves share the root's resource whole.
    let total: f64 = c.leaves().map(|i| c.r[i]).sum();
    assert!((total - 1.0).abs() < 1e-12, "{total}");
}

fn mean(xs: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = xs.collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn the_hand_set_parameters_grow_bushier_in_light_and_taller_in_shadow() {
    let seeds = 0..8u64;
    let run = |env| {
        let setup = Setup::new(env, 20);
        seeds
            .clone()
            .map(|s| grow(Params::HAND_SET, &setup, s).outcome)
            .collect::<Vec<_>>()
    };
    let light = run(Environment::Uniform);
    let shadow = run(Environment::Shadow);
    let half = run(Environment::HalfShadow);
    for (name, o) in [("light", &light), ("shadow", &shadow), ("half", &half)] {
        eprintln!(
            "{name}: height {:.2} childless {:.2} collapsed {} modules {:?}",
            mean(o.iter().map(|x| x.height)),
            mean(o.iter().map(|x| x.childless_modules as f64)),
            o.iter().filter(|x| x.collapsed).count(),
            o.iter().map(|x| x.modules).collect::<Vec<_>>()
        );
    }
    let h = |o: &[super::Outcome]| mean(o.iter().map(|x| x.height));
    let b = |o: &[super::Outcome]| mean(o.iter().map(|x| x.childless_modules as f64));
    assert!(h(&shadow) > h(&light), "taller in shadow");
    assert!(b(&light) > b(&shadow), "bushier in light");
}
