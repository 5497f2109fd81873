//! A mirror's data files are a cache of the bucket's objects, which never change: kept under
//! a size limit (`FLORARCH_MIRROR_MAX_SIZE`, 20 GiB by default) by removing the least
//! recently used when a command ends, so that a machine querying the poplar record (65 GB of
//! points) does not fill its disk. Metadata — the archive log, each table's Delta log, the
//! mirror's state — is never evicted. A data file is used when a command fetches it or finds
//! it fetched already (its modification time says when).
//!
//! Every florarch process using a mirror holds a shared lock on its users' file from
//! `connect` on. Eviction turns that lock exclusive without waiting, so it runs only while
//! no other process uses the mirror (a query about to read files it planned), and is put off
//! to a later command otherwise.

use super::Remote;
use crate::archive::{ArchiveError, Result};
use serde::Serialize;
use std::fs::{File, TryLockError};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

/// The largest size of a mirror's data files once a command ends: a size ("20GiB", "500 MB",
/// a number of bytes) or `unlimited`.
pub const MAX_SIZE_VAR: &str = "FLORARCH_MIRROR_MAX_SIZE";
const DEFAULT_MAX_BYTES: u64 = 20 << 30;
/// The file every process using the mirror holds a shared lock on.
pub(super) const USERS: &str = ".florarch-users.lock";
/// Where downloads are written before they get their names (see `remote::download`).
pub(super) const TMP: &str = ".florarch-tmp";

/// `florarch mirror`: the mirror of the archive in the bucket `url` and what it holds; with
/// `evict`, first cut to `max_size` (else to `FLORARCH_MIRROR_MAX_SIZE`, if set).
pub fn mirror(
    url: &str,
    evict: bool,
    max_size: Option<&str>,
) -> Result<(Arc<Remote>, MirrorUsage)> {
    if super::scheme_of(url).is_none() {
        return Err(ArchiveError::Invalid(format!(
            "{url} is a local folder: only an archive in a bucket has a mirror"
        )));
    }
    let r = Remote::connect(url)?;
    let usage = match (evict, max_size) {
        (false, _) => r.usage()?,
        (true, Some(size)) => r.evict(parse_size(size)?)?,
        (true, None) => match max_bytes()? {
            Some(max) => r.evict(max)?,
            None => r.usage()?,
        },
    };
    Ok((r, usage))
}

/// The size limit `FLORARCH_MIRROR_MAX_SIZE` sets: None when unlimited.
pub fn max_bytes() -> Result<Option<u64>> {
    let Ok(text) = std::env::var(MAX_SIZE_VAR) else {
        return Ok(Some(DEFAULT_MAX_BYTES));
    };
    if text.trim().eq_ignore_ascii_case("unlimited") {
        return Ok(None);
    }
    parse_size(&text)
        .map(Some)
        .map_err(|e| ArchiveError::Invalid(format!("{MAX_SIZE_VAR}={e}, or unlimited")))
}

/// A size in bytes: "20GiB", "500 MB", or a number of bytes.
pub fn parse_size(text: &str) -> Result<u64> {
    text.trim()
        .parse::<bytesize::ByteSize>()
        .map(|b| b.as_u64())
        .map_err(|e| {
            ArchiveError::Invalid(format!(
                "{text}: not a size ({e}); give one such as 20GiB or 500MB"
            ))
        })
}

/// A mirror's data files, and what an eviction removed.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MirrorUsage {
    pub mirror: PathBuf,
    pub data_files: u64,
    pub data_bytes: u64,
    /// The limit it is kept under (None: unlimited).
    pub max_bytes: Option<u64>,
    pub evicted_files: u64,
    pub evicted_bytes: u64,
    /// Eviction was due but put off: another florarch process uses the mirror.
    pub deferred: bool,
}

/// A data file of the mirror.
#[derive(Debug)]
struct Cached {
    path: PathBuf,
    bytes: u64,
    used: SystemTime,
}

