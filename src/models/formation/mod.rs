//! The formation models' inputs and comparisons that need no archive: rasters of states (a
//! text grid or a greyscale PNG) and a raster's characteristics placed against a setup's runs.

pub mod evaluate;
pub mod raster;
