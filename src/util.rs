//! Small helpers shared by the layers: hashing files and clock reading.

use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::Path;

/// SHA-256 of a file's bytes (lowercase hex) and its length, streamed in 1 MiB blocks.
pub fn sha256_file(path: &Path) -> std::io::Result<(String, u64)> {
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    // Reads of up to 1 MiB, no larger than the file: a frame of 100 kB costs no 1 MiB buffer.
    let len = file.metadata().map_or(1 << 20, |m| m.len());
    let mut buf = vec![0u8; len.clamp(4096, 1 << 20) as usize];
    let mut total = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        total += n as u64;
    }
    Ok((hex::encode(hasher.finalize()), total))
}

/// An absolute path with `.` and `..` resolved lexically (no symlinks followed), so one file
/// has one name however it was reached (`pipelines/../fixtures/x` is `fixtures/x`).
pub fn normalize_path(p: &Path) -> std::path::PathBuf {
    use std::path::Component;
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let mut out = std::path::PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

/// Returns memory freed by finished threads to the system. glibc keeps freed memory in
/// per-thread arenas; between the phases of a large read (different threads, large
/// buffers) that would add up to the peak.
pub fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free memory; it has no preconditions.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Lets freed blocks of up to 32 MiB be reused instead of returned to the system at once.
/// glibc otherwise maps each large buffer afresh (a run of sorted points, a column chunk) and
/// unmaps it when freed, so every run faults and zeroes its pages again: 400 k page faults and
/// a quarter of the system time of a 20 M-point ingest. [`release_free_memory`] still returns
/// what is free between phases.
pub fn reuse_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only tunes the allocator; called before other threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 64 << 20);
    }
}

/// A Parquet reader of `file` whose columns are read as `retype` says (None: as Arrow would):
/// a schema hint that keeps what the file stores, such as a dictionary of strings or a
/// decimal's INT64, instead of widening it for every row.
pub fn parquet_reader_as(
    file: std::fs::File,
    retype: impl Fn(&arrow::datatypes::Field) -> Option<arrow::datatypes::DataType>,
) -> parquet::errors::Result<
    parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder<std::fs::File>,
> {
    use parquet::arrow::arrow_reader::{
        ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
    };
    let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())?;
    let fields: Vec<arrow::datatypes::Field> = meta
        .schema()
        .fields()
        .iter()
        .map(|f| match retype(f) {
            Some(t) => f.as_ref().clone().with_data_type(t),
            None => f.as_ref().clone(),
        })
        .collect();
    let meta = if fields
        .iter()
        .zip(meta.schema().fields())
        .all(|(a, b)| a == b.as_ref())
    {
        meta
    } else {
        let hinted =
            arrow::datatypes::Schema::new_with_metadata(fields, meta.schema().metadata().clone());
        ArrowReaderMetadata::try_new(
            meta.metadata().clone(),
            ArrowReaderOptions::new().with_schema(std::sync::Arc::new(hinted)),
        )?
    };
    Ok(ParquetRecordBatchReaderBuilder::new_with_metadata(
        file, meta,
    ))
}

/// Now as UTC nanoseconds since the Unix epoch.
pub fn now_ns() -> i64 {
    chrono::Utc::now().timestamp_nanos_opt().unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    #[test]
    fn parallel_sort_by_cached_key_equals_the_standard_stable_sort() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        // Many equal keys, so that stability shows; long enough to go parallel.
        let items: Vec<(u32, u32)> = (0..300_000)
            .map(|i| (rng.random_range(0..1000), i))
            .collect();
        let mut expected = items.clone();
        expected.sort_by_cached_key(|x| x.0);
        for threads in [1, 2, 3] {
            let mut got = items.clone();
            let calls = std::sync::atomic::AtomicUsize::new(0);
            super::in_pool(threads, || {
                super::par_sort_by_cached_key(
                    &mut got,
                    || (),
                    |_, x| {
                        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        x.0
                    },
                )
            });
            assert_eq!(got, expected, "{threads} threads");
            assert_eq!(calls.into_inner(), items.len(), "one key an item");
        }
    }

    use super::*;

    #[test]
    fn paths_are_normalised_lexically() {
        assert_eq!(
            normalize_path(Path::new("/a/b/../c/./d")),
            Path::new("/a/c/d")
        );
        assert!(normalize_path(Path::new("x/../y")).is_absolute());
    }

    #[test]
    fn sha256_of_known_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        let (h, n) = sha256_file(&p).unwrap();
        assert_eq!(n, 3);
        // FIPS 180-2 test vector.
        assert_eq!(
            h,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}

