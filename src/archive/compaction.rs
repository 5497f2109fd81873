//! Compaction: which small files of a table merge into which new ones, and the merge itself.
//!
//! florarch merges the files itself rather than through delta-rs's optimize, which cannot be
//! told which files to merge: a commit that found one partition with 16 small files had every
//! partition with two or more rewritten, each with every file under the target size, through
//! a DataFusion plan whose set-up alone cost 25–35 ms for a lineage table of a few hundred
//! rows; and a month of readings compacted mid-month was read and written again at the
//! month's second compaction (209 ms on the soak's last night).
//!
//! A commit's own compaction is tiered by rows: in a partition the commit wrote, files of
//! about one size are merged once 16 of them gather, and the files earlier merges made are
//! left alone until 16 of *those* gather. A partition the commit did not write (a month gone
//! by) has its lowest tier merged once, when a higher tier exists, so that it is left as a
//! few merges, not a merge and 15 nightly files. The `compact` command merges every small
//! file of a partition, as optimize did. Merged files are written in the order of their rows'
//! first values (a file's statistics), so a compacted month's row groups follow its days.

use super::datafile::{DataFileWriter, FileLayout, WrittenFile};
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use arrow::array::{new_null_array, ArrayRef, RecordBatch};
use deltalake::kernel::Add;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// How a compaction picks the files it merges.
#[derive(Debug, Clone, Copy)]
pub enum Pick<'a> {
    /// A commit's upkeep: in the partitions in `written` (their folders, relative to the
    /// table's), a tier (files of fewer than [`TIER_RATIO`] times its smallest's rows) is
    /// merged once it holds `min_files`; in any other, the lowest tier once a higher exists.
    Tiered {
        min_files: usize,
        written: &'a BTreeSet<String>,
    },
    /// Every file under the target size, in each partition holding two or more.
    Whole,
}

/// A tier's files hold fewer than this many times the rows of its smallest: the nightly files
/// of a partition fall in one tier, and a merge of 16 of them in the next.
pub const TIER_RATIO: i64 = 8;

/// Files to merge into one, in the order their rows are written.
pub type MergeSet = Vec<Add>;

/// The partition folder of a file's path relative to its table ("" when unpartitioned).
pub fn partition_of(path: &str) -> &str {
    path.rsplit_once('/').map_or("", |(dir, _)| dir)
}

/// The merges of `adds` (a table version's active files, by decoded path) towards files of
/// about `target_bytes`: files at or over it are never merged, and no merge holds more than
/// it. `order_column` is the statistics column whose minimum orders a merge's files.
pub fn plan(
    adds: Vec<(String, Add)>,
    target_bytes: u64,
    pick: Pick<'_>,
    order_column: Option<&str>,
) -> Vec<MergeSet> {
    let target = target_bytes.min(i64::MAX as u64) as i64;
    let mut partitions: BTreeMap<String, Vec<Candidate>> = BTreeMap::new();
    for (path, add) in adds {
        // A file with a null partition value or a deletion vector is left as it is.
        if add.size >= target
            || add.deletion_vector.is_some()
            || add.partition_values.values().any(Option::is_none)
        {
            continue;
        }
        partitions
            .entry(partition_of(&path).to_string())
            .or_default()
            .push(Candidate::new(add, order_column));
    }
    let mut out = Vec::new();
    for (partition, files) in partitions {
        let chosen: Vec<Vec<Candidate>> = match pick {
            Pick::Whole => vec![files],
            Pick::Tiered { min_files, written } => {
                let tiers = tiers(files);
                if written.contains(&partition) {
                    tiers.into_iter().filter(|t| t.len() >= min_files).collect()
                } else if tiers.len() > 1 {
                    tiers.into_iter().take(1).collect()
                } else {
                    vec![]
                }
            }
        };
        for mut files in chosen {
            files.sort_by(|a, b| {
                (a.first, a.add.modification_time, &a.add.path).cmp(&(
                    b.first,
                    b.add.modification_time,
                    &b.add.path,
                ))
            });
            let mut bin: MergeSet = Vec::new();
            let mut bytes = 0i64;
            for f in files {
                if !bin.is_empty() && bytes + f.add.size > target {
                    push_merge(&mut out, std::mem::take(&mut bin));
                    bytes = 0;
                }
                bytes += f.add.size;
                bin.push(f.add);
            }
            push_merge(&mut out, bin);
        }
    }
    out
}

