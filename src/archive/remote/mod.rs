//! Archives on object storage (`s3://BUCKET/PREFIX`): the bucket holds the archive, and
//! each machine works in a local mirror of it, as git works in a clone.
//!
//! The bucket is the truth. A command first brings the mirror's metadata up to the bucket's
//! (`pull`: the archive log and each table's Delta log), then runs exactly as on a
//! local archive, and a writer publishes what it committed (`push`): data files first,
//! then the Delta commits and the archive log entry, each created put-if-absent
//! (`If-None-Match: *`), the archive log entry last. So the bucket is an ordinary Delta
//! archive at every moment, which Spark, Trino, DuckDB or Dask read with no florarch; a
//! writer cut off midway leaves versions nobody pins, which the next writer restores as on
//! a local archive. Data files are immutable: a reader fetches each one it needs into the
//! mirror once (`fetch`), so a query reads only what it asks for.
//!
//! Writers on different machines are kept apart by the claim of the next version, created
//! put-if-absent in the bucket (`archive::claim`); writers sharing a mirror, by its file
//! lock too.

mod audit;
mod conditional;
mod evict;
mod objects;
mod pull;
mod push;

pub use audit::{Damage, Restored};
pub use conditional::{settle, ConditionalWrites, Probe, SETTLE_VAR};
pub use evict::{evict_mirrors, max_bytes, mirror, parse_size, MirrorUsage, MAX_SIZE_VAR};

use super::{ArchiveError, Result};
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as ObjPath;
use object_store::{ClientOptions, ObjectStore, RetryConfig};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock, RwLock};
use std::time::Duration;
use url::Url;

/// Where mirrors live: `$FLORARCH_CACHE_DIR/mirrors/<scheme>/<endpoint>/<bucket>/<prefix>`
/// (`<endpoint>`: `aws`, or the host and port of `AWS_ENDPOINT_URL`), so that one bucket name
/// on two servers is two mirrors.
pub const CACHE_DIR_VAR: &str = "FLORARCH_CACHE_DIR";

/// An archive's bucket and its mirror on this machine.
#[derive(Debug)]
pub struct Remote {
    url: Url,
    store: Arc<dyn ObjectStore>,
    prefix: ObjPath,
    mirror: PathBuf,
    /// The bucket holds table versions of this process's commit but not yet its entry.
    partial: AtomicBool,
    /// This process has pulled (the first writer's pull after `open` is then not needed).
    pulled: AtomicBool,
    /// The shared lock of the mirror's users, held while this process lives (`evict`).
    users: std::fs::File,
    /// How the server's creates are made (`conditional`): as the marker records, or probed.
    conditional: OnceLock<conditional::ConditionalWrites>,
    /// The remote's I/O runs here, so that the archive layer calls it from sync code (and
    /// from inside the command's own runtime) alike.
    rt: tokio::runtime::Runtime,
}

/// Whether `text` is a URL florarch takes for object storage (`scheme://...`).
pub fn scheme_of(text: &str) -> Option<&str> {
    let (scheme, _) = text.split_once("://")?;
    (!scheme.is_empty()
        && scheme
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '+'))
    .then_some(scheme)
}

fn registry() -> &'static RwLock<Vec<Arc<Remote>>> {
    static REMOTES: OnceLock<RwLock<Vec<Arc<Remote>>>> = OnceLock::new();
    REMOTES.get_or_init(Default::default)
}

impl Remote {
    /// The remote of `url` (one per URL and process), its mirror created.
    pub fn connect(url_text: &str) -> Result<Arc<Remote>> {
        let url = parse(url_text)?;
        if let Some(r) = registry()
            .read()
            .expect("registry")
            .iter()
            .find(|r| r.url == url)
        {
            return Ok(Arc::clone(r));
        }
        let bucket = url.host_str().unwrap_or_default().to_string();
        let prefix = ObjPath::parse(url.path().trim_matches('/')).map_err(|e| {
            ArchiveError::Invalid(format!("{url_text}: not a usable object path: {e}"))
        })?;
        let store = build_s3(&bucket).map_err(|e| remote_err(&url, "connecting", e))?;
        let mirror = mirror_dir(&url)?;
        std::fs::create_dir_all(&mirror).map_err(|e| ArchiveError::io(&mirror, e))?;
        evict::max_bytes()?;
        let users = Self::open_users(&mirror)?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("florarch-remote")
            .enable_all()
            .build()
            .map_err(|e| ArchiveError::io(&mirror, e))?;
        let remote = Arc::new(Remote {
            url,
            store: Arc::new(store),
            prefix,
            mirror,
            partial: AtomicBool::new(false),
            pulled: AtomicBool::new(false),
            users,
            conditional: OnceLock::new(),
            rt,
        });
        registry()
            .write()
            .expect("registry")
            .push(Arc::clone(&remote));
        Ok(remote)
    }

