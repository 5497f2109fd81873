//! Spatially coherent row order for the points of one file (keys from `curve`): an external
//! merge sort that keeps memory bounded whatever the point count.
//!
//! Collectors append points to a [`RunBuilder`]; every `RUN_ROWS` points it sorts them by key
//! and spills the run to an Arrow IPC file in the scratch folder. [`merge`] then streams all
//! runs in key order, so consecutive rows — and so Parquet row groups — cover compact boxes,
//! and a bounding-box query skips most row groups by their min/max statistics.

use super::block::{PointBlock, RunLayout, SPILL_BATCH_ROWS};
use arrow::array::{Array, ArrayRef, RecordBatch, UInt64Array};
use arrow::datatypes::SchemaRef;
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::{Path, PathBuf};

/// Points sorted and spilled together; bounds the memory of each decoding thread.
pub const RUN_ROWS: usize = 1 << 18;

/// A sorted run: in memory (the last, partial one of a decoder) or spilled to a file, with
/// the first key of each of its batches (to start reading at a key).
pub enum Run {
    Memory(Vec<RecordBatch>),
    File { path: PathBuf, first_keys: Vec<u64> },
}

impl Run {
    fn first_keys(&self) -> Vec<u64> {
        match self {
            Run::Memory(b) => b
                .iter()
                .filter(|b| b.num_rows() > 0)
                .map(|b| key_column(b).value(0))
                .collect(),
            Run::File { first_keys, .. } => first_keys.clone(),
        }
    }
}

/// Keys from `from` (included) to `to` (excluded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyRange {
    pub from: u64,
    pub to: u64,
}

impl KeyRange {
    pub const ALL: KeyRange = KeyRange {
        from: 0,
        to: u64::MAX,
    };
}

/// Up to `parts` key ranges holding about equal shares of the runs' rows (judged by the first
/// keys of their batches).
pub fn split(runs: &[Run], parts: usize) -> Vec<KeyRange> {
    let mut keys: Vec<u64> = runs.iter().flat_map(Run::first_keys).collect();
    keys.sort_unstable();
    let mut cuts: Vec<u64> = (1..parts.max(1))
        .filter_map(|i| keys.get(i * keys.len() / parts).copied())
        .filter(|&k| k > 0)
        .collect();
    cuts.dedup();
    let mut ranges = vec![];
    let mut from = 0;
    for c in cuts {
        ranges.push(KeyRange { from, to: c });
        from = c;
    }
    ranges.push(KeyRange { from, to: u64::MAX });
    ranges
}

/// Collects a decoder's points into sorted runs.
pub struct RunBuilder {
    block: PointBlock,
    scratch: PathBuf,
    prefix: String,
    runs: Vec<Run>,
    layout: RunLayout,
}

impl RunBuilder {
    /// `layout`: the columns the file has values for and their types (the others are null
    /// throughout and are not carried).
    pub fn new(scratch: &Path, prefix: &str, layout: &RunLayout) -> Self {
        RunBuilder {
            block: PointBlock::with_capacity(RUN_ROWS),
            scratch: scratch.to_path_buf(),
            prefix: prefix.to_string(),
            runs: Vec::new(),
            layout: layout.clone(),
        }
    }

    pub fn block(&mut self) -> &mut PointBlock {
        &mut self.block
    }

    /// Spills the block if it is full.
    pub fn maybe_spill(&mut self) -> std::io::Result<()> {
        if self.block.len() >= RUN_ROWS {
            let batches = self.take_sorted()?;
            let path = self
                .scratch
                .join(format!("{}-{}.arrow", self.prefix, self.runs.len()));
            let first_keys = spill(&path, &batches)?;
            self.runs.push(Run::File { path, first_keys });
        }
        Ok(())
    }

    /// The block sorted by key, cut into spill-sized batches.
    fn take_sorted(&mut self) -> std::io::Result<Vec<RecordBatch>> {
        let sorted = self
            .block
            .take_sorted(&self.layout)
            .map_err(std::io::Error::other)?;
        Ok((0..sorted.num_rows())
            .step_by(SPILL_BATCH_ROWS)
            .map(|o| sorted.slice(o, SPILL_BATCH_ROWS.min(sorted.num_rows() - o)))
            .collect())
    }

    /// The runs, the last one kept in memory.
    pub fn finish(mut self) -> std::io::Result<Vec<Run>> {
        if self.block.len() > 0 {
            let batches = self.take_sorted()?;
            self.runs.push(Run::Memory(batches));
        }
        Ok(self.runs)
    }
}

fn spill(path: &Path, batches: &[RecordBatch]) -> std::io::Result<Vec<u64>> {
    spill_from(path, &batches[0].schema(), batches.iter().cloned().map(Ok))
}

