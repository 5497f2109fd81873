//! The VMC's parameters and settings, by the names of D3.1 §3.2.3, with their ranges.

use serde::{Deserialize, Serialize};

/// How a vessel adapts towards its child's Successin.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::EnumMessage,
)]
#[strum(serialize_all = "kebab-case")]
#[serde(rename_all = "snake_case")]
pub enum VesselLaw {
    /// V ← V + α·(S^κ − V) (IGP 2018, FieldVMC).
    A,
    /// With α, β and c: if S ≥ V then V ← min(S, (1−c)·V + β + α·(S−V)), else
    /// V ← max(S, (1−c)·V) (the parameter names of §3.2.3).
    B,
}

/// In which order a step updates the tree.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::EnumMessage,
)]
#[strum(serialize_all = "kebab-case")]
#[serde(rename_all = "snake_case")]
pub enum UpdateOrder {
    /// Every node from the previous step's values: news move one tree level per step (IGP;
    /// the modules of the robot talk to their neighbours only).
    Level,
    /// Successin leaves → root, then resource root → leaves, every step (FieldVMC).
    Sweep,
}

/// What a node keeps of the resource it receives before passing it on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "amount")]
pub enum Consumption {
    /// R' = max(0, R − amount) (IGP: 1.0).
    Fixed(f64),
    /// R' = (1 − amount)·R (FieldVMC keeps 90 %: 0.1).
    Fraction(f64),
}

impl Consumption {
    pub fn passed_on(self, r: f64) -> f64 {
        match self {
            Consumption::Fixed(x) => (r - x).max(0.0),
            Consumption::Fraction(f) => r * (1.0 - f),
        }
    }
}

/// The parameters of the controller (a genome of §3.2.3 and the competition exponent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub omega_const: f64,
    pub omega_acc: f64,
    pub omega_light: f64,
    pub rho_const: f64,
    pub rho_light: f64,
    pub alpha: f64,
    pub beta: f64,
    pub c: f64,
    /// κ of vessel law A (1: V follows S).
    pub competition: f64,
}

/// A parameter: its name, range and whether it weighs a sensor (§3.2.3 initialises those in
/// [−1, 1), the others in [0, 1)).
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    pub name: &'static str,
    pub min: f64,
    pub max: f64,
    pub sensor: bool,
}

/// Every parameter, in the order of a genome.
pub const PARAMS: [ParamSpec; 9] = [
    spec("omega_const", 0.0, 1.0, false),
    spec("omega_acc", -1.0, 1.0, true),
    spec("omega_light", -1.0, 1.0, true),
    spec("rho_const", 0.0, 1.0, false),
    spec("rho_light", -1.0, 1.0, true),
    spec("alpha", 0.0, 1.0, false),
    spec("beta", 0.0, 1.0, false),
    spec("c", 0.0, 1.0, false),
    spec("competition", 0.0, 10.0, false),
];

const fn spec(name: &'static str, min: f64, max: f64, sensor: bool) -> ParamSpec {
    ParamSpec {
        name,
        min,
        max,
        sensor,
    }
}

/// A parameter that cannot be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown VMC parameter '{0}' (known: omega_const, omega_acc, omega_light, rho_const, rho_light, alpha, beta, c, competition)")]
    Unknown(String),
    #[error("VMC parameter {name} = {value} is outside its range [{min}, {max}]")]
    OutOfRange {
        name: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("VMC parameter '{0}' needs a number, as in {0}=0.5")]
    NotANumber(String),
    #[error("{path}: {reason}")]
    File { path: String, reason: String },
}

impl Params {
    /// The hand-set parameters of §3.2.4 (Fig. 14).
    pub const HAND_SET: Params = Params {
        omega_const: 0.01,
        omega_acc: 0.6,
        omega_light: 1.0,
        rho_const: 0.9,
        rho_light: -0.5,
        alpha: 1.0,
        beta: 0.2,
        c: 0.25,
        competition: 1.0,
    };

    pub fn to_array(&self) -> [f64; 9] {
        [
            self.omega_const,
            self.omega_acc,
            self.omega_light,
            self.rho_const,
            self.rho_light,
            self.alpha,
            self.beta,
            self.c,
            self.competition,
        ]
    }

    pub fn from_array(a: [f64; 9]) -> Params {
        Params {
            omega_const: a[0],
            omega_acc: a[1],
            omega_light: a[2],
            rho_const: a[3],
            rho_light: a[4],
            alpha: a[5],
            beta: a[6],
            c: a[7],
            competition: a[8],
        }
    }

