//! The Delta Lake operations florarch uses, each a thin call into the `deltalake` crate.

use super::{ArchiveError, Result};
use crate::schema::{ColumnSpec, TableSchema};
use deltalake::kernel::engine::arrow_conversion::TryIntoKernel;
use deltalake::kernel::transaction::{CommitBuilder, CommitProperties};
use deltalake::kernel::{Action, Add, Remove, StructField, StructType, Transaction};
use deltalake::protocol::{DeltaOperation, SaveMode};
use deltalake::{DeltaTable, TableProperty};
use futures::TryStreamExt;
use std::collections::BTreeSet;
use tracing::Instrument;
use url::Url;

/// The application id of florarch's idempotent Delta transactions: each table commit carries
/// `txn(florarch, archive version)`, so a table version can be traced to its archive commit.
pub const APP_ID: &str = "florarch";

/// A growth history is never vacuumed away: keep removed files and log entries for a century.
const RETENTION: &str = "interval 36500 days";

/// Creates the Delta table of `schema` at `url`, with history-keeping properties.
pub async fn create_table(url: Url, schema: &TableSchema) -> Result<DeltaTable> {
    let arrow = schema.arrow_schema();
    let kernel: StructType = arrow
        .as_ref()
        .try_into_kernel()
        .map_err(|e| ArchiveError::delta(&schema.name, e))?;
    let fields: Vec<StructField> = kernel.fields().cloned().collect();
    create_with(url, schema, fields, schema.partition_by.clone()).await
}

/// Creates a table at `url` with the columns and partitions `source` has at its loaded
/// version (an export keeps the schema a version had).
pub async fn create_like(url: Url, name: &str, source: &DeltaTable) -> Result<DeltaTable> {
    let snapshot = source
        .snapshot()
        .map_err(|e| ArchiveError::delta(name, e))?;
    let fields: Vec<StructField> = snapshot.schema().fields().cloned().collect();
    let partitions = snapshot.metadata().partition_columns().to_vec();
    let schema = crate::schema::SchemaSet::embedded()
        .get(name)
        .map_err(|_| ArchiveError::UnknownTable(name.to_string()))?;
    create_with(url, schema, fields, partitions).await
}

async fn create_with(
    url: Url,
    schema: &TableSchema,
    fields: Vec<StructField>,
    partitions: Vec<String>,
) -> Result<DeltaTable> {
    if let Ok(dir) = url.to_file_path() {
        std::fs::create_dir_all(&dir).map_err(|e| ArchiveError::io(&dir, e))?;
    }
    super::store::register();
    let table = DeltaTable::try_from_url(url)
        .await
        .map_err(|e| ArchiveError::delta(&schema.name, e))?;
    table
        .create()
        .with_table_name(&schema.name)
        .with_comment(&schema.description)
        .with_columns(fields)
        .with_partition_columns(partitions)
        .with_save_mode(SaveMode::Ignore)
        .with_configuration_property(TableProperty::LogRetentionDuration, Some(RETENTION))
        .with_configuration_property(TableProperty::DeletedFileRetentionDuration, Some(RETENTION))
        .with_configuration_property(TableProperty::EnableExpiredLogCleanup, Some("false"))
        .with_configuration_property(
            TableProperty::DataSkippingStatsColumns,
            schema.stats_columns.as_ref().map(|c| c.join(",")),
        )
        .await
        .map_err(|e| ArchiveError::delta(&schema.name, e))
}

/// Loads a table at a version (the latest when `None`).
pub async fn load(table: &str, url: Url, version: Option<u64>) -> Result<DeltaTable> {
    super::store::register();
    let log_url = url.clone();
    let result = async {
        match version {
            Some(v) => deltalake::open_table_with_version(url, v).await,
            None => deltalake::open_table(url).await,
        }
    }
    .instrument(tracing::debug_span!("load", table))
    .await;
    result.map_err(|e| match damaged_commit(&log_url, version) {
        Some(file) => ArchiveError::delta(table, format!("{file}: {e}")),
        None => ArchiveError::delta(table, e),
    })
}

