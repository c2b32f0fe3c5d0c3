//! The real whisper tiny.en on real speech made with espeak-ng: `cargo xtask test` runs these
//! (`--ignored`) with the models folder and espeak-ng installed.
// Real engines take real time: these tests log wall-clock durations (never assert on them).
#![allow(clippy::disallowed_methods)]

use crate::common;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use botronka_audio::vad::segments;
use botronka_audio::wake::WakeRules;
use botronka_audio::wav::read_wav;
use common::{default_audio, heard, normalised, speak, transcribe, whisper};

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
    let vad = default_audio().vad;
    let mut exact = 0;
    for command in commands {
        // As the microphone would hear it: quiet, the command, quiet; cut by the VAD.
        let audio = with_silence(&[read_wav(&speak(dir.path(), command)).expect("readable")], 0.7);
        let found = segments(&audio, &vad);
        assert_eq!(found.len(), 1, "{command:?}: {} segments", found.len());
        let samples = botronka_audio::wav::pcm_to_f32(&found[0].samples);
        let started = std::time::Instant::now();
        let text = transcribe(&whisper, &samples);
        eprintln!("stt: {command:?} → {text:?} in {} ms", started.elapsed().as_millis());
        if normalised(&text) == command {
            exact += 1;
        }
    }
    assert!(exact >= 8, "{exact} of 10 commands transcribed exactly");
    let rules = WakeRules::from_config(&default_audio().wake);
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
    assert!(matches!(result, Err(botronka_audio::whisper::SttError::Cancelled)), "{result:?}");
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
    assert!(matches!(result, Err(botronka_audio::whisper::SttError::Cancelled)), "{result:?}");
    eprintln!("cancelled after {} ms", started.elapsed().as_millis());
}

/// Clips joined with `gap_s` of silence before, between and after them, as 16 kHz i16.
fn with_silence(clips: &[Vec<f32>], gap_s: f64) -> Vec<i16> {
    let gap = vec![0_i16; (16_000.0 * gap_s) as usize];
    let mut audio = gap.clone();
    for clip in clips {
        audio.extend(botronka_audio::wav::f32_to_pcm(clip));
        audio.extend_from_slice(&gap);
    }
    audio
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn three_utterances_separated_by_silence_are_three_segments() {
    let dir = tempfile::tempdir().unwrap();
    let clips: Vec<Vec<f32>> = ["turn left", "what is your name", "stop"]
        .iter()
        .map(|text| read_wav(&speak(dir.path(), text)).expect("readable"))
        .collect();
    let audio = with_silence(&clips, 1.5);
    let found = segments(&audio, &default_audio().vad);
    let spans: Vec<(f64, f64)> = found.iter().map(|segment| (segment.start_s, segment.end_s)).collect();
    assert_eq!(found.len(), 3, "segments {spans:?}");
    for pair in spans.windows(2) {
        assert!(pair[0].1 <= pair[1].0, "segments overlap: {spans:?}");
    }
}

/// `text` spoken by espeak-ng, without the silence espeak puts around it.
fn spoken(dir: &std::path::Path, text: &str) -> Vec<i16> {
    let pcm = botronka_audio::wav::f32_to_pcm(&read_wav(&speak(dir, text)).expect("readable"));
    let first = pcm.iter().position(|s| s.unsigned_abs() > 300).unwrap_or(0);
    let last = pcm.iter().rposition(|s| s.unsigned_abs() > 300).map_or(pcm.len(), |at| at + 1);
    pcm[first..last].to_vec()
}

/// The real `audio_io` and `stt` children, whisper resident, cognition's end-of-turn judgement,
/// a person in view speaking into the simulated microphone: what each utterance was heard as.
/// Outcomes only: how soon each turn ends is the bench's business.
#[test]
#[ignore = "real engine: cargo xtask test"]
fn a_pause_mid_sentence_is_not_cut_and_whole_requests_are_heard_whole() {
    use botronka_audio::{ResidentWhisper, SimMicrophone, Transcriber};
    use botronka_bus::Event;
    use std::time::Duration;

    let dir = tempfile::tempdir().unwrap();
    let config = default_audio();
    let gap = vec![0_i16; 16_000 * 45 / 100];
    let paused = [spoken(dir.path(), "move forward"), gap, spoken(dir.path(), "for three seconds")].concat();
    let utterances = [
        (paused, "move forward for three seconds"),
        (spoken(dir.path(), "stop"), "stop"),
        (spoken(dir.path(), "what time is it"), "what time is it"),
        (spoken(dir.path(), "turn left"), "turn left"),
    ];
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let bus = botronka_testkit::test_bus();
        let model = common::models().join(&config.stt.model);
        let whisper: Arc<dyn Transcriber> =
            Arc::new(ResidentWhisper::load(&model, common::whisper_settings()).expect("loads"));
        let microphone = SimMicrophone::default();
        let mut probe = botronka_testkit::Probe::new(&bus);
        common::spawn_hearing(&bus, &config, whisper, &microphone);
        for (pcm, said) in &utterances {
            tokio::time::sleep(Duration::from_millis(400)).await;
            microphone.hear(pcm);
            let mut heard = Vec::new();
            let mut recorded = 0;
            // Until two seconds after the first transcript: a cut sentence would be a second one.
            let mut until = tokio::time::Instant::now() + Duration::from_secs(60);
            while let Ok(envelope) =
                tokio::time::timeout_at(until, probe.expect(Duration::from_secs(60), |_| true)).await
            {
                match &envelope.event {
                    Event::UtteranceRecorded { .. } => recorded += 1,
                    Event::UtteranceTranscribed { text, stt_ms } => {
                        eprintln!("heard {text:?} ({stt_ms} ms of STT after the end; 0: the look's words)");
                        heard.push(normalised(text));
                        until = tokio::time::Instant::now() + Duration::from_secs(2);
                    }
                    _ => {}
                }
            }
            assert_eq!((recorded, heard), (1, vec![(*said).to_owned()]), "{said:?}: one utterance, heard whole");
        }
    });
}
