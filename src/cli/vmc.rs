//! `florarch vmc ...`: grow a structure, evolve parameters.

use super::{runtime, CliResult, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::models::vmc::evolve::{Evolution, Objective, Optimizer};
use crate::models::vmc::params::{UpdateOrder, VesselLaw};
use crate::models::vmc::{Environment, Impulse, Params, Settings, Setup};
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
                settings: Settings {
                    vessel_law: controller.vessel_law,
                    update_order: controller.update_order,
                    ..Settings::default()
                },
            };
            let (done, _) = crate::vmc::simulate(p, &setup, *seed, render.as_deref())?;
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
        } => {
            let mut e = Evolution::text(*objective, *optimizer, *seed);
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
                    "{} runs of {:?} by {:?}: best fitness median {:.3} (min {:.3}, max {:.3}); {} growth simulations in {:.1} s",
                    e.runs,
                    e.objective,
                    e.optimizer,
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
