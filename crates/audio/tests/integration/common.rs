//! Helpers shared by the audio crate's integration tests and its voice bench (which uses some of them).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use botronka_audio::echo::EchoReference;
use botronka_audio::wav::read_wav;
use botronka_audio::whisper::{SttSettings, Whisper};
use botronka_audio::{
    AudioConfig, HearingSettings, LoadTranscriber, SimMicrophone, Transcriber, TurnEnd, clip_channel, run_audio_io,
    run_stt, transcriber_slot,
};
use botronka_bus::motion::Grammar;
use botronka_bus::{ActorContext, Bus, Event, Identity, Source, Trust};
use botronka_cognition::turn_end::judge_with;
use tokio_util::sync::CancellationToken;

/// The shipped `[audio]` section.
pub(crate) fn default_audio() -> AudioConfig {
    let defaults: toml::Table =
        toml::from_str(include_str!("../../../../config/default.toml")).expect("defaults parse");
    defaults["audio"].clone().try_into().expect("the default [audio] section")
}

pub(crate) fn models() -> PathBuf {
    let dir = std::env::var_os("BOTRONKA_MODELS")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/models"), PathBuf::from);
    assert!(dir.is_dir(), "real engine missing: models folder {} (set BOTRONKA_MODELS)", dir.display());
    dir
}

/// A path `cargo xtask test` locates in its venv and passes as `variable`.
pub(crate) fn engine(variable: &str) -> PathBuf {
    let path = std::env::var_os(variable)
        .map(PathBuf::from)
        .unwrap_or_else(|| panic!("real engine missing: {variable} (cargo xtask test sets it)"));
    assert!(path.exists(), "real engine missing: {variable}={} does not exist", path.display());
    path
}

/// The robot's shipped STT settings on one thread.
pub(crate) fn whisper_settings() -> SttSettings {
    SttSettings { threads: 1, ..SttSettings::from_config(&default_audio().stt) }
}

/// The shipped whisper model with the shipped settings, one thread.
pub(crate) fn whisper() -> Whisper {
    Whisper::load(&models().join(default_audio().stt.model), whisper_settings()).expect("the real model loads")
}

/// `text` spoken by espeak-ng into a WAV in `dir`.
pub(crate) fn speak(dir: &Path, text: &str) -> PathBuf {
    speak_as(dir, "en-us", text)
}

/// `text` spoken by espeak-ng's `voice` into a WAV in `dir`.
pub(crate) fn speak_as(dir: &Path, voice: &str, text: &str) -> PathBuf {
    let name: String = text.chars().take(60).map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    let path = dir.join(format!("{voice}-{name}-{}.wav", text.len()));
    let status = std::process::Command::new("espeak-ng")
        .args(["-v", voice, "-s", "150", "-w"])
        .arg(&path)
        .arg(text)
        .status()
        .expect("real engine missing: espeak-ng (cargo xtask test installs it)");
    assert!(status.success(), "espeak-ng failed for {text:?}");
    path
}

/// Lower case, no punctuation, small numbers as words (whisper writes "2 seconds"; the motion
/// grammar reads both).
pub(crate) fn normalised(text: &str) -> String {
    const NUMBERS: [&str; 11] = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"];
    let plain: String =
        text.to_lowercase().chars().filter(|c| c.is_alphanumeric() || c.is_whitespace() || *c == '-').collect();
    plain
        .split_whitespace()
        .map(|word| word.parse::<usize>().ok().and_then(|n| NUMBERS.get(n)).map_or(word, |name| name))
        .collect::<Vec<_>>()
        .join(" ")
}

/// What whisper hears in 16 kHz samples.
pub(crate) fn transcribe(whisper: &Whisper, samples: &[f32]) -> String {
    whisper.transcribe(samples, Arc::new(AtomicBool::new(false))).expect("transcribed").unwrap_or_default()
}

/// What whisper hears in a WAV file (any rate).
pub(crate) fn heard(whisper: &Whisper, wav: &Path) -> String {
    transcribe(whisper, &read_wav(wav).expect("readable"))
}

/// The real `audio_io` and `stt` children on `bus` (spawned on the current runtime), hearing
/// `microphone` through `transcriber` with cognition's end-of-turn judgement, and a friend in
/// view, so the mic is open.
pub(crate) fn spawn_hearing(
    bus: &Bus,
    config: &AudioConfig,
    transcriber: Arc<dyn Transcriber>,
    microphone: &SimMicrophone,
) {
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let (clips, inbox) = clip_channel();
    let loaded = transcriber_slot();
    let turn_end = TurnEnd { transcriber: loaded.subscribe(), complete: Arc::new(judge_with(Grammar::default())) };
    let load: LoadTranscriber = Arc::new(move || Ok(Arc::clone(&transcriber)));
    tokio::spawn(run_stt(ctx.clone(), HearingSettings { audio: config.clone(), load: Some(load), inbox, loaded }));
    let (mic, audio) = (Arc::new(microphone.clone()), config.clone());
    tokio::spawn(
        async move { run_audio_io(ctx, &audio, Some(mic), clips, EchoReference::default(), Some(turn_end)).await },
    );
    let anna = Identity { face_present: true, name: Some("anna".into()), trust: Trust::Friend, ..Identity::nobody() };
    bus.publish(Source::Vision, Event::IdentityObserved(anna));
}
