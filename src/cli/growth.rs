//! `florarch derive growth` and the growth pictures (`render heightmap | growth | timeline`).

use super::{parse_as_of, runtime, CliResult, RenderCommand, EXIT_OK};
use crate::archive::{Archive, TxnOptions};
use crate::derive::growth::{Align, Change, GrowthParams};
use crate::derive::Derivation;
use crate::query::bbox::BoundingBox;
use crate::render::growth as render;
use clap::Args;
use std::path::Path;

#[derive(Debug, Args)]
pub struct GrowthArgs {
    /// The site (as ingested with --site).
    #[arg(long)]
    pub site: String,
    /// Voxel edge of the occupancy (m).
    #[arg(long, default_value_t = 0.01, allow_hyphen_values = true)]
    pub voxel: f64,
    /// Height-map cell edge (m).
    #[arg(long, default_value_t = 0.05, allow_hyphen_values = true)]
    pub cell: f64,
    /// Align each timestep to the first by point-to-plane ICP on --static-region.
    #[arg(long, value_enum, default_value_t = Align::None)]
    pub align: Align,
    /// What does not grow (pots, floor, targets), in the first timestep's frame (m).
    #[arg(
        long,
        value_name = "MINX,MINY,MINZ:MAXX,MAXY,MAXZ",
        allow_hyphen_values = true
    )]
    pub static_region: Option<BoundingBox>,
    /// Most static-region points ICP registers of each timestep: all of them up to this,
    /// an even stride through more.
    #[arg(long, default_value_t = crate::derive::growth::DEFAULT_ALIGN_POINTS)]
    pub align_points: usize,
    /// Only the points inside this box (aligned frame, m).
    #[arg(
        long,
        value_name = "MINX,MINY,MINZ:MAXX,MAXY,MAXZ",
        allow_hyphen_values = true
    )]
    pub crop: Option<BoundingBox>,
    /// A height-map cell is occupied when its top stands this far above the base (m).
    #[arg(long, default_value_t = 0.02, allow_hyphen_values = true)]
    pub occupied_above: f64,
    /// Branches shorter than this beyond their fork are not shoots (m).
    #[arg(long, default_value_t = 0.05, allow_hyphen_values = true)]
    pub min_shoot: f64,
    /// Previous-timestep points above which change is computed in spatial tiles
    /// (default 12 M: 20 M points against 20 M peak at 1.1 GiB).
    #[arg(long)]
    pub tile_points: Option<u64>,
    /// Change against the previous timestep: cloud-to-cloud, M3C2 with its level of
    /// detection, or both.
    #[arg(long, value_enum, default_value_t = Change::Both)]
    pub change: Change,
    /// M3C2's normal radius (m).
    #[arg(long, default_value_t = 0.01, allow_hyphen_values = true)]
    pub normal_radius: f64,
    /// M3C2's cylinder radius (m).
    #[arg(long, default_value_t = 0.005, allow_hyphen_values = true)]
    pub cyl_radius: f64,
    /// How far M3C2's cylinder reaches on each side of a core point (m).
    #[arg(long, default_value_t = 0.1, allow_hyphen_values = true)]
    pub max_depth: f64,
    /// One M3C2 core point per voxel of this edge (m; default: --voxel).
    #[arg(long, allow_hyphen_values = true)]
    pub core_spacing: Option<f64>,
    /// Registration error M3C2's level of detection adds (m; default: the ICP uncertainties
    /// of both timesteps in quadrature, 0 without --align icp).
    #[arg(long, allow_hyphen_values = true)]
    pub registration_error: Option<f64>,
}

impl GrowthArgs {
    pub fn params(&self) -> GrowthParams {
        GrowthParams {
            site: self.site.clone(),
            voxel: self.voxel,
            cell: self.cell,
            align: self.align,
            static_region: self.static_region,
            align_points: self.align_points,
            crop: self.crop,
            occupied_above_m: self.occupied_above,
            min_shoot_m: self.min_shoot,
            tile_points: self.tile_points,
            change: self.change,
            normal_radius_m: self.normal_radius,
            cyl_radius_m: self.cyl_radius,
            max_depth_m: self.max_depth,
            core_spacing_m: self.core_spacing,
            registration_error_m: self.registration_error,
        }
    }
}

pub fn derive(dir: &Path, args: &GrowthArgs, opts: TxnOptions, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let d = Derivation::Growth(args.params());
    let (report, version) = runtime()?.block_on(crate::derive::derive(&archive, &d, opts))?;
    if json {
        println!(
            "{}",
            serde_json::json!({"version": version, "derive": report})
        );
    } else {
        let computed = report.timesteps_computed.unwrap_or(0);
        let kept = report.timesteps_kept.unwrap_or(0);
        if computed == 0 {
            println!(
                "growth of site {}: all {kept} timesteps up to date at archive version {}",
                args.site, report.archive_version_read
            );
        } else {
            println!(
                "growth of site {} from archive version {}: {computed} timesteps derived, {kept} kept; {} ({:.1} s); committed archive version {version}",
                args.site,
                report.archive_version_read,
                report.rows_text(),
                report.seconds
            );
        }
    }
    Ok(EXIT_OK)
}

