//! The one `Event` enum every actor speaks, and its typed payloads.
//!
//! Facts are past tense (`DistanceMeasured`), commands imperative (`Say`, `Stop`, `Beep`).
//! Each variant names the Python prototype's message it replaces, if any; see the table in the crate docs.
//! Frames and PCM never ride the bus: audio clips stay inside the audio crate, frames inside perception.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::command::Command;
use crate::motion::MotionAction;
use crate::people::{PeopleChange, PeopleOutcome};
use crate::trust::Trust;

/// Every message on the broadcast bus.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Event {
    // --- perception ---
    /// A front range reading (original `distance_cm`).
    DistanceMeasured {
        /// The range child's median-filtered reading, at most one per sensor period.
        reading: RangeReading,
    },
    /// Who is in view (original `vision_identity`).
    IdentityObserved(Identity),
    /// The camera or the face engine failed on this tick (original `vision_error`).
    VisionFailed {
        /// What failed, for the log: the camera's or face engine's error, or a people DB recovery report.
        error: String,
    },
    /// A request to change the people database (original `vision_register_request`, plus promote/demote/forget).
    PeopleRequested(PeopleRequest),
    /// The answer to a `PeopleRequested` (original `vision_register_result`).
    PeopleAnswered(PeopleAnswer),
    /// The body's health changed: power, throttling, temperature, disk, memory (new).
    HealthChanged(BodyHealth),
    /// A part cannot work: a file it needs is missing or unreadable (checked at start-up).
    PartMissing {
        /// The part left without its model until the robot is restarted with the file.
        part: Part,
        /// The file as configured: a name looked up in `paths.models_dir`, or an absolute path.
        file: String,
    },

    // --- audio ---
    /// The microphone opened for a normal recording (original `audio_listening_started`).
    ListeningStarted,
    /// The normal recording ended, with or without speech (original `audio_listening_finished`).
    ListeningFinished,
    /// A recording held speech; the clip goes to STT inside the audio crate (original `audio_utterance`).
    UtteranceRecorded {
        /// Length of the speech clip, ms; the state dates the start of speech by it, to know who was in view.
        duration_ms: u32,
    },
    /// A wake probe held speech (original `audio_wake_candidate`).
    WakeCandidateRecorded {
        /// Length of the probe's speech clip, ms.
        duration_ms: u32,
    },
    /// A wake phrase was heard; the mic may open without a face for `window_s` (original `audio_wake_detected`).
    WakePhraseDetected {
        /// The wake candidate's transcript, which holds a wake phrase.
        text: String,
        /// How long the mic may open without a face, seconds: `audio.wake.window_s` plus the STT time
        /// (at least 1 s); the state stretches a shorter or malformed window to a safe one.
        window_s: f64,
        /// How long whisper took to transcribe the candidate, ms.
        stt_ms: u32,
    },
    /// Recording failed (original `audio_error`).
    AudioFailed {
        /// The microphone error that ended the audio child's run; the supervisor restarts it.
        error: String,
    },
    /// Speech became text (original `stt_text`).
    UtteranceTranscribed {
        /// What the person said, with any of the robot's own words heard back taken out.
        text: String,
        /// How long whisper took on the clip, ms (0 when the simulator hands in a transcript).
        stt_ms: u32,
    },
    /// Speech could not become text (original `stt_error`).
    TranscriptionFailed {
        /// Whisper's error; the STT child then says, in the same turn, that it did not catch that.
        error: String,
    },
    /// A transcript held only the robot's own voice, heard back while it spoke: dropped.
    OwnVoiceHeard {
        /// The dropped transcript: every word of it was the robot's own, said at the time.
        text: String,
    },
    /// Typed at the console's Talk page, as `person` (`None`: a guest) with their `trust`. The
    /// agent answers it only from the console (see [`crate::Envelope::typed`]).
    TextTyped {
        /// The typed line, trimmed; the console has checked it is one non-empty line of bounded length.
        text: String,
        /// Who the operator typed as, spelled as in the people DB; `None` for a guest.
        person: Option<String>,
        /// That person's trust in the people DB (GUEST for a guest); the policy gate judges by it.
        trust: Trust,
    },

    // --- cognition ---
    /// The agent started or stopped waiting on the LLM (original `llm_thinking`).
    LlmThinkingChanged {
        /// `true` when a turn goes to the LLM; `false` once it answered, failed or missed the deadline.
        thinking: bool,
    },
    /// The agent decided a reply (original `agent_reply`).
    ReplyDecided(Reply),
    /// The agent failed on a turn (original `agent_error`).
    AgentFailed {
        /// What went wrong in the turn, for the log; the state leaves its thinking mode.
        error: String,
    },

    // --- speech ---
    /// Speak this (original `tts_request`).
    Say(Speech),
    /// Playback of a phrase began (original `tts_started`).
    SpeechStarted(Speech),
    /// Playback of a phrase ended (original `tts_finished`).
    SpeechFinished(Speech),
    /// Synthesis or playback failed (original `tts_error`).
    SpeechFailed {
        /// The phrase that was not spoken to its end; it is not tried again.
        speech: Speech,
        /// The synthesis or playback error, a timeout included.
        error: String,
    },
    /// Someone talked over the robot: speech its own voice does not explain (barge-in).
    BargeIn,
    /// Playback of a phrase was cut because someone talked over it; it is not said again.
    SpeechInterrupted(Speech),

    // --- motion and sound ---
    /// Stop the wheels now; anyone may ask (the stop half of the prototype's `motion_command`).
    /// Every other motion travels on actuation's authorised channel, never on this bus.
    Stop {
        /// Why the stop was asked, for the log and the record; actuation stops alike for every reason.
        reason: StopReason,
    },
    /// The wheels or the steering started or stopped moving (original `motion_state`).
    MotionChanged {
        /// `true` while the wheels drive or the steering moves; `false` once both are still.
        moving: bool,
    },
    /// A motion plan was refused or cut short: by the policy gate, the obstacle interlock, a stale or
    /// faulty range reading, or because it arrived too late.
    MotionRefused {
        /// The action of the plan that was refused or cut short.
        action: MotionAction,
        /// What refused it; the agent words an `Obstacle` refusal itself and speaks `reason` for the rest.
        kind: RefusalKind,
        /// Why, as the phrase the robot speaks after "I can't move forward:" ("my distance reading is too old").
        reason: String,
    },
    /// Actuation received an authorised plan, `age_ms` after the gate allowed it (a record for
    /// replay: plans travel only on actuation's private channel).
    MotionPlanned {
        /// The plan as the policy gate authorised it.
        plan: crate::motion::MotionPlan,
        /// Time from the gate's authorisation to actuation's receipt, ms; past `motion.command_ttl_s`
        /// the plan is refused as late.
        age_ms: u64,
    },
    /// Actuation accepted a plan and is carrying it out; published in the plan's turn, so the agent
    /// says "Moving forward." only once it is true (a refusal is a `MotionRefused` in that turn).
    MotionAccepted {
        /// The action of the plan actuation is now carrying out.
        action: MotionAction,
    },
    /// Play a buzzer pattern (original `buzzer_countdown`).
    Beep {
        /// The pattern the buzzer child is to play.
        pattern: BeepPattern,
    },
    /// The buzzer started or stopped sounding (original `buzzer_state`).
    BuzzerChanged {
        /// `true`: a pattern started (the mic takes what it hears meanwhile as silence); `false`: it ended.
        active: bool,
    },
    /// The display shows a new emotion.
    EmotionShown {
        /// The emotion now on the display; published only when it differs from the one before.
        emotion: Emotion,
    },
    /// The display shows a new screen: any change of emotion, subtitle or mic line.
    ScreenShown(Screen),

    // --- system ---
    /// A supervised child started (first start and every restart).
    ActorStarted {
        /// The child now running; the display counts an earlier failure of it as recovered.
        child: Source,
    },
    /// A supervised child returned an error or panicked.
    ActorFailed {
        /// The child that failed; the reducer clears the state it owned.
        child: Source,
        /// Its error, its panic's message, "returned before shutdown", or how long its heartbeat was silent.
        error: String,
        /// `true` for a panic (an injected crash included); `false` for an error, an early return or a hang.
        panicked: bool,
    },
    /// A failed child is started again after `after_ms` of backoff.
    ActorRestarted {
        /// The child started again (an `ActorStarted` follows).
        child: Source,
        /// How many times this child has been restarted since the process started, from 1.
        restart: u32,
        /// The backoff waited before this restart, ms; it grows with consecutive failures, up to a cap.
        after_ms: u64,
    },
    /// A non-critical child exceeded its restart intensity; the robot runs without it.
    DegradedEntered {
        /// The mode the robot now runs in, until its child has run stably for a restart window.
        mode: DegradedMode,
    },
    /// The child of a degraded mode has run stably again.
    DegradedLeft {
        /// The mode the robot no longer runs in.
        mode: DegradedMode,
    },
    /// The process is shutting down.
    ShutdownStarted {
        /// Why, for the log: "signal received", the scenario's end, or a critical child that kept failing.
        reason: String,
    },
}

