//! Models: pure code over plain data (no archive, no Parquet), so they are easy to test and to
//! reuse: the formation-space evaluators of §3.1, the VMC of §3.2 and the braid model of §5.1.

pub mod braid;
pub mod ca;
pub mod characteristics;
pub mod formation;
pub mod phase;
pub mod pool;
pub mod vmc;
