//! The `stt` child: clips from `audio_io` become transcripts, or open the wake window.
//!
//! ```text
//!  clip ──▶ utterance FIFO ─┐                      ┌─ utterance ──▶ UtteranceTranscribed (its turn)
//!       └─▶ wake slot (1) ──┴▶ transcriber (one at a time, ≤ stt.timeout_s) ─┤   failed ──▶ TranscriptionFailed + "Sorry…"
//!             served first; a new candidate replaces the old;                 └─ wake ──▶ matched? WakePhraseDetected + chirp
//!             older than wake.candidate_max_age_s: dropped
//! ```
//!
//! The transcriber is a [`Transcriber`]: [`ResidentWhisper`] on the robot (the model loaded once,
//! owned by its own thread; a job dropped before it ends is cancelled through whisper.cpp's abort
//! callback, which whisper.cpp asks after the encode and between decoder steps, so an encode
//! once started still runs to its end), a fast fake in the paused-time tests. Clips keep arriving while one is transcribed.
//! The wake window is `wake.window_s` + the STT time (at least 1 s), so a slow transcription does
//! not eat into the time the person has to speak after the name.
//!
//! A clip that `audio_io` already heard (a look at the end of the utterance, [`crate::endpoint`])
//! is published with those words at once; one whose look is still running waits for it, within the
//! same budget, rather than queueing a second transcription behind it. The loaded transcriber is shared for those looks
//! ([`HearingSettings::loaded`]); its thread takes one job at a time, looks and clips alike.
//!
//! Full duplex: the child follows what the robot says (`SpeechStarted`, `SpeechFinished`,
//! `SpeechFailed`) and takes the robot's own words out of every transcript recorded meanwhile
//! ([`OwnVoice`]); a transcript with nothing else in it is published as `OwnVoiceHeard` and goes
//! no further.

use std::collections::VecDeque;
use std::future::Future;
use std::path::Path;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use botronka_bus::{ActorContext, BeepPattern, Delivery, Event, Source, Speech, SpeechKind, Subscriber};
use tokio::sync::oneshot;

use crate::clip::{Clip, ClipInbox, ClipKind, Heard};
use crate::own_voice::OwnVoice;
use crate::wake::WakeRules;
use crate::whisper::{SttError, SttSettings, Whisper};
use crate::{AudioConfig, SAMPLE_RATE};

/// Turns 16 kHz mono speech into cleaned text (`None`: no words in it).
pub trait Transcriber: Send + Sync + std::fmt::Debug {
    /// The cleaned transcript of `samples` (16 kHz mono, −1..1); `None` when they hold no words.
    /// Dropping the future gives up on the job ([`ResidentWhisper`] stops whisper at its next check).
    fn transcribe(
        &self,
        samples: Vec<f32>,
    ) -> Pin<Box<dyn Future<Output = Result<Option<String>, SttError>> + Send + '_>>;
}

/// Whisper, loaded once and owned by a dedicated thread that takes one job at a time.
#[derive(Debug)]
pub struct ResidentWhisper {
    jobs: std::sync::mpsc::Sender<Job>,
}

struct Job {
    samples: Vec<f32>,
    cancel: Arc<AtomicBool>,
    done: oneshot::Sender<Result<Option<String>, SttError>>,
}

impl ResidentWhisper {
    /// Loads the model (blocking: call it off the async runtime) and starts its thread.
    pub fn load(model: &Path, settings: SttSettings) -> Result<ResidentWhisper, SttError> {
        let whisper = Whisper::load(model, settings)?;
        let (jobs, inbox) = std::sync::mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name("whisper".into())
            .spawn(move || {
                for job in inbox {
                    if job.cancel.load(Ordering::Relaxed) {
                        continue;
                    }
                    let _ = job.done.send(whisper.transcribe(&job.samples, job.cancel));
                }
            })
            .map_err(|error| SttError::Failed(format!("cannot start the whisper thread: {error}")))?;
        Ok(ResidentWhisper { jobs })
    }
}

