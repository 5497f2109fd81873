//! A planar inextensible discrete elastic rod: straight segments joined by rotational springs,
//! clamped at its base, under dead loads (point forces at nodes, and its own weight).
//!
//! Equilibrium by shooting: the loads are dead, so the internal force beyond every node is
//! known before the shape is; given the clamp moment `M₀` the shape follows node by node
//! (each spring turns by its moment over its stiffness, the moment drops by the lever of the
//! internal force), and the one unknown `M₀` is the root of "no moment at the free tip". That
//! is exact for the discrete rod, costs O(nodes) per trial, and handles any bend; where
//! several equilibria exist the one of least energy is taken.

/// A point in the plane, mm.
pub type Xy = (f64, f64);

fn cross(a: Xy, b: Xy) -> f64 {
    a.0 * b.1 - a.1 * b.0
}

/// The rod's rest geometry and stiffness.
#[derive(Debug, Clone, PartialEq)]
pub struct Rod {
    /// The clamped base.
    pub base_mm: Xy,
    /// Length of each segment.
    pub length_mm: Vec<f64>,
    /// Absolute angle of each segment at rest (the first one's is the clamp's tangent).
    pub rest_rad: Vec<f64>,
    /// Bending stiffness of each segment.
    pub ei_n_mm2: Vec<f64>,
    /// Weight of each segment (acting along `gravity`), 0 without self-weight.
    pub weight_n: Vec<f64>,
    /// Unit direction of gravity.
    pub gravity: Xy,
}

/// A dead force at a node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointLoad {
    pub node: usize,
    pub force_n: Xy,
}

/// An equilibrium shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    /// Node positions, base first (segments + 1 of them).
    pub nodes_mm: Vec<Xy>,
    /// Absolute angle of each segment.
    pub angle_rad: Vec<f64>,
    /// The clamp's moment, N·mm.
    pub clamp_moment_n_mm: f64,
    /// Elastic energy minus the loads' work, N·mm.
    pub energy_n_mm: f64,
}

/// No equilibrium was found (the loads are beyond what the search covers).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("no equilibrium found for the rod under this load")]
pub struct NoEquilibrium;

/// Trials of the clamp moment over its possible range before refining sign changes.
const SCAN: usize = 96;

impl Rod {
    /// A rod through `nodes` (base first) at rest, with one stiffness and no weight.
    pub fn through(nodes: &[Xy], ei_n_mm2: f64) -> Rod {
        let seg: Vec<(f64, f64)> = nodes
            .windows(2)
            .map(|w| {
                let (dx, dy) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
                ((dx * dx + dy * dy).sqrt(), dy.atan2(dx))
            })
            .collect();
        // Unwrapped, so a rest shape that turns past ±π stays continuous.
        let mut rest: Vec<f64> = Vec::with_capacity(seg.len());
        for &(_, a) in &seg {
            let a = match rest.last() {
                Some(&prev) => prev + wrap(a - prev),
                None => a,
            };
            rest.push(a);
        }
        Rod {
            base_mm: nodes[0],
            length_mm: seg.iter().map(|s| s.0).collect(),
            rest_rad: rest,
            ei_n_mm2: vec![ei_n_mm2; seg.len()],
            weight_n: vec![0.0; seg.len()],
            gravity: (0.0, 1.0),
        }
    }

    pub fn segments(&self) -> usize {
        self.length_mm.len()
    }

    /// Node positions of the rest shape, base first.
    pub fn rest_nodes_mm(&self) -> Vec<Xy> {
        let mut p = self.base_mm;
        let mut out = vec![p];
        for (h, a) in self.length_mm.iter().zip(&self.rest_rad) {
            p = (p.0 + h * a.cos(), p.1 + h * a.sin());
            out.push(p);
        }
        out
    }

    /// Arc length of each node from the base.
    pub fn arc_mm(&self) -> Vec<f64> {
        let mut s = vec![0.0];
        for h in &self.length_mm {
            s.push(s.last().expect("starts with 0") + h);
        }
        s
    }

    /// Stiffness of the spring at node i, N·mm/rad: the clamp holds half the first segment,
    /// an inner node the halves of its two segments in series.
    fn spring(&self, i: usize) -> f64 {
        let half = |j: usize| 0.5 * self.length_mm[j] / self.ei_n_mm2[j];
        if i == 0 {
            1.0 / half(0)
        } else {
            1.0 / (half(i - 1) + half(i))
        }
    }

