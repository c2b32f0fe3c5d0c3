//! The robot's voice: a synthesiser (resident Piper, espeak-ng as the fallback), the phrase cache,
//! and a player (cpal, `aplay`, or the simulator's WAV speaker).
//!
//! ```text
//!  text ──▶ cache: <cache_dir>/<hash(voice id, text)>.wav valid? ──yes──▶ Prepared (WAV, duration)
//!                 └─ no ─▶ Piper helper (resident, line JSON) ─▶ tmp WAV ─▶ validated ─▶ rename
//!                            └─ unavailable or failed ─▶ espeak-ng ─▶ same cache, its own voice id
//!  Prepared ──▶ player (bounded by the TTS child: duration + 2 s)
//! ```
//!
//! The voice id of Piper is the hash of its model file, so a new voice never plays an old
//! voice's phrases, as a cache keyed on the text alone would. Entries are written to a
//! temporary file, checked by their WAV header and renamed into place, so a failed synthesis never
//! leaves a file that counts as cached. The Piper helper (`piper_helper.py`, embedded in the
//! binary) runs in the venv's Python; a helper that died, hung or answered out of turn is
//! replaced at the next phrase.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use serde::Deserialize;
use sha2::{Digest, Sha256};
use tokio::io::{AsyncBufRead, AsyncBufReadExt, AsyncWrite, AsyncWriteExt, BufReader, Lines};
use tokio::process::{Child, ChildStdin, ChildStdout, Command};

use crate::echo::SoundStarts;
use crate::playback::{Aplay, Player};
use crate::tool::run_tool;
use crate::tts::{Prepared, Voice};
use crate::{AudioError, Boxed, PlayerKind, TtsConfig};
use botronka_bus::config::Paths;

/// Makes a WAV file for a text.
pub trait Synthesiser: Send + Sync {
    /// Names the voice in the phrase cache; different voices never share entries.
    fn voice_id(&self) -> &str;
    /// Writes the sound of `text` to `out` as a WAV file (the phrase cache checks it and renames it
    /// into place).
    fn synthesise<'a>(&'a self, text: &'a str, out: &'a Path) -> Boxed<'a, Result<(), AudioError>>;
}

/// The first 16 hex digits of SHA-256 of `parts`, separated so ("ab", "c") ≠ ("a", "bc").
fn digest(parts: &[&[u8]]) -> String {
    let mut hash = Sha256::new();
    for part in parts {
        hash.update((part.len() as u64).to_le_bytes());
        hash.update(part);
    }
    hash.finalize().iter().take(8).map(|byte| format!("{byte:02x}")).collect()
}

/// The duration of a complete, playable WAV file; `None` for anything else (missing, truncated,
/// empty, not a WAV).
pub fn valid_wav(path: &Path) -> Option<Duration> {
    let reader = hound::WavReader::open(path).ok()?;
    let spec = reader.spec();
    let frames = reader.duration();
    let data_bytes = u64::from(reader.len()) * u64::from(spec.bits_per_sample / 8);
    let file_bytes = std::fs::metadata(path).ok()?.len();
    (frames > 0 && spec.sample_rate > 0 && file_bytes >= data_bytes)
        .then(|| Duration::from_secs_f64(f64::from(frames) / f64::from(spec.sample_rate)))
}

/// Synthesised phrases on disk.
#[derive(Clone, Debug)]
pub struct PhraseCache {
    dir: PathBuf,
    /// At most this many bytes of phrases; the least recently said go first.
    max_bytes: u64,
}

static TEMPORARY: AtomicU64 = AtomicU64::new(0);

impl PhraseCache {
    /// A cache without a bound.
    pub fn new(dir: PathBuf) -> PhraseCache {
        PhraseCache { dir, max_bytes: u64::MAX }
    }

    /// The same cache, holding at most `max_bytes` of phrases.
    pub fn holding_at_most(self, max_bytes: u64) -> PhraseCache {
        PhraseCache { max_bytes, ..self }
    }

