//! Window counts: how many cells of each state a cell's window holds, for all cells at once,
//! at a cost that does not grow with the window's area.
//!
//! The grid is copied once per step into padded rows (r cells either side, taken round the
//! torus, or "no state" outside a fixed boundary). Per state, a Moore window is a box:
//! column sums over 2r+1 rows slide down the grid (add the row entering, subtract the row
//! leaving), then a prefix sum along the row gives every window's total as one difference —
//! O(W·H) per state whatever r. A von Neumann window (a diamond) sums, for each of its 2r+1
//! rows, one difference of that row's prefix sums: O(r·W·H). The last state's count is the
//! window's size less the others'. Every loop runs over whole rows of u16, which the compiler
//! turns into vector instructions; the arithmetic wraps, which is exact because no window holds
//! 65,536 cells.
//!
//! Offsets that reach the same cell twice on a narrow torus count it twice, as the padding
//! repeats it (`Counting::Wrap`); `Counting::Distinct` counts whole rows or columns once where
//! the window covers them. Von Neumann windows counted distinctly on a torus narrower than
//! the window are left to the direct count.

use super::{decide, Boundary, Counting, Neighbourhood, Rule, StepStats};

/// A padded cell outside a fixed boundary: no state.
const OUTSIDE: u8 = u8::MAX;
/// Grids with at least this many cells split their rows between threads.
const PARALLEL_CELLS: usize = 1 << 16;

/// True when window counts give this rule's counts on a `width` × `height` grid.
pub(super) fn applies(rule: &Rule, width: usize, height: usize) -> bool {
    let k = 2 * rule.radius as usize + 1;
    let narrow = k > width || k > height;
    k * k < 1 << 16
        && !(rule.neighbourhood == Neighbourhood::VonNeumann
            && rule.counting == Counting::Distinct
            && rule.boundary == Boundary::Periodic
            && narrow)
}

pub(super) struct Window {
    rule: Rule,
    w: usize,
    h: usize,
    r: usize,
    /// Padded row length: W + 2r, or W where rows are counted whole.
    pw: usize,
    /// The grid column each padded column shows; `None` outside a fixed boundary.
    cols: Vec<Option<usize>>,
    /// Distinct counting with a window as wide as the torus: every column once.
    whole_rows: bool,
    /// The same for a window as high as the torus: every row once.
    whole_cols: bool,
    /// Cells in each cell's window, with multiplicity.
    sizes: Vec<u16>,
    padded: Vec<u8>,
    /// Work space kept from step to step, one per thread that steps rows.
    scratch: std::sync::Mutex<Vec<Scratch>>,
}

/// Per-thread work space.
#[derive(Default)]
struct Scratch {
    planes: Vec<u16>,
    colsum: Vec<u16>,
    prefix: Vec<u16>,
    max: Vec<u16>,
    tied: Vec<u8>,
    lowest: Vec<u8>,
}

impl Window {
    pub(super) fn new(width: usize, height: usize, rule: Rule) -> Window {
        let r = rule.radius as usize;
        let k = 2 * r + 1;
        let periodic = rule.boundary == Boundary::Periodic;
        // (A von Neumann window as wide as the torus still reaches each cell once.)
        let distinct = periodic
            && rule.counting == Counting::Distinct
            && rule.neighbourhood == Neighbourhood::Moore;
        let whole_rows = distinct && k >= width;
        let whole_cols = distinct && k >= height;
        let cols: Vec<Option<usize>> = if whole_rows {
            (0..width).map(Some).collect()
        } else {
            (0..width + 2 * r)
                .map(|xp| {
                    let x = xp as i64 - r as i64;
                    if periodic {
                        Some(x.rem_euclid(width as i64) as usize)
                    } else {
                        (0..width as i64).contains(&x).then_some(x as usize)
                    }
                })
                .collect()
        };
        let mut w = Window {
            rule,
            w: width,
            h: height,
            r,
            pw: cols.len(),
            cols,
            whole_rows,
            whole_cols,
            sizes: vec![],
            padded: vec![],
            scratch: Default::default(),
        };
        w.pad(&vec![0; width * height]);
        let mut sizes = vec![0u16; width * height];
        w.count(
            |p| p != OUTSIDE,
            0,
            height,
            &mut sizes,
            &mut Scratch::default(),
        );
        w.sizes = sizes;
        w
    }

