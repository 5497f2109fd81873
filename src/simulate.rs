//! `florarch vmc simulate`: one structure grown by the VMC (§3.2) to files, no archive: its
//! outcome, a picture, and its history as a growth-event log that `ingest growth` reads.

use crate::models::vmc::{grow_with, Choice, Environment, Grown, Outcome, Params, Setup};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The command cannot run as given.
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {message}")]
    Output { path: String, message: String },
}

/// What `vmc simulate` grew.
#[derive(Debug, Clone, Serialize)]
pub struct Simulated {
    #[serde(flatten)]
    pub outcome: Outcome,
    pub environment: Environment,
    pub params: Params,
    pub setup: Setup,
}

/// Where `vmc simulate` writes what it grew, besides its outcome.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimulateOutputs<'a> {
    /// A picture of the structure.
    pub render: Option<&'a Path>,
    /// Its history as a growth-event log, and the structure's name in it.
    pub history: Option<(&'a Path, &'a str)>,
}

/// Grows one structure, choosing leaves by `choice`; writes `out`.
pub fn simulate(
    params: Params,
    setup: &Setup,
    seed: u64,
    choice: Choice,
    out: SimulateOutputs,
) -> Result<(Simulated, Grown), SimulateError> {
    if setup.modules < 1 {
        return Err(SimulateError::Invalid("--modules must be 1 or more".into()));
    }
    if let Some((_, name)) = out.history {
        crate::util::check_partition_name(name)
            .map_err(|e| SimulateError::Invalid(format!("--structure {e}")))?;
    }
    let grown = grow_with(params, setup, seed, choice, out.history.is_some());
    if let Some(path) = out.render {
        crate::render::save_png(
            &crate::render::vmc::structure(&grown, setup.environment),
            path,
        )
        .map_err(|e| SimulateError::Output {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
    }
    if let Some((path, name)) = out.history {
        write_history(path, name, &grown)?;
    }
    let simulated = Simulated {
        outcome: grown.outcome.clone(),
        environment: setup.environment,
        params,
        setup: *setup,
    };
    Ok((simulated, grown))
}

/// A grown structure's events as a growth-event log (one JSON object per line).
fn write_history(path: &Path, structure: &str, grown: &Grown) -> Result<(), SimulateError> {
    use std::io::Write;
    let fail = |e: std::io::Error| SimulateError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(fail)?);
    for e in crate::models::vmc::history::events_of(structure, grown) {
        serde_json::to_writer(&mut w, &e).map_err(|e| fail(e.into()))?;
        w.write_all(b"\n").map_err(fail)?;
    }
    w.flush().map_err(fail)
}
