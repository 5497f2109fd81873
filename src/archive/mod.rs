//! The archive: one Delta Lake table per kind of record, and an archive log that pins the
//! Delta version of every table at each archive version.
//!
//! Layout of an archive folder:
//!
//! ```text
//! <archive>/florarch-archive.json     marker: format, id, creation time
//! <archive>/_archive_log/<20 digits>.json   one archive version each, written last
//! <archive>/_archive_log/_head        the newest version, a hint (see `log`)
//! <archive>/.florarch.lock            the writer lock (flock), held by one writer at a time
//! <archive>/<table>/_delta_log/...    a Delta table per schema in schemas/
//! ```
//!
//! An archive version is visible only once its log entry exists; the entry is created with
//! put-if-absent (hard link), so it appears whole or not at all. Table versions a killed
//! writer left behind are never pinned, so readers never see them, and the next writer
//! restores those tables to their pinned versions before it writes ([`txn`]).

pub(crate) mod claim;
pub(crate) mod coded;
mod column_group;
mod compaction;
pub(crate) mod crash;
pub(crate) mod datafile;
pub(crate) mod delta;
pub mod export;
mod file_stats;
mod groups;
pub(crate) mod layout;
pub mod lineage;
pub(crate) mod lock;
pub mod log;
pub mod maintain;
pub mod manifest;
pub mod points;
pub mod remote;
pub mod snapshot;
mod stage;
pub(crate) mod store;
pub mod tags;
pub mod txn;
mod unloaded;
pub mod verify;

pub use lineage::KnownSource;
pub use log::{FileRecord, LogEntry, SourceRef, TablePin};
pub use maintain::{compact, repair, CompactReport, Repaired};
pub use snapshot::{AsOf, Snapshot};
pub use txn::{
    retryable, row_group_rows, SourceOutcome, SourceRecord, Stage, Txn, TxnOptions,
    CONFLICT_RETRIES,
};

use crate::schema::{SchemaError, SchemaSet};
use lock::WriterLock;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use url::Url;

/// Errors of the archive layer. Each names the archive, table or file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    #[error("{0} is not a florarch archive (no florarch-archive.json); create one with `florarch init --archive {0}`")]
    NotAnArchive(String),
    #[error("archive {path} is busy: {holder}; try again later or raise --lock-timeout")]
    Busy { path: String, holder: String },
    #[error("archive {path}: conflict: {message}")]
    Conflict { path: String, message: String },
    #[error("archive log entry {file} is unreadable: {message}")]
    CorruptLog { file: String, message: String },
    #[error("table {table}: {message}")]
    Delta { table: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Schema(#[from] SchemaError),
    #[error("archive version {asked} does not exist (versions 0..={latest})")]
    NoSuchVersion { asked: u64, latest: u64 },
    #[error("no archive version was committed at or before {0}")]
    NoVersionAt(String),
    /// A table this archive's schemas do not have (or that the writer has not opened).
    #[error("unknown table {0}")]
    UnknownTable(String),
    /// Rows that do not fit their table's columns (a reader's or model's fault).
    #[error("table {table}: the rows do not fit its schema: {message}")]
    Rows { table: String, message: String },
    /// Archived rows that could not be read back (a query over the archive's own files).
    #[error("{what}: {message}")]
    Read { what: String, message: String },
    /// A data file could not be laid out or written (the Parquet writer's error).
    #[error("table {table}: writing a data file: {message}")]
    Write { table: String, message: String },
    /// A worker of the writer stopped or panicked.
    #[error("a writer thread failed: {0}")]
    Worker(String),
    /// The object store of an archive in a bucket failed or refused a request.
    #[error("archive {url}: {message}")]
    Remote { url: String, message: String },
    /// The bucket no longer holds what this machine's mirror took from it: versions were
    /// removed or replaced behind florarch's back. Nothing is re-published or dropped.
    #[error("archive {url}: {message}")]
    Diverged { url: String, message: String },
    /// The archive or a request to it is not usable as it stands.
    #[error("{0}")]
    Invalid(String),
}

impl ArchiveError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        ArchiveError::Io {
            path: path.display().to_string(),
            source,
        }
    }
    pub(crate) fn delta(table: &str, e: impl std::fmt::Display) -> Self {
        ArchiveError::Delta {
            table: table.to_string(),
            message: e.to_string(),
        }
    }
}

pub type Result<T, E = ArchiveError> = std::result::Result<T, E>;

