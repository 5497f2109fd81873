//! The VMC as commands: grow one structure, evolve parameters, and write the results.

pub mod render;
