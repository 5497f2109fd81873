//! The writer lock: one writer per archive at a time, across processes.
//!
//! An OS file lock (flock) on `<archive>/.florarch.lock`, so it is released when its holder
//! dies, SIGKILL included. The holder writes its pid and command into the file so a waiting
//! writer can say who holds it.

use super::{ArchiveError, Result};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;
use std::time::{Duration, Instant};

/// Held for the lifetime of a write transaction; dropping it releases the lock.
#[derive(Debug)]
pub struct WriterLock {
    file: File,
}

impl WriterLock {
    /// Takes the lock, waiting up to `timeout` for another writer to finish.
    pub fn acquire(root: &Path, command: &str, timeout: Duration) -> Result<WriterLock> {
        super::crash::barrier();
        let path = root.join(".florarch.lock");
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| ArchiveError::io(&path, e))?;
        let start = Instant::now();
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(TryLockError::WouldBlock) => {
                    if start.elapsed() >= timeout {
                        let mut holder = String::new();
                        let _ = file.read_to_string(&mut holder);
                        let holder = holder.trim();
                        return Err(ArchiveError::Busy {
                            path: root.display().to_string(),
                            holder: if holder.is_empty() {
                                "another florarch process is writing to it".into()
                            } else {
                                format!("another florarch process is writing to it ({holder})")
                            },
                        });
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(TryLockError::Error(e)) => return Err(ArchiveError::io(&path, e)),
            }
        }
        let info = format!(
            "pid {}, `{}`, since {}",
            std::process::id(),
            command,
            chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
        );
        let _ = file.set_len(0);
        let _ = file.seek(SeekFrom::Start(0));
        let _ = file.write_all(info.as_bytes());
        Ok(WriterLock { file })
    }
}

impl Drop for WriterLock {
    fn drop(&mut self) {
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_holder_is_refused_with_the_first_named() {
        let d = tempfile::tempdir().unwrap();
        let first = WriterLock::acquire(d.path(), "first cmd", Duration::ZERO).unwrap();
        let err = WriterLock::acquire(d.path(), "second", Duration::from_millis(120)).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("busy") && msg.contains("first cmd"), "{msg}");
        drop(first);
        WriterLock::acquire(d.path(), "third", Duration::ZERO).unwrap();
    }
}