/// The Delta commit file of version `version` of the table in `table_dir`.
pub fn commit_path(table_dir: &std::path::Path, version: u64) -> std::path::PathBuf {
    table_dir
        .join("_delta_log")
        .join(format!("{version:020}.json"))
}

/// Whether the pinned Delta commit of `table` (in `table_dir`) is the one archive version
/// `archive_version` recorded (`sha256`): an error naming the file when it is not.
pub fn check_pinned_commit(
    table: &str,
    table_dir: &std::path::Path,
    version: u64,
    archive_version: u64,
    sha256: &str,
) -> Result<()> {
    let path = commit_path(table_dir, version);
    let (actual, _) = crate::util::sha256_file(&path).map_err(|e| ArchiveError::io(&path, e))?;
    if actual == sha256 {
        return Ok(());
    }
    Err(ArchiveError::delta(
        table,
        format!(
            "{}: its sha256 {actual} is not the {sha256} archive version {archive_version} recorded: the commit was changed after it was written",
            path.display()
        ),
    ))
}

/// The first Delta commit of a table's log (up to `version`) that is not one JSON action a
/// line, named with its line: what a load that failed on the log names. None for a table
/// whose log is not a local folder, or whose commits all parse.
fn damaged_commit(url: &Url, version: Option<u64>) -> Option<String> {
    let dir = url.to_file_path().ok()?.join("_delta_log");
    let mut commits: Vec<(u64, std::path::PathBuf)> = std::fs::read_dir(&dir)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let v: u64 = name.strip_suffix(".json")?.parse().ok()?;
            Some((v, e.path()))
        })
        .filter(|(v, _)| version.is_none_or(|max| *v <= max))
        .collect();
    commits.sort();
    for (_, path) in commits {
        let Ok(text) = std::fs::read_to_string(&path) else {
            return Some(format!("{} is not UTF-8 text", path.display()));
        };
        if text.trim().is_empty() {
            return Some(format!("{} is empty", path.display()));
        }
        for (n, line) in text.lines().enumerate() {
            if !line.trim().is_empty() && serde_json::from_str::<serde_json::Value>(line).is_err() {
                return Some(format!(
                    "{} is damaged: line {} is not a JSON action (truncated or changed?)",
                    path.display(),
                    n + 1
                ));
            }
        }
    }
    None
}

pub fn version_of(table: &DeltaTable) -> u64 {
    table.version().unwrap_or(0)
}

/// One active data file of a loaded table version.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct ActiveFile {
    /// Path relative to the table folder, decoded.
    pub path: String,
    pub bytes: i64,
}

/// Every active data file of a loaded table version, in one pass over its log.
async fn active_views(
    name: &str,
    table: &DeltaTable,
) -> Result<Vec<deltalake::kernel::LogicalFileView>> {
    table
        .get_active_add_actions_by_partitions(&[])
        .try_collect()
        .await
        .map_err(|e| ArchiveError::delta(name, e))
}

pub async fn active_files(name: &str, table: &DeltaTable) -> Result<Vec<ActiveFile>> {
    let mut out: Vec<ActiveFile> = active_views(name, table)
        .await?
        .iter()
        .map(|v| ActiveFile {
            path: v.path().into_owned(),
            bytes: v.size(),
        })
        .collect();
    out.sort();
    Ok(out)
}

/// Active data files of a loaded table version with their statistics (the JSON of the
/// add action); paths relative to the table folder, decoded.
pub async fn active_files_with_stats(
    name: &str,
    table: &DeltaTable,
) -> Result<Vec<(String, Option<String>)>> {
    Ok(active_views(name, table)
        .await?
        .iter()
        .map(|v| (v.path().into_owned(), v.stats()))
        .collect())
}

/// The add action of every active data file (with its statistics), by decoded relative path.
/// (`add_action` is deprecated in favour of reading Arrow arrays; an export needs the action
/// itself, path encoding, partition values and statistics exactly as the log had them.)
#[allow(deprecated)]
pub async fn active_adds(name: &str, table: &DeltaTable) -> Result<Vec<(String, Add)>> {
    Ok(active_views(name, table)
        .await?
        .iter()
        .map(|v| (v.path().into_owned(), v.add_action()))
        .collect())
}