/// `Event::type_name` and `Event::TYPE_NAMES` from one list (each `type` tag is serde's
/// snake_case name of its variant; a test holds every tag to the schema's).
macro_rules! event_type_names {
    ($($variant:ident => $name:literal,)+) => {
        impl Event {
            /// The serialised `type` tag, as used in recordings and scenario `expect` lines.
            pub fn type_name(&self) -> &'static str {
                match self {
                    $(Event::$variant { .. } => $name,)+
                }
            }

            /// Every `type` tag, for parsers that accept an event name.
            pub const TYPE_NAMES: &'static [&'static str] = &[$($name),+];

            /// The variant each tag of [`Event::TYPE_NAMES`] names, as written in the list.
            #[cfg(test)]
            const TYPE_VARIANTS: &'static [&'static str] = &[$(stringify!($variant)),+];
        }
    };
}

event_type_names! {
    DistanceMeasured => "distance_measured",
    IdentityObserved => "identity_observed",
    VisionFailed => "vision_failed",
    PeopleRequested => "people_requested",
    PeopleAnswered => "people_answered",
    HealthChanged => "health_changed",
    PartMissing => "part_missing",
    ListeningStarted => "listening_started",
    ListeningFinished => "listening_finished",
    UtteranceRecorded => "utterance_recorded",
    WakeCandidateRecorded => "wake_candidate_recorded",
    WakePhraseDetected => "wake_phrase_detected",
    AudioFailed => "audio_failed",
    UtteranceTranscribed => "utterance_transcribed",
    TranscriptionFailed => "transcription_failed",
    OwnVoiceHeard => "own_voice_heard",
    TextTyped => "text_typed",
    LlmThinkingChanged => "llm_thinking_changed",
    ReplyDecided => "reply_decided",
    AgentFailed => "agent_failed",
    Say => "say",
    SpeechStarted => "speech_started",
    SpeechFinished => "speech_finished",
    SpeechFailed => "speech_failed",
    BargeIn => "barge_in",
    SpeechInterrupted => "speech_interrupted",
    Stop => "stop",
    MotionChanged => "motion_changed",
    MotionRefused => "motion_refused",
    MotionPlanned => "motion_planned",
    MotionAccepted => "motion_accepted",
    Beep => "beep",
    BuzzerChanged => "buzzer_changed",
    EmotionShown => "emotion_shown",
    ScreenShown => "screen_shown",
    ActorStarted => "actor_started",
    ActorFailed => "actor_failed",
    ActorRestarted => "actor_restarted",
    DegradedEntered => "degraded_entered",
    DegradedLeft => "degraded_left",
    ShutdownStarted => "shutdown_started",
}