    pub fn url(&self) -> &Url {
        &self.url
    }

    /// The local mirror folder this machine works in.
    pub fn mirror(&self) -> &Path {
        &self.mirror
    }

    /// The object key of `rel` (a `/`-separated path inside the archive).
    pub(crate) fn key(&self, rel: &str) -> ObjPath {
        let mut key = self.prefix.clone();
        for part in rel.split('/').filter(|p| !p.is_empty()) {
            key = key.join(part);
        }
        key
    }

    /// The URL of `rel` in the bucket (what engines reading the bucket are given).
    pub fn uri_of(&self, rel: &str) -> String {
        format!(
            "s3://{}/{}",
            self.url.host_str().unwrap_or_default(),
            self.key(rel)
        )
    }

    /// Runs `fut` on the remote's runtime and waits for it.
    pub(crate) fn run<T: Send + 'static>(
        &self,
        fut: impl Future<Output = T> + Send + 'static,
    ) -> T {
        // A real blocking wait: polling a JoinHandle from inside the command's runtime spins
        // once that task's cooperative budget is spent.
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.rt.spawn(async move {
            let _ = tx.send(fut.await);
        });
        rx.recv().expect("a remote task panicked")
    }

    pub(crate) fn store(&self) -> Arc<dyn ObjectStore> {
        Arc::clone(&self.store)
    }

    /// An error of this remote while `doing`.
    pub(crate) fn err(&self, doing: &str, e: object_store::Error) -> ArchiveError {
        remote_err(&self.url, doing, e)
    }

    /// Whether this process published table versions of a commit whose entry is not in
    /// the bucket (it failed in between): its claim must then stay, for the next writer.
    pub(crate) fn published_partly(&self) -> bool {
        self.partial.load(Ordering::SeqCst)
    }

    /// Whether this process has pulled the mirror already.
    pub(crate) fn has_pulled(&self) -> bool {
        self.pulled.load(Ordering::SeqCst)
    }

    /// The path `local` has inside the mirror (`/`-separated), if it is in it.
    pub(crate) fn rel_of(&self, local: &Path) -> Option<String> {
        let rel = local.strip_prefix(&self.mirror).ok()?;
        let parts: Vec<_> = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy())
            .collect();
        Some(parts.join("/"))
    }

    /// Fetches into the mirror each of `paths` (files of the mirror) it does not hold yet.
    /// Those it holds are marked used (the mirror evicts the least recently used).
    pub fn fetch(&self, paths: &[PathBuf]) -> Result<()> {
        let (held, missing): (Vec<&PathBuf>, Vec<&PathBuf>) =
            paths.iter().partition(|p| p.exists());
        evict::touch(&held.iter().map(|p| p.as_path()).collect::<Vec<_>>());
        let missing: Vec<(PathBuf, ObjPath)> = missing
            .into_iter()
            .filter_map(|p| Some((p.clone(), self.key(&self.rel_of(p)?))))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let _span = tracing::debug_span!("fetch", files = missing.len()).entered();
        self.download_many(missing)
    }

    /// Downloads objects into files of the mirror, 8 at a time.
    pub(crate) fn download_many(&self, files: Vec<(PathBuf, ObjPath)>) -> Result<()> {
        let tmp = self.mirror.join(evict::TMP);
        let jobs = files
            .into_iter()
            .map(|(path, key)| (format!("fetching {key}"), (path, key)))
            .collect();
        self.transfer_all(jobs, 8, move |store, (path, key)| {
            let tmp = tmp.clone();
            async move { download(&*store, &key, &path, &tmp).await }
        })
    }

    /// Runs `op` on each job (labelled with what it does, for its error), `width` at a time,
    /// on the remote's runtime; the first failure is the error.
    pub(crate) fn transfer_all<J, F, Fut>(
        &self,
        jobs: Vec<(String, J)>,
        width: usize,
        op: F,
    ) -> Result<()>
    where
        J: Send + 'static,
        F: Fn(Arc<dyn ObjectStore>, J) -> Fut + Send + Sync + 'static,
        Fut: Future<Output = std::result::Result<(), Fetch>> + Send + 'static,
    {
        if jobs.is_empty() {
            return Ok(());
        }
        let store = self.store();
        let results = self.run(async move {
            use futures::StreamExt;
            futures::stream::iter(jobs)
                .map(|(doing, job)| {
                    let done = op(Arc::clone(&store), job);
                    async move { (done.await, doing) }
                })
                .buffer_unordered(width)
                .collect::<Vec<_>>()
                .await
        });
        for (r, doing) in results {
            r.map_err(|e| self.transfer_err(&doing, e))?;
        }
        Ok(())
    }

    /// A failed transfer as an archive error: the store's, or the local file's.
    pub(crate) fn transfer_err(&self, doing: &str, e: Fetch) -> ArchiveError {
        match e {
            Fetch::Store(e) => self.err(doing, e),
            Fetch::Local(path, e) => ArchiveError::io(&path, e),
        }
    }
}