/// Whether a file's statistics put every value of an Int64 column outside `lo..=hi`; a
/// file without statistics for the column may hold any value.
pub fn stats_outside(stats: Option<&str>, (column, lo, hi): (&str, i64, i64)) -> bool {
    stats_bounds(stats, column).is_some_and(|(min, max)| max < lo || min > hi)
}

/// The least and greatest value of an Int64 column by a file's statistics, if they have them.
pub fn stats_bounds(stats: Option<&str>, column: &str) -> Option<(i64, i64)> {
    let stats = serde_json::from_str::<serde_json::Value>(stats?).ok()?;
    let bound = |which: &str| stats[which][column].as_i64();
    Some((bound("minValues")?, bound("maxValues")?))
}

/// Column names and Arrow types of a loaded table version.
pub fn columns(
    name: &str,
    table: &DeltaTable,
) -> Result<Vec<(String, arrow::datatypes::DataType)>> {
    let snapshot = table.snapshot().map_err(|e| ArchiveError::delta(name, e))?;
    let schema = snapshot.schema();
    let arrow: arrow::datatypes::Schema =
        deltalake::kernel::engine::arrow_conversion::TryIntoArrow::try_into_arrow(schema.as_ref())
            .map_err(|e: deltalake::arrow::error::ArrowError| ArchiveError::delta(name, e))?;
    Ok(arrow
        .fields()
        .iter()
        .map(|f| (f.name().clone(), f.data_type().clone()))
        .collect())
}

pub fn partition_columns(name: &str, table: &DeltaTable) -> Result<Vec<String>> {
    let snapshot = table.snapshot().map_err(|e| ArchiveError::delta(name, e))?;
    Ok(snapshot.metadata().partition_columns().to_vec())
}

/// A checkpoint every this many table versions (delta-rs's own hook, at 100, is turned off):
/// loading a version then replays at most this many JSON commits after the checkpoint, so a
/// nightly run costs the same in its tenth year as in its first week (the soak benchmark).
pub const CHECKPOINT_EVERY: u64 = 10;

/// Keys a writer adds to a commit's `commitInfo` beside florarch's own (archive version, run
/// id), each starting with `florarch.note.`: facts about the table's content the next writer
/// reads without loading the table (see `super::unloaded::notes`). A compaction, which
/// changes no row, carries its predecessor's forward.
pub type Notes = std::collections::BTreeMap<String, serde_json::Value>;

fn commit_properties(archive_version: u64, run_id: &str) -> CommitProperties {
    commit_properties_noted(archive_version, run_id, &Notes::new())
}

fn commit_properties_noted(archive_version: u64, run_id: &str, notes: &Notes) -> CommitProperties {
    let (metadata, txn) = stamp(archive_version, run_id, notes);
    CommitProperties::default()
        .with_create_checkpoint(false)
        .with_application_transaction(txn)
        .with_metadata(metadata)
}

/// What every florarch commit carries: its archive version and run in `commitInfo` (with the
/// writer's notes), and the archive version as the `florarch` application transaction.
pub(super) fn stamp(
    archive_version: u64,
    run_id: &str,
    notes: &Notes,
) -> (Vec<(String, serde_json::Value)>, Transaction) {
    let mut metadata = vec![
        (
            "florarch.archiveVersion".to_string(),
            serde_json::json!(archive_version),
        ),
        ("florarch.runId".to_string(), serde_json::json!(run_id)),
    ];
    metadata.extend(notes.iter().map(|(k, v)| (k.clone(), v.clone())));
    (metadata, Transaction::new(APP_ID, archive_version as i64))
}

/// Writes the checkpoint of a table's loaded version when it is due. A checkpoint only
/// speeds up loading (its parquet and `_last_checkpoint` are each written whole, then
/// renamed), so a writer killed while writing one leaves every version readable.
pub async fn checkpoint_if_due(name: &str, table: &DeltaTable) -> Result<()> {
    let version = version_of(table);
    if version > 0 && version.is_multiple_of(CHECKPOINT_EVERY) {
        deltalake::checkpoints::create_checkpoint(table, None)
            .instrument(tracing::debug_span!("checkpoint", table = name))
            .await
            .map_err(|e| ArchiveError::delta(name, e))?;
    }
    Ok(())
}

