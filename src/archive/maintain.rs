//! Maintenance commits: compaction of small files and repair of what a killed writer left.

use super::{Archive, Result, Txn, TxnOptions};
use serde::Serialize;

/// What `florarch repair` did: what it put back into the bucket (an archive in one, by
/// `Archive::restore_bucket`) and what it could not, then what the repair commit repaired.
#[derive(Debug, Clone, Serialize)]
pub struct Repaired {
    pub repaired: Vec<String>,
    pub restored: Vec<String>,
    /// (file, why it cannot be put back from this machine)
    pub cannot_restore: Vec<(String, String)>,
}

/// What `compact` did to one table.
#[derive(Debug, Clone, Serialize)]
pub struct Compacted {
    pub files_added: u64,
    pub files_removed: u64,
}

/// What `compact` committed.
#[derive(Debug, Clone, Serialize)]
pub struct CompactReport {
    pub version: u64,
    /// Per table (every table compacted, also those with nothing to do).
    pub tables: std::collections::BTreeMap<String, Compacted>,
}

/// Compacts the small files of `tables` (all when empty) towards `target_bytes` each, in one
/// archive version; time travel to older versions keeps working (their files stay).
pub async fn compact(
    archive: &Archive,
    tables: &[String],
    target_bytes: u64,
    opts: TxnOptions,
) -> Result<CompactReport> {
    let names: Vec<String> = if tables.is_empty() {
        archive.schemas().names().map(String::from).collect()
    } else {
        for t in tables {
            archive.schemas().get(t)?;
        }
        tables.to_vec()
    };
    let mut txn = Txn::begin(archive, opts).await?;
    let mut out = std::collections::BTreeMap::new();
    for t in names {
        let (files_added, files_removed) = txn
            .compact(&t, target_bytes, super::compaction::Pick::Whole)
            .await?;
        out.insert(
            t,
            Compacted {
                files_added,
                files_removed,
            },
        );
    }
    let entry = txn.commit().await?;
    Ok(CompactReport {
        version: entry.version,
        tables: out,
    })
}

/// Repairs what an interrupted writer left (every writer does this first): what was
/// repaired, committed as an archive version of its own; empty when nothing needed it.
pub async fn repair(archive: &Archive, opts: TxnOptions) -> Result<Vec<String>> {
    let txn = Txn::begin(archive, opts).await?;
    // Only an explicit repair lists the whole log for an older florarch's leftovers.
    super::log::clean_old_temporaries(&archive.log_dir());
    let repaired = txn.repaired().to_vec();
    if !repaired.is_empty() {
        txn.commit().await?;
    }
    Ok(repaired)
}
