//! The archive log: one JSON file per archive version, created with put-if-absent.
//!
//! Each entry pins every table (Delta version and schema version), so resolving an archive
//! version needs only its own entry. It also lists the data files the commit added with their
//! sha256, which is what `verify` checks.
//!
//! The newest version is found without listing the folder: `_head` names the version of the
//! last commit that wrote it, and the entries after it (a writer that died between its entry
//! and the hint) are found by asking for each next one. The hint only saves work: missing,
//! unreadable or naming a version that has no entry, the folder is listed instead.

use super::{ArchiveError, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// One table's pinned state at an archive version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TablePin {
    pub delta_version: u64,
    pub schema_version: u32,
}

/// A source file a commit read, and what became of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceRef {
    pub sha256: String,
    pub path: String,
    pub status: String,
}

/// A data file a commit added to a table, with the sha256 of its bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileRecord {
    /// Path relative to the table folder, as on disk (not percent-encoded).
    pub path: String,
    pub bytes: u64,
    pub sha256: String,
}

/// One archive version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    pub version: u64,
    /// The archive version this commit started from (none for the first).
    pub parent: Option<u64>,
    /// Commit time, RFC 3339 UTC.
    pub time: String,
    pub run_id: String,
    pub operation: String,
    pub command: String,
    pub florarch_version: String,
    /// Every table of the archive at this version.
    pub tables: BTreeMap<String, TablePin>,
    /// Rows added per table by this commit (tables it did not touch are absent).
    pub rows: BTreeMap<String, u64>,
    pub sources: Vec<SourceRef>,
    /// Data files added per table by this commit.
    #[serde(default)]
    pub files: BTreeMap<String, Vec<FileRecord>>,
    /// Data files this commit removed from the active set (compaction), per table.
    #[serde(default)]
    pub removed_files: BTreeMap<String, Vec<String>>,
    /// Per table, the small data files compaction merged in this commit and the files it
    /// made of them (`[merged, made]`), told apart from a derived table's replacement, which
    /// also removes files. Absent when nothing was compacted, and in older entries.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub compacted: BTreeMap<String, [u64; 2]>,
    /// What the writer repaired before it wrote (table versions a killed writer left).
    #[serde(default)]
    pub repaired: Vec<String>,
    /// Per table, the sha256 of the Delta commit file its pin names (`_delta_log/<v>.json`):
    /// a commit replaced or edited after the fact (its adds gone, a path changed) is found
    /// when the table is loaded, instead of read as other rows. Carried forward from the
    /// parent entry for the tables this commit did not write. Empty in older entries.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub commit_sha256: BTreeMap<String, String>,
    /// The sha256 of the entry's content (the entry without this field, as compact JSON):
    /// a byte changed in an entry after it was written (a pin, a row count) is found when it
    /// is read, not taken for another version's pins. Absent in entries of older florarch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub entry_sha256: Option<String>,
}

/// One archive version as `florarch log` shows it: what the commit did, the tables' pins,
/// and the tags that name it (not its file lists).
#[derive(Debug, Clone, Serialize)]
pub struct Logged {
    pub version: u64,
    pub time: String,
    pub command: String,
    pub operation: String,
    pub run_id: String,
    pub rows: BTreeMap<String, u64>,
    pub sources: Vec<SourceRef>,
    pub tables: BTreeMap<String, TablePin>,
    pub repaired: Vec<String>,
    pub tags: Vec<String>,
}

impl Logged {
    pub fn of(e: LogEntry, tags: Vec<String>) -> Self {
        Logged {
            version: e.version,
            time: e.time,
            command: e.command,
            operation: e.operation,
            run_id: e.run_id,
            rows: e.rows,
            sources: e.sources,
            tables: e.tables,
            repaired: e.repaired,
            tags,
        }
    }
}

impl LogEntry {
    /// The sha256 of this entry's content, whatever its `entry_sha256` says.
    pub fn content_sha256(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut content = self.clone();
        content.entry_sha256 = None;
        hex::encode(Sha256::digest(
            serde_json::to_vec(&content).expect("log entries serialise"),
        ))
    }

    pub fn time_utc(&self) -> Option<chrono::DateTime<chrono::Utc>> {
        chrono::DateTime::parse_from_rfc3339(&self.time)
            .ok()
            .map(|t| t.with_timezone(&chrono::Utc))
    }
}

fn entry_name(version: u64) -> String {
    format!("{version:020}.json")
}

