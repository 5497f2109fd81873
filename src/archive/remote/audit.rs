//! The bucket against what this machine's mirror took from it: objects removed, truncated or
//! replaced behind florarch's back (`verify` names them), and what `repair` can put back.
//!
//! The mirror's metadata up to each folder's marker (archive log entries, tags, each table's
//! Delta commits and checkpoints) is what both held when it was pulled, and is immutable: a
//! copy the bucket no longer holds byte for byte is a change made outside florarch. A data
//! file is judged by its recorded sha256 instead. What `repair` puts back comes from the
//! mirror and only when it is known good: a metadata file the bucket lost, or holds in a form
//! no reader can parse (truncated), and a data file whose mirror copy has its recorded hash.
//! A metadata file the bucket holds in another, well-formed form cannot be decided here
//! (another writer's, or an edit), and is reported, not overwritten.

use super::pull::{wanted, LAST_CHECKPOINT, LOG, TAGS};
use super::Remote;
use crate::archive::{log, ArchiveError, Result};
use std::collections::BTreeMap;

/// A file of the archive the bucket does not hold as it should.
#[derive(Debug, Clone)]
pub struct Damage {
    /// The archive's part it belongs to: `archive log`, or a table.
    pub table: String,
    /// Its path inside that part (a data file's path in its table, a log file's name).
    pub path: String,
    /// `missing` or `modified`.
    pub kind: &'static str,
    pub detail: String,
    /// The mirror holds a good copy that `repair` can put back.
    pub restorable: bool,
    rel: String,
    overwrite: bool,
}

/// What `repair` did about damage found in the bucket.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct Restored {
    pub restored: Vec<String>,
    /// (file, why it cannot be put back from this machine)
    pub cannot: Vec<(String, String)>,
}

impl Remote {
    /// Metadata the mirror took from the bucket that the bucket no longer holds byte for byte.
    pub fn metadata_damage(&self) -> Result<Vec<Damage>> {
        let state = self.read_state();
        let mut found = Vec::new();
        for (folder, known) in &state.folders {
            let listed = self.list_sizes(folder)?;
            let mut names: Vec<String> = self
                .local_up_to(folder, &known.marker)
                .into_iter()
                .chain(known.after.keys().cloned())
                .filter(|n| n != LAST_CHECKPOINT)
                .collect();
            names.sort();
            names.dedup();
            for name in names {
                let rel = format!("{folder}{name}");
                let Ok(mine) = std::fs::read(self.mirror.join(&rel)) else {
                    continue; // evicted or never fetched: nothing to compare with
                };
                let (table, path) = part_of(folder, &name);
                let damage = |kind, detail: String, restorable, overwrite| Damage {
                    table: table.clone(),
                    path: path.clone(),
                    kind,
                    detail,
                    restorable,
                    rel: rel.clone(),
                    overwrite,
                };
                match listed.get(&name) {
                    None => found.push(damage(
                        "missing",
                        format!(
                            "{} has no object {rel}; this machine's mirror holds it",
                            self.url
                        ),
                        true,
                        false,
                    )),
                    Some(&size) => {
                        if size == mine.len() as u64 {
                            match self.get_bytes(&rel)? {
                                Some(theirs) if theirs == mine => continue,
                                None => continue, // removed meanwhile: the next verify says so
                                Some(theirs) => found.push(changed(&rel, &theirs, &mine, damage)),
                            }
                        } else {
                            let theirs = self.get_bytes(&rel)?.unwrap_or_default();
                            found.push(changed(&rel, &theirs, &mine, damage));
                        }
                    }
                }
            }
        }
        Ok(found)
    }

    /// Data files recorded up to the mirror's newest entry that the bucket lacks or holds
    /// with another size or hash (those an entry pins or pinned: the whole history).
    pub fn data_damage(&self) -> Result<Vec<Damage>> {
        let log_dir = self.mirror.join(LOG);
        let Some(head) = log::latest(&log_dir)? else {
            return Ok(Vec::new());
        };
        let recorded = log::recorded_files(&log_dir, head)?;
        let mut by_table: BTreeMap<String, Vec<(String, u64, String)>> = BTreeMap::new();
        for ((table, path), (bytes, sha)) in recorded {
            by_table.entry(table).or_default().push((path, bytes, sha));
        }
        let mut found = Vec::new();
        for (table, files) in by_table {
            let listed = self.list_sizes_deep(&format!("{table}/"))?;
            for (path, bytes, sha) in files {
                let rel = format!("{table}/{path}");
                let kind = match listed.get(&path) {
                    None => "missing",
                    Some(&n) if n != bytes => "modified",
                    Some(_) => continue, // the right size: `verify` hashes it
                };
                let local = self.mirror.join(&rel);
                let good =
                    crate::util::sha256_file(&local).is_ok_and(|(h, n)| h == sha && n == bytes);
                found.push(Damage {
                    table: table.clone(),
                    path: path.clone(),
                    kind,
                    detail: match (kind, good) {
                        ("missing", true) => format!("{} has no object {rel}; this machine's mirror holds it with its recorded sha256", self.url),
                        ("missing", false) => format!("{} has no object {rel}, and this machine's mirror holds no good copy", self.url),
                        (_, true) => format!("{rel} in {} is not {bytes} bytes as recorded; this machine's mirror holds it with its recorded sha256", self.url),
                        _ => format!("{rel} in {} is not {bytes} bytes as recorded, and this machine's mirror holds no good copy", self.url),
                    },
                    restorable: good,
                    rel,
                    overwrite: kind == "modified",
                });
            }
        }
        Ok(found)
    }

