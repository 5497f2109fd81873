//! Row groups a reader hands over whole ([`ColumnGroup`]), written into data files by a few
//! worker threads. Groups go round-robin to the workers; a worker appends a group to its open
//! file when the partition is the same and the file has room, else finishes the file and
//! starts the next. So the encoding of one day's group runs while the next day's is parsed
//! and another worker encodes a third (per-file costs — creating the file, a compressor per
//! column chunk, the footer — overlap too), and a dense day still spreads over every core.
//!
//! A group with a late column (its source's sha256, still being hashed) is encoded at once
//! and waits, encoded, until the value is known (at most [`WAITING_BYTES`] per worker).
//!
//! The files join the stage when the workers finish; a pool dropped without [`GroupPool::finish`]
//! (the source was rejected) deletes every file its workers wrote.

use super::datafile::{
    ColumnGroup, DataFileWriter, EncodedGroup, FileColumns, FileLayout, WrittenFile,
};
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

/// Rows in one data file before the worker starts the next.
const FILE_ROWS: u64 = 8 << 20;
/// Encoded groups a worker holds while a late column is unknown, before it waits for it.
const WAITING_BYTES: usize = 96 << 20;

enum Job {
    Group(ColumnGroup),
    /// Finish the open file and return every file written.
    Finish,
}

struct Worker {
    tx: SyncSender<Job>,
    handle: JoinHandle<Result<Vec<WrittenFile>>>,
}

/// The writers of one table's column groups in one stage.
pub(super) struct GroupPool {
    table_dir: PathBuf,
    workers: Vec<Option<Worker>>,
    next: usize,
    rows: u64,
}

impl GroupPool {
    pub(super) fn new(
        table_dir: PathBuf,
        schema: TableSchema,
        columns: FileColumns<'static>,
        threads: usize,
    ) -> Self {
        let workers = (0..threads.max(1))
            .map(|_| {
                let (tx, rx) = sync_channel::<Job>(1);
                let (dir, schema) = (table_dir.clone(), schema.clone());
                let columns = columns;
                let handle = std::thread::spawn(move || {
                    let mut open: Option<DataFileWriter> = None;
                    let mut done: Vec<WrittenFile> = Vec::new();
                    // Encoded groups waiting for a late column (a hash still being computed).
                    let mut waiting: std::collections::VecDeque<EncodedGroup> = Default::default();
                    let layout = match FileLayout::new(&schema, &columns) {
                        Ok(l) => l,
                        Err(e) => return Err(e),
                    };
                    let append = |open: &mut Option<DataFileWriter>,
                                  done: &mut Vec<WrittenFile>,
                                  group: EncodedGroup|
                     -> Result<()> {
                        let fits = open.as_ref().is_some_and(|w| {
                            w.partition_values() == group.partition_values.as_slice()
                                && w.rows() < FILE_ROWS
                        });
                        if !fits {
                            if let Some(w) = open.take() {
                                done.push(w.finish()?);
                            }
                            *open = Some(DataFileWriter::create_with(
                                &dir,
                                &layout,
                                &group.partition_values,
                            )?);
                        }
                        open.as_mut().expect("opened above").append(group)
                    };
                    // Appends the waiting groups in order, as far as they are ready (all of
                    // them, waiting, when `wait`).
                    let drain = |open: &mut Option<DataFileWriter>,
                                 done: &mut Vec<WrittenFile>,
                                 waiting: &mut std::collections::VecDeque<EncodedGroup>,
                                 wait: bool|
                     -> Result<()> {
                        while let Some(g) = waiting.front() {
                            if !wait && !g.ready() {
                                break;
                            }
                            let g = waiting.pop_front().expect("checked above");
                            append(open, done, g)?;
                        }
                        Ok(())
                    };
                    let mut failed = None;
                    for job in rx {
                        match job {
                            Job::Group(g) if failed.is_none() => {
                                let r = layout.encode(g, 1).and_then(|e| {
                                    waiting.push_back(e);
                                    let held: usize = waiting.iter().map(EncodedGroup::bytes).sum();
                                    drain(&mut open, &mut done, &mut waiting, held > WAITING_BYTES)
                                });
                                if let Err(e) = r {
                                    failed = Some(e);
                                }
                            }
                            Job::Group(_) => {}
                            Job::Finish => {
                                if let Some(e) = failed {
                                    return Err(e);
                                }
                                drain(&mut open, &mut done, &mut waiting, true)?;
                                if let Some(w) = open.take() {
                                    done.push(w.finish()?);
                                }
                                return Ok(done);
                            }
                        }
                    }
                    // Dropped without Finish: the source is not kept.
                    drop(open);
                    for f in &done {
                        let _ = std::fs::remove_file(dir.join(&f.path));
                    }
                    Ok(vec![])
                });
                Some(Worker { tx, handle })
            })
            .collect();
        GroupPool {
            table_dir,
            workers,
            next: 0,
            rows: 0,
        }
    }

