//! The `[audio]` settings, each validated with the key it came from.

use botronka_bus::config::{Checker, Seconds, Validate};
use serde::{Deserialize, Serialize};

/// `[audio]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AudioConfig {
    /// `[audio.capture]`: the microphone device and the sample rate.
    pub capture: CaptureConfig,
    /// `[audio.vad]`: which frames are speech, and when a recording starts and ends.
    pub vad: VadConfig,
    /// `[audio.listen]`: how often the mic permission is checked, and the rest after a recording.
    pub listen: ListenConfig,
    /// `[audio.greeting]`: when and with what words a face that arrives is greeted.
    pub greeting: GreetingConfig,
    /// `[audio.wake]`: the wake probes, and the window a heard wake phrase opens.
    pub wake: WakeConfig,
    /// `[audio.stt]`: speech to text with whisper.cpp.
    pub stt: SttConfig,
    /// `[audio.tts]`: the robot's voice, its phrase cache and its player.
    pub tts: TtsConfig,
    /// `[audio.duplex]`: listening while the robot talks (echo gate, own voice, barge-in).
    pub duplex: DuplexConfig,
}

/// `[audio.duplex]`: listening while the robot talks ([`crate::echo`], [`crate::own_voice`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DuplexConfig {
    /// The robot's voice is cancelled out of what the mic hears (AEC3, against what the speaker
    /// played) before anything judges it.
    pub echo_canceller: bool,
    /// A frame at most this fraction of the speaker's peak is its echo (Geigel; 0.5 = 6 dB).
    pub echo_ratio: f32,
    /// How long the speaker's sound may take to reach the mic and die away, ms.
    pub echo_reach_ms: u32,
    /// The echo gate believes the canceller's estimate of the echo it took out of a frame up to
    /// this much, dB, and expects that much less echo in it (0: the gate ignores the canceller).
    pub canceller_trust_db: f32,
    /// A phrase may reach a recording this long after it stopped playing (room delay, reverberation).
    pub own_voice_tail_s: Seconds,
    /// Someone talking over the robot cuts its playback.
    pub barge_in: bool,
    /// After this much speech its own voice does not explain, ms.
    pub barge_in_ms: u32,
}

impl DuplexConfig {
    /// The echo gate these settings describe: `echo_ratio`, reaching back `echo_reach_ms`,
    /// lowered by up to `canceller_trust_db` for the frames the canceller cleaned.
    pub fn echo_gate(&self) -> crate::echo::EchoGate {
        crate::echo::EchoGate {
            ratio: self.echo_ratio,
            reach: std::time::Duration::from_millis(u64::from(self.echo_reach_ms)),
            canceller_trust_db: self.canceller_trust_db,
        }
    }
}

impl Validate for DuplexConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("echo_ratio", self.echo_ratio, 0.0..=4.0);
        check.range("echo_reach_ms", self.echo_reach_ms, 0..=2000);
        check.range("canceller_trust_db", self.canceller_trust_db, 0.0..=30.0);
        check.seconds("own_voice_tail_s", self.own_voice_tail_s, 0.0..=5.0);
        check.range("barge_in_ms", self.barge_in_ms, 30..=2000);
    }
}

/// `[audio.capture]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    /// ALSA device name; unset (`""`): the default device.
    #[serde(with = "botronka_bus::config::unset_if_empty")]
    pub device: Option<String>,
    /// Sample rate everything downstream works at, Hz.
    pub sample_rate: u32,
}

/// `[audio.vad]`: which frames are speech, and when speech starts and ends a recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VadConfig {
    /// webrtc-vad frame length, ms: 10, 20 or 30.
    pub frame_ms: u32,
    /// webrtc-vad aggressiveness, 0 (least) to 3 (most).
    pub aggressiveness: u8,
    /// Speech is also this far above the noise floor (the quietest frame of the last second), dB.
    pub noise_margin_db: f64,
    /// For this long after the motors start the noise floor follows their hum up as they spin up, ms.
    pub hum_follow_ms: u32,
    /// End of speech after this much silence (the long hangover, for words that may go on).
    pub silence_ms: u32,
    /// Quiet after speech that has the words so far transcribed (0: never; the turn ends at `silence_ms`).
    pub look_ms: u32,
    /// Quiet that ends an utterance whose words are a whole request.
    pub complete_silence_ms: u32,
    /// A recording with less speech than this, ms, holds no speech and is discarded.
    pub min_speech_ms: u32,
    /// A recording without any speech gives up after this long.
    pub min_open_s: Seconds,
    /// Audio kept before the first speech frame, ms, so the start of the first word is not lost.
    pub pre_roll_ms: u32,
    /// A recording never lasts longer, even while the speech goes on.
    pub max_record_s: Seconds,
}