/// Sets the job's cancel flag when the waiting future goes away before the answer.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

impl Transcriber for ResidentWhisper {
    fn transcribe(
        &self,
        samples: Vec<f32>,
    ) -> Pin<Box<dyn Future<Output = Result<Option<String>, SttError>> + Send + '_>> {
        Box::pin(async move {
            let cancel = Arc::new(AtomicBool::new(false));
            let (done, answer) = oneshot::channel();
            self.jobs
                .send(Job { samples, cancel: Arc::clone(&cancel), done })
                .map_err(|_| SttError::Failed("the whisper thread has stopped".into()))?;
            // Dropped before the answer: whisper stops; after it: the flag is never read again.
            let _cancel_on_drop = CancelOnDrop(cancel);
            answer.await.map_err(|_| SttError::Failed("the whisper thread has stopped".into()))?
        })
    }
}

/// Loads a transcriber; called at every start of the `stt` child, off the runtime.
pub type LoadTranscriber = Arc<dyn Fn() -> Result<Arc<dyn Transcriber>, SttError> + Send + Sync>;

/// The robot's transcriber: `audio.stt.model` from `models_dir`, resident.
pub fn resident_whisper(config: &AudioConfig, models_dir: &Path) -> LoadTranscriber {
    let model = models_dir.join(&config.stt.model);
    let settings = SttSettings::from_config(&config.stt);
    Arc::new(move || Ok(Arc::new(ResidentWhisper::load(&model, settings.clone())?) as Arc<dyn Transcriber>))
}

/// Everything the child needs.
#[derive(Clone)]
pub struct HearingSettings {
    /// The `[audio]` settings; the child reads `stt`, `wake` and `duplex`.
    pub audio: AudioConfig,
    /// `None` where this build cannot hear.
    pub load: Option<LoadTranscriber>,
    /// The receiving end of the clip channel from `audio_io` ([`crate::clip::clip_channel`]).
    pub inbox: ClipInbox,
    /// Where the loaded transcriber is shared with `audio_io`, for its looks at the end of an utterance.
    pub loaded: Arc<tokio::sync::watch::Sender<Option<Arc<dyn Transcriber>>>>,
}

/// The slot `stt` shares its loaded transcriber through ([`crate::audio_io::TurnEnd`] reads it).
pub fn transcriber_slot() -> Arc<tokio::sync::watch::Sender<Option<Arc<dyn Transcriber>>>> {
    Arc::new(tokio::sync::watch::Sender::new(None))
}

impl std::fmt::Debug for HearingSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HearingSettings").finish_non_exhaustive()
    }
}

/// Spoken when an utterance could not be transcribed in time.
pub const NOT_CAUGHT: &str = "Sorry, I did not catch that.";

/// Clips waiting for the transcriber.
#[derive(Debug, Default)]
struct Waiting {
    utterances: VecDeque<Clip>,
    wake: Option<Clip>,
}

impl Waiting {
    fn take(&mut self, clip: Clip) {
        match clip.kind {
            ClipKind::Utterance => self.utterances.push_back(clip),
            ClipKind::WakeCandidate => {
                if self.wake.replace(clip).is_some() {
                    tracing::debug!("an older wake candidate was replaced by a newer one");
                }
            }
        }
    }

    /// The wake slot first (if still fresh), then the oldest utterance.
    fn next(&mut self, now: Duration, max_age: Duration) -> Option<Clip> {
        if let Some(candidate) = self.wake.take() {
            if now.saturating_sub(candidate.ended_at) <= max_age {
                return Some(candidate);
            }
            tracing::info!(age_ms = now.saturating_sub(candidate.ended_at).as_millis(), "stale wake candidate dropped");
        }
        self.utterances.pop_front()
    }
}

