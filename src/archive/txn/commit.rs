//! The commit: one Delta version per touched table, the lineage tables, and the archive
//! log entry written last.

use super::*;
use tracing::Instrument;

/// Files of one tier a partition may hold before a commit that wrote to it merges them
/// (compaction merges files within a partition only; see `archive::compaction`).
const SMALL_FILES: usize = 16;
/// Tables compacted that way, each towards its file size (a file this large is not small).
/// The lineage tables are small whole; appended records grow by a file per source, and a
/// file of 32 MB is large enough to stop rewriting it. (`sensor_readings` is partitioned
/// by month: a month's nightly logs, or a day's hourly ones, are merged in their month.)
const COMPACTED: [(&str, u64); 8] = [
    (tables::SOURCES, 256 << 20),
    (tables::RUNS, 256 << 20),
    (tables::QUARANTINE, 256 << 20),
    (tables::SENSOR_READINGS, 32 << 20),
    (tables::MARKER_FRAMES, 32 << 20),
    (tables::MARKER_POINTS, 32 << 20),
    (tables::STEM_TRACKS, 32 << 20),
    // A night's rollups are a small file of their own (see `derive::rollups`).
    (tables::SENSOR_ROLLUPS, 32 << 20),
];

impl<'a> Txn<'a> {
    /// Writes the `sources` and `runs` rows, commits one Delta version per touched table, and
    /// finally the archive log entry. Returns the committed entry.
    pub async fn commit(mut self) -> Result<LogEntry> {
        self.write_lineage_rows()
            .instrument(tracing::debug_span!("lineage_rows"))
            .await?;
        crash::point("before-table-commits");
        self.commit_pending().await?;
        self.compact_small_files()
            .instrument(tracing::debug_span!("compact_small_files"))
            .await?;
        crash::point("before-log");
        let entry = self.log_entry();
        tracing::debug_span!("log_entry")
            .in_scope(|| log::write_new(&self.archive.log_dir(), &entry))?;
        // In a bucket the version exists once published; until then only this mirror has it.
        self.archive.publish()?;
        if let Some(claim) = self.claim.take() {
            claim.committed();
        }
        crash::point("after-log");
        Ok(entry)
    }

    /// The `sources` rows of this commit's sources and its `runs` row, staged for the commit.
    async fn write_lineage_rows(&mut self) -> Result<()> {
        let rejected = self
            .sources
            .iter()
            .filter(|s| s.outcome == SourceOutcome::Rejected)
            .count() as u64;
        let ingested = self.sources.len() as u64 - rejected;
        let quarantined: u64 = self.sources.iter().map(|s| s.quarantined).sum();
        if !self.sources.is_empty() {
            let schema = self
                .archive
                .schemas()
                .get(crate::schema::tables::SOURCES)?
                .arrow_schema();
            let batch = lineage::sources_batch(schema, &self.sources, &self.run_id, self.version)?;
            let mut stage = self.stage();
            self.write(&mut stage, crate::schema::tables::SOURCES, batch)
                .await?;
            self.flush_lineage(stage).await?;
        }
        let mut rows = self.rows.clone();
        rows.insert(crate::schema::tables::RUNS.into(), 1);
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
        let batch = lineage::runs_batch(
            self.archive
                .schemas()
                .get(crate::schema::tables::RUNS)?
                .arrow_schema(),
            &run,
        )?;
        let mut stage = self.stage();
        self.write(&mut stage, crate::schema::tables::RUNS, batch)
            .await?;
        self.flush_lineage(stage).await?;
        self.rows = rows;
        Ok(())
    }

    /// The archive log entry of this commit (its tables pinned at their new versions).
    fn log_entry(&mut self) -> LogEntry {
        LogEntry {
            version: self.version,
            parent: self.parent,
            time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
            run_id: self.run_id.clone(),
            operation: self.opts.operation.clone(),
            command: self.opts.command.clone(),
            florarch_version: env!("CARGO_PKG_VERSION").to_string(),
            tables: self.pins.clone(),
            rows: std::mem::take(&mut self.rows),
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
            compacted: std::mem::take(&mut self.compacted),
            repaired: self.repaired.clone(),
            commit_sha256: self.commit_hashes(),
            entry_sha256: None,
        }
    }

    /// The sha256 of each table's pinned Delta commit: carried from the parent entry where
    /// the pin did not move (so that damage since is not blessed), hashed where it moved or
    /// the parent has none.
    fn commit_hashes(&self) -> std::collections::BTreeMap<String, String> {
        self.pins
            .iter()
            .filter_map(|(table, pin)| {
                if let Some((v, sha)) = self.parent_commits.get(table) {
                    if *v == pin.delta_version {
                        return Some((table.clone(), sha.clone()));
                    }
                }
                let dir = self.archive.table_path(table);
                let path = super::super::delta::commit_path(&dir, pin.delta_version);
                let (sha, _) = crate::util::sha256_file(&path).ok()?;
                Some((table.clone(), sha))
            })
            .collect()
    }

    /// Every commit adds a small file to `sources` and `runs` (and often `quarantine`), and
    /// every source one to the tables it fills. Writers read these tables' logs, and readers
    /// open every file: once a partition of a table this commit wrote holds `SMALL_FILES`
    /// small files, they are compacted in this commit, so that a night's run and query cost
    /// the same after years as in the first weeks (the soak benchmark).
    async fn compact_small_files(&mut self) -> Result<()> {
        for (table, target_bytes) in COMPACTED {
            // A table appended without loading its log is looked at when it is loaded for its
            // checkpoint: it gathers at most `CHECKPOINT_EVERY` small files more.
            if !self.touched.contains(table) || !self.tables.contains_key(table) {
                continue;
            }
            // The partitions this commit wrote (its files so far are all added ones).
            let written: std::collections::BTreeSet<String> = self
                .files
                .get(table)
                .into_iter()
                .flatten()
                .map(|f| compaction::partition_of(&f.path).to_string())
                .collect();
            let pick = compaction::Pick::Tiered {
                min_files: SMALL_FILES,
                written: &written,
            };
            self.compact(table, target_bytes, pick).await?;
        }
        Ok(())
    }

    /// Commits every table's accepted files as one Delta version each (the archive version is
    /// still not visible: its log entry comes last).
    pub(super) async fn commit_pending(&mut self) -> Result<()> {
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
            let (version, run_id) = (self.version, self.run_id.clone());
            let notes = self.notes.remove(&name).unwrap_or_default();
            let span = tracing::debug_span!("commit", table = name.as_str());
            let v = match self.tables.get_mut(&name) {
                Some(table) => {
                    delta::commit_adds(&name, table, adds, version, &run_id, &notes)
                        .instrument(span)
                        .await?
                }
                // Never loaded: its pin is its latest version (see `archive::unloaded`).
                None => {
                    let pin = self
                        .pins
                        .get(&name)
                        .ok_or_else(|| ArchiveError::UnknownTable(name.clone()))?;
                    let url = self.archive.table_url(&name)?;
                    let partition_by = &self.archive.schemas().get(&name)?.partition_by;
                    let (v, loaded) = unloaded::append(
                        &name,
                        url,
                        partition_by,
                        pin.delta_version,
                        adds,
                        version,
                        &run_id,
                        &notes,
                    )
                    .instrument(span)
                    .await?;
                    if let Some(table) = loaded {
                        self.tables.insert(name.clone(), table);
                    }
                    v
                }
            };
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
}
