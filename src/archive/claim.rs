//! The claim of the next archive version: what makes writers safe without the file lock.
//!
//! A writer that will commit version N first creates `_archive_log/.claims/<N>-<epoch>`
//! (written under a temporary name, then hard-linked to its name, which fails if it exists:
//! put-if-absent). Of two writers racing for N one creates it and the other waits: until the
//! entry N appears (then it starts again from the new head: its sources are checked against
//! that version) or the claim is gone. Only the holder of N's claim writes table versions for
//! N, so the table versions a writer finds past the head's pins are a dead writer's, and the
//! repair that restores them (`txn/repair.rs`) never undoes a live one's.
//!
//! A claim names its process (host, pid, and the pid's start time, so that a reused pid is
//! not taken for it). A claim whose process is gone — on this host: `/proc` says so — is
//! superseded by a claim of the next epoch, never deleted by another writer, so two writers
//! that both find it stale cannot both win. A claim of another host is never judged stale:
//! its writer is waited for, and past the timeout the error names it.
//!
//! The holder removes its claim when its transaction ends, and every claim of its version
//! once that version is committed.

use super::{ArchiveError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const CLAIMS: &str = ".claims";

/// Who holds a claim.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Holder {
    pub host: String,
    pub pid: u32,
    /// The process's start time in clock ticks since boot (`/proc/<pid>/stat`, field 22).
    pub start_ticks: Option<u64>,
    pub command: String,
    pub since: String,
    pub token: String,
}

/// A held claim of archive version `version`; dropping it removes it.
#[derive(Debug)]
pub struct Claim {
    dir: PathBuf,
    path: PathBuf,
    pub version: u64,
}

/// What [`acquire`] found.
#[derive(Debug)]
pub enum Claimed {
    Held(Claim),
    /// The version was committed meanwhile: start again from the new head.
    Committed,
}

fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// Field 22 (start time) and field 3 (state) of `/proc/<pid>/stat`; None without /proc.
fn proc_stat(pid: u32) -> Option<std::io::Result<(char, u64)>> {
    if !Path::new("/proc/self/stat").exists() {
        return None;
    }
    Some(
        std::fs::read_to_string(format!("/proc/{pid}/stat")).map(|s| {
            // The command in field 2 is parenthesised and may hold spaces: split after it.
            let rest = s.rsplit_once(')').map_or("", |(_, r)| r);
            let f: Vec<&str> = rest.split_whitespace().collect();
            let state = f.first().and_then(|s| s.chars().next()).unwrap_or('?');
            let start = f.get(19).and_then(|s| s.parse().ok()).unwrap_or(0);
            (state, start)
        }),
    )
}

fn me(command: &str) -> Holder {
    let pid = std::process::id();
    Holder {
        host: host(),
        pid,
        start_ticks: proc_stat(pid).and_then(|r| r.ok()).map(|(_, t)| t),
        command: command.to_string(),
        since: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        token: uuid::Uuid::new_v4().to_string(),
    }
}

/// Whether `h`'s process is gone: on this host only, by `/proc` (a zombie is gone, and so is
/// a pid now held by a process started at another time).
fn is_stale(h: &Holder) -> bool {
    if h.host != host() {
        return false;
    }
    match proc_stat(h.pid) {
        Some(Err(_)) => true,
        Some(Ok((state, start))) => {
            matches!(state, 'Z' | 'X') || h.start_ticks.is_some_and(|t| t != start)
        }
        // No /proc: a signal 0 tells whether the pid exists.
        None => unsafe { libc::kill(h.pid as libc::pid_t, 0) != 0 },
    }
}

fn name(version: u64, epoch: u64) -> String {
    format!("{version:020}-{epoch:06}")
}

/// The claims of `version`: (epoch, path), ascending.
fn claims_of(dir: &Path, version: u64) -> Vec<(u64, PathBuf)> {
    let prefix = format!("{version:020}-");
    let mut v: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let epoch = n.strip_prefix(&prefix)?.parse().ok()?;
            Some((epoch, e.path()))
        })
        .collect();
    v.sort();
    v
}

