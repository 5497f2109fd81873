//! `florarch vmc ...`: grow a structure, evolve parameters.

use super::{runtime, CliResult, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::models::vmc::evolve::{Evolution, Objective, Optimizer};
use crate::models::vmc::occupancy::{Goal, Measure};
use crate::models::vmc::params::{UpdateOrder, VesselLaw};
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
        #[arg(long, value_parser = super::choice::<Environment>(), default_value = super::name(Environment::Uniform))]
        environment: Environment,
        /// Modules to grow to, the base included.
        #[arg(long, default_value_t = 20)]
        modules: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_parser = super::choice::<Impulse>(), default_value = super::name(Impulse::None))]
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
        #[arg(long, value_parser = super::choice::<Choice>(), default_value = super::name(Choice::Richest))]
        choice: Choice,
    },
    /// Evolve the parameters for an objective (§3.2.3), one calibration_runs row per run.
    Evolve {
        #[arg(long, value_parser = super::choice::<Objective>())]
        objective: Objective,
        #[arg(long, value_parser = super::choice::<Optimizer>(), default_value = super::name(Optimizer::Ga))]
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
        #[arg(long, value_parser = super::choice::<Impulse>(), default_value = super::name(Impulse::Low))]
        impulse: Impulse,
        /// Worker threads (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
        /// With `--objective morphology`: the measure of the structure's 2-D occupancy.
        #[arg(long, value_parser = super::choice::<Measure>())]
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
    #[arg(long, value_parser = super::choice::<VesselLaw>(), default_value = super::name(VesselLaw::B))]
    pub vessel_law: VesselLaw,
    #[arg(long, value_parser = super::choice::<UpdateOrder>(), default_value = super::name(UpdateOrder::Sweep))]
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
                Some(arg) => Params::parse(Params::HAND_SET, arg)
                    .map_err(crate::calibrate::VmcError::from)?,
                None => Params::HAND_SET,
            };
            let setup = Setup {
                environment: *environment,
                impulse: *impulse,
                modules: *modules,
                steps_per_module: controller.steps_per_module,
                settings: controller.settings(),
            };
            let out = crate::simulate::SimulateOutputs {
                render: render.as_deref(),
                history: history.as_deref().map(|h| (h, structure.as_str())),
            };
            let (done, _) = crate::simulate::simulate(p, &setup, *seed, *choice, out)?;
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
            let done = runtime()?.block_on(crate::calibrate::evolve::evolve(&archive, &e, opts))?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&done).expect("results serialise")
                );
            } else {
                let (median, min, max) = done.best_fitness_spread();
                println!(
                    "{} runs of {} by {}: best fitness median {median:.3} (min {min:.3}, max {max:.3}); {} growth simulations in {:.1} s",
                    e.runs,
                    crate::calibrate::serde_name(&e.objective),
                    crate::calibrate::serde_name(&e.optimizer),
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
