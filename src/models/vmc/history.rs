//! Recorded growth: which leaf grew when, with the readings at every leaf and junction at
//! that moment (one [`GrowthEvent`] per choice: a line of a history log, the rows of one
//! event in `growth_events`); the checks a history must pass ([`HistoryCheck`]); and its
//! replay through the VMC ([`Replay`]), which says how well the controller's resources
//! predict the observed choices.
//!
//! A structure's nodes are numbered by the history. Its first event gives the whole tree
//! (one root, every other node with its parent); each later event repeats every node and
//! adds, as children of the leaf that grew at the event before, the nodes that growth made.
//! Children of a node are taken in the order of their numbers.

use super::controller::{Controller, Reading};
use super::params::{Params, Settings};
use super::simulate::Grown;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};

/// One node at one event: its parent (none for the root) and its readings (the
/// accelerometer at leaves only: 0 pointing down, 1 up).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeRecord {
    pub node: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acc: Option<f64>,
    pub light: f64,
}

/// What became of the chosen leaf.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GrowthOutcome {
    /// A module was attached there.
    Grew,
    /// An obstacle was in the way; the leaf never grows from then on.
    Blocked,
}

impl GrowthOutcome {
    pub fn name(self) -> &'static str {
        match self {
            GrowthOutcome::Grew => "grew",
            GrowthOutcome::Blocked => "blocked",
        }
    }

    pub fn parse(s: &str) -> Option<GrowthOutcome> {
        match s {
            "grew" => Some(GrowthOutcome::Grew),
            "blocked" => Some(GrowthOutcome::Blocked),
            _ => None,
        }
    }
}

/// One choice of a leaf to grow, with the structure as it was then.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrowthEvent {
    pub structure: String,
    /// 0, 1, 2, ... in the order of the choices.
    pub event: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ts_ns: Option<i64>,
    /// Controller steps since the start (a simulated history's clock).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<i64>,
    /// The leaf chosen.
    pub leaf: u32,
    pub outcome: GrowthOutcome,
    pub nodes: Vec<NodeRecord>,
}

/// Why a history cannot be replayed: the event and what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("structure {structure}, event {event}: {message}")]
pub struct HistoryError {
    pub structure: String,
    pub event: u32,
    pub message: String,
}

/// The events of a simulated growth, as a history of `structure`.
pub fn events_of(structure: &str, grown: &Grown) -> Vec<GrowthEvent> {
    let c = &grown.controller;
    grown
        .events
        .iter()
        .enumerate()
        .map(|(k, e)| {
            let n = e.readings.len();
            let is_leaf = |i: usize| c.children(i).start >= n || c.is_leaf(i);
            GrowthEvent {
                structure: structure.to_string(),
                event: k as u32,
                ts_ns: None,
                step: Some(e.step as i64),
                leaf: e.leaf as u32,
                outcome: if e.grew {
                    GrowthOutcome::Grew
                } else {
                    GrowthOutcome::Blocked
                },
                nodes: (0..n)
                    .map(|i| NodeRecord {
                        node: i as u32,
                        parent: c.parent(i).map(|p| p as u32),
                        acc: is_leaf(i).then_some(e.readings[i].acc),
                        light: e.readings[i].light,
                    })
                    .collect(),
            }
        })
        .collect()
}

/// The checks of one structure's events, one event at a time (its memory is the tree's, not
/// the history's).
#[derive(Debug, Default)]
pub struct HistoryCheck {
    structure: String,
    next: u32,
    /// Parent of every node of the last event.
    parent: HashMap<u32, Option<u32>>,
    /// The leaf that grew at the last event.
    grew: Option<u32>,
    blocked: HashSet<u32>,
}

