//! The voice path on the real engines (`cargo xtask bench` sets BOTRONKA_MODELS and the Piper
//! paths), each beside the Python prototype's way where it had one (`botronka_audio::original`,
//! see docs/porting.md): whisper per short command with the model resident versus loaded per
//! utterance, end of speech → transcript through the `stt` child, and Piper resident versus a new
//! process per phrase. The real-time factor is the resident time over the clip's length, printed
//! with it. Full duplex: a person's speech onset over the robot's voice in the simulated room →
//! `BargeIn` through the real `audio_io` child (nothing to compare with: a robot deaf while it
//! speaks never cuts a phrase), and the echo canceller's cost per frame.
#![allow(missing_docs, reason = "criterion_group! makes a public function without docs; a bench is no library")]

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use botronka_audio::original::{PiperPerPhrase, WhisperPerUtterance};
use botronka_audio::voice::{Piper, Synthesiser};
use botronka_audio::wav::read_wav;
use botronka_audio::whisper::{SttSettings, Whisper};
use botronka_audio::{AudioConfig, ResidentWhisper, Transcriber, clip_channel};
use botronka_bus::config::Seconds;
use botronka_bus::{ActorContext, Event};
use botronka_testkit::{Probe, test_bus};
use criterion::{Criterion, criterion_group, criterion_main};
use tokio_util::sync::CancellationToken;

#[path = "../tests/integration/common.rs"]
mod common;

use common::{default_audio, engine, models};

/// `cargo bench` measures; `cargo test` (the real-engine phase of `cargo xtask test`) runs each
/// bench once as a check, so the benches that measure on their own take one round then.
fn measuring() -> bool {
    std::env::args().any(|arg| arg == "--bench")
}

/// How many rounds a bench that measures on its own takes: `measured` under `cargo bench`, 1 under `cargo test`.
fn rounds(measured: usize) -> usize {
    if measuring() { measured } else { 1 }
}

/// The shipped STT settings on one thread (the Pi gives whisper three; this machine has two cores).
fn one_thread(config: &AudioConfig) -> SttSettings {
    SttSettings { threads: 1, ..SttSettings::from_config(&config.stt) }
}

/// "turn left" as espeak-ng says it, 16 kHz mono.
fn command(dir: &Path) -> Vec<f32> {
    espeak(dir, "turn left")
}

/// `text` as espeak-ng says it, 16 kHz mono.
fn espeak(dir: &Path, text: &str) -> Vec<f32> {
    let wav = dir.join("espeak.wav");
    let status = Command::new("espeak-ng")
        .args(["-v", "en-us", "-s", "150", "-w"])
        .arg(&wav)
        .arg(text)
        .status()
        .expect("espeak-ng (cargo xtask bench installs it)");
    assert!(status.success());
    read_wav(&wav).expect("readable")
}