named_enum! {
    /// Who published an envelope: one of the supervised children ([`crate::CHILDREN`]), or the runtime around them.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
    pub enum Source {
        /// The camera and the face engine (perception); the only source whose `IdentityObserved` counts.
        Vision = "vision",
        /// The front HC-SR04 range finder (perception); critical: its failing stops the robot.
        Range = "range",
        /// The microphone (audio): recordings, wake probes, barge-in and greetings.
        AudioIo = "audio_io",
        /// Whisper (audio): transcripts, wake phrases, and the robot's own voice heard back.
        Stt = "stt",
        /// The agent (cognition): decides each turn by the fast path or the LLM, judged by the policy gate.
        Agent = "agent",
        /// The voice (audio): synthesis and playback of `Say`.
        Tts = "tts",
        /// Actuation: the wheels and the steering; critical: its failing stops the robot.
        Motion = "motion",
        /// The OLED display (feedback): `ScreenShown` and `EmotionShown`.
        Display = "display",
        /// The buzzer (feedback): plays `Beep` patterns and reports `BuzzerChanged`.
        Buzzer = "buzzer",
        /// llama-server, spawned and supervised (or an external service it only reports on).
        Llm = "llm",
        /// The health monitor: power, throttling, temperature, disk and memory.
        Health = "health",
        /// The runtime around the children: their starts, failures, restarts and degraded modes, missing
        /// parts and shutdown.
        Supervisor = "supervisor",
        /// The simulator's script: lines the robot is made to say, and transcripts in its text mode.
        Simulator = "simulator",
        /// The web console: the stop button, typed text and people administration (and simulated operator refusals).
        Console = "console",
        /// The live Foxglove view (optional: only when `[interop.foxglove] enabled`).
        Foxglove = "foxglove",
    }
}

