//! Integrity: recompute the sha256 of every data file of a snapshot and compare it with the
//! hash recorded in the archive log when the file was written.

use super::{delta, log, Archive, AsOf, Result};
use crate::util::sha256_file;
use serde::{Deserialize, Serialize};
use std::time::Instant;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Problem {
    pub table: String,
    /// The data file (path relative to the table), or the table's log for an unreadable table.
    pub path: String,
    /// missing, modified, unrecorded or unreadable.
    pub kind: String,
    pub detail: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    pub archive_version: u64,
    pub tables: usize,
    pub files: usize,
    pub bytes: u64,
    pub seconds: f64,
    pub mb_per_s: f64,
    pub problems: Vec<Problem>,
    /// What is not damage but worth knowing: claims left by dead writers, which the next
    /// writer of their version supersedes.
    pub notes: Vec<Problem>,
}

pub async fn verify(archive: &Archive, as_of: &AsOf) -> Result<VerifyReport> {
    let start = Instant::now();
    let snapshot = archive.snapshot(as_of)?;
    let recorded = log::recorded_files(&archive.log_dir(), snapshot.version())?;
    let mut report = VerifyReport {
        archive_version: snapshot.version(),
        tables: 0,
        files: 0,
        bytes: 0,
        seconds: 0.0,
        mb_per_s: 0.0,
        problems: vec![],
        notes: vec![],
    };
    let names: Vec<String> = snapshot.table_names().map(String::from).collect();
    for name in names {
        report.tables += 1;
        let pin = snapshot.entry().tables[&name];
        let url = archive.table_url(&name)?;
        // The pinned commit against the hash its archive version recorded; a table whose log
        // does not load at all is unreadable, one that loads from a changed commit modified.
        let changed = snapshot.entry().commit_sha256.get(&name).and_then(|sha| {
            let dir = archive.table_path(&name);
            delta::check_pinned_commit(&name, &dir, pin.delta_version, snapshot.version(), sha)
                .err()
        });
        let table = match delta::load(&name, url, Some(pin.delta_version)).await {
            Ok(t) => t,
            Err(e) => {
                report.problems.push(Problem {
                    table: name.clone(),
                    path: format!("_delta_log (version {})", pin.delta_version),
                    kind: "unreadable".into(),
                    detail: e.to_string(),
                });
                continue;
            }
        };
        if let Some(e) = changed {
            report.problems.push(Problem {
                table: name.clone(),
                path: format!("_delta_log/{:020}.json", pin.delta_version),
                kind: "modified".into(),
                detail: e.to_string(),
            });
            continue;
        }
        let dir = archive.table_path(&name);
        for file in delta::active_files(&name, &table).await? {
            report.files += 1;
            let problem = |kind: &str, detail: String| Problem {
                table: name.clone(),
                path: file.path.clone(),
                kind: kind.into(),
                detail,
            };
            let path = dir.join(&file.path);
            let Some((bytes, sha)) = recorded.get(&(name.clone(), file.path.clone())) else {
                report.problems.push(problem(
                    "unrecorded",
                    "the Delta log lists this file but no archive commit recorded its sha256 (written by another tool?)".into(),
                ));
                continue;
            };
            // An archive in a bucket is verified in the bucket, not in this machine's mirror.
            let hashed = match archive.remote() {
                Some(r) => r.sha256_of(&format!("{name}/{}", file.path)),
                None => sha256_file(&path),
            };
            match hashed {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    let detail = match archive.remote() {
                        Some(_) => e.to_string(),
                        None => format!("{} does not exist", path.display()),
                    };
                    report.problems.push(problem("missing", detail))
                }
                Err(e) => report.problems.push(problem("unreadable", e.to_string())),
                Ok((actual, n)) => {
                    report.bytes += n;
                    if &actual != sha || n != *bytes {
                        report.problems.push(problem(
                            "modified",
                            format!("sha256 {actual} ({n} bytes), recorded {sha} ({bytes} bytes)"),
                        ));
                    }
                }
            }
        }
    }
    // In a bucket, its metadata too: what the mirror took from it must still be there.
    if let Some(remote) = archive.remote() {
        for d in remote.metadata_damage()? {
            report.problems.push(Problem {
                table: d.table,
                path: d.path,
                kind: d.kind.into(),
                detail: d.detail,
            });
        }
    }
    for c in archive.claims_at().stale_after(archive.head()?.version)? {
        report.notes.push(Problem {
            table: "archive log".into(),
            path: format!(".claims/{}", c.name),
            kind: "stale-claim".into(),
            detail: format!(
                "the claim of version {} by pid {} on {} ({}), since {}, was not renewed for {:.0} s and its writer is gone; the next writer of version {} supersedes it",
                c.version,
                c.holder.pid,
                c.holder.host,
                c.holder.command,
                c.holder.since,
                c.age.as_secs_f64(),
                c.version
            ),
        });
    }
    report.seconds = start.elapsed().as_secs_f64();
    report.mb_per_s = if report.seconds > 0.0 {
        report.bytes as f64 / 1e6 / report.seconds
    } else {
        0.0
    };
    // A check that cannot be kept (a read-only archive) is still the check it was.
    if let Err(e) = record(archive, &report) {
        report.notes.push(Problem {
            table: "archive log".into(),
            path: VERIFIED_DIR.into(),
            kind: "unrecorded-check".into(),
            detail: format!("this check could not be kept for the morning report: {e}"),
        });
    }
    Ok(report)
}

