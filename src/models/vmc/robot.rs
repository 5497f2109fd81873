//! The 2-D modular robot of §3.2.1: a tilted non-branching base fixed to the ground and
//! branching modules with two extension points at fixed angles, elastic at their joints.
//!
//! The physics is quasi-static, not a rigid-body engine (Box2D in the text): the growth
//! decisions depend on the shape the structure settles into, and 28,800 growths of up to 80
//! modules must run in seconds. Each joint is a rotational spring (a module's rubber bands)
//! that bends under the moment of the weight above it, solved to equilibrium by damped
//! fixed-point iteration; the base joint yields when its moment exceeds `BASE_YIELD`, and
//! the structure then falls over about its foot until it touches the ground. An impulse is
//! a sideways shake of the whole structure (a horizontal acceleration `impulse` g) that
//! adds its moment at the base for an instant. Lengths are module lengths, masses module
//! masses, g = 1.

use super::world::Environment;
use rand::Rng;

/// Angle of each extension point of a branching module to the module's axis.
pub const BRANCH_ANGLE: f64 = 40.0 * std::f64::consts::PI / 180.0;
/// Tilt of the base to the vertical (to the right).
pub const BASE_TILT: f64 = 10.0 * std::f64::consts::PI / 180.0;
/// Joint stiffness, moment per radian (a module's weight at one length per radian).
pub const STIFFNESS: f64 = 100.0;
/// Base joint stiffness.
pub const BASE_STIFFNESS: f64 = 200.0;
/// Spread of the joints' stiffness between modules (relative standard deviation): the
/// rubber bands differ, so each evaluation of a genome differs.
pub const STIFFNESS_SPREAD: f64 = 0.1;
/// Moment at which the base gives way.
pub const BASE_YIELD: f64 = 40.0;
/// Largest bend of a joint.
pub const MAX_BEND: f64 = 1.2;
/// Closest a new module may come to another module (or a bar) without colliding.
pub const CLEARANCE: f64 = 0.3;

#[derive(Debug, Clone)]
pub struct Module {
    /// Parent module and the extension point on it (none for the base).
    pub parent: Option<(usize, u8)>,
    /// Angle to the parent's axis at rest (the base: to the vertical).
    rest: f64,
    stiffness: f64,
    bend: f64,
    /// Foot and top.
    pub p: [f64; 2],
    pub q: [f64; 2],
    /// Angle of the axis to the vertical, positive to the right.
    pub theta: f64,
    /// The module attached at each extension point.
    pub children: [Option<usize>; 2],
}

impl Module {
    /// Extension points: 1 on the base, 2 on a branching module.
    pub fn slots(&self) -> u8 {
        if self.parent.is_none() {
            1
        } else {
            2
        }
    }

