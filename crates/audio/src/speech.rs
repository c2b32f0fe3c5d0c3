//! The TTS child: `Say` requests are spoken one at a time, in order, by a [`Voice`].
//!
//! ```text
//!  Say ──▶ queue (FIFO) ──▶ SpeechStarted ──▶ voice.speak (≤ synthesis_timeout_s) ──▶ SpeechFinished
//!                                                         └─ error or timeout ──────▶ SpeechFailed
//! ```
//!
//! The state store mutes the mic from `SpeechStarted` to `SpeechFinished`/`SpeechFailed`, so the
//! robot never records itself. The start-up announcement is spoken first when enabled.
//! On the robot the voice is Piper and the speaker (voice issue); in `botronka sim` it is a
//! [`SimVoice`] that takes as long as the words would.

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::{ActorContext, Delivery, Event, Source, Speech, SpeechKind};

use crate::TtsConfig;

/// Something that turns text into sound and plays it to the end.
pub trait Voice: Send + Sync {
    fn speak<'a>(&'a self, text: &'a str) -> Pin<Box<dyn Future<Output = Result<(), String>> + Send + 'a>>;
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
    fn speak<'a>(&'a self, text: &'a str) -> Pin<Box<dyn Future<Output = Result<(), String>> + Send + 'a>> {
        Box::pin(async move {
            tokio::time::sleep(self.duration(text)).await;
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
        ctx.idle_until_shutdown(Source::Tts, "no voice in this build yet: replies are not spoken").await;
        return Ok(());
    };
    let mut requests = ctx.bus.subscribe("tts");
    let mut queue: VecDeque<(Option<botronka_bus::TurnId>, Speech)> = VecDeque::new();
    if config.startup_announcement && !config.startup_text.trim().is_empty() {
        queue.push_back((None, Speech { text: config.startup_text.clone(), kind: SpeechKind::Reply }));
    }
    let timeout = Duration::from_secs_f64(config.synthesis_timeout_s);
    loop {
        if let Some((turn, speech)) = queue.pop_front() {
            let text = speech.text.trim().to_owned();
            ctx.bus.publish_in(Source::Tts, turn, Event::SpeechStarted(speech.clone()));
            let speaking = tokio::time::timeout(timeout, voice.speak(&text));
            tokio::pin!(speaking);
            // Requests that arrive while speaking are queued in order.
            let spoken = loop {
                tokio::select! {
                    () = ctx.shutdown.cancelled() => return Ok(()),
                    spoken = &mut speaking => {
                        break spoken.unwrap_or_else(|_| Err(format!("speaking took longer than {timeout:?}")));
                    }
                    delivery = requests.recv() => match delivery {
                        Some(delivery) => take(delivery, &mut queue),
                        None => return Ok(()),
                    },
                }
            };
            match spoken {
                Ok(()) => ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFinished(speech)),
                Err(error) => {
                    tracing::warn!(%error, text, "speech failed");
                    ctx.bus.publish_in(Source::Tts, turn, Event::SpeechFailed { speech, error })
                }
            };
            continue;
        }
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            delivery = requests.recv() => match delivery {
                Some(delivery) => take(delivery, &mut queue),
                None => return Ok(()),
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
