//! Ingest: readers (one module per format) and the one driver that runs them into one archive
//! commit with lineage, idempotence and quarantine.
//!
//! There are two shapes of source and one contract for each, both run by [`driver`]:
//! - a file ([`Reader`]: sensor logs, E57, LAS/LAZ) streams [`Chunk`]s — rows for a table, or
//!   records it rejects — in bounded memory; readers never choose files, encodings or row
//!   order of the archive (the archive's sinks do: `archive::points::PointSink`, row groups
//!   per day in `archive::groups`, layouts in `archive::layout`);
//! - a sequence folder ([`FrameReader`]: markers with their force log, stems with their
//!   baseline), whose frames are sources of their own, gives the rows of each new frame.
//!
//! The driver hashes each source, skips content already in the archive, leaves files still
//! being written, writes each source through its own stage so that a source that fails is
//! committed not at all (its rejection goes to quarantine with its reason), and the caller
//! commits once for the whole command. What files and frames share (the checks by stat,
//! acceptance, the archived rows a reader resumes from) is [`sources`]; the driver's file
//! path and [`frames`] both build on it, and neither calls back into the other's internals.
//! Ingest reads archived rows through `query` (below it) and draws nothing (`render` does).

pub(crate) mod csvcells;
pub mod driver;
pub mod frames;
pub mod growth_events;
pub(crate) mod lines;
pub mod markers;
pub mod pointcloud;
pub(crate) mod quarantine;
pub mod report;
pub mod sensors;
pub mod settings;
pub mod sources;
pub mod stems;

use crate::util::sha256_file;
use arrow::array::RecordBatch;
use std::path::{Path, PathBuf};

pub use driver::{ingest_inputs, AnyReader, Input};
pub use frames::{Companion, FrameFile, FrameReader, FrameRows};
pub use quarantine::Rejected;
pub use report::{has_rejections, IngestReport, SourceReport, SourceStatus};
pub use sources::Checks;

/// A reader's error: the file and the place in it (line, byte offset, scan, frame).
#[derive(Debug, thiserror::Error)]
#[error("{path}: {place}: {message}")]
pub struct IngestError {
    pub path: String,
    pub place: String,
    pub message: String,
}

impl IngestError {
    pub fn new(path: &Path, place: impl Into<String>, message: impl Into<String>) -> Self {
        IngestError {
            path: path.display().to_string(),
            place: place.into(),
            message: message.into(),
        }
    }
}

/// What a reader yields.
pub enum Chunk {
    /// Rows for a table, matching its schema.
    Rows {
        table: &'static str,
        batch: RecordBatch,
    },
    /// A record the reader could not use; it goes to quarantine with its reason.
    Rejected(Rejected),
    /// A whole row group the reader ordered itself (string columns as dictionary codes, the
    /// source's column left to the driver; see `archive::datafile::ColumnGroup`), written by
    /// the archive into the table's file of its partition as `archive::layout` says.
    Group {
        table: &'static str,
        group: crate::archive::datafile::ColumnGroup,
    },
    /// A source's points, collected through the archive's [`crate::archive::points::PointSink`]
    /// (which keeps them in curve order), for `table` in `partition` (column, value).
    Points {
        table: &'static str,
        partition: Vec<(String, String)>,
        points: crate::archive::points::SortedPoints,
    },
}

/// What a reader knows about the file it reads.
#[derive(Debug, Clone, Default)]
pub struct SourceContext {
    pub path: PathBuf,
    pub sha256: String,
    /// The archived rows the reader asked for ([`Reader::prior`]), if the archive has any
    /// in the reader's partition.
    pub prior_rows: Option<std::sync::Arc<polars::prelude::DataFrame>>,
    /// A folder for a reader's temporary files (on the archive's file system), if any.
    pub scratch: Option<PathBuf>,
    /// The sha256 being computed alongside the read (then `sha256` is empty until the read
    /// ends): see [`SourceContext::sha256`].
    pub pending_sha256: Option<std::sync::Arc<PendingHash>>,
}