    /// Removes the phrases said longest ago (by modification time, renewed on every use) until
    /// the cache holds at most `max_bytes`; `keep` is never removed.
    fn prune(&self, keep: &Path) {
        let Ok(entries) = std::fs::read_dir(&self.dir) else { return };
        let mut phrases: Vec<(std::time::SystemTime, u64, PathBuf)> = entries
            .flatten()
            .filter(|entry| entry.file_name().to_string_lossy().starts_with("phrase_"))
            .filter_map(|entry| {
                let meta = entry.metadata().ok()?;
                Some((meta.modified().ok()?, meta.len(), entry.path()))
            })
            .collect();
        let mut total: u64 = phrases.iter().map(|(_, size, _)| size).sum();
        phrases.sort();
        for (_, size, path) in phrases {
            if total <= self.max_bytes {
                break;
            }
            if path != keep && std::fs::remove_file(&path).is_ok() {
                total = total.saturating_sub(size);
            }
        }
    }

    /// Where `text` in voice `voice_id` is kept.
    pub fn path(&self, voice_id: &str, text: &str) -> PathBuf {
        self.dir.join(format!("phrase_{}.wav", digest(&[voice_id.as_bytes(), text.trim().as_bytes()])))
    }

    /// The cached WAV for `text`, made by `synth` when missing or invalid.
    pub async fn get_or_make(&self, synth: &dyn Synthesiser, text: &str) -> Result<Prepared, AudioError> {
        let path = self.path(synth.voice_id(), text);
        if let Some(duration) = valid_wav(&path) {
            // Said again: the last to go.
            if let Ok(file) = std::fs::File::options().append(true).open(&path) {
                let _ = file.set_modified(std::time::SystemTime::now());
            }
            return Ok(Prepared { wav: Some(path), duration, cached: true });
        }
        tokio::fs::create_dir_all(&self.dir).await.map_err(|source| AudioError::File {
            action: "create the phrase cache",
            path: self.dir.clone(),
            source,
        })?;
        let temporary = self.dir.join(format!(
            ".phrase-{}-{}.tmp.wav",
            std::process::id(),
            TEMPORARY.fetch_add(1, Ordering::Relaxed)
        ));
        let made = synth.synthesise(text.trim(), &temporary).await;
        let checked = made.and_then(|()| {
            valid_wav(&temporary).ok_or_else(|| AudioError::Synthesis {
                voice: synth.voice_id().to_owned(),
                problem: format!("made no valid WAV for {text:?}"),
            })
        });
        let duration = match checked {
            Ok(duration) => duration,
            Err(error) => {
                let _ = tokio::fs::remove_file(&temporary).await;
                return Err(error);
            }
        };
        tokio::fs::rename(&temporary, &path).await.map_err(|source| AudioError::File {
            action: "store in the phrase cache",
            path: path.clone(),
            source,
        })?;
        self.prune(&path);
        Ok(Prepared { wav: Some(path), duration, cached: false })
    }
}

/// Piper's voice, resident in a helper process.
pub struct Piper {
    python: PathBuf,
    model: PathBuf,
    threads: u32,
    /// Computed once, off the runtime when `start` runs first.
    voice_id: OnceLock<String>,
    helper: tokio::sync::Mutex<Option<Helper>>,
}

impl std::fmt::Debug for Piper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Piper").field("model", &self.model).field("voice_id", &self.voice_id).finish_non_exhaustive()
    }
}

/// The helper's program, run with `python -u -c`.
const HELPER: &str = include_str!("piper_helper.py");

/// Loading the voice may take this long (0.35 s measured here; a cold Pi SD card is slower).
const HELPER_STARTUP: Duration = Duration::from_secs(60);

struct Helper {
    child: Child,
    link: HelperLink<ChildStdin, BufReader<ChildStdout>>,
}

/// The helper's line protocol: one JSON request per line on its stdin (`{"text": …, "wav": …}`),
/// one JSON answer per line on its stdout: `{"ready": true}` once the voice has loaded (or
/// `{"ready": false, "error": …}`), then `{"ok": true}` or `{"ok": false, "error": …}` per request.
struct HelperLink<W, R> {
    requests: W,
    answers: Lines<R>,
    /// A request was written and its answer not read (the caller gave up): the helper is out of step.
    in_flight: bool,
}

