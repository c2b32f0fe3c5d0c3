//! `botronka replay FILE`: a recording fed back into the pure cores, and the first place where
//! they would now decide differently.
//!
//! ```text
//!  envelopes in seq order ──▶ RuntimeState::apply        (gapless seq, time never going back)
//!                        ├──▶ EmotionCore (as the display child runs it)  ──▶ compared with EmotionShown
//!                        ├──▶ AgentCore (every transcript; an LLM turn answered with the recorded decision)
//!                        │                                                ──▶ compared with ReplyDecided
//!                        └──▶ MotionCore (MotionPlanned, Stop, every state change and loop tick as a Tick)
//!                                                                         ──▶ compared with MotionChanged / MotionRefused
//! ```
//!
//! Time is the recording's own (`mono_us`), so the replay is the paused-time run of the cores:
//! nothing waits, nothing is driven (motion only ever reaches the pure core here). Real-time
//! recordings allow the actors' own reaction time: a replayed output may come up to
//! `SLACK` before or after the recorded one.

use std::fmt::Write as _;
use std::time::Duration;

use botronka_actuation::{Input, MotionCore, Output};
use botronka_bus::motion::MotionAction;
use botronka_bus::{Emotion, Envelope, Event, RefusalKind, Reply, Route, RuntimeState, Source, TurnId};
use botronka_cognition::Input as AgentInput;
use botronka_cognition::{AgentCore, Consultation, CoreSettings, Effect, Heard, Now, TOO_SLOW, clock_at};
use botronka_feedback::{EmotionCore, EmotionRules};
use botronka_hal::WheelCommand;

use crate::app::{agent_settings, initial_state, motion_settings};
use crate::settings::Settings;

/// How far apart a replayed and a recorded output may be and still be the same.
pub const SLACK: Duration = Duration::from_millis(150);

/// Where the cores would now decide differently.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    /// `seq` of the recorded envelope where the replay first disagrees (or the stream breaks).
    pub seq: u64,
    /// That envelope's time since the bus started (its `mono_us`).
    pub at: Duration,
    /// What differs, in words: the recorded and the replayed output, or what is wrong with the stream.
    pub what: String,
}

/// What was replayed, and the first divergence.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// Envelopes in the recording (the replay itself stops at a gap of over an hour).
    pub envelopes: usize,
    /// `EmotionShown` events recorded, compared in order with what the replayed emotion machine shows.
    pub emotions: usize,
    /// Agent replies compared.
    pub replies: usize,
    /// The motion child's own `MotionChanged` and `MotionRefused` events recorded, compared with the motion core's.
    pub motion_outputs: usize,
    /// The first divergence found (a broken stream, then replies, emotions, motion, in that order of checking);
    /// `None` when the replay agrees throughout.
    pub divergence: Option<Divergence>,
}

impl Report {
    /// The counts and the first divergence (or "no divergence"), as `botronka replay` prints them.
    pub fn render(&self) -> String {
        let mut text = format!(
            "replayed {} envelopes: {} emotions shown, {} agent replies, {} motion outputs compared\n",
            self.envelopes, self.emotions, self.replies, self.motion_outputs
        );
        match &self.divergence {
            None => text.push_str("no divergence\n"),
            Some(d) => {
                let _ = writeln!(text, "first divergence at {:.3} s (seq {}): {}", d.at.as_secs_f64(), d.seq, d.what);
            }
        }
        text
    }
}

/// A motion fact, recorded or replayed.
#[derive(Clone, Debug, PartialEq)]
enum MotionFact {
    Moving(bool),
    Refused(MotionAction, RefusalKind),
}

/// The longest gap between two envelopes a replay crosses.
const MAX_GAP: Duration = Duration::from_secs(3600);

