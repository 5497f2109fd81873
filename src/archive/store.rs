//! The local file system as the `deltalake` crate sees it: object_store's `LocalFileSystem`,
//! with a listing after an offset whose cost does not grow with the folder.
//!
//! Every load and every commit of a Delta table lists its `_delta_log` after the version it
//! knows (`list_with_offset`). `LocalFileSystem` converts every entry of the folder into an
//! object-store path before it compares it with the offset, so after 2,000 versions a commit
//! spent ~7 ms per table in that listing alone (the history benchmark). Here the names are
//! compared as they are read from the folder, and only those after the offset (a checkpoint
//! interval's worth) become paths; in a Delta log folder they are not even read, but probed
//! by name (`log_entries_after`). Every other call goes to `LocalFileSystem` unchanged, and
//! a listing this cannot shortcut (no prefix, an offset outside the prefix's folder, a name
//! that is not plain ASCII) too.

use async_trait::async_trait;
use deltalake::logstore::object_store::{
    self, local::LocalFileSystem, path::Path, CopyOptions, GetOptions, GetResult, ListResult,
    MultipartUpload, ObjectMeta, ObjectStore, ObjectStoreExt, PutMultipartOptions, PutOptions,
    PutPayload, PutResult, RenameOptions,
};
use deltalake::logstore::{
    object_store_factories, DeltaIOStorageBackend, ObjectStoreFactory, ObjectStoreRef,
    StorageConfig,
};
use deltalake::DeltaResult;
use futures::stream::{BoxStream, StreamExt};
use std::ops::Range;
use std::sync::{Arc, Once};
use url::Url;

/// Makes every `file://` table florarch opens use [`LocalStore`] (once per process).
pub fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let scheme = Url::parse("file://").expect("a valid URL");
        object_store_factories().insert(scheme, Arc::new(LocalStoreFactory));
    });
}

#[derive(Debug)]
struct LocalStoreFactory;

impl ObjectStoreFactory for LocalStoreFactory {
    fn parse_url_opts(
        &self,
        url: &Url,
        config: &StorageConfig,
    ) -> DeltaResult<(ObjectStoreRef, Path)> {
        let (_, path) = object_store::ObjectStoreScheme::parse(url)
            .map_err(|e| deltalake::DeltaTableError::Generic(e.to_string()))?;
        let mut store: ObjectStoreRef = Arc::new(LocalStore::new());
        // As deltalake's own factory does.
        if let Some(runtime) = &config.runtime {
            store = Arc::new(DeltaIOStorageBackend::new(store, runtime.clone()));
        }
        Ok((store, path))
    }
}

/// `LocalFileSystem` with a listing after an offset that reads names before it makes paths.
#[derive(Debug)]
pub struct LocalStore {
    inner: Arc<LocalFileSystem>,
}

impl std::fmt::Display for LocalStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "florarch({})", self.inner)
    }
}

