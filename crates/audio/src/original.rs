//! The Python prototype's way of hearing and speaking, kept so that `cargo xtask bench` measures
//! ours beside it in the same run (see docs/porting.md): whisper loaded for each utterance (the
//! prototype ran a `whisper-cli` process per utterance, beam 5), and a new Piper process for each
//! phrase, through a phrase cache filled at start-up. The robot never uses these.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tokio::process::Command;

use crate::AudioError;
use crate::echo::SoundStarts;
use crate::stt::Transcriber;
use crate::tool::run_tool;
use crate::tts::{Prepared, Voice};
use crate::voice::{PhraseCache, Synthesiser, prepare_each};
use crate::whisper::{SttError, SttSettings, Whisper};

type Boxed<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Whisper loaded from its file for every utterance, as `whisper-cli` did.
#[derive(Debug)]
pub struct WhisperPerUtterance {
    model: PathBuf,
    settings: SttSettings,
}

impl WhisperPerUtterance {
    /// Loads the ggml `model` afresh, with `settings`, for every clip it transcribes.
    pub fn new(model: PathBuf, settings: SttSettings) -> WhisperPerUtterance {
        WhisperPerUtterance { model, settings }
    }
}

impl Transcriber for WhisperPerUtterance {
    fn transcribe(&self, samples: Vec<f32>) -> Boxed<'_, Result<Option<String>, SttError>> {
        let (model, settings) = (self.model.clone(), self.settings.clone());
        Box::pin(async move {
            tokio::task::spawn_blocking(move || {
                Whisper::load(&model, settings)?.transcribe(&samples, Arc::new(AtomicBool::new(false)))
            })
            .await
            .map_err(|error| SttError::Failed(error.to_string()))?
        })
    }
}

/// `piper -m <voice> -f <out.wav>`, a new process (the voice loaded again) for every phrase.
#[derive(Debug)]
pub struct PiperPerPhrase {
    command: PathBuf,
    voice: PathBuf,
    voice_id: String,
}

impl PiperPerPhrase {
    /// The `piper` command beside the venv's `python` (`[audio.tts] piper_python`).
    pub fn new(piper_python: &Path, voice: PathBuf) -> PiperPerPhrase {
        let voice_id = format!("piper per phrase:{}", voice.display());
        PiperPerPhrase { command: piper_python.with_file_name("piper"), voice, voice_id }
    }
}

impl Synthesiser for PiperPerPhrase {
    fn voice_id(&self) -> &str {
        &self.voice_id
    }

    fn synthesise<'a>(&'a self, text: &'a str, out: &'a Path) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            let input = out.with_extension("txt");
            std::fs::write(&input, format!("{}\n", text.trim())).map_err(|source| AudioError::File {
                action: "write",
                path: input.clone(),
                source,
            })?;
            let made = run_tool(
                Command::new(&self.command).arg("-m").arg(&self.voice).arg("-i").arg(&input).arg("-f").arg(out),
            )
            .await;
            let _ = std::fs::remove_file(&input);
            made
        })
    }
}

/// The prototype's voice: [`PiperPerPhrase`] through a phrase cache that start-up fills with the
/// common phrases, played by `speaker` (the robot's own voice, for its player).
pub struct PerPhraseVoice {
    piper: PiperPerPhrase,
    cache: PhraseCache,
    speaker: Arc<dyn Voice>,
}

impl std::fmt::Debug for PerPhraseVoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PerPhraseVoice").field("piper", &self.piper).finish_non_exhaustive()
    }
}

impl PerPhraseVoice {
    /// `piper` makes the phrases missing from `cache`; `speaker` plays them.
    pub fn new(piper: PiperPerPhrase, cache: PhraseCache, speaker: Arc<dyn Voice>) -> PerPhraseVoice {
        PerPhraseVoice { piper, cache, speaker }
    }
}

impl Voice for PerPhraseVoice {
    fn warm_up<'a>(&'a self, phrases: &'a [String]) -> Boxed<'a, ()> {
        Box::pin(prepare_each(self, phrases))
    }

    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, AudioError>> {
        Box::pin(self.cache.get_or_make(&self.piper, text))
    }

    fn play<'a>(
        &'a self,
        prepared: &'a Prepared,
        text: &'a str,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>> {
        self.speaker.play(prepared, text, starts)
    }
}