/// A `verify`'s outcome, kept on the machine that ran it in `_archive_log/verified/` (a check
/// changes no data, so it is not an archive version); the morning report names the newest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verified {
    /// When the check ended, RFC 3339 UTC.
    pub time: String,
    pub archive_version: u64,
    pub tables: usize,
    pub files: usize,
    pub bytes: u64,
    pub seconds: f64,
    pub problems: usize,
}

const VERIFIED_DIR: &str = "verified";
/// Checks kept (the oldest go): a nightly check's year is a few hundred small files.
const VERIFIED_KEPT: usize = 400;

fn record(archive: &Archive, r: &VerifyReport) -> Result<()> {
    let now = chrono::Utc::now();
    let kept = Verified {
        time: now.to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        archive_version: r.archive_version,
        tables: r.tables,
        files: r.files,
        bytes: r.bytes,
        seconds: r.seconds,
        problems: r.problems.len(),
    };
    let log_dir = archive.log_dir();
    let dir = log_dir.join(VERIFIED_DIR);
    std::fs::create_dir_all(&dir).map_err(|e| super::ArchiveError::io(&dir, e))?;
    // Named by time, so that names sort as checks were made.
    let name = format!(
        "{}-{:020}.json",
        now.format("%Y%m%dT%H%M%S%.6fZ"),
        r.archive_version
    );
    let text = serde_json::to_vec_pretty(&kept).expect("checks serialise");
    log::put_if_absent(&log_dir, &dir.join(name), &text, false)?;
    let names = checks(&dir)?;
    for old in names.iter().take(names.len().saturating_sub(VERIFIED_KEPT)) {
        let _ = std::fs::remove_file(dir.join(old));
    }
    Ok(())
}

/// The kept checks' file names, oldest first.
fn checks(dir: &std::path::Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".json") && !n.starts_with('.'))
            .collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => vec![],
        Err(e) => return Err(super::ArchiveError::io(dir, e)),
    };
    names.sort();
    Ok(names)
}

/// The newest check this machine kept of `archive`, if any.
pub fn last_verified(archive: &Archive) -> Result<Option<Verified>> {
    let dir = archive.log_dir().join(VERIFIED_DIR);
    let Some(name) = checks(&dir)?.pop() else {
        return Ok(None);
    };
    let path = dir.join(name);
    let text = std::fs::read(&path).map_err(|e| super::ArchiveError::io(&path, e))?;
    serde_json::from_slice(&text)
        .map(Some)
        .map_err(|e| super::ArchiveError::CorruptLog {
            file: path.display().to_string(),
            message: e.to_string(),
        })
}
