//! florarch: raw records of growing artifacts (scans, image sequences, sensor logs) into
//! versioned Delta Lake growth histories, and those histories out to the models that steer growth.
//!
//! Rooms, from the bottom: [`schema`] (table definitions from `schemas/`), [`archive`] (Delta
//! tables, archive commits, lineage, time travel, integrity), [`query`] (polars SQL over a
//! pinned snapshot); above them [`ingest`] (one reader per format, streaming Arrow batches),
//! [`derive`](mod@derive) (products of archived rows), [`calibrate`] (models fitted to archived rows),
//! [`formation`] (the formation experiments' runs), [`render`] (every picture) and [`report`]
//! (the morning page); then [`pipeline`] and [`cli`] (argument parsing and printing only).
//! Dependencies point downwards. [`models`] depends on nothing of florarch; [`simulate`] grows
//! a model to files, with no archive.

pub mod archive;
pub mod calibrate;
pub mod cli;
pub mod derive;
pub mod formation;
pub mod ingest;
pub use florarch_models as models;
pub mod pipeline;
pub mod query;
pub mod render;
pub mod report;
pub mod schema;
pub mod simulate;
pub mod util;
