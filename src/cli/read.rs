//! `florarch schema | query | summary | bbox | report`: reading an archive version, the
//! rows or the page printed or written where asked.

use super::{parse_as_of, runtime, BoxArgs, CliResult, QueryArgs, EXIT_OK};
use crate::archive::Archive;
use crate::query;
use crate::schema::{SchemaSet, TableSchema};
use std::path::Path;

pub fn schema(table: Option<&str>, json: bool) -> CliResult {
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

pub fn query(dir: &Path, args: &QueryArgs, json: bool) -> CliResult {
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

pub fn summary(dir: &Path, as_of: Option<&str>, json: bool) -> CliResult {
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

pub fn bbox(dir: &Path, args: &BoxArgs, json: bool) -> CliResult {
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

pub fn report(dir: &Path, as_of: Option<&str>, days: u32, out: &Path, json: bool) -> CliResult {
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
