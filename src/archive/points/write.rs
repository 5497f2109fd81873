//! The write phase: a source's sorted runs merged in key order into `points` data files.

use super::block::{self, SharedColumns};
use super::order::{self, Run};
use super::{group, SortedPoints};
use crate::archive::datafile::{DataFileWriter, WrittenFile};
use crate::archive::layout::FileSink;
use crate::archive::{ArchiveError, Result};
use crate::schema::TableSchema;

/// Rows per row group of `points` (16 Ki): a box of 1 % of a scan's volume then reads 1-4 %
/// of its rows, not the 4-26 % that groups of 1 Mi rows cost (64 Ki: 1-9 %; `cargo bench
/// --bench growth`). Scans are dense near the scanner and sparse far off: a group of a fixed
/// row count covers a large cell where points are sparse, so groups must be small.
pub const POINTS_GROUP_ROWS: usize = 1 << 14;

/// Rows per data file (1 Mi): files stay few for the Delta log and engines that skip by file.
const FILE_ROWS: u64 = 1 << 20;

/// Rows per row group: `POINTS_GROUP_ROWS`, or `FLORARCH_ROW_GROUP_ROWS` when set.
pub fn points_group_rows() -> usize {
    if std::env::var_os("FLORARCH_ROW_GROUP_ROWS").is_some() {
        crate::archive::row_group_rows()
    } else {
        POINTS_GROUP_ROWS
    }
}

/// Rows per batch of the merge (a batch of all columns stays within a core's 2 MiB cache
/// while it is encoded; 65,536 measured no faster and held 25 MiB more).
const POINTS_BATCH_ROWS: usize = 16_384;

/// Merges `points` in key order into data files of `table` in `partition`, every row naming
/// `source_sha256`: the key space is cut in parts of about equal rows, merged and written in
/// parallel, one file per row group. The scratch runs are removed when this returns.
pub(crate) fn write_sorted(
    files: &FileSink,
    table: &TableSchema,
    partition: &[(String, String)],
    source_sha256: &str,
    points: SortedPoints,
) -> Result<Vec<WrittenFile>> {
    let SortedPoints {
        runs,
        scratch,
        threads,
    } = points;
    let sort_err = |e: std::io::Error| ArchiveError::io(&scratch.0, e);
    crate::util::release_free_memory();
    let runs = order::reduce(runs, &scratch.0, threads).map_err(sort_err)?;
    crate::util::release_free_memory();
    let ranges = order::split(&runs, threads);
    let encoders = (threads / ranges.len()).max(1);
    let out = File {
        files,
        table,
        partition,
        sha: source_sha256,
        encoders,
    };
    let written: Vec<Result<Vec<WrittenFile>>> = std::thread::scope(|s| {
        let handles: Vec<_> = ranges
            .iter()
            .map(|range| {
                let (runs, out, scratch) = (&runs, &out, &scratch.0);
                s.spawn(move || write_range(out, runs, *range, scratch))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(ArchiveError::Worker("a points writer panicked".into()))
                })
            })
            .collect()
    });
    let mut all = Vec::new();
    for w in written {
        all.extend(w?);
    }
    Ok(all)
}

/// What every file of one source shares.
struct File<'a> {
    files: &'a FileSink,
    table: &'a TableSchema,
    partition: &'a [(String, String)],
    sha: &'a str,
    encoders: usize,
}

/// Merges the rows of `runs` in `range` and writes them as data files, one per row group.
fn write_range(
    out: &File<'_>,
    runs: &[Run],
    range: order::KeyRange,
    scratch: &std::path::Path,
) -> Result<Vec<WrittenFile>> {
    let sort_err = |e: std::io::Error| ArchiveError::io(scratch, e);
    let mut files = Files {
        out,
        shared: SharedColumns::new(out.sha, POINTS_BATCH_ROWS),
        file: None,
        in_group: false,
        file_rows: FILE_ROWS,
        written: vec![],
    };
    let mut groups = group::Grouper::new(points_group_rows());
    let mut cut = vec![];
    for rows in order::merge(runs, range, POINTS_BATCH_ROWS).map_err(sort_err)? {
        groups.push(rows.map_err(sort_err)?, &mut cut);
        files.take(cut.drain(..))?;
    }
    groups.finish(&mut cut);
    files.take(cut.drain(..))?;
    if let Some(w) = files.file.take() {
        files.written.push(w.finish()?);
    }
    Ok(files.written)
}

/// Grouped rows into data files: row groups as the grouper cuts them, a new file once one
/// holds `file_rows` (so a timestep is a few files whose Delta statistics still prune).
struct Files<'a> {
    out: &'a File<'a>,
    shared: SharedColumns,
    file: Option<DataFileWriter>,
    in_group: bool,
    file_rows: u64,
    written: Vec<WrittenFile>,
}

impl Files<'_> {
    fn take(&mut self, cut: impl Iterator<Item = group::Out>) -> Result<()> {
        for o in cut {
            match o {
                group::Out::Rows(rows) => {
                    if self.file.is_none() {
                        let mut w = self.out.files.create(self.out.table, self.out.partition)?;
                        w.set_constant("source_sha256", self.out.sha)?;
                        self.file = Some(w);
                    }
                    let w = self.file.as_mut().expect("created above");
                    if !self.in_group {
                        w.begin_group(self.out.encoders)?;
                        self.in_group = true;
                    }
                    let batch =
                        block::file_batch(w.schema(), &rows, self.out.sha, &mut self.shared)
                            .map_err(|e| ArchiveError::Rows {
                                table: self.out.table.name.clone(),
                                message: e.to_string(),
                            })?;
                    w.write(&batch)?;
                }
                group::Out::EndGroup => {
                    if let Some(w) = self.file.as_mut() {
                        if self.in_group {
                            w.end_group()?;
                            self.in_group = false;
                        }
                        if w.rows() >= self.file_rows {
                            let w = self.file.take().expect("open");
                            self.written.push(w.finish()?);
                        }
                    }
                }
            }
        }
        Ok(())
    }
}
