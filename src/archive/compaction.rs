//! Compaction: which small files of a table merge into which new ones, and the merge itself.
//!
//! florarch merges the files itself rather than through delta-rs's optimize, which cannot be
//! told which partition to merge: a commit that found one partition with 16 small files had
//! every partition with two or more rewritten, through a DataFusion plan whose set-up alone
//! cost 25–35 ms for a lineage table of a few hundred rows (the soak's upkeep nights). Here a
//! partition is merged when it holds `min_files` small files, and only that partition; its
//! files are written in the order of their rows' first values (a file's statistics), so a
//! compacted month's row groups follow its days.

use super::datafile::{DataFileWriter, FileLayout, WrittenFile};
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use arrow::array::{new_null_array, ArrayRef, RecordBatch};
use deltalake::kernel::Add;
use std::collections::BTreeMap;
use std::path::Path;

/// Files to merge into one, in the order their rows are written.
pub type MergeSet = Vec<Add>;

/// The merges of `adds` (a table version's active files, by decoded path) towards files of
/// about `target_bytes`: each partition holding `min_files` files under that size has them
/// merged, into files of at most about that size. `order_column` is the statistics column
/// whose minimum orders a merge's files.
pub fn plan(
    adds: Vec<(String, Add)>,
    target_bytes: u64,
    min_files: usize,
    order_column: Option<&str>,
) -> Vec<MergeSet> {
    let target = target_bytes.min(i64::MAX as u64) as i64;
    let mut partitions: BTreeMap<String, Vec<Add>> = BTreeMap::new();
    for (path, add) in adds {
        // A file with a null partition value or a deletion vector is left as it is.
        if add.size >= target
            || add.deletion_vector.is_some()
            || add.partition_values.values().any(Option::is_none)
        {
            continue;
        }
        let partition = path.rsplit_once('/').map_or("", |(dir, _)| dir).to_string();
        partitions.entry(partition).or_default().push(add);
    }
    let mut out = Vec::new();
    for (_, mut files) in partitions {
        if files.len() < min_files.max(2) {
            continue;
        }
        files.sort_by_cached_key(|f| {
            (
                first_value(f, order_column),
                f.modification_time,
                f.path.clone(),
            )
        });
        let mut bin: MergeSet = Vec::new();
        let mut bytes = 0i64;
        for f in files {
            if !bin.is_empty() && bytes + f.size > target {
                push_merge(&mut out, std::mem::take(&mut bin));
                bytes = 0;
            }
            bytes += f.size;
            bin.push(f);
        }
        push_merge(&mut out, bin);
    }
    out
}

fn push_merge(out: &mut Vec<MergeSet>, bin: MergeSet) {
    if bin.len() >= 2 {
        out.push(bin);
    }
}

/// The minimum of `column` a file's statistics give (files without come first).
fn first_value(add: &Add, column: Option<&str>) -> Option<i64> {
    let stats: serde_json::Value = serde_json::from_str(add.stats.as_deref()?).ok()?;
    stats["minValues"][column?].as_i64()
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
        let stats = format!(r#"{{"numRecords":1,"minValues":{{"ts_ns":{first_ts}}}}}"#);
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

    #[test]
    fn a_partition_merges_once_it_holds_min_files_in_the_order_of_its_rows() {
        // December: a merge of 16 nights and two nightly files; November one file.
        let mut adds = vec![add("m=12/merged.parquet", 1600, 0)];
        adds.push(add("m=12/d20.parquet", 110, 20));
        adds.push(add("m=12/d18.parquet", 100, 18));
        adds.push(add("m=11/d30.parquet", 100, 30));
        assert!(plan(adds.clone(), 1 << 20, 4, Some("ts_ns")).is_empty());
        adds.push(add("m=12/d19.parquet", 95, 19));
        // Four files in December: merged, the earlier merge first; November's one stays.
        assert_eq!(
            paths(&plan(adds, 1 << 20, 4, Some("ts_ns"))),
            [[
                "m=12/merged.parquet",
                "m=12/d18.parquet",
                "m=12/d19.parquet",
                "m=12/d20.parquet"
            ]]
        );
    }

    #[test]
    fn every_small_file_merges_in_bins_under_the_target() {
        let adds = vec![
            add("k=a/1.parquet", 40, 1),
            add("k=a/2.parquet", 450, 2),
            add("k=a/3.parquet", 50, 3),
            add("k=a/big.parquet", 1000, 0),
            add("k=b/1.parquet", 10, 1),
        ];
        let plan = plan(adds, 500, 2, Some("ts_ns"));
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
            paths(&plan(adds, 500, 2, Some("ts_ns"))),
            [["b.parquet", "a.parquet"]]
        );
    }
}
