//! Image sequences: the contract of their readers ([`FrameReader`]), and the driver's part
//! for them — a folder's frames in frame order, each frame a source of its own, hashed and
//! skipped when archived; companion files (force log, baseline) recorded with the first new
//! frames; rejected frames quarantined with their number.

use super::report::{SourceReport, SourceStatus};
use super::sources::{self, Checks};
use super::{quarantine, IngestError, PriorQuery, Rejected, SourceContext};
use crate::archive::{self, SourceRecord, Txn};
use arrow::array::RecordBatch;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a sequence folder or one of its frames cannot be used (the driver adds the file and
/// frame number).
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("cannot read: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a readable image: {0}")]
    NotAnImage(String),
    #[error("truncated JPEG: no end-of-image marker after its last scan ({bytes} bytes)")]
    TruncatedJpeg { bytes: usize },
    #[error("the frame is {}x{} px, {of} {}x{} px", got.0, got.1, want.0, want.1)]
    Size {
        got: (u32, u32),
        want: (u32, u32),
        /// What it is compared with: the sequence's frames, the baseline.
        of: &'static str,
    },
    #[error("{} and {} both have frame number {frame}", first.display(), second.display())]
    SameNumber {
        first: PathBuf,
        second: PathBuf,
        frame: i32,
    },
    #[error("{}: no frame images (jpg, png)", .0.display())]
    NoFrames(PathBuf),
    #[error("{}: {source}", dir.display())]
    Folder {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The frame's rows do not fit their table (a bug of the reader, named with the frame).
    #[error("{0}")]
    Rows(#[from] crate::archive::ArchiveError),
}

/// A frame file of the folder.
#[derive(Debug, Clone)]
pub struct FrameFile {
    pub frame: i32,
    pub path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
}

/// A file a sequence's frames are read with (the force log, the baseline), hashed: recorded
/// as a source of its own when new frames are ingested with it.
#[derive(Debug, Clone)]
pub struct Companion {
    pub path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
    pub format: String,
    pub kind: String,
}

impl Companion {
    /// Hashes `path` (an error names it).
    pub fn hash(path: &Path, format: &str, kind: &str) -> Result<Companion, IngestError> {
        let (sha256, bytes) = crate::util::sha256_file(path)
            .map_err(|e| IngestError::new(path, "file", e.to_string()))?;
        Ok(Companion {
            path: path.to_path_buf(),
            sha256,
            bytes,
            format: format.into(),
            kind: kind.into(),
        })
    }
}

/// The rows of one frame, for the tables its reader writes.
#[derive(Debug, Default)]
pub struct FrameRows {
    pub batches: Vec<(&'static str, RecordBatch)>,
    /// What was found, for the `sources` row (`image 1280x720`, ...).
    pub format: String,
}

/// A reader of image sequences. It knows its images and nothing about storage: the driver
/// hands it the new frames (and the archived rows it asked for, to resume), it gives back
/// each frame's rows or the reason the frame is unusable.
pub trait FrameReader: Sync {
    /// The kind recorded in `sources` (markers, stems).
    fn kind(&self) -> &'static str;
    /// The data table named in quarantine rows of rejected frames.
    fn table(&self) -> &'static str;
    /// Files read with the frames, recorded as sources with the first new frames.
    fn companions(&self) -> &[Companion];
    /// Worker threads for hashing and decoding (None: the machine's cores).
    fn threads(&self) -> Option<usize> {
        None
    }
    /// The archived rows to resume from, given the first new frame.
    fn resume(&self, _first_new: i32) -> Option<PriorQuery> {
        None
    }
    /// Reads the new frames, in frame order (decoding on up to `threads` threads); one
    /// result per frame.
    fn read_frames(
        &self,
        frames: &[FrameFile],
        resume: Option<polars::prelude::DataFrame>,
        threads: usize,
    ) -> Vec<Result<FrameRows, FrameError>>;
}

/// What a sequence folder holds: its frames, numbered by the number in their file names, and
/// the images that are not frames.
#[derive(Debug, Default)]
pub struct FrameFiles {
    pub frames: Vec<(i32, PathBuf)>,
    /// Images without a number in their name among numbered frames.
    pub not_frames: Vec<PathBuf>,
}

/// The frame files of `dir` but `exclude` (a baseline, say). A frame's number is the number
/// its name ends with (`frame_012.png` is frame 12); only when no image of the folder has one
/// are frames numbered by their position in name order. Two files with one number are an
/// error.
pub fn frame_files(dir: &Path, exclude: &[PathBuf]) -> Result<FrameFiles, FrameError> {
    let excluded: Vec<PathBuf> = exclude
        .iter()
        .map(|p| crate::util::normalize_path(p))
        .collect();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| FrameError::Folder {
            dir: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png")
                })
                && !excluded.contains(&crate::util::normalize_path(p))
        })
        .collect();
    files.sort();
    let numbers: Vec<Option<i32>> = files.iter().map(|p| frame_number(p)).collect();
    let mut out = FrameFiles::default();
    if numbers.iter().all(Option::is_none) {
        out.frames = files
            .into_iter()
            .enumerate()
            .map(|(i, p)| (i as i32, p))
            .collect();
    } else {
        for (p, n) in files.into_iter().zip(numbers) {
            match n {
                Some(n) => out.frames.push((n, p)),
                None => out.not_frames.push(p),
            }
        }
    }
    out.frames
        .sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    if let Some(w) = out.frames.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(FrameError::SameNumber {
            first: w[0].1.clone(),
            second: w[1].1.clone(),
            frame: w[0].0,
        });
    }
    Ok(out)
}

