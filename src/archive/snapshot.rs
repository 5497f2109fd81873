//! Snapshots: an archive version resolved to the Delta version of every table.

use super::{delta, log, Archive, ArchiveError, LogEntry, Result};
use deltalake::DeltaTable;
use std::path::PathBuf;

/// Which archive version to read.
#[derive(Debug, Clone, PartialEq)]
pub enum AsOf {
    Head,
    Version(u64),
    /// The newest version committed at or before this time.
    Time(chrono::DateTime<chrono::Utc>),
    /// The version a tag names (`florarch tag`).
    Tag(String),
}

/// An `--as-of` that is neither a version, a time nor a tag name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "'{text}' is neither an archive version (an integer), an RFC 3339 time nor a tag: {reason}"
)]
pub struct ParseAsOfError {
    pub text: String,
    pub reason: String,
}

impl std::str::FromStr for AsOf {
    type Err = ParseAsOfError;
    /// An integer is a version, a name that starts with a letter a tag; anything else must
    /// be an RFC 3339 time.
    fn from_str(s: &str) -> std::result::Result<AsOf, ParseAsOfError> {
        if let Ok(v) = s.parse::<u64>() {
            return Ok(AsOf::Version(v));
        }
        if s.starts_with(|c: char| c.is_ascii_alphabetic()) {
            return super::tags::check_name(s)
                .map(|()| AsOf::Tag(s.to_string()))
                .map_err(|reason| ParseAsOfError {
                    text: s.into(),
                    reason,
                });
        }
        chrono::DateTime::parse_from_rfc3339(s)
            .map(|t| AsOf::Time(t.with_timezone(&chrono::Utc)))
            .map_err(|e| ParseAsOfError {
                text: s.into(),
                reason: e.to_string(),
            })
    }
}

/// What a reader needs to scan one table version: its data files, columns and partitions.
#[derive(Debug, Clone)]
pub struct TableFiles {
    pub table: String,
    pub files: Vec<PathBuf>,
    /// Columns in table order: (name, Arrow type), from the Delta metadata of the version.
    pub columns: Vec<(String, arrow::datatypes::DataType)>,
    pub partition_by: Vec<String>,
}

impl TableFiles {
    pub async fn of(name: &str, table: &DeltaTable, dir: &std::path::Path) -> Result<TableFiles> {
        let mut plan = TableFiles::of_columns(name, table)?;
        plan.files = delta::active_files(name, table)
            .await?
            .into_iter()
            .map(|f| dir.join(f.path))
            .collect();
        super::remote::fetch_missing(&plan.files)?;
        Ok(plan)
    }

    /// The table's columns and partitions, without its files (no pass over the log).
    pub fn of_columns(name: &str, table: &DeltaTable) -> Result<TableFiles> {
        Ok(TableFiles {
            table: name.to_string(),
            files: Vec::new(),
            columns: delta::columns(name, table)?,
            partition_by: delta::partition_columns(name, table)?,
        })
    }
}

/// A table of a snapshot: its loaded Delta version and the local paths of its data files.
pub struct SnapshotTable {
    pub name: String,
    pub table: DeltaTable,
    pub files: Vec<PathBuf>,
}

/// The archive as of one archive version.
#[derive(Debug, Clone)]
pub struct Snapshot {
    archive: Archive,
    entry: LogEntry,
    /// The tag the version was named by, when it was resolved from one.
    tag: Option<String>,
}