pub use florarch_models::pool::{cores, parallel, parallel_chunks_mut};

/// `f` on a rayon pool of `threads` workers: the rayon sorts and kiddo tree builds within it
/// ([`par_sort_by_cached_key`]) take that many threads, as [`parallel`] does. On the global
/// pool (as many workers as cores) if a pool cannot be made.
pub fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
    {
        Ok(pool) => pool.install(f),
        Err(e) => {
            tracing::warn!("a pool of {threads} threads: {e}; on the global pool");
            f()
        }
    }
}

/// Sorts `items` as the standard `sort_by_cached_key` does (stable, `key` called once an
/// item), on the current rayon pool: keys a range of items at a time, each range with the
/// state `init` gives (a curve's keys reuse the last point's levels), then the (key, index)
/// pairs sorted.
pub fn par_sort_by_cached_key<T: Send + Sync, K: Ord + Send, S>(
    items: &mut [T],
    init: impl Fn() -> S + Sync,
    key: impl Fn(&mut S, &T) -> K + Sync,
) {
    use rayon::prelude::*;
    // Below this, one thread sorts faster than a pool shares out.
    const CHUNK: usize = 1 << 16;
    if items.len() <= CHUNK || rayon::current_num_threads() < 2 {
        let mut state = init();
        items.sort_by_cached_key(|x| key(&mut state, x));
        return;
    }
    // Indexed, so collected straight into one vector; a state per split of the range.
    let mut order: Vec<(K, usize)> = items
        .par_iter()
        .enumerate()
        .with_min_len(CHUNK)
        .map_init(&init, |state, (i, x)| (key(state, x), i))
        .collect();
    // Unique pairs: any sort of them is stable in the items.
    order.par_sort_unstable();
    // Each item to its place, following the cycles (as the standard library does).
    for i in 0..order.len() {
        let mut from = order[i].1;
        while from < i {
            from = order[from].1;
        }
        order[i].1 = from;
        items.swap(i, from);
    }
}

/// A name that cannot be a partition value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("'{0}' must be a non-empty name without / \\ or =")]
pub struct PartitionNameError(pub String);

/// A name that becomes a partition value (site, sequence, plant): non-empty, without path or
/// partition separators.
pub fn check_partition_name(name: &str) -> Result<(), PartitionNameError> {
    if name.trim().is_empty() || name.contains(['/', '\\', '=']) {
        return Err(PartitionNameError(name.into()));
    }
    Ok(())
}

/// Writes `bytes` to `path` whole or not at all: a temporary file beside it, renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map_or("file".into(), |n| n.to_string_lossy());
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", uuid::Uuid::new_v4()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// Copies `from` to `to` whole or not at all (a temporary file beside `to`, synced, renamed),
/// keeping its modification time: a move to another file system.
pub fn copy_durably(from: &Path, to: &Path) -> std::io::Result<()> {
    let name = to
        .file_name()
        .map_or("file".into(), |n| n.to_string_lossy());
    let tmp = to.with_file_name(format!(".{name}.{}.tmp", uuid::Uuid::new_v4()));
    let copied = (|| {
        std::fs::copy(from, &tmp)?;
        let file = std::fs::OpenOptions::new().write(true).open(&tmp)?;
        file.set_modified(std::fs::metadata(from)?.modified()?)?;
        file.sync_all()?;
        std::fs::rename(&tmp, to)
    })();
    if copied.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    copied
}
