//! The mirror's metadata brought up to the bucket's.
//!
//! Metadata is a few folders of append-only, immutable files: `_archive_log/` (entries),
//! `_archive_log/tags/`, and each table's `_delta_log/` (commits, checkpoints, and
//! `_last_checkpoint`, the one file that is rewritten). For each folder the mirror remembers
//! the last version-named file it has in common with the bucket (`marker`; names sort as
//! versions do). A file of the mirror past the marker is what a writer committed here and
//! never published (it was killed, or cut off), or one that lost to another writer's file
//! of the same name: it is removed, and the bucket's copy, if any, fetched.
//!
//! A pull costs a request or two when nothing changed: the entries after the marker are
//! asked for by name, and each table's new Delta commits are those its pin in the newest
//! entry names (plus its checkpoint). Listing — every folder, or a table never seen here —
//! is for a new mirror, and for a writer that takes over a version from a dead one: only
//! then can the bucket hold table versions no entry pins (the dead writer's), which the
//! writer's repair must see.

use super::Remote;
use crate::archive::{log, ArchiveError, Result};
use object_store::path::Path as ObjPath;
use object_store::ObjectStore;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

const STATE: &str = ".florarch-mirror.json";
pub(super) const LOG: &str = "_archive_log/";
pub(super) const TAGS: &str = "_archive_log/tags/";
pub(super) const MARKER: &str = "florarch-archive.json";
pub(super) const LAST_CHECKPOINT: &str = "_last_checkpoint";

#[derive(Debug, Default, Serialize, Deserialize)]
pub(super) struct State {
    /// Folder (`/`-terminated path in the archive) → what it has in common with the bucket.
    pub folders: BTreeMap<String, Folder>,
    /// The next pull lists every folder (a publish met table versions nobody pins).
    #[serde(default)]
    pub thorough: bool,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub(super) struct Folder {
    /// The last version-named file both hold; everything up to it is the same on both sides.
    pub marker: String,
    /// Files named after the marker that both hold (`_last_checkpoint`, tags), with the
    /// bucket's e-tag of each (empty when not known).
    pub after: BTreeMap<String, String>,
}

/// Whether `name` (relative to `folder`) is metadata the mirror keeps equal to the bucket.
pub(super) fn wanted(folder: &str, name: &str) -> bool {
    if name.contains('/') {
        return false;
    }
    match folder {
        LOG => versioned(name) && name.len() == 25 && name.ends_with(".json"),
        TAGS => name.ends_with(".json"),
        _ => (versioned(name) && !name.ends_with(".tmp")) || name == LAST_CHECKPOINT,
    }
}

/// A version-named file (its name starts with the 20-digit version).
pub(super) fn versioned(name: &str) -> bool {
    version_of(name).is_some()
}

fn version_of(name: &str) -> Option<u64> {
    let digits = name.get(..20)?;
    digits
        .bytes()
        .all(|b| b.is_ascii_digit())
        .then(|| digits.parse().ok())
        .flatten()
}

fn table_folder(table: &str) -> String {
    format!("{table}/_delta_log/")
}

/// Every metadata folder of an archive with `tables`.
pub(super) fn all_folders(tables: &[String]) -> Vec<String> {
    [LOG.to_string(), TAGS.to_string()]
        .into_iter()
        .chain(tables.iter().map(|t| table_folder(t)))
        .collect()
}

impl Remote {
    fn state_path(&self) -> PathBuf {
        self.mirror.join(STATE)
    }

    pub(super) fn read_state(&self) -> State {
        std::fs::read(self.state_path())
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default()
    }

    pub(super) fn write_state(&self, state: &State) -> Result<()> {
        let path = self.state_path();
        let bytes = serde_json::to_vec_pretty(state).expect("state serialises");
        crate::util::write_atomic(&path, &bytes).map_err(|e| ArchiveError::io(&path, e))
    }