fn parse_name(name: &str) -> Option<u64> {
    let stem = name.strip_suffix(".json")?;
    (stem.len() == 20 && stem.bytes().all(|b| b.is_ascii_digit()))
        .then(|| stem.parse().ok())
        .flatten()
}

/// Committed versions in the log folder, ascending.
pub fn versions(dir: &Path) -> Result<Vec<u64>> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(ArchiveError::io(dir, e)),
    };
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| ArchiveError::io(dir, e))?;
        if let Some(v) = parse_name(&e.file_name().to_string_lossy()) {
            out.push(v);
        }
    }
    out.sort_unstable();
    Ok(out)
}

pub fn read(dir: &Path, version: u64) -> Result<LogEntry> {
    let path = dir.join(entry_name(version));
    let text = std::fs::read_to_string(&path).map_err(|e| ArchiveError::io(&path, e))?;
    let entry: LogEntry = serde_json::from_str(&text).map_err(|e| ArchiveError::CorruptLog {
        file: path.display().to_string(),
        message: e.to_string(),
    })?;
    if entry.version != version {
        return Err(ArchiveError::CorruptLog {
            file: path.display().to_string(),
            message: format!("it says version {}", entry.version),
        });
    }
    if let Some(sealed) = &entry.entry_sha256 {
        let actual = entry.content_sha256();
        if &actual != sealed {
            return Err(ArchiveError::CorruptLog {
                file: path.display().to_string(),
                message: format!(
                    "its content (sha256 {actual}) is not what was written (entry_sha256 {sealed}): it was changed after its commit"
                ),
            });
        }
    }
    Ok(entry)
}

/// The name of the newest-version hint in the log folder.
const HEAD_HINT: &str = "_head";
/// Where entries and the hint are written before they get their names: a folder of its own,
/// so that cleaning up after a killed writer does not list every entry of the log.
const TMP_DIR: &str = ".tmp";

/// A new temporary path in the log's temporary folder (created when missing).
fn temporary(dir: &Path, what: &str) -> Result<PathBuf> {
    let tmp = dir.join(TMP_DIR);
    if !tmp.is_dir() {
        std::fs::create_dir_all(&tmp).map_err(|e| ArchiveError::io(&tmp, e))?;
    }
    Ok(tmp.join(format!("{what}-{}", uuid::Uuid::new_v4())))
}

/// Whether archive version `version` has an entry.
pub fn exists(dir: &Path, version: u64) -> bool {
    dir.join(entry_name(version)).is_file()
}

/// The newest committed version (none in an empty log): from the hint and the entries after
/// it, or by listing the folder when the hint cannot be used.
pub fn latest(dir: &Path) -> Result<Option<u64>> {
    let hint = std::fs::read_to_string(dir.join(HEAD_HINT))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["version"].as_u64())
        .filter(|&v| exists(dir, v));
    match hint {
        Some(mut v) => {
            while exists(dir, v + 1) {
                v += 1;
            }
            Ok(Some(v))
        }
        None => Ok(versions(dir)?.last().copied()),
    }
}

/// Records `version` as the newest (after its entry is written). Written whole under a
/// temporary name and renamed; a writer killed before it leaves the older hint, which the
/// next reader walks forward from.
fn write_hint(dir: &Path, version: u64) {
    let Ok(tmp) = temporary(dir, "head") else {
        return;
    };
    let text = serde_json::json!({ "version": version }).to_string();
    if std::fs::write(&tmp, text).is_ok() && std::fs::rename(&tmp, dir.join(HEAD_HINT)).is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
}

pub fn head(dir: &Path) -> Result<Option<LogEntry>> {
    match latest(dir)? {
        Some(v) => read(dir, v).map(Some),
        None => Ok(None),
    }
}

/// The size and sha256 of every data file the commits up to `version` recorded, by table and
/// path.
pub fn recorded_files(
    dir: &Path,
    version: u64,
) -> Result<std::collections::HashMap<(String, String), (u64, String)>> {
    let mut recorded = std::collections::HashMap::new();
    for v in versions(dir)?.into_iter().filter(|&v| v <= version) {
        for (table, files) in read(dir, v)?.files {
            for f in files {
                recorded.insert((table.clone(), f.path), (f.bytes, f.sha256));
            }
        }
    }
    Ok(recorded)
}

pub fn read_all(dir: &Path) -> Result<Vec<LogEntry>> {
    versions(dir)?.into_iter().map(|v| read(dir, v)).collect()
}