/// Fetches into their mirror the files of `paths` that belong to an archive on object
/// storage and are not there yet; nothing for a local archive's files.
pub fn fetch_missing(paths: &[PathBuf]) -> Result<()> {
    let remotes = registry().read().expect("registry").clone();
    if remotes.is_empty() {
        return Ok(());
    }
    for r in remotes {
        let mine: Vec<PathBuf> = paths
            .iter()
            .filter(|p| p.starts_with(&r.mirror))
            .cloned()
            .collect();
        r.fetch(&mine)?;
    }
    Ok(())
}

/// As [`fetch_missing`] for one file; whether it was fetched (false: not a mirror's file).
pub(crate) fn fetch_one(path: &Path) -> Result<bool> {
    let remotes = registry().read().expect("registry").clone();
    match remotes.iter().find(|r| path.starts_with(&r.mirror)) {
        Some(r) => r.fetch(&[path.to_path_buf()]).map(|_| true),
        None => Ok(false),
    }
}

/// Why a transfer between the bucket and the mirror failed.
pub(crate) enum Fetch {
    Store(object_store::Error),
    Local(PathBuf, std::io::Error),
}

/// Streams object `key` into `path`, through a temporary file in `tmp` renamed into place, so
/// a file of the mirror is whole or absent.
pub(crate) async fn download(
    store: &dyn ObjectStore,
    key: &ObjPath,
    path: &Path,
    tmp: &Path,
) -> std::result::Result<(), Fetch> {
    use futures::StreamExt;
    use std::io::Write;
    let local = |p: &Path| {
        let p = p.to_path_buf();
        move |e| Fetch::Local(p, e)
    };
    let result = store
        .get_opts(key, Default::default())
        .await
        .map_err(Fetch::Store)?;
    std::fs::create_dir_all(tmp).map_err(local(tmp))?;
    let part = tmp.join(format!("fetch-{}", uuid::Uuid::new_v4()));
    let written = async {
        let mut file = std::fs::File::create(&part).map_err(local(&part))?;
        let mut stream = result.into_stream();
        while let Some(chunk) = stream.next().await {
            file.write_all(&chunk.map_err(Fetch::Store)?)
                .map_err(local(&part))?;
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(local(dir))?;
        }
        std::fs::rename(&part, path).map_err(local(path))
    }
    .await;
    if written.is_err() {
        let _ = std::fs::remove_file(&part);
    }
    written
}

fn parse(text: &str) -> Result<Url> {
    let url = Url::parse(text.trim_end_matches('/'))
        .map_err(|e| ArchiveError::Invalid(format!("{text}: not a URL: {e}")))?;
    if url.scheme() != "s3" {
        return Err(ArchiveError::Invalid(format!(
            "{text}: archives on {}:// are not supported; give a local folder or s3://BUCKET/PREFIX",
            url.scheme()
        )));
    }
    if url.host_str().unwrap_or_default().is_empty() {
        return Err(ArchiveError::Invalid(format!(
            "{text}: no bucket; give s3://BUCKET/PREFIX"
        )));
    }
    if url.query().is_some() || url.fragment().is_some() || text.contains('=') {
        return Err(ArchiveError::Invalid(format!(
            "{text}: an archive URL is s3://BUCKET/PREFIX, without '=', '?' or '#'"
        )));
    }
    Ok(url)
}