/// Replays `recording` with `settings` (the configuration it was recorded with).
pub fn replay(settings: &Settings, recording: &[Envelope]) -> Report {
    let mut report = Report { envelopes: recording.len(), ..Report::default() };
    let mut state = initial_state(settings);
    let mut emotions = Emotions::new(EmotionRules::from_config(&settings.feedback.display));
    let motion = motion_settings(settings);
    let mut core = MotionCore::new(motion.rules);
    let mut moving = false;
    let mut replayed_motion: Vec<(Duration, MotionFact)> = Vec::new();
    let mut recorded_motion: Vec<(Duration, u64, MotionFact)> = Vec::new();
    let mut recorded_emotions: Vec<(Duration, u64, Emotion)> = Vec::new();
    let mut agent = Agent::new(settings);
    let mut last_tick = Duration::ZERO;
    let mut previous: Option<&Envelope> = None;
    let diverged = |report: &mut Report, envelope: &Envelope, what: String| {
        if report.divergence.is_none() {
            report.divergence = Some(Divergence { seq: envelope.seq, at: envelope.since_start(), what });
        }
    };
    for envelope in recording {
        let now = envelope.since_start();
        if let Some(before) = previous {
            if envelope.seq != before.seq + 1 {
                diverged(
                    &mut report,
                    envelope,
                    format!("seq jumps from {} to {}: envelopes are missing", before.seq, envelope.seq),
                );
            }
            if now < before.since_start() {
                diverged(&mut report, envelope, "time goes backwards".into());
            }
            // A robot records several events a second (a range reading every period): a gap of an
            // hour is a forged or broken stamp, and replaying the ticks across it would take for ever.
            let gap = now.saturating_sub(before.since_start());
            if gap > MAX_GAP {
                let what = format!(
                    "time jumps by {:.0} s: a recording has events every fraction of a second",
                    gap.as_secs_f64()
                );
                diverged(&mut report, envelope, what);
                break;
            }
        }
        previous = Some(envelope);

        // Motion: the lease ends and the loop ticks between envelopes, then this envelope's input.
        let mut step = |core: &mut MotionCore, at: Duration, input: Input, state: &RuntimeState| {
            core.set_power_low(state.health.under_voltage);
            // As the shell publishes them: refusals as they come, then whether the wheels turn.
            let mut wheels_turn = moving;
            for output in core.step(at, input, state.range.as_ref()) {
                match output {
                    Output::Wheels(command) => wheels_turn = command != WheelCommand::Stop,
                    Output::Refused { action, kind, .. } => {
                        replayed_motion.push((at, MotionFact::Refused(action, kind)))
                    }
                    Output::Steer(_) => {}
                }
            }
            if wheels_turn != moving {
                moving = wheels_turn;
                replayed_motion.push((at, MotionFact::Moving(moving)));
            }
        };
        while let Some(next) =
            [core.next_deadline(state.range.as_ref()), Some(last_tick + motion.loop_period)].into_iter().flatten().min()
        {
            if next > now {
                break;
            }
            step(&mut core, next, Input::Tick, &state);
            last_tick = next;
        }

        emotions.before(now);
        state.apply(envelope);
        let input = match &envelope.event {
            Event::MotionPlanned { plan, age_ms } => Input::Plan { plan: *plan, age: Duration::from_millis(*age_ms) },
            Event::Stop { reason } => Input::Stop(*reason),
            _ => Input::Tick,
        };
        step(&mut core, now, input, &state);

        match &envelope.event {
            Event::MotionChanged { moving } if envelope.source == Source::Motion => {
                recorded_motion.push((now, envelope.seq, MotionFact::Moving(*moving)));
            }
            // The policy gate refuses before actuation; only actuation's own refusals are its outputs.
            Event::MotionRefused { action, kind, .. } if envelope.source == Source::Motion => {
                recorded_motion.push((now, envelope.seq, MotionFact::Refused(*action, *kind)));
            }
            Event::EmotionShown { emotion } => recorded_emotions.push((now, envelope.seq, *emotion)),
            Event::UtteranceTranscribed { .. } | Event::TextTyped { .. } => agent.heard(envelope, &state),
            Event::ReplyDecided(reply) if envelope.source == Source::Agent => {
                agent.recorded(envelope, reply, &state);
            }
            Event::ActorStarted { child: Source::Agent } => agent.restart(),
            Event::ActorStarted { child: Source::Display } => emotions.start(now, &state),
            _ => {}
        }
        emotions.observe(envelope);
    }

    let by_seq = |seq: u64| recording.iter().find(|envelope| envelope.seq == seq);
    report.replies = agent.recorded.len();
    for (index, (seq, turn, reply)) in agent.recorded.iter().enumerate() {
        let replayed = agent.replayed.get(index);
        let same = |(made_in, made): &(Option<TurnId>, Reply)| {
            *made_in == *turn
                && made.route == reply.route
                && made.allowed == reply.allowed
                && made.decision.command == reply.decision.command
        };
        if !replayed.is_some_and(same) {
            let what = format!(
                "agent: {:?} was recorded {:?}, {}; the agent now decides {}",
                reply.user_text,
                reply.route,
                verdict(reply),
                replayed
                    .map_or_else(|| "nothing".to_owned(), |(_, made)| format!("{:?}, {}", made.route, verdict(made)))
            );
            if let Some(envelope) = by_seq(*seq) {
                diverged(&mut report, envelope, what);
            }
            break;
        }
    }
    report.emotions = recorded_emotions.len();
    report.motion_outputs = recorded_motion.len();
    for (index, (at, seq, emotion)) in recorded_emotions.iter().enumerate() {
        let replayed = emotions.shown.get(index);
        let same = replayed.is_some_and(|(when, shown)| shown == emotion && when.abs_diff(*at) <= SLACK);
        if !same {
            let what = match replayed {
                Some((when, shown)) => {
                    format!("emotion: recorded {emotion}, replayed {shown} at {:.3} s", when.as_secs_f64())
                }
                None => format!("emotion: recorded {emotion}, replayed nothing"),
            };
            if let Some(envelope) = by_seq(*seq) {
                diverged(&mut report, envelope, what);
            }
            break;
        }
    }
    for (index, (at, seq, fact)) in recorded_motion.iter().enumerate() {
        let replayed = replayed_motion.get(index);
        if !replayed.is_some_and(|(when, made)| made == fact && when.abs_diff(*at) <= SLACK) {
            let what = format!(
                "motion: recorded {fact:?}, replayed {:?}",
                replayed.map(|(when, made)| (when.as_secs_f64(), made))
            );
            if let Some(envelope) = by_seq(*seq) {
                diverged(&mut report, envelope, what);
            }
            break;
        }
    }
    report
}