const MARKER: &str = "florarch-archive.json";
const FORMAT: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Marker {
    format: u32,
    archive_id: String,
    created: String,
    /// Of an archive in a bucket: what `init` found of the server's conditional writes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    conditional_writes: Option<remote::Probe>,
}

/// An archive folder and the schemas its tables follow.
#[derive(Debug, Clone)]
pub struct Archive {
    /// The archive's folder: for an archive in a bucket, its mirror on this machine.
    root: PathBuf,
    schemas: SchemaSet,
    remote: Option<Arc<remote::Remote>>,
}

impl Archive {
    /// Opens an existing archive with the embedded schemas.
    pub fn open(root: impl AsRef<Path>) -> Result<Archive> {
        Self::open_with_schemas(root, SchemaSet::embedded().clone())
    }

    /// Opens an existing archive whose tables follow `schemas` (newer schema versions are
    /// applied by the next writer as added nullable columns).
    pub fn open_with_schemas(root: impl AsRef<Path>, schemas: SchemaSet) -> Result<Archive> {
        if let Some(remote) = connect(root.as_ref())? {
            return Self::open_remote(remote, schemas);
        }
        Self::open_local(root.as_ref(), schemas)
    }

    /// An archive in a bucket: its mirror brought up to date (unless a writer sharing the
    /// mirror is at work: it is then read as it stands), then opened.
    fn open_remote(remote: Arc<remote::Remote>, schemas: SchemaSet) -> Result<Archive> {
        let tables: Vec<String> = schemas.iter().map(|s| s.name.clone()).collect();
        match WriterLock::acquire(remote.mirror(), "pull", std::time::Duration::ZERO) {
            Ok(_lock) => remote.pull(&tables, false)?,
            Err(ArchiveError::Busy { .. }) => {
                tracing::info!(
                    "{}: a writer on this machine is at work; reading the mirror as it stands",
                    remote.url()
                )
            }
            Err(e) => return Err(e),
        }
        let mut archive = Self::open_local(remote.mirror(), schemas).map_err(|e| match e {
            ArchiveError::NotAnArchive(_) => ArchiveError::NotAnArchive(remote.url().to_string()),
            e => e,
        })?;
        archive.remote = Some(remote);
        Ok(archive)
    }

