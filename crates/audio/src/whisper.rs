//! Speech to text with whisper.cpp (`whisper-rs`): the model is loaded once and kept; each clip is
//! transcribed on a fresh state, cancellable through an abort flag, and cleaned ([`transcript`]).
//!
//! Whisper always encodes a 30 s window; for a short clip `audio_ctx` is cut to the clip's length
//! (plus a margin), which is most of the saving on short commands. The decoder gets as many tokens
//! as the clip can hold ([`max_tokens_for`]): beyond that whisper only repeats itself, which used
//! to cost seconds on short commands.
//!
//! Measured on the fixed espeak-ng set (`cargo xtask bench`, "stt configurations"): greedy decoding
//! with the token cap hears as many words as beam search, in two thirds of the time; the q8_0
//! model is as good and faster still.
//!
//! [`transcript`]: crate::transcript

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use whisper_rs::{FullParams, SamplingStrategy, WhisperContext, WhisperContextParameters};

use crate::SAMPLE_RATE;
use crate::transcript::clean;

/// How to transcribe.
#[derive(Clone, Debug, PartialEq)]
pub struct SttSettings {
    /// Two-letter code of the language whisper transcribes ("en").
    pub language: String,
    /// Decoder threads (already resolved: at least 1).
    pub threads: u32,
    /// Beam search width; 1 is greedy decoding.
    pub beam_size: u32,
    /// Teaches the model words it does not know ("Botronka is a robot. Hello Botronka.").
    pub initial_prompt: String,
    /// Shorter transcripts are nothing.
    pub min_text_chars: usize,
}

impl SttSettings {
    /// The settings `[audio.stt]` describes (threads 0 resolved to the cores less one).
    pub fn from_config(stt: &crate::SttConfig) -> SttSettings {
        SttSettings {
            language: stt.language.clone(),
            threads: botronka_bus::config::threads_or_automatic(stt.threads),
            beam_size: stt.beam_size,
            initial_prompt: stt.initial_prompt.clone(),
            min_text_chars: stt.min_text_chars as usize,
        }
    }
}

/// A model or a clip whisper could not use.
#[derive(Debug, thiserror::Error)]
pub enum SttError {
    /// The model file is missing, or whisper.cpp could not load it.
    #[error("cannot load the whisper model {path}: {reason}")]
    Model {
        /// The model file, as given.
        path: String,
        /// Why it could not be loaded ("no such file", or whisper's error).
        reason: String,
    },
    /// The transcription did not finish: whisper failed, its thread stopped, or it took too long.
    #[error("transcription failed: {0}")]
    Failed(String),
    /// The caller gave up on the job and whisper.cpp stopped before the end.
    #[error("transcription cancelled")]
    Cancelled,
}

/// The resident model.
pub struct Whisper {
    context: WhisperContext,
    settings: SttSettings,
}

impl std::fmt::Debug for Whisper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Whisper").field("settings", &self.settings).finish_non_exhaustive()
    }
}

/// whisper's encoder positions for a 30 s window.
const FULL_AUDIO_CTX: usize = 1500;

/// The encoder window for a clip of `samples`: its length plus a margin, at least a quarter window.
pub fn audio_ctx_for(samples: usize) -> usize {
    let seconds = samples as f64 / f64::from(SAMPLE_RATE);
    let needed = (seconds / 30.0 * FULL_AUDIO_CTX as f64).ceil() as usize + 128;
    needed.clamp(FULL_AUDIO_CTX / 4, FULL_AUDIO_CTX)
}

/// Tokens a clip of `samples` can hold: fast speech is about 4 words (5 tokens with punctuation) a
/// second; more is whisper repeating itself, which costs a decoder step per token.
pub fn max_tokens_for(samples: usize) -> usize {
    let seconds = samples as f64 / f64::from(SAMPLE_RATE);
    (seconds * 6.0).ceil() as usize + 6
}

/// whisper.cpp asks this after the encode and between decoder steps (not inside the encode);
/// `true` aborts the transcription.
#[allow(unsafe_code)]
unsafe extern "C" fn abort_requested(flag: *mut std::ffi::c_void) -> bool {
    // SAFETY: `flag` is the AtomicBool that `Whisper::transcribe` keeps alive (see there).
    let flag = unsafe { &*flag.cast::<AtomicBool>().cast_const() };
    flag.load(Ordering::Relaxed)
}