impl HistoryCheck {
    /// Checks the next event; on success returns which of its nodes are leaves.
    pub fn push(&mut self, e: &GrowthEvent) -> Result<HashSet<u32>, HistoryError> {
        let fail = |message: String| HistoryError {
            structure: e.structure.clone(),
            event: e.event,
            message,
        };
        if self.next == 0 {
            self.structure = e.structure.clone();
        } else if e.structure != self.structure {
            return Err(fail(format!(
                "belongs to {}, not {}",
                e.structure, self.structure
            )));
        }
        if e.event != self.next {
            return Err(fail(match self.next {
                0 => "a history starts at event 0".to_string(),
                n => format!("follows event {} (events go 0, 1, 2, ...)", n - 1),
            }));
        }
        let mut parent: HashMap<u32, Option<u32>> = HashMap::with_capacity(e.nodes.len());
        for n in &e.nodes {
            if parent.insert(n.node, n.parent).is_some() {
                return Err(fail(format!("node {} is listed twice", n.node)));
            }
            if !(n.light.is_finite() && n.acc.is_none_or(f64::is_finite)) {
                return Err(fail(format!(
                    "node {} has a reading that is not a number",
                    n.node
                )));
            }
        }
        let roots = e.nodes.iter().filter(|n| n.parent.is_none()).count();
        if roots != 1 {
            return Err(fail(format!(
                "{roots} nodes without a parent; a tree has one root"
            )));
        }
        for n in &e.nodes {
            if let Some(p) = n.parent {
                if !parent.contains_key(&p) {
                    return Err(fail(format!(
                        "node {}: its parent {p} does not exist",
                        n.node
                    )));
                }
            }
        }
        if self.next == 0 {
            // The first tree must hang together: every node reaches the root.
            for n in &e.nodes {
                let (mut at, mut hops) = (n.node, 0);
                while let Some(Some(p)) = parent.get(&at) {
                    (at, hops) = (*p, hops + 1);
                    if hops > e.nodes.len() {
                        return Err(fail(format!("node {} is on a cycle", n.node)));
                    }
                }
            }
        } else {
            for (node, p) in &self.parent {
                match parent.get(node) {
                    None => {
                        return Err(fail(format!("node {node} of the event before is missing")))
                    }
                    Some(q) if q != p => {
                        return Err(fail(format!("node {node} changed its parent")))
                    }
                    _ => {}
                }
            }
            let mut new = 0;
            for n in &e.nodes {
                if !self.parent.contains_key(&n.node) {
                    if n.parent != self.grew || self.grew.is_none() {
                        return Err(fail(format!(
                            "node {} is new, but its parent is not the leaf that grew at event {}",
                            n.node,
                            self.next - 1
                        )));
                    }
                    new += 1;
                }
            }
            if let (Some(g), 0) = (self.grew, new) {
                return Err(fail(format!(
                    "leaf {g} grew at event {} but has no new nodes",
                    self.next - 1
                )));
            }
        }
        let inner: HashSet<u32> = e.nodes.iter().filter_map(|n| n.parent).collect();
        let leaves: HashSet<u32> = parent
            .keys()
            .filter(|n| !inner.contains(n))
            .copied()
            .collect();
        if !parent.contains_key(&e.leaf) {
            return Err(fail(format!("leaf {} does not exist", e.leaf)));
        }
        if !leaves.contains(&e.leaf) {
            return Err(fail(format!("node {} is not a leaf", e.leaf)));
        }
        if self.blocked.contains(&e.leaf) {
            return Err(fail(format!("leaf {} was blocked before", e.leaf)));
        }
        if let Some(n) = e
            .nodes
            .iter()
            .find(|n| leaves.contains(&n.node) && n.acc.is_none())
        {
            return Err(fail(format!(
                "leaf {} has no accelerometer reading (acc)",
                n.node
            )));
        }
        match e.outcome {
            GrowthOutcome::Grew => self.grew = Some(e.leaf),
            GrowthOutcome::Blocked => {
                self.blocked.insert(e.leaf);
                self.grew = None;
            }
        }
        self.parent = parent;
        self.next += 1;
        Ok(leaves)
    }
}

/// One event made ready for the controller.
#[derive(Debug, Clone)]
struct Step {
    event: u32,
    /// The growth of the event before: its leaf and how many children it made.
    grow: Option<(usize, u8)>,
    /// In controller order.
    readings: Vec<Reading>,
    chosen: usize,
    outcome: GrowthOutcome,
}

/// A checked history, made ready to replay under any parameters.
#[derive(Debug, Clone)]
pub struct Replay {
    pub structure: String,
    /// The first tree: (node, children) grown in this order from a root alone.
    first: Vec<(usize, u8)>,
    steps: Vec<Step>,
    /// The history's number of each controller node.
    ids: Vec<u32>,
}

/// One replayed choice: the growable leaves' resources, the observed one and the predicted
/// one (the richest, the first among equals).
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    pub event: u32,
    pub resources: Vec<f64>,
    pub observed: usize,
    pub predicted: usize,
    /// History numbers of the two leaves.
    pub observed_leaf: u32,
    pub predicted_leaf: u32,
}

