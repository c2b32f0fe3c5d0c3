//! Fuzz targets: every reader of outside input gets valid samples damaged by
//! [`botronka_testkit::fuzz`], and must answer with a value that keeps its promises or an error,
//! never a panic, a hang or memory out of proportion to the input.
//!
//! `cargo test` runs 256 cases per target; `cargo xtask test` runs its fuzz phase with many more
//! (`PROPTEST_CASES`). A failure is shrunk and kept in `tests/fuzz.proptest-regressions`.

use std::io::Cursor;
use std::path::Path;
use std::sync::{Arc, LazyLock};

use botronka::sim;
use botronka_bus::Envelope;
use botronka_bus::motion::{Grammar, MotionAction, parse_motion};
use botronka_bus::record::{jsonl, mcap};
use botronka_cognition::llm::{LlmKind, parse_reply, speech_so_far, whole_sentences};
use botronka_hal::sim::Scenario;
use botronka_testkit::fuzz::{damaged, damaged_text};
use proptest::prelude::*;
use proptest::test_runner::{FileFailurePersistence, TestCaseError};
use tokio_util::sync::CancellationToken;

use crate::common;

/// Short WAVs of every sample format the reader takes.
fn wav_samples() -> Vec<Vec<u8>> {
    let spec = |channels, sample_rate, bits_per_sample, sample_format| hound::WavSpec {
        channels,
        sample_rate,
        bits_per_sample,
        sample_format,
    };
    let int = hound::SampleFormat::Int;
    let formats = [
        spec(1, 16_000, 16, int),
        spec(2, 8_000, 8, int),
        spec(1, 44_100, 24, int),
        spec(2, 22_050, 32, int),
        spec(1, 48_000, 32, hound::SampleFormat::Float),
    ];
    formats
        .into_iter()
        .map(|spec| {
            let mut bytes = Cursor::new(Vec::new());
            let mut writer = hound::WavWriter::new(&mut bytes, spec).expect("a WAV writer");
            let full_scale = ((1i64 << (spec.bits_per_sample - 1)) - 1) as f64;
            for i in 0..48 {
                let level = (f64::from(i) * 0.7).sin();
                match spec.sample_format {
                    hound::SampleFormat::Float => writer.write_sample(level as f32),
                    hound::SampleFormat::Int => writer.write_sample((level * full_scale) as i32),
                }
                .expect("a sample written");
            }
            writer.finalize().expect("a WAV finished");
            bytes.into_inner()
        })
        .collect()
}

const WAV_TOKENS: &[&[u8]] =
    &[b"RIFF", b"WAVE", b"fmt ", b"data", b"LIST", b"fact", b"\x01\x00", b"\x03\x00", b"\xFE\xFF"];

/// Windows of a real recording: the built-in scenario, as the simulator records it.
static RECORDING_SAMPLES: LazyLock<Vec<Vec<u8>>> = LazyLock::new(|| {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("run.jsonl");
    let scenario = Scenario::parse("built-in", sim::BUILTIN_SCENARIO).expect("parses");
    let runtime =
        tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build().expect("a runtime");
    let settings = Arc::new(common::test_settings());
    let report = runtime.block_on(sim::run(settings, &scenario, Some(&file), CancellationToken::new())).expect("runs");
    assert!(report.passed(), "{}", report.render());
    let text = std::fs::read_to_string(&file).expect("readable");
    let lines: Vec<&str> = text.lines().collect();
    (0..lines.len()).step_by(lines.len().div_ceil(8)).map(|start| window(&lines, start)).collect()
});

fn window(lines: &[&str], start: usize) -> Vec<u8> {
    let end = (start + 24).min(lines.len());
    let mut bytes = lines[start..end].join("\n").into_bytes();
    bytes.push(b'\n');
    bytes
}

/// The same windows as MCAP files, as the recorder writes them.
static MCAP_SAMPLES: LazyLock<Vec<Vec<u8>>> = LazyLock::new(|| {
    let dir = tempfile::tempdir().expect("temp dir");
    RECORDING_SAMPLES
        .iter()
        .enumerate()
        .map(|(at, window)| {
            let envelopes = jsonl::parse(Cursor::new(window), Path::new("window")).expect("a window reads");
            let file = dir.path().join(format!("{at}.mcap"));
            let (tap, taken) = std::sync::mpsc::channel();
            let recorder = botronka_bus::Recorder::start(&file, taken, botronka::app::Channels::new().viewer_feeds())
                .expect("a recorder");
            for envelope in envelopes {
                tap.send(Arc::new(envelope)).expect("recording");
            }
            drop(tap);
            recorder.finish().expect("written");
            std::fs::read(&file).expect("readable")
        })
        .collect()
});

const MCAP_TOKENS: &[&[u8]] =
    &[b"\x89MCAP0\r\n", b"\x01", b"\x03", b"\x04", b"\x05", b"\x06", b"zstd", b"json", b"/botronka/event/"];

const RECORDING_TOKENS: &[&[u8]] = &[
    b"\n",
    b"{",
    b"}",
    b"\"",
    b",",
    b"null",
    b"-1",
    b"1e309",
    b"18446744073709551615",
    b"\"seq\":",
    b"\"mono_us\":",
    b"\"turn\":",
    b"\"event\":",
    b"\"type\":\"motion_output\"",
    b"\"schema\":2,",
];

