//! Row groups a reader hands over whole ([`ColumnGroup`]), written into data files by a few
//! worker threads. Groups go round-robin to the workers; a worker appends a group to its open
//! file when the partition is the same and the file has room, else finishes the file and
//! starts the next. So the encoding of one day's group runs while the next day's is parsed
//! and another worker encodes a third (per-file costs — creating the file, a compressor per
//! column chunk, the footer — overlap too), and a dense day still spreads over every core.
//!
//! The files join the stage when the workers finish; a pool dropped without [`GroupPool::finish`]
//! (the source was rejected) deletes every file its workers wrote.

use super::datafile::{ColumnGroup, DataFileWriter, FileColumns, WrittenFile};
use super::{ArchiveError, Result};
use crate::schema::TableSchema;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

/// Rows in one data file before the worker starts the next.
const FILE_ROWS: u64 = 8 << 20;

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
                    let run = |open: &mut Option<DataFileWriter>,
                               done: &mut Vec<WrittenFile>,
                               group: ColumnGroup|
                     -> Result<()> {
                        let fits = open.as_ref().is_some_and(|w| {
                            w.partition_values() == group.partition_values.as_slice()
                                && w.rows() < FILE_ROWS
                        });
                        if !fits {
                            if let Some(w) = open.take() {
                                done.push(w.finish()?);
                            }
                            *open = Some(DataFileWriter::create(
                                &dir,
                                &schema,
                                &group.partition_values,
                                &columns,
                            )?);
                        }
                        open.as_mut()
                            .expect("opened above")
                            .write_columns(&group, 1)
                    };
                    let mut failed = None;
                    for job in rx {
                        match job {
                            Job::Group(g) if failed.is_none() => {
                                if let Err(e) = run(&mut open, &mut done, g) {
                                    failed = Some(e);
                                }
                            }
                            Job::Group(_) => {}
                            Job::Finish => {
                                if let Some(e) = failed {
                                    return Err(e);
                                }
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
        let w = self.workers[i].as_ref().expect("workers live until finish");
        if w.tx.send(Job::Group(group)).is_err() {
            // The worker ended on an error: report it.
            let w = self.workers[i].take().expect("checked above");
            return Err(join(w.handle)
                .err()
                .unwrap_or_else(|| ArchiveError::Invalid("a data-file writer stopped".into())));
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
        .map_err(|_| ArchiveError::Invalid("a data-file writer panicked".into()))?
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
