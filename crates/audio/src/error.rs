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
    Device { device: String, problem: String },
    /// A sound card's library failed at `action`.
    #[error("{device}: cannot {action}: {source}")]
    DeviceFailed { device: String, action: &'static str, source: Cause },
    /// A voice that could not make the sound of a phrase (`voice`: its id, or "Piper").
    #[error("{voice}: {problem}")]
    Synthesis { voice: String, problem: String },
    /// A command-line tool (espeak-ng, aplay, piper) that could not be started.
    #[error("cannot run {program}: {source}")]
    ToolMissing { program: String, source: std::io::Error },
    /// A command-line tool that ran and failed; `stderr` is what it printed.
    #[error("{program} failed ({status}): {stderr}")]
    ToolFailed { program: String, status: ExitStatus, stderr: String },
    /// A WAV file that cannot be read, or whose sound is not usable.
    #[error("cannot read {}: {source}", path.display())]
    Wav { path: PathBuf, source: WavError },
    /// A file or folder the audio writes (`action`: "create", "write").
    #[error("cannot {action} {}: {source}", path.display())]
    File { action: &'static str, path: PathBuf, source: std::io::Error },
    /// A thread the audio needs could not be started, or stopped before it answered.
    #[error("the {thread} thread {problem}")]
    Thread { thread: &'static str, problem: String },
    /// Synthesis or playback ran past its limit.
    #[error("{what} took longer than {limit:?}")]
    TimedOut { what: &'static str, limit: Duration },
}

/// What is wrong in a WAV's bytes.
#[derive(Debug, thiserror::Error)]
pub enum WavError {
    /// Not a WAV hound can read (or the file could not be read at all).
    #[error(transparent)]
    Format(#[from] hound::Error),
    #[error("its header says {rate} Hz: expected {} to {} Hz", crate::wav::MIN_WAV_RATE, crate::wav::MAX_WAV_RATE)]
    Rate { rate: u32 },
    #[error("sample {at} is {value}: expected a number")]
    NotANumber { at: usize, value: f32 },
}
