//! The dots of a frame as the braid's polyline. Greedy nearest-neighbour ordering (the
//! reference document's method) fails where the braid folds back with its arms closer than
//! the dot spacing, or where a dot is missing; here the path is found by a beam search that
//! scores length, bending and jumps: a fold is one long bend, a zigzag between the arms many
//! sharp ones, and a gap left by a missing dot costs a jump but is not refused.

/// Which end of the braid the polyline starts at: the dot furthest in that direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Start {
    #[default]
    Top,
    Bottom,
    Left,
    Right,
}

/// A `--start` / `start =` that names no end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("start '{0}' is not one of top, bottom, left, right")]
pub struct UnknownStart(pub String);

impl std::str::FromStr for Start {
    type Err = UnknownStart;
    fn from_str(s: &str) -> Result<Self, UnknownStart> {
        match s {
            "top" => Ok(Start::Top),
            "bottom" => Ok(Start::Bottom),
            "left" => Ok(Start::Left),
            "right" => Ok(Start::Right),
            _ => Err(UnknownStart(s.to_string())),
        }
    }
}

/// Weight of bending: a step turning by θ costs its length plus BEND (1 − cos θ) dot spacings.
/// The bend's cost does not depend on the step's length, so a path costs the same in both
/// directions: weighting it by the step after the bend made a fold's short step at its turn
/// a saving that could outweigh a whole extra bend, and a hairpin with both ends at the top
/// was walked from the first dot across to the other arm's end and back (0, 19, 18, …, 1).
const BEND: f64 = 1.5;
/// Steps longer than this many dot spacings are jumps (a missing dot), costed double.
const JUMP_SPACINGS: f64 = 1.8;
/// Paths kept at each step of the search.
const BEAM: usize = 48;
/// Candidates tried from each path end: its nearest unvisited dots.
const CANDIDATES: usize = 6;

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// The median distance from a dot to its nearest neighbour (the dot spacing).
pub fn spacing(points: &[(f64, f64)]) -> f64 {
    let mut nn: Vec<f64> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            points
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, &q)| dist(p, q))
                .fold(f64::INFINITY, f64::min)
        })
        .filter(|d| d.is_finite())
        .collect();
    nn.sort_by(f64::total_cmp);
    nn.get(nn.len() / 2).copied().unwrap_or(1.0)
}

#[derive(Clone)]
struct Path {
    order: Vec<usize>,
    visited: Vec<bool>,
    cost: f64,
}

