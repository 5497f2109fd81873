//! Single requests to the bucket: read, create put-if-absent, overwrite, list, remove, hash.

use super::Remote;
use crate::archive::{ArchiveError, Result};
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};
use std::sync::Arc;

impl Remote {
    /// The bytes of `rel` in the bucket, or None when it has no such object.
    pub(crate) fn get_bytes(&self, rel: &str) -> Result<Option<Vec<u8>>> {
        Ok(self.get_many(&[rel.to_string()])?.pop().flatten())
    }

    /// Creates `rel` holding `bytes` unless it exists (false then).
    ///
    /// object_store sends a put again after a 5xx answer, and a server may have stored the
    /// object before it failed to answer (or the answer was lost): the second request then
    /// finds the object of the first. An object that exists already is therefore read back,
    /// and one holding exactly `bytes` is this put's own: no two writers put the same bytes
    /// (a claim names its token, an entry its run, a Delta commit its time and files).
    /// Where the server's creates are not atomic, florarch makes the create itself, with a
    /// check and a settle (`conditional`).
    pub(crate) fn put_if_absent(&self, rel: &str, bytes: Vec<u8>) -> Result<bool> {
        let payload = bytes::Bytes::from(bytes);
        if self.conditional_writes()? != super::ConditionalWrites::Atomic {
            return self.create_settled(rel, payload);
        }
        let (store, key) = (self.store(), self.key(rel));
        let sent = payload.clone();
        let made = self.run(async move { super::conditional::create(&*store, &key, sent).await });
        match made {
            Ok(true) => Ok(true),
            Ok(false) => {
                let own = self.get_bytes(rel)?.is_some_and(|b| b == payload);
                if own {
                    tracing::warn!(
                        "{}: {rel} was stored by this writer's request whose answer was lost (sent again, it found its own object)",
                        self.url
                    );
                }
                Ok(own)
            }
            Err(e) => Err(self.err(&format!("creating {rel}"), e)),
        }
    }

    pub(super) fn read_local(&self, rel: &str) -> Result<Vec<u8>> {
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
        self.exists_remote(&format!("_archive_log/{version:020}.json"))
    }

    pub(super) fn exists_remote(&self, rel: &str) -> Result<bool> {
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
    /// The bytes of each of `rels` in the bucket (None: no such object), asked for at once.
    pub(crate) fn get_many(&self, rels: &[String]) -> Result<Vec<Option<Vec<u8>>>> {
        let store = self.store();
        let keys: Vec<_> = rels.iter().map(|r| self.key(r)).collect();
        let got = self.run(async move {
            use futures::StreamExt;
            futures::stream::iter(keys)
                .map(|key| {
                    let store = Arc::clone(&store);
                    async move {
                        match store.get_opts(&key, Default::default()).await {
                            Ok(r) => r.bytes().await.map(|b| Some(b.to_vec())),
                            Err(object_store::Error::NotFound { .. }) => Ok(None),
                            Err(e) => Err(e),
                        }
                    }
                })
                .buffered(8)
                .collect::<Vec<_>>()
                .await
        });
        rels.iter()
            .zip(got)
            .map(|(rel, r)| r.map_err(|e| self.err(&format!("reading {rel}"), e)))
            .collect()
    }

    /// Writes `bytes` as the mirror's file `rel`, whole or not at all.
    pub(crate) fn write_mirrored(&self, rel: &str, bytes: &[u8]) -> Result<()> {
        let path = self.mirror.join(rel);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| ArchiveError::io(dir, e))?;
        }
        crate::util::write_atomic(&path, bytes).map_err(|e| ArchiveError::io(&path, e))
    }

    /// The bytes of `rel` in the bucket, if it has the object, written into the mirror.
    pub(crate) fn fetch_small(&self, rel: &str) -> Result<Option<Vec<u8>>> {
        let Some(bytes) = self.get_bytes(rel)? else {
            return Ok(None);
        };
        self.write_mirrored(rel, &bytes)?;
        Ok(Some(bytes))
    }
}
