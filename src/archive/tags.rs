//! Named releases: an immutable name for an archive version (a paper's data, a
//! calibration's input), accepted wherever `--as-of` is. A tag is one small file,
//! `_archive_log/tags/NAME.json`, created once — written under a temporary name, then
//! hard-linked to its name, which fails if the tag exists — and never rewritten.

use super::{Archive, ArchiveError, AsOf, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One tag: the archive version it names, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tag {
    pub name: String,
    pub version: u64,
    pub message: Option<String>,
    /// When the tag was made (RFC 3339, UTC).
    pub time: String,
}

/// A tag name: a letter, then letters, digits, `.`, `_` or `-` (100 at most). Starting with
/// a letter keeps a name from reading as a version number or a time.
pub fn check_name(name: &str) -> std::result::Result<(), String> {
    let first_is_letter = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic());
    let rest_ok = name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if name.len() > 100 || !first_is_letter || !rest_ok {
        return Err(format!(
            "'{name}' is not a tag name: a tag starts with a letter and holds letters, digits, '.', '_' and '-' (100 at most), so that it never reads as a version or a time"
        ));
    }
    Ok(())
}

fn dir(archive: &Archive) -> PathBuf {
    archive.log_dir().join("tags")
}

/// Names `as_of`'s archive version `name`. A tag that exists already is an error (tags are
/// immutable), as is a name that is not a tag name.
pub fn create(archive: &Archive, name: &str, as_of: &AsOf, message: Option<&str>) -> Result<Tag> {
    check_name(name).map_err(ArchiveError::Invalid)?;
    let version = archive.snapshot(as_of)?.version();
    let tag = Tag {
        name: name.to_string(),
        version,
        message: message.map(String::from),
        time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
    };
    let dir = dir(archive);
    std::fs::create_dir_all(&dir).map_err(|e| ArchiveError::io(&dir, e))?;
    let path = dir.join(format!("{name}.json"));
    let text = serde_json::to_vec_pretty(&tag).expect("tags serialise");
    if super::log::put_if_absent(&archive.log_dir(), &path, &text, true)? {
        // In a bucket, the tag exists once published there; another machine's tag of the
        // same name, made meanwhile, wins.
        return match archive.publish() {
            Ok(()) => Ok(tag),
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                Err(match e {
                    ArchiveError::Conflict { .. } => ArchiveError::Invalid(format!(
                        "tag '{name}' exists already in {}; tags never change, choose another name",
                        archive.name()
                    )),
                    e => e,
                })
            }
        };
    }
    let existing = read(&path)?;
    Err(ArchiveError::Invalid(format!(
        "tag '{name}' exists already (archive version {}); tags never change, choose another name",
        existing.version
    )))
}

fn read(path: &Path) -> Result<Tag> {
    let text = std::fs::read_to_string(path).map_err(|e| ArchiveError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| ArchiveError::CorruptLog {
        file: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Every tag of the archive, by name.
pub fn list(archive: &Archive) -> Result<Vec<Tag>> {
    if let Some(r) = archive.remote() {
        r.pull_tags()?;
    }
    let dir = dir(archive);
    let rd = match std::fs::read_dir(&dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(ArchiveError::io(&dir, e)),
    };
    let mut tags = Vec::new();
    for e in rd {
        let path = e.map_err(|e| ArchiveError::io(&dir, e))?.path();
        let is_tag = path.extension().is_some_and(|x| x == "json")
            && !path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        if is_tag {
            tags.push(read(&path)?);
        }
    }
    tags.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(tags)
}

/// The archive version a tag names.
pub fn version_of(archive: &Archive, name: &str) -> Result<u64> {
    let path = dir(archive).join(format!("{name}.json"));
    // An archive in a bucket: its tags are read by name.
    let fetched = match archive.remote() {
        Some(r) if !path.is_file() && check_name(name).is_ok() => r.fetch_tag(name)?,
        _ => false,
    };
    if !fetched && !path.is_file() {
        let known: Vec<String> = list(archive)?.into_iter().map(|t| t.name).collect();
        return Err(ArchiveError::Invalid(format!(
            "no tag '{name}' in the archive (tags: {}); --as-of takes an archive version (an integer), an RFC 3339 time or a tag",
            if known.is_empty() {
                "none".to_string()
            } else {
                known.join(", ")
            }
        )));
    }
    Ok(read(&path)?.version)
}