impl<W: AsyncWrite + Unpin, R: AsyncBufRead + Unpin> HelperLink<W, R> {
    fn new(requests: W, answers: R) -> HelperLink<W, R> {
        HelperLink { requests, answers: answers.lines(), in_flight: false }
    }

    /// Asks for `text` spoken into `out` and waits for the answer.
    async fn ask(&mut self, text: &str, out: &Path) -> Result<Answer, AudioError> {
        let request = serde_json::json!({ "text": text, "wav": out });
        self.in_flight = true;
        self.requests
            .write_all(format!("{request}\n").as_bytes())
            .await
            .map_err(|error| piper_failed(format!("cannot write to the helper: {error}")))?;
        let answer = self.answer().await?;
        self.in_flight = false;
        Ok(answer)
    }

    /// The helper's next line, as an answer.
    async fn answer(&mut self) -> Result<Answer, AudioError> {
        let line = self
            .answers
            .next_line()
            .await
            .map_err(|error| piper_failed(format!("cannot read the helper: {error}")))?
            .ok_or_else(|| piper_failed("the helper exited (is piper-tts installed in that Python?)"))?;
        serde_json::from_str(&line)
            .map_err(|error| piper_failed(format!("the helper said {line:?}, not an answer: {error}")))
    }
}

/// Piper could not speak: `problem` says why.
fn piper_failed(problem: impl Into<String>) -> AudioError {
    AudioError::Synthesis { voice: "Piper".into(), problem: problem.into() }
}

#[derive(Debug, Deserialize)]
struct Answer {
    #[serde(default)]
    ok: bool,
    #[serde(default)]
    ready: bool,
    #[serde(default)]
    error: Option<String>,
}

impl Piper {
    /// Checks that the voice files are there (the model is read later, to name it in the cache).
    pub fn new(python: PathBuf, model: PathBuf, threads: u32) -> Result<Piper, AudioError> {
        let config = PathBuf::from(format!("{}.json", model.display()));
        for file in [&model, &config] {
            if !file.is_file() {
                return Err(piper_failed(format!(
                    "voice file {} not found (the .onnx and its .onnx.json)",
                    file.display()
                )));
            }
        }
        Ok(Piper { python, model, threads, voice_id: OnceLock::new(), helper: tokio::sync::Mutex::new(None) })
    }

    /// The voice's name in the cache: the model's file name and the hash of its bytes.
    fn identify(model: &Path) -> String {
        let name = model.file_stem().map(|stem| stem.to_string_lossy().into_owned()).unwrap_or_default();
        match std::fs::read(model) {
            Ok(bytes) => format!("piper:{name}:{}", digest(&[&bytes])),
            // Nothing will be synthesised with it either; the name only has to be stable.
            Err(_) => format!("piper:{name}:unreadable"),
        }
    }

    /// Hashes the model (off the runtime) and starts the helper now rather than at the first phrase.
    pub async fn start(&self) -> Result<(), AudioError> {
        if self.voice_id.get().is_none() {
            let model = self.model.clone();
            if let Ok(id) = tokio::task::spawn_blocking(move || Piper::identify(&model)).await {
                let _ = self.voice_id.set(id);
            }
        }
        let mut helper = self.helper.lock().await;
        self.ensure(&mut helper).await.map(|_| ())
    }

    /// The running helper's process id, if one runs (for logs and the health monitor).
    pub async fn helper_pid(&self) -> Option<u32> {
        self.helper.lock().await.as_ref().and_then(|helper| helper.child.id())
    }

