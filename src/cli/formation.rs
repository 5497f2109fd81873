//! `florarch formation ...`: run the formation-space models and print or archive the results.

use super::{parse_as_of, runtime, CliError, CliResult};
use super::{FormationCommand, RenderCommand, RuleArgs, SetupArgs, EXIT_OK};
use crate::archive::{Archive, ArchiveError, Txn, TxnOptions};
use crate::formation::{self, Experiment};
use crate::models::ca::{Rule, Tie};
use crate::models::phase;

/// `3`, `2..5` (inclusive) or `2,3,5`.
fn parse_set<T: std::str::FromStr + Copy + PartialOrd + Into<u64> + TryFrom<u64>>(
    text: &str,
    what: &str,
) -> Result<Vec<T>, CliError> {
    let bad = || {
        CliError::Usage(format!(
            "--{what} '{text}' is not a number, a range like 2..5 or a list like 2,3,5"
        ))
    };
    let num = |t: &str| t.trim().parse::<T>().map_err(|_| bad());
    if let Some((a, b)) = text.split_once("..") {
        let (a, b): (u64, u64) = (num(a)?.into(), num(b)?.into());
        if a > b {
            return Err(bad());
        }
        return (a..=b).map(|v| T::try_from(v).map_err(|_| bad())).collect();
    }
    text.split(',').map(num).collect()
}

pub fn dispatch(
    cmd: &FormationCommand,
    dir: &std::path::Path,
    json: bool,
    opts: TxnOptions,
) -> CliResult {
    match cmd {
        FormationCommand::Evaluate {
            raster,
            states,
            radius,
            as_of,
        } => evaluate(dir, raster, *states, *radius, as_of.as_deref(), json),
        FormationCommand::Enumerate {
            width,
            height,
            states,
            radius,
            tie,
            rule,
        } => {
            let r = rule_of(*states, *radius, *tie, rule)?;
            let p = phase::enumerate(*width, *height, r).map_err(CliError::Usage)?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&p).expect("phase spaces serialise")
                );
            } else {
                println!(
                    "{}x{} grid, {} states, radius {}: {} configurations, {} attractors ({} fixed points; by period {:?}), {} Garden of Eden",
                    width, height, states, radius, p.configurations, p.attractors, p.fixed_points, p.cycles_by_period, p.garden_of_eden
                );
                println!(
                    "basin sizes: {:?}",
                    &p.basin_sizes[..p.basin_sizes.len().min(20)]
                );
                println!("by boundary length (4-adjacent differing pairs):");
                for (b, g) in &p.by_boundary_pairs {
                    println!(
                        "  {b:>4}: {:>10} configurations, {:>6} fixed points, {:>10} Garden of Eden, in {} basins",
                        g.configurations, g.fixed_points, g.garden_of_eden, g.basins
                    );
                }
            }
            Ok(EXIT_OK)
        }
        FormationCommand::Simulate { setups, runs, init } => {
            let mut e = experiment(setups, *runs)?;
            if let Some(p) = init {
                let states = e.states.iter().copied().min().unwrap_or(2);
                e.init = Some(formation::raster::read(p, states).map_err(CliError::Usage)?);
            }
            let archive = Archive::open(dir)?;
            let results = e.run();
            let estimates = formation::estimates(&results);
            let version = runtime()?.block_on(async {
                let mut txn = Txn::begin(&archive, opts).await?;
                let schema = txn.schemas().get("formation_runs")?.arrow_schema();
                let batch = formation::batch(&results, schema, txn.run_id(), None)
                    .map_err(|e| ArchiveError::delta("formation_runs", e))?;
                txn.append_derived("formation_runs", batch).await?;
                Ok::<_, ArchiveError>(txn.commit().await?.version)
            })?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({"version": version, "runs": results.len(), "estimates": estimates})
                );
            } else {
                println!(
                    "{:>6} {:>6} {:<24} {:>6} {:>12} {:>10}",
                    "states", "radius", "characteristic", "runs", "mean", "sd"
                );
                for x in &estimates {
                    println!(
                        "{:>6} {:>6} {:<24} {:>6} {:>12.3} {:>10.3}",
                        x.states, x.radius, x.characteristic, x.runs, x.mean, x.sd
                    );
                }
                println!(
                    "{} runs into formation_runs; committed archive version {version}",
                    results.len()
                );
            }
            Ok(EXIT_OK)
        }
    }
}

