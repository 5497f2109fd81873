//! The parameters of `derive growth`, as the command line and a pipeline's `[[derive]]`
//! give them, checked before anything is read.

use crate::query::bbox::BoundingBox;
use serde::{Deserialize, Serialize};

/// How timesteps are brought into one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    /// As ingested (the scans' registration).
    #[default]
    None,
    /// Point-to-plane ICP of each timestep to the first on the static region.
    Icp,
}

impl Align {
    pub fn name(&self) -> &'static str {
        match self {
            Align::None => "none",
            Align::Icp => "icp",
        }
    }
}

/// What change against the previous timestep is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Change {
    /// Cloud-to-cloud distances only.
    C2c,
    /// M3C2 with its level of detection only.
    M3c2,
    #[default]
    Both,
}

impl Change {
    pub fn c2c(&self) -> bool {
        matches!(self, Change::C2c | Change::Both)
    }

    pub fn m3c2(&self) -> bool {
        matches!(self, Change::M3c2 | Change::Both)
    }
}

fn default_normal_radius() -> f64 {
    0.01
}
fn default_cyl_radius() -> f64 {
    0.005
}
fn default_max_depth() -> f64 {
    0.1
}

fn default_voxel() -> f64 {
    0.01
}
/// About a second of ICP on 2 cores in a release build; a plant pot's static region at a
/// scanner's millimetre spacing holds fewer.
pub const DEFAULT_ALIGN_POINTS: usize = 200_000;
fn default_align_points() -> usize {
    DEFAULT_ALIGN_POINTS
}
fn default_cell() -> f64 {
    0.05
}
fn default_occupied_above() -> f64 {
    0.02
}
fn default_min_shoot() -> f64 {
    0.05
}

fn parse_box<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<BoundingBox>, D::Error> {
    let text: Option<String> = Option::deserialize(d)?;
    text.map(|t| t.parse().map_err(serde::de::Error::custom))
        .transpose()
}

fn show_box<S: serde::Serializer>(b: &Option<BoundingBox>, s: S) -> Result<S::Ok, S::Error> {
    match b {
        None => s.serialize_none(),
        Some(b) => s.serialize_str(&format!(
            "{},{},{}:{},{},{}",
            b.min[0], b.min[1], b.min[2], b.max[0], b.max[1], b.max[2]
        )),
    }
}

/// What `derive growth` computes, for one site.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrowthParams {
    pub site: String,
    /// Voxel edge (m).
    #[serde(default = "default_voxel")]
    pub voxel: f64,
    /// Height-map cell edge (m).
    #[serde(default = "default_cell")]
    pub cell: f64,
    #[serde(default)]
    pub align: Align,
    /// Pots, floor, targets: what does not grow (first timestep's frame).
    #[serde(default, deserialize_with = "parse_box", serialize_with = "show_box")]
    pub static_region: Option<BoundingBox>,
    /// Most points of the static region ICP registers, of each timestep (an even stride
    /// through more; never a grid).
    #[serde(default = "default_align_points")]
    pub align_points: usize,
    /// Only points inside (aligned frame).
    #[serde(default, deserialize_with = "parse_box", serialize_with = "show_box")]
    pub crop: Option<BoundingBox>,
    /// A height-map cell is occupied when its highest point stands this far above the base (m).
    #[serde(default = "default_occupied_above", rename = "occupied_above")]
    pub occupied_above_m: f64,
    /// A branch shorter than this beyond its fork is not a shoot (m).
    #[serde(default = "default_min_shoot", rename = "min_shoot")]
    pub min_shoot_m: f64,
    /// Reference points above which cloud-to-cloud change is computed in tiles (None:
    /// [`DEFAULT_TILE_POINTS`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tile_points: Option<u64>,
    #[serde(default)]
    pub change: Change,
    /// M3C2's normal radius (m).
    #[serde(default = "default_normal_radius", rename = "normal_radius")]
    pub normal_radius_m: f64,
    /// M3C2's cylinder radius (m).
    #[serde(default = "default_cyl_radius", rename = "cyl_radius")]
    pub cyl_radius_m: f64,
    /// How far M3C2's cylinder reaches on each side of a core point (m).
    #[serde(default = "default_max_depth", rename = "max_depth")]
    pub max_depth_m: f64,
    /// One M3C2 core point per voxel of this edge (m; None: the occupancy voxel).
    #[serde(
        default,
        rename = "core_spacing",
        skip_serializing_if = "Option::is_none"
    )]
    pub core_spacing_m: Option<f64>,
    /// The registration error M3C2's level of detection adds (m; None: the alignment
    /// uncertainties of both timesteps in quadrature, or 0 without alignment).
    #[serde(
        default,
        rename = "registration_error",
        skip_serializing_if = "Option::is_none"
    )]
    pub registration_error_m: Option<f64>,
}

/// Points of the previous timestep held in one k-d tree at most: building a tree briefly
/// holds about 80 bytes a point (the points, kiddo's working copy and the tree), so a 20 M-point
/// timestep in one tree peaked at 1.6 GiB (23 s), in tiles of 12 M at 1.1 GiB (25-28 s).
pub const DEFAULT_TILE_POINTS: u64 = 12_000_000;