/// A file that may be merged, with what its statistics say (read once).
struct Candidate {
    add: Add,
    /// What places it in a tier: its rows (a small Parquet file is mostly its footer, so a
    /// merge of 16 files of 30 rows is not 8 times the bytes of one), its bytes without
    /// statistics.
    rows: i64,
    /// The minimum of the order column (files without come first).
    first: Option<i64>,
}

impl Candidate {
    fn new(add: Add, order_column: Option<&str>) -> Candidate {
        let stats: Option<serde_json::Value> = add
            .stats
            .as_deref()
            .and_then(|s| serde_json::from_str(s).ok());
        let rows = stats.as_ref().and_then(|s| s["numRecords"].as_i64());
        let first = stats
            .as_ref()
            .zip(order_column)
            .and_then(|(s, c)| s["minValues"][c].as_i64());
        Candidate {
            rows: rows.unwrap_or(add.size),
            first,
            add,
        }
    }
}

/// A partition's files in tiers, the lowest first.
fn tiers(mut files: Vec<Candidate>) -> Vec<Vec<Candidate>> {
    files.sort_by(|a, b| (a.rows, &a.add.path).cmp(&(b.rows, &b.add.path)));
    let mut tiers = Vec::new();
    while let Some(first) = files.first() {
        let bound = first.rows.max(1).saturating_mul(TIER_RATIO);
        let n = files.iter().take_while(|f| f.rows < bound).count();
        let rest = files.split_off(n);
        tiers.push(std::mem::replace(&mut files, rest));
    }
    tiers
}

fn push_merge(out: &mut Vec<MergeSet>, bin: MergeSet) {
    if bin.len() >= 2 {
        out.push(bin);
    }
}

