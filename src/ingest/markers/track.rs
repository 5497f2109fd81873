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
}

/// One frame's dots with their ids and places along the polyline.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracked {
    /// For each dot of the frame (in the order given): its marker id.
    pub ids: Vec<i32>,
    /// For each dot: its place along the polyline (0 = the start end).
    pub order: Vec<i32>,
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
            })
            .collect();
        t.next_id = markers.iter().map(|m| m.0 + 1).max().unwrap_or(0);
        t
    }

    /// Ids and order of one frame's dots (positions in pixels).
    pub fn frame(&mut self, dots: &[(f64, f64)]) -> Tracked {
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
        // Seen markers: new position and motion.
        for (k, m) in self.known.iter_mut().enumerate() {
            if let Some(d) = dot_of_known[k] {
                let (x, y) = dots[d];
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
        Tracked { ids, order }
    }

    fn first(&mut self, dots: &[(f64, f64)]) -> Tracked {
        let along = order(dots, self.start);
        self.spacing = spacing(dots);
        let mut ids = vec![0; dots.len()];
        let mut places = vec![0; dots.len()];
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
            });
        }
        self.next_id = dots.len() as i32;
        Tracked { ids, order: places }
    }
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
}
