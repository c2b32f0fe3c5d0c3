//! cpal capture and playback through real ALSA, on a test `asoundrc`: the default device is a
//! `plug` (so cpal may pick any rate and format) over a `file` PCM over `null`, which reads what
//! the microphone "hears" from a raw file and writes what the speaker plays to another.
//!
//! Each check runs in a child process whose `HOME` holds that `.asoundrc` (ALSA reads
//! `~/.asoundrc`; the test never touches the machine's own sound configuration).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use botronka_audio::echo::{EchoReference, SoundStarts};
use botronka_audio::mic::Captured;
use botronka_audio::playback::{Aplay, Player};
use botronka_audio::sound_card::{CpalMicrophone, CpalPlayer};
use botronka_audio::{Microphone, VadConfig};

const ROLE: &str = "BOTRONKA_ALSA_ROLE";

use crate::common;

fn vad() -> VadConfig {
    common::default_audio().vad
}

/// A 440 Hz tone at amplitude 8000 (RMS ≈ 5657) over a DC offset of 3000 (a cheap microphone's),
/// 16 kHz mono, 2 s.
fn tone() -> Vec<i16> {
    (0..32_000)
        .map(|i| (3000.0 + 8000.0 * (2.0 * std::f64::consts::PI * 440.0 * f64::from(i) / 16_000.0).sin()) as i16)
        .collect()
}

fn write_asoundrc(home: &Path) {
    let rc = format!(
        "pcm.!default {{\n  type plug\n  slave {{ pcm \"tap\"; format S16_LE; rate 16000; channels 1 }}\n}}\n\
         pcm.tap {{\n  type file\n  slave.pcm \"null\"\n  file \"{0}/played.raw\"\n  infile \"{0}/heard.raw\"\n  format \"raw\"\n}}\n",
        home.display()
    );
    std::fs::write(home.join(".asoundrc"), rc).unwrap();
    let heard: Vec<u8> = tone().iter().flat_map(|sample| sample.to_le_bytes()).collect();
    std::fs::write(home.join("heard.raw"), heard).unwrap();
}

/// Runs `role` in a child process with the test sound card; returns the card's folder.
fn with_test_card(role: &str) -> tempfile::TempDir {
    let home = tempfile::tempdir().unwrap();
    write_asoundrc(home.path());
    let output = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "sound_card::child", "--nocapture", "--test-threads=1"])
        .env(ROLE, role)
        .env("HOME", home.path())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{role} failed:\n{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    home
}

/// The child side: does nothing unless started by one of the tests below.
#[test]
fn child() {
    let Ok(role) = std::env::var(ROLE) else { return };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        match role.as_str() {
            "capture" => capture().await,
            "cpal-playback" => play(&CpalPlayer { device: None }).await,
            "aplay-playback" => play(&Aplay { device: None }).await,
            other => panic!("unknown role {other}"),
        }
    });
}

async fn capture() {
    let missing = CpalMicrophone { device: Some("no-such-card".into()) }
        .open(&vad(), None)
        .expect_err("no such device")
        .to_string();
    assert!(missing.starts_with("microphone \"no-such-card\": there is no microphone of that name"), "{missing}");
    let mut stream = CpalMicrophone { device: None }.open(&vad(), None).expect("the default microphone opens");
    let mut frames = Vec::new();
    while frames.len() < 40 {
        match tokio::time::timeout(Duration::from_secs(5), stream.recv()).await.expect("frames arrive") {
            Some(Captured::Frame { frame, at }) => frames.push((frame, at)),
            other => panic!("the capture stopped: {other:?}"),
        }
    }
    assert!(frames.iter().all(|(frame, _)| frame.samples.len() == 480), "30 ms frames at 16 kHz");
    assert!(frames.windows(2).all(|pair| pair[0].1 <= pair[1].1), "each frame captured after the one before");
    // Past the resampler's start-up delay, the tone comes through at its level, and the offset
    // does not (the framer's high-pass filter).
    let samples: Vec<i16> = frames[10..30].iter().flat_map(|(frame, _)| frame.samples.iter().copied()).collect();
    let rms = (samples.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / samples.len() as f64).sqrt();
    assert!((5000.0..6300.0).contains(&rms), "tone RMS {rms:.0}, expected about 5657");
    let mean = samples.iter().map(|&s| f64::from(s)).sum::<f64>() / samples.len() as f64;
    assert!(mean.abs() < 100.0, "the DC offset of 3000 is out: mean {mean:.0}");
}

async fn play(player: &dyn Player) {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    let tone: Vec<i16> = (0..22_050).map(|i| (8000.0 * (f64::from(i) * 0.1).sin()) as i16).collect();
    botronka_audio::wav::write_wav(&wav, 22_050, &tone).unwrap();
    // The echo reference learns when the tone is heard: once the player has started, not before.
    let reference = EchoReference::default();
    let asked = tokio::time::Instant::now();
    let starts = SoundStarts::of(&reference, vec![0.5; 16_000]);
    player.play(&wav, "a tone", Duration::from_secs(1), starts).await.expect("the tone plays");
    let started = reference.started().expect("the player said when its sound started");
    assert!(started >= asked, "the tone's start is stamped after it was asked for");
}

#[test]
fn the_microphone_delivers_16_khz_frames_from_a_48_khz_capable_device() {
    with_test_card("capture");
}

/// What the test card's speaker received, as 16 kHz samples.
fn played(card: &tempfile::TempDir) -> Vec<i16> {
    let bytes = std::fs::read(card.path().join("played.raw")).expect("the speaker was written");
    bytes.chunks_exact(2).map(|pair| i16::from_le_bytes([pair[0], pair[1]])).collect()
}

/// The whole second of tone arrived (the null card is not paced, so silence may follow).
fn assert_the_tone_played(samples: &[i16]) {
    assert!(samples.len() >= 16_000, "{} samples played, expected a second", samples.len());
    let tone = &samples[500..15_500];
    let rms = (tone.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / tone.len() as f64).sqrt();
    assert!(rms > 4000.0, "tone RMS {rms:.0} over the second, expected about 5657");
}

#[test]
fn cpal_plays_a_wav_to_its_end() {
    assert_the_tone_played(&played(&with_test_card("cpal-playback")));
}

#[test]
fn aplay_plays_a_wav_to_its_end() {
    assert_the_tone_played(&played(&with_test_card("aplay-playback")));
}
