//! One function per subcommand: call the library, print the result.

use super::{
    parse_as_of, runtime, BoxArgs, Cli, CliError, CliResult, Command, DeriveCommand, QueryArgs,
    RenderCommand, RunArgs, EXIT_OK, EXIT_REJECTED,
};
use crate::archive::{tags, verify, Archive, ArchiveError, LogEntry, TxnOptions};
use crate::derive::{Derivation, OccupancyParams};
use crate::pipeline::{self, Pipeline, RunReport};
use crate::query;
use crate::schema::{SchemaSet, TableSchema};
use std::time::Duration;

pub fn dispatch(cli: &Cli, command_line: &str) -> CliResult {
    let g = &cli.global;
    let dir = g.archive_dir();
    let txn_opts = |operation: &str| TxnOptions {
        operation: operation.into(),
        command: command_line.to_string(),
        lock_timeout: Duration::from_secs_f64(g.lock_timeout.unwrap_or(60.0).max(0.0)),
    };
    match &cli.command {
        Command::Init => {
            let (archive, created) = runtime()?.block_on(Archive::init(&dir, command_line))?;
            let head = archive.head()?;
            if g.json {
                println!(
                    "{}",
                    serde_json::json!({"archive": archive.root(), "created": created, "version": head.version})
                );
            } else if created {
                println!(
                    "created archive {} (version 0, {} tables)",
                    archive.name(),
                    head.tables.len()
                );
            } else {
                println!(
                    "{} is already an archive (newest version {})",
                    archive.name(),
                    head.version
                );
            }
            Ok(EXIT_OK)
        }
        Command::Schema { table } => schema(table.as_deref(), g.json),
        Command::Ingest(cmd) => super::ingest::ingest(&dir, cmd, g.json, txn_opts("ingest")),
        Command::Query(args) => run_query(&dir, args, g.json),
        Command::Summary { as_of } => summary(&dir, as_of.as_deref(), g.json),
        Command::Report { as_of, days, out } => report(&dir, as_of.as_deref(), *days, out, g.json),
        Command::Bbox(args) => run_box(&dir, args, g.json),
        Command::Log { table, max_count } => log(&dir, table.as_deref(), *max_count, g.json),
        Command::Manifest {
            as_of,
            table,
            format,
            out,
        } => {
            let archive = Archive::open(&dir)?;
            let as_of = parse_as_of(as_of.as_deref())?;
            let m = runtime()?.block_on(crate::archive::manifest::manifest(
                &archive,
                &as_of,
                table.as_deref(),
            ))?;
            let files: usize = m.tables.iter().map(|t| t.files.len()).sum();
            if format == "symlink" {
                let Some(out) = out else {
                    return Err(CliError::Usage(
                        "--format symlink needs --out DIR for the manifest folders".into(),
                    ));
                };
                let n = crate::archive::manifest::write_symlink_format(&m, out)?;
                eprintln!(
                    "florarch: archive version {}: {n} manifests of {files} files in {}",
                    m.archive_version,
                    out.display()
                );
            } else {
                let json = serde_json::to_string(&m).expect("manifests serialise");
                match out {
                    Some(path) => {
                        std::fs::write(path, json + "\n").map_err(|source| CliError::Output {
                            path: path.clone(),
                            source,
                        })?
                    }
                    None => println!("{json}"),
                }
                eprintln!(
                    "florarch: archive version {}: {} tables, {files} files",
                    m.archive_version,
                    m.tables.len()
                );
            }
            Ok(0)
        }
        Command::Export { dest, as_of } => {
            let archive = Archive::open(&dir)?;
            let as_of = parse_as_of(as_of.as_deref())?;
            let r = runtime()?.block_on(crate::archive::export::export(
                &archive,
                &as_of,
                dest,
                command_line,
            ))?;
            if g.json {
                println!("{}", serde_json::to_string(&r).expect("reports serialise"));
            } else {
                eprintln!(
                    "florarch: archive version {} exported to {}: {} tables, {} files, {} bytes{}",
                    r.archive_version,
                    r.destination,
                    r.tables,
                    r.files,
                    r.bytes,
                    if r.tags.is_empty() {
                        String::new()
                    } else {
                        format!(", tags {}", r.tags.join(", "))
                    }
                );
            }
            Ok(EXIT_OK)
        }
        Command::Tag {
            name,
            as_of,
            message,
        } => tag(
            &dir,
            name.as_deref(),
            as_of.as_deref(),
            message.as_deref(),
            g.json,
        ),
        Command::Verify { as_of } => {
            let archive = Archive::open(&dir)?;
            let as_of = parse_as_of(as_of.as_deref())?;
            let report = runtime()?.block_on(verify::verify(&archive, &as_of))?;
            if g.json {
                println!(
                    "{}",
                    serde_json::to_string(&report).expect("report serialises")
                );
            } else {
                for p in report.problems.iter().chain(&report.notes) {
                    println!("{}\t{}/{}\t{}", p.kind, p.table, p.path, p.detail);
                }
                println!(
                    "archive version {}: {} tables, {} files, {:.1} MB hashed in {:.2} s ({:.0} MB/s): {}",
                    report.archive_version,
                    report.tables,
                    report.files,
                    report.bytes as f64 / 1e6,
                    report.seconds,
                    report.mb_per_s,
                    if report.problems.is_empty() { "all files intact".to_string() } else { format!("{} problem(s)", report.problems.len()) }
                );
            }
            Ok(if report.problems.is_empty() {
                EXIT_OK
            } else {
                EXIT_REJECTED
            })
        }
        Command::Compact { tables, target_mib } => {
            let archive = Archive::open(&dir)?;
            let report = runtime()?.block_on(crate::archive::compact(
                &archive,
                tables,
                target_mib << 20,
                txn_opts("compact"),
            ))?;
            if g.json {
                println!(
                    "{}",
                    serde_json::to_string(&report).expect("reports serialise")
                );
            } else {
                for (table, t) in &report.tables {
                    if t.files_added > 0 || t.files_removed > 0 {
                        println!(
                            "{table}: {} files compacted into {}",
                            t.files_removed, t.files_added
                        );
                    }
                }
                println!("archive version {}", report.version);
            }
            Ok(EXIT_OK)
        }
        Command::Run(args) => run_pipeline(cli, args, command_line),
        Command::Formation(f) => super::formation::dispatch(f, &dir, g.json, txn_opts("formation")),
        Command::Vmc(v) => super::vmc::dispatch(v, &dir, g.json, txn_opts("vmc")),
        Command::Calibrate(c) => {
            super::calibrate::calibrate(c, &dir, g.json, txn_opts("calibrate"))
        }
        Command::Render(RenderCommand::Tracks {
            sequence,
            out,
            as_of,
        }) => super::markers::render_tracks(&dir, sequence, out, as_of.as_deref()),
        Command::Render(RenderCommand::BraidFit { test, out }) => {
            super::braid::render_fit(test, out, &dir)
        }
        Command::Render(
            r @ (RenderCommand::Heightmap { .. }
            | RenderCommand::Growth { .. }
            | RenderCommand::Change { .. }
            | RenderCommand::Timeline { .. }),
        ) => super::growth::render(&dir, r, g.json),
        Command::Render(r) => super::formation::render(r, g.json),
        Command::C2c {
            reference,
            compared,
            threads,
        } => super::growth::c2c(reference, compared, *threads, g.json),
        Command::M3c2(a) => super::growth::m3c2(a, g.json),
        Command::Derive(DeriveCommand::Growth(args)) => {
            super::growth::derive(&dir, args, txn_opts("derive"), g.json)
        }
        Command::Derive(DeriveCommand::Rollups) => {
            let archive = Archive::open(&dir)?;
            let (report, version) = runtime()?.block_on(crate::derive::derive(
                &archive,
                &Derivation::Rollups,
                txn_opts("derive"),
            ))?;
            if g.json {
                println!(
                    "{}",
                    serde_json::json!({"version": version, "derive": report})
                );
            } else if report.rows.is_empty() {
                println!("rollups: every sensor_readings file of archive version {version} is rolled up; nothing changed");
            } else {
                println!(
                    "rollups from archive version {}: {} buckets recomputed; {}; committed archive version {version}",
                    report.archive_version_read,
                    report.buckets_computed.unwrap_or(0),
                    report.rows_text()
                );
            }
            Ok(EXIT_OK)
        }
        Command::Derive(DeriveCommand::Occupancy {
            baseline_label,
            window_seconds,
            min_drop_mm,
            mad_k,
        }) => {
            let archive = Archive::open(&dir)?;
            let d = Derivation::Occupancy(OccupancyParams {
                baseline_label: baseline_label.clone(),
                window_seconds: *window_seconds,
                min_drop_mm: *min_drop_mm,
                mad_k: *mad_k,
            });
            let (report, version) =
                runtime()?.block_on(crate::derive::derive(&archive, &d, txn_opts("derive")))?;
            if g.json {
                println!(
                    "{}",
                    serde_json::json!({"version": version, "derive": report})
                );
            } else {
                println!(
                    "{} from archive version {}: {}; committed archive version {version}",
                    report.derivation,
                    report.archive_version_read,
                    report.rows_text()
                );
            }
            Ok(EXIT_OK)
        }
        Command::Mirror { evict, max_size } => mirror(&dir, *evict, max_size.as_deref(), g.json),
        Command::Repair => {
            // In a bucket, what it lost or holds damaged is put back first (from this
            // machine's mirror, where that holds good copies), before anything reads it.
            let bucket = Archive::restore_bucket(&dir)?.unwrap_or_default();
            if !g.json {
                for f in &bucket.restored {
                    println!("restored {f} in the bucket from this machine's mirror");
                }
                for (f, why) in &bucket.cannot {
                    println!("cannot restore {f}: {why}");
                }
            }
            let archive = Archive::open(&dir)?;
            let repaired =
                runtime()?.block_on(crate::archive::repair(&archive, txn_opts("repair")))?;
            if g.json {
                println!(
                    "{}",
                    serde_json::json!({"repaired": repaired, "restored": bucket.restored, "cannot_restore": bucket.cannot})
                );
            } else if repaired.is_empty() && bucket.restored.is_empty() && bucket.cannot.is_empty()
            {
                println!("nothing to repair");
            } else {
                for r in repaired {
                    println!("{r}");
                }
            }
            Ok(if bucket.cannot.is_empty() {
                EXIT_OK
            } else {
                EXIT_REJECTED
            })
        }
    }
}