/// How long a request may take before the command gives up on the endpoint: connect 5 s,
/// a request 120 s, retried 3 times within 20 s (object_store's default waits 3 minutes).
fn build_s3(bucket: &str) -> object_store::Result<impl ObjectStore> {
    let client = ClientOptions::new()
        .with_connect_timeout(Duration::from_secs(5))
        .with_timeout(Duration::from_secs(120));
    let retry = RetryConfig {
        max_retries: 3,
        retry_timeout: Duration::from_secs(20),
        ..Default::default()
    };
    let mut builder = AmazonS3Builder::new()
        .with_client_options(client)
        .with_retry(retry)
        .with_region("us-east-1");
    // The standard variables (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION,
    // AWS_ENDPOINT_URL, AWS_ALLOW_HTTP, ...), as `AmazonS3Builder::from_env` reads them,
    // applied over the timeouts above.
    for (key, value) in std::env::vars() {
        if key.starts_with("AWS_") {
            if let Ok(k) = key.to_ascii_lowercase().parse() {
                builder = builder.with_config(k, value);
            }
        }
    }
    builder.with_bucket_name(bucket).build()
}

fn mirror_dir(url: &Url) -> Result<PathBuf> {
    let base = match std::env::var_os(CACHE_DIR_VAR) {
        Some(d) => PathBuf::from(d),
        None => match std::env::var_os("XDG_CACHE_HOME") {
            Some(d) => PathBuf::from(d).join("florarch"),
            None => PathBuf::from(std::env::var_os("HOME").unwrap_or_else(|| ".".into()))
                .join(".cache/florarch"),
        },
    };
    let mut dir = crate::util::normalize_path(&base)
        .join("mirrors")
        .join(url.scheme())
        .join(endpoint_in_env())
        .join(url.host_str().unwrap_or_default());
    for part in url
        .path()
        .split('/')
        .filter(|p| !p.is_empty() && *p != "..")
    {
        dir = dir.join(part);
    }
    Ok(dir)
}

/// [`endpoint_key`] of the endpoint the environment names (`AWS_ENDPOINT_URL`).
fn endpoint_in_env() -> String {
    endpoint_key(
        std::env::var("AWS_ENDPOINT_URL")
            .or_else(|_| std::env::var("AWS_ENDPOINT"))
            .ok()
            .as_deref(),
    )
}

/// The endpoint's part of a mirror's path: `aws` without an endpoint URL, else its host and
/// port (`127.0.0.1_9000`), other characters than letters, digits, `.` and `-` made `_`.
fn endpoint_key(endpoint: Option<&str>) -> String {
    let Some(text) = endpoint.filter(|e| !e.trim().is_empty()) else {
        return "aws".into();
    };
    let authority = match Url::parse(text.trim()) {
        Ok(u) => match (u.host_str(), u.port_or_known_default()) {
            (Some(h), Some(p)) => format!("{h}_{p}"),
            (Some(h), None) => h.to_string(),
            _ => text.to_string(),
        },
        Err(_) => text.to_string(),
    };
    authority
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// An object-store error as the user needs to read it: what was being done, where, and what
/// to check.
fn remote_err(url: &Url, doing: &str, e: object_store::Error) -> ArchiveError {
    let text = e.to_string();
    let hint = remote_hint(&e, &text);
    ArchiveError::Remote {
        url: url.to_string(),
        message: format!("{doing}: {hint} ({text})"),
    }
}

/// What to check, read from the error's kind and, where object_store folds a status into a
/// generic error (listing), from the status text. Never from a bare number: a port (40317)
/// or a timing (403.5 ms) in the message is not a status.
fn remote_hint(e: &object_store::Error, text: &str) -> &'static str {
    // Every retried request's message holds "retry_timeout: 20s", which is not a timeout.
    let lower = text.to_ascii_lowercase().replace("retry_timeout", "");
    let status = |code: &str| lower.contains(&format!("status code: {code}"));
    // A missing bucket before a missing object: Garage answers a put into a bucket that does
    // not exist with 404 NoSuchBucket, which object_store reports as NotFound.
    if lower.contains("nosuchbucket") || lower.contains("bucket does not exist") {
        "the bucket does not exist: create it, or correct the URL"
    } else if matches!(e, object_store::Error::NotFound { .. }) {
        "the bucket has no such object: it was removed behind florarch's back (`florarch verify` names what is missing; `florarch repair` on a machine whose mirror holds it puts it back)"
    } else if lower.contains("169.254.169.254") && std::env::var_os("AWS_ACCESS_KEY_ID").is_none() {
        "no credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (instance credentials were not found either)"
    } else if matches!(
        e,
        object_store::Error::PermissionDenied { .. } | object_store::Error::Unauthenticated { .. }
    ) || status("403")
        || status("401")
        || lower.contains("accessdenied")
        || lower.contains("signaturedoesnotmatch")
        || lower.contains("invalidaccesskeyid")
        || lower.contains("credential")
    {
        "access was refused: check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"
    } else if lower.contains("connect")
        || lower.contains("timed out")
        || lower.contains("timeout")
        || lower.contains("dns")
        || lower.contains("error sending request")
    {
        "the endpoint cannot be reached: check AWS_ENDPOINT_URL and the network"
    } else {
        "the object store refused the request"
    }
}