named_enum! {
    /// The named ways the robot keeps working without one of its non-critical children.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
    pub enum DegradedMode {
        /// Vision is down: everyone is UNKNOWN, so motion is locked.
        NoVision = "no_vision",
        /// Microphone or STT is down: the robot cannot be spoken to.
        NoHearing = "no_hearing",
        /// TTS is down: replies are logged and shown, not spoken.
        NoVoice = "no_voice",
        /// The agent is down: nothing is decided, only stop requests act.
        NoAgent = "no_agent",
        /// The display is down: emotions are not shown.
        NoDisplay = "no_display",
        /// The buzzer is down: patterns are not played.
        NoBuzzer = "no_buzzer",
        /// llama-server is down: the fast path answers alone.
        NoLlm = "no_llm",
        /// The health monitor is down: power and temperature are not watched.
        NoHealth = "no_health",
        /// The live Foxglove view is down: nobody can watch it live.
        NoLiveView = "no_live_view",
        /// The web console is down: nobody can watch or stop the robot from a browser.
        NoConsole = "no_console",
    }
}

impl DegradedMode {
    /// A short line for the log and the console's live view: the mode and what the robot lacks in it.
    pub fn describe(self) -> &'static str {
        match self {
            DegradedMode::NoVision => "no vision: everyone is UNKNOWN, motion locked",
            DegradedMode::NoHearing => "no hearing: the robot cannot be spoken to",
            DegradedMode::NoVoice => "no voice: replies are not spoken",
            DegradedMode::NoAgent => "no agent: only stop requests act",
            DegradedMode::NoDisplay => "no display: emotions are not shown",
            DegradedMode::NoBuzzer => "no buzzer: patterns are not played",
            DegradedMode::NoLlm => "no LLM: the fast path answers alone",
            DegradedMode::NoHealth => "no health monitor: power and temperature are not watched",
            DegradedMode::NoLiveView => "no live view: Foxglove cannot connect",
            DegradedMode::NoConsole => "no console: the web console is not served",
        }
    }
}

/// One reading of the front range finder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum RangeReading {
    /// An echo came back from `cm` away.
    Measured {
        /// Distance to the nearest echo, cm; after the range child's filter, 0 up to the range limit.
        cm: f32,
    },
    /// An echo rose but came back later than the range limit: nothing within `max_cm`.
    BeyondRange {
        /// The range limit, cm (`perception.range.max_distance_cm`).
        max_cm: f32,
    },
    /// No usable echo: the sensor or its wiring is faulty.
    Fault {
        /// What is wrong, in words for the log ("no echo: check the sensor's wiring and power").
        reason: String,
    },
}

impl RangeReading {
    /// The distance in cm, counting "beyond range" as the range limit; `None` for a fault.
    pub fn cm(&self) -> Option<f32> {
        match self {
            RangeReading::Measured { cm } => Some(*cm),
            RangeReading::BeyondRange { max_cm } => Some(*max_cm),
            RangeReading::Fault { .. } => None,
        }
    }
}

/// Who vision sees now: every face in the frame, and the primary (largest) face's name and trust.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Identity {
    /// A face is in view (or held for the presence hold).
    pub face_present: bool,
    /// Every face in the frame, largest first.
    pub faces: Vec<Face>,
    /// The primary (largest) face's stable name; `None` while unknown or not yet stable.
    pub name: Option<String>,
    /// The primary face's trust; `Unknown` unless its name is stable.
    pub trust: Trust,
    /// The Python prototype's 0–100 confidence: the match quality mapped onto 60–100 and capped by
    /// trust (GUEST 80, FRIEND 90, OWNER 100); 0 for UNKNOWN.
    pub trust_score: u8,
    /// The primary face's match quality in the embedder's own measure.
    pub similarity: f32,
    /// The stability gate passed for the primary face.
    pub stable: bool,
    /// Seconds since the reported name was last seen stably.
    pub seconds_since_last_seen: Option<f64>,
    /// Seconds since any OWNER was last seen stably.
    pub seconds_since_owner_seen: Option<f64>,
    /// An OWNER's face (primary or not) passes the stability gate in this frame.
    pub owner_in_view: bool,
}