/// Writes batches to an IPC file; returns the first key of each.
fn spill_from(
    path: &Path,
    schema: &SchemaRef,
    batches: impl Iterator<Item = std::io::Result<RecordBatch>>,
) -> std::io::Result<Vec<u64>> {
    // A batch is a dozen small buffers: written through 1 MiB, not one call each.
    let file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
    let mut w =
        arrow::ipc::writer::FileWriter::try_new(file, schema).map_err(std::io::Error::other)?;
    let mut first_keys = vec![];
    for b in batches {
        let b = b?;
        if b.num_rows() > 0 {
            first_keys.push(key_column(&b).value(0));
            w.write(&b).map_err(std::io::Error::other)?;
        }
    }
    w.finish().map_err(std::io::Error::other)?;
    Ok(first_keys)
}

/// Runs merged at once at most: a merge holds one batch of each, so this bounds its memory
/// whatever the point count; beyond it, runs are first merged into longer ones.
pub const MAX_FAN_IN: usize = 96;

/// Merges runs into at most [`MAX_FAN_IN`] longer ones in `scratch` (groups merged on up to
/// `threads` threads), deleting the shorter ones.
pub fn reduce(mut runs: Vec<Run>, scratch: &Path, threads: usize) -> std::io::Result<Vec<Run>> {
    let mut pass = 0;
    while runs.len() > MAX_FAN_IN {
        let mut groups: Vec<Vec<Run>> = vec![];
        let mut rest = runs.into_iter().peekable();
        while rest.peek().is_some() {
            groups.push(rest.by_ref().take(MAX_FAN_IN).collect());
        }
        let next = std::sync::atomic::AtomicUsize::new(0);
        let results: Vec<std::io::Result<Vec<(usize, Run)>>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads.max(1))
                .map(|_| {
                    let (groups, next) = (&groups, &next);
                    s.spawn(move || -> std::io::Result<Vec<(usize, Run)>> {
                        let mut out = vec![];
                        loop {
                            let g = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(group) = groups.get(g) else { break };
                            let m = merge(group, KeyRange::ALL, SPILL_BATCH_ROWS)?;
                            let Some(schema) = m.schema.clone() else {
                                continue;
                            };
                            let path = scratch.join(format!("merged-{pass}-{g}.arrow"));
                            let first_keys = spill_from(&path, &schema, m)?;
                            out.push((g, Run::File { path, first_keys }));
                        }
                        Ok(out)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(std::io::Error::other("a merge thread panicked")))
                })
                .collect()
        });
        for g in &groups {
            for r in g {
                if let Run::File { path, .. } = r {
                    let _ = std::fs::remove_file(path);
                }
            }
        }
        let mut merged = vec![];
        for r in results {
            merged.extend(r?);
        }
        merged.sort_by_key(|(g, _)| *g);
        runs = merged.into_iter().map(|(_, r)| r).collect();
        pass += 1;
    }
    Ok(runs)
}

/// Batches of one run, in order.
type RunBatches = Box<dyn Iterator<Item = std::io::Result<RecordBatch>> + Send>;

/// The batches of a run clipped to `range`.
fn open(run: &Run, range: KeyRange) -> std::io::Result<RunBatches> {
    let batches: RunBatches = match run {
        Run::Memory(b) => Box::new(b.clone().into_iter().map(Ok)),
        Run::File { path, first_keys } => {
            // Batch i holds keys from first_keys[i] to first_keys[i + 1]: start at the last
            // batch that begins before `from`.
            let start = first_keys
                .partition_point(|&k| k < range.from)
                .saturating_sub(1);
            Box::new(super::spill::read(path, start)?)
        }
    };
    Ok(Box::new(
        batches
            .map(move |b| b.map(|b| clip(b, range)))
            .take_while(|b| !matches!(b, Ok(Clipped::Past)))
            .filter_map(|b| match b {
                Ok(Clipped::Rows(b)) => Some(Ok(b)),
                Ok(_) => None,
                Err(e) => Some(Err(e)),
            }),
    ))
}

enum Clipped {
    Before,
    Rows(RecordBatch),
    Past,
}

/// The rows of a sorted batch within `range`.
fn clip(b: RecordBatch, range: KeyRange) -> Clipped {
    let keys = key_column(&b);
    let k = keys.values();
    if k.is_empty() || k[k.len() - 1] < range.from {
        return Clipped::Before;
    }
    if k[0] >= range.to {
        return Clipped::Past;
    }
    let lo = k.partition_point(|&x| x < range.from);
    let hi = k.partition_point(|&x| x < range.to);
    if lo == 0 && hi == k.len() {
        Clipped::Rows(b)
    } else {
        Clipped::Rows(b.slice(lo, hi - lo))
    }
}

struct Cursor {
    batches: RunBatches,
    /// Index of the current batch in the merger's `slots`.
    slot: usize,
    row: usize,
    len: usize,
    keys: UInt64Array,
}

/// Streams the rows of all runs in key order, `out_rows` at a time (the key still column 0).
pub struct Merge {
    cursors: Vec<Cursor>,
    heap: BinaryHeap<Reverse<(u64, u32)>>,
    slots: Vec<RecordBatch>,
    picks: Vec<(usize, usize)>,
    out_rows: usize,
    schema: Option<SchemaRef>,
}

