//! `florarch run`: a pipeline file run into its archive, the report printed (a line a source).

use super::{runtime, Cli, CliResult, RunArgs, EXIT_OK, EXIT_REJECTED};
use crate::archive::TxnOptions;
use crate::pipeline::{self, Pipeline, RunReport};
use std::time::Duration;

pub fn run(cli: &Cli, args: &RunArgs, command_line: &str) -> CliResult {
    let g = &cli.global;
    let p = Pipeline::load(&args.pipeline)?;
    // --archive (or $FLORARCH_ARCHIVE) overrides the pipeline file's archive.
    let dir = g
        .archive
        .clone()
        .or_else(|| p.archive.clone())
        .unwrap_or_else(|| std::path::PathBuf::from("archive"));
    let rt = runtime()?;
    let archive = rt.block_on(pipeline::open_archive(&dir, args.dry_run, command_line))?;
    let lock_timeout = match (args.wait, g.lock_timeout) {
        (false, _) => Duration::ZERO,
        (true, Some(s)) => Duration::from_secs_f64(s.max(0.0)),
        (true, None) => Duration::from_secs(7 * 24 * 3600),
    };
    let opts = pipeline::RunOptions {
        dry_run: args.dry_run,
        settle_seconds: args.settle,
        txn: TxnOptions {
            operation: "run".into(),
            command: command_line.to_string(),
            lock_timeout,
        },
        progress_bar: std::io::IsTerminal::is_terminal(&std::io::stderr()) && !g.json,
    };
    let report = rt.block_on(pipeline::run(&archive, &p, opts))?;
    print_run(&report, g.json);
    Ok(if report.has_rejections() {
        EXIT_REJECTED
    } else {
        EXIT_OK
    })
}

fn print_run(r: &RunReport, json: bool) {
    if json {
        println!("{}", serde_json::to_string(r).expect("reports serialise"));
        return;
    }
    for x in &r.repaired {
        eprintln!("florarch: repaired: {x}");
    }
    // A line a file, buffered: stdout flushes at every line otherwise (a drop folder's
    // thousand files were a thousand writes).
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let _ = writeln!(
        out,
        "{:<20} {:<10} {:>8} {:>11} {:>8}  file / error",
        "source", "status", "rows", "quarantined", "seconds"
    );
    for s in &r.sources {
        let name = std::path::Path::new(&s.path)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| s.path.clone());
        let detail = match (&s.error, &s.already_in) {
            (Some(e), _) => format!("{name}: {e}"),
            (None, Some(k)) => format!("{name} (in {k})"),
            _ => name,
        };
        let _ = writeln!(
            out,
            "{:<20} {:<10} {:>8} {:>11} {:>8.2}  {}",
            s.source.as_deref().unwrap_or("-"),
            s.status,
            s.rows,
            s.quarantined,
            s.seconds,
            detail
        );
    }
    use crate::ingest::SourceStatus as S;
    let count = |st: S| r.sources.iter().filter(|s| s.status == st).count();
    let summary = format!(
        "{} files: {} ingested, {} empty, {} rejected, {} already in the archive, {} unsettled; {} rows, {} quarantined, {:.2} s",
        r.sources.len(),
        count(S::Ingested),
        count(S::Empty),
        count(S::Rejected),
        r.sources.iter().filter(|s| s.status.already_archived()).count(),
        count(S::Unsettled),
        r.sources.iter().map(|s| s.rows).sum::<u64>(),
        r.sources.iter().map(|s| s.quarantined).sum::<u64>(),
        r.seconds
    );
    let _ = writeln!(out, "{summary}");
    for d in &r.derived {
        let _ = writeln!(
            out,
            "derived {} from what was ingested: {}",
            d.derivation,
            d.rows_text()
        );
    }
    for s in &r.skipped_derivations {
        let _ = writeln!(out, "skipped deriving {s}");
    }
    if let Some(first) = r.moves.moved.first() {
        let _ = writeln!(
            out,
            "moved {} archived file(s) and folder(s) out of the drop folder (the first to {})",
            r.moves.moved.len(),
            first.to
        );
    }
    for m in &r.moves.not_moved {
        let _ = writeln!(out, "not moved: {}: {}", m.path, m.reason);
    }
    match &r.page {
        Some(crate::pipeline::PageReport {
            path,
            bytes: Some(b),
            ..
        }) => {
            let _ = writeln!(out, "wrote the report {path} ({b} bytes)");
        }
        Some(crate::pipeline::PageReport {
            path,
            error: Some(e),
            ..
        }) => {
            let _ = writeln!(out, "could not write the report {path}: {e}");
        }
        _ => {}
    }
    match (r.dry_run, r.archive_version) {
        (true, _) => writeln!(out, "dry run: nothing was changed"),
        (false, Some(v)) => writeln!(out, "committed archive version {v}"),
        (false, None) => writeln!(out, "nothing new; the archive is unchanged"),
    }
    .and_then(|()| out.flush())
    .unwrap_or(());
}
