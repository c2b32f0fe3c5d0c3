//! The echo canceller on real speech: the robot's voice (espeak-ng) comes back through a room
//! (delay, reflections, loss) while a person (another espeak-ng voice) says a command over it.
//! Whisper tiny.en judges what is left. `cargo xtask test` runs these (`--ignored`).
// Real engines take real time: these tests log wall-clock durations (never assert on them).
#![allow(clippy::disallowed_methods)]

use std::path::Path;
use std::time::Duration;

use botronka_audio::canceller::{Cleaned, EchoCanceller};
use botronka_audio::echo::{EchoGate, EchoReference};
use botronka_audio::vad::{Classifier, Frame, segments};
use botronka_audio::wav::{f32_to_pcm, pcm_to_f32, read_wav};
use tokio::time::Instant;

use crate::common::{default_audio, normalised, speak_as, transcribe, whisper};

const RATE: usize = 16_000;

/// The frames are 30 ms.
const FRAME: usize = 480;

/// `text` said by espeak-ng's `voice`, at 16 kHz.
fn said(dir: &Path, voice: &str, text: &str) -> Vec<f32> {
    read_wav(&speak_as(dir, voice, text)).expect("readable")
}

/// The robot's long reply, in espeak-ng's default voice.
fn robot_voice(dir: &Path) -> Vec<f32> {
    said(
        dir,
        "en-us",
        "Hello, I am Botronka. It is a lovely day today, and I would like to tell you about the moon, \
         which is very far away from us, and about the stars around it.",
    )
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

/// `mic` high-passed through a canceller 30 ms frame by 30 ms frame, as the framing thread runs it, with
/// `played` starting on the speaker as the first frame's capture begins, each frame stamped up to
/// `jitter_ms` late (as a sound card's callbacks are).
struct Cancelled {
    /// What the speaker played.
    reference: EchoReference,
    /// Each frame as the canceller made it, and when its last sample was captured.
    frames: Vec<(Cleaned, Instant)>,
}

impl Cancelled {
    async fn run(played: &[f32], mic: &[f32], jitter_ms: u64) -> Cancelled {
        let reference = EchoReference::default();
        let mut canceller = EchoCanceller::new(reference.clone());
        reference.playing(played.to_vec());
        let last_sample = Duration::from_micros(62) + Duration::from_nanos(500);
        let started = std::time::Instant::now();
        let mut frames = Vec::with_capacity(mic.len() / FRAME);
        let heard = botronka_audio::high_pass::HighPass::default().filter(&f32_to_pcm(mic));
        for (index, frame) in heard.chunks_exact(FRAME).enumerate() {
            tokio::time::advance(Duration::from_millis(30)).await;
            // A fixed pattern of lateness, 0 to `jitter_ms`.
            let late = Duration::from_millis((index as u64 * 7) % (jitter_ms + 1));
            let at = Instant::now() - last_sample;
            frames.push((canceller.clean(frame, at + late), at));
        }
        let seconds = mic.len() as f64 / RATE as f64;
        eprintln!("echo canceller: {seconds:.1} s of audio in {} ms", started.elapsed().as_millis());
        Cancelled { reference, frames }
    }

    /// The linear filter's output, −1..1.
    fn linear(&self) -> Vec<f32> {
        pcm_to_f32(&self.frames.iter().flat_map(|(cleaned, _)| cleaned.linear.iter().copied()).collect::<Vec<_>>())
    }

    /// The suppressed output, −1..1.
    fn suppressed(&self) -> Vec<f32> {
        pcm_to_f32(&self.frames.iter().flat_map(|(cleaned, _)| cleaned.suppressed.iter().copied()).collect::<Vec<_>>())
    }

    /// When `audio_io` would hear someone talking over the robot, as a frame index: the first of
    /// `barge_in` frames in a row that webrtc-vad calls speech (in the suppressed output) and the
    /// echo gate does not explain (in the linear output, believing the canceller's estimate as
    /// `gate` says).
    fn barge_in(&self, gate: EchoGate, barge_in: usize) -> Option<usize> {
        let mut classifier = Classifier::new(default_audio().vad.aggressiveness);
        let mut run = 0;
        for (index, (cleaned, at)) in self.frames.iter().enumerate() {
            let frame =
                Frame { samples: cleaned.linear.clone(), speech: true, echo_removed_db: cleaned.echo_removed_db };
            let speech = classifier.classify(cleaned.suppressed.clone()).speech
                && !gate.explains(&self.reference, &frame, Duration::from_millis(30), *at, 0.0);
            run = if speech { run + 1 } else { 0 };
            if run == barge_in {
                return Some(index + 1 - barge_in);
            }
        }
        None
    }
}

fn energy(samples: &[f32]) -> f64 {
    samples.iter().map(|&s| f64::from(s) * f64::from(s)).sum::<f64>() / samples.len().max(1) as f64
}

#[tokio::test(start_paused = true)]
#[ignore = "real engine: cargo xtask test"]
async fn the_robots_voice_is_cancelled_and_a_person_talking_over_it_is_heard_word_for_word() {
    let dir = tempfile::tempdir().unwrap();
    let robot = robot_voice(dir.path());
    let command = "move forward for two seconds";
    let person = said(dir.path(), "en-us+f3", command);
    let len = robot.len() + RATE;
    let echo = through_the_room(&robot, len);

    // The echo alone: after a second to converge, far down, and no speech for the VAD.
    let cancelled = Cancelled::run(&robot, &echo, 0).await;
    let (linear, suppressed) = (cancelled.linear(), cancelled.suppressed());
    let converged = RATE;
    let down_db = |out: &[f32]| 10.0 * (energy(&echo[converged..]) / energy(&out[converged..]).max(1e-12)).log10();
    let (linear_db, suppressed_db) = (down_db(&linear), down_db(&suppressed));
    eprintln!("echo canceller: echo down by {linear_db:.1} dB (linear), {suppressed_db:.1} dB (suppressed)");
    assert!(linear_db > 12.0, "the robot's echo is down by only {linear_db:.1} dB in the linear output");
    assert!(suppressed_db > 30.0, "the robot's echo is down by only {suppressed_db:.1} dB after suppression");
    let vad = default_audio().vad;
    let heard = segments(&f32_to_pcm(&suppressed[converged..]), &vad);
    // The same through a sound card whose stamps are up to 12 ms late: the speaker is read on.
    let jittered_db = down_db(&Cancelled::run(&robot, &echo, 12).await.linear());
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
    let cleaned = Cancelled::run(&robot, &mic, 0).await.linear();
    let whisper = whisper();
    let span = from - RATE / 4..(from + person.len() + RATE / 2).min(cleaned.len());
    let raw_text = transcribe(&whisper, &mic[span.clone()]);
    let text = transcribe(&whisper, &cleaned[span]);
    let alone = transcribe(&whisper, &[vec![0.0; RATE / 4], person.clone(), vec![0.0; RATE / 2]].concat());
    eprintln!("echo canceller: heard {text:?} (without it: {raw_text:?}; the person alone: {alone:?})");
    assert_eq!(normalised(&alone), command, "whisper hears the person alone (else the test proves nothing)");
    assert_eq!(normalised(&text), command, "the person's words under the robot's voice");
}

/// A person 12 dB under what the robot plays (quieter than its echo at the mic) says "wait" over
/// it: with the canceller believed, the barge-in comes within a few frames of their first word; the
/// echo alone, converging filter included, never makes one.
#[tokio::test(start_paused = true)]
#[ignore = "real engine: cargo xtask test"]
async fn a_person_softer_than_the_robots_echo_barges_in_and_the_echo_alone_never_does() {
    let dir = tempfile::tempdir().unwrap();
    let robot = robot_voice(dir.path());
    let peak = |samples: &[f32]| samples.iter().fold(0.0_f32, |peak, s| peak.max(s.abs()));
    let person = said(dir.path(), "en-us+f3", "wait a moment please");
    let scale = 0.25 * peak(&robot) / peak(&person);
    let person: Vec<f32> = person.iter().map(|s| s * scale).collect();
    let len = robot.len() + RATE;
    let echo = through_the_room(&robot, len);
    eprintln!(
        "barge-in: the robot plays at peak {:.2}, its echo reaches the mic at {:.2}, the person at {:.2}",
        peak(&robot),
        peak(&echo),
        peak(&person)
    );
    let duplex = default_audio().duplex;
    let (believed, untrusting) = (duplex.echo_gate(), EchoGate { canceller_trust_db: 0.0, ..duplex.echo_gate() });
    let barge_in = duplex.barge_in_ms.div_ceil(30) as usize;

    let alone = Cancelled::run(&robot, &echo, 0).await;
    assert_eq!(alone.barge_in(believed, barge_in), None, "the robot's own voice cut itself");

    // From 4 s on, the person: their first audible sample is the onset.
    let from = 4 * RATE;
    let onset = from + person.iter().position(|s| s.abs() > 0.01).expect("they say something");
    let mut mic = echo.clone();
    for (at, sample) in mic.iter_mut().skip(from).zip(&person) {
        *at += sample;
    }
    let over = Cancelled::run(&robot, &mic, 0).await;
    let after_onset = |frame: Option<usize>| frame.map(|frame| ((frame * FRAME) as f64 - onset as f64) / RATE as f64);
    let (with_trust, without) =
        (after_onset(over.barge_in(believed, barge_in)), after_onset(over.barge_in(untrusting, barge_in)));
    eprintln!(
        "barge-in: speech onset to the first frame of the barge-in {with_trust:?} s (the gate not believing the canceller: {without:?} s)"
    );
    let with_trust = with_trust.expect("the person never barged in");
    assert!((-0.1..0.3).contains(&with_trust), "the barge-in began {with_trust:.2} s after their onset");
}