#[cfg(test)]
mod tests {
    use super::{endpoint_key, remote_hint};

    #[test]
    fn one_bucket_name_on_two_servers_is_two_mirrors() {
        assert_eq!(endpoint_key(None), "aws");
        assert_eq!(endpoint_key(Some("")), "aws");
        assert_eq!(
            endpoint_key(Some("http://127.0.0.1:9000")),
            "127.0.0.1_9000"
        );
        assert_eq!(
            endpoint_key(Some("http://127.0.0.1:9001/")),
            "127.0.0.1_9001"
        );
        assert_eq!(
            endpoint_key(Some("https://s3.lab.example")),
            "s3.lab.example_443"
        );
        // Nothing of a path or of credentials in the URL reaches the folder name as `/`.
        assert!(!endpoint_key(Some("http://u:p@h:1/../x")).contains('/'));
    }

    fn generic(text: &str) -> object_store::Error {
        object_store::Error::Generic {
            store: "S3",
            source: text.into(),
        }
    }

    fn hint(text: &str) -> &'static str {
        remote_hint(&generic(text), text)
    }

    #[test]
    fn a_port_or_a_timing_that_holds_403_is_not_a_refusal() {
        // Both from CI: a killed endpoint on port 40317, and one that answered in 403.5 ms.
        for text in [
            "Error performing GET http://127.0.0.1:40317/lab/x/florarch-archive.json in 413.96ms, after 3 retries, max_retries: 3, retry_timeout: 20s  - HTTP error: error sending request",
            "Error performing PUT http://127.0.0.1:42177/lab/k/_archive_log/2.json in 403.504024ms, after 3 retries, max_retries: 3, retry_timeout: 20s  - HTTP error: error sending request",
        ] {
            assert!(hint(text).starts_with("the endpoint cannot be reached"), "{text}");
        }
    }

    #[test]
    fn a_status_is_read_from_its_status_text_and_retries_are_not_a_timeout() {
        let forbidden = "Error performing GET http://h:9000/b?list-type=2 in 2ms - Server returned non-2xx status code: 403 Forbidden: <Code>AccessDenied</Code>";
        assert!(hint(forbidden).starts_with("access was refused"));
        let busy = "Error performing PUT http://h:9000/b/k in 9ms, after 3 retries, max_retries: 3, retry_timeout: 20s  - Server returned non-2xx status code: 503 Service Unavailable: ";
        assert_eq!(hint(busy), "the object store refused the request");
        let denied = object_store::Error::PermissionDenied {
            path: "k".into(),
            source: "no".into(),
        };
        assert!(remote_hint(&denied, "no").starts_with("access was refused"));
    }

    #[test]
    fn a_put_into_a_bucket_that_does_not_exist_says_so() {
        // Garage 2.5.0's answer, which object_store reports as NotFound.
        let text = "Object at location x/k not found: Error performing PUT http://127.0.0.1:38405/no-such-bucket/x/k in 2.26ms - Server returned non-2xx status code: 404 Not Found: <Error><Code>NoSuchBucket</Code><Message>Bucket not found: no-such-bucket</Message></Error>";
        let missing = object_store::Error::NotFound {
            path: "x/k".into(),
            source: text.into(),
        };
        assert!(remote_hint(&missing, text).starts_with("the bucket does not exist"));
        let gone = object_store::Error::NotFound {
            path: "x/k".into(),
            source: "404 Not Found: <Code>NoSuchKey</Code>".into(),
        };
        assert!(remote_hint(&gone, "404 Not Found: <Code>NoSuchKey</Code>")
            .starts_with("the bucket has no such object"));
    }
}