    fn open_local(root: &Path, schemas: SchemaSet) -> Result<Archive> {
        let root = absolute(root)?;
        let marker_path = root.join(MARKER);
        let text = match std::fs::read_to_string(&marker_path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ArchiveError::NotAnArchive(root.display().to_string()))
            }
            Err(e) => return Err(ArchiveError::io(&marker_path, e)),
        };
        let marker: Marker = serde_json::from_str(&text).map_err(|e| {
            ArchiveError::Invalid(format!(
                "{}: not a valid archive marker: {e}",
                marker_path.display()
            ))
        })?;
        if marker.format != FORMAT {
            return Err(ArchiveError::Invalid(format!(
                "{}: archive format {} is not supported by this florarch (format {FORMAT})",
                marker_path.display(),
                marker.format
            )));
        }
        Ok(Archive {
            root,
            schemas,
            remote: None,
        })
    }

    /// Makes `root` (a new or empty folder) an archive folder without any version yet: what
    /// `init` and `export` start from.
    pub(crate) fn create_folder(root: &Path, schemas: SchemaSet) -> Result<Archive> {
        Self::create_folder_probed(root, schemas, None)
    }

    /// As [`Archive::create_folder`], the marker recording what a probe found of the
    /// bucket's server (a mirror's folder).
    fn create_folder_probed(
        root: &Path,
        schemas: SchemaSet,
        conditional_writes: Option<remote::Probe>,
    ) -> Result<Archive> {
        let root = absolute(root)?;
        check_path_is_usable(&root)?;
        std::fs::create_dir_all(&root).map_err(|e| ArchiveError::io(&root, e))?;
        // florarch's own lock and mirror state (an archive in a bucket) do not count.
        let nonempty = std::fs::read_dir(&root)
            .map_err(|e| ArchiveError::io(&root, e))?
            .flatten()
            .any(|e| !e.file_name().to_string_lossy().starts_with(".florarch"));
        if nonempty {
            return Err(ArchiveError::Invalid(format!(
                "{} is not empty and not an archive; an archive is made in an empty or new folder",
                root.display()
            )));
        }
        let marker = Marker {
            format: FORMAT,
            archive_id: uuid::Uuid::new_v4().to_string(),
            created: chrono::Utc::now().to_rfc3339(),
            conditional_writes,
        };
        let marker_path = root.join(MARKER);
        let text = serde_json::to_string_pretty(&marker).expect("marker serialises");
        std::fs::write(&marker_path, text).map_err(|e| ArchiveError::io(&marker_path, e))?;
        Archive::open_local(&root, schemas)
    }

    /// A new archive without any version yet at `dest`, a new or empty folder or a bucket
    /// prefix that holds no archive: where `export` writes.
    pub(crate) fn create_destination(dest: &Path, schemas: SchemaSet) -> Result<Archive> {
        let Some(remote) = connect(dest)? else {
            return Archive::create_folder(dest, schemas);
        };
        let tables: Vec<String> = schemas.iter().map(|s| s.name.clone()).collect();
        remote.pull(&tables, false)?;
        if remote.mirror().join(MARKER).exists() {
            return Err(ArchiveError::Invalid(format!(
                "{} holds an archive already; export to a new prefix",
                remote.url()
            )));
        }
        let probe = remote.probe_conditional_writes()?;
        let mut out = Archive::create_folder_probed(remote.mirror(), schemas, Some(probe))?;
        out.remote = Some(remote);
        Ok(out)
    }

    /// Creates an archive (or finishes creating one an earlier `init` left half-done) and
    /// commits archive version 0 with every table empty. Returns the archive and whether it
    /// was created now (false: it already had a committed version).
    pub async fn init(root: impl AsRef<Path>, command: &str) -> Result<(Archive, bool)> {
        Self::init_with_schemas(root, SchemaSet::embedded().clone(), command).await
    }

    pub async fn init_with_schemas(
        root: impl AsRef<Path>,
        schemas: SchemaSet,
        command: &str,
    ) -> Result<(Archive, bool)> {
        let remote = connect(root.as_ref())?;
        if let Some(r) = &remote {
            let tables: Vec<String> = schemas.iter().map(|s| s.name.clone()).collect();
            let _lock =
                WriterLock::acquire(r.mirror(), command, std::time::Duration::from_secs(60))?;
            r.pull(&tables, false)?;
        }
        let root = match &remote {
            Some(r) => r.mirror().to_path_buf(),
            None => absolute(root.as_ref())?,
        };
        let mut archive = if root.join(MARKER).exists() {
            Archive::open_local(&root, schemas)?
        } else {
            // A new archive in a bucket first finds what the server's creates are.
            let probe = match &remote {
                Some(r) => Some(r.probe_conditional_writes()?),
                None => None,
            };
            Archive::create_folder_probed(&root, schemas, probe)?
        };
        archive.remote = remote;
        let txn = Txn::begin_init(&archive, command).await?;
        let created = txn.is_some();
        if let Some(txn) = txn {
            txn.commit().await?;
        }
        Ok((archive, created))
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The bucket this archive lives in, when it is not a local folder.
    pub fn remote(&self) -> Option<&Arc<remote::Remote>> {
        self.remote.as_ref()
    }

    /// The archive as its users name it: the folder, or the bucket's URL.
    pub fn name(&self) -> String {
        match &self.remote {
            Some(r) => r.url().to_string(),
            None => self.root.display().to_string(),
        }
    }

    /// Where an engine reading this archive finds `path` (a file of the archive's folder):
    /// its absolute local path, or its URL in the bucket.
    pub fn uri_of(&self, path: &Path) -> String {
        match self
            .remote
            .as_ref()
            .and_then(|r| Some((r, r.rel_of(path)?)))
        {
            Some((r, rel)) => r.uri_of(&rel),
            None => path.display().to_string(),
        }
    }

    /// Where this archive's claims are: its log folder, or its bucket.
    pub(crate) fn claims_at(&self) -> claim::ClaimsAt {
        match &self.remote {
            None => claim::ClaimsAt::Local(self.log_dir()),
            Some(r) => claim::ClaimsAt::Remote {
                remote: Arc::clone(r),
                lease: claim::lease(),
            },
        }
    }

    /// Puts back into the bucket what it lost or holds damaged of which this machine's mirror
    /// holds good copies (see `remote::audit`), before anything reads the mirror: what
    /// `repair` does first on an archive in a bucket. None for a local archive.
    pub fn restore_bucket(root: impl AsRef<Path>) -> Result<Option<remote::Restored>> {
        let Some(remote) = connect(root.as_ref())? else {
            return Ok(None);
        };
        let _lock = WriterLock::acquire(
            remote.mirror(),
            "repair",
            std::time::Duration::from_secs(60),
        )?;
        remote.repair_bucket().map(Some)
    }

    fn table_names(&self) -> Vec<String> {
        self.schemas.iter().map(|s| s.name.clone()).collect()
    }

    /// Brings the mirror up to the bucket (a writer, under the mirror's lock); `thorough`: by
    /// listing every folder, to find table versions a dead writer left. Nothing for a local
    /// archive.
    pub(crate) fn refresh(&self, thorough: bool) -> Result<()> {
        match &self.remote {
            Some(r) => r.pull(&self.table_names(), thorough),
            None => Ok(()),
        }
    }

    /// Publishes to the bucket what was committed in the mirror; nothing for a local archive.
    pub(crate) fn publish(&self) -> Result<()> {
        match &self.remote {
            Some(r) => r.push(&self.table_names()),
            None => Ok(()),
        }
    }

    pub fn schemas(&self) -> &SchemaSet {
        &self.schemas
    }

    pub fn table_path(&self, table: &str) -> PathBuf {
        self.root.join(table)
    }

    pub fn table_url(&self, table: &str) -> Result<Url> {
        Url::from_directory_path(self.table_path(table)).map_err(|_| {
            ArchiveError::Invalid(format!("{}: not an absolute path", self.root.display()))
        })
    }

    pub(crate) fn log_dir(&self) -> PathBuf {
        self.root.join("_archive_log")
    }

    /// The newest committed archive version.
    pub fn head(&self) -> Result<LogEntry> {
        log::head(&self.log_dir())?.ok_or_else(|| {
            ArchiveError::Invalid(format!(
                "archive {} has no committed version; run `florarch init --archive {}` to finish creating it",
                self.root.display(),
                self.root.display()
            ))
        })
    }

    /// Every committed archive version, oldest first.
    pub fn log(&self) -> Result<Vec<LogEntry>> {
        log::read_all(&self.log_dir())
    }

    /// The newest `n` log entries that `keep` accepts, oldest first (see [`log::newest`]).
    pub fn log_newest(&self, n: usize, keep: impl Fn(&LogEntry) -> bool) -> Result<Vec<LogEntry>> {
        log::newest(&self.log_dir(), n, keep)
    }

    /// The archive's versions as `florarch log` lists them, oldest first: those that added
    /// rows to `table` (and version 0), or every one; the newest `max_count` of them; each
    /// with the tags that name it.
    pub fn history(
        &self,
        table: Option<&str>,
        max_count: Option<usize>,
    ) -> Result<Vec<log::Logged>> {
        if let Some(t) = table {
            if !self.head()?.tables.contains_key(t) {
                return Err(ArchiveError::UnknownTable(t.into()));
            }
        }
        let tags = tags::list(self)?;
        let keep = |e: &LogEntry| table.is_none_or(|t| e.rows.contains_key(t) || e.version == 0);
        let entries: Vec<LogEntry> = match max_count {
            Some(n) => self.log_newest(n, keep)?,
            None => self.log()?.into_iter().filter(keep).collect(),
        };
        Ok(entries
            .into_iter()
            .map(|e| {
                let tagged = tags.iter().filter(|t| t.version == e.version);
                let names = tagged.map(|t| t.name.clone()).collect();
                log::Logged::of(e, names)
            })
            .collect())
    }

    /// The snapshot of the archive at a version or time.
    pub fn snapshot(&self, as_of: &AsOf) -> Result<Snapshot> {
        Snapshot::resolve(self, as_of)
    }
}

/// The remote of an archive given as a URL (`s3://...`), None for a folder.
fn connect(root: &Path) -> Result<Option<Arc<remote::Remote>>> {
    let text = root.to_string_lossy();
    match remote::scheme_of(&text) {
        Some(_) => remote::Remote::connect(&text).map(Some),
        None => Ok(None),
    }
}

/// The archive's folder as an absolute path. A URL is refused where a folder is needed (it
/// would otherwise be taken for a relative folder `s3:`).
fn absolute(p: &Path) -> Result<PathBuf> {
    let text = p.to_string_lossy();
    if let Some(scheme) = remote::scheme_of(&text) {
        return Err(ArchiveError::Invalid(format!(
            "{text}: a URL ({scheme}://) where a local folder is needed"
        )));
    }
    Ok(crate::util::normalize_path(p))
}

/// Parquet readers parse `key=value` folders as hive partitions, so the archive's own path
/// must not contain one.
fn check_path_is_usable(root: &Path) -> Result<()> {
    if root.to_string_lossy().contains('=') {
        return Err(ArchiveError::Invalid(format!(
            "{}: an archive path must not contain '=' (readers would take it for a partition)",
            root.display()
        )));
    }
    Ok(())
}
