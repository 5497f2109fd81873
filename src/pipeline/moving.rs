//! `move_archived_to`: a drop folder that holds only what the archive does not hold yet.
//!
//! A drop folder that keeps every night's files costs every run a stat a file, and the run
//! report a line a file (the soak: 1,100 files after a year). With `move_archived_to = DIR`,
//! each file the archive holds once the run has committed (ingested, empty, or already
//! archived) and each sequence folder whose every frame it holds is moved to DIR, under its
//! path relative to the pipeline's folder, as a spooling-directory source does. What was
//! rejected, is unsettled or cannot be read stays where people look for it.
//!
//! Moves come after the commit: a run killed before it leaves every file in place, and one
//! killed between the commit and the moves leaves files the next run finds archived
//! (unchanged) and moves then. A file's `sources` row keeps the path it was read from; the
//! run report stored in `runs` lists where each went.

use super::config::Pipeline;
use crate::ingest::{SourceReport, SourceStatus};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A file or sequence folder the run may move: the archive holds all of it.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub path: PathBuf,
    /// The content's hash, for a file (to tell a copy already at the destination).
    pub sha256: Option<String>,
}

/// One move made.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Moved {
    pub from: String,
    pub to: String,
}

/// A candidate left in place, and why.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NotMoved {
    pub path: String,
    pub reason: String,
}

/// What the moves did.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct MoveReport {
    pub moved: Vec<Moved>,
    pub not_moved: Vec<NotMoved>,
}

/// Whether the archive holds what `status` reports (a frame's `ignored` is listed only).
fn archived(status: SourceStatus) -> bool {
    matches!(
        status,
        SourceStatus::Ingested
            | SourceStatus::Empty
            | SourceStatus::Skipped
            | SourceStatus::Unchanged
    )
}

/// The candidate of one planned input, from its reports: a file the archive holds, or a
/// sequence folder (`folder`) with at least one frame and every frame held.
pub fn candidate(path: &Path, folder: bool, reports: &[SourceReport]) -> Option<Candidate> {
    let held =
        |r: &SourceReport| archived(r.status) || (folder && r.status == SourceStatus::Ignored);
    if !reports.iter().any(|r| archived(r.status)) || !reports.iter().all(held) {
        return None;
    }
    Some(Candidate {
        path: crate::util::normalize_path(path),
        sha256: (!folder)
            .then(|| reports.first().and_then(|r| r.sha256.clone()))
            .flatten(),
    })
}

/// Moves each candidate to `p.move_archived_to` (nothing without it), under its path
/// relative to the pipeline's folder.
pub fn move_archived(p: &Pipeline, candidates: &[Candidate]) -> MoveReport {
    let mut report = MoveReport::default();
    let Some(dest_root) = &p.move_archived_to else {
        return report;
    };
    for c in candidates {
        let shown = c.path.display().to_string();
        let rel = match c.path.strip_prefix(&p.folder) {
            Ok(rel) if !rel.as_os_str().is_empty() => rel,
            _ => {
                report.not_moved.push(NotMoved {
                    path: shown,
                    reason: format!(
                        "outside the pipeline's folder {}: no place under {} for it",
                        p.folder.display(),
                        dest_root.display()
                    ),
                });
                continue;
            }
        };
        // Already where moves go (a glob that reaches into the destination).
        if c.path.starts_with(dest_root) {
            continue;
        }
        // Reached through a symbolic link to a folder elsewhere: moving it would take a file
        // out of a folder the pipeline does not name. It stays (a link itself moves as a link).
        if let Some(real) = outside_through_a_link(&p.folder, &c.path) {
            report.not_moved.push(NotMoved {
                path: shown,
                reason: format!(
                    "reached through a symbolic link to {}, outside the pipeline's folder {}: left where it is",
                    real.display(),
                    p.folder.display()
                ),
            });
            continue;
        }
        let to = dest_root.join(rel);
        match move_one(&c.path, &to, c.sha256.as_deref()) {
            Ok(()) => report.moved.push(Moved {
                from: shown,
                to: to.display().to_string(),
            }),
            Err(reason) => report.not_moved.push(NotMoved {
                path: shown,
                reason,
            }),
        }
    }
    if !report.not_moved.is_empty() {
        tracing::warn!(
            "{} archived file(s) not moved to {}: first {}: {}",
            report.not_moved.len(),
            dest_root.display(),
            report.not_moved[0].path,
            report.not_moved[0].reason
        );
    }
    report
}

