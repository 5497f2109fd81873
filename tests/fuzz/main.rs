//! Seeded mutation fuzzing of every reader: the fixtures of every kind (each sensor format,
//! E57, LAS, marker and stem frames, force logs, the pipeline file, rasters) flipped, cut,
//! spliced, given huge counts and edited as people edit text, case after case until the time
//! budget is spent (`FLORARCH_FUZZ_SECONDS`: 30 s in the default tier, 300 s in the stress tier,
//! `FLORARCH_STRESS=1`; `FLORARCH_FUZZ_SEED` picks another
//! sequence of cases). Each case is bounded in time and memory and must end in rows or in a
//! rejection that names the file and the place, never a panic. Every 16th case of a file, and
//! every frame case, goes through a whole pipeline run into one archive: the damaged file is
//! rejected alone and every other source is as before; the archive verifies at the end.

mod mutate;

use florarch::archive::{Archive, AsOf, TxnOptions};
use florarch::ingest::{AnyReader, Chunk, IngestError, SourceContext, SourceStatus};
use florarch::pipeline::{self, Pipeline, RunOptions, SourceSpec};
use rand::SeedableRng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Counts the bytes allocated, so that a case's peak can be bounded.
struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(n: usize) {
    let now = CURRENT.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: every call is forwarded to the system allocator unchanged; only counters are kept.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        CURRENT.fetch_sub(l.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            if new > l.size() {
                grew(new - l.size());
            } else {
                CURRENT.fetch_sub(l.size() - new, Ordering::Relaxed);
            }
        }
        q
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// A case taking longer than this is a hang (debug build, fixtures of a few hundred KB).
const CASE_SECONDS: u64 = 120;
/// A case allocating more than this at once has trusted a count it should have checked.
const CASE_MIB: usize = 1024;

/// What is mutated in a case.
#[derive(Debug, Clone)]
enum Target {
    /// A file matched by a pipeline source: read by its reader alone (and now and then by a
    /// whole pipeline run).
    File { spec: usize, path: PathBuf },
    /// A file in a sequence folder (a frame, the force log, the baseline): a pipeline run.
    InFolder { folder: PathBuf, path: PathBuf },
    /// The pipeline file itself.
    Pipeline(PathBuf),
    /// A raster of `states` states for the formation models.
    Raster(PathBuf, u8),
    /// A force log read on its own.
    ForceLog(PathBuf),
}

impl Target {
    fn path(&self) -> &Path {
        match self {
            Target::File { path, .. } | Target::InFolder { path, .. } => path,
            Target::Pipeline(p) | Target::Raster(p, _) | Target::ForceLog(p) => p,
        }
    }

    fn kind(&self) -> String {
        let ext = self
            .path()
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        match self {
            Target::File { .. } => format!("file .{ext}"),
            Target::InFolder { .. } => format!("sequence .{ext}"),
            Target::Pipeline(_) => "pipeline file".into(),
            Target::Raster(..) => format!("raster .{ext}"),
            Target::ForceLog(_) => "force log".into(),
        }
    }
}

/// How a case ended (a finding is an `Err` of the case).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    /// Read (its bad records, if any, quarantined with their place).
    Read { quarantined: usize },
    /// Rejected with an error naming the file and the place.
    Rejected,
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A reader's error must name the file and a place in it.
fn named(e: &IngestError, path: &Path) -> Result<Outcome, String> {
    let name = path.file_name().unwrap().to_string_lossy();
    if !e.path.contains(name.as_ref()) {
        return Err(format!("the error does not name the file: {e}"));
    }
    if e.place.trim().is_empty() || e.message.trim().is_empty() {
        return Err(format!("the error names no place or no reason: {e}"));
    }
    Ok(Outcome::Rejected)
}

/// The file read by its source's reader alone.
fn read_alone(spec: &SourceSpec, path: &Path, scratch: &Path) -> Result<Outcome, String> {
    let schemas = florarch::schema::SchemaSet::embedded();
    let input = pipeline::input(spec, path, &schemas);
    let reader = match input.reader {
        Err(e) => return named(&e, path),
        Ok(AnyReader::File(r)) => r,
        Ok(AnyReader::Frames(_)) => return Err("a file source gave a frame reader".into()),
    };
    let ctx = SourceContext {
        path: path.to_path_buf(),
        sha256: "0".repeat(64),
        scratch: Some(scratch.to_path_buf()),
        ..Default::default()
    };
    if let Err(e) = reader.detect(&ctx) {
        return named(&e, path);
    }
    let chunks = match reader.read(&ctx) {
        Ok(c) => c,
        Err(e) => return named(&e, path),
    };
    let mut quarantined = 0;
    for c in chunks {
        match c {
            Err(e) => return named(&e, path),
            Ok(Chunk::Rejected(r)) => {
                if r.reason.trim().is_empty() {
                    return Err("a quarantined record without a reason".into());
                }
                if r.line.is_none() && r.byte_offset.is_none() && r.locator.is_none() {
                    return Err(format!(
                        "a quarantined record without a place: {}",
                        r.reason
                    ));
                }
                quarantined += 1;
            }
            Ok(_) => {}
        }
    }
    Ok(Outcome::Read { quarantined })
}

/// A whole pipeline run with the damaged file among the good ones: it is the only source
/// that may fail, and its failure names it.
fn run_pipeline(
    rt: &tokio::runtime::Runtime,
    archive: &Archive,
    pipeline_file: &Path,
    damaged: &Path,
    folder: Option<&Path>,
) -> Result<Outcome, String> {
    let p = Pipeline::load(pipeline_file).map_err(|e| format!("the pipeline: {e}"))?;
    let opts = RunOptions {
        dry_run: false,
        settle_seconds: Some(0.0),
        txn: TxnOptions {
            operation: "run".into(),
            command: "fuzz".into(),
            lock_timeout: Duration::from_secs(30),
        },
        progress_bar: false,
    };
    let report = rt
        .block_on(pipeline::run(archive, &p, opts))
        .map_err(|e| format!("the run failed: {e}"))?;
    let ours = |path: &str| {
        let p = Path::new(path);
        p.ends_with(damaged.file_name().unwrap()) || folder.is_some_and(|f| p.starts_with(f))
    };
    let mut outcome = Outcome::Read { quarantined: 0 };
    for s in &report.sources {
        let failed = s.error.is_some() || s.status == SourceStatus::Rejected;
        if !failed {
            if ours(&s.path) {
                if let Outcome::Read { quarantined } = &mut outcome {
                    *quarantined += s.quarantined as usize;
                }
            }
            continue;
        }
        if !ours(&s.path) {
            return Err(format!("another source failed: {}: {:?}", s.path, s.error));
        }
        if s.error.as_deref().is_none_or(|e| e.trim().is_empty()) {
            return Err(format!("{} rejected without a reason", s.path));
        }
        outcome = Outcome::Rejected;
    }
    Ok(outcome)
}

/// Runs `case` on a thread of its own, bounded in time and memory.
fn bounded(
    label: &str,
    case: impl FnOnce() -> Result<Outcome, String> + Send + 'static,
) -> (Outcome, usize) {
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(case));
        let _ = tx.send(r);
    });
    let r = match rx.recv_timeout(Duration::from_secs(CASE_SECONDS)) {
        Ok(r) => r,
        Err(_) => panic!("hang: {label} ran longer than {CASE_SECONDS} s"),
    };
    let peak = PEAK.load(Ordering::Relaxed).saturating_sub(base) >> 20;
    assert!(
        peak <= CASE_MIB,
        "memory: {label} allocated {peak} MiB at once"
    );
    match r {
        Ok(Ok(o)) => (o, peak),
        Ok(Err(finding)) => panic!("finding: {label}: {finding}"),
        Err(_) => panic!("panic: {label} (the panic's message is above)"),
    }
}

