//! The echo canceller on real speech: the robot's voice (espeak-ng) comes back through a room
//! (delay, reflections, loss) while a person (another espeak-ng voice) says a command over it.
//! Whisper tiny.en judges what is left. `cargo xtask test` runs these (`--ignored`).
// Real engines take real time: these tests log wall-clock durations (never assert on them).
#![allow(clippy::disallowed_methods)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use botronka_audio::canceller::EchoCanceller;
use botronka_audio::echo::EchoReference;
use botronka_audio::vad::segments;
use botronka_audio::wav::{f32_to_pcm, pcm_to_f32, read_wav};
use tokio::time::Instant;

use crate::common::{default_audio, normalised, transcribe, whisper};

const RATE: usize = 16_000;

/// `text` said by espeak-ng's `voice` into a WAV in `dir`, read back at 16 kHz.
fn said(dir: &Path, voice: &str, text: &str) -> Vec<f32> {
    let path: PathBuf = dir.join(format!("{voice}-{}.wav", text.len()));
    let status = std::process::Command::new("espeak-ng")
        .args(["-v", voice, "-s", "150", "-w"])
        .arg(&path)
        .arg(text)
        .status()
        .expect("real engine missing: espeak-ng (cargo xtask test installs it)");
    assert!(status.success(), "espeak-ng failed for {text:?}");
    read_wav(&path).expect("readable")
}

/// What a microphone 40 cm from the speaker hears of `played`: the direct sound 35 ms later at
/// a third of its level, and three reflections dying away over a tenth of a second.
fn through_the_room(played: &[f32], len: usize) -> Vec<f32> {
    const PATHS: [(f32, f32); 4] = [(0.035, 0.33), (0.048, 0.15), (0.071, 0.08), (0.104, 0.04)];
    let mut heard = vec![0.0_f32; len];
    for (delay_s, gain) in PATHS {
        let delay = (delay_s * RATE as f32) as usize;
        for (at, sample) in heard.iter_mut().skip(delay).zip(played) {
            *at += gain * sample;
        }
    }
    heard
}

/// `mic` through a canceller 30 ms frame by 30 ms frame, as the framing thread runs it, with
/// `played` starting on the speaker as the first frame's capture begins, each frame stamped up to
/// `jitter_ms` late (as a sound card's callbacks are): the linear output and the suppressed one.
async fn cancelled(played: &[f32], mic: &[f32], jitter_ms: u64) -> (Vec<f32>, Vec<f32>) {
    let reference = EchoReference::default();
    let mut canceller = EchoCanceller::new(reference.clone());
    reference.playing(played.to_vec());
    let last_sample = Duration::from_micros(62) + Duration::from_nanos(500);
    let started = std::time::Instant::now();
    let (mut linear, mut suppressed) = (Vec::with_capacity(mic.len()), Vec::with_capacity(mic.len()));
    for (index, frame) in f32_to_pcm(mic).chunks_exact(480).enumerate() {
        tokio::time::advance(Duration::from_millis(30)).await;
        // A fixed pattern of lateness, 0 to `jitter_ms`.
        let late = Duration::from_millis((index as u64 * 7) % (jitter_ms + 1));
        let cleaned = canceller.clean(frame, Instant::now() - last_sample + late);
        linear.extend(cleaned.linear);
        suppressed.extend(cleaned.suppressed);
    }
    let seconds = mic.len() as f64 / RATE as f64;
    eprintln!("echo canceller: {seconds:.1} s of audio in {} ms", started.elapsed().as_millis());
    (pcm_to_f32(&linear), pcm_to_f32(&suppressed))
}

fn energy(samples: &[f32]) -> f64 {
    samples.iter().map(|&s| f64::from(s) * f64::from(s)).sum::<f64>() / samples.len().max(1) as f64
}

#[tokio::test(start_paused = true)]
#[ignore = "real engine: cargo xtask test"]
async fn the_robots_voice_is_cancelled_and_a_person_talking_over_it_is_heard_word_for_word() {
    let dir = tempfile::tempdir().unwrap();
    let robot = said(
        dir.path(),
        "en-us",
        "Hello, I am Botronka. It is a lovely day today, and I would like to tell you about the moon, \
         which is very far away from us, and about the stars around it.",
    );
    let command = "move forward for two seconds";
    let person = said(dir.path(), "en-us+f3", command);
    let len = robot.len() + RATE;
    let echo = through_the_room(&robot, len);

    // The echo alone: after a second to converge, far down, and no speech for the VAD.
    let (linear, suppressed) = cancelled(&robot, &echo, 0).await;
    let converged = RATE;
    let down_db = |out: &[f32]| 10.0 * (energy(&echo[converged..]) / energy(&out[converged..]).max(1e-12)).log10();
    let (linear_db, suppressed_db) = (down_db(&linear), down_db(&suppressed));
    eprintln!("echo canceller: echo down by {linear_db:.1} dB (linear), {suppressed_db:.1} dB (suppressed)");
    assert!(linear_db > 12.0, "the robot's echo is down by only {linear_db:.1} dB in the linear output");
    assert!(suppressed_db > 30.0, "the robot's echo is down by only {suppressed_db:.1} dB after suppression");
    let vad = default_audio().vad;
    let heard = segments(&f32_to_pcm(&suppressed[converged..]), &vad);
    // The same through a sound card whose stamps are up to 12 ms late: the speaker is read on.
    let (jittered, _) = cancelled(&robot, &echo, 12).await;
    let jittered_db = down_db(&jittered);
    eprintln!("echo canceller: echo down by {jittered_db:.1} dB (linear, stamps up to 12 ms late)");
    assert!(jittered_db > 12.0, "with jittery stamps the echo is down by only {jittered_db:.1} dB");
    assert!(
        heard.is_empty(),
        "the robot's own voice opened recordings: {:?}",
        heard.iter().map(|s| (s.start_s, s.end_s)).collect::<Vec<_>>()
    );

    // A person says a command over the robot, from 3 s on: whisper hears them whole.
    let from = 3 * RATE;
    let mut mic = echo.clone();
    for (at, sample) in mic.iter_mut().skip(from).zip(&person) {
        *at += sample;
    }
    let (cleaned, _) = cancelled(&robot, &mic, 0).await;
    let whisper = whisper();
    let span = from - RATE / 4..(from + person.len() + RATE / 2).min(cleaned.len());
    let raw_text = transcribe(&whisper, &mic[span.clone()]);
    let text = transcribe(&whisper, &cleaned[span]);
    let alone = transcribe(&whisper, &[vec![0.0; RATE / 4], person.clone(), vec![0.0; RATE / 2]].concat());
    eprintln!("echo canceller: heard {text:?} (without it: {raw_text:?}; the person alone: {alone:?})");
    assert_eq!(normalised(&alone), command, "whisper hears the person alone (else the test proves nothing)");
    assert_eq!(normalised(&text), command, "the person's words under the robot's voice");
}
