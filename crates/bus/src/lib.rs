//! Botronka's typed bus: events, envelopes, the runtime state and the pure logic the actors share.
//!
//! This crate has no hardware and no I/O besides the optional recording file. Every other crate
//! depends on it; it depends on none of them.
//!
//! # The bus
//!
//! [`Bus::publish`] stamps an [`Envelope`] (sequence number, monotonic and wall time, source, turn),
//! applies it to the [`RuntimeState`] reducer, updates the state `watch`, and only then broadcasts
//! it. A receiver that sees envelope n therefore always reads a state at least as new as n.
//! [`Subscriber::recv`] turns `Lagged` into [`Delivery::Resync`] with the current state, so a slow
//! consumer loses old events but never the truth.
//!
//! # Messages of the Python prototype
//!
//! | the Python prototype's message | here |
//! |---|---|
//! | `distance_cm` | [`Event::DistanceMeasured`] (measured, beyond range, or fault) |
//! | `vision_identity` | [`Event::IdentityObserved`] (every face) |
//! | `vision_error` | [`Event::VisionFailed`] |
//! | `vision_register_request` | [`Event::PeopleRequested`] (register, set trust, forget; the job itself travels on the [`people::PeopleDesk`]) |
//! | `vision_register_result` | [`Event::PeopleAnswered`] |
//! | `audio_listening_started` / `_finished` | [`Event::ListeningStarted`] / [`Event::ListeningFinished`] |
//! | `audio_utterance` | [`Event::UtteranceRecorded`] (the PCM stays inside the audio crate) |
//! | `audio_wake_candidate` | [`Event::WakeCandidateRecorded`] |
//! | `audio_wake_detected` | [`Event::WakePhraseDetected`] |
//! | `audio_error` | [`Event::AudioFailed`] |
//! | `stt_text` / `stt_error` | [`Event::UtteranceTranscribed`] / [`Event::TranscriptionFailed`] |
//! | `llm_thinking` | [`Event::LlmThinkingChanged`] |
//! | `agent_reply` / `agent_error` | [`Event::ReplyDecided`] / [`Event::AgentFailed`] |
//! | `tts_request` | [`Event::Say`] |
//! | `tts_started` / `tts_finished` / `tts_error` | [`Event::SpeechStarted`] / [`Event::SpeechFinished`] / [`Event::SpeechFailed`] |
//! | `motion_command` | [`Event::Stop`] for stop; every other motion goes on actuation's authorised channel, never here |
//! | `motion_state` | [`Event::MotionChanged`] |
//! | `buzzer_countdown` | [`Event::Beep`] (every pattern) |
//! | `buzzer_state` | [`Event::BuzzerChanged`] |
//!
//! New facts: [`Event::MotionRefused`] (policy gate, interlock, late plans, under-voltage),
//! [`Event::MotionPlanned`] (a record of each plan actuation received, for replay),
//! [`Event::MotionAccepted`] (actuation carries a plan out; the agent speaks only then),
//! [`Event::EmotionShown`], [`Event::HealthChanged`] (power, throttling, temperature, disk, memory)
//! and [`Event::PartMissing`] (a model file a part needs is missing).
//!
//! System events have no counterpart in the prototype: [`Event::ActorStarted`],
//! [`Event::ActorFailed`], [`Event::ActorRestarted`], [`Event::DegradedEntered`],
//! [`Event::DegradedLeft`], [`Event::ShutdownStarted`].

#[macro_use]
mod names;
mod bus;
mod child;
mod command;
pub mod config;
mod envelope;
mod event;
mod heartbeat;
pub mod motion;
pub mod people;
pub mod policy;
pub mod record;
mod state;
mod trust;

pub use bus::{Bus, DEFAULT_CAPACITY, Delivery, Subscriber};
pub use child::{BeyondIntensity, CHILDREN, Child, Owned};
pub use command::Command;
pub use envelope::{Envelope, SCHEMA_VERSION, TurnId};
pub use event::{
    BeepPattern, BodyHealth, Decision, DecisionKind, DegradedMode, Emotion, Event, Face, Identity, Part, PeopleAnswer,
    PeopleRequest, RangeReading, RefusalKind, Reply, Route, Screen, Source, Speech, SpeechKind, StopReason,
};
pub use heartbeat::Heartbeat;
pub use record::{Recorder, RecordingError, read_recording};
pub use state::{AudioMode, InView, RuntimeState, StateLimits, TimedRange};
pub use trust::{Trust, UnknownTrust};

/// What every actor entry point receives from the supervisor.
#[derive(Clone, Debug)]
pub struct ActorContext {
    /// The robot's one bus: the actor publishes and subscribes on it and reads the state `watch` from it.
    pub bus: Bus,
    /// Cancelled when the process shuts down; an actor returns `Ok(())` promptly after.
    pub shutdown: tokio_util::sync::CancellationToken,
    /// Beaten by a child whose loop must keep turning (the supervisor watches it when the
    /// child's spec says so); nobody watches it otherwise.
    pub heartbeat: Heartbeat,
}

impl ActorContext {
    /// A context whose heartbeat nobody watches.
    pub fn new(bus: Bus, shutdown: tokio_util::sync::CancellationToken) -> ActorContext {
        ActorContext { bus, shutdown, heartbeat: Heartbeat::new() }
    }

    /// For a child that has nothing to do in this build: says so once, then waits for shutdown.
    pub async fn idle_until_shutdown(&self, child: Source, missing: &str) {
        tracing::info!(%child, "{missing}");
        self.shutdown.cancelled().await;
    }
}

/// Aborts a helper task when its owner goes (a child's watchdog, a device's feeder).
#[derive(Debug)]
pub struct AbortOnDrop(pub tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}