/// `[audio.listen]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListenConfig {
    /// How often the mic permission is checked while the mic may not open (and without a microphone).
    pub poll_s: Seconds,
    /// Rest after each recording; what is said meanwhile is not heard (0: recordings follow each other).
    pub cooldown_s: Seconds,
}

/// `[audio.greeting]`: when a face that arrives is greeted, and with what words.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GreetingConfig {
    /// A face is greeted again only after this long without any face in view.
    pub idle_s: Seconds,
    /// A greeting is due this long after a face arrives (time for recognition to name it).
    pub delay_s: Seconds,
    /// A face that matches a known person is given this long (after `delay_s`) to be recognised
    /// stably before the greeting gives up, so a known person is never asked who they are.
    pub settle_s: Seconds,
    /// `{name}` is replaced by the person's name.
    pub known_template: String,
    /// Said to a face that is not recognised as anyone known (it asks who they are).
    pub unknown_text: String,
}

/// `[audio.wake]`: the probes that listen for the robot's name while normal listening may not
/// run, and the window a heard name opens.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WakeConfig {
    /// Wake probes run while normal listening may not (nobody in view, no wake window, not moving).
    pub enabled: bool,
    /// Pause between one wake probe and the next.
    pub poll_s: Seconds,
    /// A probe gives up after this long without speech (a wake phrase is short).
    pub min_open_s: Seconds,
    /// A probe never records longer than this.
    pub max_record_s: Seconds,
    /// A detected wake phrase lets the mic open without a face for this long, plus the STT time (at
    /// least 1 s).
    pub window_s: Seconds,
    /// A wake candidate still waiting this long after its recording ended is dropped, not transcribed.
    pub candidate_max_age_s: Seconds,
    /// The robot's names, matched fuzzily.
    pub names: Vec<String>,
    /// Minimum similarity of a heard word to a name.
    pub name_similarity: f64,
}

#[cfg(test)]
impl WakeConfig {
    /// The shipped `[audio.wake]` values, answering to `names`.
    pub(crate) fn shipped_with_names(names: &[&str]) -> WakeConfig {
        WakeConfig {
            enabled: true,
            poll_s: Seconds::new(0.25),
            min_open_s: Seconds::new(1.1),
            max_record_s: Seconds::new(2.2),
            window_s: Seconds::new(12.0),
            candidate_max_age_s: Seconds::new(4.0),
            names: names.iter().map(|name| (*name).to_owned()).collect(),
            name_similarity: 0.74,
        }
    }
}

/// `[audio.stt]`: speech to text (whisper.cpp).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SttConfig {
    /// whisper.cpp ggml model, in `paths.models_dir`.
    pub model: String,
    /// Two-letter code of the language whisper transcribes ("en").
    pub language: String,
    /// Decoder threads; 0 = cores − 1, at least 1.
    pub threads: u32,
    /// Beam search width; 1 = greedy decoding.
    pub beam_size: u32,
    /// Teaches the model the robot's name.
    pub initial_prompt: String,
    /// Shorter transcripts are dropped.
    pub min_text_chars: u32,
    /// A transcription (or the wait for a look's words) that takes longer fails.
    pub timeout_s: Seconds,
}

botronka_bus::named_enum! {
    /// What plays the robot's voice (`audio.tts.player`).
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(try_from = "String")]
    pub enum PlayerKind {
        /// The sound card through cpal, in process (the voice can be cut at once).
        Cpal = "cpal",
        /// Debian's `aplay`, a process per phrase.
        Aplay = "aplay",
    }
}

/// `[audio.tts]`: the robot's voice (Piper, espeak-ng when Piper is unavailable), its phrase cache
/// and its player.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TtsConfig {
    /// Piper voice (`.onnx`, with its `.onnx.json` beside it), in `paths.models_dir` unless absolute.
    pub voice: String,
    /// The Python that has `piper-tts` installed (the venv's); Piper runs resident in it.
    pub piper_python: String,
    /// Piper's inference threads; 0 = cores − 1, at least 1.
    pub threads: u32,
    /// The espeak-ng voice spoken when Piper is unavailable.
    pub fallback_voice: String,
    /// Synthesised phrases, in `paths.data_dir` unless absolute.
    pub cache_dir: String,
    /// The phrase cache holds at most this much; the phrases said longest ago go first.
    pub cache_max_mb: u32,
    /// What plays the voice: the sound card through cpal, or `aplay`.
    pub player: PlayerKind,
    /// ALSA playback device; unset (`""`): the default device.
    #[serde(with = "botronka_bus::config::unset_if_empty")]
    pub device: Option<String>,
    /// Say `startup_text` each time the TTS child starts, once the phrases are warmed up.
    pub startup_announcement: bool,
    /// The start-up announcement (warmed up with `phrases` when it is to be said); blank: none.
    pub startup_text: String,
    /// Synthesised at start-up so they play at once.
    pub phrases: Vec<String>,
    /// Making one phrase's sound may take at most this long; past it the phrase fails (`SpeechFailed`).
    pub synthesis_timeout_s: Seconds,
}

