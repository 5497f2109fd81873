//! Row groups that follow the curve: rows in key order are cut into groups of half to one
//! target size, each cut where consecutive keys differ in their highest bit — the boundary of
//! the largest curve cell in reach — so a group covers few whole cells and its x/y/z
//! statistics stay tight.
//!
//! Streaming: the first half of a group is certain to belong to it and passes straight
//! through; only the second half (where the cut may fall) is held until the cut is known.

use arrow::array::{RecordBatch, UInt64Array};
use std::collections::VecDeque;

/// What the grouper hands on, in order.
#[derive(Debug)]
pub enum Out {
    /// Rows of the current group.
    Rows(RecordBatch),
    /// The current group ends here.
    EndGroup,
}

/// Cuts key-ordered batches (the key in column 0) into groups.
pub struct Grouper {
    target: usize,
    /// Rows of the current group already handed on.
    in_group: usize,
    /// Rows held back: group positions target/2 onwards.
    window: VecDeque<RecordBatch>,
    window_rows: usize,
}

impl Grouper {
    pub fn new(target_rows: usize) -> Self {
        Grouper {
            target: target_rows.max(2),
            in_group: 0,
            window: VecDeque::new(),
            window_rows: 0,
        }
    }

    fn half(&self) -> usize {
        self.target / 2
    }

    pub fn push(&mut self, batch: RecordBatch, out: &mut Vec<Out>) {
        let direct = self
            .half()
            .saturating_sub(self.in_group)
            .min(batch.num_rows());
        if self.window_rows == 0 && direct > 0 {
            out.push(Out::Rows(batch.slice(0, direct)));
            self.in_group += direct;
        }
        let rest = if self.window_rows == 0 { direct } else { 0 };
        if rest < batch.num_rows() {
            let b = batch.slice(rest, batch.num_rows() - rest);
            self.window_rows += b.num_rows();
            self.window.push_back(b);
        }
        while self.in_group + self.window_rows >= self.target {
            let cut = self.best_cut();
            self.emit_window(cut, out);
            out.push(Out::EndGroup);
            self.in_group = 0;
            // What stays belongs to the next group: pass it through again.
            let held: Vec<RecordBatch> = self.window.drain(..).collect();
            self.window_rows = 0;
            for b in held {
                self.push(b, out);
            }
        }
    }

    /// Hands on the rest: the last group.
    pub fn finish(&mut self, out: &mut Vec<Out>) {
        let rows = self.window_rows;
        self.emit_window(rows, out);
        if self.in_group > 0 {
            out.push(Out::EndGroup);
        }
        self.in_group = 0;
    }

    /// Hands on the first `n` rows of the window as rows of the current group.
    fn emit_window(&mut self, mut n: usize, out: &mut Vec<Out>) {
        while n > 0 {
            let b = self.window.pop_front().expect("rows are held");
            let take = b.num_rows().min(n);
            out.push(Out::Rows(b.slice(0, take)));
            if take < b.num_rows() {
                self.window.push_front(b.slice(take, b.num_rows() - take));
            }
            n -= take;
            self.window_rows -= take;
            self.in_group += take;
        }
    }

    /// Window rows before the cut: the place in reach (the group at most `target` rows)
    /// where consecutive keys differ in the highest bit.
    fn best_cut(&self) -> usize {
        let reach = self.target - self.in_group;
        let (mut best, mut best_bit) = (reach, 0u32);
        let mut previous: Option<u64> = None;
        let mut at = 0usize;
        'batches: for b in &self.window {
            let keys = b
                .column(0)
                .as_any()
                .downcast_ref::<UInt64Array>()
                .expect("column 0 is the curve key");
            for &k in keys.values() {
                if at > reach {
                    break 'batches;
                }
                if let Some(p) = previous {
                    let bit = 64 - (p ^ k).leading_zeros();
                    if bit > best_bit {
                        (best, best_bit) = (at, bit);
                    }
                }
                previous = Some(k);
                at += 1;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn batch(keys: Vec<u64>) -> RecordBatch {
        RecordBatch::try_from_iter([("k", Arc::new(UInt64Array::from(keys)) as _)]).unwrap()
    }

    /// Group sizes from the grouper's output.
    fn sizes(out: &[Out]) -> Vec<usize> {
        let mut v = vec![0];
        for o in out {
            match o {
                Out::Rows(b) => *v.last_mut().unwrap() += b.num_rows(),
                Out::EndGroup => v.push(0),
            }
        }
        v.pop();
        v
    }

    #[test]
    fn groups_end_at_the_largest_cell_boundary_in_reach() {
        let mut g = Grouper::new(8);
        let mut out = vec![];
        // Keys 0..5 share a cell, 64.. lie in another of a higher level: the cut is at 6.
        g.push(batch(vec![0, 1, 2, 3, 4, 5]), &mut out);
        g.push(batch(vec![64, 65, 66, 67, 68, 69]), &mut out);
        assert_eq!(sizes(&out), vec![6]);
        g.finish(&mut out);
        assert_eq!(sizes(&out), vec![6, 6]);
    }

    #[test]
    fn every_row_is_handed_on_once_in_order_and_groups_stay_in_bounds() {
        let keys: Vec<u64> = (0..10_000u64).map(|i| i * i / 7).collect();
        let mut g = Grouper::new(1000);
        let mut out = vec![];
        for chunk in keys.chunks(333) {
            g.push(batch(chunk.to_vec()), &mut out);
        }
        g.finish(&mut out);
        let mut seen = vec![];
        for o in &out {
            if let Out::Rows(b) = o {
                let k = b.column(0).as_any().downcast_ref::<UInt64Array>().unwrap();
                seen.extend(k.values().iter().copied());
            }
        }
        assert_eq!(seen, keys);
        let s = sizes(&out);
        assert!(
            s[..s.len() - 1].iter().all(|&n| (500..=1000).contains(&n)),
            "{s:?}"
        );
    }
}
