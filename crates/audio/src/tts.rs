//! The TTS child: `Say` requests are spoken one at a time, in order, by a [`Voice`].
//!
//! ```text
//!  start ──▶ voice.warm_up(tts.phrases) ──▶ start-up announcement (when enabled; once, not again after a restart) first
//!  Say ──▶ queue (FIFO) ──▶ stale? drop ──▶ voice.prepare (≤ synthesis_timeout_s) ──▶ stale? drop
//!      ──▶ SpeechStarted ──▶ voice.play (≤ duration + 2 s) ──▶ SpeechFinished
//!           prepare or play: error or timeout ──▶ SpeechFailed
//! ```
//!
//! A reply is stale once a person has been heard in a newer turn (an `UtteranceTranscribed`
//! after its own): it is dropped, never spoken late, since it answers what nobody is waiting for
//! any more.
//! Speech outside a turn (greetings, the start-up announcement) is never stale.
//!
//! Barge-in (`duplex.barge_in`): a phrase playing is cut when someone talks over it — `BargeIn`
//! from `audio_io`, or a transcript in a newer turn (the simulator's text mode has no sound to
//! hear) — and `SpeechInterrupted` is published; the cut phrase is not said again, nor the rest
//! of its reply (a streamed reply's later sentences). What plays is
//! recorded in the [`EchoReference`], for `audio_io`'s echo gate.
//! The state store holds `tts_playing` from `SpeechStarted` to `SpeechFinished`/`SpeechFailed`,
//! exactly while the sound plays; a failed or hung playback ends it.
//! On the robot the voice is [`SpeakingVoice`](crate::voice::SpeakingVoice) (Piper, cache,
//! speaker); the simulator's text mode uses [`SimVoice`], which takes as long as the words would.

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use botronka_bus::{ActorContext, Delivery, Event, Source, Speech, SpeechKind, TurnId};

use crate::echo::{EchoReference, SoundStarts};
use crate::{AudioError, TtsConfig};

type Boxed<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Sound ready to play.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    /// The WAV file, where the voice makes one.
    pub wav: Option<PathBuf>,
    /// How long the sound lasts (the WAV's length, or the simulated speaking time); playback may
    /// take [`PLAYBACK_MARGIN`] longer.
    pub duration: Duration,
    /// It came from the phrase cache.
    pub cached: bool,
}

/// Playback may overrun the sound's own length by this much before it counts as hung.
pub const PLAYBACK_MARGIN: Duration = Duration::from_secs(2);

/// Something that turns text into sound and plays it.
pub trait Voice: Send + Sync {
    /// Readies the common phrases at start-up (the phrase cache), before anything is spoken.
    fn warm_up<'a>(&'a self, _phrases: &'a [String]) -> Boxed<'a, ()> {
        Box::pin(async {})
    }
    /// Makes the sound for `text`.
    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, AudioError>>;
    /// Plays it to the end, telling `starts` when its first sample is heard.
    fn play<'a>(
        &'a self,
        prepared: &'a Prepared,
        text: &'a str,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>>;
}

/// The simulated speaker: silent, but busy as long as the words would take.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimVoice {
    /// Speaking rate, words per second.
    pub words_per_s: f64,
}

impl Default for SimVoice {
    /// Piper's lessac voice speaks about 2.5 words a second.
    fn default() -> SimVoice {
        SimVoice { words_per_s: 2.5 }
    }
}

impl SimVoice {
    /// How long `text` would take to say: 0.2 s plus its words (at least one) at `words_per_s`.
    pub fn duration(&self, text: &str) -> Duration {
        let words = text.split_whitespace().count().max(1) as f64;
        Duration::from_secs_f64(0.2 + words / self.words_per_s)
    }
}

impl Voice for SimVoice {
    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, AudioError>> {
        Box::pin(async move { Ok(Prepared { wav: None, duration: self.duration(text), cached: true }) })
    }

    fn play<'a>(
        &'a self,
        prepared: &'a Prepared,
        _text: &'a str,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            starts.now();
            tokio::time::sleep(prepared.duration).await;
            Ok(())
        })
    }
}

