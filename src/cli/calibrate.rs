//! `florarch calibrate ...`: fit the VMC to a structure's recorded growth, the braid rod to a
//! load test, creep laws to a braid's settling.

use super::vmc::ControllerArgs;
use super::{parse_as_of, runtime, CliResult, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::models::vmc::evolve::Optimizer;
use crate::models::vmc::search::Search;
use crate::models::vmc::Params;
use clap::{Args, Subcommand};

#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// Fit the VMC's parameters to a structure's recorded growth (growth_events): the
    /// controller's resources should rank the chosen leaf first. Reports the accuracy on
    /// events held out of the fit; one calibration_runs row per run.
    Vmc(CalibrateVmcArgs),
    /// Fit the braid's bending stiffness EI (large-deflection elastic rod) to a load test's
    /// marker tracks, and its residual deformation to the unloading frames.
    Braid(super::braid::LoadTestArgs),
    /// Fit creep laws (Burgers, power law; chosen by AIC) to the tip deflection over time of
    /// a braid's repeated records.
    BraidSettling(super::braid::SettlingArgs),
}

#[derive(Debug, Args)]
pub struct CalibrateVmcArgs {
    /// The structure, as its growth-event log names it.
    #[arg(long)]
    pub structure: String,
    /// Archive version, RFC 3339 time or tag to read (default: the newest).
    #[arg(long)]
    pub as_of: Option<String>,
    #[arg(long, value_parser = super::choice::<Optimizer>(), default_value = super::name(Optimizer::Cmaes))]
    pub optimizer: Optimizer,
    /// Independent runs; the best fit to the training events is reported.
    #[arg(long, default_value_t = 4)]
    pub runs: usize,
    #[arg(long, default_value_t = 100)]
    pub generations: usize,
    #[arg(long, default_value_t = 20)]
    pub population: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Share of the events held out of the fit (drawn by the seed) and scored after it.
    #[arg(long, default_value_t = 0.25)]
    pub holdout_share: f64,
    /// Score these parameters instead of fitting (nothing is written): FILE or k=v,...
    /// over the hand-set parameters.
    #[arg(long, value_name = "FILE|k=v,...")]
    pub params: Option<String>,
    /// The softmax temperature with --params.
    #[arg(long, default_value_t = 0.01)]
    pub temperature: f64,
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

pub fn calibrate(
    cmd: &CalibrateCommand,
    dir: &std::path::Path,
    json: bool,
    opts: TxnOptions,
) -> CliResult {
    let a = match cmd {
        CalibrateCommand::Vmc(a) => a,
        CalibrateCommand::Braid(b) => return super::braid::calibrate_braid(b, dir, json, opts),
        CalibrateCommand::BraidSettling(b) => {
            return super::braid::calibrate_settling(b, dir, json, opts)
        }
    };
    let c = crate::models::vmc::calibrate::Calibration {
        search: Search {
            optimizer: a.optimizer,
            generations: a.generations,
            population: a.population,
            ..Search::CALIBRATION
        },
        runs: a.runs,
        seed: a.seed,
        holdout_share: a.holdout_share,
        settings: a.controller.settings(),
        steps_per_module: a.controller.steps_per_module,
        threads: a.threads.unwrap_or_else(crate::util::cores).max(1),
    };
    let archive = Archive::open(dir)?;
    let as_of = parse_as_of(a.as_of.as_deref())?;
    if let Some(arg) = &a.params {
        let p = Params::parse(Params::HAND_SET, arg).map_err(crate::calibrate::VmcError::from)?;
        let s = runtime()?.block_on(crate::calibrate::vmc::score(
            &archive,
            &a.structure,
            &as_of,
            p,
            a.temperature,
            &c,
        ))?;
        if json {
            println!("{}", serde_json::to_string(&s).expect("results serialise"));
        } else {
            println!(
                "{}: {} events, top-1 accuracy {:.3} (held out: {:.3} of {}; chance {:.3}), mean log-likelihood {:.3} at temperature {} (archive version {})",
                s.structure,
                s.all.events,
                s.all.accuracy,
                s.held_out.accuracy,
                s.held_out.events,
                s.held_out.chance_accuracy,
                s.all.log_likelihood,
                s.temperature,
                s.archive_version_read
            );
        }
        return Ok(EXIT_OK);
    }
    let done = runtime()?.block_on(crate::calibrate::vmc::calibrate(
        &archive,
        &a.structure,
        &as_of,
        &c,
        opts,
    ))?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&done).expect("results serialise")
        );
    } else {
        println!(
            "{}: {} events; best of {} runs by {}: held-out top-1 accuracy {:.3} over {} events (chance {:.3}), held-out mean log-likelihood {:.3}, temperature {:.2e}; {} replays in {:.1} s",
            done.structure,
            done.events,
            c.runs,
            crate::calibrate::serde_name(&c.search.optimizer),
            done.held_out_accuracy,
            done.held_out_events,
            done.chance_accuracy,
            done.held_out_log_likelihood,
            done.temperature,
            done.replays,
            done.seconds
        );
        println!(
            "into calibration_runs (seed {}, read archive version {}); committed archive version {}",
            c.seed, done.archive_version_read, done.version
        );
    }
    Ok(EXIT_OK)
}