    /// Copies the grid into padded rows.
    fn pad(&mut self, cells: &[u8]) {
        let (w, pw) = (self.w, self.pw);
        self.padded.resize(self.h * pw, 0);
        for (row, prow) in cells.chunks_exact(w).zip(self.padded.chunks_exact_mut(pw)) {
            for (p, c) in prow.iter_mut().zip(&self.cols) {
                *p = c.map_or(OUTSIDE, |x| row[x]);
            }
        }
    }

    /// The grid row that window row `y` (maybe outside the grid) shows, if any.
    fn source_row(&self, y: i64) -> Option<usize> {
        match self.rule.boundary {
            Boundary::Periodic => Some(y.rem_euclid(self.h as i64) as usize),
            Boundary::Fixed => (0..self.h as i64).contains(&y).then_some(y as usize),
        }
    }

    fn padded_row(&self, y: usize) -> &[u8] {
        &self.padded[y * self.pw..(y + 1) * self.pw]
    }

    /// Counts of the cells matching `is` in the windows of rows `y0..y1`, into `out`.
    fn count(
        &self,
        is: impl Fn(u8) -> bool + Copy,
        y0: usize,
        y1: usize,
        out: &mut [u16],
        s: &mut Scratch,
    ) {
        match self.rule.neighbourhood {
            Neighbourhood::Moore => self.count_box(is, y0, y1, out, s),
            Neighbourhood::VonNeumann => self.count_diamond(is, y0, y1, out, s),
        }
    }

    fn count_box(
        &self,
        is: impl Fn(u8) -> bool + Copy,
        y0: usize,
        y1: usize,
        out: &mut [u16],
        s: &mut Scratch,
    ) {
        let (w, r, k) = (self.w, self.r as i64, 2 * self.r + 1);
        s.colsum.clear();
        s.colsum.resize(self.pw, 0);
        s.prefix.resize(self.pw + 1, 0);
        let add = |colsum: &mut [u16], row: &[u8]| {
            for (c, &p) in colsum.iter_mut().zip(row) {
                *c = c.wrapping_add(is(p) as u16);
            }
        };
        let sub = |colsum: &mut [u16], row: &[u8]| {
            for (c, &p) in colsum.iter_mut().zip(row) {
                *c = c.wrapping_sub(is(p) as u16);
            }
        };
        if self.whole_cols {
            for y in 0..self.h {
                add(&mut s.colsum, self.padded_row(y));
            }
        } else {
            for dy in -r..=r {
                if let Some(y) = self.source_row(y0 as i64 + dy) {
                    add(&mut s.colsum, self.padded_row(y));
                }
            }
        }
        for (y, row_out) in (y0..y1).zip(out.chunks_exact_mut(w)) {
            if y > y0 && !self.whole_cols {
                if let Some(gone) = self.source_row(y as i64 - 1 - r) {
                    sub(&mut s.colsum, self.padded_row(gone));
                }
                if let Some(new) = self.source_row(y as i64 + r) {
                    add(&mut s.colsum, self.padded_row(new));
                }
            }
            let mut acc = 0u16;
            for (p, &c) in s.prefix[1..].iter_mut().zip(&s.colsum) {
                acc = acc.wrapping_add(c);
                *p = acc;
            }
            if self.whole_rows {
                row_out.fill(acc);
            } else {
                let pre = &s.prefix[..];
                for ((o, &a), &b) in row_out.iter_mut().zip(&pre[k..]).zip(pre) {
                    *o = a.wrapping_sub(b);
                }
            }
        }
    }

    fn count_diamond(
        &self,
        is: impl Fn(u8) -> bool + Copy,
        y0: usize,
        y1: usize,
        out: &mut [u16],
        s: &mut Scratch,
    ) {
        let (w, r, pw) = (self.w, self.r, self.pw);
        let first = y0 as i64 - r as i64;
        let rows = y1 - y0 + 2 * r;
        // Prefix sums of the rows the band's windows reach (a row absent: outside the grid).
        s.prefix.clear();
        s.prefix.resize(rows * (pw + 1), 0);
        let mut present = vec![false; rows];
        for (i, pre) in s.prefix.chunks_exact_mut(pw + 1).enumerate() {
            let Some(y) = self.source_row(first + i as i64) else {
                continue;
            };
            present[i] = true;
            let mut acc = 0u16;
            for (p, &c) in pre[1..].iter_mut().zip(self.padded_row(y)) {
                acc = acc.wrapping_add(is(c) as u16);
                *p = acc;
            }
        }
        for (j, row_out) in out.chunks_exact_mut(w).enumerate().take(y1 - y0) {
            row_out.fill(0);
            for d in 0..=2 * r {
                let i = j + d;
                if !present[i] {
                    continue;
                }
                let half = r - d.abs_diff(r);
                let pre = &s.prefix[i * (pw + 1)..(i + 1) * (pw + 1)];
                let (hi, lo) = (&pre[r + half + 1..], &pre[r - half..]);
                for ((o, &a), &b) in row_out.iter_mut().zip(hi).zip(lo) {
                    *o = o.wrapping_add(a.wrapping_sub(b));
                }
            }
        }
    }

