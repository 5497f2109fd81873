//! `florarch manifest`: the exact data files of one archive version, per table, with their
//! partition values — what an engine outside florarch (Spark, Dask, Trino, Athena) needs to
//! read that version and no other. As JSON, or as the folders Delta's
//! `generate symlink_format_manifest` writes for Presto, Trino and Athena: one `manifest`
//! file per partition listing its files' URIs.

use super::{delta, Archive, ArchiveError, AsOf, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One data file of a pinned table version.
#[derive(Debug, Clone, Serialize)]
pub struct ManifestFile {
    /// Absolute URI (`file:///...`, or `s3://...` for an archive in a bucket).
    pub uri: String,
    /// Path relative to the table folder.
    pub path: String,
    pub partition_values: BTreeMap<String, Option<String>>,
    pub bytes: i64,
    /// Rows, from the file's Delta statistics.
    pub rows: Option<u64>,
}

/// One table at the Delta version an archive version pins.
#[derive(Debug, Clone, Serialize)]
pub struct TableManifest {
    pub table: String,
    pub delta_version: u64,
    pub schema_version: u32,
    pub partition_by: Vec<String>,
    /// Columns in table order: (name, Arrow type).
    pub columns: Vec<(String, String)>,
    pub files: Vec<ManifestFile>,
}

/// The files of every table (or one) of an archive version.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    pub archive_version: u64,
    pub tag: Option<String>,
    pub tables: Vec<TableManifest>,
}

/// The manifest of archive version `as_of`, of table `only` or of every table.
pub async fn manifest(archive: &Archive, as_of: &AsOf, only: Option<&str>) -> Result<Manifest> {
    let snapshot = archive.snapshot(as_of)?;
    if let Some(t) = only {
        if !snapshot.entry().tables.contains_key(t) {
            return Err(ArchiveError::UnknownTable(t.to_string()));
        }
    }
    let mut tables = Vec::new();
    for (name, pin) in &snapshot.entry().tables {
        if only.is_some_and(|t| t != name) {
            continue;
        }
        let table = delta::load(name, archive.table_url(name)?, Some(pin.delta_version)).await?;
        let dir = archive.table_path(name);
        let mut files = Vec::new();
        for (rel, add) in delta::active_adds(name, &table).await? {
            let path = dir.join(&rel);
            // An archive in a bucket is read from the bucket, not this machine's mirror.
            let uri = match archive.remote() {
                Some(_) => archive.uri_of(&path),
                None => url::Url::from_file_path(&path)
                    .map_err(|()| {
                        ArchiveError::Invalid(format!("{}: not an absolute path", path.display()))
                    })?
                    .to_string(),
            };
            let rows = add
                .stats
                .as_deref()
                .and_then(|s| serde_json::from_str::<serde_json::Value>(s).ok())
                .and_then(|s| s["numRecords"].as_u64());
            files.push(ManifestFile {
                uri,
                path: rel,
                partition_values: add.partition_values.into_iter().collect(),
                bytes: add.size,
                rows,
            });
        }
        files.sort_by(|a, b| a.path.cmp(&b.path));
        tables.push(TableManifest {
            table: name.clone(),
            delta_version: pin.delta_version,
            schema_version: pin.schema_version,
            partition_by: delta::partition_columns(name, &table)?,
            columns: delta::columns(name, &table)?
                .into_iter()
                .map(|(n, t)| (n, t.to_string()))
                .collect(),
            files,
        });
    }
    Ok(Manifest {
        archive_version: snapshot.version(),
        tag: snapshot.tag().map(String::from),
        tables,
    })
}

/// Writes `m` as JSON (one line) to the file `out`.
pub fn write_json(m: &Manifest, out: &Path) -> Result<()> {
    let json = serde_json::to_string(m).expect("manifests serialise");
    std::fs::write(out, json + "\n").map_err(|e| ArchiveError::io(out, e))
}

/// Writes `m` as Delta's symlink-format manifests under `out`:
/// `<out>/<table>/_symlink_format_manifest/[<column>=<value>/...]manifest`, one URI a line.
/// Returns the number of manifest files written.
pub fn write_symlink_format(m: &Manifest, out: &Path) -> Result<usize> {
    let mut written = 0;
    for t in &m.tables {
        let mut by_partition: BTreeMap<String, Vec<&str>> = BTreeMap::new();
        for f in &t.files {
            let dir: Vec<String> = t
                .partition_by
                .iter()
                .map(|c| {
                    let v = f.partition_values.get(c).cloned().flatten();
                    format!(
                        "{c}={}",
                        v.as_deref().unwrap_or("__HIVE_DEFAULT_PARTITION__")
                    )
                })
                .collect();
            by_partition.entry(dir.join("/")).or_default().push(&f.uri);
        }
        let root = out.join(&t.table).join("_symlink_format_manifest");
        for (partition, uris) in by_partition {
            let dir = root.join(&partition);
            std::fs::create_dir_all(&dir).map_err(|e| ArchiveError::io(&dir, e))?;
            let file = dir.join("manifest");
            let text: String = uris.iter().map(|u| format!("{u}\n")).collect();
            std::fs::write(&file, text).map_err(|e| ArchiveError::io(&file, e))?;
            written += 1;
        }
    }
    Ok(written)
}