/// The number a file's stem ends with (`frame_012` → 12), if any.
fn frame_number(p: &Path) -> Option<i32> {
    let stem = p.file_stem()?.to_str()?;
    let digits: Vec<char> = stem
        .chars()
        .rev()
        .skip_while(|c| !c.is_ascii_digit())
        .take_while(|c| c.is_ascii_digit())
        .collect();
    digits.into_iter().rev().collect::<String>().parse().ok()
}

/// Runs `f` over `items` on `threads` threads, results in item order.
pub fn parallel<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    crate::util::parallel(items.len(), threads, |i| f(&items[i]))
}

/// Decodes an image file, telling an unreadable or truncated one.
pub fn load_rgb(path: &Path) -> Result<image::RgbImage, FrameError> {
    let bytes = std::fs::read(path)?;
    check_jpeg_end(&bytes)?;
    Ok(image::load_from_memory(&bytes)
        .map_err(|e| FrameError::NotAnImage(e.to_string()))?
        .to_rgb8())
}

/// A JPEG must end its last scan with an end-of-image marker: the decoder fills a truncated
/// scan with grey without an error, which would pass for a frame with fewer markers.
fn check_jpeg_end(bytes: &[u8]) -> Result<(), FrameError> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Ok(());
    }
    let last = |m: u8| bytes.windows(2).rposition(|w| w == [0xFF, m]);
    match (last(0xDA), last(0xD9)) {
        (Some(sos), Some(eoi)) if eoi > sos => Ok(()),
        _ => Err(FrameError::TruncatedJpeg { bytes: bytes.len() }),
    }
}

fn record(path: &Path, sha256: &str, bytes: u64, format: &str, kind: &str) -> SourceRecord {
    let mtime_ns = std::fs::metadata(path)
        .ok()
        .and_then(|m| sources::mtime_ns(&m));
    let shown = crate::util::normalize_path(path).display().to_string();
    SourceRecord::ingesting(sha256, shown, bytes, mtime_ns, format, kind)
}

/// Ingests the new frames of the sequence folder `dir` into the transaction: frames already
/// archived are skipped (and tracking resumes from them), frames younger than the settle time
/// are left for the next run, every other frame is a source accepted with its rows or
/// rejected with a quarantine row naming its number.
pub async fn ingest_sequence(
    txn: &mut Txn<'_>,
    dir: &Path,
    reader: &dyn FrameReader,
    source: Option<&str>,
    checks: Checks,
) -> archive::Result<Vec<SourceReport>> {
    let start = Instant::now();
    let table = reader.table();
    let shown_dir = crate::util::normalize_path(dir);
    let mut reports = Vec::new();
    // Companions in the folder (a baseline) are neither frames nor counted among them.
    let companions: Vec<PathBuf> = reader.companions().iter().map(|c| c.path.clone()).collect();
    let listing = frame_files(dir, &companions).and_then(|l| {
        if l.frames.is_empty() {
            Err(FrameError::NoFrames(dir.to_path_buf()))
        } else {
            Ok(l)
        }
    });
    let listing = match listing {
        Ok(l) => l,
        Err(e) => {
            let mut r = SourceReport::new(source, &shown_dir, table);
            r.error = Some(e.to_string());
            return Ok(vec![r]);
        }
    };
    for p in &listing.not_frames {
        let mut r = SourceReport::new(source, &crate::util::normalize_path(p), table);
        r.status = SourceStatus::Ignored;
        r.error = Some("not a frame: no frame number in its name".into());
        reports.push(r);
    }
    let threads = reader.threads().unwrap_or_else(crate::util::cores).max(1);
    let mut files = Vec::new();
    for (frame, path) in listing.frames {
        // In a pipeline run: frames with the path, size and mtime of archived ones are not
        // even hashed, and frames still being written are left for the next run.
        if let Some(settle) = checks.settle_seconds {
            let shown = crate::util::normalize_path(&path);
            let mut r = SourceReport::new(source, &shown, table);
            if sources::skip_by_stat(txn, &mut r, None, settle).await? {
                reports.push(r);
                continue;
            }
        }
        files.push((frame, path));
    }

    // Hash every frame first (a cheap pass): frames already archived are skipped, not decoded.
    let hashed = parallel(&files, threads, |(_, p)| crate::util::sha256_file(p));
    let mut new = Vec::new();
    for ((frame, path), h) in files.iter().zip(hashed) {
        let mut report = SourceReport::new(source, &crate::util::normalize_path(path), table);
        match h {
            Err(e) => {
                report.error = Some(format!(
                    "{}: frame {frame}: cannot read: {e}",
                    path.display()
                ));
                reports.push(report);
            }
            Ok((sha256, bytes)) => match txn.known_source(&sha256).await? {
                Some(k) => {
                    let meta = std::fs::metadata(path).ok();
                    let copy = SourceRecord::ingesting(
                        &sha256,
                        report.path.clone(),
                        bytes,
                        meta.as_ref().and_then(sources::mtime_ns),
                        "copy",
                        reader.kind(),
                    );
                    txn.note_copy(copy).await?;
                    report.skipped(&k, "");
                    reports.push(report);
                }
                None => new.push(FrameFile {
                    frame: *frame,
                    path: path.clone(),
                    sha256,
                    bytes,
                }),
            },
        }
    }
    if new.is_empty() {
        return Ok(reports);
    }
    for c in reader.companions() {
        if txn.known_source(&c.sha256).await?.is_none() {
            let rec = record(&c.path, &c.sha256, c.bytes, &c.format, &c.kind);
            txn.accept(txn.stage(), rec).await?;
            let mut r = SourceReport::new(source, &crate::util::normalize_path(&c.path), table);
            r.sha256 = Some(c.sha256.clone());
            r.status = SourceStatus::Ingested;
            r.format = Some(format!("{} (read with the frames)", c.format));
            reports.push(r);
        }
    }
    let resume = match reader.resume(new[0].frame) {
        Some(q) => sources::prior_rows(txn, q).await?,
        None => None,
    };
    let results = reader.read_frames(&new, resume, threads);
    for (f, result) in new.iter().zip(results) {
        let mut report = SourceReport::new(source, &crate::util::normalize_path(&f.path), table);
        report.sha256 = Some(f.sha256.clone());
        let mut rec = record(&f.path, &f.sha256, f.bytes, "image", reader.kind());
        match result {
            Ok(rows) => {
                let mut stage = txn.stage();
                for (table, batch) in rows.batches {
                    txn.write(&mut stage, table, batch).await?;
                }
                rec.format = rows.format;
                sources::accept(txn, stage, rec, &mut report).await?;
            }
            Err(reason) => {
                reject_frame(txn, f, rec, table, &reason.to_string(), &mut report).await?
            }
        }
        report.seconds = start.elapsed().as_secs_f64() / new.len() as f64;
        reports.push(report);
    }
    Ok(reports)
}