impl Identity {
    /// Nobody in view.
    pub fn nobody() -> Identity {
        Identity {
            face_present: false,
            faces: Vec::new(),
            name: None,
            trust: Trust::Unknown,
            trust_score: 0,
            similarity: 0.0,
            stable: false,
            seconds_since_last_seen: None,
            seconds_since_owner_seen: None,
            owner_in_view: false,
        }
    }

    /// The presence hold: a face was in view moments ago and none is in this frame.
    pub fn held(&self) -> bool {
        self.face_present && self.faces.is_empty()
    }
}

/// One detected face.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Face {
    /// `[x, y, w, h]` in frame pixels.
    pub bbox: [i32; 4],
    /// The people DB's closest match, when close enough, from this frame alone (no stability gate).
    pub name: Option<String>,
    /// That person's trust in the people DB; `Unknown` when the face matches nobody.
    pub trust: Trust,
    /// Distance to the best database match, in the embedder's measure.
    pub distance: Option<f32>,
}

/// A change asked of perception, as recorded on the bus (the job itself travels on the people desk).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PeopleRequest {
    /// Numbered by the people desk from 1, unique per run; the `PeopleAnswer` to it carries the same id.
    pub request_id: u64,
    /// What is to change in the people database.
    pub change: PeopleChange,
}

/// Perception's answer to a `PeopleRequest`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PeopleAnswer {
    /// The id of the `PeopleRequest` this answers.
    pub request_id: u64,
    /// Whether the change was made, with the person's trust now, or why not.
    pub outcome: PeopleOutcome,
}

/// How the agent reached a decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    /// A fast-path rule matched.
    Fast,
    /// The LLM decided.
    Llm,
    /// No rule matched and the LLM was unavailable or unusable.
    Fallback,
}

/// What the agent decided to say and do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DecisionKind {
    /// Conversation only: no command, the robot just speaks.
    Chat,
    /// A request for an action: the decision's `command` holds it, or is `None` when the LLM named none.
    Command,
}

/// The agent's decision, from the fast path or from the LLM's reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Decision {
    /// Chat or command, serialised as `type` as in the LLM's reply; a chat never carries a command.
    #[serde(rename = "type")]
    pub kind: DecisionKind,
    /// What the robot says once the decision is carried out; a refusal is spoken instead.
    pub speak: String,
    /// What to do, parsed once where the request entered; `None` for chat.
    pub command: Option<Command>,
    /// The trust the request needs; it can only raise the policy's own bar.
    pub requires_trust: Trust,
}

impl Decision {
    /// A reply that only speaks.
    pub fn chat(speak: impl Into<String>) -> Decision {
        Decision { kind: DecisionKind::Chat, speak: speak.into(), command: None, requires_trust: Trust::Unknown }
    }
}

/// The agent's reply to one turn (original `agent_reply`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Reply {
    /// The utterance this turn answers, trimmed (transcribed or typed).
    pub user_text: String,
    /// Which path decided it: a fast-path rule, the LLM, or the fallback.
    pub route: Route,
    /// What was decided, before the policy gate's verdict below.
    pub decision: Decision,
    /// The policy gate's verdict on the decision's command.
    pub allowed: bool,
    /// Why the policy refused, spoken to the user.
    pub refusal: Option<String>,
}

impl Reply {
    /// The motion the gate allowed, if the decision asked for one.
    pub fn allowed_motion(&self) -> Option<crate::motion::MotionPlan> {
        match self.decision.command {
            Some(Command::Move(plan)) if self.allowed => Some(plan),
            _ => None,
        }
    }

    /// The reply as `botronka chat --json` prints it and the console's Talk page shows it: the
    /// utterance, its route, the decision, the policy's verdict and the motion allowed.
    pub fn verdict_json(&self) -> serde_json::Value {
        serde_json::json!({
            "utterance": self.user_text,
            "route": self.route,
            "decision": self.decision,
            "policy": { "allowed": self.allowed, "reason": self.refusal },
            "motion": self.allowed_motion(),
        })
    }
}

