//! The commit: one Delta version per touched table, the lineage tables, and the archive
//! log entry written last.

use super::*;

/// Files a lineage table may hold before a commit compacts it, and the compacted size.
const LINEAGE_FILES: usize = 16;
const LINEAGE_TARGET_BYTES: u64 = 256 << 20;

impl<'a> Txn<'a> {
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

        crash::point("before-table-commits");
        self.commit_pending().await?;
        self.compact_lineage().await?;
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

    /// Every commit adds a small file to `sources` and `runs` (and often `quarantine`), which
    /// every writer reads whole (the known sources) and readers scan: once a table holds
    /// `LINEAGE_FILES` files they are compacted into one, in this commit, so that the cost
    /// of a commit stays flat over years of nightly runs (the soak benchmark).
    async fn compact_lineage(&mut self) -> Result<()> {
        for table in [tables::SOURCES, tables::RUNS, tables::QUARANTINE] {
            let Some(t) = self.tables.get(table) else {
                continue;
            };
            if delta::active_files(table, t).await?.len() >= LINEAGE_FILES {
                self.compact(table, LINEAGE_TARGET_BYTES).await?;
            }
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
}
