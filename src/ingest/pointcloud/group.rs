//! Row groups that follow the curve: rows in key order are cut into groups of half to one
//! target size, each cut where consecutive keys differ in their highest bit — the boundary of
//! the largest curve cell in reach — so a group covers few whole cells and its x/y/z
//! statistics stay tight.

use arrow::array::{RecordBatch, UInt64Array};
use std::collections::VecDeque;

/// Buffers key-ordered batches (the key in column 0) and yields groups of them.
pub struct Grouper {
    target: usize,
    buffered: VecDeque<RecordBatch>,
    rows: usize,
}

impl Grouper {
    pub fn new(target_rows: usize) -> Self {
        Grouper {
            target: target_rows.max(2),
            buffered: VecDeque::new(),
            rows: 0,
        }
    }

    pub fn push(&mut self, batch: RecordBatch) {
        self.rows += batch.num_rows();
        self.buffered.push_back(batch);
    }

    /// The next whole group: once a full target is buffered, or (at the end) what is left.
    pub fn pop(&mut self, at_end: bool) -> Option<Vec<RecordBatch>> {
        if self.rows == 0 || (!at_end && self.rows < self.target) {
            return None;
        }
        let cut = if self.rows <= self.target {
            self.rows
        } else {
            self.best_cut()
        };
        let mut group = Vec::new();
        let mut need = cut;
        while need > 0 {
            let b = self.buffered.pop_front().expect("rows are buffered");
            if b.num_rows() <= need {
                need -= b.num_rows();
                group.push(b);
            } else {
                group.push(b.slice(0, need));
                self.buffered.push_front(b.slice(need, b.num_rows() - need));
                need = 0;
            }
        }
        self.rows -= cut;
        Some(group)
    }

    /// The row count in [target/2, target] before which the key changes in its highest bit.
    fn best_cut(&self) -> usize {
        let (lo, hi) = (self.target / 2, self.target);
        let (mut best, mut best_bit) = (hi, 0u32);
        let mut previous: Option<u64> = None;
        let mut at = 0usize;
        'batches: for b in &self.buffered {
            let keys = b
                .column(0)
                .as_any()
                .downcast_ref::<UInt64Array>()
                .expect("column 0 is the curve key");
            for &k in keys.values() {
                if at > hi {
                    break 'batches;
                }
                if let Some(p) = previous {
                    let bit = 64 - (p ^ k).leading_zeros();
                    if at >= lo && bit > best_bit {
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

    #[test]
    fn groups_end_at_the_largest_cell_boundary_in_reach() {
        let mut g = Grouper::new(8);
        // Keys 0..3 share cell 0, then 16.. another cell of a higher level: the cut is at 4.
        g.push(batch(vec![0, 1, 2, 3]));
        g.push(batch(vec![16, 17, 18, 19, 20, 21]));
        let first = g.pop(false).unwrap();
        assert_eq!(first.iter().map(|b| b.num_rows()).sum::<usize>(), 4);
        assert!(g.pop(false).is_none(), "6 rows left, less than a target");
        let rest = g.pop(true).unwrap();
        assert_eq!(rest.iter().map(|b| b.num_rows()).sum::<usize>(), 6);
        assert!(g.pop(true).is_none());
    }
}
