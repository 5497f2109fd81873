//! The environments the robot grows in: a light field and the obstacles in it. Lengths are in
//! module lengths, the ground is y = 0 and the base stands at x = 0.

use serde::{Deserialize, Serialize};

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
pub enum Environment {
    /// Light 1 everywhere.
    Uniform,
    /// Light `SHADOW` everywhere.
    Shadow,
    /// Light 1 left of the base (x < 0), `SHADOW` right of it.
    HalfShadow,
    /// Layers `LAYER` high: light 1 above the top one, 0.1 less per layer down and under every
    /// obstacle; the obstacles are bars the robot cannot grow through.
    Layered,
}

impl std::fmt::Display for Environment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.into())
    }
}

/// Light in shadow.
pub const SHADOW: f64 = 0.2;
/// Height of a layer of the layered environment.
pub const LAYER: f64 = 2.5;
/// Layers below the open top of the layered environment.
pub const LAYERS: usize = 4;

/// A horizontal bar: y, from x0 to x1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bar {
    pub y: f64,
    pub x0: f64,
    pub x1: f64,
}

/// The bars of the layered environment: one on the top of each layer, alternating sides, so
/// that the light is reached by growing around them.
pub const BARS: [Bar; 4] = [
    Bar {
        y: LAYER,
        x0: 1.0,
        x1: 5.0,
    },
    Bar {
        y: 2.0 * LAYER,
        x0: -5.0,
        x1: -0.5,
    },
    Bar {
        y: 3.0 * LAYER,
        x0: 0.5,
        x1: 5.0,
    },
    Bar {
        y: 4.0 * LAYER,
        x0: -4.0,
        x1: 1.0,
    },
];

impl Environment {
    /// Light at (x, y).
    pub fn light(self, x: f64, y: f64) -> f64 {
        match self {
            Environment::Uniform => 1.0,
            Environment::Shadow => SHADOW,
            Environment::HalfShadow if x < 0.0 => 1.0,
            Environment::HalfShadow => SHADOW,
            Environment::Layered => {
                let layers_above = (LAYERS as f64 - (y / LAYER).floor()).clamp(0.0, LAYERS as f64);
                let bars_above = self
                    .obstacles()
                    .iter()
                    .filter(|b| b.y > y && (b.x0..=b.x1).contains(&x))
                    .count() as f64;
                (1.0 - 0.1 * (layers_above + bars_above)).max(0.0)
            }
        }
    }

    /// The bars nothing grows through.
    pub fn obstacles(self) -> &'static [Bar] {
        match self {
            Environment::Layered => &BARS,
            _ => &[],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layered_light_drops_a_tenth_per_layer_and_per_bar_above() {
        let e = Environment::Layered;
        assert!((e.light(10.0, 20.0) - 1.0).abs() < 1e-12);
        // Top layer, clear of the bars above it (none).
        assert!((e.light(2.0, 3.5 * LAYER) - 0.9).abs() < 1e-12);
        // Bottom layer at x = 0: under bar 3 only (−4 to 1).
        assert!((e.light(0.0, 0.5) - (1.0 - 0.4 - 0.1)).abs() < 1e-12);
        // Bottom layer at x = 2: under bars 0 and 2.
        assert!((e.light(2.0, 0.5) - (1.0 - 0.4 - 0.2)).abs() < 1e-12);
        // Bottom layer far right: only the layers.
        assert!((e.light(8.0, 0.5) - 0.6).abs() < 1e-12);
        assert_eq!(Environment::HalfShadow.light(-1.0, 1.0), 1.0);
        assert_eq!(Environment::HalfShadow.light(1.0, 1.0), SHADOW);
    }
}