    async fn ensure<'h>(&self, slot: &'h mut Option<Helper>) -> Result<&'h mut Helper, AudioError> {
        let usable = slot
            .as_mut()
            .is_some_and(|helper| !helper.link.in_flight && helper.child.try_wait().ok().flatten().is_none());
        if usable {
            return slot.as_mut().ok_or_else(|| piper_failed("the helper vanished"));
        }
        if slot.as_ref().is_some_and(|helper| helper.link.in_flight) {
            tracing::warn!("the Piper helper is out of step (a phrase was abandoned): starting a new one");
        }
        *slot = None;
        Ok(slot.insert(self.spawn().await?))
    }

    async fn spawn(&self) -> Result<Helper, AudioError> {
        let mut child = Command::new(&self.python)
            .args(["-u", "-c", HELPER])
            .arg(&self.model)
            .arg(self.threads.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .map_err(|source| AudioError::ToolMissing { program: self.python.display().to_string(), source })?;
        let stdin = child.stdin.take().ok_or_else(|| piper_failed("the helper has no stdin"))?;
        let stdout = BufReader::new(child.stdout.take().ok_or_else(|| piper_failed("the helper has no stdout"))?);
        let mut helper = Helper { child, link: HelperLink::new(stdin, stdout) };
        let ready = tokio::time::timeout(HELPER_STARTUP, helper.link.answer())
            .await
            .map_err(|_| piper_failed(format!("did not load {} within {HELPER_STARTUP:?}", self.model.display())))??;
        if !ready.ready {
            let why = ready.error.unwrap_or_default();
            return Err(piper_failed(format!("could not load {}: {why}", self.model.display())));
        }
        tracing::info!(model = %self.model.display(), "Piper voice loaded");
        Ok(helper)
    }
}

impl Piper {
    async fn ask(&self, slot: &mut Option<Helper>, text: &str, out: &Path) -> Result<Answer, AudioError> {
        self.ensure(slot).await?.link.ask(text, out).await
    }
}

impl Synthesiser for Piper {
    fn voice_id(&self) -> &str {
        self.voice_id.get_or_init(|| Piper::identify(&self.model))
    }

    fn synthesise<'a>(&'a self, text: &'a str, out: &'a Path) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            let mut slot = self.helper.lock().await;
            // A helper that died since the last phrase is found out by this one: one new helper
            // gets a second try, so the phrase is not lost.
            let answer = match self.ask(&mut slot, text, out).await {
                Err(error) => {
                    tracing::warn!(%error, "the Piper helper failed: starting a new one");
                    *slot = None;
                    self.ask(&mut slot, text, out).await
                }
                answered => answered,
            };
            let answer = answer.inspect_err(|_| *slot = None)?;
            if answer.ok { Ok(()) } else { Err(piper_failed(answer.error.unwrap_or_default())) }
        })
    }
}

/// espeak-ng, one process per phrase: always there, robotic, instant.
#[derive(Debug)]
pub struct Espeak {
    voice: String,
    voice_id: String,
}

impl Espeak {
    /// espeak-ng speaking with `voice`, an espeak-ng voice name such as "en-us".
    pub fn new(voice: &str) -> Espeak {
        Espeak { voice: voice.to_owned(), voice_id: format!("espeak-ng:{voice}") }
    }
}

impl Synthesiser for Espeak {
    fn voice_id(&self) -> &str {
        &self.voice_id
    }

    fn synthesise<'a>(&'a self, text: &'a str, out: &'a Path) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            run_tool(Command::new("espeak-ng").args(["-v", &self.voice, "-w"]).arg(out).arg("--").arg(text)).await
        })
    }
}

/// Makes the sound of each phrase (into the phrase cache), logging those that fail.
pub(crate) async fn prepare_each(voice: &dyn Voice, phrases: &[String]) {
    for phrase in phrases.iter().filter(|phrase| !phrase.trim().is_empty()) {
        if let Err(error) = voice.prepare(phrase).await {
            tracing::warn!(%error, phrase, "phrase not pre-synthesised");
        }
    }
}

/// The voice of the robot: the preferred synthesiser, espeak-ng when it fails, the cache, a player.
pub struct SpeakingVoice {
    preferred: Option<Arc<Piper>>,
    fallback: Espeak,
    cache: PhraseCache,
    player: Box<dyn Player>,
}

impl std::fmt::Debug for SpeakingVoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpeakingVoice").field("preferred", &self.preferred).finish_non_exhaustive()
    }
}