/// Indices of `points` along the polyline from the `start` end.
pub fn order(points: &[(f64, f64)], start: Start) -> Vec<usize> {
    let n = points.len();
    if n == 0 {
        return vec![];
    }
    let key = |p: (f64, f64)| match start {
        Start::Top => p.1,
        Start::Bottom => -p.1,
        Start::Left => p.0,
        Start::Right => -p.0,
    };
    let first = (0..n)
        .min_by(|&a, &b| key(points[a]).total_cmp(&key(points[b])))
        .expect("not empty");
    let s = spacing(points);
    let mut visited = vec![false; n];
    visited[first] = true;
    let mut beam = vec![Path {
        order: vec![first],
        visited,
        cost: 0.0,
    }];
    for _ in 1..n {
        let mut next: Vec<Path> = Vec::with_capacity(beam.len() * CANDIDATES);
        for path in &beam {
            let last = *path.order.last().expect("a path has a start");
            let p = points[last];
            let heading = (path.order.len() >= 2).then(|| {
                let q = points[path.order[path.order.len() - 2]];
                let d = dist(q, p).max(1e-9);
                ((p.0 - q.0) / d, (p.1 - q.1) / d)
            });
            let mut near: Vec<(f64, usize)> = (0..n)
                .filter(|&j| !path.visited[j])
                .map(|j| (dist(p, points[j]), j))
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            for &(d, j) in near.iter().take(CANDIDATES) {
                let q = points[j];
                let bend = heading.map_or(0.0, |h| {
                    let cos = (h.0 * (q.0 - p.0) + h.1 * (q.1 - p.1)) / d.max(1e-9);
                    1.0 - cos
                });
                let jump = if d > JUMP_SPACINGS * s { 2.0 } else { 1.0 };
                let mut np = path.clone();
                np.order.push(j);
                np.visited[j] = true;
                np.cost += d * jump + BEND * s * bend;
                next.push(np);
            }
        }
        next.sort_by(|a, b| a.cost.total_cmp(&b.cost));
        // Paths ending at the same dot having visited the same dots: keep the cheapest.
        let mut kept: Vec<Path> = Vec::with_capacity(BEAM);
        for p in next {
            let dup = kept.iter().any(|k| {
                k.order.last() == p.order.last()
                    && k.order.get(k.order.len().wrapping_sub(2))
                        == p.order.get(p.order.len().wrapping_sub(2))
                    && k.visited == p.visited
            });
            if !dup {
                kept.push(p);
                if kept.len() == BEAM {
                    break;
                }
            }
        }
        beam = kept;
    }
    beam.into_iter().next().map(|p| p.order).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hairpin: down one arm, round, up the other, the arms closer than the dot spacing.
    fn hairpin(per_arm: usize, spacing: f64, gap: f64) -> Vec<(f64, f64)> {
        let mut pts = vec![];
        for i in 0..per_arm {
            pts.push((100.0, 50.0 + i as f64 * spacing));
        }
        let bottom = 50.0 + (per_arm - 1) as f64 * spacing;
        pts.push((100.0 + gap / 2.0, bottom + spacing * 0.8));
        for i in 0..per_arm {
            pts.push((100.0 + gap, bottom - i as f64 * spacing + spacing * 0.3));
        }
        pts
    }

    fn greedy(points: &[(f64, f64)], first: usize) -> Vec<usize> {
        let mut out = vec![first];
        while out.len() < points.len() {
            let p = points[*out.last().unwrap()];
            let j = (0..points.len())
                .filter(|j| !out.contains(j))
                .min_by(|&a, &b| dist(p, points[a]).total_cmp(&dist(p, points[b])))
                .unwrap();
            out.push(j);
        }
        out
    }

    #[test]
    fn a_fold_is_followed_where_greedy_nearest_neighbour_zigzags() {
        let pts = hairpin(10, 25.0, 18.0);
        let truth: Vec<usize> = (0..pts.len()).collect();
        assert_ne!(
            greedy(&pts, 0),
            truth,
            "the case must defeat greedy ordering"
        );
        assert_eq!(order(&pts, Start::Top), truth);
    }

    #[test]
    fn a_missing_dot_leaves_a_gap_not_a_detour() {
        // A gently curving line with dot 6 missing, and the order shuffled.
        let line: Vec<(f64, f64)> = (0..16)
            .filter(|&i| i != 6)
            .map(|i| {
                (
                    200.0 + 30.0 * (i as f64 / 5.0).sin(),
                    40.0 + 24.0 * i as f64,
                )
            })
            .collect();
        let mut shuffled: Vec<usize> = (0..line.len()).collect();
        shuffled.reverse();
        shuffled.swap(2, 9);
        let pts: Vec<(f64, f64)> = shuffled.iter().map(|&i| line[i]).collect();
        let got: Vec<usize> = order(&pts, Start::Top)
            .iter()
            .map(|&k| shuffled[k])
            .collect();
        assert_eq!(got, (0..line.len()).collect::<Vec<_>>());
    }

    /// Dots `spacing` apart along a hairpin whose arms are `gap` apart and whose two ends are
    /// both at the top (the second `drop` lower).
    fn hairpin_up(dots: usize, spacing: f64, gap: f64, drop: f64) -> Vec<(f64, f64)> {
        let r = gap / 2.0;
        let arm = (spacing * (dots - 1) as f64 - std::f64::consts::PI * r + drop) / 2.0;
        (0..dots)
            .map(|i| {
                let u = i as f64 * spacing;
                let turn = std::f64::consts::PI * r;
                if u <= arm {
                    (100.0, 50.0 + u)
                } else if u <= arm + turn {
                    let a = (u - arm) / r;
                    (100.0 + r - r * a.cos(), 50.0 + arm + r * a.sin())
                } else {
                    (100.0 + gap, 50.0 + arm - (u - arm - turn))
                }
            })
            .collect()
    }

    #[test]
    fn a_hairpin_with_both_ends_at_the_top_starts_along_its_arm() {
        for (gap, drop) in [
            (62.0, 0.0),
            (62.0, 3.0),
            (62.0, 20.0),
            (50.0, 5.0),
            (70.0, 1.0),
        ] {
            let pts = hairpin_up(20, 62.0, gap, drop);
            let truth: Vec<usize> = (0..pts.len()).collect();
            assert_eq!(order(&pts, Start::Top), truth, "gap {gap}, drop {drop}");
        }
        // The case found by hand: synth_markers.py --fold --markers 20 (720p), frame 0's
        // detected dots. The other arm's end is as near the start as the next dot is, and the
        // turn's steps are uneven.
        let found = [
            (618.968, 70.105),
            (622.715, 132.467),
            (618.651, 195.082),
            (615.473, 257.500),
            (619.969, 319.886),
            (622.489, 382.524),
            (617.732, 444.906),
            (615.450, 507.469),
            (620.819, 569.980),
            (622.263, 632.293),
            (644.994, 671.916),
            (658.030, 616.323),
            (663.288, 553.963),
            (663.731, 491.228),
            (658.459, 428.947),
            (658.702, 366.280),
            (663.969, 303.786),
            (662.640, 241.287),
            (657.671, 178.796),
            (659.571, 116.527),
        ];
        let mut shuffled: Vec<usize> = (0..20).collect();
        shuffled.rotate_left(7);
        let pts: Vec<(f64, f64)> = shuffled.iter().map(|&i| found[i]).collect();
        let got: Vec<usize> = order(&pts, Start::Top)
            .iter()
            .map(|&k| shuffled[k])
            .collect();
        assert_eq!(got, (0..20).collect::<Vec<_>>());
    }
}
