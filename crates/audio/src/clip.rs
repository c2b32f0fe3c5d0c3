//! The clip channel: speech on its way from the `audio_io` child to the `stt` child, with what a
//! look at the end of the utterance already heard of it. It outlives both children's restarts.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;

/// What a recording was for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClipKind {
    /// Normal listening: the words go to the agent.
    Utterance,
    /// A wake probe: the words are matched against the wake phrases.
    WakeCandidate,
}

/// Speech on its way from `audio_io` to `stt` (PCM never rides the bus).
#[derive(Debug)]
pub struct Clip {
    /// Whether the words go to the agent or are matched against the wake phrases.
    pub kind: ClipKind,
    /// The recorded speech, 16 kHz mono PCM, pre-roll and trailing silence included.
    pub samples: Vec<i16>,
    /// The conversation turn an utterance opens.
    pub turn: Option<botronka_bus::TurnId>,
    /// Bus time when the recording ended (the end of speech, for staleness and the turn deadline).
    pub ended_at: Duration,
    /// What a look at the end of the utterance heard of it ([`crate::endpoint`]).
    pub heard: Heard,
}

/// What a look heard of a whole clip.
#[derive(Debug)]
pub enum Heard {
    /// No look covers the whole clip: `stt` transcribes it.
    Nothing,
    /// The look's words: the transcript.
    Words(String),
    /// The look is still running: its words come here (`None`: it heard none, and `stt`
    /// transcribes the clip). Dropping the receiver cancels the look.
    Looking(tokio::sync::oneshot::Receiver<Option<String>>),
}

impl Heard {
    /// The look in flight goes on by itself, until its words are taken or no longer wanted.
    pub(crate) fn looking(look: Looking) -> Heard {
        let (words, receiver) = tokio::sync::oneshot::channel();
        let mut words = words;
        tokio::spawn(async move {
            tokio::select! {
                heard = look => {
                    let _ = words.send(heard);
                }
                () = words.closed() => {}
            }
        });
        Heard::Looking(receiver)
    }
}

/// Clips waiting for STT; few, because a person says one thing at a time.
pub const CLIP_QUEUE: usize = 8;

/// The channel between the two children; it outlives their restarts (the app holds both ends).
pub fn clip_channel() -> (mpsc::Sender<Clip>, ClipInbox) {
    let (sender, receiver) = mpsc::channel(CLIP_QUEUE);
    (sender, Arc::new(tokio::sync::Mutex::new(receiver)))
}

/// The STT side of the clip channel, shared so a restarted `stt` child takes it up again.
pub type ClipInbox = Arc<tokio::sync::Mutex<mpsc::Receiver<Clip>>>;

/// A look in flight: the words so far being transcribed (dropping it cancels the job).
pub(crate) type Looking = std::pin::Pin<Box<dyn std::future::Future<Output = Option<String>> + Send>>;
