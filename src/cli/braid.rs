//! `florarch calibrate braid`, `calibrate braid-settling`, `render braid-fit`: arguments to
//! the braid model's library calls, results printed.

use super::{runtime, CliResult, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::models::braid::fit::LoadSetup;
use clap::Args;
use std::path::Path;

/// How a load test is set up (calibrate braid, render braid-fit).
#[derive(Debug, Args, Clone)]
pub struct LoadTestArgs {
    /// The marker sequence, as given to `ingest markers` (with --mm-per-px and a force log).
    #[arg(long)]
    pub sequence: String,
    /// Archive version, RFC 3339 time or tag to read (default: the newest).
    #[arg(long)]
    pub as_of: Option<String>,
    /// Arc length from the base (the marker with order 0) where the string is tied (default:
    /// at the last marker).
    #[arg(long)]
    pub attach_mm: Option<f64>,
    /// Direction the string pulls in, in x_mm/y_mm coordinates: 0 along +x_mm, 90 along +y_mm.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub pull_angle_deg: f64,
    /// Frames with at most this load are unloaded; the first is the reference shape.
    #[arg(long, default_value_t = 0.05)]
    pub unloaded_n: f64,
    /// Regions of the braid (equal arc lengths from the base), each with its own EI.
    #[arg(long, default_value_t = 1)]
    pub regions: usize,
    /// Self-weight per mm of braid, acting along +y_mm (down in the images).
    #[arg(long, default_value_t = 0.0)]
    pub weight_n_per_mm: f64,
    /// Segments of the discrete rod (about).
    #[arg(long, default_value_t = 120)]
    pub segments: usize,
}

impl LoadTestArgs {
    fn setup(&self) -> LoadSetup {
        LoadSetup {
            attach_mm: self.attach_mm,
            pull_angle_deg: self.pull_angle_deg,
            unloaded_n: self.unloaded_n,
            regions: self.regions,
            weight_n_per_mm: self.weight_n_per_mm,
            segments: self.segments,
            threads: crate::util::cores(),
        }
    }
}

#[derive(Debug, Args)]
pub struct SettlingArgs {
    /// The sequence of repeated records of one braid (ingested with --frame-times and
    /// --mm-per-px).
    #[arg(long)]
    pub sequence: String,
    /// Archive version, RFC 3339 time or tag to read (default: the newest).
    #[arg(long)]
    pub as_of: Option<String>,
}

pub fn calibrate_braid(a: &LoadTestArgs, dir: &Path, json: bool, opts: TxnOptions) -> CliResult {
    let setup = a.setup();
    let archive = Archive::open(dir)?;
    let as_of = super::parse_as_of(a.as_of.as_deref())?;
    let done = runtime()?.block_on(crate::calibrate::braid::calibrate(
        &archive,
        &a.sequence,
        &as_of,
        &setup,
        opts,
    ))?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&done).expect("results serialise")
        );
        return Ok(EXIT_OK);
    }
    let f = &done.fit;
    for fr in &f.frames {
        println!(
            "frame {:>5}  {:>9.4} N  {:<9}  {:>3} markers  rms {:.3} mm",
            fr.frame, fr.force_n, fr.phase, fr.markers, fr.rms_mm
        );
    }
    println!(
        "{}: EI {:.5e} N·mm² (95 % {:.5e} to {:.5e}), residual set {}, rms {:.3} mm over {} frames ({} loading, {} unloading; reference frame {}, peak {:.3} N at frame {}) in {:.2} s",
        done.sequence,
        f.ei_n_mm2,
        f.ei_ci95_n_mm2[0],
        f.ei_ci95_n_mm2[1],
        f.residual_fraction.map_or("none (no unloading frames)".into(), |r| format!(
            "{:.2} % of the peak deflection ({:.3} mm at the tip)",
            100.0 * r,
            f.residual_tip_mm.unwrap_or(f64::NAN)
        )),
        f.rms_mm,
        f.frames_used,
        f.loading_frames,
        f.unloading_frames,
        f.reference_frame,
        f.peak_force_n,
        f.peak_frame,
        done.seconds
    );
    if f.ei_by_region_n_mm2.len() > 1 {
        let r: Vec<String> = f
            .ei_by_region_n_mm2
            .iter()
            .map(|e| format!("{e:.4e}"))
            .collect();
        println!("EI by region from the base: {}", r.join(", "));
    }
    println!(
        "into calibration_runs (read archive version {}); committed archive version {}",
        done.archive_version_read, done.version
    );
    Ok(EXIT_OK)
}

pub fn calibrate_settling(a: &SettlingArgs, dir: &Path, json: bool, opts: TxnOptions) -> CliResult {
    let archive = Archive::open(dir)?;
    let as_of = super::parse_as_of(a.as_of.as_deref())?;
    let done = runtime()?.block_on(crate::calibrate::braid::settling(
        &archive,
        &a.sequence,
        &as_of,
        opts,
    ))?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&done).expect("results serialise")
        );
        return Ok(EXIT_OK);
    }
    for law in [&done.settling.burgers, &done.settling.power] {
        let p: Vec<String> = law
            .params
            .iter()
            .map(|(k, v)| format!("{k} {v:.5}"))
            .collect();
        println!(
            "{:<8} {}  rms {:.4} mm  AIC {:.2}",
            law.law,
            p.join(", "),
            law.rms_mm,
            law.aic
        );
    }
    println!(
        "{}: tip marker {} over {} records ({} skipped); AIC chooses {} (the other's relative likelihood {:.3})",
        done.sequence,
        done.tip_marker,
        done.records_used,
        done.records_skipped,
        done.settling.chosen,
        done.settling.other_relative_likelihood
    );
    println!(
        "into calibration_runs (read archive version {}); committed archive version {}",
        done.archive_version_read, done.version
    );
    Ok(EXIT_OK)
}

pub fn render_fit(a: &LoadTestArgs, out: &Path, dir: &Path) -> CliResult {
    let setup = a.setup();
    let archive = Archive::open(dir)?;
    let as_of = super::parse_as_of(a.as_of.as_deref())?;
    let n = runtime()?.block_on(crate::calibrate::braid::render_fit(
        &archive,
        &a.sequence,
        &as_of,
        &setup,
        out,
    ))?;
    println!("{n} pictures into {}", out.display());
    Ok(EXIT_OK)
}
