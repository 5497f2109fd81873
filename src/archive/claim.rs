//! The claim of the next archive version: what makes writers safe without the file lock.
//!
//! A writer that will commit version N first creates `_archive_log/.claims/<N>-<epoch>`
//! put-if-absent (locally: written under a temporary name, then hard-linked to its name; in
//! a bucket: `If-None-Match: *`). Of two writers racing for N one creates it and the other
//! waits: until the entry N appears (then it starts again from the new head: its sources
//! are checked against that version) or the claim is released or stale. Only the holder of
//! N's claim writes table versions for N, so the table versions a writer finds past the
//! head's pins are a dead writer's, and the repair that restores them (`txn/repair.rs`)
//! never undoes a live one's.
//!
//! A claim names its process (host, pid, and the pid's start time, so that a reused pid is
//! not taken for it). A claim whose process is gone — on this host: `/proc` says so; in a
//! bucket, a claim of another host not renewed for its lease — is superseded by a claim of
//! the next epoch. A holder that ends without a commit marks its claim released
//! (`<claim>.released`), which frees the next epoch too. No claim is removed before its
//! version is committed: epochs only grow, and each is created once, so two writers can
//! never both hold one. Once version N is committed, its committer removes every claim of N.

use super::remote::Remote;
use super::{ArchiveError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

const CLAIMS: &str = ".claims";
/// The mark of a claim given up without a commit (`<claim>.released`): a claim is never
/// removed before its version is committed, so that epochs only grow and each is created
/// once — a claim removed and made again at a lower epoch would let two writers hold it.
const RELEASED: &str = ".released";
/// How often a writer waiting on a claim in a bucket reads it again (to find it stale).
const REREAD: Duration = Duration::from_secs(2);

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

/// A held claim of archive version `version`; dropping it without a commit releases it.
#[derive(Debug)]
pub struct Claim {
    at: ClaimsAt,
    name: String,
    pub version: u64,
    beat: Option<Heartbeat>,
    committed: bool,
    /// Made over a dead writer's claim (not one given up), whose table versions may be in
    /// the bucket.
    took_over: bool,
}

/// What [`acquire`] found.
#[derive(Debug)]
pub enum Claimed {
    Held(Claim),
    /// The version was committed meanwhile: start again from the new head.
    Committed,
}

/// This machine's name, as claims record it. `FLORARCH_TEST_HOST` stands in for it in tests
/// of writers on several machines (claims of another host are judged by their lease); only
/// with the cargo feature `test-hooks`.
fn host() -> String {
    #[cfg(feature = "test-hooks")]
    if let Ok(h) = std::env::var("FLORARCH_TEST_HOST") {
        return h;
    }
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

/// Where claims are kept: the log folder of a local archive, or the bucket of one on object
/// storage (`_archive_log/.claims/` in both).
#[derive(Debug, Clone)]
pub enum ClaimsAt {
    Local(PathBuf),
    /// A bucket: claims of other hosts expire when not renewed for `lease`.
    Remote {
        remote: Arc<Remote>,
        lease: Duration,
    },
}

/// How long a claim in a bucket lives without being renewed (its holder renews it every
/// quarter of that): `FLORARCH_CLAIM_LEASE_S`, 10 minutes by default. A claim of another
/// host has no `/proc` to ask, so a writer killed there blocks the version until then. S3
/// keeps times to the second, so a lease shorter than a few seconds would expire live claims.
pub const LEASE_VAR: &str = "FLORARCH_CLAIM_LEASE_S";

pub fn lease() -> Duration {
    std::env::var(LEASE_VAR)
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| *s > 0.0)
        .map_or(Duration::from_secs(600), Duration::from_secs_f64)
}

impl ClaimsAt {
    fn rel(name: &str) -> String {
        format!("_archive_log/{CLAIMS}/{name}")
    }

    fn prepare(&self) -> Result<()> {
        match self {
            ClaimsAt::Local(log_dir) => {
                let dir = log_dir.join(CLAIMS);
                std::fs::create_dir_all(&dir).map_err(|e| ArchiveError::io(&dir, e))
            }
            ClaimsAt::Remote { .. } => Ok(()),
        }
    }

    /// The claims of `version`: (epoch, name, released), ascending.
    fn claims_of(&self, version: u64) -> Result<Vec<(u64, String, bool)>> {
        let prefix = format!("{version:020}-");
        let mut v: Vec<(u64, String, bool)> = Vec::new();
        let mut released = std::collections::BTreeSet::new();
        for n in self.names()? {
            let Some(rest) = n.strip_prefix(&prefix) else {
                continue;
            };
            match rest.strip_suffix(RELEASED) {
                Some(e) => {
                    released.extend(e.parse::<u64>().ok());
                }
                None => v.extend(rest.parse().ok().map(|e| (e, n.clone(), false))),
            }
        }
        for c in &mut v {
            c.2 = released.contains(&c.0);
        }
        v.sort();
        Ok(v)
    }

    /// Every name in the claims folder (claims and their release marks).
    fn names(&self) -> Result<Vec<String>> {
        Ok(match self {
            ClaimsAt::Local(log_dir) => std::fs::read_dir(log_dir.join(CLAIMS))
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect(),
            ClaimsAt::Remote { remote, .. } => {
                remote.list_names(&format!("_archive_log/{CLAIMS}/"))?
            }
        })
    }

    /// The holder of claim `name`, and how long ago it was written or renewed.
    fn read(&self, name: &str) -> Result<Option<(Holder, Duration)>> {
        let (bytes, modified) = match self {
            ClaimsAt::Local(log_dir) => {
                let path = log_dir.join(CLAIMS).join(name);
                let modified = std::fs::metadata(&path).and_then(|m| m.modified()).ok();
                (std::fs::read(&path).ok(), modified)
            }
            ClaimsAt::Remote { remote, .. } => match remote.get_with_time(&Self::rel(name))? {
                Some((b, t)) => (Some(b), Some(t)),
                None => (None, None),
            },
        };
        let age = modified
            .and_then(|t| std::time::SystemTime::now().duration_since(t).ok())
            .unwrap_or_default();
        Ok(bytes
            .and_then(|b| serde_json::from_slice(&b).ok())
            .map(|h| (h, age)))
    }

    /// Creates claim `name` holding `holder`, put-if-absent: false if it exists.
    fn create(&self, name: &str, holder: &Holder) -> Result<bool> {
        let bytes = serde_json::to_vec(holder).expect("holders serialise");
        match self {
            ClaimsAt::Local(log_dir) => {
                super::log::put_if_absent(log_dir, &log_dir.join(CLAIMS).join(name), &bytes, false)
            }
            ClaimsAt::Remote { remote, .. } => remote.put_if_absent(&Self::rel(name), bytes),
        }
    }

    fn remove(&self, name: &str) {
        match self {
            ClaimsAt::Local(log_dir) => {
                let _ = std::fs::remove_file(log_dir.join(CLAIMS).join(name));
            }
            ClaimsAt::Remote { remote, .. } => remote.delete_quietly(&Self::rel(name)),
        }
    }

    /// Whether `h`'s claim, written `age` ago, is a dead writer's.
    fn is_stale(&self, h: &Holder, age: Duration) -> bool {
        match self {
            ClaimsAt::Remote { lease, .. } if h.host != host() => age > *lease,
            _ => is_stale(h),
        }
    }

    fn place(&self) -> String {
        match self {
            ClaimsAt::Local(log_dir) => log_dir.parent().unwrap_or(log_dir).display().to_string(),
            ClaimsAt::Remote { remote, .. } => remote.url().to_string(),
        }
    }
}

/// A claim nobody will commit or release: its writer died (on this host: `/proc` says so;
/// in a bucket, another host's claim not renewed for its lease).
#[derive(Debug, Clone)]
pub struct StaleClaim {
    pub name: String,
    pub version: u64,
    pub holder: Holder,
    pub age: Duration,
}

impl ClaimsAt {
    /// The claims of archive versions after `head` that are neither released nor held by a
    /// live writer (the next writer of that version supersedes them).
    pub fn stale_after(&self, head: u64) -> Result<Vec<StaleClaim>> {
        let names = self.names()?;
        let mut versions: Vec<u64> = names
            .iter()
            .filter_map(|n| n.get(..20)?.parse().ok())
            .filter(|&v| v > head)
            .collect();
        versions.sort();
        versions.dedup();
        let mut stale = Vec::new();
        for version in versions {
            for (_, name, released) in self.claims_of(version)? {
                if released {
                    continue;
                }
                if let Some((holder, age)) = self.read(&name)? {
                    if self.is_stale(&holder, age) {
                        stale.push(StaleClaim {
                            name,
                            version,
                            holder,
                            age,
                        });
                    }
                }
            }
        }
        Ok(stale)
    }
}

/// Claims archive version `version` at `at`, waiting up to `timeout` for a live holder;
/// `exists` tells whether the version has been committed.
pub fn acquire(
    at: &ClaimsAt,
    version: u64,
    command: &str,
    timeout: Duration,
    exists: impl Fn(u64) -> Result<bool>,
) -> Result<Claimed> {
    at.prepare()?;
    let holder = me(command);
    let start = Instant::now();
    let mut pause = Duration::from_millis(2);
    let most = match at {
        ClaimsAt::Local(_) => Duration::from_millis(50),
        ClaimsAt::Remote { .. } => Duration::from_millis(100),
    };
    // The live holder last read, and when: in a bucket, a waiting writer asks only whether
    // the version is committed, and reads the claims again every `REREAD`.
    let mut seen: Option<(Holder, Duration, Instant)> = None;
    loop {
        if exists(version)? {
            return Ok(Claimed::Committed);
        }
        if let Some((h, age, at_time)) = &seen {
            let fresh = matches!(at, ClaimsAt::Remote { .. }) && at_time.elapsed() < REREAD;
            if fresh && !at.is_stale(h, *age + at_time.elapsed()) && start.elapsed() < timeout {
                std::thread::sleep(pause);
                pause = (pause * 2).min(most);
                continue;
            }
        }
        let claims = at.claims_of(version)?;
        // The epoch to claim, and whether it takes over a dead writer's claim.
        let next = match claims.last() {
            None => Some((0, false)),
            Some((epoch, _, true)) => Some((epoch + 1, false)),
            Some((epoch, name, false)) => match at.read(name)? {
                Some((h, age)) if !at.is_stale(&h, age) => {
                    seen = Some((h.clone(), age, Instant::now()));
                    if start.elapsed() >= timeout {
                        return Err(ArchiveError::Busy {
                            path: at.place(),
                            holder: format!(
                                "another florarch process is committing version {version} (pid {} on {}, `{}`, since {})",
                                h.pid, h.host, h.command, h.since
                            ),
                        });
                    }
                    None
                }
                Some((h, age)) => {
                    tracing::debug!(claim = name.as_str(), pid = h.pid, host = h.host.as_str(), age_s = age.as_secs_f64(), "stale claim superseded");
                    Some((epoch + 1, true))
                }
                // Gone since it was listed: its version was committed (the loop sees it
                // next). A claim is created whole, so one that stays unreadable was damaged
                // by hand: an error once the timeout has passed.
                None if start.elapsed() >= timeout => {
                    return Err(ArchiveError::Invalid(format!(
                        "{}: the claim {name} of version {version} cannot be read; remove it if no florarch process runs",
                        at.place()
                    )))
                }
                None => None,
            },
        };
        match next {
            Some((epoch, took_over)) => {
                let name = name(version, epoch);
                if at.create(&name, &holder)? {
                    tracing::debug!(
                        claim = name.as_str(),
                        token = holder.token.as_str(),
                        "claim created"
                    );
                    let beat = match at {
                        ClaimsAt::Remote { remote, lease } => Some(Heartbeat::start(
                            Arc::clone(remote),
                            ClaimsAt::rel(&name),
                            serde_json::to_vec(&holder).expect("holders serialise"),
                            *lease / 4,
                        )),
                        ClaimsAt::Local(_) => None,
                    };
                    let mut claim = Claim {
                        at: at.clone(),
                        name,
                        version,
                        beat,
                        committed: false,
                        took_over,
                    };
                    // Committed between the check above and the claim (whose committer may
                    // have cleared the version's claims already): not ours to write, and
                    // removed, not marked released, so that nothing of it is left.
                    if exists(version)? {
                        tracing::debug!(
                            claim = claim.name.as_str(),
                            "version committed meanwhile: claim removed"
                        );
                        claim.beat.take();
                        claim.committed = true;
                        claim.at.remove(&claim.name);
                        return Ok(Claimed::Committed);
                    }
                    return Ok(Claimed::Held(claim));
                }
            }
            None => {
                std::thread::sleep(pause);
                pause = (pause * 2).min(most);
            }
        }
    }
}

/// Renews a claim in a bucket (rewrites it, which only its holder does) until dropped.
#[derive(Debug)]
struct Heartbeat {
    stop: std::sync::mpsc::Sender<()>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Heartbeat {
    fn start(remote: Arc<Remote>, rel: String, bytes: Vec<u8>, every: Duration) -> Heartbeat {
        let (stop, stopped) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::spawn(move || {
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(every)
            {
                if let Err(e) = remote.overwrite(&rel, bytes.clone()) {
                    tracing::warn!("renewing the claim {rel}: {e}");
                }
            }
        });
        Heartbeat {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        let _ = self.stop.send(());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Claim {
    /// Whether this claim replaced a stale one (a dead writer's, which may have published
    /// table versions); a claim after one given up follows a writer that published nothing.
    pub fn superseded(&self) -> bool {
        self.took_over
    }

    /// Removes every claim of this version (its own and stale ones) and of earlier ones, all
    /// committed: called once the version is committed. Earlier ones, because a writer that
    /// gives up a claim of a version committed meanwhile can mark it released after that
    /// version's committer cleared it; the next commit sweeps the mark away.
    pub fn committed(mut self) {
        self.beat.take();
        self.committed = true;
        for name in self.at.names().unwrap_or_default() {
            let of = name.get(..20).and_then(|v| v.parse::<u64>().ok());
            if of.is_some_and(|v| v <= self.version) {
                tracing::debug!(claim = name.as_str(), "committed: claim removed");
                self.at.remove(&name);
            }
        }
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        self.beat.take();
        // A commit cut off after its table versions reached the bucket keeps its claim: the
        // writer that supersedes it then looks for those versions (`txn::Txn::begin`).
        if let ClaimsAt::Remote { remote, .. } = &self.at {
            if remote.published_partly() {
                tracing::warn!(
                    "{}: leaving the claim of version {}: table versions of this commit are in the bucket without its entry",
                    remote.url(),
                    self.version
                );
                return;
            }
        }
        if !self.committed {
            let mark = format!("{}{RELEASED}", self.name);
            tracing::debug!(claim = self.name.as_str(), "claim released");
            if let Err(e) = self.at.create(&mark, &me("released")) {
                tracing::warn!("releasing the claim of version {}: {e}", self.version);
            }
        }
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
        let at = ClaimsAt::Local(log.clone());
        let never = |_| Ok(false);
        let Claimed::Held(a) = acquire(&at, 5, "a", Duration::ZERO, never).unwrap() else {
            panic!("the first claim is held");
        };
        // A live holder (this process): the second writer is told who, after its timeout.
        let err = acquire(&at, 5, "b", Duration::from_millis(20), never).unwrap_err();
        assert!(err.to_string().contains("committing version 5"), "{err}");
        assert!(
            err.to_string()
                .contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        // A committed version is not claimed.
        assert!(matches!(
            acquire(&at, 5, "c", Duration::ZERO, |v| Ok(v == 5)).unwrap(),
            Claimed::Committed
        ));
        // Given up without a commit: released, never removed, and the next epoch is free.
        drop(a);
        assert_eq!(at.claims_of(5).unwrap(), vec![(0, name(5, 0), true)]);
        let Claimed::Held(c) = acquire(&at, 5, "c", Duration::ZERO, never).unwrap() else {
            panic!("a released claim frees the next epoch");
        };
        assert_eq!(c.name, name(5, 1));
        assert!(!c.superseded(), "a claim given up is not a dead writer's");
        c.committed();
        assert!(
            at.names().unwrap().is_empty(),
            "a commit removes every claim of its version"
        );
        // A dead holder's claim (a pid that cannot exist) is superseded by the next epoch.
        let dead = Holder {
            pid: u32::MAX / 2,
            ..me("killed")
        };
        assert!(is_stale(&dead));
        assert!(at.create(&name(6, 0), &dead).unwrap());
        let Claimed::Held(b) = acquire(&at, 6, "b", Duration::ZERO, never).unwrap() else {
            panic!("a stale claim is superseded");
        };
        assert_eq!(b.name, name(6, 1));
        assert!(b.superseded());
        // A mark of version 5 made after its commit cleared its claims, and a claim of the
        // version after: the commit of 6 sweeps the first and leaves the second.
        let late = format!("{}{RELEASED}", name(5, 2));
        assert!(at.create(&late, &me("late")).unwrap());
        assert!(at.create(&name(7, 0), &me("next")).unwrap());
        b.committed();
        assert!(at.claims_of(6).unwrap().is_empty());
        assert_eq!(at.names().unwrap(), vec![name(7, 0)]);
        // Another host's claim is never judged stale in a local archive.
        let elsewhere = Holder {
            host: "elsewhere".into(),
            ..dead
        };
        assert!(!at.is_stale(&elsewhere, Duration::from_secs(86_400)));
    }
}