fn verdict(reply: &Reply) -> String {
    let command = reply.decision.command.as_ref().map_or_else(|| "no command".to_owned(), |c| format!("{c:?}"));
    format!("{command} {}", if reply.allowed { "allowed" } else { "refused" })
}

/// The agent's core as the agent child runs it: every transcript stepped in, an LLM turn answered
/// with the decision the recording holds for it.
struct Agent {
    settings: CoreSettings,
    core: AgentCore,
    /// The turn waiting for the LLM's (recorded) answer.
    consulting: Option<Option<TurnId>>,
    /// The agent's replies as recorded (seq, turn, reply) and as replayed (turn, reply).
    recorded: Vec<(u64, Option<TurnId>, Reply)>,
    replayed: Vec<(Option<TurnId>, Reply)>,
}

impl Agent {
    fn new(settings: &Settings) -> Agent {
        // Every turn the fast path does not answer is consulted: the recording holds the answer.
        let settings = CoreSettings { llm: true, ..agent_settings(settings).core() };
        Agent {
            core: AgentCore::new(settings.clone()),
            settings,
            consulting: None,
            recorded: Vec::new(),
            replayed: Vec::new(),
        }
    }

    /// The agent child started again: it starts clean.
    fn restart(&mut self) {
        self.core = AgentCore::new(self.settings.clone());
        self.consulting = None;
    }

    fn heard(&mut self, envelope: &Envelope, state: &RuntimeState) {
        if let Some(heard) = Heard::from_envelope(envelope) {
            self.step(envelope, AgentInput::Heard(heard), state);
        }
    }

    fn recorded(&mut self, envelope: &Envelope, reply: &Reply, state: &RuntimeState) {
        self.recorded.push((envelope.seq, envelope.turn, reply.clone()));
        if self.consulting != Some(envelope.turn) {
            return;
        }
        let consultation = match reply.route {
            Route::Llm => Consultation::Answered(reply.decision.clone()),
            Route::Fallback if reply.decision.speak == TOO_SLOW => Consultation::Late,
            _ => Consultation::Failed("as recorded".into()),
        };
        self.consulting = None;
        self.step(envelope, AgentInput::Consulted { consultation, said: String::new() }, state);
    }

    fn step(&mut self, envelope: &Envelope, input: AgentInput, state: &RuntimeState) {
        // The clock rules' words are not compared; the time of day is the recording's all the same.
        let now = Now { since_start: envelope.since_start(), clock: clock_at(envelope.wall_ms) };
        for effect in self.core.step(now, input, state) {
            match effect {
                Effect::Publish { turn, event: Event::ReplyDecided(reply) } => self.replayed.push((turn, reply)),
                Effect::Consult { turn, .. } => self.consulting = Some(turn),
                _ => {}
            }
        }
    }
}

/// The emotion machine as the display child runs it: started with the display, an emotion
/// "shown" whenever the one it would show changes (after an event, or when a timer runs out).
struct Emotions {
    rules: EmotionRules,
    core: Option<EmotionCore>,
    current: Option<Emotion>,
    /// When the emotion was last worked out.
    evaluated: Duration,
    shown: Vec<(Duration, Emotion)>,
}

impl Emotions {
    fn new(rules: EmotionRules) -> Emotions {
        Emotions { rules, core: None, current: None, evaluated: Duration::ZERO, shown: Vec::new() }
    }

    fn start(&mut self, now: Duration, state: &RuntimeState) {
        let mut core = EmotionCore::new(self.rules, now);
        botronka_feedback::resync(&mut core, state, now);
        self.core = Some(core);
        self.current = None;
        self.show(now);
    }

    /// The timers that ran out before `now`, each a moment the display looks again.
    fn before(&mut self, now: Duration) {
        while let Some(at) = self.core.as_ref().and_then(|core| core.next_change(self.evaluated)) {
            if at >= now {
                break;
            }
            self.show(at);
        }
    }

    fn observe(&mut self, envelope: &Envelope) {
        let now = envelope.since_start();
        if let Some(core) = &mut self.core {
            core.observe(now, envelope.source, &envelope.event);
            self.show(now);
        }
    }

    fn show(&mut self, now: Duration) {
        let Some(core) = &self.core else { return };
        self.evaluated = now;
        let emotion = core.emotion(now);
        if self.current != Some(emotion) {
            self.current = Some(emotion);
            self.shown.push((now, emotion));
        }
    }
}
