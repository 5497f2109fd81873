//! The braid deformation model of §5.1: a large-deflection elastic rod (`rod`) fitted to the
//! load tests' marker tracks (`fit`: bending stiffness and residual deformation), and creep
//! laws for the long-term settling of Fig. 46 (`creep`). Plain data in, plain data out; the
//! archive side is `crate::calibrate::braid`.

pub mod creep;
pub mod fit;
mod lsq;
pub mod rod;

pub use lsq::NotConverged;
