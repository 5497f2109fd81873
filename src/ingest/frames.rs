//! What the image-sequence readers share: a folder's frame files in frame order, their
//! hashes, decoding with truncation caught, and the `sources` record of a frame.

use crate::archive::{self, SourceRecord, Txn};
use crate::ingest::{quarantine, Rejected, SourceContext, SourceReport};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// A frame file of the folder.
#[derive(Debug, Clone)]
pub struct FrameFile {
    pub frame: i32,
    pub path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
}

/// The frame files of `dir`, numbered by the number in their names (else by their position
/// in name order), in frame order.
pub fn frame_files(dir: &Path) -> Result<Vec<(i32, PathBuf)>, String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    files.sort();
    let number = |p: &Path| -> Option<i32> {
        let stem = p.file_stem()?.to_str()?;
        let digits: String = stem
            .chars()
            .rev()
            .skip_while(|c| !c.is_ascii_digit())
            .take_while(|c| c.is_ascii_digit())
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        digits.parse().ok()
    };
    let numbers: Vec<Option<i32>> = files.iter().map(|p| number(p)).collect();
    let mut out: Vec<(i32, PathBuf)> = if numbers.iter().all(Option::is_some) {
        files
            .into_iter()
            .zip(numbers)
            .map(|(p, n)| (n.expect("all some"), p))
            .collect()
    } else {
        files
            .into_iter()
            .enumerate()
            .map(|(i, p)| (i as i32, p))
            .collect()
    };
    out.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(format!(
            "{} and {} both have frame number {}",
            w[0].1.display(),
            w[1].1.display(),
            w[0].0
        ));
    }
    Ok(out)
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
pub fn load_rgb(path: &Path) -> Result<image::RgbImage, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    check_jpeg_end(&bytes)?;
    Ok(image::load_from_memory(&bytes)
        .map_err(|e| format!("not a readable image: {e}"))?
        .to_rgb8())
}

/// A JPEG must end its last scan with an end-of-image marker: the decoder fills a truncated
/// scan with grey without an error, which would pass for a frame with fewer markers.
fn check_jpeg_end(bytes: &[u8]) -> Result<(), String> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Ok(());
    }
    let last = |m: u8| bytes.windows(2).rposition(|w| w == [0xFF, m]);
    match (last(0xDA), last(0xD9)) {
        (Some(sos), Some(eoi)) if eoi > sos => Ok(()),
        _ => Err(format!(
            "truncated JPEG: no end-of-image marker after its last scan ({} bytes)",
            bytes.len()
        )),
    }
}

pub fn sha256_bytes(path: &Path) -> Result<(String, u64), String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    Ok((hex::encode(Sha256::digest(&bytes)), bytes.len() as u64))
}

pub fn record(path: &Path, sha256: &str, bytes: u64, format: &str, kind: &str) -> SourceRecord {
    let mtime_ns = std::fs::metadata(path)
        .ok()
        .and_then(|m| m.modified().ok())
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i64);
    let shown = crate::util::normalize_path(path).display().to_string();
    SourceRecord::ingesting(sha256, shown, bytes, mtime_ns, format, kind)
}

/// The frames of `files` not archived yet, hashed on `threads` threads; a report for each
/// frame that is skipped (its content archived already) or cannot be read goes to `reports`.
pub async fn new_frames(
    txn: &mut Txn<'_>,
    files: &[(i32, PathBuf)],
    threads: usize,
    reports: &mut Vec<SourceReport>,
) -> archive::Result<Vec<FrameFile>> {
    let hashed = parallel(files, threads, |(_, p)| sha256_bytes(p));
    let mut new = Vec::new();
    for ((frame, path), h) in files.iter().zip(hashed) {
        let mut report = SourceReport::new(None, path);
        match h {
            Err(e) => {
                report.error = Some(format!("{}: cannot read: {e}", path.display()));
                reports.push(report);
            }
            Ok((sha256, bytes)) => match txn.known_source(&sha256).await? {
                Some(k) => {
                    txn.note_skipped();
                    report.sha256 = Some(sha256);
                    report.status = "skipped".into();
                    report.already_in = Some(format!(
                        "archive version {} as {} ({})",
                        k.archive_version, k.path, k.status
                    ));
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
    Ok(new)
}

/// Records frame `f` as rejected for `reason`, with a quarantine row naming it (for `table`).
pub async fn reject_frame(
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