impl Validate for AudioConfig {
    fn validate(&self, check: &mut Checker) {
        check.section("capture", &self.capture);
        check.section("vad", &self.vad);
        check.section("listen", &self.listen);
        check.section("greeting", &self.greeting);
        check.section("wake", &self.wake);
        check.section("stt", &self.stt);
        check.section("tts", &self.tts);
        check.section("duplex", &self.duplex);
    }
}

impl Validate for CaptureConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("sample_rate", self.sample_rate == 16_000, || {
            format!("{} is not supported: expected 16000 (whisper and webrtc-vad work at 16 kHz)", self.sample_rate)
        });
    }
}

impl Validate for VadConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("frame_ms", matches!(self.frame_ms, 10 | 20 | 30), || {
            format!("{} is not a webrtc-vad frame length: expected 10, 20 or 30", self.frame_ms)
        });
        check.range("aggressiveness", self.aggressiveness, 0..=3);
        check.range("noise_margin_db", self.noise_margin_db, 0.0..=40.0);
        check.range("hum_follow_ms", self.hum_follow_ms, 0..=2000);
        check.range("silence_ms", self.silence_ms, 100..=5_000);
        check.range("look_ms", self.look_ms, 0..=self.complete_silence_ms);
        check.range("complete_silence_ms", self.complete_silence_ms, 30..=self.silence_ms.max(30));
        check.range("min_speech_ms", self.min_speech_ms, 30..=5_000);
        check.seconds("min_open_s", self.min_open_s, 0.2..=30.0);
        check.range("pre_roll_ms", self.pre_roll_ms, 0..=2_000);
        check.seconds("max_record_s", self.max_record_s, 0.2..=60.0);
    }
}

impl Validate for ListenConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("poll_s", self.poll_s, 0.01..=5.0);
        check.seconds("cooldown_s", self.cooldown_s, 0.0..=5.0);
    }
}

impl Validate for GreetingConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("idle_s", self.idle_s, 0.0..=3600.0);
        check.seconds("delay_s", self.delay_s, 0.0..=30.0);
        check.seconds("settle_s", self.settle_s, 0.0..=30.0);
        check.require("known_template", self.known_template.contains("{name}"), || {
            format!("{:?} has no {{name}}: expected a template such as \"Greetings {{name}}.\"", self.known_template)
        });
        check.require("unknown_text", !self.unknown_text.trim().is_empty(), || "is empty: expected a phrase".into());
    }
}

impl Validate for WakeConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("poll_s", self.poll_s, 0.01..=5.0);
        check.seconds("min_open_s", self.min_open_s, 0.4..=10.0);
        check.seconds("max_record_s", self.max_record_s, 0.6..=10.0);
        check.seconds("window_s", self.window_s, 0.5..=120.0);
        check.seconds("candidate_max_age_s", self.candidate_max_age_s, 0.1..=30.0);
        check.require("names", !self.names.is_empty(), || "is empty: expected at least the robot's name".into());
        // A name is heard, addressed and matched as one word ("hey botronka", "botronka, stop").
        if let Some(name) = self.names.iter().find(|name| !is_one_word(name)) {
            check.reject("names", format!("{name:?} is not one word: expected letters only, like \"botronka\""));
        }
        check.range("name_similarity", self.name_similarity, 0.5..=1.0);
    }
}

fn is_one_word(name: &str) -> bool {
    !name.is_empty() && name.chars().all(char::is_alphabetic)
}

impl Validate for SttConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("model", !self.model.trim().is_empty(), || "is empty: expected a ggml model file".into());
        check.require("language", self.language.len() == 2, || {
            format!("{:?}: expected a two-letter language code such as \"en\"", self.language)
        });
        check.range("threads", self.threads, 0..=64);
        check.range("min_text_chars", self.min_text_chars, 0..=100);
        check.seconds("timeout_s", self.timeout_s, 1.0..=120.0);
        check.range("beam_size", self.beam_size, 1..=8);
    }
}

impl Validate for TtsConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("synthesis_timeout_s", self.synthesis_timeout_s, 0.5..=60.0);
        check.range("threads", self.threads, 0..=64);
        check.require("fallback_voice", !self.fallback_voice.trim().is_empty(), || {
            "is empty: expected an espeak-ng voice such as \"en-us\"".into()
        });
        check.require("cache_dir", !self.cache_dir.trim().is_empty(), || "is empty: expected a folder".into());
        check.range("cache_max_mb", self.cache_max_mb, 1..=100_000);
    }
}