/// Speech onset → `BargeIn`: the robot's reply plays in the simulated room (default levels), a
/// person says "turn left" over it; measured from the first audible sample of their words.
#[allow(clippy::print_stdout)] // the table row, in the form `cargo xtask bench` reads
fn duplex(_: &mut Criterion) {
    use botronka_audio::echo::EchoReference;
    use botronka_audio::{SimMicrophone, run_audio_io};
    use botronka_bus::{Identity, Source, Speech, SpeechKind, Trust};

    let config = default_audio();
    let dir = tempfile::tempdir().unwrap();
    let reply = espeak(dir.path(), "The moon is about three hundred and eighty four thousand kilometres away from us.");
    let person = botronka_audio::wav::f32_to_pcm(&command(dir.path()));
    let silent_lead = person.iter().position(|s| s.unsigned_abs() > 300).unwrap_or(0);
    let lead = Duration::from_secs_f64(silent_lead as f64 / 16_000.0);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let bus = test_bus();
    let microphone = SimMicrophone::in_room(botronka_hal::sim::RoomConfig::default());
    let played = EchoReference::default();
    let (clips, inbox) = clip_channel();
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let (mic, reference) = (Arc::new(microphone.clone()), played.clone());
    let audio = config.clone();
    runtime.spawn(async move { run_audio_io(ctx, &audio, Some(mic), clips, reference, None).await });
    runtime.spawn(async move { while inbox.lock().await.recv().await.is_some() {} });
    let mut probe = runtime.block_on(async { Probe::new(&bus) });
    let anna = Identity { face_present: true, name: Some("anna".into()), trust: Trust::Friend, ..Identity::nobody() };
    bus.publish(Source::Vision, Event::IdentityObserved(anna));
    let speech = Speech { text: "The moon is far away.".into(), kind: SpeechKind::Reply };
    let mut cut_after = Vec::new();
    for _ in 0..rounds(20) {
        runtime.block_on(async {
            bus.publish(Source::Tts, Event::SpeechStarted(speech.clone()));
            played.playing(reply.clone());
            microphone.robot_plays(&reply);
            tokio::time::sleep(Duration::from_millis(700)).await;
            let said = tokio::time::Instant::now();
            microphone.hear(&person);
            probe.expect(Duration::from_secs(5), |event| matches!(event, Event::BargeIn)).await;
            cut_after.push(said.elapsed().saturating_sub(lead).as_secs_f64() * 1000.0);
            played.stopped();
            microphone.robot_stops();
            bus.publish(Source::Tts, Event::SpeechInterrupted(speech.clone()));
            tokio::time::sleep(Duration::from_secs(2)).await;
        });
    }
    cut_after.sort_by(f64::total_cmp);
    let (median, p99) = (cut_after[cut_after.len() / 2], cut_after[(cut_after.len() * 99).div_ceil(100) - 1]);
    println!(
        "duplex/speech onset to barge-in: median {median:.0} ms, p99 {p99:.0} ms, over {} talks over the robot (barge_in_ms {})",
        cut_after.len(),
        config.duplex.barge_in_ms
    );
}

/// The echo canceller's cost: one 30 ms frame of the robot's echo (espeak-ng through the
/// simulated room's delay and level) cleaned against what the speaker played.
fn echo_canceller(c: &mut Criterion) {
    use botronka_audio::canceller::EchoCanceller;
    use botronka_audio::echo::EchoReference;

    let dir = tempfile::tempdir().unwrap();
    let reply = espeak(dir.path(), "The moon is about three hundred and eighty four thousand kilometres away from us.");
    let room = botronka_hal::sim::RoomConfig::default();
    let delay = (u64::from(room.voice_delay_ms) * 16) as usize;
    let echo: Vec<f32> =
        (0..reply.len()).map(|i| if i >= delay { room.voice_level * reply[i - delay] } else { 0.0 }).collect();
    let frames: Vec<Vec<i16>> = botronka_audio::wav::f32_to_pcm(&echo).chunks_exact(480).map(<[i16]>::to_vec).collect();
    let reference = EchoReference::default();
    let mut canceller = EchoCanceller::new(reference.clone());
    reference.playing(reply);
    let started = tokio::time::Instant::now();
    let mut next = 0;
    c.bench_function("duplex/echo canceller, one 30 ms frame", |b| {
        b.iter(|| {
            let frame = &frames[next % frames.len()];
            let at = started + Duration::from_millis(30) * (next % frames.len() + 1) as u32;
            next += 1;
            canceller.clean(frame, at)
        })
    });
}

/// The fixed espeak-ng set for word error rates: the robot's commands, questions and wake phrases.
const ESPEAK_SET: [&str; 20] = [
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
    "turn right for three seconds",
    "what time is it",
    "tell me something about the moon",
    "follow me at one metre",
    "go backward for one second",
    "make anna a friend",
    "how far is the wall",
    "please spin around",
    "good night",
    "what can you do",
];

