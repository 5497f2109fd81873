//! The mirror's metadata kept equal to the bucket's (`pull`), and a writer's commit
//! published to the bucket (`push`).
//!
//! Metadata is a few folders of append-only, immutable files: `_archive_log/` (entries and
//! `tags/`) and each table's `_delta_log/` (commits, checkpoints, and `_last_checkpoint`, the
//! one file that is rewritten). For each folder the mirror remembers the last name it has in
//! common with the bucket (`marker`; names sort as versions do), so a pull lists only what
//! comes after it. A file of the mirror after the marker that the bucket does not have is
//! what a writer committed here and never published (it was killed, or cut off): it is
//! removed, as the bucket never had it.

use super::Remote;
use crate::archive::{ArchiveError, Result};
use object_store::path::Path as ObjPath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

const STATE: &str = ".florarch-mirror.json";
const LOG: &str = "_archive_log/";
const MARKER: &str = "florarch-archive.json";
const LAST_CHECKPOINT: &str = "_last_checkpoint";

#[derive(Debug, Default, Serialize, Deserialize)]
struct State {
    /// Folder (`/`-terminated path in the archive) → what it has in common with the bucket.
    folders: BTreeMap<String, Folder>,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
struct Folder {
    /// The last version-named file both hold; everything up to it is the same on both sides.
    marker: String,
    /// Files named after the marker that both hold (`_last_checkpoint`, tags), with the
    /// bucket's e-tag of each.
    after: BTreeMap<String, String>,
}

/// Whether `name` (relative to `folder`) is metadata the mirror keeps equal to the bucket.
fn wanted(folder: &str, name: &str) -> bool {
    let versioned = name.len() > 20 && name.as_bytes()[..20].iter().all(u8::is_ascii_digit);
    if folder == LOG {
        let tag = name
            .strip_prefix("tags/")
            .is_some_and(|t| t.ends_with(".json") && !t.contains('/'));
        (versioned && name.ends_with(".json") && !name.contains('/')) || tag
    } else {
        (versioned && !name.contains('/') && !name.ends_with(".tmp")) || name == LAST_CHECKPOINT
    }
}

/// A version-named file (sorts with the versions), as opposed to `_last_checkpoint` or tags.
fn versioned(name: &str) -> bool {
    name.as_bytes().first().is_some_and(u8::is_ascii_digit)
}

fn folders(tables: &[String]) -> Vec<String> {
    std::iter::once(LOG.to_string())
        .chain(tables.iter().map(|t| format!("{t}/_delta_log/")))
        .collect()
}

impl Remote {
    fn state_path(&self) -> PathBuf {
        self.mirror.join(STATE)
    }

    fn read_state(&self) -> State {
        std::fs::read(self.state_path())
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default()
    }

    fn write_state(&self, state: &State) -> Result<()> {
        let path = self.state_path();
        let tmp = self
            .mirror
            .join(format!(".florarch-mirror-{}", uuid::Uuid::new_v4()));
        let bytes = serde_json::to_vec_pretty(state).expect("state serialises");
        std::fs::write(&tmp, bytes).map_err(|e| ArchiveError::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| ArchiveError::io(&path, e))
    }

