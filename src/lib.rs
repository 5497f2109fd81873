//! florarch: raw records of growing artifacts (scans, image sequences, sensor logs) into
//! versioned Delta Lake growth histories, and those histories out to the models that steer growth.
//!
//! Layers, from the bottom: [`schema`] (table definitions from `schemas/`), [`archive`]
//! (Delta tables, archive commits, lineage, time travel, integrity), [`ingest`] (one reader
//! per format, streaming Arrow batches), [`query`] (polars SQL over a pinned snapshot) and
//! [`cli`] (argument parsing only). Dependencies point downwards only.

pub mod archive;
pub mod braid;
pub mod cli;
pub mod derive;
pub mod formation;
pub mod ingest;
pub mod models;
pub mod pipeline;
pub mod query;
pub mod report;
pub mod schema;
pub mod util;
pub mod vmc;