/// Streams the rows of `runs` within `range` in key order, `out_rows` at a time (the key
/// still column 0). Several merges may read the same runs (different ranges) at once.
pub fn merge(runs: &[Run], range: KeyRange, out_rows: usize) -> std::io::Result<Merge> {
    let mut m = Merge {
        cursors: Vec::new(),
        heap: BinaryHeap::new(),
        slots: Vec::new(),
        picks: Vec::with_capacity(out_rows),
        out_rows,
        schema: None,
    };
    for run in runs {
        let mut batches = open(run, range)?;
        if let Some(first) = next_nonempty(&mut batches)? {
            let i = m.cursors.len();
            m.schema.get_or_insert_with(|| first.schema());
            let keys = key_column(&first);
            m.heap.push(Reverse((keys.value(0), i as u32)));
            m.slots.push(first.clone());
            m.cursors.push(Cursor {
                batches,
                slot: m.slots.len() - 1,
                row: 0,
                len: first.num_rows(),
                keys,
            });
        }
    }
    Ok(m)
}

fn next_nonempty(b: &mut RunBatches) -> std::io::Result<Option<RecordBatch>> {
    for batch in b.by_ref() {
        let batch = batch?;
        if batch.num_rows() > 0 {
            return Ok(Some(batch));
        }
    }
    Ok(None)
}

fn key_column(b: &RecordBatch) -> UInt64Array {
    b.column(0)
        .as_any()
        .downcast_ref::<UInt64Array>()
        .expect("column 0 of a run is the key")
        .clone()
}

impl Merge {
    fn emit(&mut self) -> std::io::Result<RecordBatch> {
        let schema = self.schema.clone().expect("a merge with rows has a schema");
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        for c in 0..schema.fields().len() {
            let arrays: Vec<&dyn Array> = self.slots.iter().map(|s| s.column(c).as_ref()).collect();
            columns.push(
                arrow::compute::interleave(&arrays, &self.picks).map_err(std::io::Error::other)?,
            );
        }
        let out = RecordBatch::try_new(schema, columns).map_err(std::io::Error::other)?;
        self.picks.clear();
        // Keep only the batches cursors still point into, renumbered.
        let mut kept = Vec::with_capacity(self.cursors.len());
        for c in &mut self.cursors {
            if c.row < c.len {
                kept.push(self.slots[c.slot].clone());
                c.slot = kept.len() - 1;
            }
        }
        self.slots = kept;
        Ok(out)
    }

    fn step(&mut self) -> std::io::Result<Option<RecordBatch>> {
        while let Some(&Reverse((_, run))) = self.heap.peek() {
            let c = &mut self.cursors[run as usize];
            self.picks.push((c.slot, c.row));
            c.row += 1;
            if c.row < c.len {
                let next = c.keys.value(c.row);
                // Replacing the top sifts it down when the guard drops.
                *self.heap.peek_mut().expect("peeked above") = Reverse((next, run));
            } else {
                self.heap.pop();
                if let Some(b) = next_nonempty(&mut c.batches)? {
                    c.keys = key_column(&b);
                    c.row = 0;
                    c.len = b.num_rows();
                    self.slots.push(b);
                    c.slot = self.slots.len() - 1;
                    self.heap.push(Reverse((c.keys.value(0), run)));
                }
            }
            if self.picks.len() >= self.out_rows {
                return self.emit().map(Some);
            }
        }
        if self.picks.is_empty() {
            Ok(None)
        } else {
            self.emit().map(Some)
        }
    }
}

impl Iterator for Merge {
    type Item = std::io::Result<RecordBatch>;
    fn next(&mut self) -> Option<Self::Item> {
        self.step().transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merges_more_runs_than_the_fan_in_in_passes() {
        use arrow::array::UInt64Array;
        let dir = tempfile::tempdir().unwrap();
        let schema = std::sync::Arc::new(arrow::datatypes::Schema::new(vec![
            arrow::datatypes::Field::new("k", arrow::datatypes::DataType::UInt64, false),
        ]));
        let runs: Vec<Run> = (0..MAX_FAN_IN as u64 * 2 + 7)
            .map(|r| {
                let keys: Vec<u64> = (0..50u64).map(|i| i * 1000 + r).collect();
                let b = RecordBatch::try_new(
                    schema.clone(),
                    vec![std::sync::Arc::new(UInt64Array::from(keys))],
                )
                .unwrap();
                Run::Memory(vec![b.slice(0, 20), b.slice(20, 30)])
            })
            .collect();
        let n = runs.len() as u64 * 50;
        let mut all = vec![];
        let runs = reduce(runs, dir.path(), 2).unwrap();
        assert!(runs.len() <= MAX_FAN_IN);
        let ranges = split(&runs, 2);
        assert_eq!(ranges.len(), 2);
        for b in ranges.iter().flat_map(|r| merge(&runs, *r, 64).unwrap()) {
            let b = b.unwrap();
            let k = b.column(0).as_any().downcast_ref::<UInt64Array>().unwrap();
            all.extend(k.values().iter().copied());
        }
        assert_eq!(all.len() as u64, n);
        assert!(all.windows(2).all(|w| w[0] <= w[1]));
        // Only the longer runs are left.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), runs.len());
    }
}
