//! `florarch formation ...`: run the formation-space models and print or archive the results.

use super::{parse_as_of, runtime, CliError, CliResult};
use super::{RenderCommand, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::formation::runs::MAX_RADIUS;
use crate::formation::{self, Experiment};
use crate::models::ca::{Rule, Tie};
use crate::models::phase;
use crate::render::formation::{Output, Picture};
use clap::{Args, Subcommand};
use std::path::PathBuf;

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
            site,
            timestep,
            states,
            radius,
            as_of,
        } => {
            let source = match (raster, site, timestep) {
                (Some(r), _, _) => Evaluated::Raster(r),
                (None, Some(site), Some(timestep)) => {
                    if *states != 2 {
                        return Err(CliError::Usage(
                            "--states: recorded growth is a binary raster (2 states)".into(),
                        ));
                    }
                    Evaluated::Recorded {
                        site,
                        timestep: *timestep,
                        opts,
                    }
                }
                _ => {
                    return Err(CliError::Usage(
                        "give a raster or --site and --timestep".into(),
                    ))
                }
            };
            evaluate(dir, source, *states, *radius, as_of.as_deref(), json)
        }
        FormationCommand::Enumerate {
            width,
            height,
            states,
            radius,
            tie,
            rule,
        } => {
            let r = rule_of(*states, *radius, *tie, rule)?;
            let p = phase::enumerate(*width, *height, r)?;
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
                e.init = Some(crate::models::formation::raster::read(p, states)?);
            }
            let archive = Archive::open(dir)?;
            let done = runtime()?.block_on(formation::simulate(&archive, &e, opts))?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&done).expect("results serialise")
                );
            } else {
                println!(
                    "{:>6} {:>6} {:<24} {:>6} {:>12} {:>10}",
                    "states", "radius", "characteristic", "runs", "mean", "sd"
                );
                for x in &done.estimates {
                    println!(
                        "{:>6} {:>6} {:<24} {:>6} {:>12.3} {:>10.3}",
                        x.states, x.radius, x.characteristic, x.runs, x.mean, x.sd
                    );
                }
                println!(
                    "{} runs ({} updates in {:.3} s) into formation_runs (seed {}); committed archive version {}",
                    done.runs, done.steps_computed, done.simulate_seconds, done.seed, done.version
                );
            }
            Ok(EXIT_OK)
        }
    }
}

pub fn render(cmd: &RenderCommand, json: bool) -> CliResult {
    let RenderCommand::Ca {
        setups,
        scale,
        out,
        boundaries,
    } = cmd
    else {
        unreachable!("dispatched by kind")
    };
    let e = experiment(setups, 1)?;
    let picture = if *boundaries {
        Picture::Boundaries
    } else {
        Picture::ContactSheet
    };
    let out = match super::one_picture(out) {
        true => Output::File(out.clone(), picture),
        false if *boundaries => {
            return Err(CliError::Usage(format!(
                "--boundaries chooses the one picture of --out FILE.png; the folder {} gets both",
                out.display()
            )))
        }
        false => Output::Folder(out.clone()),
    };
    let written = crate::render::formation::render_ca(&e, *scale, &out)?;
    if json {
        println!(
            "{}",
            serde_json::json!({"written": written, "seed": e.seed})
        );
    } else {
        for w in written {
            println!("{}", w.display());
        }
    }
    Ok(EXIT_OK)
}

/// What `formation evaluate` places: a raster file, or a site's recorded growth.
enum Evaluated<'a> {
    Raster(&'a std::path::Path),
    Recorded {
        site: &'a str,
        timestep: i32,
        opts: TxnOptions,
    },
}