/// A name that is its own object-store path part (no percent-encoding), so that comparing
/// names compares the paths.
fn plain(name: &str) -> bool {
    !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Versions [`LocalStore::log_entries_after`] probes before it reads the folder instead: a
/// load lists from its checkpoint (at most `delta::CHECKPOINT_EVERY` commits back), a time
/// travel without a checkpoint below it from version 0.
const PROBE_VERSIONS: u64 = 64;

impl LocalStore {
    fn new() -> LocalStore {
        LocalStore {
            inner: Arc::new(LocalFileSystem::new()),
        }
    }

    /// The entries of a Delta log folder after `offset` (`<version>` or `<version>.<ext>`),
    /// found by name: the commits from that version on are contiguous, so probing
    /// `<v>.json` and `<v>.checkpoint.parquet` for v = version, version + 1, ... until a
    /// commit is missing finds every one of them, in microseconds where reading a folder of
    /// thousands of entries takes a millisecond. Only for a log whose checkpoints are the
    /// classic single files florarch writes (by `_last_checkpoint`), with none of the
    /// optional sub-folders; `None` otherwise, or past [`PROBE_VERSIONS`].
    fn log_entries_after(&self, prefix: &Path, offset: &Path) -> Option<Vec<(Path, bool)>> {
        if prefix.filename() != Some("_delta_log") {
            return None;
        }
        let mut rest = offset.prefix_match(prefix)?;
        let after = rest.next()?;
        let after = after.as_ref();
        if rest.next().is_some() || !plain(after) {
            return None;
        }
        let digits = after
            .get(..20)
            .filter(|d| d.bytes().all(|b| b.is_ascii_digit()))?;
        let start: u64 = digits.parse().ok()?;
        let dir = self.inner.path_to_filesystem(prefix).ok()?;
        let hint = dir.join("_last_checkpoint");
        match std::fs::read(&hint) {
            Ok(bytes) => {
                let v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
                let classic = ["parts", "v2Checkpoint"]
                    .iter()
                    .all(|k| v.get(*k).is_none_or(|p| p.is_null()));
                if !classic {
                    return None;
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(_) => return None,
        }
        if ["_staged_commits", "_commits", "_sidecars"]
            .iter()
            .any(|d| dir.join(d).exists())
        {
            return None;
        }
        let mut found = Vec::new();
        let mut add = |name: String| {
            if name.as_str() > after && dir.join(&name).is_file() {
                found.push((prefix.clone().join(name.as_str()), false));
                true
            } else {
                false
            }
        };
        for v in start.. {
            if v - start > PROBE_VERSIONS {
                return None;
            }
            add(format!("{v:020}.checkpoint.parquet"));
            let json = format!("{v:020}.json");
            if !add(json.clone()) && !(json.as_str() <= after && dir.join(&json).is_file()) {
                break;
            }
        }
        add("_last_checkpoint".into());
        Some(found)
    }

    /// The entries of `prefix`'s folder after `offset`, when `offset` names an entry of that
    /// folder: (path, is a folder). `None` when the listing must go the general way.
    fn entries_after(&self, prefix: &Path, offset: &Path) -> Option<Vec<(Path, bool)>> {
        let mut rest = offset.prefix_match(prefix)?;
        let after = rest.next()?;
        if rest.next().is_some() || !plain(after.as_ref()) {
            return None;
        }
        let dir = self.inner.path_to_filesystem(prefix).ok()?;
        let read = match std::fs::read_dir(&dir) {
            Ok(read) => read,
            // No folder, nothing in it; other errors are the general listing's to report.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Some(vec![]),
            Err(_) => return None,
        };
        let mut found = Vec::new();
        for entry in read {
            let entry = entry.ok()?;
            let name = entry.file_name();
            let name = name.to_str()?;
            if !plain(name) {
                return None;
            }
            if name <= after.as_ref() {
                continue;
            }
            let kind = entry.file_type().ok()?;
            if kind.is_symlink() {
                return None; // LocalFileSystem follows links
            }
            let is_dir = kind.is_dir();
            found.push((prefix.clone().join(name), is_dir));
        }
        Some(found)
    }
}

impl LocalStore {
    /// Whether a file missing here was fetched now: a data file of an archive in a bucket
    /// that its mirror did not hold yet (Delta reads it, e.g. to compact).
    fn fetched(&self, location: &Path) -> bool {
        // Delta probes for log files that may not exist (`_last_checkpoint`): those are
        // the mirror's metadata, kept by `remote::pull`, never fetched one by one.
        if location.parts().any(|p| p.as_ref() == "_delta_log") {
            return false;
        }
        let Ok(path) = self.inner.path_to_filesystem(location) else {
            return false;
        };
        match crate::archive::remote::fetch_one(&path) {
            Ok(fetched) => fetched && path.exists(),
            Err(e) => {
                tracing::warn!("{e}");
                false
            }
        }
    }
}

#[async_trait]
impl ObjectStore for LocalStore {
    async fn put_opts(
        &self,
        location: &Path,
        payload: PutPayload,
        opts: PutOptions,
    ) -> object_store::Result<PutResult> {
        self.inner.put_opts(location, payload, opts).await
    }

    async fn put_multipart_opts(
        &self,
        location: &Path,
        opts: PutMultipartOptions,
    ) -> object_store::Result<Box<dyn MultipartUpload>> {
        self.inner.put_multipart_opts(location, opts).await
    }

    async fn get_opts(
        &self,
        location: &Path,
        options: GetOptions,
    ) -> object_store::Result<GetResult> {
        match self.inner.get_opts(location, options.clone()).await {
            Err(object_store::Error::NotFound { .. }) if self.fetched(location) => {
                self.inner.get_opts(location, options).await
            }
            r => r,
        }
    }

    async fn get_ranges(
        &self,
        location: &Path,
        ranges: &[Range<u64>],
    ) -> object_store::Result<Vec<bytes::Bytes>> {
        match self.inner.get_ranges(location, ranges).await {
            Err(object_store::Error::NotFound { .. }) if self.fetched(location) => {
                self.inner.get_ranges(location, ranges).await
            }
            r => r,
        }
    }

    fn delete_stream(
        &self,
        locations: BoxStream<'static, object_store::Result<Path>>,
    ) -> BoxStream<'static, object_store::Result<Path>> {
        self.inner.delete_stream(locations)
    }

    fn list(&self, prefix: Option<&Path>) -> BoxStream<'static, object_store::Result<ObjectMeta>> {
        self.inner.list(prefix)
    }

    fn list_with_offset(
        &self,
        prefix: Option<&Path>,
        offset: &Path,
    ) -> BoxStream<'static, object_store::Result<ObjectMeta>> {
        let span = tracing::trace_span!("list_after", %offset).entered();
        let entries = prefix.and_then(|p| {
            self.log_entries_after(p, offset)
                .or_else(|| self.entries_after(p, offset))
        });
        let Some(entries) = entries else {
            tracing::debug!(%offset, "listing the general way");
            return self.inner.list_with_offset(prefix, offset);
        };
        drop(span);
        let streams = entries.into_iter().map(|(path, is_dir)| {
            let inner = Arc::clone(&self.inner);
            if is_dir {
                // Everything below a folder named after the offset comes after it.
                inner.list(Some(&path))
            } else {
                futures::stream::once(async move { inner.head(&path).await })
                    // Removed since the folder was read: not listed, as LocalFileSystem does.
                    .filter(|r| {
                        std::future::ready(!matches!(r, Err(object_store::Error::NotFound { .. })))
                    })
                    .boxed()
            }
        });
        futures::stream::iter(streams.collect::<Vec<_>>())
            .flatten()
            .boxed()
    }

    async fn list_with_delimiter(&self, prefix: Option<&Path>) -> object_store::Result<ListResult> {
        self.inner.list_with_delimiter(prefix).await
    }

    async fn copy_opts(
        &self,
        from: &Path,
        to: &Path,
        options: CopyOptions,
    ) -> object_store::Result<()> {
        self.inner.copy_opts(from, to, options).await
    }

    async fn rename_opts(
        &self,
        from: &Path,
        to: &Path,
        options: RenameOptions,
    ) -> object_store::Result<()> {
        self.inner.rename_opts(from, to, options).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures::TryStreamExt;

    async fn names(store: &dyn ObjectStore, prefix: &Path, offset: &Path) -> Vec<(String, u64)> {
        let mut v: Vec<(String, u64)> = store
            .list_with_offset(Some(prefix), offset)
            .map_ok(|m| (m.location.to_string(), m.size))
            .try_collect()
            .await
            .unwrap();
        v.sort();
        v
    }

    /// A Delta log of `versions` commits, a checkpoint every 10 and `_last_checkpoint`.
    fn delta_log(dir: &std::path::Path, versions: u64, hint: &str) -> Path {
        std::fs::create_dir_all(dir).unwrap();
        for v in 0..versions {
            std::fs::write(dir.join(format!("{v:020}.json")), vec![b'x'; v as usize]).unwrap();
            if v > 0 && v % 10 == 0 {
                std::fs::write(dir.join(format!("{v:020}.checkpoint.parquet")), b"cp").unwrap();
            }
        }
        std::fs::write(dir.join("_last_checkpoint"), hint).unwrap();
        // A temporary upload LocalFileSystem hides.
        std::fs::write(dir.join(format!("{versions:020}.json#1")), b"t").unwrap();
        Path::from_absolute_path(dir).unwrap()
    }

    /// Probing by name lists what LocalFileSystem lists: after a version, after a commit,
    /// after a checkpoint, past the newest, from 0 (past the probe limit), and for a log
    /// whose checkpoints are in parts (not probed).
    #[tokio::test]
    async fn the_delta_log_probed_by_name_lists_what_local_file_system_lists() {
        let d = tempfile::tempdir().unwrap();
        let ours = LocalStore::new();
        let theirs = LocalFileSystem::new();
        let classic = delta_log(
            &d.path().join("a/_delta_log"),
            125,
            r#"{"version":120,"size":3}"#,
        );
        let parts = delta_log(
            &d.path().join("b/_delta_log"),
            25,
            r#"{"version":20,"size":3,"parts":2}"#,
        );
        for (prefix, after, want) in [
            (&classic, "00000000000000000120", Some(7)), // 120.cp, 120..124.json, hint
            (&classic, "00000000000000000120.json", Some(5)),
            (&classic, "00000000000000000120.checkpoint.parquet", Some(6)),
            (&classic, "00000000000000000124.json", Some(1)),
            (&classic, "00000000000000000200", Some(1)),
            (&classic, "00000000000000000000", None),
            (&parts, "00000000000000000020", None),
        ] {
            let offset = prefix.clone().join(after);
            let got = names(&ours, prefix, &offset).await;
            assert_eq!(got, names(&theirs, prefix, &offset).await, "after {after}");
            if let Some(n) = want {
                assert_eq!(got.len(), n, "after {after}: {got:?}");
            }
            assert_eq!(
                ours.log_entries_after(prefix, &offset).is_some(),
                want.is_some(),
                "{after}"
            );
        }
    }

    /// The shortcut lists exactly what LocalFileSystem lists, in a Delta log folder with a
    /// checkpoint, `_last_checkpoint`, a sub-folder, a temporary upload and an odd name.
    #[tokio::test]
    async fn the_listing_after_an_offset_is_local_file_systems() {
        let d = tempfile::tempdir().unwrap();
        let log = d.path().join("t/_delta_log");
        std::fs::create_dir_all(log.join("_commits")).unwrap();
        for v in 0..30u64 {
            std::fs::write(log.join(format!("{v:020}.json")), vec![b'x'; v as usize]).unwrap();
        }
        std::fs::write(log.join(format!("{:020}.checkpoint.parquet", 20)), b"cp").unwrap();
        std::fs::write(log.join("_last_checkpoint"), b"{}").unwrap();
        std::fs::write(log.join("_commits/00000000000000000031.uuid.json"), b"c").unwrap();
        let ours = LocalStore::new();
        let theirs = LocalFileSystem::new();
        let prefix = Path::from_absolute_path(&log).unwrap();
        for after in [
            "00000000000000000020",
            "00000000000000000020.checkpoint.parquet",
            "00000000000000000029.json",
            "00000000000000000000",
            "zzz",
        ] {
            let offset = prefix.clone().join(after);
            let got = names(&ours, &prefix, &offset).await;
            assert_eq!(got, names(&theirs, &prefix, &offset).await, "after {after}");
            assert!(got.iter().all(|(p, _)| p.as_str() > offset.as_ref()));
        }
        let offset = prefix.clone().join("00000000000000000025");
        let got = names(&ours, &prefix, &offset).await;
        assert_eq!(got.len(), 5 + 1 + 1, "{got:?}"); // 25..29.json, _commits/..., _last_checkpoint
                                                     // A name that needs encoding, and an offset outside the folder: the general way.
        std::fs::write(log.join("a b%.json"), b"odd").unwrap();
        for offset in [
            prefix.clone().join("00000000000000000025"),
            Path::from("elsewhere/x"),
        ] {
            assert_eq!(
                names(&ours, &prefix, &offset).await,
                names(&theirs, &prefix, &offset).await
            );
        }
        // A folder that does not exist lists nothing, as LocalFileSystem's does.
        let none = Path::from_absolute_path(d.path().join("u/_delta_log")).unwrap();
        let offset = none.clone().join("00000000000000000001");
        assert_eq!(names(&ours, &none, &offset).await, vec![]);
        assert_eq!(names(&theirs, &none, &offset).await, vec![]);
    }
}