/// The mirror's data files: the Parquet files of its tables, outside their Delta logs.
fn cached_files(mirror: &Path) -> Vec<Cached> {
    let metadata = |e: &walkdir::DirEntry| {
        let name = e.file_name().to_string_lossy();
        e.depth() == 1 && (name.starts_with('.') || name == "_archive_log") || name == "_delta_log"
    };
    walkdir::WalkDir::new(mirror)
        .min_depth(1)
        .into_iter()
        .filter_entry(|e| !metadata(e))
        .flatten()
        .filter(|e| e.depth() > 1 && e.file_type().is_file())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".parquet"))
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            Some(Cached {
                path: e.into_path(),
                bytes: m.len(),
                used: m.modified().unwrap_or(SystemTime::UNIX_EPOCH),
            })
        })
        .collect()
}

/// Of `files`, those to evict so that the rest hold at most `max_bytes`: the least recently
/// used first.
fn pick(mut files: Vec<Cached>, max_bytes: u64) -> Vec<Cached> {
    let mut total: u64 = files.iter().map(|f| f.bytes).sum();
    files.sort_by(|a, b| a.used.cmp(&b.used).then_with(|| a.path.cmp(&b.path)));
    files
        .into_iter()
        .take_while(|f| {
            let over = total > max_bytes;
            total -= f.bytes.min(total);
            over
        })
        .collect()
}

/// Marks data files of the mirror used now (a failure only makes them look older).
pub(super) fn touch(paths: &[&Path]) {
    let now = SystemTime::now();
    for p in paths {
        if let Ok(f) = File::open(p) {
            let _ = f.set_modified(now);
        }
    }
}

impl Remote {
    /// The shared lock every process using the mirror holds (see the module docs).
    pub(super) fn open_users(mirror: &Path) -> Result<File> {
        let path = mirror.join(USERS);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| ArchiveError::io(&path, e))?;
        // Waits only while another process evicts.
        file.lock_shared().map_err(|e| ArchiveError::io(&path, e))?;
        Ok(file)
    }

    /// The mirror's data files and the limit they are kept under.
    pub fn usage(&self) -> Result<MirrorUsage> {
        Ok(self.usage_of(&cached_files(&self.mirror), max_bytes()?))
    }

    fn usage_of(&self, files: &[Cached], max_bytes: Option<u64>) -> MirrorUsage {
        MirrorUsage {
            mirror: self.mirror.clone(),
            data_files: files.len() as u64,
            data_bytes: files.iter().map(|f| f.bytes).sum(),
            max_bytes,
            ..Default::default()
        }
    }

    /// Removes the least recently used data files until the rest hold at most `max_bytes`
    /// (and downloads a killed process left unfinished), unless another florarch process
    /// uses the mirror: it is then put off (`deferred`). Files this process will still read
    /// must not be planned when it is called: a command calls it when it ends.
    pub fn evict(&self, max_bytes: u64) -> Result<MirrorUsage> {
        let users = self.mirror.join(USERS);
        let locked = match self.users.try_lock() {
            Ok(()) => true,
            Err(TryLockError::WouldBlock) => {
                // A failed conversion may have dropped the shared lock: taken again.
                self.users
                    .lock_shared()
                    .map_err(|e| ArchiveError::io(&users, e))?;
                false
            }
            Err(TryLockError::Error(e)) => return Err(ArchiveError::io(&users, e)),
        };
        // One walk of the mirror (under the lock, when held): what it holds, and what goes.
        let files = cached_files(&self.mirror);
        let mut usage = self.usage_of(&files, Some(max_bytes));
        if !locked {
            usage.deferred = usage.data_bytes > max_bytes;
            return Ok(usage);
        }
        let evicted = (|| {
            // No process downloads now: what is in the temporary folder is a dead one's.
            let tmp = self.mirror.join(TMP);
            if tmp.is_dir() {
                std::fs::remove_dir_all(&tmp).map_err(|e| ArchiveError::io(&tmp, e))?;
            }
            let mut evicted = Vec::new();
            for f in pick(files, max_bytes) {
                match std::fs::remove_file(&f.path) {
                    Ok(()) => evicted.push(f),
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(ArchiveError::io(&f.path, e)),
                }
            }
            Ok(evicted)
        })();
        self.users
            .lock_shared()
            .map_err(|e| ArchiveError::io(&users, e))?;
        let evicted = evicted?;
        usage.evicted_files = evicted.len() as u64;
        usage.evicted_bytes = evicted.iter().map(|f| f.bytes).sum();
        usage.data_files -= usage.evicted_files;
        usage.data_bytes -= usage.evicted_bytes;
        if usage.evicted_files > 0 {
            tracing::info!(
                "{}: mirror over {}: evicted {} data files ({}), {} kept",
                self.url,
                bytesize::ByteSize(max_bytes).display().iec(),
                usage.evicted_files,
                bytesize::ByteSize(usage.evicted_bytes).display().iec(),
                bytesize::ByteSize(usage.data_bytes).display().iec()
            );
        }
        Ok(usage)
    }
}