fn schema(table: Option<&str>, json: bool) -> CliResult {
    let set = SchemaSet::embedded();
    let tables: Vec<&TableSchema> = match table {
        Some(t) => vec![set.get(t)?],
        None => set.iter().collect(),
    };
    if json {
        let v = if table.is_some() {
            serde_json::to_value(tables[0])
        } else {
            serde_json::to_value(&tables)
        };
        println!("{}", v.expect("schemas serialise"));
        return Ok(EXIT_OK);
    }
    for t in tables {
        println!("{} (schema version {})", t.name, t.version);
        println!("  {}", t.description);
        if !t.partition_by.is_empty() {
            println!("  partitioned by: {}", t.partition_by.join(", "));
        }
        for c in &t.columns {
            println!(
                "  {:<22} {:<8} {:<9} {:<12} {}",
                c.name,
                c.ty.name(),
                if c.nullable { "nullable" } else { "required" },
                c.unit,
                c.description
            );
        }
        println!();
    }
    Ok(EXIT_OK)
}

fn summary(dir: &std::path::Path, as_of: Option<&str>, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let summary = runtime()?.block_on(query::summary::summary(&snapshot))?;
    if json {
        let mut out = serde_json::Map::new();
        out.insert("archive_version".into(), summary.archive_version.into());
        for s in &summary.sections {
            out.insert(s.title.into(), query::to_json_rows(&s.rows)?);
        }
        println!("{}", serde_json::Value::Object(out));
        return Ok(EXIT_OK);
    }
    let entry = snapshot.entry();
    println!(
        "archive {} at version {} ({}, {})",
        archive.name(),
        summary.archive_version,
        entry.time,
        entry.command
    );
    for s in &summary.sections {
        println!("\n== {}", s.title);
        print!("{}", query::plain_table(&s.rows));
    }
    Ok(EXIT_OK)
}

