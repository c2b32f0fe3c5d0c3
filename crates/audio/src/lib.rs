//! Audio: the microphone and VAD, the wake phrase, speech to text, text to speech and playback.
//!
//! Children run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `audio_io` | [`run_audio_io`] ([`audio_io`]) | a [`Microphone`]'s classified frames, state `watch` (may the mic open?), `IdentityObserved` (greetings) | `ListeningStarted/Finished`, `UtteranceRecorded` (opens a turn), `WakeCandidateRecorded`, `Say` (greetings); clips to `stt` |
//! | `stt` | [`run_stt`] ([`stt`]) | clips (an mpsc the app owns, never the bus), `SpeechStarted/Finished/Failed` (its own voice) | `UtteranceTranscribed`, `OwnVoiceHeard`, `TranscriptionFailed` + "Sorry, I did not catch that.", `WakePhraseDetected`, `Beep` (wake acknowledgement) |
//! | `tts` | [`run_tts`] (`tts`) | `Say` | `SpeechStarted`, `SpeechFinished`, `SpeechFailed` |
//!
//! The pieces: [`config`](AudioConfig) (the `[audio]` settings), [`error`](AudioError) (what goes
//! wrong with sound, naming the device, voice, tool or file), [`vad`] (the recording rules,
//! pure, webrtc-vad and the noise floor), [`endpoint`] (the end of turn, pure), [`clip`] (the clip
//! channel from `audio_io` to `stt`), [`high_pass`] (the microphone's filter, before all else),
//! [`mic`] (framing thread, simulated microphone), [`canceller`] (AEC3),
//! [`sound_card`] (cpal microphone with rubato, cpal speaker), [`whisper`] (resident whisper,
//! cancellable), [`wav`] (WAV and PCM), [`echo`] and [`own_voice`] (the robot's own voice in what
//! is heard), [`transcript`] and [`wake`] (pure), [`voice`] (resident Piper, espeak-ng fallback,
//! phrase cache), [`playback`] (the `Player` trait, `aplay`, the simulator's speaker), and
//! [`original`] (the Python prototype's way, for the benchmark).
//!
//! A person's words, end to end:
//!
//! ```text
//!  mic ─frames─▶ audio_io (VAD recording, only while the state allows) ─clip─▶ stt (whisper thread)
//!      ─UtteranceTranscribed─▶ agent ─Say─▶ tts (Piper → cache → speaker; the mic stays open, stt takes the robot's own words out)
//! ```
//!
//! Timing rules and their keys:
//! - VAD: `vad.frame_ms` frames, `vad.pre_roll_ms`, end of speech after `vad.silence_ms`, at least
//!   `vad.min_speech_ms` of speech, recordings at most `vad.max_record_s`, no-speech give-up after `vad.min_open_s`;
//! - end of turn: a look at `vad.look_ms` of quiet; a whole request ends at `vad.complete_silence_ms`;
//! - listening loop polls every `listen.poll_s`, rests `listen.cooldown_s` after a recording (none by default);
//! - greetings `greeting.delay_s` after a face arrives, again only after `greeting.idle_s` without a face;
//! - wake probes every `wake.poll_s` when nobody is in view, each `wake.min_open_s`–`wake.max_record_s`;
//!   a detected phrase opens the mic for `wake.window_s` + STT time; candidates older than
//!   `wake.candidate_max_age_s` are dropped;
//! - TTS playback times out after the clip's duration + 2 s.
//!
//! Failure behaviour: a lost microphone fails `audio_io` (the supervisor reopens it with backoff);
//! a whisper model that does not load fails `stt`; both degrade to `no_hearing`. Piper failing
//! falls back to espeak-ng for that phrase; `tts` degrades to `no_voice`. The state store ends
//! `tts_playing` when speech fails or `tts` does.

pub mod audio_io;
pub mod canceller;
pub mod clip;
mod config;
pub mod echo;
pub mod endpoint;
mod error;
pub mod high_pass;
pub mod mic;
pub mod original;
pub mod own_voice;
pub mod playback;
pub mod sound_card;
pub mod stt;
mod tool;
pub mod transcript;
mod tts;
pub mod vad;
pub mod voice;
pub mod wake;
pub mod wav;
pub mod whisper;

pub use audio_io::{TurnEnd, run_audio_io};
pub use clip::{Clip, ClipInbox, ClipKind, Heard, clip_channel};
pub use config::{
    AudioConfig, CaptureConfig, DuplexConfig, GreetingConfig, ListenConfig, PlayerKind, SttConfig, TtsConfig,
    VadConfig, WakeConfig,
};
pub use error::{AudioError, Cause, WavError};
pub use mic::{Microphone, SimMicrophone};
pub use stt::{
    HearingSettings, LoadTranscriber, ResidentWhisper, Transcriber, resident_whisper, run_stt, transcriber_slot,
};
pub use tts::{PLAYBACK_MARGIN, Playback, Prepared, SimVoice, Voice, run_tts};

/// A boxed future, as the voice's and the player's trait methods return.
pub(crate) type Boxed<'a, T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send + 'a>>;

/// The sample rate of every frame, clip and model input: whisper and webrtc-vad work at 16 kHz.
pub const SAMPLE_RATE: u32 = 16_000;
