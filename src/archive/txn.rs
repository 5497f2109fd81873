//! Archive commits: one command or run writes one archive version.
//!
//! A [`Txn`] holds the writer lock from [`Txn::begin`] to [`Txn::commit`]. It first repairs
//! what a killed writer left (table versions newer than the head pins, restored to the pinned
//! content) and applies schema evolution. Each source file is written through its own
//! [`Stage`]: accepted, its files join the commit; rejected, they are discarded, so nothing of
//! a bad file is committed. `commit` then makes one Delta version per touched table, and
//! writes the archive log entry last: until that entry exists, none of it is visible.

use super::lineage::{self, KnownSource, KnownSources, RunRecord};
use super::lock::WriterLock;
use super::log::{self, FileRecord, LogEntry, SourceRef, TablePin};
use super::stage::{record_file, single_partition, StageWriter, FLUSH_ROWS, TARGET_FILE_BYTES};
pub use super::stage::{row_group_rows, writer_properties, Stage, ROW_GROUP_ROWS};
use super::{crash, delta, Archive, ArchiveError, Result};
use crate::schema::check_batch;
use crate::util::now_ns;
use arrow::array::RecordBatch;
use deltalake::kernel::Add;
use deltalake::writer::{DeltaWriter, RecordBatchWriter};
use deltalake::DeltaTable;
use std::collections::BTreeMap;
use std::time::Duration;

pub use super::lineage::{SourceOutcome, SourceRecord};

/// Options of a write transaction.
#[derive(Debug, Clone)]
pub struct TxnOptions {
    pub operation: String,
    pub command: String,
    /// How long to wait for another writer to release the archive.
    pub lock_timeout: Duration,
}

/// An archive write transaction (see the module docs).
pub struct Txn<'a> {
    archive: &'a Archive,
    _lock: WriterLock,
    parent: Option<u64>,
    version: u64,
    run_id: String,
    opts: TxnOptions,
    started_ns: i64,
    pins: BTreeMap<String, TablePin>,
    tables: BTreeMap<String, DeltaTable>,
    pending: BTreeMap<String, Vec<Add>>,
    rows: BTreeMap<String, u64>,
    sources: Vec<SourceRecord>,
    files: BTreeMap<String, Vec<FileRecord>>,
    /// Records of files written by readers, known without reading them again.
    written: std::collections::HashMap<(String, String), FileRecord>,
    removed_files: BTreeMap<String, Vec<String>>,
    repaired: Vec<String>,
    known: Option<KnownSources>,
    skipped: u64,
    pipeline: Option<String>,
    report_json: Option<String>,
    /// Tables this transaction has written a Delta version of.
    touched: std::collections::BTreeSet<String>,
}

