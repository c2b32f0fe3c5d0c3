//! The real engines for the whole-robot tests (`tests/integration/robot.rs`) and the conversation bench
//! (`benches/conversation.rs`): each comes from the variable `cargo xtask test` sets.
#![allow(dead_code)] // the bench uses some of them

use std::path::Path;

use botronka::settings::{Environ, Settings, load};

/// The configuration every test passes explicitly, so no test reads /etc/botronka.
pub(crate) fn test_settings() -> Settings {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/test.toml");
    load(Some(&file), &Environ::default()).expect("the test config loads").settings
}

pub(crate) fn engine(variable: &str) -> String {
    std::env::var(variable).unwrap_or_else(|_| panic!("real engine missing: {variable} (cargo xtask test sets it)"))
}

/// `settings` with `sim.audio = "speech"`: espeak-ng people in the simulated room, whisper, and
/// Piper writing the robot's replies into `speaker`.
pub(crate) fn speaking(mut settings: Settings, speaker: &Path) -> Settings {
    settings.sim.audio = botronka_hal::sim::SimAudio::Speech;
    settings.sim.speaker_dir = Some(speaker.to_owned());
    settings.paths.models_dir = engine("BOTRONKA_MODELS").into();
    settings.audio.tts.piper_python = engine("BOTRONKA_PIPER_PYTHON");
    settings.audio.tts.voice = engine("BOTRONKA_PIPER_VOICE");
    settings
}

/// `settings` with the real llama-server spawned on a free loopback port, one thread.
pub(crate) fn with_llm(mut settings: Settings) -> Settings {
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port").local_addr().expect("address").port();
    let llm = &mut settings.cognition.llm;
    llm.enabled = true;
    llm.url = format!("http://127.0.0.1:{port}");
    llm.server.spawn = true;
    llm.server.binary = engine("BOTRONKA_LLAMA_SERVER");
    llm.server.model = engine("BOTRONKA_LLM_MODEL");
    llm.server.threads = 1;
    settings
}
