//! Marker ids through a sequence. The first frame's polyline order gives the ids (id = place
//! along the braid); each later frame's dots are matched to where the markers are expected —
//! a marker seen in the frame before moves as it did then (or stays where it was: a load
//! test reverses its motion at the peak load, where the moving guess is off by twice a step),
//! a hidden one moves with its nearest visible neighbours along the braid — nearest pairs
//! first, a pair's distance the nearer of the two guesses, within a gate of half the dot
//! spacing. So an occluded marker keeps its id when it reappears, and a dot that
//! matches nothing gets a new id.

use super::order::{order, spacing, Start};

/// A marker as the tracker knows it.
#[derive(Debug, Clone)]
struct Known {
    id: i32,
    /// Expected position in the next frame.
    x: f64,
    y: f64,
    /// Where it was in the last frame (seen, or moved with its neighbours).
    at_x: f64,
    at_y: f64,
    /// Motion per frame when last seen.
    vx: f64,
    vy: f64,
    seen_last_frame: bool,
    /// Arc length along the first frame's polyline (NaN for a marker found later).
    s_ref: f64,
}

/// One frame's dots with their ids and places along the polyline.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracked {
    /// For each dot of the frame (in the order given): its marker id.
    pub ids: Vec<i32>,
    /// For each dot: its place along the polyline (0 = the start end).
    pub order: Vec<i32>,
    /// For each dot: its centre (a cut dot's, of its two, the one nearer where its marker was
    /// expected).
    pub positions: Vec<(f64, f64)>,
}

/// The tracker of one sequence.
pub struct Tracker {
    start: Start,
    known: Vec<Known>,
    spacing: f64,
    next_id: i32,
}

impl Tracker {
    pub fn new(start: Start) -> Self {
        Tracker {
            start,
            known: Vec::new(),
            spacing: 0.0,
            next_id: 0,
        }
    }

    /// Continues a sequence archived earlier: its markers where the last frame saw them.
    pub fn resume(start: Start, markers: &[(i32, f64, f64)]) -> Self {
        let mut t = Tracker::new(start);
        let pts: Vec<(f64, f64)> = markers.iter().map(|m| (m.1, m.2)).collect();
        t.spacing = spacing(&pts);
        t.known = markers
            .iter()
            .map(|&(id, x, y)| Known {
                id,
                x,
                y,
                at_x: x,
                at_y: y,
                vx: 0.0,
                vy: 0.0,
                seen_last_frame: true,
                s_ref: f64::NAN,
            })
            .collect();
        // Arc lengths along the resumed markers in id order (ids follow the braid).
        let mut by_id: Vec<usize> = (0..t.known.len()).collect();
        by_id.sort_by_key(|&k| t.known[k].id);
        let mut s = 0.0;
        for w in 0..by_id.len() {
            if w > 0 {
                let (a, b) = (&t.known[by_id[w - 1]], &t.known[by_id[w]]);
                s += (a.x - b.x).hypot(a.y - b.y);
            }
            t.known[by_id[w]].s_ref = s;
        }
        t.next_id = markers.iter().map(|m| m.0 + 1).max().unwrap_or(0);
        t
    }

    /// Ids and order of one frame's dots (positions in pixels).
    pub fn frame(&mut self, dots: &[(f64, f64)]) -> Tracked {
        self.frame_with_cuts(dots, &vec![None; dots.len()])
    }

