//! The Vascular Morphogenesis Controller of D3.1 §3.2 steering a 2-D modular robot: the
//! controller (`controller`), its parameters (`params`), the robot and its physics (`robot`),
//! the environments (`world`), one growth (`simulate`) and its occupancy (`occupancy`).

pub mod calibrate;
pub mod controller;
pub mod evolve;
pub mod history;
pub mod occupancy;
pub mod params;
pub mod robot;
pub mod search;
pub mod simulate;
#[cfg(test)]
mod tests;
pub mod world;

pub use params::{Params, Settings};
pub use simulate::{grow, grow_with, Choice, Grown, Impulse, Outcome, Setup};
pub use world::Environment;
#[cfg(test)]
mod history_tests;
