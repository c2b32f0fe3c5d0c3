//! `botronka check-config` and `botronka console-token`.

use std::process::ExitCode;

use anyhow::Context as _;

use crate::output::print_stdout;
use crate::settings::Settings;

pub(crate) fn print_config(loaded: &crate::settings::Loaded) -> anyhow::Result<ExitCode> {
    let mut out = String::from("# defaults: built in (config/default.toml)\n");
    for file in &loaded.files {
        out.push_str(&format!("# merged file: {}\n", file.display()));
    }
    for key in &loaded.env_keys {
        out.push_str(&format!("# from the environment: {key}\n"));
    }
    out.push_str(&toml::to_string(&loaded.settings).context("cannot print the configuration as TOML")?);
    print_stdout(&out);
    // A missing model is a warning: the configuration is valid, and the rest of the robot works.
    for missing in crate::parts::missing_parts(&loaded.settings) {
        eprintln!("botronka: warning: {:?} will not work: {}", missing.part, missing.problem);
    }
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn console_token(settings: &Settings) -> anyhow::Result<ExitCode> {
    let token = botronka_console::auth::load_or_create_token(&botronka_console::token_path(&settings.paths.data_dir))?;
    print_stdout(&format!("{token}\n"));
    Ok(ExitCode::SUCCESS)
}