/// Runs until shutdown.
pub async fn run_stt(ctx: ActorContext, settings: HearingSettings) -> Result<(), SttError> {
    let Some(load) = settings.load.clone() else {
        ctx.idle_until_shutdown(Source::Stt, "no speech recogniser in this build: the robot cannot hear").await;
        return Ok(());
    };
    let transcriber = tokio::task::spawn_blocking(move || load())
        .await
        .map_err(|error| SttError::Failed(format!("loading the model panicked: {error}")))??;
    settings.loaded.send_replace(Some(Arc::clone(&transcriber)));
    let config = &settings.audio;
    let rules = WakeRules::from_config(&config.wake);
    let max_age = config.wake.candidate_max_age_s.duration();
    let timeout = config.stt.timeout_s.duration();
    let mut inbox = settings.inbox.lock().await;
    let mut waiting = Waiting::default();
    let mut speech = ctx.bus.subscribe("stt");
    let mut own_voice = OwnVoice::new(config.duplex.own_voice_tail_s.duration());
    tracing::info!("speech recogniser ready");
    loop {
        while let Ok(clip) = inbox.try_recv() {
            waiting.take(clip);
        }
        let Some(mut clip) = waiting.next(ctx.bus.since_start(), max_age) else {
            tokio::select! {
                biased;
                () = ctx.shutdown.cancelled() => return Ok(()),
                () = follow(&mut speech, &mut own_voice) => {}
                clip = inbox.recv() => match clip {
                    Some(clip) => waiting.take(clip),
                    None => return Ok(()),
                },
            }
            continue;
        };
        let started = ctx.bus.since_start();
        let samples = crate::wav::pcm_to_f32(&clip.samples);
        let heard = std::mem::replace(&mut clip.heard, Heard::Nothing);
        let transcriber = &transcriber;
        let job = tokio::time::timeout(timeout, async move {
            // A look's words are the transcript; only a clip no look heard is transcribed.
            let looked = match heard {
                Heard::Words(words) => Some(words),
                Heard::Looking(words) => words.await.ok().flatten(),
                Heard::Nothing => None,
            };
            match looked {
                Some(words) => Ok(Some(words)),
                None => transcriber.transcribe(samples).await,
            }
        });
        tokio::pin!(job);
        let result = loop {
            // Biased: what the robot said before the job ended is known when its transcript is judged.
            tokio::select! {
                biased;
                () = ctx.shutdown.cancelled() => return Ok(()),
                () = follow(&mut speech, &mut own_voice) => {}
                result = &mut job => {
                    break result.unwrap_or_else(|_| Err(SttError::Failed(format!("took longer than {timeout:?}"))));
                }
                clip = inbox.recv() => match clip {
                    Some(clip) => waiting.take(clip),
                    None => return Ok(()),
                },
            }
        };
        let stt = ctx.bus.since_start().saturating_sub(started);
        let audio_ms = clip.samples.len() as u64 * 1000 / u64::from(SAMPLE_RATE);
        tracing::info!(
            kind = ?clip.kind,
            audio_ms,
            waited_ms = started.saturating_sub(clip.ended_at).as_millis(),
            stt_ms = stt.as_millis(),
            "transcribed"
        );
        let result = result.map(|text| text.and_then(|text| without_own_voice(&ctx, &own_voice, &clip, text)));
        publish(&ctx, config, &rules, clip, result, stt);
    }
}

/// Takes in the next event, for what the robot says (never returns once the bus is gone).
async fn follow(speech: &mut Subscriber, own_voice: &mut OwnVoice) {
    match speech.recv().await {
        Some(Delivery::Event(envelope)) => own_voice.follow(&envelope),
        Some(Delivery::Resync { missed, .. }) => tracing::warn!(missed, "stt missed what the robot said"),
        None => std::future::pending().await,
    }
}

