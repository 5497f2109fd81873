//! What derivations and maintenance write: derived rows, whole-table replacements,
//! compaction, and the tables as this transaction sees them.

use super::*;

impl<'a> Txn<'a> {
    /// Merges the small files of a table that `pick` picks into files of about
    /// `target_bytes` (see `crate::archive::compaction`). Time travel is kept: removed files
    /// stay on disk and earlier versions still read them. Returns the numbers of files added
    /// and removed.
    pub async fn compact(
        &mut self,
        table: &str,
        target_bytes: u64,
        pick: compaction::Pick<'_>,
    ) -> Result<(u64, u64)> {
        let archive = self.archive;
        let schema = archive.schemas().get(table)?;
        let order_column = schema
            .stats_columns
            .as_ref()
            .and_then(|c| c.first().cloned());
        let t = self.table(table).await?;
        let adds = delta::active_adds(table, t).await?;
        let merges = compaction::plan(adds, target_bytes, pick, order_column.as_deref());
        if merges.is_empty() {
            return Ok((0, 0));
        }
        // In a bucket: the files to merge, into the mirror first.
        let dir = self.archive.table_path(table);
        let inputs: Vec<_> = merges.iter().flatten().map(|a| dir.join(&a.path)).collect();
        crate::archive::remote::fetch_missing(&inputs)?;
        let layout = FileLayout::new(schema, &crate::archive::layout::file_columns(table))?;
        let group_rows = crate::archive::layout::compaction_group_rows(table);
        let threads = crate::util::cores();
        let (mut replaced, mut merged, mut records) = (Vec::new(), Vec::new(), Vec::new());
        let span = tracing::debug_span!("merge", table, files = inputs.len());
        for files in merges {
            let file = span.in_scope(|| {
                compaction::merge(&dir, schema, &layout, &files, group_rows, threads)
            })?;
            records.push(FileRecord {
                path: file.path.clone(),
                bytes: file.bytes,
                sha256: file.sha256.clone(),
            });
            merged.push(file.into_add(false));
            replaced.extend(files);
        }
        let (added, removed) = (merged.len() as u64, replaced.len() as u64);
        let gone: Vec<String> = replaced.iter().map(|a| a.path.clone()).collect();
        let (version, run_id) = (self.version, self.run_id.clone());
        // The same rows: what the last commit noted of them stays true.
        let pinned = self.pins.get(table).map_or(0, |p| p.delta_version);
        let notes = unloaded::notes(table, &dir, pinned)?;
        let t = self.table(table).await?;
        let v = delta::commit_compaction(
            table,
            t,
            replaced,
            merged,
            target_bytes,
            version,
            &run_id,
            &notes,
        )
        .await?;
        self.files
            .entry(table.to_string())
            .or_default()
            .extend(records);
        self.removed_files
            .entry(table.to_string())
            .or_default()
            .extend(gone);
        let c = self.compacted.entry(table.to_string()).or_default();
        c[0] += removed;
        c[1] += added;
        if let Some(pin) = self.pins.get_mut(table) {
            pin.delta_version = v;
        }
        self.touched.insert(table.to_string());
        crash::point(&format!("after-compact:{table}"));
        Ok((added, removed))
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
    pub async fn scan_plan(&mut self, table: &str) -> Result<crate::archive::snapshot::TableFiles> {
        let dir = self.archive.table_path(table);
        let t = self.table(table).await?;
        crate::archive::snapshot::TableFiles::of(table, t, &dir).await
    }

    /// The data files of `table` as this transaction sees them, without committing
    /// anything: its committed files and those it accepted since (so two files of one run
    /// that overlap are compared too), only those in the partition `column=value` if given,
    /// each with its statistics so that [`SeenFiles::within`] can prune them.
    pub async fn files_seen(
        &mut self,
        table: &str,
        partition: Option<(&str, &str)>,
    ) -> Result<SeenFiles> {
        let dir = self.archive.table_path(table);
        let t = self.table(table).await?;
        let mut plan = crate::archive::snapshot::TableFiles::of_columns(table, t)?;
        let mut files = delta::active_files_with_stats(table, t).await?;
        for add in self.pending.get(table).into_iter().flatten() {
            let rel = percent_encoding::percent_decode_str(&add.path).decode_utf8_lossy();
            files.push((rel.into_owned(), add.stats.clone()));
        }
        if let Some((column, value)) = partition {
            let part = format!("{column}={value}");
            files.retain(|(rel, _)| rel.split('/').any(|c| c == part));
        }
        files.sort();
        let (paths, stats) = files.into_iter().map(|(rel, s)| (dir.join(rel), s)).unzip();
        plan.files = paths;
        crate::archive::remote::fetch_missing(&plan.files)?;
        Ok(SeenFiles { plan, stats })
    }

    /// Commits, as one archive version, the rows `rows` builds for `table` (a model's results)
    /// given the table's schema and the run's id; returns the version.
    pub async fn commit_derived_rows(
        archive: &'a Archive,
        opts: TxnOptions,
        table: &str,
        rows: impl FnOnce(
            arrow::datatypes::SchemaRef,
            &str,
        ) -> std::result::Result<RecordBatch, arrow::error::ArrowError>,
    ) -> Result<u64> {
        let mut txn = Txn::begin(archive, opts).await?;
        let schema = txn.schemas().get(table)?.arrow_schema();
        let rows = rows(schema, txn.run_id()).map_err(|err| ArchiveError::delta(table, err))?;
        txn.append_derived(table, rows).await?;
        Ok(txn.commit().await?.version)
    }

    /// Appends rows a model or derivation computed (no source file: lineage is the run).
    pub async fn append_derived(&mut self, table: &str, batch: RecordBatch) -> Result<()> {
        let mut stage = self.stage();
        self.write(&mut stage, table, batch).await?;
        self.flush_lineage(stage).await
    }

    /// Appends rows a derivation computed to an unpartitioned table as one data file of
    /// florarch's writer (see `archive::datafile`), which needs no loaded table: a table
    /// the transaction did not read is then committed without loading its log (see
    /// `archive::unloaded`).
    pub async fn append_derived_file(&mut self, table: &str, batch: RecordBatch) -> Result<()> {
        let schema = self.archive.schemas().get(table)?;
        check_batch(schema, &batch)?;
        if !schema.partition_by.is_empty() {
            return Err(ArchiveError::Invalid(format!(
                "{table} is partitioned: its derived rows are appended by the Delta writer"
            )));
        }
        let mut stage = self.stage();
        if batch.num_rows() > 0 {
            let columns = crate::archive::layout::file_columns(table);
            let dir = self.archive.table_path(table);
            let mut file =
                crate::archive::datafile::DataFileWriter::create(&dir, schema, &[], &columns)?;
            file.begin_group(1)?;
            file.write(&batch)?;
            self.add_file(&mut stage, table, file.finish()?);
        }
        self.flush_lineage(stage).await
    }

    /// A note for `table`'s next commit in this transaction: `key` (which starts with
    /// `florarch.note.`) and `value` in its `commitInfo`, read back by a later transaction
    /// without loading the table ([`Txn::pinned_note`]).
    pub fn note(&mut self, table: &str, key: &str, value: serde_json::Value) {
        self.notes
            .entry(table.to_string())
            .or_default()
            .insert(key.to_string(), value);
    }

    /// The note `key` of the commit `table` is pinned at (see [`Txn::note`]): None when that
    /// commit left none (another kind of commit, an older florarch).
    pub fn pinned_note(&self, table: &str, key: &str) -> Result<Option<serde_json::Value>> {
        let pin = self
            .pins
            .get(table)
            .ok_or_else(|| ArchiveError::UnknownTable(table.to_string()))?;
        let dir = self.archive.table_path(table);
        Ok(unloaded::notes(table, &dir, pin.delta_version)?.remove(key))
    }

    /// Replaces the rows of one partition of a derived table (`column = value`); the other
    /// partitions keep theirs.
    pub async fn replace_partition(
        &mut self,
        table: &str,
        partition: (&str, &str),
        batches: Vec<RecordBatch>,
    ) -> Result<u64> {
        let (column, value) = partition;
        self.replace_with(table, batches, delta::Replaced::Partition(column, value))
            .await
    }

    /// Replaces a derived table's content (a Delta overwrite; earlier versions keep theirs).
    pub async fn replace(&mut self, table: &str, batches: Vec<RecordBatch>) -> Result<u64> {
        self.replace_with(table, batches, delta::Replaced::All)
            .await
    }

    /// Replaces the rows of a derived table's data files `files` (paths relative to the
    /// table) with `batches`, the other files keeping theirs: an incremental derivation
    /// rewrites what it recomputed only. No file: an append.
    pub async fn replace_files(
        &mut self,
        table: &str,
        files: &std::collections::BTreeSet<String>,
        batches: Vec<RecordBatch>,
    ) -> Result<u64> {
        self.replace_with(table, batches, delta::Replaced::Files(files))
            .await
    }

    /// The data files added to `table` since the newest archive version whose commit wrote
    /// rows to `marker` (the version a derivation of `table` into `marker` last ran at), and
    /// those this transaction added so far; paths relative to the table. None when no
    /// version wrote `marker`: every file is new to it.
    pub fn files_added_since(
        &self,
        table: &str,
        marker: &str,
    ) -> Result<Option<std::collections::BTreeSet<String>>> {
        let mut added: std::collections::BTreeSet<String> = self
            .files
            .get(table)
            .into_iter()
            .flatten()
            .map(|f| f.path.clone())
            .collect();
        let dir = self.archive.log_dir();
        let mut at = self.parent;
        while let Some(v) = at {
            let entry = log::read(&dir, v)?;
            if entry.rows.contains_key(marker) {
                return Ok(Some(added));
            }
            // Compactions' merges too: their rows may be of files never rolled up.
            added.extend(
                entry
                    .files
                    .get(table)
                    .into_iter()
                    .flatten()
                    .map(|f| f.path.clone()),
            );
            at = entry.parent;
        }
        Ok(None)
    }

    async fn replace_with(
        &mut self,
        table: &str,
        batches: Vec<RecordBatch>,
        replaced: delta::Replaced<'_>,
    ) -> Result<u64> {
        let schema = self.archive.schemas().get(table)?;
        for b in &batches {
            check_batch(schema, b)?;
        }
        let rows: u64 = batches.iter().map(|b| b.num_rows() as u64).sum();
        self.table(table).await?;
        let t = self.tables.remove(table).expect("loaded above");
        let before = delta::active_files(table, &t).await?;
        let notes = self.notes.remove(table).unwrap_or_default();
        let t = delta::overwrite(
            table,
            t,
            batches,
            replaced,
            writer_properties(),
            self.version,
            &self.run_id,
            &notes,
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

    pub(super) fn record_file_changes(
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
}

/// Files of a table with their Delta statistics (see [`Txn::files_seen`]).
pub struct SeenFiles {
    pub plan: crate::archive::snapshot::TableFiles,
    stats: Vec<Option<String>>,
}

impl SeenFiles {
    /// Without the files whose statistics put every value of an Int64 column outside the
    /// bounds.
    /// [`SeenFiles::within`], keeping these files for another look.
    pub fn clone_within(&self, bounds: (&str, i64, i64)) -> crate::archive::snapshot::TableFiles {
        let mut plan = self.plan.clone();
        plan.files = self
            .plan
            .files
            .iter()
            .zip(&self.stats)
            .filter(|(_, s)| !delta::stats_outside(s.as_deref(), bounds))
            .map(|(f, _)| f.clone())
            .collect();
        plan
    }

    /// The least and greatest value of an Int64 column over the files `keep` picks, from
    /// their statistics; None when one of them has none (or none is picked).
    pub fn bounds(
        &self,
        keep: impl Fn(&std::path::PathBuf) -> bool,
        column: &str,
    ) -> Option<(i64, i64)> {
        let mut out: Option<(i64, i64)> = None;
        for (f, s) in self.plan.files.iter().zip(&self.stats) {
            if keep(f) {
                let (lo, hi) = delta::stats_bounds(s.as_deref(), column)?;
                out = Some(out.map_or((lo, hi), |(a, b)| (a.min(lo), b.max(hi))));
            }
        }
        out
    }

    pub fn within(self, bounds: (&str, i64, i64)) -> crate::archive::snapshot::TableFiles {
        let mut plan = self.plan;
        plan.files = std::mem::take(&mut plan.files)
            .into_iter()
            .zip(&self.stats)
            .filter(|(_, s)| !delta::stats_outside(s.as_deref(), bounds))
            .map(|(f, _)| f)
            .collect();
        plan
    }
}