/// Word-level edit distance between what was said and what was heard (both normalised).
fn word_errors(said: &str, heard: &str) -> usize {
    let (said, heard): (Vec<&str>, Vec<&str>) = (said.split_whitespace().collect(), heard.split_whitespace().collect());
    let mut row: Vec<usize> = (0..=heard.len()).collect();
    for (i, s) in said.iter().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, h) in heard.iter().enumerate() {
            let substitution = diagonal + usize::from(s != h);
            diagonal = row[j + 1];
            row[j + 1] = substitution.min(row[j] + 1).min(diagonal + 1);
        }
    }
    row[heard.len()]
}

/// Every STT configuration tried, on the fixed espeak set: word error rate, exact commands, and the
/// median and p99 time per clip (individual clips, resident model).
#[allow(clippy::disallowed_methods, clippy::print_stdout)] // wall-clock timing, printed as `cargo xtask bench` reads it
fn stt_configurations(_: &mut Criterion) {
    let config = default_audio();
    let dir = tempfile::tempdir().unwrap();
    let lead = vec![0.0f32; 16_000 * 3 / 10];
    let set = &ESPEAK_SET[..rounds(ESPEAK_SET.len())];
    let clips: Vec<Vec<f32>> =
        set.iter().map(|text| [&lead[..], &espeak(dir.path(), text), &lead[..]].concat()).collect();
    let words: usize = set.iter().map(|text| text.split_whitespace().count()).sum();
    let configurations = [
        ("ggml-tiny.en.bin", 5, 1),
        ("ggml-tiny.en.bin", 1, 1),
        ("ggml-tiny.en-q8_0.bin", 5, 1),
        ("ggml-tiny.en-q8_0.bin", 1, 1),
        ("ggml-tiny.en.bin", 1, 2),
        ("ggml-tiny.en-q8_0.bin", 1, 2),
    ];
    for &(model, beam_size, threads) in &configurations[..rounds(configurations.len())] {
        let settings = SttSettings { threads, beam_size, ..SttSettings::from_config(&config.stt) };
        let whisper = Whisper::load(&models().join(model), settings).expect("the whisper model (set BOTRONKA_MODELS)");
        let (mut errors, mut exact, mut times) = (0, 0, Vec::new());
        for (text, clip) in set.iter().zip(&clips) {
            let started = std::time::Instant::now();
            let heard = whisper.transcribe(clip, Arc::new(AtomicBool::new(false))).expect("text").unwrap_or_default();
            times.push(started.elapsed().as_secs_f64() * 1000.0);
            let (said, heard) = (common::normalised(text), common::normalised(&heard));
            errors += word_errors(&said, &heard);
            exact += usize::from(said == heard);
        }
        times.sort_by(f64::total_cmp);
        let (median, p99) = (times[times.len() / 2], times[(times.len() * 99).div_ceil(100) - 1]);
        println!(
            "stt configurations/{model} beam {beam_size} threads {threads}: median {median:.0} ms, p99 {p99:.0} ms, WER {:.1} %, {exact} of {} exact",
            100.0 * errors as f64 / words as f64,
            clips.len()
        );
    }
}

fn stt(c: &mut Criterion) {
    let config = default_audio();
    let model = models().join(&config.stt.model);
    let dir = tempfile::tempdir().unwrap();
    let samples = command(dir.path());
    eprintln!("stt: the short command is {:.2} s of audio", samples.len() as f64 / 16_000.0);
    let whisper = Whisper::load(&model, one_thread(&config)).expect("the whisper model (set BOTRONKA_MODELS)");
    let transcribe = |whisper: &Whisper| whisper.transcribe(&samples, Arc::new(AtomicBool::new(false))).expect("text");
    let mut group = c.benchmark_group("stt");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    group.bench_function("short command, resident model", |b| b.iter(|| transcribe(&whisper)));
    group.bench_function("short command, model loaded per utterance", |b| {
        b.iter(|| transcribe(&Whisper::load(&model, one_thread(&config)).expect("loads")))
    });
    group.finish();
}