impl Snapshot {
    pub fn resolve(archive: &Archive, as_of: &AsOf) -> Result<Snapshot> {
        let dir = archive.log_dir();
        // The newest version and a pinned one are found without listing the log folder.
        let Some(latest) = log::latest(&dir)? else {
            return Err(archive.head().unwrap_err());
        };
        let version = match as_of {
            AsOf::Head => latest,
            AsOf::Tag(name) => super::tags::version_of(archive, name)?,
            AsOf::Version(v) => {
                if !log::exists(&dir, *v) {
                    return Err(ArchiveError::NoSuchVersion { asked: *v, latest });
                }
                *v
            }
            AsOf::Time(t) => {
                // Entries are small; read them newest first until one is old enough.
                let mut found = None;
                for &v in log::versions(&dir)?.iter().rev() {
                    let e = log::read(&dir, v)?;
                    if e.time_utc().is_some_and(|et| et <= *t) {
                        found = Some(v);
                        break;
                    }
                }
                found.ok_or_else(|| ArchiveError::NoVersionAt(t.to_rfc3339()))?
            }
        };
        Ok(Snapshot {
            archive: archive.clone(),
            entry: log::read(&dir, version)?,
            tag: match as_of {
                AsOf::Tag(name) => Some(name.clone()),
                _ => None,
            },
        })
    }

    /// The tag this snapshot was resolved from (`--as-of TAG`), for results to record.
    pub fn tag(&self) -> Option<&str> {
        self.tag.as_deref()
    }

    pub fn version(&self) -> u64 {
        self.entry.version
    }

    pub fn entry(&self) -> &LogEntry {
        &self.entry
    }

    pub fn archive(&self) -> &Archive {
        &self.archive
    }

    /// Tables pinned at this version.
    pub fn table_names(&self) -> impl Iterator<Item = &str> {
        self.entry.tables.keys().map(|s| s.as_str())
    }

    /// The files and columns of one table at its pinned version.
    pub async fn table_files(&self, name: &str) -> Result<TableFiles> {
        self.table_files_within(name, &[]).await
    }

    /// As [`Snapshot::table_files`], without the files whose statistics put every value of
    /// an Int64 column outside its bounds (column, lo, hi): rows outside them are not asked
    /// for, so such files need not be opened.
    pub async fn table_files_within(
        &self,
        name: &str,
        bounds: &[(&str, i64, i64)],
    ) -> Result<TableFiles> {
        let table = self.load(name).await?;
        if bounds.is_empty() {
            return TableFiles::of(name, &table, &self.archive.table_path(name)).await;
        }
        let mut plan = TableFiles::of_columns(name, &table)?;
        let dir = self.archive.table_path(name);
        let mut files = delta::active_files_with_stats(name, &table).await?;
        files.retain(|(_, stats)| {
            !bounds
                .iter()
                .any(|b| delta::stats_outside(stats.as_deref(), *b))
        });
        files.sort();
        plan.files = files.into_iter().map(|(rel, _)| dir.join(rel)).collect();
        super::remote::fetch_missing(&plan.files)?;
        Ok(plan)
    }

    /// Loads one table at its pinned version, with the paths of its active files.
    pub async fn table(&self, name: &str) -> Result<SnapshotTable> {
        let table = self.load(name).await?;
        let dir = self.archive.table_path(name);
        let files: Vec<PathBuf> = delta::active_files(name, &table)
            .await?
            .into_iter()
            .map(|f| dir.join(f.path))
            .collect();
        super::remote::fetch_missing(&files)?;
        Ok(SnapshotTable {
            name: name.to_string(),
            table,
            files,
        })
    }

    /// One table's Delta table at its pinned version.
    async fn load(&self, name: &str) -> Result<DeltaTable> {
        let pin = self.entry.tables.get(name).ok_or_else(|| {
            ArchiveError::Invalid(format!(
                "no table '{name}' in archive version {} (tables: {})",
                self.entry.version,
                self.table_names().collect::<Vec<_>>().join(", ")
            ))
        })?;
        let url = self.archive.table_url(name)?;
        if let Some(sha) = self.entry.commit_sha256.get(name) {
            let dir = self.archive.table_path(name);
            delta::check_pinned_commit(name, &dir, pin.delta_version, self.entry.version, sha)?;
        }
        delta::load(name, url, Some(pin.delta_version)).await
    }
}
