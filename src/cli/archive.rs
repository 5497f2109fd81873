//! `florarch init | log | tag | manifest | export | verify | compact | mirror | repair`: the
//! archive's own commands, results printed.

use super::{parse_as_of, runtime, CliError, CliResult, EXIT_OK, EXIT_REJECTED};
use crate::archive::{tags, Archive, TxnOptions};
use std::path::Path;

pub fn init(dir: &Path, command_line: &str, json: bool) -> CliResult {
    let (archive, created) = runtime()?.block_on(Archive::init(dir, command_line))?;
    let head = archive.head()?;
    if json {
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

pub fn log(dir: &Path, table: Option<&str>, max_count: Option<usize>, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let entries = archive.history(table, max_count)?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&entries).expect("log entries serialise")
        );
        return Ok(EXIT_OK);
    }
    for e in &entries {
        let rows: Vec<String> = e.rows.iter().map(|(t, n)| format!("{t}+{n}")).collect();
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
            if e.tags.is_empty() {
                String::new()
            } else {
                format!("  [tag {}]", e.tags.join(", "))
            }
        );
    }
    Ok(EXIT_OK)
}

/// `tag NAME`: names a version; `tag`: lists the tags.
pub fn tag(
    dir: &Path,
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

pub fn manifest(
    dir: &Path,
    as_of: Option<&str>,
    table: Option<&str>,
    format: &str,
    out: Option<&Path>,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let as_of = parse_as_of(as_of)?;
    let m = runtime()?.block_on(crate::archive::manifest::manifest(&archive, &as_of, table))?;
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
        match out {
            Some(path) => crate::archive::manifest::write_json(&m, path)?,
            None => println!(
                "{}",
                serde_json::to_string(&m).expect("manifests serialise")
            ),
        }
        eprintln!(
            "florarch: archive version {}: {} tables, {files} files",
            m.archive_version,
            m.tables.len()
        );
    }
    Ok(EXIT_OK)
}

pub fn export(
    dir: &Path,
    dest: &Path,
    as_of: Option<&str>,
    command_line: &str,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let as_of = parse_as_of(as_of)?;
    let r = runtime()?.block_on(crate::archive::export::export(
        &archive,
        &as_of,
        dest,
        command_line,
    ))?;
    if json {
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

pub fn verify(dir: &Path, as_of: Option<&str>, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let as_of = parse_as_of(as_of)?;
    let report = runtime()?.block_on(crate::archive::verify::verify(&archive, &as_of))?;
    if json {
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
            if report.problems.is_empty() {
                "all files intact".to_string()
            } else {
                format!("{} problem(s)", report.problems.len())
            }
        );
    }
    Ok(if report.problems.is_empty() {
        EXIT_OK
    } else {
        EXIT_REJECTED
    })
}

pub fn compact(
    dir: &Path,
    tables: &[String],
    target_mib: u64,
    opts: TxnOptions,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let report = runtime()?.block_on(crate::archive::compact(
        &archive,
        tables,
        target_mib << 20,
        opts,
    ))?;
    if json {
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

pub fn mirror(dir: &Path, evict: bool, max_size: Option<&str>, json: bool) -> CliResult {
    let (r, usage) = crate::archive::remote::mirror(&dir.to_string_lossy(), evict, max_size)?;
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

pub fn repair(dir: &Path, opts: TxnOptions, json: bool) -> CliResult {
    // In a bucket, what it lost or holds damaged is put back first (from this machine's
    // mirror, where that holds good copies), and said before the repair commit, which fails
    // on what could not be put back.
    let bucket = Archive::restore_bucket(dir)?.unwrap_or_default();
    if !json {
        for f in &bucket.restored {
            println!("restored {f} in the bucket from this machine's mirror");
        }
        for (f, why) in &bucket.cannot {
            println!("cannot restore {f}: {why}");
        }
    }
    let archive = Archive::open(dir)?;
    let repaired = runtime()?.block_on(crate::archive::repair(&archive, opts))?;
    let done = crate::archive::Repaired {
        repaired,
        restored: bucket.restored,
        cannot_restore: bucket.cannot,
    };
    if json {
        println!(
            "{}",
            serde_json::to_string(&done).expect("reports serialise")
        );
    } else if done.repaired.is_empty() && done.restored.is_empty() && done.cannot_restore.is_empty()
    {
        println!("nothing to repair");
    } else {
        for r in &done.repaired {
            println!("{r}");
        }
    }
    Ok(if done.cannot_restore.is_empty() {
        EXIT_OK
    } else {
        EXIT_REJECTED
    })
}