impl<'a> Txn<'a> {
    /// Takes the writer lock, repairs leftovers of killed writers, evolves schemas, and
    /// prepares archive version head + 1.
    pub async fn begin(archive: &'a Archive, opts: TxnOptions) -> Result<Txn<'a>> {
        let lock = WriterLock::acquire(archive.root(), &opts.command, opts.lock_timeout)?;
        let head = archive.head()?;
        let mut txn = Txn::new(archive, lock, Some(head.version), head.version + 1, opts);
        // Scratch files of a killed writer: only a writer uses them, and we hold the lock.
        let _ = std::fs::remove_dir_all(txn.scratch_dir());
        txn.pins = head.tables.clone();
        txn.prepare_tables().await?;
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
        let lock = WriterLock::acquire(archive.root(), command, opts.lock_timeout)?;
        if log::head(&archive.log_dir())?.is_some() {
            return Ok(None);
        }
        let mut txn = Txn::new(archive, lock, None, 0, opts);
        txn.prepare_tables().await?;
        Ok(Some(txn))
    }

    fn new(
        archive: &'a Archive,
        lock: WriterLock,
        parent: Option<u64>,
        version: u64,
        opts: TxnOptions,
    ) -> Txn<'a> {
        Txn {
            archive,
            _lock: lock,
            parent,
            version,
            run_id: uuid::Uuid::new_v4().to_string(),
            opts,
            started_ns: now_ns(),
            pins: BTreeMap::new(),
            tables: BTreeMap::new(),
            pending: BTreeMap::new(),
            rows: BTreeMap::new(),
            sources: Vec::new(),
            files: BTreeMap::new(),
            written: Default::default(),
            removed_files: BTreeMap::new(),
            repaired: Vec::new(),
            known: None,
            skipped: 0,
            pipeline: None,
            report_json: None,
            touched: Default::default(),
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

    /// Creates missing tables, restores tables a killed writer left ahead of their pins, and
    /// adds the nullable columns of newer schema versions.
    async fn prepare_tables(&mut self) -> Result<()> {
        log::clean_temporaries(&self.archive.log_dir());
        let schemas: Vec<_> = self.archive.schemas().iter().cloned().collect();
        for schema in schemas {
            let name = schema.name.clone();
            let url = self.archive.table_url(&name)?;
            let exists = self.archive.table_path(&name).join("_delta_log").is_dir();
            let mut table = if exists {
                delta::load(&name, url.clone(), None).await?
            } else {
                delta::create_table(url.clone(), &schema).await?
            };
            // A table never pinned was created by a writer that died before its commit:
            // its version 0 (the empty create) is the content to keep.
            let pin = self.pins.get(&name).copied().unwrap_or(TablePin {
                delta_version: 0,
                schema_version: schema.version,
            });
            if pin.schema_version > schema.version {
                return Err(ArchiveError::Invalid(format!(
                    "table {name} has schema version {}, newer than this florarch's {}; upgrade florarch",
                    pin.schema_version, schema.version
                )));
            }
            let latest = delta::version_of(&table);
            if latest > pin.delta_version {
                let pinned = delta::load(&name, url.clone(), Some(pin.delta_version)).await?;
                let (now, then) = (
                    delta::active_files(&name, &table).await?,
                    delta::active_files(&name, &pinned).await?,
                );
                if !delta::same_files(&now, &then) {
                    table =
                        delta::restore(&name, table, pin.delta_version, self.version, &self.run_id)
                            .await?;
                    let msg = format!(
                        "table {name}: versions {}..={latest} were left by an interrupted writer and never committed to the archive; restored the content of version {}",
                        pin.delta_version + 1,
                        pin.delta_version
                    );
                    tracing::warn!("{msg}");
                    self.repaired.push(msg);
                }
            }
            let current = delta::columns(&name, &table)?;
            let added = schema.added_columns_since(&current)?;
            if !added.is_empty() {
                table =
                    delta::add_columns(&name, table, &added, self.version, &self.run_id).await?;
                tracing::info!(
                    "table {name}: schema version {} adds column(s) {}",
                    schema.version,
                    added
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            let changed = delta::version_of(&table) != latest || !exists || !added.is_empty();
            let delta_version = if changed {
                delta::version_of(&table)
            } else {
                pin.delta_version
            };
            self.pins.insert(
                name.clone(),
                TablePin {
                    delta_version,
                    schema_version: schema.version,
                },
            );
            self.tables.insert(name, table);
        }
        Ok(())
    }

    /// Starts the writes of one source.
    pub fn stage(&self) -> Stage {
        Stage::default()
    }

    /// Checks `batch` against its table's schema and streams it into the stage's writer.
    pub async fn write(
        &mut self,
        stage: &mut Stage,
        table: &str,
        batch: RecordBatch,
    ) -> Result<()> {
        let schema = self.archive.schemas().get(table)?;
        check_batch(schema, &batch)?;
        if batch.num_rows() == 0 {
            return Ok(());
        }
        if !stage.writers.contains_key(table) {
            let t = self
                .tables
                .get(table)
                .ok_or_else(|| ArchiveError::Invalid(format!("table {table} is not open")))?;
            let writer = RecordBatchWriter::for_table(t)
                .map_err(|e| ArchiveError::delta(table, e))?
                .with_writer_properties(writer_properties())
                .with_target_file_size(TARGET_FILE_BYTES);
            stage.writers.insert(
                table.to_string(),
                StageWriter {
                    writer,
                    rows: 0,
                    unflushed: 0,
                    adds: Vec::new(),
                },
            );
        }
        let w = stage.writers.get_mut(table).expect("inserted above");
        w.rows += batch.num_rows() as u64;
        w.unflushed += batch.num_rows() as u64;
        // Readers cut batches at partition boundaries where they can; such a batch goes
        // straight to its partition's file instead of being divided row by row.
        match single_partition(&batch, &schema.partition_by) {
            Some(values) => w
                .writer
                .write_partition(batch, &values, deltalake::writer::WriteMode::Default)
                .await
                .map(|_| ()),
            None => w.writer.write(batch).await,
        }
        .map_err(|e| ArchiveError::delta(table, e))?;
        if w.unflushed >= FLUSH_ROWS {
            w.finish_files(table).await?;
        }
        Ok(())
    }

    /// Adds a data file a reader wrote into `table`'s folder (see `datafile`) to the stage.
    pub fn add_file(&mut self, stage: &mut Stage, table: &str, file: super::datafile::WrittenFile) {
        stage.files.entry(table.to_string()).or_default().push(file);
    }

    /// Writes a whole row group of `table` (rows a reader ordered and encoded itself, see
    /// `datafile::ColumnGroup`) into the stage's current file of that partition.
    pub fn write_group(
        &mut self,
        stage: &mut Stage,
        table: &str,
        group: super::datafile::ColumnGroup,
        columns: super::datafile::FileColumns<'static>,
    ) -> Result<()> {
        let schema = self.archive.schemas().get(table)?;
        let threads = crate::util::cores();
        stage.write_group(
            &self.archive.table_path(table),
            schema,
            group,
            columns,
            threads,
        )
    }

    /// The folder holding every table's folder (the archive's root).
    pub fn tables_dir(&self) -> std::path::PathBuf {
        self.archive.root().to_path_buf()
    }

    /// The source's writes join the commit; `record` goes to `sources` with the row counts.
    pub async fn accept(&mut self, stage: Stage, mut record: SourceRecord) -> Result<()> {
        let mut stage = stage;
        stage.finish_groups()?;
        let mut total = 0;
        let mut tables = Vec::new();
        let mut writers: BTreeMap<String, (Vec<Add>, u64)> = BTreeMap::new();
        for (table, w) in stage.writers {
            writers.insert(table.clone(), w.finish(&table).await?);
        }
        for (table, files) in stage.files {
            let entry = writers.entry(table.clone()).or_default();
            for f in files {
                entry.1 += f.rows;
                self.written.insert(
                    (table.clone(), f.path.clone()),
                    FileRecord {
                        path: f.path.clone(),
                        bytes: f.bytes,
                        sha256: f.sha256.clone(),
                    },
                );
                entry.0.push(Add {
                    path: f.path,
                    partition_values: f
                        .partition_values
                        .into_iter()
                        .map(|(k, v)| (k, Some(v)))
                        .collect(),
                    size: f.bytes as i64,
                    modification_time: now_ns() / 1_000_000,
                    data_change: true,
                    stats: Some(f.stats_json),
                    tags: None,
                    deletion_vector: None,
                    base_row_id: None,
                    default_row_commit_version: None,
                    clustering_provider: None,
                });
            }
        }
        for (table, (adds, rows)) in writers {
            self.pending.entry(table.clone()).or_default().extend(adds);
            *self.rows.entry(table.clone()).or_default() += rows;
            if table != "quarantine" {
                total += rows;
                tables.push(table);
            } else {
                record.quarantined = rows;
            }
        }
        record.rows = total;
        record.tables = tables;
        self.sources.push(record);
        Ok(())
    }

    /// Nothing of the source's data is committed; `record` (with its error) goes to
    /// `sources`, and `quarantine` (the rejection as a record, if given) to `quarantine`.
    pub async fn reject(
        &mut self,
        stage: Stage,
        mut record: SourceRecord,
        quarantine: Option<RecordBatch>,
    ) -> Result<()> {
        self.discard(stage);
        record.outcome = SourceOutcome::Rejected;
        record.rows = 0;
        record.tables.clear();
        if let Some(batch) = quarantine {
            record.quarantined = batch.num_rows() as u64;
            let mut stage = self.stage();
            self.write(&mut stage, "quarantine", batch).await?;
            self.flush_lineage(stage).await?;
        }
        self.sources.push(record);
        Ok(())
    }

    /// Drops a stage's writes; nothing of them is committed or recorded, and the files it had
    /// finished are deleted.
    pub fn discard(&mut self, stage: Stage) {
        for (table, files) in stage.files {
            let dir = self.archive.table_path(&table);
            for f in files {
                let _ = std::fs::remove_file(dir.join(&f.path));
            }
        }
        for (table, mut w) in stage.writers {
            w.writer.reset();
            let dir = self.archive.table_path(&table);
            for add in &w.adds {
                let rel = percent_encoding::percent_decode_str(&add.path).decode_utf8_lossy();
                let _ = std::fs::remove_file(dir.join(rel.as_ref()));
            }
        }
    }

    /// The report of the run (a JSON document) and the pipeline file, stored in `runs`.
    pub fn set_report(&mut self, pipeline: Option<String>, report_json: String) {
        self.pipeline = pipeline;
        self.report_json = Some(report_json);
    }

    /// A file whose sha256 is already in the archive (ingested, or empty) or earlier in this
    /// transaction: where and when it was recorded.
    pub async fn known_source(&mut self, sha256: &str) -> Result<Option<KnownSource>> {
        if let Some(r) = self
            .sources
            .iter()
            .find(|r| r.sha256 == sha256 && r.outcome != SourceOutcome::Rejected)
        {
            return Ok(Some(KnownSource {
                sha256: r.sha256.clone(),
                path: r.path.clone(),
                status: r.outcome.as_str().to_string(),
                archive_version: self.version as i64,
                bytes: r.bytes as i64,
                mtime_ns: r.mtime_ns,
            }));
        }
        Ok(self.known_sources().await?.by_sha256.get(sha256).cloned())
    }

    /// The sources the archive already holds (as of the version this transaction started from).
    pub async fn known_sources(&mut self) -> Result<&KnownSources> {
        if self.known.is_none() {
            let table = self
                .tables
                .get("sources")
                .ok_or_else(|| ArchiveError::Invalid("table sources is not open".into()))?;
            self.known =
                Some(lineage::known_sources(table, &self.archive.table_path("sources")).await?);
        }
        Ok(self.known.as_ref().expect("loaded above"))
    }

    /// The source record accepted or rejected last.
    pub fn last_source(&self) -> Option<&SourceRecord> {
        self.sources.last()
    }

    /// Counts a source skipped because it is already in the archive (for the runs row).
    pub fn note_skipped(&mut self) {
        self.skipped += 1;
    }

    /// Compacts a table's small files (Delta optimize). Time travel is kept: removed files
    /// stay on disk and earlier versions still read them.
    pub async fn compact(&mut self, table: &str, target_bytes: u64) -> Result<(u64, u64)> {
        let t = self
            .tables
            .remove(table)
            .ok_or_else(|| ArchiveError::Invalid(format!("unknown table {table}")))?;
        let before = delta::active_files(table, &t).await?;
        let (t, added, removed) = delta::compact(
            table,
            t,
            target_bytes,
            writer_properties(),
            self.version,
            &self.run_id,
        )
        .await?;
        if added > 0 || removed > 0 {
            let after = delta::active_files(table, &t).await?;
            self.record_file_changes(table, &before, &after)?;
            if let Some(pin) = self.pins.get_mut(table) {
                pin.delta_version = delta::version_of(&t);
            }
            self.touched.insert(table.to_string());
        }
        self.tables.insert(table.to_string(), t);
        Ok((added, removed))
    }

    /// Writes the `sources` and `runs` rows, commits one Delta version per touched table, and
    /// finally the archive log entry. Returns the committed entry.
    pub async fn commit(mut self) -> Result<LogEntry> {
        let rejected = self
            .sources
            .iter()
            .filter(|s| s.outcome == SourceOutcome::Rejected)
            .count() as u64;
        let ingested = self.sources.len() as u64 - rejected;
        let quarantined: u64 = self.sources.iter().map(|s| s.quarantined).sum();
        if !self.sources.is_empty() {
            let schema = self.archive.schemas().get("sources")?.arrow_schema();
            let batch = lineage::sources_batch(schema, &self.sources, &self.run_id, self.version)?;
            let mut stage = self.stage();
            self.write(&mut stage, "sources", batch).await?;
            self.flush_lineage(stage).await?;
        }
        let mut rows = self.rows.clone();
        rows.insert("runs".into(), 1);
        let status = if rejected > 0 || quarantined > 0 {
            "partial"
        } else {
            "ok"
        };
        let rows_json = serde_json::to_string(&rows).expect("map serialises");
        let command = self.opts.command.clone();
        let operation = self.opts.operation.clone();
        let run_id = self.run_id.clone();
        let run = RunRecord {
            run_id: &run_id,
            command: &command,
            operation: &operation,
            version_read: self.parent,
            version_written: self.version,
            started_ns: self.started_ns,
            finished_ns: now_ns(),
            status,
            ingested,
            skipped: self.skipped,
            rejected,
            rows_json,
            pipeline: self.pipeline.clone(),
            report_json: self.report_json.clone(),
        };
        let batch = lineage::runs_batch(self.archive.schemas().get("runs")?.arrow_schema(), &run)?;
        let mut stage = self.stage();
        self.write(&mut stage, "runs", batch).await?;
        self.flush_lineage(stage).await?;

        crash::point("before-table-commits");
        self.commit_pending().await?;
        crash::point("before-log");
        let entry = LogEntry {
            version: self.version,
            parent: self.parent,
            time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
            run_id: self.run_id.clone(),
            operation: self.opts.operation.clone(),
            command: self.opts.command.clone(),
            florarch_version: env!("CARGO_PKG_VERSION").to_string(),
            tables: self.pins.clone(),
            rows,
            sources: self
                .sources
                .iter()
                .map(|s| SourceRef {
                    sha256: s.sha256.clone(),
                    path: s.path.clone(),
                    status: s.outcome.as_str().to_string(),
                })
                .collect(),
            files: std::mem::take(&mut self.files),
            removed_files: std::mem::take(&mut self.removed_files),
            repaired: self.repaired.clone(),
        };
        log::write_new(&self.archive.log_dir(), &entry)?;
        crash::point("after-log");
        Ok(entry)
    }

    /// Commits every table's accepted files as one Delta version each (the archive version is
    /// still not visible: its log entry comes last).
    async fn commit_pending(&mut self) -> Result<()> {
        let pending = std::mem::take(&mut self.pending);
        for (name, adds) in pending {
            if adds.is_empty() {
                continue;
            }
            let dir = self.archive.table_path(&name);
            let mut records = Vec::with_capacity(adds.len());
            for add in &adds {
                let rel = percent_encoding::percent_decode_str(&add.path).decode_utf8_lossy();
                match self.written.remove(&(name.clone(), rel.to_string())) {
                    Some(known) => records.push(known),
                    None => records.push(record_file(&dir, &rel)?),
                }
            }
            let table = self.tables.get_mut(&name).expect("pending tables are open");
            let v = delta::commit_adds(&name, table, adds, self.version, &self.run_id).await?;
            self.pins
                .get_mut(&name)
                .expect("open tables are pinned")
                .delta_version = v;
            self.files.entry(name.clone()).or_default().extend(records);
            self.touched.insert(name.clone());
            crash::point(&format!("after-commit:{name}"));
        }
        Ok(())
    }

    /// Makes what was accepted so far readable to derivations in this transaction (one Delta
    /// version per table; still invisible to archive readers until `commit`).
    pub async fn flush_tables(&mut self) -> Result<()> {
        self.commit_pending().await
    }

    /// The archive version a derivation reading `table` now reads: this transaction's own
    /// version if it changed the table, else the version it started from.
    pub fn version_read(&self, table: &str) -> Option<u64> {
        if self.touched.contains(table) {
            Some(self.version)
        } else {
            self.parent
        }
    }

    /// The data files of `table` as this transaction sees it now, with its columns.
    pub async fn scan_plan(&self, table: &str) -> Result<crate::archive::snapshot::TableFiles> {
        let t = self
            .tables
            .get(table)
            .ok_or_else(|| ArchiveError::Invalid(format!("unknown table {table}")))?;
        crate::archive::snapshot::TableFiles::of(table, t, &self.archive.table_path(table)).await
    }

    /// Appends rows a model or derivation computed (no source file: lineage is the run).
    pub async fn append_derived(&mut self, table: &str, batch: RecordBatch) -> Result<()> {
        let mut stage = self.stage();
        self.write(&mut stage, table, batch).await?;
        self.flush_lineage(stage).await
    }

    /// Replaces a derived table's content (a Delta overwrite; earlier versions keep theirs).
    pub async fn replace(&mut self, table: &str, batches: Vec<RecordBatch>) -> Result<u64> {
        let schema = self.archive.schemas().get(table)?;
        for b in &batches {
            check_batch(schema, b)?;
        }
        let rows: u64 = batches.iter().map(|b| b.num_rows() as u64).sum();
        let t = self
            .tables
            .remove(table)
            .ok_or_else(|| ArchiveError::Invalid(format!("unknown table {table}")))?;
        let before = delta::active_files(table, &t).await?;
        let t = delta::overwrite(
            table,
            t,
            batches,
            writer_properties(),
            self.version,
            &self.run_id,
        )
        .await?;
        let after = delta::active_files(table, &t).await?;
        self.record_file_changes(table, &before, &after)?;
        if let Some(pin) = self.pins.get_mut(table) {
            pin.delta_version = delta::version_of(&t);
        }
        self.tables.insert(table.to_string(), t);
        self.touched.insert(table.to_string());
        *self.rows.entry(table.to_string()).or_default() += rows;
        crash::point(&format!("after-replace:{table}"));
        Ok(rows)
    }

    fn record_file_changes(
        &mut self,
        table: &str,
        before: &[delta::ActiveFile],
        after: &[delta::ActiveFile],
    ) -> Result<()> {
        let dir = self.archive.table_path(table);
        let old: std::collections::BTreeSet<&str> =
            before.iter().map(|f| f.path.as_str()).collect();
        let new: std::collections::BTreeSet<&str> = after.iter().map(|f| f.path.as_str()).collect();
        for f in after.iter().filter(|f| !old.contains(f.path.as_str())) {
            self.files
                .entry(table.to_string())
                .or_default()
                .push(record_file(&dir, &f.path)?);
        }
        let removed: Vec<String> = old.difference(&new).map(|s| s.to_string()).collect();
        if !removed.is_empty() {
            self.removed_files
                .entry(table.to_string())
                .or_default()
                .extend(removed);
        }
        Ok(())
    }

    /// Lineage rows are accepted like a source's, without a sources row of their own.
    async fn flush_lineage(&mut self, stage: Stage) -> Result<()> {
        for (table, w) in stage.writers {
            let (adds, rows) = w.finish(&table).await?;
            self.pending.entry(table.clone()).or_default().extend(adds);
            if table != "runs" {
                *self.rows.entry(table).or_default() += rows;
            }
        }
        Ok(())
    }
}