fn read_holder(path: &Path) -> Option<Holder> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Creates claim `path` holding `holder`, put-if-absent: false if it exists.
fn create(log_dir: &Path, path: &Path, holder: &Holder) -> Result<bool> {
    let bytes = serde_json::to_vec(holder).expect("holders serialise");
    super::log::put_if_absent(log_dir, path, &bytes, false)
}

/// Claims archive version `version` of the log in `log_dir`, waiting up to `timeout` for a
/// live holder; `exists` tells whether the version has been committed.
pub fn acquire(
    log_dir: &Path,
    version: u64,
    command: &str,
    timeout: Duration,
    exists: impl Fn(u64) -> bool,
) -> Result<Claimed> {
    let dir = log_dir.join(CLAIMS);
    std::fs::create_dir_all(&dir).map_err(|e| ArchiveError::io(&dir, e))?;
    let holder = me(command);
    let start = Instant::now();
    let mut pause = Duration::from_millis(2);
    loop {
        if exists(version) {
            return Ok(Claimed::Committed);
        }
        let claims = claims_of(&dir, version);
        let next = match claims.last() {
            None => Some(0),
            Some((epoch, path)) => match read_holder(path) {
                Some(h) if !is_stale(&h) => {
                    if start.elapsed() >= timeout {
                        return Err(ArchiveError::Busy {
                            path: log_dir.parent().unwrap_or(log_dir).display().to_string(),
                            holder: format!(
                                "another florarch process is committing version {version} (pid {} on {}, `{}`, since {})",
                                h.pid, h.host, h.command, h.since
                            ),
                        });
                    }
                    None
                }
                // Gone, or unreadable (a writer killed between creating and filling it
                // cannot leave that: the claim is linked whole).
                _ => Some(epoch + 1),
            },
        };
        match next {
            Some(epoch) => {
                let path = dir.join(name(version, epoch));
                if create(log_dir, &path, &holder)? {
                    let claim = Claim {
                        dir: dir.clone(),
                        path,
                        version,
                    };
                    // Committed between the check above and the claim: not ours to write.
                    if exists(version) {
                        return Ok(Claimed::Committed);
                    }
                    return Ok(Claimed::Held(claim));
                }
            }
            None => {
                std::thread::sleep(pause);
                pause = (pause * 2).min(Duration::from_millis(50));
            }
        }
    }
}

impl Claim {
    /// Removes every claim of this version (its own and stale ones): called once the version
    /// is committed.
    pub fn committed(self) {
        for (_, path) in claims_of(&self.dir, self.version) {
            let _ = std::fs::remove_file(path);
        }
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_claim_is_held_once_superseded_when_stale_and_gone_when_committed() {
        let d = tempfile::tempdir().unwrap();
        let log = d.path().join("_archive_log");
        std::fs::create_dir_all(&log).unwrap();
        let never = |_| false;
        let Claimed::Held(a) = acquire(&log, 5, "a", Duration::ZERO, never).unwrap() else {
            panic!("the first claim is held");
        };
        // A live holder (this process): the second writer is told who, after its timeout.
        let err = acquire(&log, 5, "b", Duration::from_millis(20), never).unwrap_err();
        assert!(err.to_string().contains("committing version 5"), "{err}");
        assert!(
            err.to_string()
                .contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        // A committed version is not claimed.
        assert!(matches!(
            acquire(&log, 5, "c", Duration::ZERO, |v| v == 5).unwrap(),
            Claimed::Committed
        ));
        drop(a);
        assert!(claims_of(&log.join(CLAIMS), 5).is_empty());
        // A dead holder's claim (a pid that cannot exist) is superseded by the next epoch.
        let dead = Holder {
            pid: u32::MAX / 2,
            ..me("killed")
        };
        assert!(is_stale(&dead));
        assert!(create(&log, &log.join(CLAIMS).join(name(6, 0)), &dead).unwrap());
        let Claimed::Held(b) = acquire(&log, 6, "b", Duration::ZERO, never).unwrap() else {
            panic!("a stale claim is superseded");
        };
        assert!(b.path.ends_with(name(6, 1)));
        b.committed();
        assert!(claims_of(&log.join(CLAIMS), 6).is_empty());
        // Another host's claim is never judged stale.
        assert!(!is_stale(&Holder {
            host: "elsewhere".into(),
            ..dead
        }));
    }
}