    /// What `repair` does first on a bucket: finds the damage and puts back what it can. A
    /// bucket without an archive (or a mirror without one) has nothing to put back: the
    /// mirror of an archive is never published into a bucket that holds none.
    pub fn repair_bucket(&self) -> Result<Restored> {
        if !self.mirror.join(super::pull::MARKER).exists()
            || !self.exists_remote(super::pull::MARKER)?
        {
            return Ok(Restored::default());
        }
        let mut damage = self.metadata_damage()?;
        damage.extend(self.data_damage()?);
        self.restore(&damage)
    }

    /// Puts back into the bucket what `damage` says the mirror holds good copies of.
    pub fn restore(&self, damage: &[Damage]) -> Result<Restored> {
        let mut done = Restored::default();
        let mut data = Vec::new();
        for d in damage {
            let name = format!("{}/{}", d.table, d.path);
            if !d.restorable {
                done.cannot.push((name, d.detail.clone()));
                continue;
            }
            if d.table != "archive log" && !d.rel.contains("/_delta_log/") {
                data.push(d.rel.clone());
                done.restored.push(name);
                continue;
            }
            let path = self.mirror.join(&d.rel);
            let bytes = std::fs::read(&path).map_err(|e| ArchiveError::io(&path, e))?;
            if d.overwrite {
                self.overwrite(&d.rel, bytes)?;
            } else if !self.put_if_absent(&d.rel, bytes)? {
                done.cannot.push((
                    name,
                    "another object of that name appeared meanwhile".into(),
                ));
                continue;
            }
            done.restored.push(name);
        }
        self.upload_data(data)?;
        Ok(done)
    }

    /// The bucket's objects directly under `folder`: name → size.
    fn list_sizes(&self, folder: &str) -> Result<BTreeMap<String, u64>> {
        Ok(self
            .list_sizes_deep(folder)?
            .into_iter()
            .filter(|(n, _)| !n.contains('/'))
            .collect())
    }

    /// Every object under `folder`, at any depth: path relative to it → size.
    fn list_sizes_deep(&self, folder: &str) -> Result<BTreeMap<String, u64>> {
        use futures::TryStreamExt;
        let (store, key) = (self.store(), self.key(folder));
        let base = key.as_ref().len() + 1;
        let metas: Vec<object_store::ObjectMeta> = self
            .run(async move { store.list(Some(&key)).try_collect().await })
            .map_err(|e| self.err(&format!("listing {folder}"), e))?;
        Ok(metas
            .into_iter()
            .filter_map(|m| Some((m.location.as_ref().get(base..)?.to_string(), m.size)))
            .collect())
    }

    /// The mirror's metadata files of `folder` up to and including `marker` (and, for tags,
    /// all of them).
    fn local_up_to(&self, folder: &str, marker: &str) -> Vec<String> {
        let mut names = self.local_names(folder);
        names.retain(|n| wanted(folder, n) && (folder == TAGS || n.as_str() <= marker));
        names
    }
}

/// (the part of the archive, the path in it) of a metadata file.
fn part_of(folder: &str, name: &str) -> (String, String) {
    match folder.strip_suffix("/_delta_log/") {
        Some(table) => (table.to_string(), format!("_delta_log/{name}")),
        None => (
            "archive log".to_string(),
            format!("{}{name}", &folder[LOG.len()..]),
        ),
    }
}

/// A metadata file the bucket holds with other bytes: truncated or unparseable there (the
/// mirror's copy can go back), or another well-formed file (reported only).
fn changed(
    rel: &str,
    theirs: &[u8],
    mine: &[u8],
    damage: impl Fn(&'static str, String, bool, bool) -> Damage,
) -> Damage {
    let parses = |b: &[u8]| {
        if rel.ends_with(".parquet") {
            b.len() >= 8 && &b[..4] == b"PAR1" && &b[b.len() - 4..] == b"PAR1"
        } else if rel.contains("/_delta_log/") {
            // A Delta commit: one JSON action a line.
            std::str::from_utf8(b).is_ok_and(|t| {
                !t.trim().is_empty()
                    && t.lines()
                        .filter(|l| !l.trim().is_empty())
                        .all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok())
            })
        } else {
            serde_json::from_slice::<serde_json::Value>(b).is_ok()
        }
    };
    if !parses(theirs) && parses(mine) {
        damage(
            "modified",
            format!(
                "{rel} in the bucket is damaged ({} bytes, not readable; this machine's mirror holds the {} bytes it took from the bucket)",
                theirs.len(),
                mine.len()
            ),
            true,
            true,
        )
    } else {
        damage(
            "modified",
            format!(
                "{rel} in the bucket was replaced ({} bytes against the {} this machine took from it): florarch cannot tell which is right; compare them and put back the right one",
                theirs.len(),
                mine.len()
            ),
            false,
            true,
        )
    }
}
