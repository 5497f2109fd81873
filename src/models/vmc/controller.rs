//! The controller graph: a tree whose leaves produce Successin (S), whose edges carry vessels
//! (V) that adapt towards the S flowing through them, and down which the root's resource (R)
//! is split by vessel. Growth happens at the leaf richest in resource.
//!
//! Nodes are stored by index with every parent before its children, and the children of a
//! node next to each other; so one pass in index order or its reverse visits parents before
//! children or children before parents, and an update in place reads exactly the values the
//! update order asks for.

use super::params::{Params, Settings, UpdateOrder, VesselLaw};

const NONE: u32 = u32::MAX;

/// The readings a node's sensors give (set by the robot before a step).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    /// Angle of the extension direction to gravity, 0 (down) to 1 (up); leaves only.
    pub acc: f64,
    /// Light, 0 to 1.
    pub light: f64,
}

#[derive(Debug, Clone)]
pub struct Controller {
    pub params: Params,
    pub settings: Settings,
    parent: Vec<u32>,
    first_child: Vec<u32>,
    children: Vec<u8>,
    /// Successin of each node.
    pub s: Vec<f64>,
    /// Resource of each node.
    pub r: Vec<f64>,
    /// Vessel on the edge from each node's parent to it (the root's is unused).
    pub v: Vec<f64>,
    /// A leaf that tried to grow and could not no longer produces S.
    pub blocked: Vec<bool>,
    pub reading: Vec<Reading>,
    /// The S (its bits) under which each vessel was last found periodic, period 1 or 2
    /// (`UNSETTLED` when it was not): under the same S, an even number of steps leaves it.
    settled_under: Vec<u64>,
}

const UNSETTLED: u64 = u64::MAX;

impl Controller {
    /// A root with one leaf (the base module's one extension point).
    pub fn new(params: Params, settings: Settings) -> Controller {
        let mut c = Controller::root(params, settings);
        c.grow(0, 1);
        c
    }

    /// A root alone (a recorded structure builds its own first tree).
    pub fn root(params: Params, settings: Settings) -> Controller {
        Controller {
            params,
            settings,
            parent: vec![NONE],
            first_child: vec![NONE],
            children: vec![0],
            s: vec![0.0],
            r: vec![settings.root_resource],
            v: vec![0.0],
            blocked: vec![false],
            reading: vec![Reading::default()],
            settled_under: vec![UNSETTLED],
        }
    }

    pub fn len(&self) -> usize {
        self.parent.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parent.is_empty()
    }

    pub fn parent(&self, i: usize) -> Option<usize> {
        (self.parent[i] != NONE).then_some(self.parent[i] as usize)
    }

    pub fn children(&self, i: usize) -> std::ops::Range<usize> {
        let first = self.first_child[i] as usize;
        if self.children[i] == 0 {
            return 0..0;
        }
        first..first + self.children[i] as usize
    }

    pub fn is_leaf(&self, i: usize) -> bool {
        self.children[i] == 0
    }

    /// Turns leaf `i` into an inner node with `n` new leaves; returns the first new index.
    pub fn grow(&mut self, i: usize, n: u8) -> usize {
        assert!(self.is_leaf(i), "only a leaf grows");
        let first = self.len();
        self.first_child[i] = first as u32;
        self.children[i] = n;
        for _ in 0..n {
            self.parent.push(i as u32);
            self.first_child.push(NONE);
            self.children.push(0);
            self.s.push(0.0);
            self.r.push(0.0);
            self.v.push(self.settings.initial_vessel);
            self.blocked.push(false);
            self.settled_under.push(UNSETTLED);
            self.reading.push(self.reading[i]);
        }
        first
    }

    fn leaf_s(&self, i: usize) -> f64 {
        if self.blocked[i] {
            return 0.0;
        }
        let p = &self.params;
        let x = self.reading[i];
        (p.omega_const + p.omega_acc * x.acc + p.omega_light * x.light).clamp(0.0, 1.0)
    }

    fn transfer(&self, j: usize) -> f64 {
        let p = &self.params;
        (p.rho_const + p.rho_light * self.reading[j].light).clamp(0.0, 1.0)
    }

    fn inner_s(&self, j: usize) -> f64 {
        self.transfer(j) * self.children(j).map(|c| self.s[c]).sum::<f64>()
    }

    fn adapt(&self, v: f64, s: f64) -> f64 {
        let p = &self.params;
        match self.settings.vessel_law {
            VesselLaw::A => v + p.alpha * (s.powf(p.competition) - v),
            VesselLaw::B => vessel_b(v, s, p.alpha, p.beta, p.c),
        }
    }

    /// Splits node `j`'s resource between its children by vessel (equally when all are 0);
    /// true when a child's resource changed.
    fn distribute(&mut self, j: usize) -> bool {
        let kids = self.children(j);
        if kids.is_empty() {
            return false;
        }
        let passed = self.settings.consumption.passed_on(self.r[j]);
        let total: f64 = kids.clone().map(|c| self.v[c]).sum();
        let n = kids.len() as f64;
        let mut changed = false;
        for c in kids {
            let r = if total > 0.0 {
                passed * self.v[c] / total
            } else {
                passed / n
            };
            changed |= set(&mut self.r[c], r);
        }
        changed
    }

