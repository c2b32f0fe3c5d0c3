//! `botronka listen FILE.wav… [--json]`: the robot's own VAD, whisper and wake matching on
//! recordings, to check a microphone and tune `[audio.vad]` and `[audio.wake]`.
//!
//! Each file (any rate, mono or stereo) is cut into speech segments by the rules the microphone
//! uses, each segment transcribed and judged as a wake phrase. A file that cannot be read gets a
//! report with its error and the others still run; the exit code is then 1.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context as _;
use botronka_audio::vad::segments;
use botronka_audio::wake::WakeRules;
use botronka_audio::wav::read_wav;
use botronka_audio::whisper::{SttSettings, Whisper};
use serde::Serialize;

use crate::settings::Settings;

/// One file's findings, as `--json` prints them.
#[derive(Debug, Serialize)]
#[serde(untagged)]
enum Report {
    Heard { file: String, segments: Vec<Heard>, stt_ms: u64 },
    Failed { file: String, error: String },
}

#[derive(Debug, Serialize)]
struct Heard {
    start_s: f64,
    end_s: f64,
    text: String,
    wake: bool,
}

pub(crate) fn run(settings: &Settings, files: &[PathBuf], json: bool) -> anyhow::Result<ExitCode> {
    let audio = &settings.audio;
    let model = settings.paths.model(&audio.stt.model)?;
    let whisper = Whisper::load(&model, SttSettings::from_config(&audio.stt))
        .with_context(|| format!("cannot listen without the whisper model {}", model.display()))?;
    let rules = WakeRules::from_config(&audio.wake);
    let mut failed = false;
    for file in files {
        let report = listen(&whisper, &rules, settings, file);
        failed |= matches!(report, Report::Failed { .. });
        let text = if json { format!("{}\n", serde_json::to_string(&report)?) } else { describe(&report) };
        crate::output::print_stdout(&text);
    }
    Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}

// The report's STT time is the wall-clock time whisper took (no actor, no paused time here).
#[allow(clippy::disallowed_methods)]
fn listen(whisper: &Whisper, rules: &WakeRules, settings: &Settings, file: &Path) -> Report {
    let name = file.display().to_string();
    let samples = match read_wav(file) {
        Ok(samples) => samples,
        Err(error) => return Report::Failed { file: name, error: error.to_string() },
    };
    let pcm = botronka_audio::wav::f32_to_pcm(&samples);
    let mut heard = Vec::new();
    let started = std::time::Instant::now();
    for segment in segments(&pcm, &settings.audio.vad) {
        let clip = botronka_audio::wav::pcm_to_f32(&segment.samples);
        match whisper.transcribe(&clip, Arc::new(AtomicBool::new(false))) {
            Ok(text) => {
                let text = text.unwrap_or_default();
                let wake = rules.is_wake_phrase(&text);
                heard.push(Heard { start_s: segment.start_s, end_s: segment.end_s, text, wake });
            }
            Err(error) => return Report::Failed { file: name, error: error.to_string() },
        }
    }
    let stt_ms = u64::try_from(started.elapsed().as_millis()).unwrap_or(u64::MAX);
    Report::Heard { file: name, segments: heard, stt_ms }
}

fn describe(report: &Report) -> String {
    match report {
        Report::Failed { file, error } => format!("{file}: {error}\n"),
        Report::Heard { file, segments, stt_ms } => {
            let mut text = format!("{file}: {} speech segment(s), STT {stt_ms} ms\n", segments.len());
            for segment in segments {
                let wake = if segment.wake { "  (wake phrase)" } else { "" };
                text.push_str(&format!(
                    "  {:6.2}–{:6.2} s  {:?}{wake}\n",
                    segment.start_s, segment.end_s, segment.text
                ));
            }
            text
        }
    }
}