/// End of speech → transcript through the real `audio_io` and `stt` children, a person speaking
/// into the simulated microphone: ours (a look at the first pause, a whole request ends after
/// `complete_silence_ms`, the resident model) beside the Python prototype's way (the 0.7 s
/// hangover, the model loaded per utterance, beam 5), in the same run. Individual utterances, not
/// sample means.
#[allow(clippy::disallowed_methods, clippy::print_stdout)] // wall-clock timing, printed as `cargo xtask bench` reads it
fn end_of_speech_to_transcript(_: &mut Criterion) {
    use botronka_audio::SimMicrophone;

    let dir = tempfile::tempdir().unwrap();
    let said = ["stop", "what time is it", "move forward for two seconds", "turn left", "tell me about the moon"];
    let utterances: Vec<(Vec<i16>, Duration)> = said
        .iter()
        .map(|text| {
            let pcm = botronka_audio::wav::f32_to_pcm(&espeak(dir.path(), text));
            let last = pcm.iter().rposition(|s| s.unsigned_abs() > 300).unwrap_or(pcm.len());
            let end = Duration::from_secs_f64(last as f64 / 16_000.0);
            (pcm, end)
        })
        .collect();
    let ours = default_audio();
    let mut original = default_audio();
    original.vad.look_ms = 0;
    original.listen.cooldown_s = Seconds::new(0.2);
    let models = models();
    let resident = |threads: u32| -> Arc<dyn Transcriber> {
        let settings = SttSettings { threads, ..one_thread(&ours) };
        Arc::new(ResidentWhisper::load(&models.join(&ours.stt.model), settings).expect("loads"))
    };
    let per_utterance: Arc<dyn Transcriber> = Arc::new(WhisperPerUtterance::new(
        models.join("ggml-tiny.en.bin"),
        SttSettings { beam_size: 5, ..one_thread(&ours) },
    ));
    let ways = [
        ("ours", ours.clone(), resident(1)),
        ("ours with whisper on 2 threads", ours.clone(), resident(2)),
        ("the original's way", original, per_utterance),
    ];
    for (way, config, transcriber) in ways {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let bus = test_bus();
        let microphone = SimMicrophone::default();
        let mut probe = runtime.block_on(async {
            let probe = Probe::new(&bus);
            common::spawn_hearing(&bus, &config, transcriber, &microphone);
            probe
        });
        let mut delays = Vec::new();
        for _ in 0..rounds(4) {
            for (pcm, speech_end) in &utterances[..rounds(utterances.len())] {
                runtime.block_on(async {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    let started = tokio::time::Instant::now();
                    microphone.hear(pcm);
                    probe.expect(Duration::from_secs(30), |e| matches!(e, Event::UtteranceTranscribed { .. })).await;
                    delays.push(started.elapsed().saturating_sub(*speech_end).as_secs_f64() * 1000.0);
                    tokio::time::sleep(Duration::from_millis(500)).await;
                });
            }
        }
        delays.sort_by(f64::total_cmp);
        let (median, p99) = (delays[delays.len() / 2], delays[(delays.len() * 99).div_ceil(100) - 1]);
        println!(
            "hearing/end of speech to transcript, {way}: median {median:.0} ms, p99 {p99:.0} ms, over {} utterances",
            delays.len()
        );
    }
}