    /// The shape `loads` hold the rod in: of all equilibria, the one of least energy.
    pub fn solve(&self, loads: &[PointLoad]) -> Result<Shape, NoEquilibrium> {
        let p = self.prepare(loads)?;
        let tip = |m0: f64| self.tip_moment(m0, &p.g, &p.springs);
        if p.bound == 0.0 {
            return Ok(self.shape(0.0, &p));
        }
        let mut roots = vec![];
        let (lo, hi) = (-1.001 * p.bound, 1.001 * p.bound);
        let mut prev = (lo, tip(lo));
        for k in 1..=SCAN {
            let m = lo + (hi - lo) * k as f64 / SCAN as f64;
            let cur = (m, tip(m));
            if cur.1 == 0.0 {
                roots.push(cur.0);
            } else if prev.1 * cur.1 < 0.0 {
                roots.push(refine(&tip, prev, cur));
            }
            prev = cur;
        }
        roots
            .into_iter()
            .map(|m0| self.shape(m0, &p))
            .min_by(|a, b| a.energy_n_mm.total_cmp(&b.energy_n_mm))
            .ok_or(NoEquilibrium)
    }

    /// The equilibrium whose clamp moment is nearest `guess` (continuation: a fit moving its
    /// parameters a little stays on the branch it was on).
    pub fn solve_near(&self, loads: &[PointLoad], guess: f64) -> Result<Shape, NoEquilibrium> {
        let p = self.prepare(loads)?;
        let tip = |m0: f64| self.tip_moment(m0, &p.g, &p.springs);
        if p.bound == 0.0 {
            return Ok(self.shape(0.0, &p));
        }
        let step = 2.0 * p.bound / SCAN as f64;
        let at = (guess, tip(guess));
        if at.1 == 0.0 {
            return Ok(self.shape(guess, &p));
        }
        // Widen a bracket both ways from the guess until the tip moment changes sign.
        for k in 1..=SCAN {
            let w = step * (k as f64).powi(2) / 8.0;
            for x in [guess - w, guess + w] {
                let fx = tip(x);
                if fx * at.1 <= 0.0 {
                    let m0 = refine(&tip, at, (x, fx));
                    return Ok(self.shape(m0, &p));
                }
            }
            if w > 2.0 * p.bound {
                break;
            }
        }
        self.solve(loads)
    }

    fn prepare(&self, loads: &[PointLoad]) -> Result<Prepared, NoEquilibrium> {
        let n = self.segments();
        if n == 0 {
            return Err(NoEquilibrium);
        }
        // g[i]: the internal force over segment i for the moment's drop along it (loads at
        // nodes beyond it, weights of segments beyond it, half its own weight).
        let mut node_force = vec![(0.0, 0.0); n + 1];
        for l in loads {
            let f = &mut node_force[l.node.min(n)];
            (f.0, f.1) = (f.0 + l.force_n.0, f.1 + l.force_n.1);
        }
        let mut g = vec![(0.0, 0.0); n];
        let mut beyond = node_force[n];
        for i in (0..n).rev() {
            let w = (
                self.gravity.0 * self.weight_n[i],
                self.gravity.1 * self.weight_n[i],
            );
            g[i] = (beyond.0 + 0.5 * w.0, beyond.1 + 0.5 * w.1);
            beyond = (
                beyond.0 + w.0 + node_force[i].0,
                beyond.1 + w.1 + node_force[i].1,
            );
        }
        // M₀ = Σ hᵢ tᵢ × gᵢ, so |M₀| ≤ Σ hᵢ |gᵢ|.
        let bound: f64 = (0..n)
            .map(|i| g[i].0.hypot(g[i].1) * self.length_mm[i])
            .sum();
        let springs: Vec<f64> = (0..n).map(|i| self.spring(i)).collect();
        Ok(Prepared {
            g,
            springs,
            node_force,
            bound,
        })
    }

