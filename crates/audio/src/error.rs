//! What can go wrong with sound. Each error names the device, voice, tool or file it is about, and
//! keeps the error underneath as its source.

use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

/// A sound library's own error (cpal's, rubato's), kept as the source of an [`AudioError`].
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A microphone, speaker, voice or sound file that did not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    /// A sound card that is not there or cannot serve (`device`: "microphone \"hw:1\"", "the default speaker").
    #[error("{device}: {problem}")]
    Device {
        /// The device as a person names it: `microphone "hw:1"`, `the default speaker`.
        device: String,
        /// What is wrong with it ("there is none", "playback was stopped").
        problem: String,
    },
    /// A sound card's library failed at `action`.
    #[error("{device}: cannot {action}: {source}")]
    DeviceFailed {
        /// The device as a person names it: `microphone "hw:1"`, `the default speaker`.
        device: String,
        /// What it was asked to do ("open", "start", "tell its format", "keep playing").
        action: &'static str,
        /// The sound library's own error.
        source: Cause,
    },
    /// A voice that could not make the sound of a phrase (`voice`: its id, or "Piper").
    #[error("{voice}: {problem}")]
    Synthesis {
        /// The voice's id in the phrase cache, or a name for it ("Piper", "the robot's voice").
        voice: String,
        /// What went wrong ("made no valid WAV for …", Piper's own error).
        problem: String,
    },
    /// A command-line tool (espeak-ng, aplay, piper) that could not be started.
    #[error("cannot run {program}: {source}")]
    ToolMissing {
        /// The program as it was run: a name looked up in `PATH`, or a path.
        program: String,
        /// Why it could not be started (not found, not executable).
        source: std::io::Error,
    },
    /// A command-line tool that ran and failed; `stderr` is what it printed.
    #[error("{program} failed ({status}): {stderr}")]
    ToolFailed {
        /// The program as it was run: a name looked up in `PATH`, or a path.
        program: String,
        /// Its exit status (not success).
        status: ExitStatus,
        /// What it printed on stderr, trimmed.
        stderr: String,
    },
    /// A WAV file that cannot be read, or whose sound is not usable.
    #[error("cannot read {}: {source}", path.display())]
    Wav {
        /// The WAV file that was read.
        path: PathBuf,
        /// What is wrong with it.
        source: WavError,
    },
    /// A file or folder the audio writes (`action`: "create", "write").
    #[error("cannot {action} {}: {source}", path.display())]
    File {
        /// What was being done to it, as a verb phrase ("create", "write", "store in the phrase cache").
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A thread the audio needs could not be started, or stopped before it answered.
    #[error("the {thread} thread {problem}")]
    Thread {
        /// Which thread: "capture", "playback", "microphone's framing".
        thread: &'static str,
        /// What happened to it ("cannot start: …", "stopped while opening").
        problem: String,
    },
    /// Synthesis or playback ran past its limit.
    #[error("{what} took longer than {limit:?}")]
    TimedOut {
        /// What ran too long: "synthesis" or "playback".
        what: &'static str,
        /// The time it was allowed.
        limit: Duration,
    },
}

/// What is wrong in a WAV's bytes.
#[derive(Debug, thiserror::Error)]
pub enum WavError {
    /// Not a WAV hound can read (or the file could not be read at all).
    #[error(transparent)]
    Format(#[from] hound::Error),
    /// The header's sample rate is outside what a WAV may have (4 kHz to 384 kHz).
    #[error("its header says {rate} Hz: expected {} to {} Hz", crate::wav::MIN_WAV_RATE, crate::wav::MAX_WAV_RATE)]
    Rate {
        /// The sample rate the header gives, Hz.
        rate: u32,
    },
    /// A sample decoded to NaN or an infinity.
    #[error("sample {at} is {value}: expected a number")]
    NotANumber {
        /// Index of the first such sample in the mono sound, before resampling.
        at: usize,
        /// What it decoded to (NaN or ±infinity).
        value: f32,
    },
}
