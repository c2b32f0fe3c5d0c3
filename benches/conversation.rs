//! The whole robot in the simulator, every real engine but the hardware (espeak-ng people in the
//! simulated room, the VAD, whisper, the agent with llama-server, Piper), beside the original's way
//! in the same run (`cargo xtask bench` sets the engines' variables):
//! - end of speech → first reply audio, on the fast path and on the LLM path (its acknowledgement
//!   and its first words);
//! - "stop" said while the wheels turn → the wheels stopped (`MotionChanged`).
//!
//! The original's way: the 0.7 s hangover, whisper loaded for each utterance with beam 5, a Piper
//! process per phrase through a phrase cache, the LLM's reply generated whole before it is said,
//! no filler. Speech ends are the simulated microphone's (the frame with the last audible sample);
//! "first audio" is `SpeechStarted`, when the player begins. Each figure is over individual turns.
#![allow(missing_docs, reason = "criterion_group! makes a public function without docs; a bench is no library")]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use botronka::settings::Settings;
use botronka::sim;
use botronka_audio::original::{PerPhraseVoice, PiperPerPhrase, WhisperPerUtterance};
use botronka_audio::voice::PhraseCache;
use botronka_audio::whisper::SttSettings;
use botronka_audio::{LoadTranscriber, Transcriber};
use botronka_bus::{Envelope, Event, Route, SpeechKind};
use botronka_hal::sim::Scenario;
use criterion::{Criterion, criterion_group, criterion_main};
use tokio_util::sync::CancellationToken;

#[path = "../tests/integration/common.rs"]
mod common;

/// `cargo bench` measures; under `cargo test` (the real-engine phase) one round of ours and the
/// original's way checks the bench.
fn measuring() -> bool {
    std::env::args().any(|arg| arg == "--bench")
}

/// Time for start-up (llama-server loading, the phrase cache filling) before anyone speaks.
const LEAD: Duration = Duration::from_secs(30);
/// One round: two fast-path questions, one for the LLM, a drive stopped by voice.
const ROUND: Duration = Duration::from_secs(56);

/// What is said in each round, and when (from the round's start).
const SAID: [(u64, &str); 5] = [
    (0, "who are you"),
    (6, "what time is it"),
    (12, "tell me something about the moon"),
    (40, "move forward for five seconds"),
    (45, "stop"),
];

fn scenario(rounds: usize) -> String {
    let mut text = format!(
        "duration {} s\nknown \"anna\" as owner\nat 500 ms: person \"anna\" appears\n",
        (LEAD + ROUND * rounds as u32).as_secs()
    );
    for round in 0..rounds as u64 {
        for (at, words) in SAID {
            let at = LEAD.as_secs() + round * ROUND.as_secs() + at;
            text.push_str(&format!("at {at} s: says \"{words}\"\n"));
        }
    }
    text
}

/// The original's settings: the long hangover only, beam 5, the reply whole, no filler.
fn the_originals(mut settings: Settings) -> Settings {
    settings.audio.vad.look_ms = 0;
    settings.audio.stt.beam_size = 5;
    settings.cognition.llm.stream = false;
    settings.cognition.agent.filler_speech = false;
    settings
}

/// The original's whisper (the f16 model, loaded per utterance) and voice (a Piper process per
/// phrase, its cache kept between runs as the original's /tmp cache was).
fn refit_the_originals(settings: &Settings) -> impl FnOnce(&mut botronka::devices::Devices) + use<> {
    let stt = SttSettings::from_config(&settings.audio.stt);
    let model = settings.paths.models_dir.join("ggml-tiny.en.bin");
    let piper =
        PiperPerPhrase::new(Path::new(&settings.audio.tts.piper_python), PathBuf::from(&settings.audio.tts.voice));
    let cache = PhraseCache::new(std::env::temp_dir().join("botronka-bench-original-voice"));
    move |devices| {
        let whisper: Arc<dyn Transcriber> = Arc::new(WhisperPerUtterance::new(model, stt));
        let load: LoadTranscriber = Arc::new(move || Ok(Arc::clone(&whisper)));
        devices.transcriber = Some(load);
        let speaker = devices.voice.take().expect("the simulated speaker");
        devices.voice = Some(Arc::new(PerPhraseVoice::new(piper, cache, speaker)));
    }
}

/// One way's delays, ms.
#[derive(Default)]
struct Figures {
    fast_path: Vec<f64>,
    acknowledged: Vec<f64>,
    llm_words: Vec<f64>,
    stopped: Vec<f64>,
}

fn ms(from: Duration, to: &Envelope) -> f64 {
    (to.since_start().saturating_sub(from)).as_secs_f64() * 1000.0
}