const LLM_REPLIES: &[&str] = &[
    r#"{"requires_trust":0,"type":"chat","command":null,"speak":"The moon is far. It is 384000 km away!"}"#,
    r#"{"requires_trust":2,"type":"command","command":"move forward for two seconds","speak":"Moving forward."}"#,
    r#"Sure! ```json
{"type": "chat", "speak": "She said \"hi\" \\ and left. Dr. Who? No.", "requires_trust": "1"}
```"#,
    r#"{"requires_trust":3.7,"type":"COMMAND","command":"  follow me  ","speak":""}"#,
];

const LLM_TOKENS: &[&[u8]] = &[
    b"\"",
    b"{",
    b"}",
    b"[",
    b"]",
    b":",
    b",",
    b"\\",
    b"\\u0000",
    b"\\ud800",
    b"null",
    b"true",
    b"1e309",
    b"-5",
    b". ",
    b"\"type\":\"chat\",",
    b"\"type\":\"command\",",
    b"\"command\":",
    b"\"speak\":\"",
    b"\"requires_trust\":",
];

const COMMANDS: &[&str] = &[
    "move forward for two seconds",
    "please go ahead and turn left for 3 seconds",
    "follow me at 50 cm",
    "back up one metre",
    "drive forward for one and a half seconds then stop",
    "steer right",
];

const COMMAND_TOKENS: &[&[u8]] = &[
    b" ",
    b" go ahead and ",
    b" stop",
    b"don't ",
    b" for ",
    b" seconds",
    b" minutes",
    b" metres",
    b" cm",
    b" 1e309 ",
    b" -3 ",
    b" and a half",
    b" follow me at ",
    b" forward",
    b" backward",
    b",",
    b"!",
];

/// A recording that read is what a recorder could have written, and replays; one that did not
/// says where, starting with `named`.
fn read_back_and_replayed(
    read: Result<Vec<Envelope>, botronka_bus::RecordingError>,
    named: &str,
) -> Result<(), TestCaseError> {
    match read {
        Ok(envelopes) => {
            for envelope in &envelopes {
                let again: Envelope = serde_json::from_str(&serde_json::to_string(envelope).expect("serialises"))
                    .expect("what was read is written back readable");
                prop_assert_eq!(&again, envelope);
            }
            let report = botronka::replay::replay(&common::test_settings(), &envelopes);
            prop_assert!(!report.render().is_empty());
        }
        Err(error) => prop_assert!(error.to_string().starts_with(named), "{error}"),
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct("tests/fuzz.proptest-regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn damaged_wavs_read_as_finite_samples_or_an_error(bytes in damaged(wav_samples(), WAV_TOKENS)) {
        match botronka_audio::wav::decode_wav(Cursor::new(&bytes)) {
            Ok(samples) => {
                prop_assert!(samples.iter().all(|s| s.is_finite()), "a sample that is not a number");
                // The lowest rate taken is 4 kHz with one byte a sample: at most 4 samples a byte.
                prop_assert!(samples.len() <= 4 * bytes.len() + 4, "{} samples from {} bytes", samples.len(), bytes.len());
            }
            Err(error) => prop_assert!(!error.to_string().is_empty()),
        }
    }

    #[test]
    fn damaged_recordings_are_refused_at_a_line_or_replay_without_panic(
        bytes in damaged(RECORDING_SAMPLES.clone(), RECORDING_TOKENS)
    ) {
        let path = Path::new("fuzzed.jsonl");
        read_back_and_replayed(jsonl::parse(Cursor::new(&bytes), path), "fuzzed.jsonl line ")?;
    }

    #[test]
    fn damaged_mcap_recordings_are_refused_or_replay_without_panic(bytes in damaged(MCAP_SAMPLES.clone(), MCAP_TOKENS)) {
        read_back_and_replayed(mcap::parse(&bytes, Path::new("fuzzed.mcap")), "fuzzed.mcap")?;
    }

    #[test]
    fn damaged_llm_replies_become_a_safe_decision_or_a_failure(
        content in damaged_text(LLM_REPLIES, LLM_TOKENS),
        cuts in proptest::collection::vec(any::<proptest::sample::Index>(), 8),
    ) {
        let reply = parse_reply(&content, Some("stop"));
        if let Ok(reply) = &reply {
            prop_assert!(reply.requires_trust <= 3);
            prop_assert!(!reply.speak.trim().is_empty());
            prop_assert!(reply.kind == LlmKind::Command || reply.command.is_none(), "a chat never carries a command");
        }
        // What a stream says before the reply is whole is always where the whole reply's speech begins.
        let boundaries: Vec<usize> = content.char_indices().map(|(at, _)| at).chain([content.len()]).collect();
        for cut in &cuts {
            if let Some(so_far) = speech_so_far(&content[..*cut.get(&boundaries)]) {
                let said = so_far[..whole_sentences(&so_far)].trim_end();
                if let Ok(reply) = &reply {
                    prop_assert_eq!(reply.kind, LlmKind::Chat, "a command's words were streamed: {:?}", said);
                    prop_assert!(reply.speak.starts_with(said), "streamed {said:?} but the reply says {:?}", reply.speak);
                }
            }
        }
    }

    #[test]
    fn damaged_commands_parse_within_the_limits(text in damaged_text(COMMANDS, COMMAND_TOKENS), max in 0.5f64..30.0) {
        let mut limits = Grammar::default();
        limits.max_drive_s = max;
        if let Some(plan) = parse_motion(&text, &limits) {
            if let Some(duration) = plan.duration_s {
                prop_assert!((0.0..=max).contains(&duration), "{duration} s for {text:?}");
            }
            if let Some(target) = plan.follow_target_cm {
                prop_assert!(target.is_finite() && target >= 0.0, "follow at {target} for {text:?}");
            }
            prop_assert!(plan.action == MotionAction::Follow || plan.follow_target_cm.is_none());
        }
    }
}