impl SpeakingVoice {
    /// `preferred` (Piper; `None`: espeak-ng only) falling back to `fallback`, through `cache`, played by
    /// `player`.
    pub fn new(preferred: Option<Arc<Piper>>, fallback: Espeak, cache: PhraseCache, player: Box<dyn Player>) -> Self {
        SpeakingVoice { preferred, fallback, cache, player }
    }

    /// The voice `[audio.tts]` describes, playing through `player`: Piper when its voice file is
    /// there (read once here, to name it in the cache), espeak-ng otherwise.
    pub fn from_config(tts: &TtsConfig, paths: &Paths, player: Box<dyn Player>) -> SpeakingVoice {
        let threads = botronka_bus::config::threads_or_automatic(tts.threads);
        let piper = Piper::new(PathBuf::from(&tts.piper_python), paths.models_dir.join(&tts.voice), threads)
            .inspect_err(|error| tracing::warn!(%error, "no Piper voice: espeak-ng speaks"))
            .ok()
            .map(Arc::new);
        let cache = PhraseCache::new(paths.data_dir.join(&tts.cache_dir))
            .holding_at_most(u64::from(tts.cache_max_mb) * 1024 * 1024);
        SpeakingVoice::new(piper, Espeak::new(&tts.fallback_voice), cache, player)
    }
}

/// The player `[audio.tts].player` names.
pub fn player(tts: &TtsConfig) -> Box<dyn Player> {
    match tts.player {
        PlayerKind::Aplay => Box::new(Aplay { device: tts.device.clone() }),
        PlayerKind::Cpal => Box::new(crate::sound_card::CpalPlayer { device: tts.device.clone() }),
    }
}

impl Voice for SpeakingVoice {
    fn warm_up<'a>(&'a self, phrases: &'a [String]) -> Boxed<'a, ()> {
        Box::pin(async move {
            if let Some(piper) = &self.preferred
                && let Err(error) = piper.start().await
            {
                tracing::warn!(%error, "Piper is unavailable: espeak-ng speaks until it starts");
            }
            prepare_each(self, phrases).await;
        })
    }

    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, AudioError>> {
        Box::pin(async move {
            if let Some(piper) = &self.preferred {
                match self.cache.get_or_make(piper.as_ref(), text).await {
                    Ok(prepared) => return Ok(prepared),
                    Err(error) => tracing::warn!(%error, "Piper failed: espeak-ng speaks instead"),
                }
            }
            self.cache.get_or_make(&self.fallback, text).await
        })
    }