/// The words so far are looked at (transcribed) after `look_ms` of quiet; a pause inside the words
/// starts a look that the speech after it drops (a cancelled decode: CPU, never a cut turn). On the
/// fixed espeak set over a faint room noise, for each `look_ms` tried: the looks started, those
/// dropped, and how many of the last looks heard the command exactly (a whole request's transcript
/// is its last look). The hearing bench times the shipped `look_ms`.
#[allow(clippy::print_stdout)] // printed as `cargo xtask bench` shows it
fn looks(_: &mut Criterion) {
    use botronka_audio::endpoint::{Endpointer, LookLimits, Step};
    use botronka_audio::vad::{Classifier, Limits, NoiseFloor};

    let config = default_audio();
    let whisper = Whisper::load(&models().join(&config.stt.model), one_thread(&config)).expect("the whisper model");
    let dir = tempfile::tempdir().unwrap();
    let set = &ESPEAK_SET[..rounds(ESPEAK_SET.len())];
    let mut noise = 12_345_u32;
    let clips: Vec<Vec<i16>> = set
        .iter()
        .map(|text| {
            let quiet = |seconds: usize| vec![0_i16; 16_000 * seconds];
            let said = botronka_audio::wav::f32_to_pcm(&espeak(dir.path(), text));
            let clip = [quiet(1), said, quiet(2)].concat();
            clip.into_iter()
                .map(|sample| {
                    noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    sample.saturating_add((noise >> 16) as i16 % 30)
                })
                .collect()
        })
        .collect();
    for look_ms in [60, 90, 120] {
        let vad = botronka_audio::VadConfig { look_ms, ..config.vad.clone() };
        let (mut looks, mut dropped, mut exact) = (0, 0, 0);
        for (text, clip) in set.iter().zip(&clips) {
            let (mut classifier, mut floor) = (Classifier::new(vad.aggressiveness), NoiseFloor::from_config(&vad));
            let mut high_pass = botronka_audio::high_pass::HighPass::default();
            let limits = Limits::normal(&vad);
            let mut endpointer = Endpointer::new(limits, LookLimits::from_config(&vad));
            let mut last_look = Vec::new();
            for samples in clip.chunks_exact(limits.frame_samples) {
                let mut frame = classifier.classify(high_pass.filter(samples));
                floor.judge(&mut frame);
                match endpointer.push(&frame) {
                    Step::Listen => {}
                    Step::Look(samples) => (looks, last_look) = (looks + 1, samples),
                    Step::DropLook => dropped += 1,
                    Step::End(..) | Step::EndWhenLooked(_) => break,
                }
            }
            let samples = botronka_audio::wav::pcm_to_f32(&last_look);
            let heard =
                whisper.transcribe(&samples, Arc::new(AtomicBool::new(false))).expect("text").unwrap_or_default();
            exact += usize::from(common::normalised(text) == common::normalised(&heard));
        }
        println!(
            "looks/look_ms {look_ms}: {looks} looks, {dropped} dropped by speech that went on, {exact} of {} last looks exact",
            set.len()
        );
    }
}

fn tts(c: &mut Criterion) {
    let (python, voice) = (engine("BOTRONKA_PIPER_PYTHON"), engine("BOTRONKA_PIPER_VOICE"));
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("phrase.wav");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let piper = Piper::new(python.clone(), voice.clone(), 1).expect("the Piper voice (set BOTRONKA_PIPER_VOICE)");
    runtime.block_on(piper.start()).expect("Piper starts (set BOTRONKA_PIPER_PYTHON)");
    let phrase = "Only a friend or the owner may ask me to move forward.";
    let mut group = c.benchmark_group("tts");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    group.bench_function("phrase, resident Piper", |b| {
        b.iter(|| runtime.block_on(piper.synthesise(phrase, &out)).expect("synthesised"))
    });
    // The original: `piper -m voice -f out.wav` per phrase, the voice loaded each time.
    let per_phrase = PiperPerPhrase::new(&python, voice);
    group.bench_function("phrase, new Piper process per phrase", |b| {
        b.iter(|| runtime.block_on(per_phrase.synthesise(phrase, &out)).expect("synthesised"))
    });
    group.finish();
}

criterion_group!(benches, stt_configurations, stt, looks, end_of_speech_to_transcript, tts, duplex, echo_canceller);
criterion_main!(benches);