/// Where `path` really lies when a symbolic link on its way (its folders, not the file
/// itself) leads out of `folder`; None when it lies in `folder`.
fn outside_through_a_link(folder: &Path, path: &Path) -> Option<PathBuf> {
    let parent = path.parent()?;
    let real_parent = std::fs::canonicalize(parent).ok()?;
    let real_folder = std::fs::canonicalize(folder).ok()?;
    let name = path.file_name()?;
    (!real_parent.starts_with(&real_folder)).then(|| real_parent.join(name))
}

/// Moves `from` to `to` (a rename; a copy and a removal across file systems, for a file).
/// A file whose copy is at `to` already (the same content: it was moved before, then dropped
/// again) is removed instead.
fn move_one(from: &Path, to: &Path, sha256: Option<&str>) -> Result<(), String> {
    if let Ok(meta) = std::fs::symlink_metadata(to) {
        let same = meta.is_file()
            && sha256.is_some_and(|sha| {
                crate::util::sha256_file(to).is_ok_and(|(there, _)| there == sha)
            });
        if !same {
            return Err(format!(
                "{} exists already with other content",
                to.display()
            ));
        }
        return std::fs::remove_file(from)
            .map_err(|e| format!("removing it (a copy is at {}): {e}", to.display()));
    }
    if let Some(dir) = to.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    }
    match std::fs::rename(from, to) {
        Ok(()) => Ok(()),
        Err(e) if e.raw_os_error() == Some(libc::EXDEV) && from.is_file() => {
            crate::util::copy_durably(from, to)
                .and_then(|()| std::fs::remove_file(from))
                .map_err(|e| format!("copying it to {} (another file system): {e}", to.display()))
        }
        Err(e) => Err(format!("moving it to {}: {e}", to.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(path: &Path, status: SourceStatus, sha: Option<&str>) -> SourceReport {
        let mut r = SourceReport::new(Some("s"), path, "sensor_readings");
        r.status = status;
        r.sha256 = sha.map(String::from);
        r
    }

    /// A pipeline in `folder` whose `move_archived_to` is its sibling `archived`.
    fn pipeline(folder: &Path) -> Pipeline {
        let text = "move_archived_to = \"../archived\"\n[[source]]\nname = \"s\"\nreader = \"sensors\"\nglob = \"logs/*.csv\"\nkind = \"ultrasonic\"\n";
        Pipeline::parse(&folder.join("p.toml"), text).unwrap()
    }

    #[test]
    fn a_file_reached_through_a_linked_folder_is_not_moved_out_of_its_real_folder() {
        let d = tempfile::tempdir().unwrap();
        let (drop, elsewhere) = (d.path().join("drop"), d.path().join("elsewhere"));
        std::fs::create_dir_all(drop.join("logs")).unwrap();
        std::fs::create_dir_all(&elsewhere).unwrap();
        std::fs::write(elsewhere.join("x.csv"), "x").unwrap();
        std::os::unix::fs::symlink(&elsewhere, drop.join("logs/linked")).unwrap();
        // A link to a file moves as a link; its target stays.
        std::fs::write(elsewhere.join("y.csv"), "y").unwrap();
        std::os::unix::fs::symlink(elsewhere.join("y.csv"), drop.join("logs/y.csv")).unwrap();
        let p = pipeline(&drop);
        let via = drop.join("logs/linked/x.csv");
        let link = drop.join("logs/y.csv");
        let c = vec![
            candidate(&via, false, &[report(&via, SourceStatus::Ingested, None)]).unwrap(),
            candidate(&link, false, &[report(&link, SourceStatus::Ingested, None)]).unwrap(),
        ];
        let r = move_archived(&p, &c);
        assert_eq!(r.not_moved.len(), 1, "{:?}", r.not_moved);
        assert!(
            r.not_moved[0].reason.contains("symbolic link"),
            "{:?}",
            r.not_moved
        );
        assert!(
            elsewhere.join("x.csv").is_file(),
            "the linked folder's file stays"
        );
        assert!(
            elsewhere.join("y.csv").is_file(),
            "a linked file's target stays"
        );
        let moved = d.path().join("archived/logs/y.csv");
        assert!(std::fs::symlink_metadata(&moved)
            .unwrap()
            .file_type()
            .is_symlink());
    }

    #[test]
    fn only_what_the_archive_holds_moves_and_a_copy_at_the_destination_is_removed() {
        let d = tempfile::tempdir().unwrap();
        let (drop, dest) = (d.path().join("drop"), d.path().join("archived"));
        std::fs::create_dir_all(drop.join("logs")).unwrap();
        std::fs::create_dir_all(drop.join("seq")).unwrap();
        let file = |rel: &str, text: &str| {
            let p = drop.join(rel);
            std::fs::write(&p, text).unwrap();
            (p.clone(), crate::util::sha256_file(&p).unwrap().0)
        };
        let (a, sha_a) = file("logs/a.csv", "a");
        let (b, _) = file("logs/b.csv", "b");
        let (f1, _) = file("seq/frame_001.png", "f");
        // Statuses: what the archive holds moves; a rejection or an unsettled frame stays.
        assert!(candidate(
            &a,
            false,
            &[report(&a, SourceStatus::Unchanged, Some(&sha_a))]
        )
        .is_some());
        assert!(candidate(&b, false, &[report(&b, SourceStatus::Rejected, None)]).is_none());
        assert!(candidate(&b, false, &[report(&b, SourceStatus::Unsettled, None)]).is_none());
        let seq = drop.join("seq");
        let frames = [
            report(&f1, SourceStatus::Ingested, None),
            report(&f1, SourceStatus::Ignored, None),
        ];
        assert!(candidate(&seq, true, &frames).is_some());
        let half = [
            report(&f1, SourceStatus::Ingested, None),
            report(&f1, SourceStatus::Unsettled, None),
        ];
        assert!(candidate(&seq, true, &half).is_none());
        assert!(candidate(&seq, true, &[report(&f1, SourceStatus::Ignored, None)]).is_none());

        let p = pipeline(&drop);
        assert_eq!(p.move_archived_to.as_deref(), Some(dest.as_path()));
        let c = vec![
            candidate(
                &a,
                false,
                &[report(&a, SourceStatus::Ingested, Some(&sha_a))],
            )
            .unwrap(),
            candidate(&seq, true, &frames).unwrap(),
        ];
        let r = move_archived(&p, &c);
        assert_eq!(r.not_moved, vec![]);
        assert_eq!(r.moved.len(), 2);
        assert_eq!(
            std::fs::read_to_string(dest.join("logs/a.csv")).unwrap(),
            "a"
        );
        assert!(dest.join("seq/frame_001.png").is_file() && !seq.exists() && !a.exists());
        assert!(b.exists());

        // Dropped again: the copy at the destination is the same, so the drop's goes.
        let (a, sha_a) = file("logs/a.csv", "a");
        let r = move_archived(
            &p,
            &[candidate(
                &a,
                false,
                &[report(&a, SourceStatus::Skipped, Some(&sha_a))],
            )
            .unwrap()],
        );
        assert_eq!(r.moved.len(), 1);
        assert!(!a.exists());
        // Other content under the same name stays, with the reason.
        let (a, sha_a) = file("logs/a.csv", "other");
        let r = move_archived(
            &p,
            &[candidate(
                &a,
                false,
                &[report(&a, SourceStatus::Ingested, Some(&sha_a))],
            )
            .unwrap()],
        );
        assert!(r.moved.is_empty() && a.exists());
        assert!(
            r.not_moved[0]
                .reason
                .contains("exists already with other content"),
            "{r:?}"
        );
        // Outside the pipeline's folder: no place for it.
        let out = d.path().join("elsewhere.csv");
        std::fs::write(&out, "x").unwrap();
        let r = move_archived(
            &p,
            &[Candidate {
                path: out.clone(),
                sha256: None,
            }],
        );
        assert!(
            r.not_moved[0]
                .reason
                .contains("outside the pipeline's folder"),
            "{r:?}"
        );
        assert!(out.exists());
        // Without move_archived_to nothing moves.
        let mut keep = p.clone();
        keep.move_archived_to = None;
        assert_eq!(
            move_archived(
                &keep,
                &[Candidate {
                    path: out.clone(),
                    sha256: None
                }]
            ),
            MoveReport::default()
        );
    }
}