fn is_text(path: &Path) -> bool {
    matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("csv" | "toml" | "txt" | "log")
    )
}

#[test]
fn every_reader_survives_damaged_input() {
    let stress = std::env::var("FLORARCH_STRESS").is_ok_and(|v| v == "1");
    let budget = Duration::from_secs(env_u64(
        "FLORARCH_FUZZ_SECONDS",
        if stress { 300 } else { 30 },
    ));
    let seed = env_u64("FLORARCH_FUZZ_SEED", 0);
    let only = std::env::var("FLORARCH_FUZZ_CASE")
        .ok()
        .and_then(|v| v.parse::<usize>().ok());
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = tempfile::tempdir().unwrap();
    let root = root.path().to_path_buf();
    copy_dir(&repo.join("fixtures"), &root.join("fixtures"));
    std::fs::create_dir_all(root.join("pipelines")).unwrap();
    let pipeline_file = root.join("pipelines/example.toml");
    std::fs::copy(repo.join("pipelines/example.toml"), &pipeline_file).unwrap();
    let scratch = root.join("scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    let rasters = root.join("rasters");
    std::fs::create_dir_all(&rasters).unwrap();
    std::fs::write(
        rasters.join("grid.txt"),
        "0 1 2 1\n2 2 0 1\n1,0,0,2\n0 0 1 1\n",
    )
    .unwrap();
    let png = image::GrayImage::from_fn(12, 9, |x, y| {
        image::Luma([((x * 7 + y * 13) % 2 * 255) as u8])
    });
    png.save(rasters.join("grid.png")).unwrap();

    let rt = Arc::new(
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap(),
    );
    let archive_dir = root.join("archive");
    let (archive, _) = rt.block_on(Archive::init(&archive_dir, "fuzz")).unwrap();
    let archive = Arc::new(archive);
    let p = Pipeline::load(&pipeline_file).unwrap();
    // The undamaged run: every later run sees only the damaged file as new.
    run_pipeline(&rt, &archive, &pipeline_file, Path::new("-"), None)
        .expect("the fixtures alone run cleanly");

    let mut targets = Vec::new();
    for (spec, f) in pipeline::plan_files(&p) {
        let path = f.unwrap().path;
        if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(&path)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            files.sort();
            // The first and last frames and the companion files (a run per case is slow).
            let frames: Vec<&PathBuf> = files.iter().filter(|f| !is_text(f)).collect();
            let keep: Vec<PathBuf> = files
                .iter()
                .filter(|f| {
                    is_text(f)
                        || frames.first() == Some(f)
                        || frames.last() == Some(f)
                        || f.file_name()
                            .is_some_and(|n| n.to_string_lossy().contains("background"))
                })
                .cloned()
                .collect();
            for file in keep {
                if file.file_name().is_some_and(|n| n == "force.csv") {
                    targets.push(Target::ForceLog(file.clone()));
                }
                targets.push(Target::InFolder {
                    folder: path.clone(),
                    path: file,
                });
            }
        } else {
            targets.push(Target::File { spec, path });
        }
    }
    targets.push(Target::Pipeline(pipeline_file.clone()));
    targets.push(Target::Raster(rasters.join("grid.txt"), 3));
    targets.push(Target::Raster(rasters.join("grid.png"), 2));
    let p = Arc::new(p);

    let start = Instant::now();
    let mut tally: std::collections::BTreeMap<String, [usize; 3]> = Default::default();
    let (mut cases, mut through_runs, mut peak_mib) = (0usize, 0usize, 0usize);
    let mut case = 0usize;
    while (start.elapsed() < budget || case < targets.len()) && only.is_none_or(|o| case <= o) {
        let t = targets[case % targets.len()].clone();
        if only.is_some_and(|o| o != case) {
            case += 1;
            continue;
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ (case as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let path = t.path().to_path_buf();
        let original = std::fs::read(&path).unwrap();
        let (bytes, what) = mutate::mutate(&mut rng, &original, is_text(&path));
        std::fs::write(&path, &bytes).unwrap();
        if only.is_some() {
            // One case asked for: its damaged file kept for a regression test.
            let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
                "fuzz-case-{case}-{}",
                path.file_name().unwrap().to_string_lossy()
            ));
            std::fs::write(&keep, &bytes).unwrap();
            eprintln!(
                "fuzz: the damaged file of case {case} is {}",
                keep.display()
            );
        }
        let label = format!(
            "case {case} (FLORARCH_FUZZ_SEED={seed} FLORARCH_FUZZ_CASE={case}): {} — {what}",
            path.display()
        );
        let whole_run = matches!(t, Target::InFolder { .. })
            || (matches!(t, Target::File { .. }) && case % 16 == 0);
        let (outcome, peak) = {
            let (p, archive, rt, scratch, pipeline_file) = (
                p.clone(),
                archive.clone(),
                rt.clone(),
                scratch.clone(),
                pipeline_file.clone(),
            );
            let t = t.clone();
            bounded(&label, move || match &t {
                Target::File { path, .. } | Target::InFolder { path, .. } if whole_run => {
                    let folder = match &t {
                        Target::InFolder { folder, .. } => Some(folder.as_path()),
                        _ => None,
                    };
                    run_pipeline(&rt, &archive, &pipeline_file, path, folder)
                }
                Target::File { spec, path } => read_alone(&p.sources[*spec], path, &scratch),
                Target::InFolder { .. } => unreachable!("sequence files go through a run"),
                Target::Pipeline(path) => {
                    let text = String::from_utf8_lossy(&std::fs::read(path).unwrap()).into_owned();
                    match Pipeline::parse(path, &text) {
                        Ok(_) => Ok(Outcome::Read { quarantined: 0 }),
                        Err(e) if e.file.is_empty() || e.message.trim().is_empty() => {
                            Err(format!("a pipeline error without file or reason: {e}"))
                        }
                        Err(_) => Ok(Outcome::Rejected),
                    }
                }
                Target::Raster(path, states) => {
                    match florarch::models::formation::raster::read(path, *states) {
                        Ok(_) => Ok(Outcome::Read { quarantined: 0 }),
                        Err(e) if !e.message.contains("grid.") => {
                            Err(format!("a raster error that does not name the file: {e}"))
                        }
                        Err(_) => Ok(Outcome::Rejected),
                    }
                }
                Target::ForceLog(path) => {
                    match florarch::ingest::markers::force::ForceLog::read(path) {
                        Ok(_) => Ok(Outcome::Read { quarantined: 0 }),
                        Err(e) => named(&e, path),
                    }
                }
            })
        };
        std::fs::write(&path, &original).unwrap();
        peak_mib = peak_mib.max(peak);
        through_runs += whole_run as usize;
        let row = tally.entry(t.kind()).or_default();
        match outcome {
            Outcome::Read { quarantined: 0 } => row[0] += 1,
            Outcome::Read { .. } => row[1] += 1,
            Outcome::Rejected => row[2] += 1,
        }
        cases += 1;
        case += 1;
    }
    let verified = rt
        .block_on(florarch::archive::verify::verify(&archive, &AsOf::Head))
        .unwrap();
    assert!(
        verified.problems.is_empty(),
        "the archive after the runs: {:?}",
        verified.problems
    );
    eprintln!(
        "fuzz: {cases} cases in {:.0} s (seed {seed}; {through_runs} through whole pipeline runs), peak {peak_mib} MiB a case, 0 panics, 0 hangs; the archive verifies",
        start.elapsed().as_secs_f64()
    );
    for (kind, [read, quarantined, rejected]) in &tally {
        eprintln!("  {kind:<16} read {read:>4}, read with records quarantined {quarantined:>4}, rejected with their place {rejected:>4}");
    }
}
