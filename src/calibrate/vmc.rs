//! `florarch calibrate vmc`: a structure's recorded growth (`growth_events` at a pinned
//! archive version) replayed through the VMC, its parameters fitted to the choices, one
//! `calibration_runs` row per run in one archive commit; or given parameters scored.

use super::{serde_name, VmcError};
use crate::archive::{Archive, AsOf, Snapshot, TxnOptions};
use crate::models::vmc::calibrate::{self, assess, held_out, Assessment, Calibration, Fitted};
use crate::models::vmc::history::{GrowthEvent, GrowthOutcome, NodeRecord, Replay};
use crate::models::vmc::Params;
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use polars::prelude::DataFrame;
use serde::Serialize;
use std::sync::Arc;

/// What a calibration found and committed.
#[derive(Debug, Clone, Serialize)]
pub struct Calibrated {
    pub structure: String,
    pub events: usize,
    pub version: u64,
    pub archive_version_read: u64,
    pub tag_read: Option<String>,
    pub calibration: Calibration,
    /// The run with the best fit to the training events.
    pub best_run: usize,
    pub best_params: Params,
    pub temperature: f64,
    pub train_log_likelihood: f64,
    pub held_out_events: usize,
    pub held_out_accuracy: f64,
    pub held_out_log_likelihood: f64,
    pub chance_accuracy: f64,
    pub replays: usize,
    pub seconds: f64,
    pub runs: Vec<Fitted>,
}

/// How given parameters predict a structure's history (nothing is written).
#[derive(Debug, Clone, Serialize)]
pub struct Scored {
    pub structure: String,
    pub archive_version_read: u64,
    pub tag_read: Option<String>,
    pub params: Params,
    pub temperature: f64,
    pub all: Assessment,
    pub held_out: Assessment,
}

/// The history of `structure` in `snapshot`, checked and ready to replay.
pub async fn load_history(snapshot: &Snapshot, structure: &str) -> Result<Replay, VmcError> {
    crate::util::check_partition_name(structure)
        .map_err(|e| VmcError::Invalid(format!("--structure {e}")))?;
    let sql = format!(
        "SELECT event, ts_ns, step, node, parent, acc, light, chosen, outcome FROM growth_events \
         WHERE structure = '{}' ORDER BY event, node",
        structure.replace('\'', "''")
    );
    let df = crate::query::sql(snapshot, &sql)
        .await
        .map_err(|e| VmcError::Invalid(e.to_string()))?;
    if df.height() == 0 {
        return Err(VmcError::Invalid(format!(
            "no growth events of structure '{structure}' in archive version {} (ingest its log with `florarch ingest growth`)",
            snapshot.version()
        )));
    }
    let events = events_of_frame(structure, &df).map_err(|e| VmcError::Invalid(e.to_string()))?;
    Replay::new(&events).map_err(|e| VmcError::Invalid(e.to_string()))
}

fn events_of_frame(
    structure: &str,
    df: &DataFrame,
) -> polars::prelude::PolarsResult<Vec<GrowthEvent>> {
    let ints = |n: &str| crate::query::int_values(df, n);
    let floats = |n: &str| crate::query::float_values(df, n);
    let (event, ts, step, node, parent) = (
        ints("event")?,
        ints("ts_ns")?,
        ints("step")?,
        ints("node")?,
        ints("parent")?,
    );
    let (acc, light) = (floats("acc")?, floats("light")?);
    let chosen: Vec<Option<bool>> = df.column("chosen")?.bool()?.iter().collect();
    let outcome: Vec<Option<String>> = df
        .column("outcome")?
        .str()?
        .iter()
        .map(|s| s.map(String::from))
        .collect();
    let mut events: Vec<GrowthEvent> = vec![];
    for i in 0..df.height() {
        let e = event[i].unwrap_or(-1) as u32;
        if events.last().is_none_or(|last| last.event != e) {
            events.push(GrowthEvent {
                structure: structure.to_string(),
                event: e,
                ts_ns: ts[i],
                step: step[i],
                leaf: u32::MAX,
                outcome: outcome[i]
                    .as_deref()
                    .and_then(GrowthOutcome::parse)
                    .unwrap_or(GrowthOutcome::Grew),
                nodes: vec![],
            });
        }
        let last = events.last_mut().expect("pushed above");
        let n = node[i].unwrap_or(-1) as u32;
        if chosen[i] == Some(true) {
            last.leaf = n;
        }
        last.nodes.push(NodeRecord {
            node: n,
            parent: parent[i].map(|p| p as u32),
            acc: acc[i],
            light: light[i].unwrap_or(f64::NAN),
        });
    }
    Ok(events)
}