pub fn render(dir: &Path, cmd: &RenderCommand, json: bool) -> CliResult {
    let archive = Archive::open(dir)?;
    let rt = runtime()?;
    let (out, version, cells, change) = match cmd {
        RenderCommand::Heightmap {
            site,
            timestep,
            out,
            as_of,
        } => {
            let snapshot = archive.snapshot(&parse_as_of(as_of.as_deref())?)?;
            let map = rt.block_on(render::height_map(&snapshot, site, *timestep))?;
            render::render_height_map(site, &map, out)?;
            (out, snapshot.version(), map.cells.len(), None)
        }
        RenderCommand::Growth {
            site,
            from,
            to,
            out,
            as_of,
        } => {
            let snapshot = archive.snapshot(&parse_as_of(as_of.as_deref())?)?;
            let a = rt.block_on(render::height_map(&snapshot, site, *from))?;
            let b = rt.block_on(render::height_map(&snapshot, site, *to))?;
            let (grown, lost) = render::render_change(site, &a, &b, out)?;
            if !json {
                println!("{grown} cells grown, {lost} lost");
            }
            (out, snapshot.version(), b.cells.len(), None)
        }
        RenderCommand::Timeline { site, out, as_of } => {
            let snapshot = archive.snapshot(&parse_as_of(as_of.as_deref())?)?;
            let points = rt.block_on(render::timeline(&snapshot, site))?;
            render::render_timeline(site, &points, out)?;
            (out, snapshot.version(), points.len(), None)
        }
        RenderCommand::Change {
            site,
            timestep,
            out,
            as_of,
        } => {
            use crate::render::change;
            let snapshot = archive.snapshot(&parse_as_of(as_of.as_deref())?)?;
            let map = rt.block_on(change::change_map(&snapshot, site, *timestep))?;
            let counts = change::render_change_map(site, &map, out)?;
            if !json {
                println!(
                    "{} core points: {} grown, {} receded significantly (colour bar ±{} mm)",
                    counts.core_points, counts.grown, counts.receded, counts.colour_bar_mm
                );
            }
            (out, snapshot.version(), counts.core_points, Some(counts))
        }
        _ => unreachable!("dispatched by kind"),
    };
    let r = render::Rendered {
        path: out.clone(),
        archive_version_read: version,
        cells,
        change,
    };
    if json {
        println!("{}", serde_json::to_string(&r).expect("reports serialise"));
    } else {
        println!("wrote {} (archive version {version})", out.display());
    }
    Ok(EXIT_OK)
}

pub fn c2c(reference: &Path, compared: &Path, threads: Option<usize>, json: bool) -> CliResult {
    let threads = threads.unwrap_or_else(crate::util::cores).max(1);
    let r = crate::derive::growth::c2c::between_files(reference, compared, threads)
        .map_err(|e| super::CliError::Usage(e.to_string()))?;
    if json {
        println!("{}", serde_json::to_string(&r).expect("reports serialise"));
    } else {
        match &r.summary {
            None => println!("no points to compare"),
            Some(s) => println!(
                "{} points against {}: mean {:.6} m, median {:.6} m, p95 {:.6} m, max {:.6} m (load {:.2} s, build {:.2} s, query {:.2} s on {threads} threads)",
                s.count, r.count_reference, s.mean_m, s.median_m, s.p95_m, s.max_m,
                r.load_seconds, r.build_seconds, r.query_seconds
            ),
        }
    }
    Ok(EXIT_OK)
}

pub fn m3c2(a: &super::M3c2Args, json: bool) -> CliResult {
    use crate::derive::growth::m3c2::{files, M3c2Params, Orientation};
    let threads = a.threads.unwrap_or_else(crate::util::cores).max(1);
    let p = M3c2Params {
        normal_radii_m: a.normal_radius.clone(),
        cyl_radius_m: a.cyl_radius,
        max_depth_m: a.max_depth,
        registration_error_m: a.registration_error,
        orientation: match a.towards {
            Some(o) => Orientation::Towards(o),
            None => Orientation::Vector(a.orientation),
        },
    };
    let r = files::between_files(
        &a.earlier,
        &a.later,
        &p,
        a.core_spacing,
        a.out.as_deref(),
        threads,
    )
    .map_err(|e| super::CliError::Usage(e.to_string()))?;
    if json {
        println!("{}", serde_json::to_string(&r).expect("reports serialise"));
        return Ok(EXIT_OK);
    }
    let s = &r.summary;
    let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.3} mm", v * 1e3));
    println!(
        "{} core points ({} points earlier, {} later): {} with a distance, {} with a level of detection, {} significant ({}: {} grown, {} receded); mean significant change {}, median level of detection {} (load {:.2} s, build {:.2} s, compute {:.2} s on {threads} threads)",
        s.core_points,
        r.points_earlier,
        r.points_later,
        s.with_distance,
        s.with_lod,
        s.significant,
        s.significant_share
            .map_or("-".to_string(), |v| format!("{:.1} %", v * 100.0)),
        s.grown,
        s.receded,
        mm(s.mean_significant_m),
        mm(s.lod_median_m),
        r.load_seconds,
        r.build_seconds,
        r.compute_seconds
    );
    if let Some(out) = &r.out {
        println!("wrote {}", out.display());
    }
    Ok(EXIT_OK)
}