/// A phrase to speak, being spoken or spoken.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Speech {
    /// The words, as handed to the synthesiser.
    pub text: String,
    /// Why it is spoken; the console's Talk page shows only the agent's `Reply` phrases.
    pub kind: SpeechKind,
}

/// Why a phrase is spoken: a label for logs, recordings and the console; TTS speaks every kind alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SpeechKind {
    /// The agent's answer to a turn.
    Reply,
    /// Speech while the LLM thinks.
    Filler,
    /// A greeting for someone who came into view.
    Greeting,
    /// A sentence about the robot itself: its start-up announcement, the parts it misses.
    Startup,
}

/// A part of the robot that needs a model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Part {
    /// The face detector or embedder: nobody is recognised, so the robot never moves.
    FaceModel,
    /// Whisper: the robot cannot hear.
    SpeechModel,
    /// Piper's voice: the robot speaks with espeak-ng instead.
    Voice,
    /// The LLM: only the fast path answers.
    LanguageModel,
}

impl Part {
    /// Every part, in declaration order (tests walk it to cover each one).
    pub const ALL: [Part; 4] = [Part::FaceModel, Part::SpeechModel, Part::Voice, Part::LanguageModel];

    /// The display's subtitle while the part is missing.
    pub fn subtitle(self) -> &'static str {
        match self {
            Part::FaceModel => "NO FACE MODEL",
            Part::SpeechModel => "NO WHISPER",
            Part::Voice => "NO VOICE",
            Part::LanguageModel => "NO LLM",
        }
    }

    /// What the robot says about it, once.
    pub fn spoken(self) -> &'static str {
        match self {
            Part::FaceModel => "My face model is missing, so I cannot recognise anyone.",
            Part::SpeechModel => "My speech recognition model is missing, so I cannot hear you.",
            Part::Voice => "My voice is missing, so I speak with my spare voice.",
            Part::LanguageModel => "My language model is missing, so I can only do simple things.",
        }
    }
}

named_enum! {
    /// Why motion was refused or cut short.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
    pub enum RefusalKind {
        /// The person asking may not do that (policy gate).
        Policy = "policy",
        /// Something is too close ahead.
        Obstacle = "obstacle",
        /// The range reading is missing, stale or faulty.
        Sensor = "sensor",
        /// The power supply is failing (under-voltage): the motors would brown the robot out.
        Power = "power",
        /// The plan arrived after its time to live.
        Late = "late",
    }
}

/// The body's health, as the health monitor last sampled it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BodyHealth {
    /// The firmware reports under-voltage now (`get_throttled` bit 0).
    pub under_voltage: bool,
    /// The ARM frequency is capped now (bit 1).
    pub frequency_capped: bool,
    /// The CPU is throttled now (bit 2).
    pub throttled: bool,
    /// The soft temperature limit is active now (bit 3).
    pub soft_temperature_limit: bool,
    /// Under-voltage happened since boot (bit 16).
    pub under_voltage_occurred: bool,
    /// CPU temperature, °C (`thermal_zone0` on the Pi); `None` where it cannot be read.
    pub cpu_temperature_c: Option<f32>,
    /// Free disk under `paths.data_dir`, MB of 2^20 bytes; `None` where it cannot be read.
    pub disk_free_mb: Option<u64>,
    /// `MemAvailable` of `/proc/meminfo`, MB of 2^20 bytes; `None` where it cannot be read.
    pub memory_available_mb: Option<u64>,
    /// Something is wrong enough to show: under-voltage, throttling, too hot, disk or memory low.
    pub warning: Option<String>,
}

/// What the OLED shows: the emotion, the subtitle line and the microphone line.
/// `botronka_feedback::render` draws it into the panel's frame, the same pixels wherever it is shown.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Screen {
    /// The face drawn: the most urgent emotion that holds.
    pub emotion: Emotion,
    /// The line under the face: health warning, missing parts, distance, who is in view and their trust;
    /// cut to the panel's width (21 characters) when drawn.
    pub subtitle: String,
    /// The audio mode is `Listening` now: drawn as "MIC: ON", else "MIC: OFF".
    pub mic_on: bool,
}