fn report(
    dir: &std::path::Path,
    as_of: Option<&str>,
    days: u32,
    out: &std::path::Path,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let opts = crate::report::ReportOptions { days };
    let made = runtime()?.block_on(crate::report::report(
        &snapshot,
        &archive.name(),
        &opts,
        out,
    ))?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&made).expect("the outcome serialises")
        );
    } else {
        println!(
            "{}: the report of archive version {} ({} charts, {} bytes; sections {})",
            made.out.display(),
            made.archive_version,
            made.charts,
            made.bytes,
            made.sections.join(", ")
        );
        for (device, last) in &made.quiet_devices {
            println!("quiet over the last {days} days: {device} (last reading {last})");
        }
    }
    Ok(EXIT_OK)
}

fn run_query(dir: &std::path::Path, args: &QueryArgs, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(args.as_of.as_deref())?)?;
    let mut df = runtime()?.block_on(query::sql(&snapshot, &args.sql))?;
    // `--json`, as for every command, unless another format is asked for.
    let format = match args.format {
        query::OutputFormat::Table if json => query::OutputFormat::Json,
        f => f,
    };
    query::write_output(&mut df, format, args.out.as_deref())?;
    eprintln!(
        "florarch: {} rows from archive version {}",
        df.height(),
        snapshot.version()
    );
    Ok(EXIT_OK)
}

