//! The runtime state: one reducer over the events, one truth for every actor.
//!
//! [`RuntimeState::apply`] is the only writer; the [`Bus`](crate::Bus) calls it for every envelope
//! *before* broadcasting, and publishes the result on a `watch`. Everything that depends on time
//! takes `now` (monotonic time since the bus started) as an argument, so the rules are pure.
//!
//! Rules that differ from the Python prototype's (see docs/porting.md):
//! - Full duplex: the mic stays open while the robot speaks, thinks or moves (the prototype was
//!   deaf then, so "stop" could not be said while it drove). Only the buzzer mutes it, and
//!   `mic_muted` is derived from that flag, so it can never outlive it.
//! - A TTS error ends SPEAKING like a finished phrase, so a failed phrase cannot hold the robot in
//!   SPEAKING.
//! - An agent error, or an agent that never answers within `thinking_timeout`, ends THINKING, so a
//!   failed turn cannot hold the robot in THINKING.
//! - Asking whether the mic may open changes nothing: only `apply` writes the state.
//! - A failed child's flags are cleared: a crashed TTS cannot stay "speaking", a crashed buzzer
//!   cannot keep the mic muted, a crashed vision
//!   cannot leave a trusted person "in view", a crashed motion actor has stopped its wheels.
//! - Without vision (degraded), everyone is UNKNOWN.
//! - An utterance acts for whoever was in view while it was spoken ([`RuntimeState::heard_from`]),
//!   with the lowest trust among the faces (any of them may be the one speaking), not for the
//!   largest face when its transcript arrives (by then someone else may stand in front).

use std::collections::{BTreeSet, VecDeque};
use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::child::{Child, Owned};
use crate::envelope::{Envelope, TurnId};
use crate::event::{DegradedMode, Event, Identity, RangeReading, Source};
use crate::policy::Requester;
use crate::trust::Trust;

/// The conversation mode: idle, engaged by a face or a wake phrase, or in a turn (listening,
/// thinking, speaking).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum AudioMode {
    /// Nobody in view and no wake window open: only wake probes may listen.
    #[default]
    Idle,
    /// A face is in view or the wake window is open, and no turn is under way.
    Engaged,
    /// An utterance is being recorded (`ListeningStarted` until `ListeningFinished`).
    Listening,
    /// A transcript arrived and the agent is deciding, until speech starts, the agent fails or
    /// `thinking_timeout` passes.
    Thinking,
    /// TTS is playing a phrase, until it finishes, fails or is interrupted.
    Speaking,
}

/// Who was in view, as an utterance acts for them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct InView {
    /// The primary face's stable name, if it was the same all along.
    pub person: Option<String>,
    /// The lowest trust among the faces: any of them may be the one speaking.
    pub trust: Trust,
    /// The most faces in view at once.
    pub faces: usize,
    /// An OWNER was stably in view all along.
    pub owner_in_view: bool,
}

impl InView {
    /// One face was in view: whoever spoke is that face.
    pub fn alone(&self) -> bool {
        self.faces == 1
    }

    /// The OWNER was stably the only face in view: who may approve and change who the robot knows.
    pub fn owner_alone(&self) -> bool {
        self.trust == Trust::Owner && self.owner_in_view && self.alone()
    }

    /// Whom the policy gate judges.
    pub fn requester(&self) -> Requester {
        Requester { person: self.person.clone(), trust: self.trust, company: self.faces > 1 }
    }

    /// Both, one after the other: the least either allows.
    fn and_then(self, later: &InView) -> InView {
        InView {
            person: self.person.filter(|person| later.person.as_ref() == Some(person)),
            trust: self.trust.min(later.trust),
            faces: self.faces.max(later.faces),
            owner_in_view: self.owner_in_view && later.owner_in_view,
        }
    }
}

/// How far back who was in view is kept: longer than any recording (`vad.max_record_s`).
const IN_VIEW_KEPT: Duration = Duration::from_secs(60);
/// How many recent utterances keep who they were heard from (transcripts queue behind the LLM).
const HEARD_KEPT: usize = 16;

/// Time limits the reducer enforces.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StateLimits {
    /// THINKING without an answer for this long counts as over (the turn deadline has passed).
    pub thinking_timeout: Duration,
}

impl Default for StateLimits {
    fn default() -> StateLimits {
        StateLimits { thinking_timeout: Duration::from_secs(15) }
    }
}

/// A range reading and when it was published.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimedRange {
    /// The reading as the range finder published it.
    pub reading: RangeReading,
    /// When it was published, as time since the bus started.
    pub at: Duration,
}