named_enum! {
    /// The face the OLED shows; `botronka_feedback` picks the most urgent one that holds.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
    pub enum Emotion {
        /// A known person came into view: shown for `greeting_show_s`.
        Greeting = "GREETING",
        /// Nothing else holds: the default.
        Happy = "HAPPY",
        /// A face is in view and its trust is UNKNOWN.
        Suspicious = "SUSPICIOUS",
        /// Nobody has been in view for `lonely_after_s` (counted from start-up or the last face).
        Lonely = "LONELY",
        /// Forward motion was refused for an obstacle or the sensor, or the distance stayed below
        /// `stuck_distance_cm` for `stuck_after_s`.
        Stuck = "STUCK",
        /// The most urgent: a part failed and has not recovered, the body warns, the range finder is
        /// faulty or a model file is missing.
        Angry = "ANGRY",
        /// Lonely, and nothing has happened for `sleepy_after_s` either.
        Sleepy = "SLEEPY",
    }
}

/// Why someone asked the wheels to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// A person said stop (or the console did).
    Command,
    /// An obstacle or a doubtful range reading.
    Obstacle,
    /// A critical child failed beyond its restart intensity.
    Escalation,
    /// The process is shutting down.
    Shutdown,
    /// Something the motion actor relies on is in doubt: a missed message or a stalled loop.
    Doubt,
}

/// The buzzer's patterns, each meaning one thing to the people around it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "pattern", rename_all = "snake_case")]
pub enum BeepPattern {
    /// On for `on_s`, then off.
    Chirp {
        /// How long the buzzer sounds, seconds (a value that is no valid duration plays 80 ms).
        on_s: f64,
    },
    /// Three short chirps.
    Stuck,
    /// Two long tones.
    Error,
    /// Six very short chirps: something is closer than the warning distance.
    TooClose,
    /// `steps` chirps `interval_s` apart (registration countdown; 1 step at 0.05 s acknowledges a wake phrase).
    Countdown {
        /// Number of 90 ms chirps (0 still plays one).
        steps: u32,
        /// Silence after each chirp, seconds (at least 0.05).
        interval_s: f64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_match_the_serialised_tag() {
        let samples = [
            Event::ListeningStarted,
            Event::Stop { reason: StopReason::Command },
            Event::ActorStarted { child: Source::Vision },
            Event::DistanceMeasured { reading: RangeReading::Measured { cm: 12.5 } },
            Event::IdentityObserved(Identity::nobody()),
            Event::MotionAccepted { action: MotionAction::Forward },
            Event::PartMissing { part: Part::Voice, file: "en_US-lessac-medium.onnx".into() },
        ];
        for event in samples {
            let json = serde_json::to_value(&event).expect("events serialise");
            assert_eq!(json["type"], event.type_name());
        }
    }

    #[test]
    fn the_type_names_are_every_variants_tag_in_declaration_order() {
        let schema = serde_json::to_value(schemars::schema_for!(Event)).expect("the schema serialises");
        let variants = schema["oneOf"].as_array().expect("an enum of variants");
        let tags: Vec<&str> = variants
            .iter()
            .map(|variant| crate::record::channels::variant_kind(variant).expect("each variant is tagged"))
            .collect();
        assert_eq!(tags, Event::TYPE_NAMES);
        let snake_case = |variant: &str| {
            variant.chars().enumerate().fold(String::new(), |mut name, (index, letter)| {
                if letter.is_ascii_uppercase() && index > 0 {
                    name.push('_');
                }
                name.push(letter.to_ascii_lowercase());
                name
            })
        };
        let named: Vec<String> = Event::TYPE_VARIANTS.iter().map(|variant| snake_case(variant)).collect();
        assert_eq!(named, Event::TYPE_NAMES, "each row names its own variant");
    }

    #[test]
    fn every_named_variant_is_written_as_its_serde_name_and_parses_back() {
        crate::names::assert_names_round_trip(&Source::ALL, |source| source.name(), Source::from_name);
        crate::names::assert_names_round_trip(&DegradedMode::ALL, |mode| mode.name(), DegradedMode::from_name);
        crate::names::assert_names_round_trip(&Emotion::ALL, |emotion| emotion.name(), Emotion::from_name);
        crate::names::assert_names_round_trip(&RefusalKind::ALL, |kind| kind.name(), RefusalKind::from_name);
    }

    #[test]
    fn every_missing_part_has_a_subtitle_that_fits_and_a_sentence() {
        for part in Part::ALL {
            assert!(part.subtitle().len() <= 16, "{part:?}");
            assert!(part.spoken().ends_with('.'), "{part:?}");
        }
    }
}
