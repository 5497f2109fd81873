//! Staging: each source's rows written through a stage of its own, then accepted into the
//! commit with its `sources` row, or rejected (its files removed, its quarantine row kept);
//! the sources the archive already holds.

use super::*;

impl<'a> Txn<'a> {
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
            let t = self.table(table).await?;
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

    /// Adds a data file written into `table`'s folder (see `datafile`) to the stage.
    pub(super) fn add_file(
        &mut self,
        stage: &mut Stage,
        table: &str,
        file: crate::archive::datafile::WrittenFile,
    ) {
        stage.files.entry(table.to_string()).or_default().push(file);
    }

    /// Merges a source's sorted points (see `archive::points`) into data files of `table` in
    /// `partition` and adds them to the stage.
    pub fn write_points(
        &mut self,
        stage: &mut Stage,
        table: &str,
        partition: &[(String, String)],
        source_sha256: &str,
        points: crate::archive::points::SortedPoints,
    ) -> Result<()> {
        let schema = self.archive.schemas().get(table)?;
        let sink = crate::archive::layout::FileSink::new(self.archive.root().to_path_buf());
        for file in
            crate::archive::points::write_sorted(&sink, schema, partition, source_sha256, points)?
        {
            self.add_file(stage, table, file);
        }
        Ok(())
    }

    /// Writes a whole row group of `table` (rows a reader ordered and encoded itself, see
    /// `datafile::ColumnGroup`) into the stage's current file of that partition.
    pub fn write_group(
        &mut self,
        stage: &mut Stage,
        table: &str,
        group: crate::archive::datafile::ColumnGroup,
    ) -> Result<()> {
        let schema = self.archive.schemas().get(table)?;
        let threads = crate::util::cores();
        stage.write_group(
            &self.archive.table_path(table),
            schema,
            group,
            crate::archive::layout::file_columns(table),
            threads,
        )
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
                entry.0.push(self.known_file(&table, f));
            }
        }
        for (table, (adds, rows)) in writers {
            self.pending.entry(table.clone()).or_default().extend(adds);
            *self.rows.entry(table.clone()).or_default() += rows;
            if table != crate::schema::tables::QUARANTINE {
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
            self.write(&mut stage, crate::schema::tables::QUARANTINE, batch)
                .await?;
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

    /// A file whose sha256 is already in the archive (ingested, or empty) or earlier in this
    /// transaction: where and when it was recorded.
    pub async fn known_source(&mut self, sha256: &str) -> Result<Option<KnownSource>> {
        if let Some(r) = self.sources.iter().find(|r| {
            r.sha256 == sha256
                && !matches!(r.outcome, SourceOutcome::Rejected | SourceOutcome::Copy)
        }) {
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
            let dir = self.archive.table_path(tables::SOURCES);
            let table = self.table(tables::SOURCES).await?;
            self.known = Some(
                lineage::known_sources(table, &dir)
                    .instrument(tracing::debug_span!("known_sources"))
                    .await?,
            );
        }
        Ok(self.known.as_ref().expect("loaded above"))
    }

    /// Lineage rows are accepted like a source's, without a sources row of their own.
    pub(super) async fn flush_lineage(&mut self, stage: Stage) -> Result<()> {
        let mut finished: Vec<(String, Vec<Add>, u64)> = Vec::new();
        for (table, w) in stage.writers {
            let (adds, rows) = w.finish(&table).await?;
            finished.push((table, adds, rows));
        }
        for (table, files) in stage.files {
            let rows = files.iter().map(|f| f.rows).sum();
            let adds = files
                .into_iter()
                .map(|f| self.known_file(&table, f))
                .collect();
            finished.push((table, adds, rows));
        }
        for (table, adds, rows) in finished {
            self.pending.entry(table.clone()).or_default().extend(adds);
            if table != crate::schema::tables::RUNS {
                *self.rows.entry(table).or_default() += rows;
            }
        }
        Ok(())
    }

    /// A data file of florarch's writer joins the commit: its record (size, sha256) kept, so
    /// that the commit does not read it again, and its add action.
    pub(super) fn known_file(
        &mut self,
        table: &str,
        f: crate::archive::datafile::WrittenFile,
    ) -> Add {
        self.written.insert(
            (table.to_string(), f.path.clone()),
            FileRecord {
                path: f.path.clone(),
                bytes: f.bytes,
                sha256: f.sha256.clone(),
            },
        );
        f.into_add(true)
    }
}