/// What every actor agrees on: written only by `apply`, read by everyone through the bus's `watch`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RuntimeState {
    /// Sequence number of the last envelope applied.
    pub seq: u64,
    /// A face is in view, or held through vision's presence hold.
    pub face_present: bool,
    /// Stable name of the primary face.
    pub person: Option<String>,
    /// The primary face's trust; UNKNOWN with nobody in view, and always while vision is degraded.
    pub trust: Trust,
    /// An OWNER's face is in view now (primary or not).
    pub owner_in_view: bool,
    /// Faces in the newest recognised frame (0 during the presence hold).
    pub faces_in_view: usize,
    /// The lowest trust among those faces (UNKNOWN during the presence hold).
    pub lowest_trust: Trust,
    /// Who was in view since when, changes only, the newest last, for `IN_VIEW_KEPT` (a minute).
    pub in_view_since: VecDeque<(Duration, InView)>,
    /// Who each recent utterance was heard from, the newest last.
    pub heard: VecDeque<(TurnId, InView)>,
    /// When an OWNER's face was last in view.
    pub owner_seen_at: Option<Duration>,
    /// The last range reading; `None` before the first and after the range finder fails.
    pub range: Option<TimedRange>,
    /// The mode as the last event left it; [`RuntimeState::mode_at`] also applies expired windows.
    pub mode: AudioMode,
    /// When `mode` last changed.
    pub mode_since: Duration,
    /// TTS is playing a phrase (from `SpeechStarted` until it finishes, fails or is interrupted).
    pub tts_playing: bool,
    /// The `audio_io` child is recording (a normal listening window, not a wake probe).
    pub listening: bool,
    /// The agent reports the LLM at work (`LlmThinkingChanged`); [`RuntimeState::llm_busy`] adds the deadline.
    pub llm_thinking: bool,
    /// When `llm_thinking` last became true.
    pub llm_thinking_since: Duration,
    /// The wheels turn, as the motion actor last reported; false once that actor fails.
    pub moving: bool,
    /// When `moving` last changed: the motors' sound starts and ends then.
    pub moving_since: Duration,
    /// A buzzer pattern is playing; while it does, the mic is muted ([`RuntimeState::mic_muted`]).
    pub buzzer_active: bool,
    /// End of the wake window, if one was opened.
    pub wake_until: Option<Duration>,
    /// The newest conversation turn.
    pub turn: Option<TurnId>,
    /// The degraded modes in force (from `DegradedEntered` until `DegradedLeft`).
    pub degraded: BTreeSet<DegradedMode>,
    /// The body's health as last reported (healthy until the monitor says otherwise).
    pub health: crate::event::BodyHealth,
    /// Parts whose model file was missing at start-up.
    pub missing: BTreeSet<crate::event::Part>,
    /// The time limits the reducer enforces, set when the state is made.
    pub limits: StateLimits,
}

/// A wake event's `window_s` that is no valid duration (negative, not a number, too large) counts as this.
const MALFORMED_WAKE_WINDOW: Duration = Duration::from_secs(10);
/// The shortest wake window: a shorter `window_s`, zero included, is stretched to this.
const MIN_WAKE_WINDOW: Duration = Duration::from_millis(500);

impl RuntimeState {
    /// A state before any envelope (idle, nobody in view, no reading) that enforces `limits`.
    pub fn new(limits: StateLimits) -> RuntimeState {
        RuntimeState { limits, ..RuntimeState::default() }
    }

    /// What the mic captures now is not speech: the buzzer sounds beside it, loud and with no echo
    /// reference to cancel (the robot's voice has one, motor hum is left to the VAD). Recording
    /// goes on through a beep, with the beep heard as silence.
    pub fn mic_muted(&self) -> bool {
        self.buzzer_active
    }

    /// An OWNER is in view, or was within `window` (the owner-approval window).
    pub fn owner_seen_within(&self, now: Duration, window: Duration) -> bool {
        self.owner_in_view || self.owner_seen_at.is_some_and(|at| now.saturating_sub(at) <= window)
    }

    /// A wake phrase's window is still open at `now` (time since the bus started).
    pub fn wake_active(&self, now: Duration) -> bool {
        self.wake_until.is_some_and(|until| now < until)
    }

    /// The LLM is thinking and has not yet overrun the turn deadline.
    pub fn llm_busy(&self, now: Duration) -> bool {
        self.llm_thinking && now.saturating_sub(self.llm_thinking_since) < self.limits.thinking_timeout
    }

    /// The mode as it stands at `now`, with expired windows and timeouts taken into account.
    pub fn mode_at(&self, now: Duration) -> AudioMode {
        match self.mode {
            AudioMode::Engaged if !self.face_present && !self.wake_active(now) => AudioMode::Idle,
            AudioMode::Thinking if now.saturating_sub(self.mode_since) >= self.limits.thinking_timeout => {
                self.resting_mode(now)
            }
            mode => mode,
        }
    }

