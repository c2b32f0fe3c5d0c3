//! `botronka faces`: the seven emotions drawn as PNG files.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context as _;

use crate::output::print_stdout;

pub(crate) fn faces(out: &Path) -> anyhow::Result<ExitCode> {
    use botronka_feedback::{Screen, render};
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    for emotion in botronka_bus::Emotion::ALL {
        let screen =
            Screen { emotion, subtitle: "42cm anna FRIEND".into(), mic_on: emotion == botronka_bus::Emotion::Happy };
        let path = out.join(format!("{emotion}.png"));
        render(&screen).write_png(&path, 4)?;
        print_stdout(&format!("{}\n", path.display()));
    }
    Ok(ExitCode::SUCCESS)
}