    /// As [`Tracker::frame`], with the two possible centres of each dot cut by an occluder.
    pub fn frame_with_cuts(
        &mut self,
        dots: &[(f64, f64)],
        cuts: &[Option<[(f64, f64); 2]>],
    ) -> Tracked {
        if self.known.is_empty() {
            return self.first(dots);
        }
        let gate = 0.5 * self.spacing;
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (k, m) in self.known.iter().enumerate() {
            for (d, &(x, y)) in dots.iter().enumerate() {
                let moving = (m.x - x).powi(2) + (m.y - y).powi(2);
                let still = (m.at_x - x).powi(2) + (m.at_y - y).powi(2);
                let e = moving.min(still).sqrt();
                if e <= gate {
                    pairs.push((e, k, d));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut id_of_dot: Vec<Option<usize>> = vec![None; dots.len()];
        let mut dot_of_known: Vec<Option<usize>> = vec![None; self.known.len()];
        for (_, k, d) in pairs {
            if id_of_dot[d].is_none() && dot_of_known[k].is_none() {
                id_of_dot[d] = Some(k);
                dot_of_known[k] = Some(d);
            }
        }
        self.match_along_the_braid(dots, &mut id_of_dot, &mut dot_of_known);
        // A cut dot of a known marker: the centre nearer where the marker was expected.
        let positions: Vec<(f64, f64)> = (0..dots.len())
            .map(|d| match (cuts.get(d).copied().flatten(), id_of_dot[d]) {
                (Some(alts), Some(k)) => {
                    let m = &self.known[k];
                    let off = |p: (f64, f64)| {
                        (m.x - p.0)
                            .hypot(m.y - p.1)
                            .min((m.at_x - p.0).hypot(m.at_y - p.1))
                    };
                    // Only an expectation nearer than the cut's shift tells the sides apart.
                    let shift = 0.5 * (alts[0].0 - alts[1].0).hypot(alts[0].1 - alts[1].1);
                    let (a, b) = (off(alts[0]), off(alts[1]));
                    if a.min(b) > shift {
                        dots[d]
                    } else if a <= b {
                        alts[0]
                    } else {
                        alts[1]
                    }
                }
                _ => dots[d],
            })
            .collect();
        // Seen markers: new position and motion.
        for (k, m) in self.known.iter_mut().enumerate() {
            if let Some(d) = dot_of_known[k] {
                let (x, y) = positions[d];
                if m.seen_last_frame {
                    (m.vx, m.vy) = (x - m.at_x, y - m.at_y);
                }
                (m.x, m.y) = (x + m.vx, y + m.vy);
                (m.at_x, m.at_y) = (x, y);
                m.seen_last_frame = true;
            }
        }
        // Hidden markers move with their nearest seen neighbours along the braid.
        let seen: Vec<(i32, f64, f64)> = self
            .known
            .iter()
            .enumerate()
            .filter(|(k, _)| dot_of_known[*k].is_some())
            .map(|(_, m)| (m.id, m.vx, m.vy))
            .collect();
        for (k, m) in self.known.iter_mut().enumerate() {
            if dot_of_known[k].is_some() {
                continue;
            }
            let mut near: Vec<&(i32, f64, f64)> = seen.iter().collect();
            near.sort_by_key(|s| (s.0 - m.id).abs());
            let near = &near[..near.len().min(2)];
            if !near.is_empty() {
                let (vx, vy) = near.iter().fold((0.0, 0.0), |a, s| (a.0 + s.1, a.1 + s.2));
                (m.vx, m.vy) = (vx / near.len() as f64, vy / near.len() as f64);
                (m.at_x, m.at_y) = (m.x, m.y);
                m.x += m.vx;
                m.y += m.vy;
            }
            m.seen_last_frame = false;
        }
        // Dots matching no marker: new markers.
        let mut ids = Vec::with_capacity(dots.len());
        for (d, k) in id_of_dot.iter().enumerate() {
            match k {
                Some(k) => ids.push(self.known[*k].id),
                None => {
                    let id = self.next_id;
                    self.next_id += 1;
                    self.known.push(Known {
                        id,
                        x: dots[d].0,
                        y: dots[d].1,
                        at_x: dots[d].0,
                        at_y: dots[d].1,
                        vx: 0.0,
                        vy: 0.0,
                        seen_last_frame: true,
                        s_ref: f64::NAN,
                    });
                    ids.push(id);
                }
            }
        }
        // Place along the braid: by id (ids follow the braid), a new marker after the
        // marker nearest to it.
        let first_new = self.next_id - (ids.iter().filter(|&&i| i >= self.next_id).count() as i32);
        let rank_key: Vec<f64> = ids
            .iter()
            .enumerate()
            .map(|(d, &id)| {
                if id < first_new || self.known.len() == 1 {
                    return id as f64;
                }
                let (x, y) = dots[d];
                let nearest = ids
                    .iter()
                    .enumerate()
                    .filter(|&(e, &other)| e != d && other < first_new)
                    .min_by(|a, b| {
                        let da = (dots[a.0].0 - x).powi(2) + (dots[a.0].1 - y).powi(2);
                        let db = (dots[b.0].0 - x).powi(2) + (dots[b.0].1 - y).powi(2);
                        da.total_cmp(&db)
                    })
                    .map(|(_, &o)| o);
                nearest.map_or(id as f64, |o| o as f64 + 0.5)
            })
            .collect();
        let mut by_rank: Vec<usize> = (0..dots.len()).collect();
        by_rank.sort_by(|&a, &b| rank_key[a].total_cmp(&rank_key[b]));
        let mut order = vec![0; dots.len()];
        for (place, &d) in by_rank.iter().enumerate() {
            order[d] = place as i32;
        }
        Tracked {
            ids,
            order,
            positions,
        }
    }

    fn first(&mut self, dots: &[(f64, f64)]) -> Tracked {
        let along = order(dots, self.start);
        self.spacing = spacing(dots);
        let mut ids = vec![0; dots.len()];
        let mut places = vec![0; dots.len()];
        let arc = arc_along(dots, &along);
        for (place, &d) in along.iter().enumerate() {
            ids[d] = place as i32;
            places[d] = place as i32;
            self.known.push(Known {
                id: place as i32,
                x: dots[d].0,
                y: dots[d].1,
                at_x: dots[d].0,
                at_y: dots[d].1,
                vx: 0.0,
                vy: 0.0,
                seen_last_frame: true,
                s_ref: arc[place],
            });
        }
        self.next_id = dots.len() as i32;
        Tracked {
            ids,
            order: places,
            positions: dots.to_vec(),
        }
    }
}

/// Cumulative distance along `along` (dot indices in polyline order).
fn arc_along(dots: &[(f64, f64)], along: &[usize]) -> Vec<f64> {
    let mut arc = Vec::with_capacity(along.len());
    let mut s = 0.0;
    for (i, &d) in along.iter().enumerate() {
        if i > 0 {
            let p = dots[along[i - 1]];
            s += (p.0 - dots[d].0).hypot(p.1 - dots[d].1);
        }
        arc.push(s);
    }
    arc
}

/// Motion per frame up to which ids follow the braid's order, in dot spacings.
const ORDER_GATE_SPACINGS: f64 = 1.25;

impl Tracker {
    /// Where nearest-dot matching left dots unmatched (motion over half the spacing), and the
    /// matched ones run in id order along the frame's polyline: the unmatched dots between two
    /// matched ones take the unmatched ids between theirs, in order, placed by arc length from
    /// the matched neighbour (so a hidden marker leaves its gap), each within
    /// [`ORDER_GATE_SPACINGS`] of where its marker was or was expected.
    fn match_along_the_braid(
        &self,
        dots: &[(f64, f64)],
        id_of_dot: &mut [Option<usize>],
        dot_of_known: &mut [Option<usize>],
    ) {
        if id_of_dot.iter().all(Option::is_some) || dot_of_known.iter().all(Option::is_some) {
            return;
        }
        let along = order(dots, self.start);
        let arc = arc_along(dots, &along);
        let anchors: Vec<(usize, i32)> = along
            .iter()
            .enumerate()
            .filter_map(|(place, &d)| id_of_dot[d].map(|k| (place, self.known[k].id)))
            .collect();
        if anchors.windows(2).any(|w| w[1].1 <= w[0].1) {
            return; // the polyline disagrees with the ids: leave the rest new
        }
        let gate = ORDER_GATE_SPACINGS * self.spacing;
        // Runs of unmatched places between anchors (place, id) (None: before the first / after
        // the last).
        type Anchor = Option<(usize, i32)>;
        let mut bounds: Vec<(Anchor, Anchor)> = vec![];
        let mut prev = None;
        for &a in &anchors {
            bounds.push((prev, Some(a)));
            prev = Some(a);
        }
        bounds.push((prev, None));
        for (lo, hi) in bounds {
            let first = lo.map_or(0, |a| a.0 + 1);
            let last = hi.map_or(along.len(), |a| a.0);
            if first >= last {
                continue;
            }
            let places: Vec<usize> = (first..last).collect();
            let mut cands: Vec<usize> = (0..self.known.len())
                .filter(|&k| dot_of_known[k].is_none() && self.known[k].s_ref.is_finite())
                .filter(|&k| {
                    let id = self.known[k].id;
                    lo.is_none_or(|a| id > a.1) && hi.is_none_or(|b| id < b.1)
                })
                .collect();
            cands.sort_by_key(|&k| self.known[k].id);
            if cands.is_empty() {
                continue;
            }
            // Offsets along the braid from the anchor before (or back from the one after).
            let s_of_id = |id: i32| {
                self.known
                    .iter()
                    .find(|m| m.id == id)
                    .map_or(f64::NAN, |m| m.s_ref)
            };
            let (dot_off, cand_off): (Vec<f64>, Vec<f64>) = match (lo, hi) {
                (Some(a), _) => (
                    places.iter().map(|&p| arc[p] - arc[a.0]).collect(),
                    cands
                        .iter()
                        .map(|&k| self.known[k].s_ref - s_of_id(a.1))
                        .collect(),
                ),
                (None, Some(b)) => (
                    places.iter().map(|&p| arc[b.0] - arc[p]).collect(),
                    cands
                        .iter()
                        .map(|&k| s_of_id(b.1) - self.known[k].s_ref)
                        .collect(),
                ),
                (None, None) => (
                    places.iter().map(|&p| arc[p]).collect(),
                    cands.iter().map(|&k| self.known[k].s_ref).collect(),
                ),
            };
            for (i, j) in monotone_match(&dot_off, &cand_off, self.spacing) {
                let (d, k) = (along[places[i]], cands[j]);
                let m = &self.known[k];
                let e = (m.x - dots[d].0)
                    .hypot(m.y - dots[d].1)
                    .min((m.at_x - dots[d].0).hypot(m.at_y - dots[d].1));
                if e <= gate {
                    id_of_dot[d] = Some(k);
                    dot_of_known[k] = Some(d);
                }
            }
        }
    }
}

/// Order-keeping matching of dots to candidates by their offsets along the braid: the pairs
/// (dot, candidate) that cost least, a pair costing its offset difference and a dot left
/// unmatched one `spacing` (so a hidden marker is skipped, not taken by the next dot).
fn monotone_match(dots: &[f64], cands: &[f64], spacing: f64) -> Vec<(usize, usize)> {
    let (n, m) = (dots.len(), cands.len());
    // cost[i][j]: best for the first i dots and j candidates.
    let mut cost = vec![vec![f64::INFINITY; m + 1]; n + 1];
    let mut step = vec![vec![0u8; m + 1]; n + 1];
    cost[0].fill(0.0);
    for i in 1..=n {
        cost[i][0] = i as f64 * spacing;
        step[i][0] = 1;
        for j in 1..=m {
            let pair = cost[i - 1][j - 1] + (dots[i - 1] - cands[j - 1]).abs();
            let skip_dot = cost[i - 1][j] + spacing;
            let skip_cand = cost[i][j - 1];
            let (c, s) = [(pair, 0u8), (skip_dot, 1), (skip_cand, 2)]
                .into_iter()
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .expect("three choices");
            cost[i][j] = c;
            step[i][j] = s;
        }
    }
    let (mut i, mut j, mut out) = (n, m, vec![]);
    while i > 0 {
        match step[i][j] {
            0 => {
                out.push((i - 1, j - 1));
                (i, j) = (i - 1, j - 1);
            }
            1 => i -= 1,
            _ => j -= 1,
        }
    }
    out.reverse();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_survive_the_reversal_of_a_load_cycle() {
        // 8 dots 18 px apart stretching 6 px a frame at the far end, then relaxing: at the
        // turn the moving guess is 12 px off, more than half the spacing.
        let strain = [0.0, 0.06, 0.12, 0.18, 0.24, 0.18, 0.12, 0.06];
        let mut t = Tracker::new(Start::Top);
        for (f, s) in strain.iter().enumerate() {
            let dots: Vec<(f64, f64)> = (0..8)
                .map(|i| (100.0 + (i % 2) as f64, 20.0 + 18.0 * i as f64 * (1.0 + s)))
                .collect();
            let tr = t.frame(&dots);
            assert_eq!(tr.ids, (0..8).collect::<Vec<_>>(), "frame {f}");
            assert_eq!(tr.order, (0..8).collect::<Vec<_>>(), "frame {f}");
        }
    }

    #[test]
    fn ids_survive_stretching_and_an_occlusion() {
        // 12 dots on a vertical line stretching 2 % a frame; dots 5 and 6 hidden in frames
        // 3-5; the dots given in a scrambled order each frame.
        let pos = |id: i32, f: i32| {
            let stretch = 1.0 + 0.02 * f as f64;
            (300.0 + 3.0 * f as f64, 50.0 + 30.0 * id as f64 * stretch)
        };
        let mut t = Tracker::new(Start::Top);
        for f in 0..8 {
            let visible: Vec<i32> = (0..12)
                .filter(|&id| !((3..=5).contains(&f) && (id == 5 || id == 6)))
                .rev()
                .collect();
            let dots: Vec<(f64, f64)> = visible.iter().map(|&id| pos(id, f)).collect();
            let tr = t.frame(&dots);
            assert_eq!(tr.ids, visible, "frame {f}");
            let mut by_order: Vec<(i32, i32)> = tr
                .order
                .iter()
                .copied()
                .zip(tr.ids.iter().copied())
                .collect();
            by_order.sort();
            let ids_in_order: Vec<i32> = by_order.iter().map(|p| p.1).collect();
            let mut sorted = visible.clone();
            sorted.sort();
            assert_eq!(ids_in_order, sorted, "frame {f}: order along the braid");
        }
    }

    /// Each frame's dots, their ids, and the tip's largest step in spacings.
    type Bending = (Vec<Vec<(f64, f64)>>, Vec<Vec<i32>>, f64);

    /// 16 dots 40 px apart up a braid bending into an arc from a standing start, the tip
    /// moving up to `peak_motion` spacings a frame; `hidden` ids absent in frames 5 to 9.
    fn bending(peak_motion: f64, hidden: &[i32]) -> Bending {
        let len = 15.0 * 40.0;
        let pos = |id: i32, bend: f64| {
            let s = id as f64 * 40.0;
            if bend.abs() < 1e-12 {
                return (300.0, 700.0 - s);
            }
            let k = bend / len;
            (300.0 + (1.0 - (k * s).cos()) / k, 700.0 - (k * s).sin() / k)
        };
        // Bend angle per frame from a standing start, as a load ramp bends a stiffening
        // braid: b = B (1 − (1 − f/15)²), the first step the largest; B so that it moves the
        // tip `peak_motion` spacings.
        let tip_step = |big: f64| {
            let (a, c) = (
                pos(15, 0.0),
                pos(15, big * (1.0 - (14.0f64 / 15.0).powi(2))),
            );
            (a.0 - c.0).hypot(a.1 - c.1) / 40.0
        };
        let (mut lo, mut hi) = (0.0, 3.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if tip_step(mid) < peak_motion {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let bends: Vec<f64> = (0..16)
            .map(|f| lo * (1.0 - (1.0 - f as f64 / 15.0).powi(2)))
            .collect();
        let mut max_motion: f64 = 0.0;
        for w in bends.windows(2) {
            let (a, c) = (pos(15, w[0]), pos(15, w[1]));
            max_motion = max_motion.max((a.0 - c.0).hypot(a.1 - c.1) / 40.0);
        }
        let (mut frames, mut ids) = (vec![], vec![]);
        for (f, &b) in bends.iter().enumerate() {
            let visible: Vec<i32> = (0..16)
                .filter(|id| !((5..=9).contains(&f) && hidden.contains(id)))
                .collect();
            // Scrambled, as detection gives them.
            let mut v = visible.clone();
            v.rotate_left(f % 7);
            frames.push(v.iter().map(|&id| pos(id, b)).collect());
            ids.push(v);
        }
        (frames, ids, max_motion)
    }

    #[test]
    fn ids_follow_the_braid_when_the_tip_moves_most_of_a_spacing_a_frame() {
        for hidden in [vec![], vec![9, 12]] {
            let (frames, truth, motion) = bending(0.9, &hidden);
            assert!(motion > 0.84, "the case must move fast: {motion}");
            let mut t = Tracker::new(Start::Bottom);
            for (f, dots) in frames.iter().enumerate() {
                let tr = t.frame(dots);
                assert_eq!(tr.ids, truth[f], "hidden {hidden:?}, frame {f}");
            }
            assert_eq!(t.next_id, 16, "no new ids");
        }
    }
}