/// The newest `n` entries that `keep` accepts, oldest first: read from the head backwards,
/// so that the cost does not grow with the length of the log. A gap (an exported archive's
/// log starts at its version) is crossed by listing the folder once.
pub fn newest(dir: &Path, n: usize, keep: impl Fn(&LogEntry) -> bool) -> Result<Vec<LogEntry>> {
    let mut found = Vec::new();
    let mut next = latest(dir)?;
    let mut listed: Option<Vec<u64>> = None;
    while let (Some(v), true) = (next, found.len() < n) {
        let e = read(dir, v)?;
        if keep(&e) {
            found.push(e);
        }
        next = match v.checked_sub(1) {
            Some(p) if exists(dir, p) => Some(p),
            Some(_) => {
                let all = match &listed {
                    Some(all) => all,
                    None => listed.insert(versions(dir)?),
                };
                all.iter().rev().find(|&&p| p < v).copied()
            }
            None => None,
        };
    }
    found.reverse();
    Ok(found)
}

/// Creates `path` holding `bytes` unless it exists (false then): written and synced under a
/// name in the log's temporary folder (`log_dir`'s, on the same file system as `path`), then
/// hard-linked to `path`, so that it appears whole or not at all. Log entries, tags and
/// claims are created this way; `durable`: synced first (a claim need not outlive a crash).
pub fn put_if_absent(log_dir: &Path, path: &Path, bytes: &[u8], durable: bool) -> Result<bool> {
    let what = path
        .file_name()
        .map_or("file".into(), |n| n.to_string_lossy());
    let tmp = temporary(log_dir, &what)?;
    {
        let mut f = std::fs::File::create(&tmp).map_err(|e| ArchiveError::io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| ArchiveError::io(&tmp, e))?;
        if durable {
            f.sync_all().map_err(|e| ArchiveError::io(&tmp, e))?;
        }
    }
    let linked = std::fs::hard_link(&tmp, path);
    let _ = std::fs::remove_file(&tmp);
    match linked {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(ArchiveError::io(path, e)),
    }
}

/// Writes `entry` as a new version: the file is written and synced under a temporary name,
/// then hard-linked to its final name, which fails if that version already exists. So an
/// entry appears complete or not at all, and two writers can never both commit one version.
pub fn write_new(dir: &Path, entry: &LogEntry) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| ArchiveError::io(dir, e))?;
    let final_path = dir.join(entry_name(entry.version));
    let mut sealed = entry.clone();
    sealed.entry_sha256 = Some(entry.content_sha256());
    let text = serde_json::to_vec_pretty(&sealed).expect("log entries serialise");
    if !put_if_absent(dir, &final_path, &text, true)? {
        return Err(ArchiveError::Conflict {
            path: dir.display().to_string(),
            message: format!(
                "archive version {} was committed by another writer meanwhile",
                entry.version
            ),
        });
    }
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    write_hint(dir, entry.version);
    Ok(final_path)
}