/// Keeps the mirror of every archive in a bucket this process used under its limit
/// (`FLORARCH_MIRROR_MAX_SIZE`): what a command does when it ends. A failure is only
/// logged: the mirror is a cache, and the command's work is done.
pub fn evict_mirrors() {
    let remotes = super::registry().read().expect("registry").clone();
    for r in remotes {
        let outcome = max_bytes().and_then(|max| match max {
            Some(max) => r.evict(max).map(Some),
            None => Ok(None),
        });
        match outcome {
            Ok(Some(u)) if u.deferred => tracing::info!(
                "{}: mirror over its limit; eviction put off: another florarch process uses it",
                r.url
            ),
            Ok(_) => {}
            Err(e) => tracing::warn!("{}: keeping the mirror under its limit: {e}", r.url),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn file(root: &Path, rel: &str, bytes: usize, age_s: u64) -> PathBuf {
        let path = root.join(rel);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, vec![7u8; bytes]).unwrap();
        let f = File::open(&path).unwrap();
        f.set_modified(SystemTime::now() - Duration::from_secs(age_s))
            .unwrap();
        path
    }

    #[test]
    fn the_least_recently_used_data_files_go_first_and_metadata_never() {
        let d = tempfile::tempdir().unwrap();
        let m = d.path();
        let old = file(m, "points/site=bonsai/timestep=1/a.parquet", 400, 300);
        let mid = file(m, "points/site=bonsai/timestep=2/b.parquet", 400, 200);
        let new = file(m, "sensor_readings/month=2016-11/c.parquet", 400, 100);
        // Metadata and florarch's own files, however old and large: never data.
        for rel in [
            "points/_delta_log/00000000000000000010.checkpoint.parquet",
            "_archive_log/00000000000000000003.json",
            ".florarch-tmp/fetch-1",
            ".florarch-mirror.json",
            "florarch-archive.json",
            "points/_delta_log/00000000000000000011.json",
        ] {
            file(m, rel, 5000, 10_000);
        }
        let files = cached_files(m);
        assert_eq!(files.len(), 3, "{files:?}");
        assert_eq!(files.iter().map(|f| f.bytes).sum::<u64>(), 1200);
        let gone: Vec<PathBuf> = pick(cached_files(m), 800)
            .into_iter()
            .map(|f| f.path)
            .collect();
        assert_eq!(gone, vec![old.clone()]);
        let gone: Vec<PathBuf> = pick(cached_files(m), 399)
            .into_iter()
            .map(|f| f.path)
            .collect();
        assert_eq!(gone, vec![old.clone(), mid.clone(), new.clone()]);
        assert!(pick(cached_files(m), 1200).is_empty());
        // Used again: the oldest is now the newest.
        touch(&[old.as_path()]);
        let gone: Vec<PathBuf> = pick(cached_files(m), 800)
            .into_iter()
            .map(|f| f.path)
            .collect();
        assert_eq!(gone, vec![mid]);
    }

    #[test]
    fn a_size_is_read_with_its_unit_and_anything_else_is_named() {
        assert_eq!(parse_size("20GiB").unwrap(), 20 << 30);
        assert_eq!(parse_size(" 500 MB").unwrap(), 500_000_000);
        assert_eq!(parse_size("4096").unwrap(), 4096);
        let e = parse_size("lots").unwrap_err().to_string();
        assert!(e.contains("lots: not a size") && e.contains("20GiB"), "{e}");
    }
}