    /// The bucket's objects under `folder_key` after `marker`: (name, e-tag).
    pub(super) async fn list_after(
        store: Arc<dyn ObjectStore>,
        folder_key: ObjPath,
        marker: String,
    ) -> object_store::Result<Vec<(String, String)>> {
        use futures::TryStreamExt;
        let stream = if marker.is_empty() {
            store.list(Some(&folder_key))
        } else {
            store.list_with_offset(Some(&folder_key), &folder_key.clone().join(marker.as_str()))
        };
        let metas: Vec<_> = stream.try_collect().await?;
        let base = folder_key.as_ref().len() + 1;
        Ok(metas
            .into_iter()
            .filter_map(|m| {
                let name = m.location.as_ref().get(base..)?.to_string();
                Some((name, m.e_tag.unwrap_or_default()))
            })
            .collect())
    }

    /// The names of the mirror's files in `folder`.
    pub(super) fn local_names(&self, folder: &str) -> Vec<String> {
        std::fs::read_dir(self.mirror.join(folder))
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect()
    }

    /// The mirror's files of `folder` named after `marker`.
    pub(super) fn local_after(&self, folder: &str, marker: &str) -> Vec<String> {
        let mut names = self.local_names(folder);
        names.retain(|n| n.as_str() > marker && wanted(folder, n));
        names
    }

    /// Brings the mirror's metadata to the bucket's (see the module docs); `thorough`: by
    /// listing every folder.
    pub fn pull(&self, tables: &[String], thorough: bool) -> Result<()> {
        let _span = tracing::debug_span!("pull", thorough).entered();
        let mut state = self.read_state();
        if !self.pull_marker(&mut state)? {
            return Ok(()); // not an archive (yet): `open` says so, `init` makes one
        }
        self.check_not_behind(&state)?;
        if thorough || state.thorough || !state.folders.contains_key(LOG) {
            self.pull_listed(&mut state, &all_folders(tables))?;
            state.thorough = false;
            self.write_state(&state)?;
            self.pulled.store(true, std::sync::atomic::Ordering::SeqCst);
            return Ok(());
        }
        self.pull_entries(&mut state)?;
        let pins = log::head(&self.mirror.join(LOG))?
            .map(|e| e.tables)
            .unwrap_or_default();
        let mut listed = Vec::new();
        let mut pinned = Vec::new();
        for t in tables {
            let folder = table_folder(t);
            let known = state
                .folders
                .get(&folder)
                .and_then(|f| version_of(&f.marker));
            match (known, pins.get(t)) {
                (Some(m), Some(pin))
                    if m <= pin.delta_version && self.mirror.join(&folder).is_dir() =>
                {
                    pinned.push((folder, m, pin.delta_version))
                }
                _ => listed.push(folder),
            }
        }
        self.pull_listed(&mut state, &listed)?;
        self.pull_pinned(&mut state, pinned)?;
        self.write_state(&state)?;
        self.pulled.store(true, std::sync::atomic::Ordering::SeqCst);
        Ok(())
    }

    /// The archive's marker file; false when the bucket holds no archive there.
    fn pull_marker(&self, state: &mut State) -> Result<bool> {
        let path = self.mirror.join(MARKER);
        let Some(marker) = self.get_bytes(MARKER)? else {
            // The bucket holds no archive: what the mirror holds (of an archive made on
            // another server, or in the bucket before it was emptied) is not this bucket's,
            // and must not be taken for it. The mirror starts over; `init` makes one here.
            if path.exists() || !state.folders.is_empty() {
                tracing::warn!(
                    "{}: the bucket holds no archive; this machine's mirror of another one ({}) is not used and is emptied",
                    self.url,
                    self.mirror.display()
                );
                self.clear_mirror()?;
                *state = State::default();
                self.write_state(state)?;
            }
            return Ok(false);
        };
        self.take_recorded(&marker);
        match std::fs::read(&path) {
            Ok(local) if local == marker => return Ok(true),
            Ok(_) => {
                // Another archive than the one mirrored here (the prefix was emptied and
                // made anew): the mirror starts over.
                tracing::warn!(
                    "{}: the bucket holds another archive than this mirror; mirroring it anew",
                    self.url
                );
                self.clear_mirror()?;
                *state = State::default();
            }
            Err(_) => {}
        }
        crate::util::write_atomic(&path, &marker).map_err(|e| ArchiveError::io(&path, e))?;
        Ok(true)
    }