/// Records frame `f` as rejected for `reason`, with a quarantine row naming it (for `table`).
async fn reject_frame(
    txn: &mut Txn<'_>,
    f: &FrameFile,
    mut rec: SourceRecord,
    table: &'static str,
    reason: &str,
    report: &mut SourceReport,
) -> archive::Result<()> {
    let msg = format!("{}: frame {}: {reason}", f.path.display(), f.frame);
    rec.error = Some(msg.clone());
    report.error = Some(msg);
    let ctx = SourceContext {
        path: f.path.clone(),
        sha256: f.sha256.clone(),
        ..Default::default()
    };
    let mut q = quarantine::Buffer::new(&ctx, txn.run_id());
    q.push(Rejected {
        line: None,
        byte_offset: None,
        locator: Some(format!("frame {}", f.frame)),
        reason: format!("frame rejected: {reason}"),
        raw: None,
        table,
    })?;
    let batch = q.finish()?;
    let stage = txn.stage();
    txn.reject(stage, rec, batch).await?;
    report.quarantined = 1;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_numbered_by_their_names_whatever_else_the_folder_holds() {
        let dir = tempfile::tempdir().unwrap();
        for name in [
            "background.png",
            "frame_000.png",
            "frame_001.png",
            "frame_005.png",
            "notes.png",
            "force.csv",
        ] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let baseline = dir.path().join("background.png");
        let l = frame_files(dir.path(), &[baseline]).unwrap();
        let got: Vec<(i32, String)> = l
            .frames
            .iter()
            .map(|(n, p)| (*n, p.file_name().unwrap().to_string_lossy().into_owned()))
            .collect();
        assert_eq!(
            got,
            vec![
                (0, "frame_000.png".to_string()),
                (1, "frame_001.png".to_string()),
                (5, "frame_005.png".to_string())
            ]
        );
        assert_eq!(l.not_frames, vec![dir.path().join("notes.png")]);
        // Without the exclusion the baseline is listed as not a frame, never numbered.
        let l = frame_files(dir.path(), &[]).unwrap();
        assert_eq!(l.frames.len(), 3);
        assert_eq!(l.not_frames.len(), 2);
    }

    #[test]
    fn unnumbered_frames_go_by_name_order_and_a_repeated_number_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["b.jpg", "a.jpg"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let l = frame_files(dir.path(), &[]).unwrap();
        assert_eq!(l.frames[0], (0, dir.path().join("a.jpg")));
        assert_eq!(l.frames[1], (1, dir.path().join("b.jpg")));
        std::fs::write(dir.path().join("x_1.png"), b"x").unwrap();
        std::fs::write(dir.path().join("y_001.png"), b"x").unwrap();
        let e = frame_files(dir.path(), &[]).unwrap_err().to_string();
        assert!(e.contains("both have frame number 1"), "{e}");
    }
}
