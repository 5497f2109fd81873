//! What became of each source of an ingest command or pipeline run.

use serde::Serialize;
use std::path::Path;

/// The status of one source (a file, or a frame of a sequence).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceStatus {
    /// Read; rows committed.
    Ingested,
    /// Read; nothing in it to commit (recorded so that it is not read again).
    Empty,
    /// Not usable; its `sources` row and a quarantine row say why (or, for a file that
    /// cannot even be read, only this report).
    Rejected,
    /// Its content is in the archive already: nothing written.
    Skipped,
    /// Same path, size and mtime as an archived file: not read.
    Unchanged,
    /// Still being written (or younger than the settle time): left for the next run.
    Unsettled,
    /// In a sequence folder but not a frame (an image without a frame number among numbered
    /// frames): listed, never read.
    Ignored,
    /// Dry run: content not in the archive, path new.
    New,
    /// Dry run: content not in the archive under a path that is.
    Changed,
}

impl SourceStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            SourceStatus::Ingested => "ingested",
            SourceStatus::Empty => "empty",
            SourceStatus::Rejected => "rejected",
            SourceStatus::Skipped => "skipped",
            SourceStatus::Unchanged => "unchanged",
            SourceStatus::Unsettled => "unsettled",
            SourceStatus::Ignored => "ignored",
            SourceStatus::New => "new",
            SourceStatus::Changed => "changed",
        }
    }

    /// Something of the source is committed (rows, quarantine or its rejection).
    pub fn writes(self) -> bool {
        matches!(
            self,
            SourceStatus::Ingested | SourceStatus::Empty | SourceStatus::Rejected
        )
    }

    /// Already in the archive (by content or by path, size and mtime).
    pub fn already_archived(self) -> bool {
        matches!(self, SourceStatus::Skipped | SourceStatus::Unchanged)
    }
}

impl From<crate::archive::SourceOutcome> for SourceStatus {
    fn from(o: crate::archive::SourceOutcome) -> Self {
        match o {
            crate::archive::SourceOutcome::Ingested => SourceStatus::Ingested,
            crate::archive::SourceOutcome::Empty => SourceStatus::Empty,
            crate::archive::SourceOutcome::Rejected => SourceStatus::Rejected,
            crate::archive::SourceOutcome::Copy => SourceStatus::Skipped,
        }
    }
}

impl std::fmt::Display for SourceStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

/// What became of one source of an ingest command or pipeline run.
#[derive(Debug, Clone, Serialize)]
pub struct SourceReport {
    /// The pipeline source the file belongs to (none for `florarch ingest`).
    pub source: Option<String>,
    pub path: String,
    pub sha256: Option<String>,
    pub status: SourceStatus,
    pub format: Option<String>,
    /// The data table the source's reader writes.
    pub table: &'static str,
    pub rows: u64,
    pub quarantined: u64,
    pub error: Option<String>,
    /// For skipped and unchanged files: the archive version that recorded them, and as what.
    pub already_in: Option<String>,
    pub seconds: f64,
}

impl SourceReport {
    pub fn new(source: Option<&str>, path: &Path, table: &'static str) -> Self {
        SourceReport {
            source: source.map(String::from),
            path: path.display().to_string(),
            sha256: None,
            status: SourceStatus::Rejected,
            format: None,
            table,
            rows: 0,
            quarantined: 0,
            error: None,
            already_in: None,
            seconds: 0.0,
        }
    }

    /// The file was read and something of it is committed (rows, quarantine or its rejection).
    pub fn writes(&self) -> bool {
        self.status.writes()
    }

    /// Marks the source as in the archive already (`known` recorded it).
    pub fn skipped(&mut self, known: &crate::archive::KnownSource, how: &str) {
        self.status = SourceStatus::Skipped;
        self.sha256 = Some(known.sha256.clone());
        self.already_in = Some(format!(
            "archive version {} as {} ({}{how})",
            known.archive_version, known.path, known.status
        ));
    }
}

/// What an ingest command did.
#[derive(Debug, Clone, Serialize)]
pub struct IngestReport {
    /// The archive version committed (none when every file was already in the archive).
    pub archive_version: Option<u64>,
    pub sources: Vec<SourceReport>,
    pub repaired: Vec<String>,
}

/// True when some file was rejected or some record quarantined (exit status 1).
pub fn has_rejections(sources: &[SourceReport]) -> bool {
    sources
        .iter()
        .any(|s| s.status == SourceStatus::Rejected || s.quarantined > 0)
}

impl IngestReport {
    pub fn has_rejections(&self) -> bool {
        has_rejections(&self.sources)
    }
}
