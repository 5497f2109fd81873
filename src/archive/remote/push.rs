//! Publishing a commit made in the mirror: data files first, then the Delta commits
//! (put-if-absent, in order), checkpoints and new tags, and the archive log entry last
//! (put-if-absent), so the bucket is a consistent Delta archive after every request.

use super::pull::{all_folders, versioned, Folder, LAST_CHECKPOINT, MARKER, TAGS};
use super::Remote;
use crate::archive::{ArchiveError, Result};
use object_store::path::Path as ObjPath;
use object_store::{ObjectStore, PutPayload};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

impl Remote {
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
        for folder in all_folders(tables) {
            let old = state.folders.get(&folder).cloned().unwrap_or_default();
            let mut new: Vec<String> = self
                .local_after(&folder, &old.marker)
                .into_iter()
                .filter(|n| !old.after.contains_key(n) || n == LAST_CHECKPOINT)
                .collect();
            new.sort();
            if !new.is_empty() {
                tracing::debug!(folder, marker = old.marker.as_str(), ?new, "to publish");
            }
            let table_dir = folder.strip_suffix("_delta_log/");
            let mut checkpointed = false;
            for name in new {
                let rel = format!("{folder}{name}");
                match table_dir {
                    None if folder == TAGS => later.push((rel, true)),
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
                // Table versions nobody pins are in the way (a writer cut off past its
                // lease): the next pull lists every table, and repair restores them.
                state.thorough = true;
                self.write_state(&state)?;
                // This process's next writer (a command run again) pulls before it writes.
                self.pulled.store(false, Ordering::SeqCst);
                return Err(self.conflict(&format!(
                    "{rel} was written by another writer meanwhile; this commit is not in the bucket, run the command again"
                )));
            }
            // From here until the entry is in, the bucket holds table versions nobody pins:
            // the claim stays, so the next writer knows to look for them.
            self.partial.store(true, Ordering::SeqCst);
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
        self.partial.store(false, Ordering::SeqCst);
        // What both now hold: the pushed names become the markers.
        for folder in all_folders(tables) {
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

    /// Uploads data files (immutable, uniquely named: a plain put), streamed in parts.
    pub(super) fn upload_data(&self, files: Vec<String>) -> Result<()> {
        if files.is_empty() {
            return Ok(());
        }
        let _span = tracing::debug_span!("upload", files = files.len()).entered();
        let jobs = files
            .into_iter()
            .map(|rel| {
                (
                    format!("uploading {rel}"),
                    (self.mirror.join(&rel), self.key(&rel)),
                )
            })
            .collect();
        self.transfer_all(jobs, 4, |store, (path, key): (PathBuf, ObjPath)| async move {
            upload(&*store, &path, &key).await
        })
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