    fn play<'a>(
        &'a self,
        prepared: &'a Prepared,
        text: &'a str,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            let wav = prepared.wav.as_deref().ok_or_else(|| AudioError::Synthesis {
                voice: "the robot's voice".into(),
                problem: "nothing to play: no WAV was made".into(),
            })?;
            self.player.play(wav, text, prepared.duration, starts).await
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(
        requests: tokio_test::io::Mock,
        answers: tokio_test::io::Mock,
    ) -> HelperLink<tokio_test::io::Mock, BufReader<tokio_test::io::Mock>> {
        HelperLink::new(requests, BufReader::new(answers))
    }

    #[tokio::test]
    async fn the_helper_is_asked_in_one_line_and_answers_in_one_line() {
        let requests = tokio_test::io::Builder::new().write(b"{\"text\":\"Hello.\",\"wav\":\"/tmp/a.wav\"}\n").build();
        let answers = tokio_test::io::Builder::new()
            .read(b"{\"ready\":true}\n")
            .read(b"{\"ok\":true}\n{\"ok\":false,\"error\":\"no space\"}\n")
            .build();
        let mut link = link(requests, answers);
        assert!(link.answer().await.expect("loaded").ready);
        assert!(link.ask("Hello.", Path::new("/tmp/a.wav")).await.expect("answered").ok);
        assert!(!link.in_flight, "in step");
        let failed = link.answer().await.expect("an answer");
        assert_eq!((failed.ok, failed.error.as_deref()), (false, Some("no space")));
    }

    #[tokio::test]
    async fn a_helper_that_exits_or_says_something_else_is_an_error_naming_what_it_said() {
        let exited = link(tokio_test::io::Builder::new().build(), tokio_test::io::Builder::new().build())
            .answer()
            .await
            .expect_err("no answer")
            .to_string();
        assert!(exited.contains("exited"), "{exited}");
        let answers = tokio_test::io::Builder::new().read(b"Traceback (most recent call last):\n").build();
        let garbled =
            link(tokio_test::io::Builder::new().build(), answers).answer().await.expect_err("not JSON").to_string();
        assert!(
            garbled.contains("\"Traceback (most recent call last):\"") && garbled.contains("not an answer"),
            "{garbled}"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn a_request_given_up_on_leaves_the_helper_out_of_step() {
        let requests = tokio_test::io::Builder::new().write(b"{\"text\":\"Hi.\",\"wav\":\"/tmp/b.wav\"}\n").build();
        let answers = tokio_test::io::Builder::new().wait(Duration::from_secs(30)).build();
        let mut link = link(requests, answers);
        let gave_up = tokio::time::timeout(Duration::from_secs(5), link.ask("Hi.", Path::new("/tmp/b.wav"))).await;
        assert!(gave_up.is_err(), "the answer never came");
        assert!(link.in_flight, "its late answer would be taken for the next phrase's, so the helper is replaced");
    }

    #[test]
    fn the_cache_key_depends_on_voice_and_text() {
        let cache = PhraseCache::new(PathBuf::from("/cache"));
        let a = cache.path("piper:joe:1", "Hi, who are you?");
        assert_eq!(a, cache.path("piper:joe:1", "  Hi, who are you?  "), "trimmed, as spoken");
        assert_ne!(a, cache.path("piper:lessac:2", "Hi, who are you?"), "another voice, another entry");
        assert_ne!(a, cache.path("piper:joe:1", "Hi, who are you"));
        assert_ne!(digest(&[b"ab", b"c"]), digest(&[b"a", b"bc"]));
    }

    /// Writes a second of silence for any text.
    struct Silence;

    impl Synthesiser for Silence {
        fn voice_id(&self) -> &str {
            "silence:1"
        }

        fn synthesise<'a>(&'a self, _text: &'a str, out: &'a Path) -> Boxed<'a, Result<(), AudioError>> {
            Box::pin(async move { crate::wav::write_wav(out, 16_000, &[0; 16_000]) })
        }
    }

    #[tokio::test]
    async fn the_cache_keeps_to_its_size_and_lets_the_phrase_said_longest_ago_go() {
        let dir = tempfile::tempdir().unwrap();
        // Each phrase is 32 kB: room for two and a half.
        let cache = PhraseCache::new(dir.path().to_owned()).holding_at_most(80_000);
        let made = |text: &'static str| {
            let cache = cache.clone();
            async move { cache.get_or_make(&Silence, text).await.unwrap() }
        };
        let first = made("first").await;
        let second = made("second").await;
        assert!(made("first").await.cached, "said again: from the cache, and renewed");
        let third = made("third").await;
        let kept = |prepared: &Prepared| prepared.wav.as_ref().is_some_and(|wav| wav.exists());
        assert_eq!((kept(&first), kept(&second), kept(&third)), (true, false, true), "the second went");
        assert!(!made("second").await.cached, "made again when said again");
    }

    #[test]
    fn a_truncated_or_foreign_file_is_not_a_valid_wav() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.wav");
        let ramps: Vec<i16> = (0..16_000).map(|i| (i % 100) as i16).collect();
        crate::wav::write_wav(&good, 16_000, &ramps).unwrap();
        assert_eq!(valid_wav(&good), Some(Duration::from_secs(1)));
        let bytes = std::fs::read(&good).unwrap();
        let truncated = dir.path().join("truncated.wav");
        std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
        assert_eq!(valid_wav(&truncated), None);
        let text = dir.path().join("text.wav");
        std::fs::write(&text, "not a wav").unwrap();
        assert_eq!(valid_wav(&text), None);
        assert_eq!(valid_wav(&dir.path().join("missing.wav")), None);
    }
}