/// Commits data files written by a writer as one append (one new table version).
pub async fn commit_adds(
    name: &str,
    table: &mut DeltaTable,
    adds: Vec<Add>,
    archive_version: u64,
    run_id: &str,
    notes: &Notes,
) -> Result<u64> {
    let operation = write_operation(name, table, SaveMode::Append, None)?;
    let actions = adds.into_iter().map(Action::Add).collect();
    let properties = commit_properties_noted(archive_version, run_id, notes);
    commit(name, table, actions, operation, properties).await
}

/// A write of `mode` to the table's partitions (`predicate`: the rows it replaces).
fn write_operation(
    name: &str,
    table: &DeltaTable,
    mode: SaveMode,
    predicate: Option<String>,
) -> Result<DeltaOperation> {
    let partition_cols = partition_columns(name, table)?;
    Ok(DeltaOperation::Write {
        mode,
        partition_by: (!partition_cols.is_empty()).then_some(partition_cols),
        predicate,
    })
}

/// Commits `actions` as the table's next version, with florarch's transaction and metadata,
/// and a checkpoint when one is due.
async fn commit(
    name: &str,
    table: &mut DeltaTable,
    actions: Vec<Action>,
    operation: DeltaOperation,
    properties: CommitProperties,
) -> Result<u64> {
    let snapshot = table.snapshot().map_err(|e| ArchiveError::delta(name, e))?;
    let finalized = CommitBuilder::from(properties)
        .with_actions(actions)
        .build(Some(snapshot), table.log_store(), operation)
        .await
        .map_err(|e| ArchiveError::delta(name, e))?;
    let version = finalized.version();
    // The commit's post-commit hook already advanced the snapshot to the new version
    // (reloading it would list and replay the log once more).
    table.state = Some(finalized.snapshot);
    checkpoint_if_due(name, table).await?;
    Ok(version)
}

/// The remove action of an active file (`data_change`: false when the same rows stay, in
/// other files).
fn remove_of(a: Add, data_change: bool, now_ms: i64) -> Action {
    Action::Remove(Remove {
        path: a.path,
        data_change,
        deletion_timestamp: Some(now_ms),
        extended_file_metadata: Some(true),
        partition_values: Some(a.partition_values),
        size: Some(a.size),
        tags: a.tags,
        deletion_vector: None,
        base_row_id: a.base_row_id,
        default_row_commit_version: a.default_row_commit_version,
    })
}

/// Restores a table's content to `version` (a new table version; no file is deleted).
pub async fn restore(
    name: &str,
    table: DeltaTable,
    version: u64,
    archive_version: u64,
    run_id: &str,
) -> Result<DeltaTable> {
    let (table, _metrics) = table
        .restore()
        .with_version_to_restore(version)
        .with_commit_properties(commit_properties(archive_version, run_id))
        .await
        .map_err(|e| ArchiveError::delta(name, e))?;
    checkpoint_if_due(name, &table).await?;
    Ok(table)
}

/// Adds nullable columns (schema evolution of partitioned and unpartitioned tables alike).
pub async fn add_columns(
    name: &str,
    table: DeltaTable,
    columns: &[ColumnSpec],
    archive_version: u64,
    run_id: &str,
) -> Result<DeltaTable> {
    let arrow = arrow::datatypes::Schema::new(
        columns
            .iter()
            .map(|c| arrow::datatypes::Field::new(&c.name, c.ty.arrow(), true))
            .collect::<Vec<_>>(),
    );
    let kernel: StructType = (&arrow)
        .try_into_kernel()
        .map_err(|e| ArchiveError::delta(name, e))?;
    let table = table
        .add_columns()
        .with_fields(kernel.fields().cloned().collect::<Vec<_>>())
        .with_commit_properties(commit_properties(archive_version, run_id))
        .await
        .map_err(|e| ArchiveError::delta(name, e))?;
    checkpoint_if_due(name, &table).await?;
    Ok(table)
}