/// Each utterance's speech end, matched with what followed it in the recording.
fn measure(recording: &[Envelope], speech_ends: &[Duration]) -> Figures {
    let mut figures = Figures::default();
    let after = |from: Duration, wanted: &dyn Fn(&Event) -> bool| {
        recording.iter().find(|envelope| envelope.since_start() >= from && wanted(&envelope.event))
    };
    for (end, words) in speech_ends.iter().zip(SAID.iter().map(|(_, words)| *words).cycle()) {
        let Some(heard) = after(*end, &|event| matches!(event, Event::UtteranceTranscribed { .. })) else { continue };
        if words == "stop" {
            // Only a stop heard as one while the wheels turned (not one before a slow start, nor
            // one garbled by the robot's own words over it: "Stomping Ford.").
            let Event::UtteranceTranscribed { text, .. } = &heard.event else { continue };
            if !text.to_lowercase().contains("stop") {
                continue;
            }
            let moving = recording
                .iter()
                .take_while(|envelope| envelope.seq < heard.seq)
                .filter_map(|envelope| match envelope.event {
                    Event::MotionChanged { moving } => Some(moving),
                    _ => None,
                })
                .last();
            let stopped = after(heard.since_start(), &|event| matches!(event, Event::MotionChanged { moving: false }));
            if let (Some(true), Some(stopped)) = (moving, stopped) {
                figures.stopped.push(ms(*end, stopped));
            }
            continue;
        }
        let route = recording
            .iter()
            .find(|envelope| envelope.turn == heard.turn && matches!(envelope.event, Event::ReplyDecided(_)))
            .and_then(|envelope| match &envelope.event {
                Event::ReplyDecided(reply) => Some(reply.route),
                _ => None,
            });
        let first_audio =
            after(*end, &|event| matches!(event, Event::SpeechStarted(speech) if speech.kind != SpeechKind::Greeting));
        let first_words =
            after(*end, &|event| matches!(event, Event::SpeechStarted(speech) if speech.kind == SpeechKind::Reply));
        match (route, first_audio, first_words) {
            (Some(Route::Fast), Some(audio), _) => figures.fast_path.push(ms(*end, audio)),
            (Some(Route::Llm), Some(audio), Some(words)) => {
                figures.acknowledged.push(ms(*end, audio));
                figures.llm_words.push(ms(*end, words));
            }
            _ => {}
        }
    }
    figures
}

/// "median … ms, p99 … ms, over n turns", or that there were none.
fn summary(delays: &[f64]) -> String {
    let mut sorted = delays.to_vec();
    sorted.sort_by(f64::total_cmp);
    match sorted.len() {
        0 => "no turns".into(),
        n => {
            format!("median {:.0} ms, p99 {:.0} ms, over {n} turns", sorted[n / 2], sorted[(n * 99).div_ceil(100) - 1])
        }
    }
}

#[derive(Clone, Copy)]
enum Way {
    Ours,
    /// Whisper on both cores of this machine (the Pi 5 gives it three of its four).
    OursOnTwoThreads,
    TheOriginals,
}

impl Way {
    fn name(self) -> &'static str {
        match self {
            Way::Ours => "ours",
            Way::OursOnTwoThreads => "ours, whisper on 2 threads",
            Way::TheOriginals => "the original's way",
        }
    }
}

#[allow(clippy::print_stdout)] // the table rows, in the form `cargo xtask bench` reads
fn whole_robot(_: &mut Criterion) {
    let text = scenario(if measuring() { 4 } else { 1 });
    let scenario = Scenario::parse("conversation bench", &text).expect("the bench's scenario parses");
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let ways: &[Way] = if measuring() {
        &[Way::Ours, Way::OursOnTwoThreads, Way::TheOriginals]
    } else {
        &[Way::Ours, Way::TheOriginals]
    };
    for &way in ways {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("run.jsonl");
        let mut ours = common::with_llm(common::speaking(common::test_settings(), dir.path()));
        let report = runtime.block_on(async {
            match way {
                Way::Ours => sim::run(Arc::new(ours), &scenario, Some(&file), CancellationToken::new()).await,
                Way::OursOnTwoThreads => {
                    ours.audio.stt.threads = 2;
                    sim::run(Arc::new(ours), &scenario, Some(&file), CancellationToken::new()).await
                }
                Way::TheOriginals => {
                    let original = the_originals(ours);
                    let refit = refit_the_originals(&original);
                    sim::run_refitted(Arc::new(original), &scenario, Some(&file), CancellationToken::new(), refit).await
                }
            }
        });
        let report = report.expect("the simulation runs");
        let recording = botronka_bus::read_recording(&file).expect("the recording reads back");
        let figures = measure(&recording, &report.speech_ends);
        for (figure, delays) in [
            ("end of speech to first reply audio, fast path", &figures.fast_path),
            ("end of speech to first reply audio, LLM path", &figures.acknowledged),
            ("end of speech to the LLM's first words", &figures.llm_words),
            ("stop said to the wheels stopped", &figures.stopped),
        ] {
            println!("conversation/{figure}, {}: {}", way.name(), summary(delays));
        }
    }
}

criterion_group!(benches, whole_robot);
criterion_main!(benches);
