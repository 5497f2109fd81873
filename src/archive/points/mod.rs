//! The `points` table's storage: rows in the order of a Hilbert curve through space, so that
//! consecutive rows — and so Parquet row groups — cover compact boxes and a bounding-box query
//! skips most row groups by their x/y/z statistics.
//!
//! A reader hands world coordinates and attributes to a [`PointSink`], one [`Collector`] per
//! decoding thread; nothing of the order is in its interface. Each collector keys its points
//! on the curve (`curve`), sorts them in runs of bounded size and spills the runs to the
//! archive's scratch folder (`order`), so memory stays bounded whatever the point count. The
//! transaction then merges the runs in key order and cuts them into row groups that follow the
//! curve (`group`), several key ranges in parallel, one data file per row group
//! ([`write`]).

pub mod block;
mod curve;
mod group;
mod order;
mod spill;
mod write;

pub use block::{Attributes, DeclaredRange};
pub use write::points_group_rows;
pub(crate) use write::write_sorted;

use std::path::{Path, PathBuf};

/// Sorts `points` along the Hilbert curve over their bounds (the order `points` files are
/// written in): a k-d tree built from, or queried with, points in that order touches memory
/// in order, 3-5 times faster than in random order (measured on 2 M points). Extra memory: a
/// key and an index per point.
pub fn sort_along_curve(points: &mut [[f64; 3]]) {
    sort_along_curve_by(points, |p| *p);
}

/// [`sort_along_curve`] of items that have a position (a core point and its change, say).
pub fn sort_along_curve_by<T: Send + Sync>(items: &mut [T], xyz: impl Fn(&T) -> [f64; 3] + Sync) {
    let (mut min, mut max) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in items.iter().map(&xyz) {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    if let Some(grid) = curve::CurveGrid::over(min, max) {
        crate::util::par_sort_by_cached_key(items, || grid.keys(), |keys, p| keys.key(xyz(p)));
    }
}

/// Where the points of one source go: the curve over their bounds and the columns the
/// source has values for.
pub struct PointSink {
    grid: curve::CurveGrid,
    layout: block::RunLayout,
    scratch: Scratch,
}

impl PointSink {
    /// A sink whose runs spill into a new folder under `scratch`. `bounds`: the world bounds
    /// the file declares (None or not finite: a grid around `anchor`); `present`: the optional
    /// columns with values; `ranges`: their declared integer ranges (see `block::RunLayout`).
    pub fn new(
        scratch: &Path,
        bounds: Option<([f64; 3], [f64; 3])>,
        anchor: [f64; 3],
        present: &[&str],
        ranges: &[DeclaredRange<'_>],
    ) -> std::io::Result<PointSink> {
        let grid = bounds
            .and_then(|(min, max)| curve::CurveGrid::over(min, max))
            .unwrap_or_else(|| curve::CurveGrid::around(anchor));
        let dir = scratch.join(format!("points-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir_all(&dir)?;
        Ok(PointSink {
            grid,
            layout: block::RunLayout::new(present, ranges),
            scratch: Scratch(dir),
        })
    }

    /// A collector for one decoding thread; `name` keeps its spill files apart.
    pub fn collector(&self, name: &str) -> Collector {
        Collector {
            runs: order::RunBuilder::new(&self.scratch.0, name, &self.layout),
            keys: self.grid.keys(),
        }
    }

    /// The points the collectors gathered, to be written on `threads` threads
    /// (`Txn::write_points`).
    pub fn sorted(self, collected: Vec<Collected>, threads: usize) -> SortedPoints {
        SortedPoints {
            runs: collected.into_iter().flat_map(|c| c.0).collect(),
            scratch: self.scratch,
            threads: threads.max(1),
        }
    }
}

/// One decoding thread's points, sorted in runs.
pub struct Collector {
    runs: order::RunBuilder,
    keys: curve::Keys,
}

impl Collector {
    /// Adds one point (world coordinates, m); spills a full run.
    #[inline]
    pub fn push(&mut self, scan: i32, p: [f64; 3], a: &Attributes) -> std::io::Result<()> {
        self.runs.block().push(self.keys.key(p), scan, p, a);
        self.runs.maybe_spill()
    }

    pub fn finish(self) -> std::io::Result<Collected> {
        self.runs.finish().map(Collected)
    }
}

/// The sorted runs of one collector.
pub struct Collected(Vec<order::Run>);

/// A source's points in sorted runs, ready for the transaction to merge and write.
pub struct SortedPoints {
    runs: Vec<order::Run>,
    scratch: Scratch,
    threads: usize,
}

impl SortedPoints {
    /// Spilled runs and runs in memory.
    pub fn runs(&self) -> usize {
        self.runs.len()
    }
}

/// A scratch folder removed when dropped.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
