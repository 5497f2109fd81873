//! End-to-end tests: the real `florarch` binary over the project's fixtures and the public
//! sample files vendored under tests/data. One test binary (modules below) keeps the link step single.

#[cfg(not(feature = "test-hooks"))]
compile_error!(
    "the end-to-end tests kill and pause florarch at its test hooks: run `bash tests/run.sh` \
     (or `cargo test --features test-hooks`)"
);

mod common;

mod alignment;
mod archive_basics;
mod archive_files;
mod book;
mod braid;
mod bucket;
mod bucket_truth;
mod concurrency;
mod coordinates;
mod crash;
mod crash_matrix;
mod damage;
mod derive;
mod evolution;
mod formation;
mod garage;
mod growth;
mod house;
mod interop;
mod m3c2;
mod markers;
mod moving;
mod nightly;
mod pipelines;
mod pointclouds;
mod pointclouds_synthetic;
mod report;
mod repository;
mod rollups;
mod s3;
mod s3_faults;
mod scaleout;
mod security;
mod sensors;
mod shoots;
mod stems;
mod vmc;
mod vmc_calibrate;