    /// The next states of `rows` into `next` (those rows' cells); `draw` is the run's seed and
    /// the step, for random ties.
    fn step_rows(
        &self,
        cur: &[u8],
        next: &mut [u8],
        rows: std::ops::Range<usize>,
        (seed, step): (u64, u64),
        s: &mut Scratch,
    ) -> StepStats {
        let (y0, y1) = (rows.start, rows.end);
        let states = self.rule.states as usize;
        let n = (y1 - y0) * self.w;
        let first = y0 * self.w;
        let mut planes = std::mem::take(&mut s.planes);
        planes.resize(states * n, 0);
        // The last state's count is the window's size less the others'.
        planes[(states - 1) * n..].copy_from_slice(&self.sizes[first..first + n]);
        for v in 0..states - 1 {
            let (plane, rest) = planes[v * n..].split_at_mut(n);
            self.count(|p| p == v as u8, y0, y1, plane, s);
            let last = &mut rest[(states - 2 - v) * n..];
            for (l, &c) in last.iter_mut().zip(plane.iter()) {
                *l = l.wrapping_sub(c);
            }
        }
        // The most frequent count, how many states have it, and the lowest that has it.
        s.max.clear();
        s.max.extend_from_slice(&planes[..n]);
        for plane in planes.chunks_exact(n).skip(1) {
            for (m, &c) in s.max.iter_mut().zip(plane) {
                *m = (*m).max(c);
            }
        }
        s.tied.clear();
        s.tied.resize(n, 0);
        s.lowest.clear();
        s.lowest.resize(n, 0);
        for (v, plane) in planes.chunks_exact(n).enumerate().rev() {
            for (((t, l), &m), &c) in s
                .tied
                .iter_mut()
                .zip(s.lowest.iter_mut())
                .zip(&s.max)
                .zip(plane)
            {
                let top = c == m;
                *t += top as u8;
                *l = if top { v as u8 } else { *l };
            }
        }
        let mut stats = StepStats::default();
        let mut counts = vec![0u32; states];
        let own_cells = &cur[first..first + n];
        let cells = next.iter_mut().zip(own_cells).zip(&s.tied).zip(&s.lowest);
        for (i, (((out, &own), &tied), &lowest)) in cells.enumerate() {
            let v = if tied == 1 {
                lowest
            } else {
                for (c, plane) in counts.iter_mut().zip(planes.chunks_exact(n)) {
                    *c = plane[i] as u32;
                }
                stats.ties += 1;
                decide(&counts, own, self.rule.tie, seed, step, first + i).0
            };
            stats.changed += (v != own) as usize;
            *out = v;
        }
        s.planes = planes;
        stats
    }

    pub(super) fn step_into(
        &mut self,
        cur: &[u8],
        next: &mut [u8],
        seed: u64,
        step: u64,
        threads: usize,
    ) -> StepStats {
        self.pad(cur);
        let (w, h) = (self.w, self.h);
        let this = &*self;
        let rows = |part: &mut [u8], y0: usize, y1: usize| {
            let taken = this.scratch.lock().unwrap_or_else(|e| e.into_inner()).pop();
            let mut s = taken.unwrap_or_default();
            let stats = this.step_rows(cur, part, y0..y1, (seed, step), &mut s);
            this.scratch
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(s);
            stats
        };
        if threads < 2 || w * h < PARALLEL_CELLS {
            return rows(next, 0, h);
        }
        let bands = std::sync::Mutex::new(Vec::new());
        crate::pool::parallel_chunks_mut(next, threads, w, |start, part| {
            let stats = rows(part, start / w, (start + part.len()) / w);
            bands.lock().unwrap_or_else(|e| e.into_inner()).push(stats);
        });
        let bands = bands.into_inner().unwrap_or_else(|e| e.into_inner());
        bands.iter().fold(StepStats::default(), |a, b| StepStats {
            changed: a.changed + b.changed,
            ties: a.ties + b.ties,
        })
    }
}
