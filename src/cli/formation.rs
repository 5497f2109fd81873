//! `florarch formation ...`: run the formation-space models and print or archive the results.

use super::commands::{runtime, CliError, CliResult};
use super::{FormationCommand, RuleArgs, EXIT_OK};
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
        FormationCommand::Simulate {
            states,
            radius,
            size,
            steps,
            runs,
            seed,
            tie,
            rule,
        } => {
            let e = Experiment {
                states: parse_set::<u8>(states, "states")?,
                radii: parse_set::<u32>(radius, "radius")?,
                size: *size,
                steps: *steps,
                runs: *runs,
                seed: *seed,
                neighbourhood: rule.neighbourhood,
                counting: rule.counting,
                boundary: rule.boundary,
                tie: *tie,
            };
            if e.states.iter().any(|&s| s < 2) || *size == 0 || *runs == 0 {
                return Err(CliError::Usage(
                    "--states must be 2 or more, --size and --runs 1 or more".into(),
                ));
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

fn rule_of(states: u8, radius: u32, tie: Tie, r: &RuleArgs) -> Result<Rule, CliError> {
    if states < 2 {
        return Err(CliError::Usage("--states must be 2 or more".into()));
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
