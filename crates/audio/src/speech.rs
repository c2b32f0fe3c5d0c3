//! The TTS child: `Say` requests are spoken one at a time, in order, by a [`Voice`].
//!
//! ```text
//!  start ──▶ voice.warm_up(tts.phrases) ──▶ start-up announcement (when enabled) first
//!  Say ──▶ queue (FIFO) ──▶ voice.prepare (≤ synthesis_timeout_s) ──▶ SpeechStarted ──▶ voice.play (≤ duration + 2 s) ──▶ SpeechFinished
//!                                   └─ error or timeout ──▶ SpeechFailed         error or timeout ──▶ SpeechFailed
//! ```
//!
//! The state store mutes the mic from `SpeechStarted` to `SpeechFinished`/`SpeechFailed`, exactly
//! while the sound plays, so the robot never records itself; a failed or hung playback unmutes it.
//! On the robot the voice is [`SpeakingVoice`](crate::voice::SpeakingVoice) (Piper, cache,
//! speaker); the simulator's text mode uses [`SimVoice`], which takes as long as the words would.

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::{ActorContext, Delivery, Event, Source, Speech, SpeechKind};

use crate::TtsConfig;

type Boxed<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Sound ready to play.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    /// The WAV file, where the voice makes one.
    pub wav: Option<PathBuf>,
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
    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, String>>;
    /// Plays it to the end.
    fn play<'a>(&'a self, prepared: &'a Prepared, text: &'a str) -> Boxed<'a, Result<(), String>>;
}

/// The simulated speaker: silent, but busy as long as the words would take.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimVoice {
    pub words_per_s: f64,
}

impl Default for SimVoice {
    /// Piper's lessac voice speaks about 2.5 words a second.
    fn default() -> SimVoice {
        SimVoice { words_per_s: 2.5 }
    }
}

impl SimVoice {
    pub fn duration(&self, text: &str) -> Duration {
        let words = text.split_whitespace().count().max(1) as f64;
        Duration::from_secs_f64(0.2 + words / self.words_per_s)
    }
}

impl Voice for SimVoice {
    fn prepare<'a>(&'a self, text: &'a str) -> Boxed<'a, Result<Prepared, String>> {
        Box::pin(async move { Ok(Prepared { wav: None, duration: self.duration(text), cached: true }) })
    }

    fn play<'a>(&'a self, prepared: &'a Prepared, _text: &'a str) -> Boxed<'a, Result<(), String>> {
        Box::pin(async move {
            tokio::time::sleep(prepared.duration).await;
            Ok(())
        })
    }
}

/// Runs until shutdown; without a voice it says so and speaks nothing.
pub async fn run_tts(
    ctx: ActorContext,
    config: &TtsConfig,
    voice: Option<Arc<dyn Voice>>,
) -> Result<(), std::convert::Infallible> {
    let Some(voice) = voice else {
        ctx.idle_until_shutdown(Source::Tts, "no voice in this build: replies are not spoken").await;
        return Ok(());
    };
    let mut requests = ctx.bus.subscribe("tts");
    let mut queue: VecDeque<(Option<botronka_bus::TurnId>, Speech)> = VecDeque::new();
    let startup = config.startup_announcement && !config.startup_text.trim().is_empty();
    let mut phrases = config.phrases.clone();
    if startup && !phrases.contains(&config.startup_text) {
        phrases.push(config.startup_text.clone());
    }
    tokio::select! {
        () = ctx.shutdown.cancelled() => return Ok(()),
        () = voice.warm_up(&phrases) => {}
    }
    if startup {
        queue.push_back((None, Speech { text: config.startup_text.clone(), kind: SpeechKind::Reply }));
    }
    let synthesis_timeout = Duration::from_secs_f64(config.synthesis_timeout_s);
    loop {
        let Some((turn, speech)) = queue.pop_front() else {
            tokio::select! {
                () = ctx.shutdown.cancelled() => return Ok(()),
                delivery = requests.recv() => match delivery {
                    Some(delivery) => take(delivery, &mut queue),
                    None => return Ok(()),
                },
            }
            continue;
        };
        let text = speech.text.trim().to_owned();
        // Requests that arrive meanwhile are queued in order.
        let prepared = tokio::time::timeout(synthesis_timeout, voice.prepare(&text));
        let Some(prepared) = serve(&ctx, &mut requests, &mut queue, prepared).await else { return Ok(()) };
        let spoken = match prepared {
            Err(_) => Err(format!("synthesis took longer than {synthesis_timeout:?}")),
            Ok(Err(error)) => Err(error),
            Ok(Ok(prepared)) => {
                ctx.bus.publish_in(Source::Tts, turn, Event::SpeechStarted(speech.clone()));
                let limit = prepared.duration + PLAYBACK_MARGIN;
                let playing = tokio::time::timeout(limit, voice.play(&prepared, &text));
                let Some(played) = serve(&ctx, &mut requests, &mut queue, playing).await else { return Ok(()) };
                played.unwrap_or_else(|_| Err(format!("playback took longer than {limit:?}")))
            }
        };
        match spoken {
            Ok(()) => ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFinished(speech)),
            Err(error) => {
                tracing::warn!(%error, text, "speech failed");
                ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFailed { speech, error })
            }
        };
    }
}

/// Runs `work` while queueing the requests that arrive; `None` at shutdown.
async fn serve<T>(
    ctx: &ActorContext,
    requests: &mut botronka_bus::Subscriber,
    queue: &mut VecDeque<(Option<botronka_bus::TurnId>, Speech)>,
    work: impl Future<Output = T>,
) -> Option<T> {
    tokio::pin!(work);
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return None,
            done = &mut work => return Some(done),
            delivery = requests.recv() => match delivery {
                Some(delivery) => take(delivery, queue),
                None => return None,
            },
        }
    }
}

fn take(delivery: Delivery, queue: &mut VecDeque<(Option<botronka_bus::TurnId>, Speech)>) {
    match delivery {
        Delivery::Event(envelope) => {
            if let Event::Say(speech) = &envelope.event
                && !speech.text.trim().is_empty()
            {
                queue.push_back((envelope.turn, speech.clone()));
            }
        }
        Delivery::Resync { missed, .. } => tracing::warn!(missed, "the voice missed requests"),
    }
}