    fn update_s(&mut self, j: usize) -> bool {
        let s = if self.is_leaf(j) {
            self.leaf_s(j)
        } else {
            self.inner_s(j)
        };
        set(&mut self.s[j], s)
    }

    fn update_vessels(&mut self, j: usize) -> bool {
        let mut changed = false;
        for c in self.children(j) {
            let v = self.adapt(self.v[c], self.s[c]);
            changed |= set(&mut self.v[c], v);
        }
        changed
    }

    /// One step; false when it changed nothing, bit for bit (then no later step changes
    /// anything until a reading or the tree changes).
    pub fn step(&mut self) -> bool {
        let mut changed = false;
        match self.settings.update_order {
            UpdateOrder::Level => {
                // Parents first: each node's children still hold last step's S.
                for j in 0..self.len() {
                    changed |= self.update_vessels(j);
                    changed |= self.update_s(j);
                }
                // Children first: each parent still holds last step's R.
                for j in (0..self.len()).rev() {
                    changed |= self.distribute(j);
                }
            }
            UpdateOrder::Sweep => {
                for j in (0..self.len()).rev() {
                    changed |= self.update_s(j);
                    changed |= self.update_vessels(j);
                }
                for j in 0..self.len() {
                    changed |= self.distribute(j);
                }
            }
        }
        changed
    }

    /// `steps` steps under constant readings, exactly as `steps` calls of `step` give them.
    ///
    /// In sweep order that takes one pass: S is final after the first sweep (the readings do
    /// not change), so each vessel follows its own scalar recurrence towards its child's
    /// constant S, iterated until it reaches a fixed point or a two-cycle (vessel law B may
    /// settle with the factor 1 − c − α < 0 into a cycle one ulp wide), and R depends only on
    /// the final vessels. In level order news take a step per tree level, so it steps.
    pub fn advance(&mut self, steps: usize) {
        if steps == 0 {
            return;
        }
        match self.settings.update_order {
            UpdateOrder::Level => {
                for _ in 0..steps {
                    if !self.step() {
                        break;
                    }
                }
            }
            UpdateOrder::Sweep => {
                for j in (0..self.len()).rev() {
                    self.update_s(j);
                }
                for c in 1..self.len() {
                    let s_bits = self.s[c].to_bits();
                    if steps % 2 == 0 && self.settled_under[c] == s_bits {
                        continue;
                    }
                    let (v, periodic) = match self.settings.vessel_law {
                        VesselLaw::A => {
                            let (alpha, kappa) = (self.params.alpha, self.params.competition);
                            let target = self.s[c].powf(kappa);
                            iterate(self.v[c], steps, |v| v + alpha * (target - v))
                        }
                        VesselLaw::B => {
                            let p = self.params;
                            let s = self.s[c];
                            iterate(self.v[c], steps, |v| vessel_b(v, s, p.alpha, p.beta, p.c))
                        }
                    };
                    self.v[c] = v;
                    self.settled_under[c] = if periodic { s_bits } else { UNSETTLED };
                }
                for j in 0..self.len() {
                    self.distribute(j);
                }
            }
        }
    }

    /// The growable leaf with the most resource (the lowest index among equals).
    pub fn richest_leaf(&self) -> Option<usize> {
        let mut best: Option<usize> = None;
        for i in 0..self.len() {
            if self.is_leaf(i) && !self.blocked[i] && best.is_none_or(|b| self.r[i] > self.r[b]) {
                best = Some(i);
            }
        }
        best
    }

    /// Leaves in index order.
    pub fn leaves(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.len()).filter(|&i| self.is_leaf(i))
    }
}

/// Stores `new` in `slot`; true when that changed its bits.
fn set(slot: &mut f64, new: f64) -> bool {
    let changed = slot.to_bits() != new.to_bits();
    *slot = new;
    changed
}

fn vessel_b(v: f64, s: f64, alpha: f64, beta: f64, c: f64) -> f64 {
    if s >= v {
        s.min((1.0 - c) * v + beta + alpha * (s - v))
    } else {
        s.max((1.0 - c) * v)
    }
}

/// `f` applied `steps` times to `v0`, stopping at a fixed point or a two-cycle (vessel law B
/// may settle with the factor 1 − c − α < 0 into a cycle one ulp wide); true when it stopped
/// so.
fn iterate(v0: f64, steps: usize, f: impl Fn(f64) -> f64) -> (f64, bool) {
    let (mut before, mut v) = (f64::NAN, v0);
    for t in 0..steps {
        let next = f(v);
        if next.to_bits() == v.to_bits() {
            return (v, true);
        }
        if next.to_bits() == before.to_bits() {
            // V(t+1) = V(t−1): V alternates between next and v from here.
            return (if (steps - t - 1) % 2 == 0 { next } else { v }, true);
        }
        (before, v) = (v, next);
    }
    (v, false)
}
