//! End-to-end tests: the real `florarch` binary over the project's fixtures and the shared
//! public sample data. One test binary (modules below) keeps the link step single.

mod common;

mod archive_basics;
mod braid;
mod bucket;
mod concurrency;
mod crash;
mod crash_matrix;
mod damage;
mod derive;
mod evolution;
mod formation;
mod growth;
mod interop;
mod markers;
mod moving;
mod nightly;
mod pipelines;
mod pointclouds;
mod pointclouds_synthetic;
mod s3;
mod s3_faults;
mod scaleout;
mod sensors;
mod stems;
mod vmc;
mod vmc_calibrate;
