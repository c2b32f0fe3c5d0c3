//! The real whisper tiny.en on real speech made with espeak-ng: `cargo xtask test` runs these
//! (`--ignored`) with the models folder and espeak-ng installed.
// Real engines take real time: these tests log wall-clock durations (never assert on them).
#![allow(clippy::disallowed_methods)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use botronka_audio::stt::{SttSettings, Whisper, read_wav};
use botronka_audio::wake::WakeRules;

fn models() -> PathBuf {
    let dir = std::env::var_os("BOTRONKA_MODELS")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/models"), PathBuf::from);
    assert!(dir.is_dir(), "real engine missing: models folder {} (set BOTRONKA_MODELS)", dir.display());
    dir
}

/// The initial prompt the robot ships with (`[audio.stt].initial_prompt`).
fn default_prompt() -> String {
    let defaults: toml::Table = toml::from_str(include_str!("../../../config/default.toml")).expect("defaults parse");
    defaults["audio"]["stt"]["initial_prompt"].as_str().expect("a prompt").to_owned()
}

fn whisper() -> Whisper {
    let settings =
        SttSettings { language: "en".into(), threads: 1, initial_prompt: default_prompt(), min_text_chars: 2 };
    Whisper::load(&models().join("ggml-tiny.en.bin"), settings).expect("the real model loads")
}

/// `text` spoken by espeak-ng into a WAV in `dir`.
fn speak(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join(format!("{}.wav", text.replace([' ', ','], "_")));
    let status = std::process::Command::new("espeak-ng")
        .args(["-v", "en-us", "-s", "150", "-w"])
        .arg(&path)
        .arg(text)
        .status()
        .expect("real engine missing: espeak-ng (cargo xtask test installs it)");
    assert!(status.success(), "espeak-ng failed for {text:?}");
    path
}

/// Lower case, no punctuation, small numbers as words (whisper writes "2 seconds"; the motion
/// grammar reads both).
fn normalised(text: &str) -> String {
    const NUMBERS: [&str; 11] = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"];
    let plain: String =
        text.to_lowercase().chars().filter(|c| c.is_alphanumeric() || c.is_whitespace() || *c == '-').collect();
    plain
        .split_whitespace()
        .map(|word| word.parse::<usize>().ok().and_then(|n| NUMBERS.get(n)).map_or(word, |name| name))
        .collect::<Vec<_>>()
        .join(" ")
}

fn heard(whisper: &Whisper, wav: &Path) -> String {
    let samples = read_wav(wav).expect("readable");
    whisper.transcribe(&samples, Arc::new(AtomicBool::new(false))).expect("transcribed").unwrap_or_default()
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn robot_commands_transcribe_exactly_and_wake_phrases_wake() {
    let whisper = whisper();
    let dir = tempfile::tempdir().unwrap();
    let commands = [
        "move forward for two seconds",
        "turn left",
        "stop",
        "what is your name",
        "who am i",
        "register me as a new friend",
        "follow me",
        "go back",
        "hello botronka",
        "wake up botronka",
    ];
    let mut exact = 0;
    for command in commands {
        let started = std::time::Instant::now();
        let text = heard(&whisper, &speak(dir.path(), command));
        eprintln!("stt: {command:?} → {text:?} in {} ms", started.elapsed().as_millis());
        if normalised(&text) == command {
            exact += 1;
        }
    }
    assert!(exact >= 8, "{exact} of 10 commands transcribed exactly");
    let rules = WakeRules { names: vec!["botronka".into(), "biedronka".into()], name_similarity: 0.74 };
    // Said as people say them, with a pause after the greeting.
    for phrase in ["hello, botronka", "wake up, botronka"] {
        let text = heard(&whisper, &speak(dir.path(), phrase));
        assert!(rules.is_wake_phrase(&text), "{phrase:?} heard as {text:?} is not a wake phrase");
    }
    let text = heard(&whisper, &speak(dir.path(), "hey you"));
    assert!(!rules.is_wake_phrase(&text), "\"hey you\" heard as {text:?} woke the robot");
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn a_cancelled_transcription_stops_and_says_so() {
    let whisper = whisper();
    let dir = tempfile::tempdir().unwrap();
    let samples = read_wav(&speak(dir.path(), "move forward for two seconds")).expect("readable");
    let result = whisper.transcribe(&samples, Arc::new(AtomicBool::new(true)));
    assert!(matches!(result, Err(botronka_audio::stt::SttError::Cancelled)), "{result:?}");
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn a_transcription_cancelled_while_running_is_reported_cancelled() {
    let whisper = whisper();
    let dir = tempfile::tempdir().unwrap();
    let mut samples =
        read_wav(&speak(dir.path(), "move forward for two seconds and then turn left")).expect("readable");
    samples.resize(16_000 * 25, 0.0);
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&cancel);
    let canceller = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(100));
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let started = std::time::Instant::now();
    let result = whisper.transcribe(&samples, cancel);
    canceller.join().unwrap();
    assert!(matches!(result, Err(botronka_audio::stt::SttError::Cancelled)), "{result:?}");
    eprintln!("cancelled after {} ms", started.elapsed().as_millis());
}