    /// The bucket still holds, byte for byte, the newest archive log entry this mirror took
    /// from it. An entry the bucket lost or replaced is an error that says so: the mirror's
    /// copy is never published again, and never dropped silently either.
    fn check_not_behind(&self, state: &State) -> Result<()> {
        let Some(folder) = state.folders.get(LOG) else {
            return Ok(());
        };
        let Some(version) = version_of(&folder.marker) else {
            return Ok(());
        };
        let rel = format!("{LOG}{}", folder.marker);
        let Ok(mine) = std::fs::read(self.mirror.join(&rel)) else {
            return Ok(()); // nothing to compare with: the pull takes the bucket's
        };
        let what = match self.get_bytes(&rel)? {
            Some(theirs) if theirs == mine => return Ok(()),
            Some(_) => format!(
                "archive version {version} in the bucket is not the one this machine took from it (its log entry {rel} was replaced)"
            ),
            None => {
                let newest = self.newest_entry_in_bucket()?;
                format!(
                    "the bucket's archive log ends {} but this machine took version {version} from it: versions were removed from the bucket (or it was restored from an older copy)",
                    match newest {
                        Some(v) => format!("at version {v}"),
                        None => "before version 0".to_string(),
                    }
                )
            }
        };
        Err(ArchiveError::Diverged {
            url: self.url.to_string(),
            message: format!(
                "{what}. florarch neither publishes this machine's copy again nor drops it: restore the bucket's objects (`florarch repair` puts back what this machine's mirror {} holds good copies of: the log and Delta logs up to version {version} and the data files it fetched), or, if the bucket is right as it is, move the mirror aside and run the command again to mirror the bucket anew",
                self.mirror.display()
            ),
        })
    }

    /// The newest entry of the bucket's archive log, by listing it.
    fn newest_entry_in_bucket(&self) -> Result<Option<u64>> {
        let store = self.store();
        let key = self.key(LOG);
        let listing = self
            .run(async move { Self::list_after(store, key, String::new()).await })
            .map_err(|e| self.err(&format!("listing {LOG}"), e))?;
        Ok(listing
            .iter()
            .filter(|(n, _)| wanted(LOG, n))
            .filter_map(|(n, _)| version_of(n))
            .max())
    }

    /// Folders brought up to the bucket by listing them after their markers: the archive
    /// log first, then the tables. Entries are published after the table versions they pin,
    /// so the tables listed after the log hold every version its entries pin.
    fn pull_listed(&self, state: &mut State, folders: &[String]) -> Result<()> {
        let (log, tables): (Vec<String>, Vec<String>) =
            folders.iter().cloned().partition(|f| f.starts_with(LOG));
        self.pull_listed_together(state, &log)?;
        self.pull_listed_together(state, &tables)
    }