impl Whisper {
    /// Loads the model once; it stays in memory for every clip.
    pub fn load(model: &Path, settings: SttSettings) -> Result<Whisper, SttError> {
        whisper_rs::install_logging_hooks();
        let path = model.display().to_string();
        if !model.is_file() {
            return Err(SttError::Model { path, reason: "no such file".into() });
        }
        let context = WhisperContext::new_with_params(&path, WhisperContextParameters::default())
            .map_err(|error| SttError::Model { path: path.clone(), reason: error.to_string() })?;
        Ok(Whisper { context, settings })
    }

    /// The cleaned transcript of 16 kHz mono `samples` (`None`: no speech in it). Setting `cancel`
    /// stops the decoder at its next check.
    pub fn transcribe(&self, samples: &[f32], cancel: Arc<AtomicBool>) -> Result<Option<String>, SttError> {
        let failed = |error: whisper_rs::WhisperError| SttError::Failed(error.to_string());
        let mut state = self.context.create_state().map_err(failed)?;
        let strategy = match self.settings.beam_size {
            0 | 1 => SamplingStrategy::Greedy { best_of: 1 },
            beam => SamplingStrategy::BeamSearch { beam_size: i32::try_from(beam).unwrap_or(5), patience: -1.0 },
        };
        let mut params = FullParams::new(strategy);
        params.set_n_threads(i32::try_from(self.settings.threads.max(1)).unwrap_or(1));
        params.set_language(Some(&self.settings.language));
        params.set_translate(false);
        params.set_no_timestamps(true);
        params.set_single_segment(false);
        params.set_print_special(false);
        params.set_print_progress(false);
        params.set_print_realtime(false);
        params.set_print_timestamps(false);
        params.set_suppress_blank(true);
        // Without a cap, a short clip can loop ("Turn left. Turn left. …") to the 224-token limit:
        // seconds of decoding for two words (the 7.1 s "Move forward." of a stressed run).
        params.set_max_tokens(i32::try_from(max_tokens_for(samples.len())).unwrap_or(i32::MAX));
        if !self.settings.initial_prompt.is_empty() {
            params.set_initial_prompt(&self.settings.initial_prompt);
        }
        params.set_audio_ctx(i32::try_from(audio_ctx_for(samples.len())).unwrap_or(1500));
        // whisper-rs's safe `set_abort_callback_safe` casts its boxed closure to the wrong type and
        // aborts every encode; the raw callback with our flag is used instead.
        #[allow(unsafe_code)]
        // SAFETY: the pointer is to the AtomicBool inside `cancel`, an Arc this function holds until
        // `state.full` has returned, so it outlives every call whisper.cpp makes to the callback.
        unsafe {
            params.set_abort_callback(Some(abort_requested));
            params.set_abort_callback_user_data(Arc::as_ptr(&cancel).cast_mut().cast());
        }
        // whisper needs at least a second of audio: pad short clips with silence.
        let mut padded;
        let audio = if samples.len() < SAMPLE_RATE as usize + SAMPLE_RATE as usize / 10 {
            padded = samples.to_vec();
            padded.resize(SAMPLE_RATE as usize + SAMPLE_RATE as usize / 10, 0.0);
            &padded[..]
        } else {
            samples
        };
        // Cancelled only when whisper.cpp actually stopped: a transcription that finished anyway is
        // returned (the caller drops a late result by its turn).
        if let Err(error) = state.full(params, audio) {
            return Err(if cancel.load(Ordering::Relaxed) { SttError::Cancelled } else { failed(error) });
        }
        let text: Vec<String> =
            state.as_iter().filter_map(|segment| segment.to_str_lossy().ok().map(|text| text.into_owned())).collect();
        Ok(clean(&text.join(" "), self.settings.min_text_chars))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_clips_get_a_short_encoder_window() {
        assert_eq!(audio_ctx_for(16_000 * 30), 1500);
        assert_eq!(audio_ctx_for(16_000), 375, "a second: the quarter-window floor");
        assert_eq!(audio_ctx_for(16_000 * 10), 628);
    }

    #[test]
    fn the_token_cap_follows_the_clip() {
        assert_eq!(max_tokens_for(16_000), 12, "a second: two words and their punctuation, with room");
        assert_eq!(max_tokens_for(16_000 * 5), 36);
        assert!(max_tokens_for(0) > 0);
    }
}