fn run_box(dir: &std::path::Path, args: &BoxArgs, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(args.as_of.as_deref())?)?;
    let q = query::bbox::BoxQuery {
        bbox: query::bbox::BoundingBox {
            min: args.min,
            max: args.max,
        },
        site: args.site.clone(),
        timestep: args.timestep,
    };
    let rt = runtime()?;
    if args.stats_only {
        let pruning = rt.block_on(q.pruning(&snapshot))?;
        if json {
            let figures = serde_json::json!({
                "archive_version": snapshot.version(), "box": q.bbox, "pruning": pruning,
            });
            println!("{figures}");
        } else {
            println!(
                "row groups needed: {} of {} ({} files, archive version {})",
                pruning.row_groups_needed,
                pruning.row_groups,
                pruning.files,
                snapshot.version()
            );
        }
        return Ok(EXIT_OK);
    }
    let (mut df, pruning) = rt.block_on(q.points(&snapshot))?;
    query::write_output(&mut df, args.format, args.out.as_deref())?;
    eprintln!(
        "florarch: {} points in the box; row groups needed: {} of {}; archive version {}",
        df.height(),
        pruning.row_groups_needed,
        pruning.row_groups,
        snapshot.version()
    );
    Ok(EXIT_OK)
}

/// `tag NAME`: names a version; `tag`: lists the tags.
fn tag(
    dir: &std::path::Path,
    name: Option<&str>,
    as_of: Option<&str>,
    message: Option<&str>,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let Some(name) = name else {
        let tags = tags::list(&archive)?;
        if json {
            println!("{}", serde_json::to_string(&tags).expect("tags serialise"));
        }
        for t in tags.iter().filter(|_| !json) {
            let message = t.message.as_deref().unwrap_or("");
            println!("{:<20} {:>5}  {}  {message}", t.name, t.version, t.time);
        }
        return Ok(EXIT_OK);
    };
    let t = tags::create(&archive, name, &parse_as_of(as_of)?, message)?;
    if json {
        println!("{}", serde_json::to_string(&t).expect("tags serialise"));
    } else {
        eprintln!(
            "florarch: tag {} names archive version {}",
            t.name, t.version
        );
    }
    Ok(EXIT_OK)
}

