//! What a writer does with a table whose Delta log it does not load: append a commit of
//! added files at the version after the pinned one, and read a note an earlier commit left.
//!
//! Loading a table replays its log from the newest checkpoint (5–8 ms a table on the soak's
//! year-old archive, whatever the table's size), and a night that appends one small file to
//! a table it does not read (the rollups' new day) paid that for nothing. An append needs no
//! snapshot where the writer knows the table's state: the transaction holds the writer lock,
//! and `Txn::prepare_tables` leaves a table unloaded only when its pinned version is its
//! latest, with the current schema. No other commit can come between; a commit file that is
//! there anyway fails the put (put-if-absent, as every Delta commit) instead of being
//! overwritten. The commit's bytes are delta-rs's own (`CommitData`), the same actions a
//! loaded append writes; the `CHECKPOINT_EVERY`th version loads the table for its checkpoint.

use super::delta::{self, Notes};
use super::{ArchiveError, Result};
use deltalake::kernel::transaction::CommitData;
use deltalake::kernel::{Action, Add};
use deltalake::logstore::CommitOrBytes;
use deltalake::protocol::{DeltaOperation, SaveMode};
use deltalake::DeltaTable;
use url::Url;

/// Commits `adds` as version `pinned + 1` of the table at `url` (partitioned by
/// `partition_by`) without loading it. Returns the version, and the table loaded at it when
/// that version is due a checkpoint (written here).
#[allow(clippy::too_many_arguments)]
pub async fn append(
    name: &str,
    url: Url,
    partition_by: &[String],
    pinned: u64,
    adds: Vec<Add>,
    archive_version: u64,
    run_id: &str,
    notes: &Notes,
) -> Result<(u64, Option<DeltaTable>)> {
    super::store::register();
    let err = |e: &dyn std::fmt::Display| ArchiveError::delta(name, e);
    let log_store = deltalake::DeltaTableBuilder::from_url(url.clone())
        .and_then(|b| b.build())
        .map_err(|e| err(&e))?
        .log_store();
    let operation = DeltaOperation::Write {
        mode: SaveMode::Append,
        partition_by: (!partition_by.is_empty()).then(|| partition_by.to_vec()),
        predicate: None,
    };
    let (metadata, txn) = delta::stamp(archive_version, run_id, notes);
    let data = CommitData::new(
        adds.into_iter().map(Action::Add).collect(),
        operation,
        metadata.into_iter().collect(),
        vec![txn],
    );
    let bytes = data.get_bytes().map_err(|e| err(&e))?;
    let version = pinned + 1;
    log_store
        .write_commit_entry(
            version,
            CommitOrBytes::LogBytes(bytes),
            uuid::Uuid::new_v4(),
        )
        .await
        .map_err(|e| err(&e))?;
    if !version.is_multiple_of(delta::CHECKPOINT_EVERY) {
        return Ok((version, None));
    }
    let table = delta::load(name, url, Some(version)).await?;
    delta::checkpoint_if_due(name, &table).await?;
    Ok((version, Some(table)))
}

/// The prefix of a note's key in a commit's `commitInfo` (see [`Notes`]).
pub const NOTE_PREFIX: &str = "florarch.note.";

/// The notes (keys starting with [`NOTE_PREFIX`]) in the `commitInfo` of version `version`
/// of the table in `table_dir`: what its writer left for the next one.
pub fn notes(table: &str, table_dir: &std::path::Path, version: u64) -> Result<Notes> {
    let path = delta::commit_path(table_dir, version);
    let text = std::fs::read_to_string(&path).map_err(|e| ArchiveError::io(&path, e))?;
    for (n, line) in text.lines().enumerate() {
        if !line.contains("\"commitInfo\"") {
            continue;
        }
        let action: serde_json::Value = serde_json::from_str(line).map_err(|e| {
            ArchiveError::delta(table, format!("{} line {}: {e}", path.display(), n + 1))
        })?;
        let info = action["commitInfo"]
            .as_object()
            .cloned()
            .unwrap_or_default();
        return Ok(info
            .into_iter()
            .filter(|(k, _)| k.starts_with(NOTE_PREFIX))
            .collect());
    }
    Ok(Notes::new())
}