/// How the TTS child shares the room with the microphone, and what it keeps across its restarts.
#[derive(Clone, Debug, Default)]
pub struct Playback {
    /// What the speaker plays, for the echo gate.
    pub reference: EchoReference,
    /// Someone talking over the robot cuts the phrase.
    pub barge_in: bool,
    /// Set once the start-up announcement starts playing: a child restarted after that does not
    /// say it again (one restarted before it does).
    pub announced: Arc<AtomicBool>,
}

/// Runs until shutdown; without a voice it says so and speaks nothing.
pub async fn run_tts(
    ctx: ActorContext,
    config: &TtsConfig,
    voice: Option<Arc<dyn Voice>>,
    playback: Playback,
) -> Result<(), std::convert::Infallible> {
    let Some(voice) = voice else {
        ctx.idle_until_shutdown(Source::Tts, "no voice in this build: replies are not spoken").await;
        return Ok(());
    };
    let mut requests = ctx.bus.subscribe("tts");
    let mut queue = Queue::default();
    let startup = config.startup_announcement
        && !config.startup_text.trim().is_empty()
        && !playback.announced.load(Ordering::Relaxed);
    let mut phrases = config.phrases.clone();
    if startup && !phrases.contains(&config.startup_text) {
        phrases.push(config.startup_text.clone());
    }
    tokio::select! {
        () = ctx.shutdown.cancelled() => return Ok(()),
        () = voice.warm_up(&phrases) => {}
    }
    if startup {
        queue.waiting.push_back((None, Speech { text: config.startup_text.clone(), kind: SpeechKind::Startup }));
    }
    let synthesis_timeout = config.synthesis_timeout_s.duration();
    loop {
        let Some((turn, speech)) = queue.next() else {
            tokio::select! {
                () = ctx.shutdown.cancelled() => return Ok(()),
                delivery = requests.recv() => match delivery {
                    Some(delivery) => {
                        queue.take(delivery);
                    }
                    None => return Ok(()),
                },
            }
            continue;
        };
        let text = speech.text.trim().to_owned();
        // Requests that arrive meanwhile are queued in order.
        let prepared = tokio::time::timeout(synthesis_timeout, voice.prepare(&text));
        let Served::Done(prepared) = serve(&ctx, &mut requests, &mut queue, prepared, |_| false).await else {
            return Ok(());
        };
        let spoken = match prepared {
            Err(_) => Err(AudioError::TimedOut { what: "synthesis", limit: synthesis_timeout }),
            Ok(Err(error)) => Err(error),
            Ok(Ok(_)) if queue.stale(turn) => {
                tracing::info!(text, "reply dropped: the person has said something newer meanwhile");
                continue;
            }
            Ok(Ok(prepared)) => {
                ctx.bus.publish_in(Source::Tts, turn, Event::SpeechStarted(speech.clone()));
                if speech.kind == SpeechKind::Startup {
                    playback.announced.store(true, Ordering::Relaxed);
                }
                let starts = match prepared.wav.as_deref().map(crate::wav::read_wav) {
                    Some(Ok(samples)) => SoundStarts::of(&playback.reference, samples),
                    Some(Err(error)) => {
                        tracing::warn!(%error, "the echo gate does not know this phrase");
                        SoundStarts::unknown()
                    }
                    None => SoundStarts::unknown(),
                };
                let limit = prepared.duration + PLAYBACK_MARGIN;
                let playing = tokio::time::timeout(limit, voice.play(&prepared, &text, starts));
                let cuts = |heard: &Interruption| playback.barge_in && heard.cuts(turn);
                let served = serve(&ctx, &mut requests, &mut queue, playing, cuts).await;
                playback.reference.stopped();
                match served {
                    Served::Done(played) => {
                        played.unwrap_or_else(|_| Err(AudioError::TimedOut { what: "playback", limit }))
                    }
                    Served::Cut => {
                        tracing::info!(text, "cut: someone is talking over the robot");
                        queue.cut(turn);
                        ctx.bus.publish_in(Source::Tts, turn, Event::SpeechInterrupted(speech));
                        continue;
                    }
                    Served::Shutdown => return Ok(()),
                }
            }
        };
        match spoken {
            Ok(()) => ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFinished(speech)),
            Err(error) => {
                tracing::warn!(%error, text, "speech failed");
                ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFailed { speech, error: error.to_string() })
            }
        };
    }
}