    /// The rod whose equilibrium under `loads` (and its weight) is this rod's rest shape: the
    /// moments the loads put on that shape are known from it, and each spring's rest turn is
    /// its turn there less what its moment turns it. A reference shape recorded under
    /// self-weight is relieved so, or the weight would be counted twice.
    pub fn relieved(&self, loads: &[PointLoad]) -> Result<Rod, NoEquilibrium> {
        let p = self.prepare(loads)?;
        let n = self.segments();
        // Moments at the nodes, back from the free tip: M_i = M_{i+1} + h_i t_i × g_i.
        let mut m = vec![0.0; n + 1];
        for i in (0..n).rev() {
            let t = (self.rest_rad[i].cos(), self.rest_rad[i].sin());
            m[i] = m[i + 1] + self.length_mm[i] * cross(t, p.g[i]);
        }
        let mut rod = self.clone();
        for i in 0..n {
            let turn = if i == 0 {
                0.0
            } else {
                self.rest_rad[i] - self.rest_rad[i - 1]
            };
            let previous = if i == 0 { 0.0 } else { rod.rest_rad[i - 1] };
            let base = if i == 0 {
                self.rest_rad[0]
            } else {
                previous + turn
            };
            rod.rest_rad[i] = base - m[i] / p.springs[i];
        }
        Ok(rod)
    }

    /// The moment left at the free tip when the clamp holds `m0`.
    fn tip_moment(&self, m0: f64, g: &[Xy], springs: &[f64]) -> f64 {
        let mut m = m0;
        let mut phi = self.rest_rad[0];
        for i in 0..self.segments() {
            let turn_rest = if i == 0 {
                0.0
            } else {
                self.rest_rad[i] - self.rest_rad[i - 1]
            };
            phi += turn_rest + m / springs[i];
            let t = (phi.cos(), phi.sin());
            m -= self.length_mm[i] * cross(t, g[i]);
        }
        m
    }

    fn shape(&self, m0: f64, p: &Prepared) -> Shape {
        let (g, springs, node_force) = (&p.g, &p.springs, &p.node_force);
        let n = self.segments();
        let mut nodes = Vec::with_capacity(n + 1);
        let mut angle = Vec::with_capacity(n);
        let mut p = self.base_mm;
        nodes.push(p);
        let (mut m, mut phi, mut elastic) = (m0, self.rest_rad[0], 0.0);
        for i in 0..n {
            let turn_rest = if i == 0 {
                0.0
            } else {
                self.rest_rad[i] - self.rest_rad[i - 1]
            };
            phi += turn_rest + m / springs[i];
            elastic += 0.5 * m * m / springs[i];
            let t = (phi.cos(), phi.sin());
            m -= self.length_mm[i] * cross(t, g[i]);
            p = (p.0 + self.length_mm[i] * t.0, p.1 + self.length_mm[i] * t.1);
            nodes.push(p);
            angle.push(phi);
        }
        let mut work = 0.0;
        for (q, f) in nodes.iter().zip(node_force) {
            work += q.0 * f.0 + q.1 * f.1;
        }
        for i in 0..n {
            let c = (
                0.5 * (nodes[i].0 + nodes[i + 1].0),
                0.5 * (nodes[i].1 + nodes[i + 1].1),
            );
            work += self.weight_n[i] * (c.0 * self.gravity.0 + c.1 * self.gravity.1);
        }
        Shape {
            nodes_mm: nodes,
            angle_rad: angle,
            clamp_moment_n_mm: m0,
            energy_n_mm: elastic - work,
        }
    }
}

/// What every trial of one load shares.
struct Prepared {
    g: Vec<Xy>,
    springs: Vec<f64>,
    node_force: Vec<Xy>,
    bound: f64,
}

/// An angle in (−π, π].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    a - t * ((a + std::f64::consts::PI) / t).floor()
}

/// A root of `f` between two trials of opposite sign (the Illinois variant of regula falsi:
/// the bracket shrinks from both sides), to the precision of f64.
fn refine(f: &impl Fn(f64) -> f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let ((mut x0, mut f0), (mut x1, mut f1)) = (a, b);
    for _ in 0..200 {
        let x = x1 - f1 * (x1 - x0) / (f1 - f0);
        let x = if x.is_finite() && x > x0.min(x1) && x < x0.max(x1) {
            x
        } else {
            0.5 * (x0 + x1)
        };
        let fx = f(x);
        if fx == 0.0 {
            return x;
        }
        if fx * f1 < 0.0 {
            (x0, f0) = (x1, f1);
        } else {
            f0 *= 0.5;
        }
        (x1, f1) = (x, fx);
        if (x1 - x0).abs() <= 2.0 * f64::EPSILON * x1.abs().max(f64::MIN_POSITIVE) {
            break;
        }
    }
    x1
}

#[cfg(test)]
#[path = "rod_tests.rs"]
mod tests;
