//! Models: pure code over plain data (no archive, no Parquet), so they are easy to test and to
//! reuse. The formation-space evaluators of §3.1 live here; the VMC and the braid model follow.

pub mod ca;
pub mod characteristics;
pub mod phase;
pub mod vmc;
