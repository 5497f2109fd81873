//! Archive commits: one command or run writes one archive version.
//!
//! A [`Txn`] holds the writer lock (unless turned off) and the claim of the version it will
//! commit (`archive::claim`) from [`Txn::begin`] to [`Txn::commit`]. It first repairs
//! what a killed writer left (table versions newer than the head pins, restored to the pinned
//! content) and applies schema evolution. Each source file is written through its own
//! [`Stage`]: accepted, its files join the commit; rejected, they are discarded, so nothing of
//! a bad file is committed. `commit` then makes one Delta version per touched table, and
//! writes the archive log entry last: until that entry exists, none of it is visible.
//!
//! One file per concern: `repair` (before writing), `migrate` (a table re-partitioned by a
//! new schema version), `staging` (sources), `derived` (derivations and maintenance), `commit`.

mod commit;
mod derived;
mod migrate;
use migrate::Rewrite;
mod repair;
mod staging;

use super::datafile::FileLayout;
use super::lineage::{self, KnownSource, KnownSources, RunRecord};
use super::lock::WriterLock;
use super::log::{self, FileRecord, LogEntry, SourceRef, TablePin};
use super::stage::{record_file, single_partition, StageWriter, FLUSH_ROWS, TARGET_FILE_BYTES};
pub use super::stage::{row_group_rows, writer_properties, Stage, ROW_GROUP_ROWS};
use super::{compaction, crash, delta, unloaded, Archive, ArchiveError, Result};
use crate::schema::{check_batch, tables};
use crate::util::now_ns;
use arrow::array::RecordBatch;
use deltalake::kernel::Add;
use deltalake::writer::{DeltaWriter, RecordBatchWriter};
use deltalake::DeltaTable;
use std::collections::BTreeMap;
use std::time::Duration;
use tracing::Instrument;

pub use super::lineage::{SourceOutcome, SourceRecord};
pub use derived::SeenFiles;

/// Options of a write transaction.
#[derive(Debug, Clone)]
pub struct TxnOptions {
    pub operation: String,
    pub command: String,
    /// How long to wait for another writer to release the archive.
    pub lock_timeout: Duration,
}

/// How many times a command whose commit lost a race to another writer is run again from
/// its start. Each run reads the archive anew and checks its sources against it (a source
/// the winner ingested is then skipped), so the command commits once or not at all.
pub const CONFLICT_RETRIES: usize = 3;

/// Whether a command that failed with `e` may run again: a conflict (in a bucket, another
/// writer's object where this commit's went; or the version committed meanwhile) that left
/// nothing of this commit in the bucket. A commit that published some of its table versions
/// keeps its claim for the next writer to repair them, and is not run again.
pub fn retryable(archive: &Archive, e: &ArchiveError) -> bool {
    matches!(e, ArchiveError::Conflict { .. })
        && !archive.remote().is_some_and(|r| r.published_partly())
}

/// An archive write transaction (see the module docs).
pub struct Txn<'a> {
    archive: &'a Archive,
    _lock: Option<WriterLock>,
    /// The claim of `version` (see `archive::claim`); removed when the transaction ends.
    claim: Option<super::claim::Claim>,
    parent: Option<u64>,
    version: u64,
    run_id: String,
    opts: TxnOptions,
    started_ns: i64,
    pins: BTreeMap<String, TablePin>,
    /// The parent entry's pinned Delta versions and the sha256 of each pinned commit, carried
    /// into this commit's entry for the tables whose pin does not move.
    parent_commits: BTreeMap<String, (u64, String)>,
    tables: BTreeMap<String, DeltaTable>,
    pending: BTreeMap<String, Vec<Add>>,
    rows: BTreeMap<String, u64>,
    sources: Vec<SourceRecord>,
    files: BTreeMap<String, Vec<FileRecord>>,
    /// Records of files written by readers, known without reading them again.
    written: std::collections::HashMap<(String, String), FileRecord>,
    removed_files: BTreeMap<String, Vec<String>>,
    /// Per table, files merged and made by compaction (`[merged, made]`).
    compacted: BTreeMap<String, [u64; 2]>,
    repaired: Vec<String>,
    known: Option<KnownSources>,
    skipped: u64,
    pipeline: Option<String>,
    report_json: Option<String>,
    /// Tables this transaction has written a Delta version of.
    touched: std::collections::BTreeSet<String>,
    /// Per table, the notes its next commit in this transaction carries (see [`Txn::note`]).
    notes: BTreeMap<String, delta::Notes>,
}

