//! `florarch export`: one archive version as an archive of its own, to hand a paper's data
//! over whole. The new archive holds exactly the data files that version reads (copied), each
//! table as a Delta table whose first commit adds them with their statistics (so every Delta
//! reader reads it), the schema each table had then, one archive log entry under the same
//! version number (recording every file's sha256, so `verify` checks them), and the tags
//! that named the version. Lineage comes along: `sources`, `runs` and `quarantine` are
//! tables like the others.

use super::log::{self, FileRecord, LogEntry, TablePin};
use super::{delta, tags, Archive, ArchiveError, AsOf, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// What `export` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ExportReport {
    pub archive_version: u64,
    pub destination: String,
    pub tables: usize,
    pub files: usize,
    pub bytes: u64,
    pub tags: Vec<String>,
}

/// Writes archive version `as_of` of `archive` to `dest` (a new or empty folder).
pub async fn export(
    archive: &Archive,
    as_of: &AsOf,
    dest: &Path,
    command: &str,
) -> Result<ExportReport> {
    let snapshot = archive.snapshot(as_of)?;
    let version = snapshot.version();
    let recorded = log::recorded_files(&archive.log_dir(), version)?;
    let out = Archive::create_destination(dest, archive.schemas().clone())?;
    let run_id = uuid::Uuid::new_v4().to_string();
    let mut report = ExportReport {
        archive_version: version,
        destination: out.name(),
        tables: 0,
        files: 0,
        bytes: 0,
        tags: vec![],
    };
    let mut pins = BTreeMap::new();
    let mut files: BTreeMap<String, Vec<FileRecord>> = BTreeMap::new();
    for (name, pin) in &snapshot.entry().tables {
        let source = delta::load(name, archive.table_url(name)?, Some(pin.delta_version)).await?;
        let mut table = delta::create_like(out.table_url(name)?, name, &source).await?;
        let (from, to) = (archive.table_path(name), out.table_path(name));
        let mut adds = Vec::new();
        for (rel, add) in delta::active_adds(name, &source).await? {
            let (src, dst) = (from.join(&rel), to.join(&rel));
            if let Some(parent) = dst.parent() {
                std::fs::create_dir_all(parent).map_err(|e| ArchiveError::io(parent, e))?;
            }
            super::remote::fetch_one(&src)?;
            let bytes = std::fs::copy(&src, &dst).map_err(|e| ArchiveError::io(&src, e))?;
            let (_, sha256) = recorded.get(&(name.clone(), rel.clone())).ok_or_else(|| {
                ArchiveError::Invalid(format!(
                    "table {name}: {rel} is in Delta version {} but no archive commit recorded its sha256; run `florarch verify`",
                    pin.delta_version
                ))
            })?;
            files.entry(name.clone()).or_default().push(FileRecord {
                path: rel,
                bytes,
                sha256: sha256.clone(),
            });
            report.files += 1;
            report.bytes += bytes;
            adds.push(add);
        }
        let delta_version = if adds.is_empty() {
            delta::version_of(&table)
        } else {
            delta::commit_adds(
                name,
                &mut table,
                adds,
                version,
                &run_id,
                &Default::default(),
            )
            .await?
        };
        pins.insert(
            name.clone(),
            TablePin {
                delta_version,
                schema_version: pin.schema_version,
            },
        );
        report.tables += 1;
    }
    let entry = LogEntry {
        version,
        parent: None,
        time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
        run_id,
        operation: "export".into(),
        command: command.into(),
        florarch_version: env!("CARGO_PKG_VERSION").to_string(),
        tables: pins,
        rows: BTreeMap::new(),
        sources: vec![],
        files,
        removed_files: BTreeMap::new(),
        compacted: BTreeMap::new(),
        repaired: vec![],
        commit_sha256: Default::default(),
        entry_sha256: None,
    };
    log::write_new(&out.log_dir(), &entry)?;
    out.publish()?;
    for t in tags::list(archive)?
        .into_iter()
        .filter(|t| t.version == version)
    {
        tags::create(&out, &t.name, &AsOf::Version(version), t.message.as_deref())?;
        report.tags.push(t.name);
    }
    Ok(report)
}
