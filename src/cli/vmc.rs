//! `florarch vmc ...`: grow a structure, evolve parameters.

use super::{runtime, CliResult, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::models::vmc::evolve::{Evolution, Objective, Optimizer};
use crate::models::vmc::occupancy::{Goal, Measure};
use crate::models::vmc::params::{UpdateOrder, VesselLaw};
use crate::models::vmc::search::Search;
use crate::models::vmc::{Choice, Environment, Impulse, Params, Settings, Setup};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum VmcCommand {
    /// Grow one structure with the VMC (prints modules, height, childless modules, light).
    Simulate {
        /// Parameters: a TOML or JSON file of name = value, or name=value,... over the
        /// hand-set parameters of §3.2.4 (omega_const, omega_acc, omega_light, rho_const,
        /// rho_light, alpha, beta, c, competition).
        #[arg(long, value_name = "FILE|k=v,...")]
        params: Option<String>,
        #[arg(long, value_enum, default_value_t = Environment::Uniform)]
        environment: Environment,
        /// Modules to grow to, the base included.
        #[arg(long, default_value_t = 20)]
        modules: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_enum, default_value_t = Impulse::None)]
        impulse: Impulse,
        #[command(flatten)]
        controller: ControllerArgs,
        /// Draw the grown structure into this PNG.
        #[arg(long, value_name = "F.png")]
        render: Option<PathBuf>,
        /// Write its history (which leaf grew when, with every node's readings) as a
        /// growth-event log, for `ingest growth` and `calibrate vmc`.
        #[arg(long, value_name = "F.jsonl")]
        history: Option<PathBuf>,
        /// The structure's name in the history.
        #[arg(long, default_value = "simulated")]
        structure: String,
        /// How the growing leaf is chosen: the VMC's richest, or at random (a null history).
        #[arg(long, value_enum, default_value_t = Choice::Richest)]
        choice: Choice,
    },
    /// Evolve the parameters for an objective (§3.2.3), one calibration_runs row per run.
    Evolve {
        #[arg(long, value_enum)]
        objective: Objective,
        #[arg(long, value_enum, default_value_t = Optimizer::Ga)]
        optimizer: Optimizer,
        #[arg(long, default_value_t = 20)]
        runs: usize,
        #[arg(long, default_value_t = 24)]
        generations: usize,
        #[arg(long, default_value_t = 20)]
        population: usize,
        /// Growths per genome; the genome's fitness is their minimum.
        #[arg(long, default_value_t = 3)]
        evaluations: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Impulses at the base while growing tall (low, or high: three times as strong).
        #[arg(long, value_enum, default_value_t = Impulse::Low)]
        impulse: Impulse,
        /// Worker threads (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
        /// With `--objective morphology`: the measure of the structure's 2-D occupancy.
        #[arg(long, value_enum)]
        measure: Option<Measure>,
        /// With `--objective morphology`: bring the measure near this value (module lengths,
        /// or a share) instead of maximising it.
        #[arg(long, requires = "measure")]
        target: Option<f64>,
        /// With `--objective morphology`: modules to grow to, the base included.
        #[arg(long, requires = "measure", default_value_t = 20)]
        modules: usize,
    },
}

#[derive(Debug, Args)]
pub struct ControllerArgs {
    #[arg(long, value_enum, default_value_t = VesselLaw::B)]
    pub vessel_law: VesselLaw,
    #[arg(long, value_enum, default_value_t = UpdateOrder::Sweep)]
    pub update_order: UpdateOrder,
    /// Controller steps between two growths.
    #[arg(long, default_value_t = 150)]
    pub steps_per_module: usize,
}

impl ControllerArgs {
    pub fn settings(&self) -> Settings {
        Settings {
            vessel_law: self.vessel_law,
            update_order: self.update_order,
            ..Settings::default()
        }
    }
}

pub fn dispatch(
    cmd: &VmcCommand,
    dir: &std::path::Path,
    json: bool,
    opts: TxnOptions,
) -> CliResult {
    match cmd {
        VmcCommand::Simulate {
            params,
            environment,
            modules,
            seed,
            impulse,
            controller,
            render,
            history,
            structure,
            choice,
        } => {
            let p = match params {
                Some(arg) => {
                    Params::parse(Params::HAND_SET, arg).map_err(crate::vmc::VmcError::from)?
                }
                None => Params::HAND_SET,
            };
            let setup = Setup {
                environment: *environment,
                impulse: *impulse,
                modules: *modules,
                steps_per_module: controller.steps_per_module,
                settings: controller.settings(),
            };
            let out = crate::vmc::SimulateOutputs {
                render: render.as_deref(),
                history: history.as_deref().map(|h| (h, structure.as_str())),
            };
            let (done, _) = crate::vmc::simulate(p, &setup, *seed, *choice, out)?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&done).expect("results serialise")
                );
            } else {
                let o = &done.outcome;
                println!(
                    "{} modules in {} light: height {:.3} module lengths, {} childless modules, light {:.3} at the leaves{}{} (seed {})",
                    o.modules,
                    environment,
                    o.height,
                    o.childless_modules,
                    o.light,
                    if o.collapsed { ", collapsed" } else { "" },
                    if o.blocked > 0 { format!(", {} growths blocked", o.blocked) } else { String::new() },
                    o.seed
                );
            }
            Ok(EXIT_OK)
        }
        VmcCommand::Evolve {
            objective,
            optimizer,
            runs,
            generations,
            population,
            evaluations,
            seed,
            impulse,
            threads,
            measure,
            target,
            modules,
        } => {
            let mut e = Evolution::text(*objective, *optimizer, *seed);
            e.morphology = measure.map(|measure| Goal {
                measure,
                target: *target,
                modules: *modules,
            });
            e.runs = *runs;
            e.generations = *generations;
            e.population = *population;
            e.evaluations = *evaluations;
            e.impulse = *impulse;
            if let Some(t) = threads {
                e.threads = (*t).max(1);
            }
            let archive = Archive::open(dir)?;
            let done = runtime()?.block_on(crate::vmc::evolve(&archive, &e, opts))?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&done).expect("results serialise")
                );
            } else {
                let mut best = done.best_fitness.clone();
                println!(
                    "{} runs of {} by {}: best fitness median {:.3} (min {:.3}, max {:.3}); {} growth simulations in {:.1} s",
                    e.runs,
                    crate::vmc::serde_name(&e.objective),
                    crate::vmc::serde_name(&e.optimizer),
                    crate::vmc::quantile(&mut best, 0.5),
                    best.first().copied().unwrap_or(f64::NAN),
                    best.last().copied().unwrap_or(f64::NAN),
                    done.simulations,
                    done.seconds
                );
                println!(
                    "into calibration_runs (seed {}, read archive version {}); committed archive version {}",
                    e.seed, done.archive_version_read, done.version
                );
            }
            Ok(EXIT_OK)
        }
    }
}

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
    #[arg(long, value_enum, default_value_t = Optimizer::Cmaes)]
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
    let as_of = super::parse_as_of(a.as_of.as_deref())?;
    if let Some(arg) = &a.params {
        let p = Params::parse(Params::HAND_SET, arg).map_err(crate::vmc::VmcError::from)?;
        if !(a.temperature > 0.0 && a.temperature.is_finite()) {
            return Err(super::CliError::Usage(
                "--temperature must be a positive number".into(),
            ));
        }
        let s = runtime()?.block_on(crate::vmc::calibrate::score(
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
    let done = runtime()?.block_on(crate::vmc::calibrate::calibrate(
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
            crate::vmc::serde_name(&c.search.optimizer),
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
