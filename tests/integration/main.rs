//! the robot's integration tests, in one binary so the whole robot is linked once; `cargo xtask test` runs `fuzz::` again with many more cases.

mod common;
mod deploy;
mod fuzz;
mod robot;