/// Sets the table properties `schema` names that the table lacks (its statistics columns; a
/// table created by an older schema version); true when that made a new table version.
pub async fn sync_properties(
    table: DeltaTable,
    schema: &TableSchema,
    archive_version: u64,
    run_id: &str,
) -> Result<(DeltaTable, bool)> {
    const STATS: &str = "delta.dataSkippingStatsColumns";
    let Some(wanted) = schema.stats_columns.as_ref().map(|c| c.join(",")) else {
        return Ok((table, false));
    };
    let snapshot = table
        .snapshot()
        .map_err(|e| ArchiveError::delta(&schema.name, e))?;
    if snapshot.metadata().configuration().get(STATS) == Some(&wanted) {
        return Ok((table, false));
    }
    let table = table
        .set_tbl_properties()
        .with_properties([(STATS.to_string(), wanted)].into())
        .with_commit_properties(commit_properties(archive_version, run_id))
        .await
        .map_err(|e| ArchiveError::delta(&schema.name, e))?;
    checkpoint_if_due(&schema.name, &table).await?;
    Ok((table, true))
}

/// Commits a compaction (one new table version): `merged` replace `replaced`, the same rows
/// in fewer files. The replaced files stay on disk, so earlier versions remain readable.
pub async fn commit_compaction(
    name: &str,
    table: &mut DeltaTable,
    replaced: Vec<Add>,
    merged: Vec<Add>,
    target_bytes: u64,
    archive_version: u64,
    run_id: &str,
    notes: &Notes,
) -> Result<u64> {
    let now_ms = crate::util::now_ns() / 1_000_000;
    let removes = replaced.into_iter().map(|a| remove_of(a, false, now_ms));
    let actions: Vec<Action> = removes.chain(merged.into_iter().map(Action::Add)).collect();
    let operation = DeltaOperation::Optimize {
        predicate: None,
        target_size: target_bytes.min(i64::MAX as u64) as i64,
    };
    let properties = commit_properties_noted(archive_version, run_id, notes);
    commit(name, table, actions, operation, properties).await
}

/// Whether two versions have the same active files (a leftover version that changed nothing).
pub fn same_files(a: &[ActiveFile], b: &[ActiveFile]) -> bool {
    let sa: BTreeSet<&str> = a.iter().map(|f| f.path.as_str()).collect();
    let sb: BTreeSet<&str> = b.iter().map(|f| f.path.as_str()).collect();
    sa == sb
}

/// Gives a derived table `schema`'s columns and partitions and no rows (a schema that is not
/// only additive: the derivation fills it again; earlier versions keep their columns and
/// rows). One version: the table's metadata with the new schema, and every file removed.
pub async fn reset_schema(
    table: DeltaTable,
    schema: &TableSchema,
    archive_version: u64,
    run_id: &str,
) -> Result<DeltaTable> {
    let name = schema.name.as_str();
    let kernel: StructType = schema
        .arrow_schema()
        .as_ref()
        .try_into_kernel()
        .map_err(|e| ArchiveError::delta(name, e))?;
    let snapshot = table.snapshot().map_err(|e| ArchiveError::delta(name, e))?;
    let old = snapshot.metadata();
    // The table keeps its id, name, description and properties (deltalake has no builder of
    // a changed Metadata but its JSON form).
    let metadata: deltalake::kernel::Metadata = serde_json::from_value(serde_json::json!({
        "id": old.id(),
        "name": old.name(),
        "description": old.description(),
        "format": { "provider": "parquet", "options": {} },
        "schemaString": serde_json::to_string(&kernel).map_err(|e| ArchiveError::delta(name, e))?,
        "partitionColumns": schema.partition_by,
        "configuration": old.configuration(),
        "createdTime": old.created_time(),
    }))
    .map_err(|e| ArchiveError::delta(name, e))?;
    let operation = DeltaOperation::Write {
        mode: SaveMode::Overwrite,
        partition_by: (!schema.partition_by.is_empty()).then(|| schema.partition_by.clone()),
        predicate: None,
    };
    let first = vec![Action::Metadata(metadata)];
    let properties = commit_properties(archive_version, run_id);
    replace_files(name, table, first, |_| true, vec![], operation, properties).await
}

