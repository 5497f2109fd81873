//! `florarch derive rollups | occupancy | growth`: a derived product recomputed in one
//! archive commit, what it wrote printed.

use super::{runtime, CliResult, DeriveCommand, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::derive::{Derivation, OccupancyParams};
use std::path::Path;

pub fn derive(cmd: &DeriveCommand, dir: &Path, opts: TxnOptions, json: bool) -> CliResult {
    match cmd {
        DeriveCommand::Growth(args) => super::growth::derive(dir, args, opts, json),
        DeriveCommand::Rollups => rollups(dir, opts, json),
        DeriveCommand::Occupancy {
            baseline_label,
            window_seconds,
            min_drop_mm,
            mad_k,
        } => {
            let params = OccupancyParams {
                baseline_label: baseline_label.clone(),
                window_seconds: *window_seconds,
                min_drop_mm: *min_drop_mm,
                mad_k: *mad_k,
            };
            occupancy(dir, params, opts, json)
        }
    }
}

fn rollups(dir: &Path, opts: TxnOptions, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let (report, version) =
        runtime()?.block_on(crate::derive::derive(&archive, &Derivation::Rollups, opts))?;
    if json {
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

fn occupancy(dir: &Path, params: OccupancyParams, opts: TxnOptions, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let d = Derivation::Occupancy(params);
    let (report, version) = runtime()?.block_on(crate::derive::derive(&archive, &d, opts))?;
    if json {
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