/// Removes temporary files a killed writer left in the log's temporary folder: those older
/// than a minute (a temporary lives for milliseconds; younger ones may be a waiting writer's
/// claim being created, see `archive::claim`).
pub fn clean_temporaries(dir: &Path) {
    let old = std::time::SystemTime::now() - std::time::Duration::from_secs(60);
    if let Ok(rd) = std::fs::read_dir(dir.join(TMP_DIR)) {
        for e in rd.flatten() {
            if e.metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t < old)
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Temporary files of florarch versions before `TMP_DIR`, beside the entries: removed by
/// `repair`, which may list the whole log.
pub fn clean_old_temporaries(dir: &Path) {
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(".tmp-") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(v: u64) -> LogEntry {
        LogEntry {
            version: v,
            parent: v.checked_sub(1),
            time: "2026-01-01T00:00:00Z".into(),
            run_id: "r".into(),
            operation: "test".into(),
            command: "c".into(),
            florarch_version: "0".into(),
            tables: BTreeMap::new(),
            rows: BTreeMap::new(),
            sources: vec![],
            files: BTreeMap::new(),
            removed_files: BTreeMap::new(),
            compacted: BTreeMap::new(),
            repaired: vec![],
            commit_sha256: BTreeMap::new(),
            entry_sha256: None,
        }
    }

    #[test]
    fn put_if_absent_and_ordering() {
        let d = tempfile::tempdir().unwrap();
        assert!(head(d.path()).unwrap().is_none());
        for v in [0, 1, 2, 10] {
            write_new(d.path(), &entry(v)).unwrap();
        }
        assert_eq!(versions(d.path()).unwrap(), vec![0, 1, 2, 10]);
        assert_eq!(head(d.path()).unwrap().unwrap().version, 10);
        let err = write_new(d.path(), &entry(2)).unwrap_err();
        assert!(matches!(err, ArchiveError::Conflict { .. }), "{err}");
        // no temporary file is left behind by the failed attempt
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name() != HEAD_HINT && e.file_name() != TMP_DIR)
            .collect();
        assert_eq!(names.len(), 4);
    }

    #[test]
    fn the_head_is_found_from_the_hint_and_without_it() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(latest(d.path()).unwrap(), None);
        for v in 0..4 {
            write_new(d.path(), &entry(v)).unwrap();
        }
        assert_eq!(latest(d.path()).unwrap(), Some(3));
        // A writer that died between its entry and the hint: the entries after are found.
        std::fs::write(d.path().join(HEAD_HINT), r#"{"version": 1}"#).unwrap();
        assert_eq!(latest(d.path()).unwrap(), Some(3));
        // A hint naming no entry, an unreadable one, or none: the folder is listed.
        for hint in [Some(r#"{"version": 9}"#), Some("garbage"), None] {
            match hint {
                Some(h) => std::fs::write(d.path().join(HEAD_HINT), h).unwrap(),
                None => std::fs::remove_file(d.path().join(HEAD_HINT)).unwrap(),
            }
            assert_eq!(latest(d.path()).unwrap(), Some(3), "{hint:?}");
        }
        // An exported archive's log holds one entry, not numbered from 0.
        let e = tempfile::tempdir().unwrap();
        std::fs::write(
            e.path().join(entry_name(7)),
            serde_json::to_vec(&entry(7)).unwrap(),
        )
        .unwrap();
        assert_eq!(head(e.path()).unwrap().unwrap().version, 7);
        assert!(exists(e.path(), 7) && !exists(e.path(), 6));
    }

    #[test]
    fn the_newest_entries_are_read_back_from_the_head_across_gaps() {
        let d = tempfile::tempdir().unwrap();
        for v in [0, 1, 2, 10, 11] {
            write_new(d.path(), &entry(v)).unwrap();
        }
        let got = |n, keep: &dyn Fn(&LogEntry) -> bool| -> Vec<u64> {
            newest(d.path(), n, keep)
                .unwrap()
                .iter()
                .map(|e| e.version)
                .collect()
        };
        assert_eq!(got(1, &|_| true), vec![11]);
        assert_eq!(got(3, &|_| true), vec![2, 10, 11]);
        assert_eq!(got(9, &|_| true), vec![0, 1, 2, 10, 11]);
        assert_eq!(got(2, &|e| e.version % 2 == 0), vec![2, 10]);
        assert_eq!(got(0, &|_| true), Vec::<u64>::new());
    }

    #[test]
    fn corrupt_entry_is_named() {
        let d = tempfile::tempdir().unwrap();
        write_new(d.path(), &entry(0)).unwrap();
        std::fs::write(d.path().join(entry_name(1)), b"{\"version\": 1, trunc").unwrap();
        let err = head(d.path()).unwrap_err().to_string();
        assert!(err.contains("00000000000000000001.json"), "{err}");
    }

    #[test]
    fn an_entry_changed_after_its_commit_is_refused_and_one_of_older_florarch_is_read() {
        let d = tempfile::tempdir().unwrap();
        let path = write_new(d.path(), &entry(0)).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("entry_sha256"));
        assert_eq!(read(d.path(), 0).unwrap(), {
            let mut e = entry(0);
            e.entry_sha256 = Some(e.content_sha256());
            e
        });
        // Reformatted, it is the same content.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        std::fs::write(&path, v.to_string()).unwrap();
        read(d.path(), 0).unwrap();
        // A changed value that still parses is found.
        let changed = text.replace("\"run_id\": \"", "\"run_id\": \"x");
        assert_ne!(changed, text);
        std::fs::write(&path, changed).unwrap();
        let err = read(d.path(), 0).unwrap_err().to_string();
        assert!(
            err.contains("changed after its commit") && err.contains(&entry_name(0)),
            "{err}"
        );
        // Without the seal (an older florarch's entry): read as it stands.
        let mut old: serde_json::Value = serde_json::from_str(&text).unwrap();
        old.as_object_mut().unwrap().remove("entry_sha256");
        std::fs::write(&path, old.to_string()).unwrap();
        assert_eq!(read(d.path(), 0).unwrap(), entry(0));
    }
}
