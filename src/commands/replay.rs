//! `botronka replay FILE`: a recording through the pure cores ([`crate::replay`]), the first
//! divergence reported.

use std::path::Path;
use std::process::ExitCode;

use crate::output::print_stdout;
use crate::settings::Settings;

pub(crate) fn run(settings: &Settings, file: &Path) -> anyhow::Result<ExitCode> {
    let recording = botronka_bus::read_recording(file)?;
    let report = crate::replay::replay(settings, &recording);
    print_stdout(&report.render());
    Ok(if report.divergence.is_none() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