/// How `work` ended.
enum Served<T> {
    Done(T),
    /// An interruption `work` gave way to (it was dropped unfinished).
    Cut,
    Shutdown,
}

/// Runs `work` while queueing the requests that arrive, until it is done or what is heard `cuts` it.
async fn serve<T>(
    ctx: &ActorContext,
    requests: &mut botronka_bus::Subscriber,
    queue: &mut Queue,
    work: impl Future<Output = T>,
    cuts: impl Fn(&Interruption) -> bool,
) -> Served<T> {
    tokio::pin!(work);
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Served::Shutdown,
            done = &mut work => return Served::Done(done),
            delivery = requests.recv() => match delivery {
                Some(delivery) => {
                    if queue.take(delivery).is_some_and(|heard| cuts(&heard)) {
                        return Served::Cut;
                    }
                }
                None => return Served::Shutdown,
            },
        }
    }
}

/// Someone spoke while the robot was talking.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Interruption {
    /// `audio_io` heard speech the robot's voice does not explain.
    BargeIn,
    /// A transcript in this turn.
    Transcript(Option<TurnId>),
}

impl Interruption {
    /// It cuts a phrase of `playing`'s turn: a barge-in always, a transcript when it is newer
    /// (speech outside a turn is older than every turn).
    fn cuts(self, playing: Option<TurnId>) -> bool {
        match self {
            Interruption::BargeIn => true,
            Interruption::Transcript(heard) => heard > playing,
        }
    }
}

/// What waits to be spoken, the newest turn a person was heard in, and the turn whose reply
/// was cut last.
#[derive(Debug, Default)]
struct Queue {
    waiting: VecDeque<(Option<TurnId>, Speech)>,
    newest_heard: Option<TurnId>,
    cut: Option<TurnId>,
}

impl Queue {
    /// Takes in a request, or what was heard; says whether someone spoke.
    fn take(&mut self, delivery: Delivery) -> Option<Interruption> {
        match delivery {
            Delivery::Event(envelope) => match &envelope.event {
                Event::Say(speech) if !speech.text.trim().is_empty() => {
                    self.waiting.push_back((envelope.turn, speech.clone()));
                    None
                }
                Event::UtteranceTranscribed { .. } => {
                    self.newest_heard = self.newest_heard.max(envelope.turn);
                    Some(Interruption::Transcript(envelope.turn))
                }
                Event::BargeIn => Some(Interruption::BargeIn),
                _ => None,
            },
            Delivery::Resync { missed, state } => {
                tracing::warn!(missed, "the voice missed requests");
                self.newest_heard = self.newest_heard.max(state.turn);
                None
            }
        }
    }

    /// The next request that is not stale.
    fn next(&mut self) -> Option<(Option<TurnId>, Speech)> {
        while let Some((turn, speech)) = self.waiting.pop_front() {
            if !self.stale(turn) {
                return Some((turn, speech));
            }
            tracing::info!(text = speech.text, "reply dropped: the person has said something newer meanwhile");
        }
        None
    }

    /// A reply for a turn older than the newest one a person was heard in, or the rest of a reply
    /// someone talked over (a streamed reply's later sentences).
    fn stale(&self, turn: Option<TurnId>) -> bool {
        turn.zip(self.newest_heard).is_some_and(|(turn, newest)| turn < newest) || (turn.is_some() && turn == self.cut)
    }

    /// Someone talked over a phrase of `turn`: the rest of that reply is not said. (Speech
    /// outside a turn, a greeting, is cut alone.)
    fn cut(&mut self, turn: Option<TurnId>) {
        if turn.is_some() {
            self.cut = turn;
            self.waiting.retain(|(waiting, _)| *waiting != turn);
        }
    }
}