fn mirror(dir: &std::path::Path, evict: bool, max_size: Option<&str>, json: bool) -> CliResult {
    use crate::archive::remote;
    let text = dir.to_string_lossy();
    if remote::scheme_of(&text).is_none() {
        return Err(CliError::Usage(format!(
            "{text} is a local folder: only an archive in a bucket has a mirror"
        )));
    }
    let r = remote::Remote::connect(&text)?;
    let usage = match (evict, max_size) {
        (false, _) => r.usage()?,
        (true, Some(size)) => r.evict(remote::parse_size(size)?)?,
        (true, None) => match remote::max_bytes()? {
            Some(max) => r.evict(max)?,
            None => r.usage()?,
        },
    };
    if json {
        println!(
            "{}",
            serde_json::to_string(&usage).expect("usage serialises")
        );
        return Ok(EXIT_OK);
    }
    let size = |b: u64| bytesize::ByteSize(b).display().iec().to_string();
    println!("{}: mirror {}", r.url(), usage.mirror.display());
    println!(
        "{} data files, {} (limit {})",
        usage.data_files,
        size(usage.data_bytes),
        usage.max_bytes.map_or("unlimited".into(), size)
    );
    if usage.evicted_files > 0 {
        println!(
            "evicted {} data files, {}",
            usage.evicted_files,
            size(usage.evicted_bytes)
        );
    }
    if usage.deferred {
        println!("eviction put off: another florarch process uses this mirror");
    }
    Ok(EXIT_OK)
}

fn log(
    dir: &std::path::Path,
    table: Option<&str>,
    max_count: Option<usize>,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let tags = tags::list(&archive)?;
    let tags_of = |v: u64| -> Vec<&str> {
        tags.iter()
            .filter(|t| t.version == v)
            .map(|t| t.name.as_str())
            .collect()
    };
    if let Some(t) = table {
        if !archive.head()?.tables.contains_key(t) {
            return Err(CliError::Usage(format!("no table '{t}' in the archive")));
        }
    }
    let keep = |e: &LogEntry| table.is_none_or(|t| e.rows.contains_key(t) || e.version == 0);
    let entries: Vec<LogEntry> = match max_count {
        Some(n) => archive.log_newest(n, keep)?,
        None => archive.log()?.into_iter().filter(keep).collect(),
    };
    if json {
        let v: Vec<serde_json::Value> = entries
            .iter()
            .map(|e| {
                serde_json::json!({
                    "version": e.version,
                    "time": e.time,
                    "command": e.command,
                    "operation": e.operation,
                    "run_id": e.run_id,
                    "rows": e.rows,
                    "sources": e.sources,
                    "tables": e.tables,
                    "repaired": e.repaired,
                    "tags": tags_of(e.version),
                })
            })
            .collect();
        println!("{}", serde_json::Value::Array(v));
        return Ok(EXIT_OK);
    }
    for e in &entries {
        let rows: Vec<String> = e.rows.iter().map(|(t, n)| format!("{t}+{n}")).collect();
        let tagged = tags_of(e.version);
        println!(
            "{:>5}  {}  {:<8}  sources {:<3}  {}  `{}`{}",
            e.version,
            e.time,
            e.operation,
            e.sources.len(),
            if rows.is_empty() {
                "-".to_string()
            } else {
                rows.join(" ")
            },
            e.command,
            if tagged.is_empty() {
                String::new()
            } else {
                format!("  [tag {}]", tagged.join(", "))
            }
        );
    }
    Ok(EXIT_OK)
}

fn run_pipeline(cli: &Cli, args: &RunArgs, command_line: &str) -> CliResult {
    let g = &cli.global;
    let p = Pipeline::load(&args.pipeline)?;
    // --archive (or $FLORARCH_ARCHIVE) overrides the pipeline file's archive.
    let dir = g
        .archive
        .clone()
        .or_else(|| p.archive.clone())
        .unwrap_or_else(|| std::path::PathBuf::from("archive"));
    let rt = runtime()?;
    let archive = match Archive::open(&dir) {
        Ok(a) => a,
        // A pipeline's archive that does not exist yet is created.
        Err(ArchiveError::NotAnArchive(_)) if !dir.exists() && !args.dry_run => {
            rt.block_on(Archive::init(&dir, command_line))?.0
        }
        Err(e) => return Err(e.into()),
    };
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