    fn pull_listed_together(&self, state: &mut State, folders: &[String]) -> Result<()> {
        if folders.is_empty() {
            return Ok(());
        }
        let store = self.store();
        let requests: Vec<_> = folders
            .iter()
            .map(|f| {
                let marker = state.folders.get(f).map(|s| s.marker.clone());
                (self.key(f), marker.unwrap_or_default())
            })
            .collect();
        let listings = self.run(async move {
            use futures::StreamExt;
            futures::stream::iter(requests)
                .map(|(key, marker)| Self::list_after(Arc::clone(&store), key, marker))
                .buffered(8)
                .collect::<Vec<_>>()
                .await
        });
        let mut downloads = Vec::new();
        for (folder, listing) in folders.iter().zip(listings) {
            let listing = listing.map_err(|e| self.err(&format!("listing {folder}"), e))?;
            let old = state.folders.get(folder).cloned().unwrap_or_default();
            let remote: BTreeMap<String, String> = listing
                .into_iter()
                .filter(|(n, _)| wanted(folder, n))
                .collect();
            // Past the marker, only the names in `after` are known to be the bucket's: any
            // other was committed here and never published, or lost to another writer's
            // object of the same name (a conflict) and is then the bucket's to give.
            for name in self.local_after(folder, &old.marker) {
                if !remote.contains_key(&name) || !old.after.contains_key(&name) {
                    self.remove_unpublished(folder, &name)?;
                }
            }
            for (name, etag) in &remote {
                let path = self.mirror.join(folder).join(name);
                let same = old.after.get(name) == Some(etag) && path.exists();
                if !same && !(versioned(name) && path.exists()) {
                    downloads.push((path, self.key(&format!("{folder}{name}"))));
                }
            }
            let marker = remote
                .keys()
                .filter(|n| versioned(n))
                .next_back()
                .cloned()
                .unwrap_or(old.marker);
            let after = remote
                .into_iter()
                .filter(|(n, _)| n.as_str() > marker.as_str())
                .collect();
            state
                .folders
                .insert(folder.clone(), Folder { marker, after });
        }
        self.download_many(downloads)
    }

    fn remove_unpublished(&self, folder: &str, name: &str) -> Result<()> {
        let path = self.mirror.join(folder).join(name);
        tracing::info!(
            "{}: removing {folder}{name}, committed here but not the bucket's",
            self.url
        );
        std::fs::remove_file(&path).map_err(|e| ArchiveError::io(&path, e))
    }

    /// The archive log entries after the marker, asked for by name (they are contiguous
    /// from there); an entry of the mirror the bucket does not have is removed.
    fn pull_entries(&self, state: &mut State) -> Result<()> {
        let folder = state.folders.entry(LOG.to_string()).or_default();
        let Some(mut last) = version_of(&folder.marker) else {
            return Ok(());
        };
        // Asked for a few at a time: a mirror some versions behind catches up in one round.
        const AHEAD: u64 = 4;
        'more: loop {
            let rels: Vec<String> = (last + 1..=last + AHEAD)
                .map(|v| format!("{LOG}{v:020}.json"))
                .collect();
            // Entries are contiguous: the first missing one ends the log (one committed
            // after it was asked for is fetched by the next pull).
            for (rel, bytes) in rels.iter().zip(self.get_many(&rels)?) {
                let Some(bytes) = bytes else {
                    break 'more;
                };
                self.write_mirrored(rel, &bytes)?;
                last += 1;
            }
        }
        for name in self.local_after(LOG, &format!("{last:020}.json")) {
            self.remove_unpublished(LOG, &name)?;
        }
        folder.marker = format!("{last:020}.json");
        Ok(())
    }