/// What a derived table's new rows replace.
#[derive(Debug, Clone, Copy)]
pub enum Replaced<'a> {
    /// Every row.
    All,
    /// The rows of one partition (`column = value`).
    Partition(&'a str, &'a str),
    /// The rows of these data files (paths relative to the table); none: an append.
    Files(&'a BTreeSet<String>),
}

/// Replaces a table's whole content with `batches`, or only partition `column = value`'s
/// (one new version; the old files stay on disk for time travel). Used for derived tables,
/// which are recomputed whole.
#[allow(clippy::too_many_arguments)]
pub async fn overwrite(
    name: &str,
    table: DeltaTable,
    batches: Vec<arrow::array::RecordBatch>,
    replaced: Replaced<'_>,
    writer_properties: parquet::file::properties::WriterProperties,
    archive_version: u64,
    run_id: &str,
    notes: &Notes,
) -> Result<DeltaTable> {
    use deltalake::writer::{DeltaWriter, RecordBatchWriter};
    let partition = match replaced {
        Replaced::Partition(column, value) => Some((column, value)),
        _ => None,
    };
    let mut writer = RecordBatchWriter::for_table(&table)
        .map_err(|e| ArchiveError::delta(name, e))?
        .with_writer_properties(writer_properties);
    for batch in batches.into_iter().filter(|b| b.num_rows() > 0) {
        writer
            .write(batch)
            .await
            .map_err(|e| ArchiveError::delta(name, e))?;
    }
    let adds = writer
        .flush()
        .await
        .map_err(|e| ArchiveError::delta(name, e))?;
    let in_partition = |a: &Add| match partition {
        Some((column, value)) => {
            a.partition_values.get(column).and_then(|v| v.as_deref()) == Some(value)
        }
        None => true,
    };
    let is_replaced = |a: &Add| match replaced {
        Replaced::Files(files) => files.contains(
            percent_encoding::percent_decode_str(&a.path)
                .decode_utf8_lossy()
                .as_ref(),
        ),
        _ => in_partition(a),
    };
    if let Some(outside) = adds.iter().find(|a| !in_partition(a)) {
        let (column, value) = partition.expect("every file is in the whole table");
        return Err(ArchiveError::Invalid(format!(
            "{name}: rows replacing partition {column}={value} fall in another ({})",
            outside.path
        )));
    }
    let predicate = partition.map(|(c, v)| format!("{c} = '{}'", v.replace('\'', "''")));
    let mode = match replaced {
        Replaced::Files(files) if files.is_empty() => SaveMode::Append,
        _ => SaveMode::Overwrite,
    };
    let operation = write_operation(name, &table, mode, predicate)?;
    let properties = commit_properties_noted(archive_version, run_id, notes);
    replace_files(
        name,
        table,
        vec![],
        is_replaced,
        adds,
        operation,
        properties,
    )
    .await
}

/// Commits one version of `first` (a new metadata, say), the removal of every active file
/// `replaced` picks, and `adds`; the removed files stay on disk for time travel.
async fn replace_files(
    name: &str,
    mut table: DeltaTable,
    first: Vec<Action>,
    replaced: impl Fn(&Add) -> bool,
    adds: Vec<Add>,
    operation: DeltaOperation,
    properties: CommitProperties,
) -> Result<DeltaTable> {
    let now_ms = crate::util::now_ns() / 1_000_000;
    let removes = active_adds(name, &table)
        .await?
        .into_iter()
        .map(|(_, a)| a)
        .filter(|a| replaced(a))
        .map(|a| remove_of(a, true, now_ms));
    let actions = first
        .into_iter()
        .chain(removes)
        .chain(adds.into_iter().map(Action::Add))
        .collect();
    commit(name, &mut table, actions, operation, properties).await?;
    Ok(table)
}