    /// The bucket's files of `folder` after `marker`: (name, e-tag).
    async fn list_after(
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

    /// The mirror's files of `folder` named after `marker`.
    fn local_after(&self, folder: &str, marker: &str) -> Vec<String> {
        let dir = self.mirror.join(folder);
        let mut out = Vec::new();
        let mut visit = |sub: &str| {
            for e in std::fs::read_dir(dir.join(sub))
                .into_iter()
                .flatten()
                .flatten()
            {
                let name = format!("{sub}{}", e.file_name().to_string_lossy());
                if name.as_str() > marker && wanted(folder, &name) && e.path().is_file() {
                    out.push(name);
                }
            }
        };
        visit("");
        if folder == LOG {
            visit("tags/");
        }
        out
    }

    /// Brings the mirror's metadata (marker, archive log, tags, the Delta logs of `tables`) to
    /// the bucket's, and removes what was committed here but never published.
    pub fn pull(&self, tables: &[String]) -> Result<()> {
        let _span = tracing::debug_span!("pull").entered();
        let mut state = self.read_state();
        let marker_path = self.mirror.join(MARKER);
        let Some(marker) = self.get_bytes(MARKER)? else {
            return Ok(()); // not an archive (yet): `open` says so, `init` makes one
        };
        match std::fs::read(&marker_path) {
            Ok(local) if local == marker => {}
            Ok(_) => {
                // Another archive than the one mirrored here (the prefix was emptied and
                // made anew): the mirror starts over.
                tracing::warn!(
                    "{}: the bucket holds another archive than this mirror; mirroring it anew",
                    self.url
                );
                self.clear_mirror()?;
                state = State::default();
                crate::util::write_atomic(&marker_path, &marker)
                    .map_err(|e| ArchiveError::io(&marker_path, e))?;
            }
            Err(_) => crate::util::write_atomic(&marker_path, &marker)
                .map_err(|e| ArchiveError::io(&marker_path, e))?,
        }
        let folders = folders(tables);
        let store = self.store();
        let listings = {
            let requests: Vec<_> = folders
                .iter()
                .map(|f| {
                    let marker = state
                        .folders
                        .get(f)
                        .map(|s| s.marker.clone())
                        .unwrap_or_default();
                    (self.key(f), marker)
                })
                .collect();
            self.run(async move {
                use futures::StreamExt;
                futures::stream::iter(requests)
                    .map(|(key, marker)| Self::list_after(Arc::clone(&store), key, marker))
                    .buffered(8)
                    .collect::<Vec<_>>()
                    .await
            })
        };
        let mut downloads = Vec::new();
        for (folder, listing) in folders.iter().zip(listings) {
            let listing = listing.map_err(|e| self.err(&format!("listing {folder}"), e))?;
            let old = state.folders.get(folder).cloned().unwrap_or_default();
            let remote: BTreeMap<String, String> = listing
                .into_iter()
                .filter(|(n, _)| wanted(folder, n))
                .collect();
            for name in self.local_after(folder, &old.marker) {
                if !remote.contains_key(&name) {
                    let path = self.mirror.join(folder).join(&name);
                    tracing::info!(
                        "{}: removing {folder}{name}, committed here but never published",
                        self.url
                    );
                    std::fs::remove_file(&path).map_err(|e| ArchiveError::io(&path, e))?;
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
        self.download_all(downloads)?;
        self.write_state(&state)
    }

    /// Empties the mirror but for its lock (held by the caller).
    fn clear_mirror(&self) -> Result<()> {
        for e in std::fs::read_dir(&self.mirror)
            .map_err(|e| ArchiveError::io(&self.mirror, e))?
            .flatten()
        {
            if e.file_name() == ".florarch.lock" {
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

    fn download_all(&self, files: Vec<(PathBuf, ObjPath)>) -> Result<()> {
        if files.is_empty() {
            return Ok(());
        }
        // Overwritten in place (`_last_checkpoint`): remove first, so `fetch` takes it anew.
        let (store, tmp) = (self.store(), self.mirror.join(".florarch-tmp"));
        let results = self.run(async move {
            use futures::StreamExt;
            futures::stream::iter(files)
                .map(|(path, key)| {
                    let (store, tmp) = (Arc::clone(&store), tmp.clone());
                    async move { (super::download(&*store, &key, &path, &tmp).await, key) }
                })
                .buffer_unordered(8)
                .collect::<Vec<_>>()
                .await
        });
        for (r, key) in results {
            r.map_err(|e| match e {
                super::Fetch::Store(e) => self.err(&format!("fetching {key}"), e),
                super::Fetch::Local(p, e) => ArchiveError::io(&p, e),
            })?;
        }
        Ok(())
    }

    /// The bytes of `rel` in the bucket, or None when it has no such object.
    pub(crate) fn get_bytes(&self, rel: &str) -> Result<Option<Vec<u8>>> {
        let (store, key) = (self.store(), self.key(rel));
        let got = self.run(async move {
            match store.get_opts(&key, Default::default()).await {
                Ok(r) => r.bytes().await.map(|b| Some(b.to_vec())),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(e),
            }
        });
        got.map_err(|e| self.err(&format!("reading {rel}"), e))
    }

    /// Creates `rel` holding `bytes` unless it exists (false then).
    pub(crate) fn put_if_absent(&self, rel: &str, bytes: Vec<u8>) -> Result<bool> {
        let (store, key) = (self.store(), self.key(rel));
        let put = self.run(async move {
            let opts = PutOptions {
                mode: PutMode::Create,
                ..Default::default()
            };
            store.put_opts(&key, PutPayload::from(bytes), opts).await
        });
        match put {
            Ok(_) => Ok(true),
            Err(object_store::Error::AlreadyExists { .. })
            | Err(object_store::Error::Precondition { .. }) => Ok(false),
            Err(e) => Err(self.err(&format!("creating {rel}"), e)),
        }
    }

    /// Publishes what this mirror committed since the last pull or push: the data files the
    /// new Delta commits add, then the commits (put-if-absent, in order), checkpoints, new
    /// tags, and the new archive log entries last (put-if-absent). Another writer's object
    /// in the way is a conflict: nothing of this commit is then visible in the bucket.
    pub fn push(&self, tables: &[String]) -> Result<()> {
        let _span = tracing::debug_span!("push").entered();
        let mut state = self.read_state();
        if !self.exists_remote(MARKER)? {
            let bytes = std::fs::read(self.mirror.join(MARKER))
                .map_err(|e| ArchiveError::io(&self.mirror.join(MARKER), e))?;
            if !self.put_if_absent(MARKER, bytes)? {
                return Err(self.conflict(
                    "another `init` created this archive meanwhile; run the command again",
                ));
            }
        }
        let mut data = Vec::new();
        let mut commits = Vec::new();
        let mut later = Vec::new();
        let mut entries = Vec::new();
        for folder in folders(tables) {
            let old = state.folders.get(&folder).cloned().unwrap_or_default();
            let mut new: Vec<String> = self
                .local_after(&folder, &old.marker)
                .into_iter()
                .filter(|n| !old.after.contains_key(n) || n == LAST_CHECKPOINT)
                .collect();
            new.sort();
            let table_dir = folder.strip_suffix("_delta_log/");
            let mut checkpointed = false;
            for name in new {
                let rel = format!("{folder}{name}");
                match table_dir {
                    None if name.starts_with("tags/") => later.push((rel, true)),
                    None => entries.push(rel),
                    Some(dir) if name.ends_with(".json") => {
                        data.extend(added_files(&self.mirror.join(&rel), dir)?);
                        commits.push(rel);
                    }
                    Some(_) if name == LAST_CHECKPOINT => {
                        if checkpointed {
                            later.push((rel, false));
                        }
                    }
                    Some(_) => {
                        checkpointed = true;
                        later.push((rel, false));
                    }
                }
            }
        }
        self.upload_data(data)?;
        crate::archive::crash::point("push:after-data");
        for rel in &commits {
            let bytes = self.read_local(rel)?;
            if !self.put_if_absent(rel, bytes)? {
                return Err(self.conflict(&format!(
                    "{rel} was written by another writer meanwhile; this commit is not in the bucket, run the command again"
                )));
            }
        }
        for (rel, create) in &later {
            let bytes = self.read_local(rel)?;
            if *create {
                if !self.put_if_absent(rel, bytes)? {
                    return Err(self.conflict(&format!("{rel} exists already in the bucket")));
                }
            } else {
                self.overwrite(rel, bytes)?;
            }
        }
        crate::archive::crash::point("push:before-entry");
        for rel in &entries {
            let bytes = self.read_local(rel)?;
            if !self.put_if_absent(rel, bytes)? {
                return Err(self.conflict(&format!(
                    "{rel} was committed by another writer meanwhile; run the command again"
                )));
            }
        }
        // What both now hold: the pushed names become the markers.
        for folder in folders(tables) {
            let old = state.folders.get(&folder).cloned().unwrap_or_default();
            let names = self.local_after(&folder, &old.marker);
            let marker = names
                .iter()
                .filter(|n| versioned(n))
                .max()
                .cloned()
                .unwrap_or(old.marker);
            let mut after = old.after;
            after.retain(|n, _| n.as_str() > marker.as_str());
            for n in names.into_iter().filter(|n| !versioned(n)) {
                after.entry(n).or_insert_with(String::new);
            }
            state.folders.insert(folder, Folder { marker, after });
        }
        self.write_state(&state)
    }

    fn conflict(&self, message: &str) -> ArchiveError {
        ArchiveError::Conflict {
            path: self.url.to_string(),
            message: message.to_string(),
        }
    }

    fn read_local(&self, rel: &str) -> Result<Vec<u8>> {
        let path = self.mirror.join(rel);
        std::fs::read(&path).map_err(|e| ArchiveError::io(&path, e))
    }

    /// The sha256 and size of object `rel`, read from the bucket as a stream (NotFound: no
    /// such object), as `util::sha256_file` gives them of a local file.
    pub fn sha256_of(&self, rel: &str) -> std::io::Result<(String, u64)> {
        use sha2::{Digest, Sha256};
        let (store, key) = (self.store(), self.key(rel));
        let hashed = self.run(async move {
            use futures::StreamExt;
            let got = store.get_opts(&key, Default::default()).await?;
            let mut stream = got.into_stream();
            let (mut hasher, mut n) = (Sha256::new(), 0u64);
            while let Some(chunk) = stream.next().await {
                let chunk = chunk?;
                n += chunk.len() as u64;
                hasher.update(&chunk);
            }
            Ok::<_, object_store::Error>((hex::encode(hasher.finalize()), n))
        });
        hashed.map_err(|e| match e {
            object_store::Error::NotFound { .. } => std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("{} has no object {rel}", self.url),
            ),
            e => std::io::Error::other(self.err(&format!("reading {rel}"), e).to_string()),
        })
    }

    /// Whether archive version `version` is committed in the bucket.
    pub(crate) fn has_entry(&self, version: u64) -> Result<bool> {
        self.exists_remote(&format!("{LOG}{version:020}.json"))
    }

    fn exists_remote(&self, rel: &str) -> Result<bool> {
        let (store, key) = (self.store(), self.key(rel));
        match self.run(async move { store.head(&key).await }) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self.err(&format!("reading {rel}"), e)),
        }
    }

    /// The names of the objects under folder `rel` (`/`-terminated).
    pub(crate) fn list_names(&self, rel: &str) -> Result<Vec<String>> {
        let (store, key) = (self.store(), self.key(rel));
        let listed = self.run(Self::list_after(store, key, String::new()));
        listed
            .map(|v| v.into_iter().map(|(n, _)| n).collect())
            .map_err(|e| self.err(&format!("listing {rel}"), e))
    }

    /// The bytes of `rel` and when it was last written, or None when there is no such object.
    pub(crate) fn get_with_time(
        &self,
        rel: &str,
    ) -> Result<Option<(Vec<u8>, std::time::SystemTime)>> {
        let (store, key) = (self.store(), self.key(rel));
        let got = self.run(async move {
            match store.get_opts(&key, Default::default()).await {
                Ok(r) => {
                    let t: std::time::SystemTime = r.meta.last_modified.into();
                    r.bytes().await.map(|b| Some((b.to_vec(), t)))
                }
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(e),
            }
        });
        got.map_err(|e| self.err(&format!("reading {rel}"), e))
    }

    /// Removes `rel`, ignoring failure (a claim: a stale one is superseded, not needed gone).
    pub(crate) fn delete_quietly(&self, rel: &str) {
        let (store, key) = (self.store(), self.key(rel));
        if let Err(e) = self.run(async move { store.delete(&key).await }) {
            tracing::debug!("{}: removing {rel}: {e}", self.url);
        }
    }

    pub(crate) fn overwrite(&self, rel: &str, bytes: Vec<u8>) -> Result<()> {
        let (store, key) = (self.store(), self.key(rel));
        self.run(async move {
            store
                .put_opts(&key, PutPayload::from(bytes), Default::default())
                .await
        })
        .map(|_| ())
        .map_err(|e| self.err(&format!("writing {rel}"), e))
    }

    /// Uploads data files (immutable, uniquely named: a plain put), streamed in parts.
    fn upload_data(&self, files: Vec<String>) -> Result<()> {
        if files.is_empty() {
            return Ok(());
        }
        let _span = tracing::debug_span!("upload", files = files.len()).entered();
        let jobs: Vec<(PathBuf, ObjPath, String)> = files
            .into_iter()
            .map(|rel| (self.mirror.join(&rel), self.key(&rel), rel))
            .collect();
        let store = self.store();
        let results = self.run(async move {
            use futures::StreamExt;
            futures::stream::iter(jobs)
                .map(|(path, key, rel)| {
                    let store = Arc::clone(&store);
                    async move { (upload(&*store, &path, &key).await, rel) }
                })
                .buffer_unordered(4)
                .collect::<Vec<_>>()
                .await
        });
        for (r, rel) in results {
            r.map_err(|e| match e {
                super::Fetch::Store(e) => self.err(&format!("uploading {rel}"), e),
                super::Fetch::Local(p, e) => ArchiveError::io(&p, e),
            })?;
        }
        Ok(())
    }
}

/// Streams the file at `path` to `key` in 8 MiB parts (one put when smaller).
async fn upload(
    store: &dyn ObjectStore,
    path: &Path,
    key: &ObjPath,
) -> std::result::Result<(), super::Fetch> {
    use std::io::Read;
    const PART: usize = 8 << 20;
    let local = |e| super::Fetch::Local(path.to_path_buf(), e);
    let mut file = std::fs::File::open(path).map_err(local)?;
    let len = file.metadata().map_err(local)?.len() as usize;
    if len <= PART {
        let mut buf = Vec::with_capacity(len);
        file.read_to_end(&mut buf).map_err(local)?;
        store
            .put_opts(key, PutPayload::from(buf), Default::default())
            .await
            .map_err(super::Fetch::Store)?;
        return Ok(());
    }
    let upload = store
        .put_multipart_opts(key, Default::default())
        .await
        .map_err(super::Fetch::Store)?;
    let mut writer = object_store::WriteMultipart::new_with_chunk_size(upload, PART);
    let mut buf = vec![0u8; PART];
    loop {
        let n = file.read(&mut buf).map_err(local)?;
        if n == 0 {
            break;
        }
        writer
            .wait_for_capacity(2)
            .await
            .map_err(super::Fetch::Store)?;
        writer.write(&buf[..n]);
    }
    writer.finish().await.map_err(super::Fetch::Store)?;
    Ok(())
}

/// The data files (archive-relative paths) a Delta commit file adds.
fn added_files(commit: &Path, table_dir: &str) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(commit).map_err(|e| ArchiveError::io(commit, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if !line.contains("\"add\"") {
            continue;
        }
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| ArchiveError::CorruptLog {
                file: format!("{}, line {}", commit.display(), i + 1),
                message: e.to_string(),
            })?;
        if let Some(p) = v["add"]["path"].as_str() {
            let rel = percent_encoding::percent_decode_str(p).decode_utf8_lossy();
            out.push(format!("{table_dir}{rel}"));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirror_keeps_metadata_and_nothing_else() {
        assert!(wanted(LOG, "00000000000000000003.json"));
        assert!(wanted(LOG, "tags/paper-2026.json"));
        assert!(!wanted(LOG, "_head"));
        assert!(!wanted(LOG, ".claims/00000000000000000003-000000"));
        assert!(!wanted(LOG, ".tmp/head-1"));
        let d = "points/_delta_log/";
        assert!(wanted(d, "00000000000000000010.checkpoint.parquet"));
        assert!(wanted(d, "00000000000000000011.json"));
        assert!(wanted(d, LAST_CHECKPOINT));
        assert!(!wanted(d, "_commit_2b1c.json.tmp"));
        assert!(versioned("00000000000000000011.json") && !versioned(LAST_CHECKPOINT));
    }
}