/// Archived rows a reader asks for before it reads: the records a file may repeat from
/// earlier files (a sensor log split at midnight), or where a tracker resumes (a sequence's
/// last frame) — the rows of `table` matching `filter`, with `columns`.
#[derive(Clone)]
pub struct PriorQuery {
    pub table: &'static str,
    pub filter: polars::prelude::Expr,
    pub columns: Vec<&'static str>,
    /// An Int64 column and the bounds (inclusive) the filter keeps its rows within: files
    /// whose Delta statistics lie outside are not opened, so the cost of the lookup follows
    /// the rows it may find, not the table's history.
    pub within: Option<(&'static str, i64, i64)>,
}

/// One file format.
/// A reader is shared with the thread that runs it, so it is `Sync` and its chunks `Send`.
pub trait Reader: Sync {
    /// The kind of record (ultrasonic, e57, ...), as given to `ingest`.
    fn kind(&self) -> &str;
    /// The data table the reader writes (named in quarantine rows of rejected files).
    fn table(&self) -> &'static str;
    /// The format recognised in the file, e.g. `hcsr04-wide-csv`. Called before `read`.
    fn detect(&self, ctx: &SourceContext) -> Result<String, IngestError>;
    /// The partition of [`Reader::table`] (column, value) in which files of this reader may
    /// repeat records of earlier files; None for formats whose files never overlap. Only
    /// when that partition holds files does the driver ask for [`Reader::prior`].
    fn overlap(&self) -> Option<(&'static str, String)> {
        None
    }
    /// The archived rows this file may repeat; the driver looks them up in the partition of
    /// [`Reader::overlap`] and passes them in [`SourceContext::prior_rows`]. None: none.
    fn prior(&self, _ctx: &SourceContext) -> Result<Option<PriorQuery>, IngestError> {
        Ok(None)
    }
    /// Streams the file's chunks. An `Err` item rejects the whole file.
    fn read<'a>(&'a self, ctx: &'a SourceContext) -> Result<Chunks<'a>, IngestError>;
    /// True for readers that decode for long before they need the file's sha256 (through
    /// [`SourceContext::sha256`]): the file is then hashed on another thread meanwhile.
    fn hashes_alongside(&self) -> bool {
        false
    }
}

/// The chunks of one file, in order.
pub type Chunks<'a> = Box<dyn Iterator<Item = Result<Chunk, IngestError>> + Send + 'a>;

pub(crate) fn file_state(m: &std::fs::Metadata) -> (u64, Option<i64>) {
    let mtime = m
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i64);
    (m.len(), mtime)
}

/// (sha256, bytes) of a file, or why it could not be read (shared by the threads that wait).
pub type HashResult = Result<(String, u64), std::sync::Arc<std::io::Error>>;

/// A file's sha256 computed on a thread of its own, for readers that decode for long before
/// they need it ([`Reader::hashes_alongside`]).
#[derive(Debug, Default)]
pub struct PendingHash {
    result: std::sync::Mutex<Option<HashResult>>,
    ready: std::sync::Condvar,
}

impl PendingHash {
    pub(crate) fn start(path: &Path) -> std::sync::Arc<PendingHash> {
        let pending = std::sync::Arc::new(PendingHash::default());
        let (p, path) = (pending.clone(), path.to_path_buf());
        std::thread::spawn(move || {
            let r = sha256_file(&path).map_err(std::sync::Arc::new);
            *p.result.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            p.ready.notify_all();
        });
        pending
    }

    /// The hash if it is ready (not waiting).
    pub fn try_get(&self) -> Option<HashResult> {
        self.result
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The sha256 as a value known later (see `archive::datafile::LateString`).
    pub fn late(self: std::sync::Arc<Self>) -> crate::archive::datafile::LateString {
        std::sync::Arc::new(move |wait| {
            let r = if wait {
                Some(self.wait())
            } else {
                self.try_get()
            };
            r.map(|r| r.map(|h| h.0))
        })
    }

    /// Waits for the hash: (sha256, bytes).
    pub fn wait(&self) -> HashResult {
        let mut r = self.result.lock().unwrap_or_else(|e| e.into_inner());
        while r.is_none() {
            r = self.ready.wait(r).unwrap_or_else(|e| e.into_inner());
        }
        r.clone().expect("set above")
    }
}

impl SourceContext {
    /// The file's sha256 (waiting for it if it is being computed alongside the read).
    pub fn sha256(&self) -> Result<String, IngestError> {
        match &self.pending_sha256 {
            Some(p) if self.sha256.is_empty() => p
                .wait()
                .map(|h| h.0)
                .map_err(|e| IngestError::new(&self.path, "file", format!("cannot hash: {e}"))),
            _ => Ok(self.sha256.clone()),
        }
    }
}