/// Fits `c` to the history of `structure` as of `as_of`; commits one row per run.
pub async fn calibrate(
    archive: &Archive,
    structure: &str,
    as_of: &AsOf,
    c: &Calibration,
    opts: TxnOptions,
) -> Result<Calibrated, VmcError> {
    if c.runs == 0 || c.search.generations == 0 || c.search.population < 2 {
        return Err(VmcError::Invalid(
            "--runs and --generations must be 1 or more, --population 2 or more".into(),
        ));
    }
    if !(0.0..1.0).contains(&c.holdout_share) {
        return Err(VmcError::Invalid(
            "--holdout-share must be in [0, 1)".into(),
        ));
    }
    let snapshot = archive.snapshot(as_of)?;
    let replay = load_history(&snapshot, structure).await?;
    let started = std::time::Instant::now();
    let runs = calibrate::calibrate(&replay, c);
    let seconds = started.elapsed().as_secs_f64();
    let best = runs
        .iter()
        .max_by(|a, b| {
            a.train
                .log_likelihood
                .total_cmp(&b.train.log_likelihood)
                .then(b.run.cmp(&a.run))
        })
        .expect("one run or more")
        .clone();
    let (read, tag) = (snapshot.version(), snapshot.tag().map(String::from));
    let version = super::commit_calibration_runs(archive, opts, |schema, run_id| {
        rows(
            &runs,
            c,
            structure,
            replay.events(),
            schema,
            run_id,
            read,
            tag.as_deref(),
        )
    })
    .await?;
    Ok(Calibrated {
        structure: structure.to_string(),
        events: replay.events(),
        version,
        archive_version_read: read,
        tag_read: tag,
        calibration: *c,
        best_run: best.run,
        best_params: best.params,
        temperature: best.temperature,
        train_log_likelihood: best.train.log_likelihood,
        held_out_events: best.held_out.events,
        held_out_accuracy: best.held_out.accuracy,
        held_out_log_likelihood: best.held_out.log_likelihood,
        chance_accuracy: best.held_out.chance_accuracy,
        replays: runs.iter().map(|r| r.replays).sum(),
        seconds,
        runs,
    })
}

/// Scores `params` on the history of `structure`: all events, and those `c` holds out.
pub async fn score(
    archive: &Archive,
    structure: &str,
    as_of: &AsOf,
    params: Params,
    temperature: f64,
    c: &Calibration,
) -> Result<Scored, VmcError> {
    if !(temperature > 0.0 && temperature.is_finite()) {
        return Err(VmcError::Invalid(
            "--temperature must be a positive number".into(),
        ));
    }
    let snapshot = archive.snapshot(as_of)?;
    let replay = load_history(&snapshot, structure).await?;
    let choices = replay.replay(params, c.settings, c.steps_per_module);
    Ok(Scored {
        structure: structure.to_string(),
        archive_version_read: snapshot.version(),
        tag_read: snapshot.tag().map(String::from),
        params,
        temperature,
        all: assess(&choices, temperature, |_| true),
        held_out: assess(&choices, temperature, |e| {
            held_out(c.seed, e, c.holdout_share)
        }),
    })
}

#[allow(clippy::too_many_arguments)]
fn rows(
    runs: &[Fitted],
    c: &Calibration,
    structure: &str,
    events: usize,
    schema: arrow::datatypes::SchemaRef,
    run_id: &str,
    read: u64,
    tag: Option<&str>,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let n = runs.len();
    let strings = |v: Vec<String>| -> ArrayRef { Arc::new(StringArray::from(v)) };
    let setup = serde_json::json!({ "structure": structure, "events": events, "calibration": c })
        .to_string();
    let params = |f: &Fitted| {
        let mut v = serde_json::to_value(f.params).expect("parameters serialise");
        v["temperature"] = f.temperature.into();
        v.to_string()
    };
    let trajectory = |f: &Fitted| {
        serde_json::json!({
            "best_by_generation": f.best_by_generation,
            "mean_by_generation": f.mean_by_generation,
            "train": { "events": f.train.events, "accuracy": f.train.accuracy, "log_likelihood": f.train.log_likelihood },
            "held_out": { "events": f.held_out.events, "accuracy": f.held_out.accuracy, "log_likelihood": f.held_out.log_likelihood, "chance_accuracy": f.held_out.chance_accuracy },
        })
        .to_string()
    };
    let columns: Vec<ArrayRef> = vec![
        strings(vec!["vmc".into(); n]),
        strings(vec![run_id.to_string(); n]),
        strings(runs.iter().map(params).collect()),
        Arc::new(Float64Array::from(
            runs.iter()
                .map(|r| Some(r.train.log_likelihood))
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(
            runs.iter().map(|r| r.seed as i64).collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(vec![read as i64; n])),
        strings(vec!["replay".into(); n]),
        strings(vec![serde_name(&c.search.optimizer); n]),
        Arc::new(Int32Array::from(
            runs.iter().map(|r| Some(r.run as i32)).collect::<Vec<_>>(),
        )),
        Arc::new(Int64Array::from(
            runs.iter()
                .map(|r| Some(r.replays as i64))
                .collect::<Vec<_>>(),
        )),
        strings(vec![setup; n]),
        strings(runs.iter().map(trajectory).collect()),
        Arc::new(StringArray::from(vec![tag; n])),
    ];
    RecordBatch::try_new(schema, columns)
}