    /// Sets one parameter by name, checking its range.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let i = PARAMS
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let p = PARAMS[i];
        if !(p.min..=p.max).contains(&value) {
            return Err(ParamError::OutOfRange {
                name: name.to_string(),
                value,
                min: p.min,
                max: p.max,
            });
        }
        let mut a = self.to_array();
        a[i] = value;
        *self = Params::from_array(a);
        Ok(())
    }

    /// `k=v,k=v` over `base`.
    pub fn parse_assignments(base: Params, text: &str) -> Result<Params, ParamError> {
        let mut p = base;
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, v) = item
                .split_once('=')
                .ok_or_else(|| ParamError::NotANumber(item.to_string()))?;
            let value: f64 = v
                .trim()
                .parse()
                .map_err(|_| ParamError::NotANumber(k.trim().to_string()))?;
            p.set(k.trim(), value)?;
        }
        Ok(p)
    }

    /// A TOML or JSON file of `name = value` over `base` (JSON when it starts with `{`).
    pub fn read_file(base: Params, path: &std::path::Path) -> Result<Params, ParamError> {
        let file = |reason: String| ParamError::File {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
        let table: std::collections::BTreeMap<String, f64> = if text.trim_start().starts_with('{') {
            serde_json::from_str(&text).map_err(|e| file(e.to_string()))?
        } else {
            toml::from_str(&text).map_err(|e| file(e.to_string()))?
        };
        let mut p = base;
        for (k, v) in table {
            p.set(&k, v)?;
        }
        Ok(p)
    }

    /// `--params`: a file when one exists at `arg`, else `k=v,...`.
    pub fn parse(base: Params, arg: &str) -> Result<Params, ParamError> {
        let path = std::path::Path::new(arg);
        if !arg.contains('=') || path.is_file() {
            return Params::read_file(base, path);
        }
        Params::parse_assignments(base, arg)
    }
}

/// The settings of the controller that are not evolved; recorded with every result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub vessel_law: VesselLaw,
    pub update_order: UpdateOrder,
    /// Resource the root injects every step (§3.2.2: 1 unit).
    pub root_resource: f64,
    pub consumption: Consumption,
    /// Vessel of a new edge.
    pub initial_vessel: f64,
}

impl Default for Settings {
    fn default() -> Settings {
        Settings {
            vessel_law: VesselLaw::B,
            update_order: UpdateOrder::Sweep,
            root_resource: 1.0,
            consumption: Consumption::Fraction(0.1),
            initial_vessel: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assignments_name_the_bad_item() {
        let p = Params::parse_assignments(Params::HAND_SET, "alpha=0.5, rho_light=-0.25").unwrap();
        assert_eq!((p.alpha, p.rho_light), (0.5, -0.25));
        assert_eq!(p.omega_acc, 0.6);
        assert_eq!(
            Params::parse_assignments(Params::HAND_SET, "gamma=1"),
            Err(ParamError::Unknown("gamma".into()))
        );
        let e = Params::parse_assignments(Params::HAND_SET, "alpha=2").unwrap_err();
        assert!(
            e.to_string()
                .contains("alpha = 2 is outside its range [0, 1]"),
            "{e}"
        );
        assert_eq!(
            Params::parse_assignments(Params::HAND_SET, "beta=x"),
            Err(ParamError::NotANumber("beta".into()))
        );
    }

    #[test]
    fn a_file_is_toml_or_json() {
        let dir = tempfile::tempdir().unwrap();
        let toml_path = dir.path().join("p.toml");
        std::fs::write(&toml_path, "alpha = 0.3\nc = 0.5\n").unwrap();
        let p = Params::parse(Params::HAND_SET, toml_path.to_str().unwrap()).unwrap();
        assert_eq!((p.alpha, p.c), (0.3, 0.5));
        let json_path = dir.path().join("p.json");
        std::fs::write(&json_path, r#"{"omega_light": -1}"#).unwrap();
        let p = Params::parse(Params::HAND_SET, json_path.to_str().unwrap()).unwrap();
        assert_eq!(p.omega_light, -1.0);
        let e = Params::parse(Params::HAND_SET, "missing.toml").unwrap_err();
        assert!(e.to_string().starts_with("missing.toml: "), "{e}");
    }
}