impl<'a> Txn<'a> {
    /// Takes the writer lock, repairs leftovers of killed writers, evolves schemas, and
    /// prepares archive version head + 1.
    pub async fn begin(archive: &'a Archive, opts: TxnOptions) -> Result<Txn<'a>> {
        let lock = writer_lock(archive, &opts)?;
        // An archive in a bucket: the mirror is brought up to it under the lock (unless
        // `open` just did). A writer that finds the version it waited for committed tries
        // the next one at once, and pulls only once it holds a claim: of many waiting
        // writers, only the one that goes next reads what was committed.
        let remote = archive.remote().is_some();
        if !archive.remote().is_some_and(|r| r.has_pulled()) {
            archive.refresh(opts.operation == "repair")?;
        }
        let mut version = archive.head()?.version + 1;
        let claim = loop {
            if let Some(claim) = claim_version(archive, version, &opts)? {
                break claim;
            }
            version = match remote {
                true => version + 1,
                false => archive.head()?.version + 1,
            };
        };
        // Taken over from a dead writer, which may have published table versions: those
        // are found by listing, for the repair below to restore.
        let mut head = archive.head()?;
        if remote && (claim.superseded() || head.version + 1 != version) {
            archive.refresh(claim.superseded())?;
            head = archive.head()?;
        }
        if head.version + 1 != version {
            return Err(ArchiveError::Conflict {
                path: archive.name(),
                message: format!(
                    "holding the claim of version {version}, the newest version found is {}; run the command again",
                    head.version
                ),
            });
        }
        tracing::debug!(version, superseded = claim.superseded(), "claimed");
        let mut txn = Txn::new(archive, lock, Some(head.version), head.version + 1, opts);
        txn.claim = Some(claim);
        // Scratch files of a killed writer: only the claim's holder uses them.
        let _ = std::fs::remove_dir_all(txn.scratch_dir());
        txn.pins = head.tables.clone();
        txn.parent_commits = head
            .commit_sha256
            .iter()
            .filter_map(|(t, sha)| {
                Some((t.clone(), (head.tables.get(t)?.delta_version, sha.clone())))
            })
            .collect();
        txn.prepare_tables()
            .instrument(tracing::debug_span!("prepare_tables"))
            .await?;
        Ok(txn)
    }

    /// The transaction of `init`: archive version 0 with every table created. `None` if the
    /// archive already has a committed version.
    pub(crate) async fn begin_init(archive: &'a Archive, command: &str) -> Result<Option<Txn<'a>>> {
        let opts = TxnOptions {
            operation: "init".into(),
            command: command.into(),
            lock_timeout: Duration::from_secs(60),
        };
        let lock = writer_lock(archive, &opts)?;
        if log::head(&archive.log_dir())?.is_some() {
            return Ok(None);
        }
        let Some(claim) = claim_version(archive, 0, &opts)? else {
            return Ok(None);
        };
        let mut txn = Txn::new(archive, lock, None, 0, opts);
        txn.claim = Some(claim);
        txn.prepare_tables().await?;
        Ok(Some(txn))
    }

    fn new(
        archive: &'a Archive,
        lock: Option<WriterLock>,
        parent: Option<u64>,
        version: u64,
        opts: TxnOptions,
    ) -> Txn<'a> {
        Txn {
            archive,
            _lock: lock,
            claim: None,
            parent,
            version,
            run_id: uuid::Uuid::new_v4().to_string(),
            opts,
            started_ns: now_ns(),
            pins: BTreeMap::new(),
            parent_commits: BTreeMap::new(),
            tables: BTreeMap::new(),
            pending: BTreeMap::new(),
            rows: BTreeMap::new(),
            sources: Vec::new(),
            files: BTreeMap::new(),
            written: Default::default(),
            removed_files: BTreeMap::new(),
            compacted: BTreeMap::new(),
            repaired: Vec::new(),
            known: None,
            skipped: 0,
            pipeline: None,
            report_json: None,
            touched: Default::default(),
            notes: BTreeMap::new(),
        }
    }

    pub fn schemas(&self) -> &crate::schema::SchemaSet {
        self.archive.schemas()
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// A folder for temporary files of this transaction's readers, inside the archive (same
    /// file system, not a RAM-backed /tmp). Removed by the readers; `.florarch-tmp` may be
    /// deleted whenever no writer runs.
    pub fn scratch_dir(&self) -> std::path::PathBuf {
        self.archive.root().join(".florarch-tmp")
    }

    /// The archive version this transaction will commit.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// What was repaired before writing (empty when the last writer finished cleanly).
    pub fn repaired(&self) -> &[String] {
        &self.repaired
    }

    /// The report of the run (a JSON document) and the pipeline file, stored in `runs`.
    pub fn set_report(&mut self, pipeline: Option<String>, report_json: String) {
        self.pipeline = pipeline;
        self.report_json = Some(report_json);
    }

    /// The source record accepted or rejected last.
    pub fn last_source(&self) -> Option<&SourceRecord> {
        self.sources.last()
    }

    /// Counts a source skipped because it is already in the archive (for the runs row).
    pub fn note_skipped(&mut self) {
        self.skipped += 1;
    }

    /// Counts a skipped source, and records it as a copy when its path, size or mtime are
    /// not those the archive knows for that path: a copied folder or a touched file is then
    /// `unchanged` in later runs instead of read again every night.
    pub async fn note_copy(&mut self, record: SourceRecord) -> Result<()> {
        self.skipped += 1;
        let known = self.known_sources().await?.by_path.get(&record.path);
        let same = known.is_some_and(|k| {
            k.bytes == record.bytes as i64 && k.mtime_ns.is_some() && k.mtime_ns == record.mtime_ns
        });
        let recorded = self.sources.iter().any(|r| r.path == record.path);
        if !same && !recorded {
            self.sources.push(SourceRecord {
                outcome: SourceOutcome::Copy,
                format: "copy".into(),
                rows: 0,
                quarantined: 0,
                tables: vec![],
                ..record
            });
        }
        Ok(())
    }

    /// Whether a commit has something to write: a source recorded (ingested, empty,
    /// rejected or a copy; every reported write records one) or a table repaired.
    pub fn has_writes(&self) -> bool {
        !self.sources.is_empty() || !self.repaired.is_empty()
    }

    /// Whether any table was written (a derivation's output included, committed or still
    /// pending).
    pub fn has_table_writes(&self) -> bool {
        !self.touched.is_empty()
            || self.pending.values().any(|adds| !adds.is_empty())
            || self.has_writes()
    }

    /// The archive version this transaction started from.
    pub fn parent(&self) -> Option<u64> {
        self.parent
    }
}

/// The variable that turns the file lock off (`claim`): for file systems whose flock is not
/// to be trusted; the claim of the next version alone then keeps writers apart.
pub const WRITER_LOCK_VAR: &str = "FLORARCH_WRITER_LOCK";

/// The file lock (gives a waiting writer the friendly "busy"), unless turned off. The
/// mirror of an archive in a bucket is always locked: it is one machine's working copy.
fn writer_lock(archive: &Archive, opts: &TxnOptions) -> Result<Option<WriterLock>> {
    if archive.remote().is_some() {
        return WriterLock::acquire(archive.root(), &opts.command, opts.lock_timeout).map(Some);
    }
    match std::env::var(WRITER_LOCK_VAR).as_deref() {
        Ok("claim") => {
            super::crash::barrier();
            Ok(None)
        }
        Ok("flock") | Err(_) => {
            WriterLock::acquire(archive.root(), &opts.command, opts.lock_timeout).map(Some)
        }
        Ok(other) => Err(ArchiveError::Invalid(format!(
            "{WRITER_LOCK_VAR}={other}: expected flock (the default) or claim"
        ))),
    }
}

/// The claim of archive version `version`, or None when it was committed meanwhile.
fn claim_version(
    archive: &Archive,
    version: u64,
    opts: &TxnOptions,
) -> Result<Option<super::claim::Claim>> {
    let dir = archive.log_dir();
    let at = archive.claims_at();
    let claimed = match archive.remote() {
        None => super::claim::acquire(&at, version, &opts.command, opts.lock_timeout, |v| {
            Ok(log::exists(&dir, v))
        })?,
        Some(remote) => {
            super::claim::acquire(&at, version, &opts.command, opts.lock_timeout, |v| {
                remote.has_entry(v)
            })?
        }
    };
    Ok(match claimed {
        super::claim::Claimed::Held(c) => Some(c),
        super::claim::Claimed::Committed => None,
    })
}