/// Writes the rows of `files` (under `table_dir`, in their order) into one new file of
/// `layout`, in row groups of `group_rows`, its columns encoded on `threads` threads. A file
/// written by an older schema version lacks the columns added since: they are null.
pub fn merge(
    table_dir: &Path,
    schema: &TableSchema,
    layout: &FileLayout,
    files: &[Add],
    group_rows: usize,
    threads: usize,
) -> Result<WrittenFile> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let partition: Vec<(String, String)> = schema
        .partition_by
        .iter()
        .map(|c| {
            let value = files[0].partition_values.get(c).cloned().flatten();
            (c.clone(), value.unwrap_or_default())
        })
        .collect();
    let mut out = DataFileWriter::create_with(table_dir, layout, &partition)?;
    let file_schema = out.schema().clone();
    let mut in_group = 0usize;
    for add in files {
        let path = table_dir.join(&add.path);
        let bad = |e: &dyn std::fmt::Display| {
            ArchiveError::delta(&schema.name, format!("{}: {e}", path.display()))
        };
        let file = std::fs::File::open(&path).map_err(|e| ArchiveError::io(&path, e))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.with_batch_size(8192).build())
            .map_err(|e| bad(&e))?;
        for batch in reader {
            let batch = batch.map_err(|e| bad(&e))?;
            let columns = file_schema
                .fields()
                .iter()
                .map(|field| match batch.column_by_name(field.name()) {
                    Some(c) if c.data_type() == field.data_type() => Ok(c.clone()),
                    Some(c) => arrow::compute::cast(c, field.data_type()).map_err(|e| bad(&e)),
                    None => Ok(new_null_array(field.data_type(), batch.num_rows())),
                })
                .collect::<Result<Vec<ArrayRef>>>()?;
            let batch = RecordBatch::try_new(file_schema.clone(), columns).map_err(|e| bad(&e))?;
            let mut start = 0;
            while start < batch.num_rows() {
                if in_group == 0 {
                    out.begin_group(threads)?;
                }
                let n = (group_rows - in_group).min(batch.num_rows() - start);
                out.write(&batch.slice(start, n))?;
                (start, in_group) = (start + n, in_group + n);
                if in_group == group_rows {
                    out.end_group()?;
                    in_group = 0;
                }
            }
        }
    }
    out.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn add(path: &str, size: i64, first_ts: i64) -> (String, Add) {
        let (dir, _) = path.rsplit_once('/').unwrap_or(("", path));
        let partition_values = dir
            .split('/')
            .filter_map(|kv| kv.split_once('='))
            .map(|(k, v)| (k.to_string(), Some(v.to_string())))
            .collect();
        let rows = size / 10;
        let stats = format!(r#"{{"numRecords":{rows},"minValues":{{"ts_ns":{first_ts}}}}}"#);
        let add = Add {
            path: path.to_string(),
            partition_values,
            size,
            modification_time: 0,
            data_change: true,
            stats: Some(stats),
            tags: None,
            deletion_vector: None,
            base_row_id: None,
            default_row_commit_version: None,
            clustering_provider: None,
        };
        (path.to_string(), add)
    }

    fn paths(plan: &[MergeSet]) -> Vec<Vec<&str>> {
        plan.iter()
            .map(|m| m.iter().map(|a| a.path.as_str()).collect())
            .collect()
    }

    fn written(partitions: &[&str]) -> BTreeSet<String> {
        partitions.iter().map(|p| p.to_string()).collect()
    }

    fn tiered(min_files: usize, written: &BTreeSet<String>) -> Pick<'_> {
        Pick::Tiered { min_files, written }
    }

    #[test]
    fn a_tier_merges_once_full_and_leaves_the_earlier_merge_alone() {
        let open = written(&["m=12"]);
        let tiered = tiered(3, &open);
        // A month: one merge of 16 nights (160 rows) and nightly files of ~10 rows.
        let mut adds = vec![add("m=12/merged.parquet", 1600, 0)];
        adds.push(add("m=12/d20.parquet", 110, 20));
        adds.push(add("m=12/d18.parquet", 100, 18));
        assert!(plan(adds.clone(), 1 << 20, tiered, Some("ts_ns")).is_empty());
        adds.push(add("m=12/d19.parquet", 95, 19));
        // Merged in the order of their first readings, the earlier merge left alone.
        assert_eq!(
            paths(&plan(adds, 1 << 20, tiered, Some("ts_ns"))),
            [["m=12/d18.parquet", "m=12/d19.parquet", "m=12/d20.parquet"]]
        );
    }

    #[test]
    fn a_partition_gone_by_has_its_lowest_tier_merged_once() {
        let open = written(&["m=01"]);
        let tiered = tiered(16, &open);
        // December after the year's turn: a merge and two nightly files; November a merge
        // and one; October two merges of one tier. Only December's two merge.
        let adds = vec![
            add("m=12/merged.parquet", 1600, 0),
            add("m=12/d31.parquet", 100, 31),
            add("m=12/d30.parquet", 100, 30),
            add("m=11/merged.parquet", 1600, 0),
            add("m=11/d30.parquet", 100, 30),
            add("m=10/a.parquet", 1600, 0),
            add("m=10/b.parquet", 1500, 16),
            add("m=01/d01.parquet", 100, 1),
        ];
        assert_eq!(
            paths(&plan(adds, 1 << 20, tiered, Some("ts_ns"))),
            [["m=12/d30.parquet", "m=12/d31.parquet"]]
        );
    }

    #[test]
    fn merges_of_merges_form_when_their_tier_fills() {
        let open = written(&[""]);
        let tiered = tiered(2, &open);
        let adds = vec![
            add("a.parquet", 1000, 2),
            add("b.parquet", 1200, 1),
            add("c.parquet", 100, 3),
        ];
        // 10 rows and 100 are two tiers; only the second holds two files.
        assert_eq!(
            paths(&plan(adds, 1 << 20, tiered, Some("ts_ns"))),
            [["b.parquet", "a.parquet"]]
        );
    }

    #[test]
    fn whole_merges_every_small_file_in_bins_under_the_target() {
        let adds = vec![
            add("k=a/1.parquet", 40, 1),
            add("k=a/2.parquet", 450, 2),
            add("k=a/3.parquet", 50, 3),
            add("k=a/big.parquet", 1000, 0),
            add("k=b/1.parquet", 10, 1),
        ];
        let plan = plan(adds, 500, Pick::Whole, Some("ts_ns"));
        // 40 + 450 fill a bin; 50 alone is no merge; the big file and k=b's one file stay.
        assert_eq!(paths(&plan), [["k=a/1.parquet", "k=a/2.parquet"]]);
    }

    #[test]
    fn files_without_statistics_merge_in_the_order_they_were_added() {
        let mut adds = vec![add("b.parquet", 10, 0), add("a.parquet", 10, 0)];
        for (i, (_, a)) in adds.iter_mut().enumerate() {
            a.stats = None;
            a.modification_time = i as i64;
        }
        assert_eq!(
            paths(&plan(adds, 500, Pick::Whole, Some("ts_ns"))),
            [["b.parquet", "a.parquet"]]
        );
    }
}