    /// Direction of extension point `slot`, as an angle to the vertical.
    pub fn slot_angle(&self, slot: u8) -> f64 {
        match (self.slots(), slot) {
            (1, _) => self.theta,
            (_, 0) => self.theta - BRANCH_ANGLE,
            _ => self.theta + BRANCH_ANGLE,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Robot {
    pub modules: Vec<Module>,
    /// The base gave way (its joint is then locked where the structure came to rest).
    pub collapsed: bool,
    scratch: Scratch,
}

/// Per-joint sums of the weight above each joint, kept to save allocations.
#[derive(Debug, Clone, Default)]
struct Scratch {
    mass: Vec<f64>,
    mx: Vec<f64>,
    my: Vec<f64>,
    moment: Vec<f64>,
}

fn dir(theta: f64) -> [f64; 2] {
    [theta.sin(), theta.cos()]
}

fn stiffness(rng: &mut impl Rng, nominal: f64) -> f64 {
    let z: f64 = rng.sample(rand_distr::StandardNormal);
    nominal * (1.0 + STIFFNESS_SPREAD * z).max(0.2)
}

impl Robot {
    pub fn new(rng: &mut impl Rng) -> Robot {
        let mut r = Robot {
            modules: vec![Module {
                parent: None,
                rest: BASE_TILT,
                stiffness: stiffness(rng, BASE_STIFFNESS),
                bend: 0.0,
                p: [0.0, 0.0],
                q: [0.0, 0.0],
                theta: 0.0,
                children: [None, None],
            }],
            collapsed: false,
            scratch: Scratch::default(),
        };
        r.kinematics();
        r
    }

    /// Positions from the joint angles, parents first.
    fn kinematics(&mut self) {
        for i in 0..self.modules.len() {
            let (theta0, p) = match self.modules[i].parent {
                None => (0.0, [0.0, 0.0]),
                Some((j, _)) => (self.modules[j].theta, self.modules[j].q),
            };
            let m = &mut self.modules[i];
            m.theta = theta0 + m.rest + m.bend;
            let d = dir(m.theta);
            m.p = p;
            m.q = [p[0] + d[0], p[1] + d[1]];
        }
    }

    /// Moment at every joint of the weight above it and a sideways acceleration `shake`
    /// (clockwise positive), into `self.moment`.
    fn moments(&mut self, shake: f64) {
        let n = self.modules.len();
        let s = &mut self.scratch;
        s.mass.clear();
        s.mass.resize(n, 1.0);
        s.mx.clear();
        s.mx.resize(n, 0.0);
        s.my.clear();
        s.my.resize(n, 0.0);
        for i in (0..n).rev() {
            let m = &self.modules[i];
            s.mx[i] += 0.5 * (m.p[0] + m.q[0]);
            s.my[i] += 0.5 * (m.p[1] + m.q[1]);
            if let Some((j, _)) = m.parent {
                s.mass[j] += s.mass[i];
                s.mx[j] += s.mx[i];
                s.my[j] += s.my[i];
            }
        }
        s.moment.clear();
        s.moment.extend(
            self.modules.iter().enumerate().map(|(i, m)| {
                (s.mx[i] - s.mass[i] * m.p[0]) + shake * (s.my[i] - s.mass[i] * m.p[1])
            }),
        );
    }

    /// Moment at the base.
    fn base_moment(&mut self, shake: f64) -> f64 {
        self.moments(shake);
        self.scratch.moment[0]
    }

    /// Bends the joints until they balance the weight; the base gives way if it cannot.
    pub fn settle(&mut self) {
        if self.collapsed {
            // It lies on the ground, which holds it as it is.
            return;
        }
        // Full steps while they shrink; half steps once they stop shrinking (a structure
        // near buckling swings past its balance).
        let (mut gain, mut last) = (1.0, f64::MAX);
        for _ in 0..100 {
            self.moments(0.0);
            let mut largest = 0.0f64;
            for (m, moment) in self.modules.iter_mut().zip(&self.scratch.moment) {
                let target = (moment / m.stiffness).clamp(-MAX_BEND, MAX_BEND);
                let change = gain * (target - m.bend);
                m.bend += change;
                largest = largest.max(change.abs());
            }
            self.kinematics();
            if largest < 1e-7 {
                break;
            }
            if largest > 0.5 * last {
                gain = 0.5;
            }
            last = largest;
        }
        let base = self.base_moment(0.0);
        if base.abs() > BASE_YIELD {
            self.fall(base.signum());
        }
    }

    /// A sideways shake of `g` (signed); the base gives way if the moment exceeds its yield.
    pub fn impulse(&mut self, g: f64) {
        if self.collapsed {
            return;
        }
        let base = self.base_moment(g);
        if base.abs() > BASE_YIELD {
            self.fall(base.signum());
        }
    }

    /// Turns the structure about its foot (clockwise when `side` > 0) until a point of it
    /// touches the ground, and locks the base there.
    fn fall(&mut self, side: f64) {
        let mut turn = std::f64::consts::PI;
        for m in &self.modules {
            for [x, y] in [m.p, m.q] {
                if x.hypot(y) < 1e-9 {
                    continue;
                }
                let a = y.atan2(x).clamp(0.0, std::f64::consts::PI);
                turn = turn.min(if side > 0.0 {
                    a
                } else {
                    std::f64::consts::PI - a
                });
            }
        }
        self.modules[0].bend += side * turn;
        self.collapsed = true;
        self.kinematics();
    }

    /// Whether a module at `slot` of module `i` would fit: it must stay above the ground and
    /// `CLEARANCE` from every other module and bar (its parent and siblings share its foot).
    pub fn fits(&self, i: usize, slot: u8, env: Environment) -> bool {
        let a = self.modules[i].q;
        let d = dir(self.modules[i].slot_angle(slot));
        let b = [a[0] + d[0], a[1] + d[1]];
        if b[1] < 0.5 * CLEARANCE {
            return false;
        }
        let (lo, hi) = (
            [a[0].min(b[0]) - CLEARANCE, a[1].min(b[1]) - CLEARANCE],
            [a[0].max(b[0]) + CLEARANCE, a[1].max(b[1]) + CLEARANCE],
        );
        let near_module = self.modules.iter().enumerate().any(|(j, m)| {
            let apart = m.p[0].max(m.q[0]) < lo[0]
                || m.p[0].min(m.q[0]) > hi[0]
                || m.p[1].max(m.q[1]) < lo[1]
                || m.p[1].min(m.q[1]) > hi[1];
            !apart
                && j != i
                && m.parent.map(|(p, _)| p) != Some(i)
                && segment_distance(a, b, m.p, m.q) < CLEARANCE
        });
        let near_bar = env
            .obstacles()
            .iter()
            .any(|bar| segment_distance(a, b, [bar.x0, bar.y], [bar.x1, bar.y]) < 0.5 * CLEARANCE);
        !near_module && !near_bar
    }

    /// Attaches a branching module at `slot` of module `i`; returns its index.
    pub fn attach(&mut self, i: usize, slot: u8, rng: &mut impl Rng) -> usize {
        let rest = self.modules[i].slot_angle(slot) - self.modules[i].theta;
        let k = self.modules.len();
        self.modules.push(Module {
            parent: Some((i, slot)),
            rest,
            stiffness: stiffness(rng, STIFFNESS),
            bend: 0.0,
            p: [0.0; 2],
            q: [0.0; 2],
            theta: 0.0,
            children: [None, None],
        });
        self.modules[i].children[slot as usize] = Some(k);
        self.kinematics();
        k
    }

    /// Where the sensor of extension point `slot` of module `i` sits (a quarter length out).
    pub fn slot_point(&self, i: usize, slot: u8) -> [f64; 2] {
        let q = self.modules[i].q;
        let d = dir(self.modules[i].slot_angle(slot));
        [q[0] + 0.25 * d[0], q[1] + 0.25 * d[1]]
    }

    /// The accelerometer of extension point `slot`: its angle to gravity, 0 (pointing down)
    /// to 1 (pointing up).
    pub fn slot_acc(&self, i: usize, slot: u8) -> f64 {
        let a = self.modules[i].slot_angle(slot);
        let wrapped = (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        1.0 - wrapped.abs() / std::f64::consts::PI
    }

    /// Height of the highest point of any module.
    pub fn height(&self) -> f64 {
        self.modules
            .iter()
            .map(|m| m.p[1].max(m.q[1]))
            .fold(0.0, f64::max)
    }

    /// Branching modules with both extension points free.
    pub fn childless(&self) -> usize {
        self.modules
            .iter()
            .skip(1)
            .filter(|m| m.children.iter().all(Option::is_none))
            .count()
    }
}

/// Distance from point `p` to segment ab.
pub fn point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * ab[0]).hypot(p[1] - a[1] - t * ab[1])
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Distance between segments ab and cd (0 when they cross).
pub fn segment_distance(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> f64 {
    let (d1, d2) = (cross(a, b, c), cross(a, b, d));
    let (d3, d4) = (cross(c, d, a), cross(c, d, b));
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return 0.0;
    }
    point_segment(a, c, d)
        .min(point_segment(b, c, d))
        .min(point_segment(c, a, b))
        .min(point_segment(d, a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn segments_that_cross_touch_or_stand_apart() {
        assert_eq!(
            segment_distance([0.0, 0.0], [2.0, 2.0], [0.0, 2.0], [2.0, 0.0]),
            0.0
        );
        let d = segment_distance([0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [2.0, 3.0]);
        assert!((d - 2f64.sqrt()).abs() < 1e-12);
        let d = segment_distance([0.0, 0.0], [4.0, 0.0], [1.0, 0.5], [3.0, 0.5]);
        assert!((d - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_bent_joint_balances_the_weight_above_it() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut r = Robot::new(&mut rng);
        let a = r.attach(0, 0, &mut rng);
        let b = r.attach(a, 1, &mut rng);
        r.settle();
        r.moments(0.0);
        for (i, m) in r.modules.iter().enumerate() {
            assert!(
                (m.bend * m.stiffness - r.scratch.moment[i]).abs() < 1e-4,
                "joint {i}"
            );
        }
        // The right-leaning arm bends further right.
        assert!(r.modules[b].bend > 0.0 && r.modules[0].bend > 0.0);
        assert!(!r.collapsed);
    }

    #[test]
    fn a_long_arm_tips_the_structure_over_onto_the_ground() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let mut r = Robot::new(&mut rng);
        let mut at = r.attach(0, 0, &mut rng);
        for _ in 0..8 {
            at = r.attach(at, 1, &mut rng);
            at = r.attach(at, 0, &mut rng);
        }
        r.settle();
        assert!(r.collapsed);
        let lowest = r
            .modules
            .iter()
            .map(|m| m.p[1].min(m.q[1]))
            .fold(f64::MAX, f64::min);
        assert!(lowest.abs() < 1e-6 || lowest < 0.0, "lowest {lowest}");
    }

    #[test]
    fn the_accelerometer_reads_up_as_one_and_down_as_zero() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let r = Robot::new(&mut rng);
        let acc = r.slot_acc(0, 0);
        assert!((acc - (1.0 - BASE_TILT / std::f64::consts::PI)).abs() < 1e-12);
    }
}