    /// Normal listening may run (asking changes nothing): someone may be talking to the
    /// robot — a face is in view, the wake window is open, or the wheels turn (whoever moved it
    /// may need to stop it, in view or not). Full duplex: whatever the robot is doing meanwhile.
    pub fn can_open_mic(&self, now: Duration) -> bool {
        self.face_present || self.wake_active(now) || self.moving
    }

    /// A short wake probe may run instead: normal listening may not. Whether probes run at all
    /// (`wake.enabled`) is the audio actor's to decide.
    pub fn can_probe_wake(&self, now: Duration) -> bool {
        !self.can_open_mic(now)
    }

    /// Applies one envelope. Never fails: a payload that makes no sense is ignored.
    pub fn apply(&mut self, envelope: &Envelope) {
        let now = envelope.since_start();
        self.seq = envelope.seq;
        match &envelope.event {
            Event::DistanceMeasured { reading } => {
                self.range = Some(TimedRange { reading: reading.clone(), at: now });
            }
            Event::IdentityObserved(_) => {
                if let Some(identity) = envelope.observed_identity() {
                    self.observe(identity, now);
                }
            }
            Event::HealthChanged(health) => self.health = health.clone(),
            Event::PartMissing { part, .. } => {
                self.missing.insert(*part);
            }
            Event::ListeningStarted => {
                self.listening = true;
                if matches!(self.mode, AudioMode::Idle | AudioMode::Engaged) {
                    self.set_mode(AudioMode::Listening, now);
                }
            }
            Event::ListeningFinished => self.end_listening(now),
            Event::UtteranceRecorded { duration_ms } => {
                self.turn = envelope.turn.or(self.turn);
                if let Some(turn) = envelope.turn {
                    let spoken = now.saturating_sub(Duration::from_millis(u64::from(*duration_ms)));
                    let heard_from = self.in_view_during(spoken);
                    if self.heard.len() == HEARD_KEPT {
                        self.heard.pop_front();
                    }
                    self.heard.push_back((turn, heard_from));
                }
            }
            Event::UtteranceTranscribed { .. } => {
                self.turn = envelope.turn.or(self.turn);
                self.set_mode(AudioMode::Thinking, now);
            }
            Event::LlmThinkingChanged { thinking } => {
                if *thinking && !self.llm_thinking {
                    self.llm_thinking_since = now;
                }
                self.llm_thinking = *thinking;
            }
            // Only the turn it is for: a failed older turn must not end the newer one's thinking.
            Event::AgentFailed { .. } => {
                if envelope.turn.is_none_or(|turn| Some(turn) == self.turn) {
                    self.end_thinking(now);
                }
            }
            Event::SpeechStarted(_) => {
                self.tts_playing = true;
                self.set_mode(AudioMode::Speaking, now);
            }
            Event::SpeechFinished(_) | Event::SpeechFailed { .. } | Event::SpeechInterrupted(_) => {
                self.end_speaking(now);
            }
            Event::WakePhraseDetected { window_s, .. } => {
                let window = Duration::try_from_secs_f64(*window_s).unwrap_or(MALFORMED_WAKE_WINDOW);
                self.wake_until = Some(now + window.max(MIN_WAKE_WINDOW));
                if self.mode == AudioMode::Idle {
                    self.set_mode(AudioMode::Engaged, now);
                }
            }
            Event::MotionChanged { moving } => self.set_moving(*moving, now),
            Event::BuzzerChanged { active } => self.buzzer_active = *active,
            Event::ActorFailed { child, .. } => self.child_failed(*child, now),
            Event::DegradedEntered { mode } => {
                self.degraded.insert(*mode);
                if *mode == DegradedMode::NoVision {
                    self.forget_identity(now);
                }
            }
            Event::DegradedLeft { mode } => {
                self.degraded.remove(mode);
            }
            Event::VisionFailed { .. }
            | Event::PeopleRequested(_)
            | Event::PeopleAnswered(_)
            | Event::WakeCandidateRecorded { .. }
            | Event::AudioFailed { .. }
            | Event::TranscriptionFailed { .. }
            | Event::OwnVoiceHeard { .. }
            | Event::TextTyped { .. }
            | Event::BargeIn
            | Event::ReplyDecided(_)
            | Event::Say(_)
            | Event::Stop { .. }
            | Event::Beep { .. }
            | Event::MotionRefused { .. }
            | Event::MotionPlanned { .. }
            | Event::MotionAccepted { .. }
            | Event::EmotionShown { .. }
            | Event::ScreenShown(_)
            | Event::ActorStarted { .. }
            | Event::ActorRestarted { .. }
            | Event::ShutdownStarted { .. } => {}
        }
    }

