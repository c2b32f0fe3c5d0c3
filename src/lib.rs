//! The `botronka` binary's library: settings, devices, supervisor, wiring, simulator and command line.
//!
//! `main.rs` only calls [`cli::main`]; everything else lives here so the integration tests in
//! `tests/` can drive the same code (the subcommands' bodies, private in `commands`, through the
//! binary).

pub mod app;
pub mod cli;
mod commands;
pub mod devices;
pub mod logging;
pub mod output;
pub mod parts;
pub mod replay;
pub mod settings;
pub mod sim;
pub mod soak;
pub mod supervisor;
pub mod systemd;