impl Choice {
    /// Log-probability of the observed leaf under a softmax at `temperature` of the
    /// resources relative to their mean: a structure's resources shrink as it grows (the root
    /// injects the same amount for ever more leaves), and relative to their mean one
    /// temperature serves its first events and its last.
    pub fn log_likelihood(&self, temperature: f64) -> f64 {
        let mean = self.resources.iter().sum::<f64>() / self.resources.len() as f64;
        let scale = if mean > 0.0 {
            mean * temperature
        } else {
            temperature
        };
        let max = self
            .resources
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = self
            .resources
            .iter()
            .map(|r| ((r - max) / scale).exp())
            .sum();
        (self.resources[self.observed] - max) / scale - sum.ln()
    }
}

impl Replay {
    /// Checks `events` (one structure's, in order) and makes them ready.
    pub fn new(events: &[GrowthEvent]) -> Result<Replay, HistoryError> {
        let mut check = HistoryCheck::default();
        let mut index: HashMap<u32, usize> = HashMap::new();
        let mut ids: Vec<u32> = vec![];
        let mut tree = Controller::root(Params::HAND_SET, Settings::default());
        let mut first = vec![];
        let mut steps = Vec::with_capacity(events.len());
        let mut grew: Option<u32> = None;
        for e in events {
            check.push(e)?;
            let mut children: BTreeMap<Option<u32>, Vec<u32>> = BTreeMap::new();
            for n in e.nodes.iter().filter(|n| !index.contains_key(&n.node)) {
                children.entry(n.parent).or_default().push(n.node);
            }
            let mut grow = None;
            if index.is_empty() {
                let root = children[&None][0];
                index.insert(root, 0);
                ids.push(root);
                // Breadth first from the root: every parent gets its children together.
                let mut queue = std::collections::VecDeque::from([root]);
                while let Some(p) = queue.pop_front() {
                    let Some(kids) = children.get_mut(&Some(p)) else {
                        continue;
                    };
                    kids.sort_unstable();
                    let at = tree.grow(index[&p], kids.len() as u8);
                    first.push((index[&p], kids.len() as u8));
                    for (k, &kid) in kids.iter().enumerate() {
                        index.insert(kid, at + k);
                        ids.push(kid);
                        queue.push_back(kid);
                    }
                }
            } else if let Some(g) = grew {
                let mut kids = children.remove(&Some(g)).unwrap_or_default();
                kids.sort_unstable();
                let at = tree.grow(index[&g], kids.len() as u8);
                grow = Some((index[&g], kids.len() as u8));
                for (k, &kid) in kids.iter().enumerate() {
                    index.insert(kid, at + k);
                    ids.push(kid);
                }
            }
            let mut readings = vec![Reading::default(); ids.len()];
            for n in &e.nodes {
                readings[index[&n.node]] = Reading {
                    acc: n.acc.unwrap_or(0.0),
                    light: n.light,
                };
            }
            steps.push(Step {
                event: e.event,
                grow,
                readings,
                chosen: index[&e.leaf],
                outcome: e.outcome,
            });
            grew = (e.outcome == GrowthOutcome::Grew).then_some(e.leaf);
        }
        Ok(Replay {
            structure: events
                .first()
                .map(|e| e.structure.clone())
                .unwrap_or_default(),
            first,
            steps,
            ids,
        })
    }

    pub fn events(&self) -> usize {
        self.steps.len()
    }

    /// Replays the history under `params`: the controller runs `steps_per_module` steps
    /// before each choice, under that event's readings, as it does while growing.
    pub fn replay(
        &self,
        params: Params,
        settings: Settings,
        steps_per_module: usize,
    ) -> Vec<Choice> {
        let mut c = Controller::root(params, settings);
        for &(node, n) in &self.first {
            c.grow(node, n);
        }
        self.steps
            .iter()
            .map(|s| {
                if let Some((node, n)) = s.grow {
                    c.grow(node, n);
                }
                c.reading.copy_from_slice(&s.readings);
                c.advance(steps_per_module);
                let growable: Vec<usize> = c.leaves().filter(|&i| !c.blocked[i]).collect();
                let predicted = c
                    .richest_leaf()
                    .expect("a checked event has a growable leaf");
                let choice = Choice {
                    event: s.event,
                    resources: growable.iter().map(|&i| c.r[i]).collect(),
                    observed: growable
                        .iter()
                        .position(|&i| i == s.chosen)
                        .expect("a checked event chooses a growable leaf"),
                    predicted: growable
                        .iter()
                        .position(|&i| i == predicted)
                        .expect("the richest leaf is growable"),
                    observed_leaf: self.ids[s.chosen],
                    predicted_leaf: self.ids[predicted],
                };
                if s.outcome == GrowthOutcome::Blocked {
                    c.blocked[s.chosen] = true;
                }
                choice
            })
            .collect()
    }
}