    /// Tables brought up to their pins by name: (folder, version both hold, pinned version).
    fn pull_pinned(&self, state: &mut State, tables: Vec<(String, u64, u64)>) -> Result<()> {
        let mut downloads = Vec::new();
        let mut checkpoints = Vec::new();
        for (folder, known, pin) in &tables {
            let dir = self.mirror.join(folder);
            // Versions committed here past what the bucket was known to hold.
            if dir.join(format!("{:020}.json", known + 1)).exists() {
                let stale = std::fs::read_dir(&dir)
                    .map_err(|e| ArchiveError::io(&dir, e))?
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| version_of(n).is_some_and(|v| v > *known));
                for name in stale.collect::<Vec<_>>() {
                    self.remove_unpublished(folder, &name)?;
                }
                // Its `_last_checkpoint` may name a checkpoint just removed: the bucket's.
                let rel = format!("{folder}{LAST_CHECKPOINT}");
                if self.fetch_small(&rel)?.is_none() {
                    let _ = std::fs::remove_file(self.mirror.join(&rel));
                }
            }
            if pin > known {
                for v in known + 1..=*pin {
                    let name = format!("{v:020}.json");
                    downloads.push((dir.join(&name), self.key(&format!("{folder}{name}"))));
                }
                // florarch checkpoints every CHECKPOINT_EVERY versions: only a pin past
                // such a version can have brought a checkpoint.
                let every = crate::archive::delta::CHECKPOINT_EVERY;
                if pin / every > known / every {
                    checkpoints.push((folder.clone(), *known, *pin));
                }
            }
        }
        self.download_many(downloads)?;
        // A checkpoint written since: `_last_checkpoint` names it.
        for (folder, known, pin) in &checkpoints {
            let rel = format!("{folder}{LAST_CHECKPOINT}");
            let Some(bytes) = self.get_bytes(&rel)? else {
                continue;
            };
            let version = serde_json::from_slice::<serde_json::Value>(&bytes)
                .ok()
                .and_then(|v| v["version"].as_u64());
            if let Some(c) = version.filter(|c| c > known && c <= pin) {
                let name = format!("{c:020}.checkpoint.parquet");
                let path = self.mirror.join(folder).join(&name);
                self.download_many(vec![(path, self.key(&format!("{folder}{name}")))])?;
                let path = self.mirror.join(&rel);
                crate::util::write_atomic(&path, &bytes).map_err(|e| ArchiveError::io(&path, e))?;
            }
        }
        // `<v>.json` sorts after `<v>.checkpoint.parquet`: the last name of version v.
        for (folder, _, pin) in tables {
            let marker = format!("{pin:020}.json");
            state.folders.insert(
                folder,
                Folder {
                    marker,
                    after: BTreeMap::new(),
                },
            );
        }
        Ok(())
    }

    /// Tag `name` from the bucket into the mirror, if the bucket has it (tags are read by
    /// name, not pulled with every command).
    pub fn fetch_tag(&self, name: &str) -> Result<bool> {
        let name = format!("{name}.json");
        if self.fetch_small(&format!("{TAGS}{name}"))?.is_none() {
            return Ok(false);
        }
        let mut state = self.read_state();
        let folder = state.folders.entry(TAGS.to_string()).or_default();
        folder.after.entry(name).or_default();
        self.write_state(&state)?;
        Ok(true)
    }

    /// Every tag of the bucket into the mirror (what `tag` without a name and `log` show).
    pub fn pull_tags(&self) -> Result<()> {
        let mut state = self.read_state();
        self.pull_listed(&mut state, &[TAGS.to_string()])?;
        self.write_state(&state)
    }

    /// Empties the mirror but for its locks (held by the caller and this process).
    fn clear_mirror(&self) -> Result<()> {
        for e in std::fs::read_dir(&self.mirror)
            .map_err(|e| ArchiveError::io(&self.mirror, e))?
            .flatten()
        {
            if e.file_name() == ".florarch.lock" || e.file_name() == super::evict::USERS {
                continue;
            }
            let p = e.path();
            let removed = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            removed.map_err(|e| ArchiveError::io(&p, e))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirror_keeps_metadata_and_nothing_else() {
        // A version's commit is the last of its names (the marker relies on it).
        assert!("00000000000000000010.json" > "00000000000000000010.checkpoint.parquet");
        assert!(wanted(LOG, "00000000000000000003.json"));
        assert!(wanted(TAGS, "paper-2026.json"));
        assert!(!wanted(LOG, "tags"));
        assert!(!wanted(LOG, "_head"));
        assert!(!wanted(LOG, ".claims/00000000000000000003-000000"));
        assert!(!wanted(LOG, "00000000000000000003-000000"));
        let d = "points/_delta_log/";
        assert!(wanted(d, "00000000000000000010.checkpoint.parquet"));
        assert!(wanted(d, "00000000000000000011.json"));
        assert!(wanted(d, LAST_CHECKPOINT));
        assert!(!wanted(d, "_commit_2b1c.json.tmp"));
        assert!(versioned("00000000000000000011.json") && !versioned(LAST_CHECKPOINT));
        assert_eq!(
            version_of("00000000000000000011.checkpoint.parquet"),
            Some(11)
        );
    }
}
