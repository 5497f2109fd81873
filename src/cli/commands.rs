//! The one dispatch: each command to the function that maps its arguments, calls the
//! library and prints (`archive`, `read`, `run`, `derive` and the rooms' own files).

use super::{
    archive, calibrate, derive, formation, growth, ingest, markers, read, run, vmc, Cli, CliResult,
    Command, GlobalArgs, RenderCommand,
};
use crate::archive::TxnOptions;
use std::path::Path;
use std::time::Duration;

pub fn dispatch(cli: &Cli, command_line: &str) -> CliResult {
    let g = &cli.global;
    let dir = g.archive_dir();
    let dir = dir.as_path();
    let opts = |operation: &str| txn_options(g, command_line, operation);
    let json = g.json;
    match &cli.command {
        Command::Init => archive::init(dir, command_line, json),
        Command::Schema { table } => read::schema(table.as_deref(), json),
        Command::Ingest(cmd) => ingest::ingest(dir, cmd, json, opts("ingest")),
        Command::Query(args) => read::query(dir, args, json),
        Command::Summary { as_of } => read::summary(dir, as_of.as_deref(), json),
        Command::Report { as_of, days, out } => {
            read::report(dir, as_of.as_deref(), *days, out, json)
        }
        Command::Bbox(args) => read::bbox(dir, args, json),
        Command::Log { table, max_count } => archive::log(dir, table.as_deref(), *max_count, json),
        Command::Manifest {
            as_of,
            table,
            format,
            out,
        } => archive::manifest(
            dir,
            as_of.as_deref(),
            table.as_deref(),
            format,
            out.as_deref(),
        ),
        Command::Export { dest, as_of } => {
            archive::export(dir, dest, as_of.as_deref(), command_line, json)
        }
        Command::Tag {
            name,
            as_of,
            message,
        } => archive::tag(
            dir,
            name.as_deref(),
            as_of.as_deref(),
            message.as_deref(),
            json,
        ),
        Command::Verify { as_of } => archive::verify(dir, as_of.as_deref(), json),
        Command::Compact { tables, target_mib } => {
            archive::compact(dir, tables, *target_mib, opts("compact"), json)
        }
        Command::Run(args) => run::run(cli, args, command_line),
        Command::Formation(f) => formation::dispatch(f, dir, json, opts("formation")),
        Command::Vmc(v) => vmc::dispatch(v, dir, json, opts("vmc")),
        Command::Calibrate(c) => calibrate::calibrate(c, dir, json, opts("calibrate")),
        Command::Render(r) => render(r, dir, json),
        Command::C2c {
            reference,
            compared,
            threads,
        } => growth::c2c(reference, compared, *threads, json),
        Command::M3c2(a) => growth::m3c2(a, json),
        Command::Derive(d) => derive::derive(d, dir, opts("derive"), json),
        Command::Mirror { evict, max_size } => {
            archive::mirror(dir, *evict, max_size.as_deref(), json)
        }
        Command::Repair => archive::repair(dir, opts("repair"), json),
    }
}

/// `render ...`: each picture to the room that draws it.
fn render(r: &RenderCommand, dir: &Path, json: bool) -> CliResult {
    match r {
        RenderCommand::Tracks {
            sequence,
            out,
            as_of,
        } => markers::render_tracks(dir, sequence, out, as_of.as_deref()),
        RenderCommand::BraidFit { test, out } => super::braid::render_fit(test, out, dir),
        RenderCommand::Heightmap { .. }
        | RenderCommand::Growth { .. }
        | RenderCommand::Change { .. }
        | RenderCommand::Timeline { .. } => growth::render(dir, r, json),
        _ => formation::render(r, json),
    }
}

/// The options of a command's archive commit: its operation, the command line it records
/// and how long it waits for another writer (`--lock-timeout`, 60 s by default).
fn txn_options(g: &GlobalArgs, command_line: &str, operation: &str) -> TxnOptions {
    TxnOptions {
        operation: operation.into(),
        command: command_line.to_string(),
        lock_timeout: Duration::from_secs_f64(g.lock_timeout.unwrap_or(60.0).max(0.0)),
    }
}