    fn observe(&mut self, identity: &Identity, now: Duration) {
        self.face_present = identity.face_present;
        if identity.face_present && !self.degraded.contains(&DegradedMode::NoVision) {
            self.person = identity.name.clone();
            self.trust = identity.trust;
            self.owner_in_view = identity.owner_in_view;
            self.faces_in_view = identity.faces.len();
            self.lowest_trust = identity.faces.iter().map(|face| face.trust).fold(identity.trust, Trust::min);
        } else {
            self.forget_identity(now);
        }
        self.remember_in_view(now);
        if self.owner_in_view {
            self.owner_seen_at = Some(now);
        }
        if identity.face_present {
            if self.mode == AudioMode::Idle {
                self.set_mode(AudioMode::Engaged, now);
            }
        } else if self.mode != AudioMode::Speaking {
            self.settle(now);
        }
    }

    fn set_moving(&mut self, moving: bool, now: Duration) {
        if moving != self.moving {
            self.moving = moving;
            self.moving_since = now;
        }
    }

    /// Clears what a failed child owned: its work has ended with it.
    fn child_failed(&mut self, child: Source, now: Duration) {
        for owned in Child::of(child).map_or(&[][..], |child| child.owns) {
            match owned {
                Owned::InView => {
                    self.face_present = false;
                    self.forget_identity(now);
                    if self.mode != AudioMode::Speaking {
                        self.settle(now);
                    }
                }
                Owned::Range => self.range = None,
                Owned::Listening => self.end_listening(now),
                Owned::Thinking => {
                    self.llm_thinking = false;
                    self.end_thinking(now);
                }
                Owned::Speaking => self.end_speaking(now),
                Owned::Moving => self.set_moving(false, now),
                Owned::Buzzing => self.buzzer_active = false,
            }
        }
    }

    fn forget_identity(&mut self, now: Duration) {
        self.person = None;
        self.trust = Trust::Unknown;
        self.lowest_trust = Trust::Unknown;
        self.owner_in_view = false;
        self.faces_in_view = 0;
        self.remember_in_view(now);
    }

    /// Who is in view now.
    pub fn in_view(&self) -> InView {
        InView {
            person: self.person.clone(),
            trust: self.lowest_trust,
            faces: self.faces_in_view,
            owner_in_view: self.owner_in_view,
        }
    }

    /// Who an utterance of `turn` acts for: who was in view while it was spoken, or, for one not
    /// recorded as an utterance (a wake phrase, one older than the kept ones), who is in view now.
    pub fn heard_from(&self, turn: Option<TurnId>) -> InView {
        turn.and_then(|turn| self.heard.iter().rev().find(|(heard, _)| *heard == turn))
            .map_or_else(|| self.in_view(), |(_, in_view)| in_view.clone())
    }

    /// Everyone in view at any moment from `since` until now, taken together.
    fn in_view_during(&self, since: Duration) -> InView {
        let first = self.in_view_since.iter().rposition(|(at, _)| *at <= since).unwrap_or(0);
        self.in_view_since
            .iter()
            .skip(first)
            .map(|(_, in_view)| in_view)
            .fold(self.in_view(), |all, in_view| in_view.clone().and_then(&all))
    }

    /// Keeps who is in view now, if that changed.
    fn remember_in_view(&mut self, now: Duration) {
        let in_view = self.in_view();
        if self.in_view_since.back().is_some_and(|(_, last)| *last == in_view) {
            return;
        }
        // The last change before the window still says who was in view at its start.
        while self.in_view_since.get(1).is_some_and(|(at, _)| now.saturating_sub(*at) > IN_VIEW_KEPT) {
            self.in_view_since.pop_front();
        }
        self.in_view_since.push_back((now, in_view));
    }

    fn end_thinking(&mut self, now: Duration) {
        self.llm_thinking = false;
        if self.mode == AudioMode::Thinking {
            self.settle(now);
        }
    }

    fn end_listening(&mut self, now: Duration) {
        self.listening = false;
        if self.mode == AudioMode::Listening {
            self.settle(now);
        }
    }

    fn end_speaking(&mut self, now: Duration) {
        self.tts_playing = false;
        if self.mode == AudioMode::Speaking {
            self.settle(now);
        }
    }

    /// Leaves a busy mode for the one the flags imply.
    fn settle(&mut self, now: Duration) {
        let mode = self.resting_mode(now);
        self.set_mode(mode, now);
    }

    fn resting_mode(&self, now: Duration) -> AudioMode {
        if self.llm_busy(now) {
            AudioMode::Thinking
        } else if self.listening {
            AudioMode::Listening
        } else if self.face_present || self.wake_active(now) {
            AudioMode::Engaged
        } else {
            AudioMode::Idle
        }
    }

    fn set_mode(&mut self, mode: AudioMode, now: Duration) {
        if self.mode != mode {
            self.mode = mode;
            self.mode_since = now;
        }
    }
}