/// What `derive growth` computes, numbered: rows derived by an older one are derived again
/// (5: skeletons, shoots and traits_note).
const DERIVATION: u32 = 5;

/// A length option that must be finite and above 0.
pub(crate) fn positive(option: &'static str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamError {
            option,
            message: format!("must be a length above 0 m, not {v}"),
        })
    }
}

/// A parameter that cannot be used: the option, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--{option}: {message}")]
pub struct ParamError {
    pub option: &'static str,
    pub message: String,
}

impl GrowthParams {
    pub fn new(site: &str) -> GrowthParams {
        GrowthParams {
            site: site.to_string(),
            voxel: default_voxel(),
            cell: default_cell(),
            align: Align::None,
            static_region: None,
            align_points: default_align_points(),
            crop: None,
            occupied_above_m: default_occupied_above(),
            min_shoot_m: default_min_shoot(),
            tile_points: None,
            change: Change::Both,
            normal_radius_m: default_normal_radius(),
            cyl_radius_m: default_cyl_radius(),
            max_depth_m: default_max_depth(),
            core_spacing_m: None,
            registration_error_m: None,
        }
    }

    /// M3C2's parameters, with the registration error of the timestep pair.
    pub fn m3c2(&self, registration_error_m: f64) -> crate::derive::growth::m3c2::M3c2Params {
        crate::derive::growth::m3c2::M3c2Params {
            normal_radii_m: vec![self.normal_radius_m],
            cyl_radius_m: self.cyl_radius_m,
            max_depth_m: self.max_depth_m,
            registration_error_m: self.registration_error_m.unwrap_or(registration_error_m),
            orientation: crate::derive::growth::m3c2::Orientation::Vector([0.0, 0.0, 1.0]),
        }
    }

    pub fn core_spacing(&self) -> f64 {
        self.core_spacing_m.unwrap_or(self.voxel)
    }

    pub fn check(&self) -> Result<(), ParamError> {
        positive("voxel", self.voxel)?;
        positive("cell", self.cell)?;
        positive("min-shoot", self.min_shoot_m)?;
        if let Some(s) = self.core_spacing_m {
            positive("core-spacing", s)?;
        }
        self.m3c2(0.0).check()?;
        if !self.occupied_above_m.is_finite() {
            return Err(ParamError {
                option: "occupied-above",
                message: "must be a finite length".into(),
            });
        }
        crate::util::check_partition_name(&self.site).map_err(|e| ParamError {
            option: "site",
            message: e.to_string(),
        })?;
        if self.align == Align::Icp && self.static_region.is_none() {
            return Err(ParamError {
                option: "static-region",
                message: "--align icp needs the static region to register on".into(),
            });
        }
        if self.align_points < crate::derive::growth::icp::MIN_POINTS {
            return Err(ParamError {
                option: "align-points",
                message: format!(
                    "must be {} or more (ICP's fewest points)",
                    crate::derive::growth::icp::MIN_POINTS
                ),
            });
        }
        if self.tile_points == Some(0) {
            return Err(ParamError {
                option: "tile-points",
                message: "must be 1 or more".into(),
            });
        }
        Ok(())
    }

    /// What a row's values depend on besides the points (stored with every row).
    pub fn key_json(&self, reference_fingerprint: Option<&str>) -> String {
        let mut v = serde_json::to_value(self).expect("parameters serialise");
        v.as_object_mut().map(|o| {
            // (serde_json keeps insertion order here, and `remove` moves the last key into the
            // hole: the order rows already carry. The tiles change no value, so their key goes
            // without reordering the rest.)
            o.remove("site");
            o.shift_remove("tile_points");
            // What the derivation computes: rows of an older one are derived again.
            o.insert("derivation".into(), DERIVATION.into());
            o.insert(
                "align_reference".into(),
                reference_fingerprint.map(String::from).into(),
            )
        });
        v.to_string()
    }

    pub fn tile_points(&self) -> u64 {
        self.tile_points.unwrap_or(DEFAULT_TILE_POINTS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_leave_the_key_as_it_is() {
        let mut p: GrowthParams = toml::from_str("site = 'bonsai'").unwrap();
        let untiled = p.key_json(None);
        p.tile_points = Some(5000);
        assert_eq!(p.key_json(None), untiled);
    }

    #[test]
    fn pipeline_keys_parse_and_are_checked() {
        let p: GrowthParams = toml::from_str(
            "site = 'bonsai'\nvoxel = 0.02\nalign = 'icp'\nstatic_region = '-1,-1,-0.1:1,1,0.05'",
        )
        .unwrap();
        assert_eq!(p.voxel, 0.02);
        assert_eq!(p.static_region.unwrap().max, [1.0, 1.0, 0.05]);
        p.check().unwrap();
        let bad: Result<GrowthParams, _> = toml::from_str("site = 'b'\ncrop = '1,2:3'");
        assert!(bad.unwrap_err().to_string().contains("not a box"));
        let mut q = GrowthParams::new("b");
        q.voxel = 0.0;
        assert_eq!(q.check().unwrap_err().option, "voxel");
        q.voxel = 0.01;
        q.align = Align::Icp;
        assert_eq!(q.check().unwrap_err().option, "static-region");
    }
}
