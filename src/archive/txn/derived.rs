//! What derivations and maintenance write: derived rows, whole-table replacements,
//! compaction, and the tables as this transaction sees them.

use super::*;

impl<'a> Txn<'a> {
    /// Compacts a table's small files (Delta optimize). Time travel is kept: removed files
    /// stay on disk and earlier versions still read them.
    pub async fn compact(&mut self, table: &str, target_bytes: u64) -> Result<(u64, u64)> {
        let t = self
            .tables
            .remove(table)
            .ok_or_else(|| ArchiveError::UnknownTable(table.to_string()))?;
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
        if added > 0 || removed > 0 {
            crash::point(&format!("after-compact:{table}"));
        }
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
    pub async fn scan_plan(&self, table: &str) -> Result<crate::archive::snapshot::TableFiles> {
        let t = self
            .tables
            .get(table)
            .ok_or_else(|| ArchiveError::UnknownTable(table.to_string()))?;
        crate::archive::snapshot::TableFiles::of(table, t, &self.archive.table_path(table)).await
    }

    /// `plan` (from [`Txn::scan_plan`]) without the files whose statistics put every value
    /// of an Int64 column outside the bounds.
    pub async fn narrow(
        &self,
        mut plan: crate::archive::snapshot::TableFiles,
        within: (&str, i64, i64),
    ) -> Result<crate::archive::snapshot::TableFiles> {
        let t = self
            .tables
            .get(&plan.table)
            .ok_or_else(|| ArchiveError::UnknownTable(plan.table.clone()))?;
        let outside = delta::files_outside(&plan.table, t, within).await?;
        let dir = self.archive.table_path(&plan.table);
        plan.files.retain(|f| {
            f.strip_prefix(&dir)
                .map_or(true, |rel| !outside.contains(&*rel.to_string_lossy()))
        });
        Ok(plan)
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
            .ok_or_else(|| ArchiveError::UnknownTable(table.to_string()))?;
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