    /// Rows handed to the workers so far.
    pub(super) fn rows(&self) -> u64 {
        self.rows
    }

    /// Hands `group` to the next worker (waiting while it is busy with the one before).
    pub(super) fn write(&mut self, group: ColumnGroup) -> Result<()> {
        let i = self.next % self.workers.len();
        self.next += 1;
        self.rows += group.rows as u64;
        let Some(w) = self.workers[i].as_ref() else {
            return Err(ArchiveError::Worker(
                "a data-file writer stopped on an error before".into(),
            ));
        };
        if w.tx.send(Job::Group(group)).is_err() {
            // The worker ended on an error: report it.
            let w = self.workers[i].take().expect("checked above");
            return Err(join(w.handle)
                .err()
                .unwrap_or_else(|| ArchiveError::Worker("a data-file writer stopped".into())));
        }
        Ok(())
    }

    /// Waits for the workers: every file they wrote, or the first error.
    pub(super) fn finish(mut self) -> Result<Vec<WrittenFile>> {
        let mut files = Vec::new();
        let mut first_error = None;
        for w in self.workers.iter_mut().filter_map(Option::take) {
            let sent = w.tx.send(Job::Finish).is_ok();
            match join(w.handle) {
                Ok(f) if sent => files.extend(f),
                Ok(_) => {}
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        match first_error {
            Some(e) => {
                for f in &files {
                    let _ = std::fs::remove_file(self.table_dir.join(&f.path));
                }
                Err(e)
            }
            None => Ok(files),
        }
    }
}

fn join(h: JoinHandle<Result<Vec<WrittenFile>>>) -> Result<Vec<WrittenFile>> {
    h.join()
        .map_err(|_| ArchiveError::Worker("a data-file writer panicked".into()))?
}

impl Drop for GroupPool {
    /// Unfinished: the workers delete what they wrote (see the module comment).
    fn drop(&mut self) {
        for w in self.workers.iter_mut().filter_map(Option::take) {
            drop(w.tx);
            let _ = w.handle.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::coded::{CodedStrings, Codes, NULL_CODE};
    use crate::archive::datafile::GroupColumn;
    use crate::ingest::sensors::{Reading, ReadingsBuilder};
    use arrow::array::{Array, AsArray};

    /// Three days of readings of three sensors, some with labels, values and nulls.
    fn groups() -> Vec<ColumnGroup> {
        let mut b = ReadingsBuilder::new("pi", "ultrasonic");
        let day = 86_400_000_000_000i64;
        for i in 0..3000i64 {
            let label = ["A", "B", "C"][(i / 700) as usize % 3];
            b.push(&Reading {
                ts_ns: 20_000 * day + i * 60_000_000_000,
                ts_source: "host_wall",
                sensor_id: ["s1", "s2", "s3"][i as usize % 3],
                quantity: "distance",
                value: (i % 11 != 0).then_some(i as f64 * 0.5),
                unit: "mm",
                raw_value: Some(i as f64 * 0.05),
                quality: (i % 7 == 0) as i32 * 2,
                seq: i,
                label: (i % 5 != 0).then_some(label),
                source_line: i + 2,
                conversion: (i % 3 == 1).then_some("raw x 10"),
            });
        }
        let sha = crate::archive::datafile::SourceSha::Known("ab".repeat(32));
        b.finish_groups()
            .into_iter()
            .map(|g| g.with_source(&sha))
            .collect()
    }

    fn schema() -> TableSchema {
        crate::schema::SchemaSet::embedded()
            .get(crate::schema::tables::SENSOR_READINGS)
            .unwrap()
            .clone()
    }

    /// Reads a data file back with the parquet crate's own Arrow reader.
    fn read(path: &std::path::Path) -> arrow::array::RecordBatch {
        let f = std::fs::File::open(path).unwrap();
        let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
            .unwrap()
            .build()
            .unwrap();
        let batches: Vec<_> = r.map(|b| b.unwrap()).collect();
        arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap()
    }

    #[test]
    fn the_groups_of_a_month_become_one_file_that_reads_back_equal() {
        let dir = tempfile::tempdir().unwrap();
        let groups = groups();
        assert_eq!(groups.len(), 3, "3000 minutes span three UTC days");
        // Statistics of every column, to check those of coded columns too (the table keeps
        // only its `stats_columns`: see below).
        let mut schema = schema();
        let stats_columns = schema.stats_columns.take();
        let batches: Vec<_> = groups
            .iter()
            .map(|g| g.to_batch(&schema, &[]).unwrap())
            .collect();
        let want = arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap();
        let mut pool = GroupPool::new(
            dir.path().to_path_buf(),
            schema.clone(),
            crate::archive::layout::file_columns(crate::schema::tables::SENSOR_READINGS),
            1,
        );
        for g in groups {
            pool.write(g).unwrap();
        }
        assert_eq!(pool.rows(), 3000);
        let files = pool.finish().unwrap();
        assert_eq!(
            files.len(),
            1,
            "three days of one month, one worker: one file"
        );
        let f = &files[0];
        assert!(
            f.path.starts_with("kind=ultrasonic/month=2024-10/"),
            "{}",
            f.path
        );
        let got = read(&dir.path().join(&f.path));
        assert_eq!(got.num_rows() as u64, f.rows);
        for c in got.schema().fields() {
            let (g, w) = (
                got.column_by_name(c.name()).unwrap(),
                want.column_by_name(c.name()).unwrap(),
            );
            assert_eq!(g.as_ref(), w.as_ref(), "column {}", c.name());
        }
        assert_eq!(
            got.column_by_name("date")
                .unwrap()
                .as_primitive::<arrow::datatypes::Date32Type>()
                .values()[..],
            [vec![20_000; 1440], vec![20_001; 1440], vec![20_002; 120]].concat()[..],
            "the date column of each day"
        );
        // Statistics of a coded column: the values present, and its nulls; a date as its day.
        let stats: serde_json::Value = serde_json::from_str(&f.stats_json).unwrap();
        let labels = want.column_by_name("label").unwrap().as_string::<i32>();
        let present: Vec<&str> = labels.iter().flatten().collect();
        assert_eq!(stats["minValues"]["label"], *present.iter().min().unwrap());
        assert_eq!(stats["maxValues"]["label"], *present.iter().max().unwrap());
        assert_eq!(stats["nullCount"]["label"], labels.null_count());
        assert_eq!(
            stats["nullCount"]["conversion"],
            want.column_by_name("conversion").unwrap().null_count()
        );
        assert_eq!(stats["minValues"]["device_id"], "pi");
        assert_eq!(stats["minValues"]["date"], "2024-10-04");
        assert_eq!(stats["maxValues"]["date"], "2024-10-06");
        // The table's own statistics: ts_ns alone.
        schema.stats_columns = stats_columns;
        let mut pool = GroupPool::new(
            dir.path().join("only"),
            schema,
            crate::archive::layout::file_columns(crate::schema::tables::SENSOR_READINGS),
            1,
        );
        for g in self::groups() {
            pool.write(g).unwrap();
        }
        let stats: serde_json::Value =
            serde_json::from_str(&pool.finish().unwrap()[0].stats_json).unwrap();
        let min = stats["minValues"].as_object().unwrap();
        assert_eq!(min.keys().collect::<Vec<_>>(), ["ts_ns"]);
        assert_eq!(min["ts_ns"], 20_000 * 86_400_000_000_000i64);
        assert_eq!(stats["numRecords"], 3000);
    }

    #[test]
    fn a_pool_dropped_unfinished_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut pool = GroupPool::new(
            dir.path().to_path_buf(),
            schema(),
            crate::archive::layout::file_columns(crate::schema::tables::SENSOR_READINGS),
            2,
        );
        for g in groups() {
            pool.write(g).unwrap();
        }
        drop(pool);
        let left: Vec<_> = walk(dir.path());
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_bad_group_is_an_error_naming_the_column() {
        let dir = tempfile::tempdir().unwrap();
        let mut g = groups().remove(0);
        // A null in a column that is not nullable.
        g.columns[3] = GroupColumn::Coded(CodedStrings {
            values: vec!["s1".into()],
            codes: Codes::Runs(vec![(0, g.rows - 1), (NULL_CODE, 1)]),
        });
        let mut pool = GroupPool::new(
            dir.path().to_path_buf(),
            schema(),
            crate::archive::layout::file_columns(crate::schema::tables::SENSOR_READINGS),
            1,
        );
        pool.write(g).unwrap();
        let e = pool.finish().unwrap_err().to_string();
        assert!(e.contains("sensor_id") && e.contains("not null"), "{e}");
        assert!(walk(dir.path()).is_empty());
    }

    fn walk(dir: &std::path::Path) -> Vec<PathBuf> {
        let mut out = vec![];
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
        out
    }
}