fn evaluate(
    dir: &std::path::Path,
    source: Evaluated<'_>,
    states: u8,
    radius: u32,
    as_of: Option<&str>,
    json: bool,
) -> CliResult {
    let archive = Archive::open(dir)?;
    let snapshot = archive.snapshot(&parse_as_of(as_of)?)?;
    let rt = runtime()?;
    let (ev, shown, written) = match source {
        Evaluated::Raster(raster) => {
            let g = crate::models::formation::raster::read(raster, states)?;
            let ev = rt.block_on(formation::evaluate(&snapshot, &g, states, radius))?;
            (ev, raster.display().to_string(), None)
        }
        Evaluated::Recorded {
            site,
            timestep,
            opts,
        } => {
            let (ev, version) = rt.block_on(formation::runs::place_recorded(
                &archive, &snapshot, site, timestep, radius, opts,
            ))?;
            (
                ev,
                format!("site {site}, timestep {timestep}"),
                Some(version),
            )
        }
    };
    if json {
        let mut v = serde_json::to_value(&ev).expect("evaluations serialise");
        v["raster"] = shown.clone().into();
        if let Some(w) = written {
            v["version"] = w.into();
        }
        println!("{v}");
    } else {
        let tag = ev
            .tag_read
            .as_deref()
            .map(|t| format!(", tag {t}"))
            .unwrap_or_default();
        println!(
            "{} ({}x{}) against {} runs of {states} states, radius {radius} (archive version {}{tag}):",
            shown,
            ev.width,
            ev.height,
            ev.runs,
            ev.archive_version_read
        );
        for p in &ev.placements {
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
        if let Some(m) = &ev.morphology {
            println!("  the timestep's voxels in 3-D (§3.3, growth_metrics morph_*):");
            for (name, v) in m {
                let v = v.map(|v| format!("{v:.6}")).unwrap_or_else(|| "-".into());
                println!("    {name:<24} {v:>14}");
            }
        }
        if let Some(w) = written {
            println!("written to growth_placements: committed archive version {w}");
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
        stop_at_steady: !a.run_to_limit,
        threads: a.threads.unwrap_or_else(crate::util::cores),
    };
    e.check()
        .map_err(|err| CliError::Usage(format!("--{err}")))?;
    Ok(e)
}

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

// The arguments of `florarch formation`.

/// The setups of a formation experiment (simulate, render ca).
#[derive(Debug, Args, Clone)]
pub struct SetupArgs {
    /// States: a number, a range 2..5, or a list 2,3,5.
    #[arg(long, default_value = "2..5")]
    pub states: String,
    /// Radii: a number, a range 1..5, or a list.
    #[arg(long, default_value = "1..5")]
    pub radius: String,
    /// Grid edge in cells (square grids).
    #[arg(long, default_value_t = 100)]
    pub size: usize,
    /// Updates at most per run (a run stops at its steady state).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Run every run to --steps, past its steady state.
    #[arg(long)]
    pub run_to_limit: bool,
    /// Threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of the experiment; every run's own seed is derived from it and stored.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_parser = super::choice::<crate::models::ca::Tie>(), default_value = super::name(crate::models::ca::Tie::Random))]
    pub tie: crate::models::ca::Tie,
    #[command(flatten)]
    pub rule: RuleArgs,
}

/// The options shared by the formation commands: the rule's variants.
#[derive(Debug, Args, Clone)]
pub struct RuleArgs {
    #[arg(long, value_parser = super::choice::<crate::models::ca::Neighbourhood>(), default_value = super::name(crate::models::ca::Neighbourhood::Moore))]
    pub neighbourhood: crate::models::ca::Neighbourhood,
    /// Windows wider than the grid: wrap counts a cell once per offset reaching it (PyCX),
    /// distinct once.
    #[arg(long, value_parser = super::choice::<crate::models::ca::Counting>(), default_value = super::name(crate::models::ca::Counting::Wrap))]
    pub counting: crate::models::ca::Counting,
    #[arg(long, value_parser = super::choice::<crate::models::ca::Boundary>(), default_value = super::name(crate::models::ca::Boundary::Periodic))]
    pub boundary: crate::models::ca::Boundary,
}

#[derive(Debug, Subcommand)]
pub enum FormationCommand {
    /// Runs of every setup (states x radius) from seeded random grids, into formation_runs,
    /// with the attractor estimate of each characteristic per setup.
    Simulate {
        #[command(flatten)]
        setups: SetupArgs,
        /// Runs per setup.
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Start every run from this raster (text grid or greyscale PNG) instead of a random grid.
        #[arg(long, value_name = "RASTER")]
        init: Option<PathBuf>,
    },
    /// Place a raster's characteristics (e.g. a recorded occupancy raster) against the runs of
    /// one setup in formation_runs: percentile and z-score per characteristic.
    Evaluate {
        /// Text grid (integers per row) or greyscale PNG.
        #[arg(required_unless_present = "site", conflicts_with = "site")]
        raster: Option<PathBuf>,
        /// Recorded growth instead of a raster: the occupancy raster of this site's height
        /// map (`derive growth`), written to growth_placements with the version read.
        #[arg(long, requires = "timestep")]
        site: Option<String>,
        /// The timestep of --site.
        #[arg(long, requires = "site")]
        timestep: Option<i32>,
        #[arg(long, default_value_t = 2)]
        states: u8,
        #[arg(long, default_value_t = 1)]
        radius: u32,
        /// Archive version, RFC 3339 time or tag of the runs to compare with (default: newest).
        #[arg(long, value_name = "VERSION|TIME|TAG")]
        as_of: Option<String>,
    },
    /// The whole phase space of a small automaton: attractors, basins, Garden of Eden, and
    /// the configurations grouped by boundary length.
    Enumerate {
        #[arg(long)]
        width: usize,
        #[arg(long)]
        height: usize,
        #[arg(long, default_value_t = 2)]
        states: u8,
        #[arg(long, default_value_t = 1)]
        radius: u32,
        #[arg(long, value_parser = super::choice::<crate::models::ca::Tie>(), default_value = super::name(crate::models::ca::Tie::Keep))]
        tie: crate::models::ca::Tie,
        #[command(flatten)]
        rule: RuleArgs,
    },
}