/// The transcript less the robot's own voice; `None` (and `OwnVoiceHeard`) when nothing else is left.
fn without_own_voice(ctx: &ActorContext, own_voice: &OwnVoice, clip: &Clip, text: String) -> Option<String> {
    let audio = Duration::from_millis(clip.samples.len() as u64 * 1000 / u64::from(SAMPLE_RATE));
    match own_voice.strip(&text, clip.ended_at.saturating_sub(audio), clip.ended_at) {
        Some(left) if left == text => Some(text),
        Some(left) => {
            tracing::info!(heard = text, kept = left, "the robot's own words taken out of a transcript");
            Some(left)
        }
        None => {
            tracing::info!(text, "only the robot's own voice was heard: dropped");
            ctx.bus.publish_in(Source::Stt, clip.turn, Event::OwnVoiceHeard { text });
            None
        }
    }
}

fn publish(
    ctx: &ActorContext,
    config: &AudioConfig,
    rules: &WakeRules,
    clip: Clip,
    result: Result<Option<String>, SttError>,
    stt: Duration,
) {
    let bus = &ctx.bus;
    let stt_ms = u32::try_from(stt.as_millis()).unwrap_or(u32::MAX);
    match (clip.kind, result) {
        (ClipKind::Utterance, Ok(Some(text))) => {
            bus.publish_in(Source::Stt, clip.turn, Event::UtteranceTranscribed { text, stt_ms });
        }
        (ClipKind::Utterance, Ok(None)) => tracing::info!("no words in the utterance"),
        (ClipKind::Utterance, Err(error)) => {
            tracing::warn!(%error, "utterance not transcribed");
            bus.publish_in(Source::Stt, clip.turn, Event::TranscriptionFailed { error: error.to_string() });
            let sorry = Speech { text: NOT_CAUGHT.into(), kind: SpeechKind::Reply };
            bus.publish_in(Source::Stt, clip.turn, Event::Say(sorry));
        }
        (ClipKind::WakeCandidate, Ok(Some(text))) if rules.is_wake_phrase(&text) => {
            let window_s = config.wake.window_s.as_secs_f64() + stt.as_secs_f64().max(1.0);
            bus.publish(Source::Stt, Event::WakePhraseDetected { text, window_s, stt_ms });
            bus.publish(Source::Stt, Event::Beep { pattern: BeepPattern::Countdown { steps: 1, interval_s: 0.05 } });
        }
        (ClipKind::WakeCandidate, Ok(text)) => tracing::debug!(?text, "not a wake phrase"),
        (ClipKind::WakeCandidate, Err(error)) => tracing::warn!(%error, "wake candidate not transcribed"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(kind: ClipKind, ended_at: f64) -> Clip {
        Clip {
            kind,
            samples: Vec::new(),
            turn: None,
            ended_at: Duration::from_secs_f64(ended_at),
            heard: Heard::Nothing,
        }
    }

    #[test]
    fn the_newest_fresh_wake_candidate_goes_first_then_utterances_in_order() {
        let mut waiting = Waiting::default();
        let max_age = Duration::from_secs(4);
        waiting.take(clip(ClipKind::Utterance, 1.0));
        waiting.take(clip(ClipKind::WakeCandidate, 1.5));
        waiting.take(clip(ClipKind::Utterance, 2.0));
        waiting.take(clip(ClipKind::WakeCandidate, 2.5));
        let order: Vec<_> = std::iter::from_fn(|| waiting.next(Duration::from_secs(3), max_age))
            .map(|clip| (clip.kind, clip.ended_at.as_secs_f64()))
            .collect();
        assert_eq!(order, [(ClipKind::WakeCandidate, 2.5), (ClipKind::Utterance, 1.0), (ClipKind::Utterance, 2.0)]);
    }

    #[test]
    fn a_stale_wake_candidate_is_dropped_but_utterances_never_age_out() {
        let mut waiting = Waiting::default();
        waiting.take(clip(ClipKind::WakeCandidate, 0.0));
        waiting.take(clip(ClipKind::Utterance, 0.0));
        let next = waiting.next(Duration::from_secs(60), Duration::from_secs(4)).expect("the utterance");
        assert_eq!(next.kind, ClipKind::Utterance);
        assert!(waiting.next(Duration::from_secs(60), Duration::from_secs(4)).is_none());
    }
}
