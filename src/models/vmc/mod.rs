//! The Vascular Morphogenesis Controller of D3.1 §3.2 steering a 2-D modular robot: the
//! controller (`controller`), its parameters (`params`), the robot and its physics (`robot`),
//! the environments (`world`) and one growth (`simulate`).

pub mod controller;
pub mod evolve;
pub mod params;
pub mod robot;
pub mod simulate;
#[cfg(test)]
mod tests;
pub mod world;

pub use params::{Params, Settings};
pub use simulate::{grow, Grown, Impulse, Outcome, Setup};
pub use world::Environment;