pub fn render(cmd: &RenderCommand, json: bool) -> CliResult {
    let RenderCommand::Ca { setups, scale, out } = cmd else {
        unreachable!("dispatched by kind")
    };
    let e = experiment(setups, 1)?;
    let grids = e.final_grids();
    let rows: Vec<Vec<(crate::models::ca::Grid, u8)>> = e
        .states
        .iter()
        .map(|&s| {
            grids
                .iter()
                .filter(|(r, _)| r.states == s)
                .map(|(r, g)| (g.clone(), r.states))
                .collect()
        })
        .collect();
    std::fs::create_dir_all(out).map_err(|e| CliError::Usage(format!("{}: {e}", out.display())))?;
    let mut written = Vec::new();
    for (name, boundaries) in [("ca_contact_sheet.png", false), ("ca_boundaries.png", true)] {
        let path = out.join(name);
        formation::render::sheet(&rows, *scale, boundaries)
            .save(&path)
            .map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
        written.push(path.display().to_string());
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"written": written, "seed": e.seed})
        );
    } else {
        for w in written {
            println!("{w}");
        }
    }
    Ok(EXIT_OK)
}

fn evaluate(
    dir: &std::path::Path,
    raster: &std::path::Path,
    states: u8,
    radius: u32,
    as_of: Option<&str>,
    json: bool,
) -> CliResult {
    let g = formation::raster::read(raster, states).map_err(CliError::Usage)?;
    let c = crate::models::characteristics::characteristics(&g, states, true);
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let sql = format!(
        "SELECT heterogeneity, largest_open_area, marching_squares_length, width, height FROM formation_runs WHERE states = {states} AND radius = {radius}"
    );
    let plans = runtime()?.block_on(crate::query::plan(&snapshot, &sql))?;
    let df = crate::query::execute(&plans, &sql, &[])?;
    let col_f = |n: &str| -> Vec<Option<f64>> {
        df.column(n)
            .ok()
            .and_then(|c| c.cast(&polars::prelude::DataType::Float64).ok())
            .map(|c| c.f64().map(|ca| ca.iter().collect()).unwrap_or_default())
            .unwrap_or_default()
    };
    let (het, open, ms, w, h) = (
        col_f("heterogeneity"),
        col_f("largest_open_area"),
        col_f("marching_squares_length"),
        col_f("width"),
        col_f("height"),
    );
    let runs: Vec<formation::evaluate::RunPoint> = (0..het.len())
        .filter_map(|i| {
            let cells = w[i]? * h[i]?;
            Some((het[i]?, open[i]? / cells, ms[i].map(|m| m / cells)))
        })
        .collect();
    if runs.is_empty() {
        return Err(CliError::Usage(format!(
            "formation_runs holds no runs with {states} states and radius {radius} at archive version {}; run `florarch formation simulate` first",
            snapshot.version()
        )));
    }
    let placements = formation::evaluate::place(&c, g.cells.len(), &runs);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "raster": raster.display().to_string(), "width": g.width, "height": g.height,
                "states": states, "radius": radius, "archive_version_read": snapshot.version(),
                "characteristics": c, "placements": placements,
            })
        );
    } else {
        println!(
            "{} ({}x{}) against {} runs of {states} states, radius {radius} (archive version {}):",
            raster.display(),
            g.width,
            g.height,
            runs.len(),
            snapshot.version()
        );
        for p in &placements {
            println!(
                "  {:<20} {:>10.4}   runs {:>10.4} ± {:<8.4} z {:>7}   percentile {:>5.1}",
                p.characteristic,
                p.value,
                p.mean,
                p.sd,
                p.z.map(|z| format!("{z:.2}")).unwrap_or_else(|| "-".into()),
                p.percentile
            );
        }
    }
    Ok(EXIT_OK)
}

/// The experiment a command's setup options describe.
fn experiment(a: &SetupArgs, runs: usize) -> Result<Experiment, CliError> {
    let e = Experiment {
        states: parse_set::<u8>(&a.states, "states")?,
        radii: parse_set::<u32>(&a.radius, "radius")?,
        size: a.size,
        steps: a.steps,
        runs,
        seed: a.seed,
        neighbourhood: a.rule.neighbourhood,
        counting: a.rule.counting,
        boundary: a.rule.boundary,
        tie: a.tie,
        init: None,
    };
    if e.states.iter().any(|&s| !(2..=32).contains(&s))
        || e.radii.iter().any(|&r| r > MAX_RADIUS)
        || e.size == 0
        || runs == 0
    {
        return Err(CliError::Usage(format!(
            "--states must be 2 to 32, --radius at most {MAX_RADIUS}, --size and --runs 1 or more"
        )));
    }
    Ok(e)
}

/// Windows wider than this are not useful and would only take long.
const MAX_RADIUS: u32 = 64;

fn rule_of(states: u8, radius: u32, tie: Tie, r: &RuleArgs) -> Result<Rule, CliError> {
    if states < 2 || radius > MAX_RADIUS {
        return Err(CliError::Usage(format!(
            "--states must be 2 or more and --radius at most {MAX_RADIUS}"
        )));
    }
    Ok(Rule {
        states,
        radius,
        neighbourhood: r.neighbourhood,
        counting: r.counting,
        boundary: r.boundary,
        tie,
    })
}
