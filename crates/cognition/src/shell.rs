//! The agent child: transcripts in, replies, beeps and authorised motion out.
//!
//! Each turn must be answered within `turn_deadline_s` of the end of speech (thesis FR-4): the LLM
//! gets what is left of that, less [`SPEAKING_RESERVE`] to start speaking; a late LLM reply is
//! dropped and the robot says it needs more time. `LlmThinkingChanged` brackets every LLM call.
//!
//! Voice stop: while a turn waits for the LLM, newer transcripts are read as they come. A stop is
//! carried out at once, from anyone, whatever their trust (the fast path answers it); any newer
//! transcript supersedes the turn in flight: its decision is recorded but neither spoken nor
//! carried out, and the newer ones are answered in order. So the robot never moves for an old
//! request after a person has said something since.
//!
//! A motion is spoken only once actuation has answered it: "Moving forward." after its
//! `MotionAccepted`, "I can't move forward: something is in the way." after its `MotionRefused`
//! (both in the plan's turn), "…: my motors are not answering." when neither comes within
//! [`MOTION_ANSWER_TIMEOUT`]. A stop is said at once: it is never refused.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::motion::MotionAction;
use botronka_bus::people::{PeopleChange, PeopleDesk};
use botronka_bus::policy::{AuthorizedMotion, Requester};
use botronka_bus::{
    ActorContext, BeepPattern, Bus, Delivery, Event, PeopleRequest, RefusalKind, Reply, Source, Speech, SpeechKind,
    Subscriber, TurnId,
};
use tokio::sync::mpsc::Sender;

use crate::admin::{AdminStep, Pending, Present, parse_admin, plan_admin, result_speech};
use crate::agent::{AgentRules, Ask, Outcome, administration, decide, decide_with, needs_llm};
use crate::fast::{ClockTime, is_stop};
use crate::gate::Action;
use crate::llm::Llm;

/// Time kept back from the LLM so the reply can start playing before the deadline.
pub const SPEAKING_RESERVE: Duration = Duration::from_secs(1);
/// Earlier turns remembered per known person.
const MEMORY: usize = 3;

/// The local time of day.
pub fn clock_now() -> ClockTime {
    use chrono::Timelike;
    let now = chrono::Local::now();
    ClockTime { hour: now.hour(), minute: now.minute() }
}

/// The agent child's settings.
#[derive(Clone)]
pub struct AgentSettings {
    pub rules: AgentRules,
    pub llm: Option<Arc<dyn Llm>>,
    pub turn_deadline: Duration,
    /// Spoken round-robin while the LLM thinks; empty for none.
    pub fillers: Vec<String>,
    pub people: PeopleRules,
}

/// The people-administration timings (`[cognition.agent]`).
#[derive(Clone, Debug, PartialEq)]
pub struct PeopleRules {
    pub owner_approval_window: Duration,
    pub approval_timeout: Duration,
    /// Perception's answer is awaited this long.
    pub answer_timeout: Duration,
    /// The countdown beeped while a face is sampled.
    pub countdown: BeepPattern,
}

impl std::fmt::Debug for AgentSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AgentSettings")
            .field("llm", &self.llm.is_some())
            .field("turn_deadline", &self.turn_deadline)
            .finish()
    }
}

/// Runs the agent until shutdown: every transcript gets a reply, in the turn it belongs to.
pub async fn run_agent(
    ctx: ActorContext,
    settings: AgentSettings,
    plans: Sender<AuthorizedMotion>,
    people: PeopleDesk,
) -> Result<(), std::convert::Infallible> {
    let mut events = ctx.bus.subscribe("agent");
    let mut memory: HashMap<String, VecDeque<(String, String)>> = HashMap::new();
    let mut next_filler = 0;
    let mut pending: Option<Pending> = None;
    // Transcripts heard while a turn waited for the LLM.
    let mut backlog: VecDeque<Heard> = VecDeque::new();
    loop {
        let heard = match backlog.pop_front() {
            Some(heard) => heard,
            None => match next_transcript(&ctx, &mut events).await {
                Some(heard) => heard,
                None => return Ok(()),
            },
        };
        if heard.stopped {
            continue;
        }
        let (text, turn) = (heard.text.as_str(), heard.turn);
        let deadline = heard.speech_ended + settings.turn_deadline;
        let budget = deadline.saturating_sub(ctx.bus.since_start()).saturating_sub(SPEAKING_RESERVE);
        let state = ctx.bus.snapshot();
        let now = ctx.bus.since_start();
        // Who was in view while it was spoken, not who is in view now that its transcript is here.
        let heard_from = state.heard_from(turn);
        let present = Present {
            person: heard_from.person.clone(),
            trust: heard_from.trust,
            owner_in_view: heard_from.owner_in_view,
            owner_alone: heard_from.owner_alone(),
            alone: heard_from.alone(),
            owner_recently_seen: state.owner_seen_within(now, settings.people.owner_approval_window),
        };
        let admin = parse_admin(text)
            .and_then(|intent| plan_admin(intent, &present, &mut pending, now, settings.people.approval_timeout));
        if let Some(step) = admin {
            administer(&ctx.bus, turn, text, step, &mut pending, &people, &settings.people);
            continue;
        }
        let requester = heard_from.requester();
        let clock = clock_now();
        let thinking = settings.llm.is_some() && needs_llm(text, settings.rules, clock);
        if thinking {
            if !settings.fillers.is_empty() {
                let filler = settings.fillers[next_filler % settings.fillers.len()].clone();
                next_filler += 1;
                ctx.bus.publish_in(Source::Agent, turn, Event::Say(Speech { text: filler, kind: SpeechKind::Filler }));
            }
            ctx.bus.publish_in(Source::Agent, turn, Event::LlmThinkingChanged { thinking: true });
        }
        let history = requester
            .person
            .as_ref()
            .and_then(|name| memory.get(name))
            .map(|turns| turns.iter().cloned().collect())
            .unwrap_or_default();
        let ask = Ask { utterance: text, requester: &requester, clock, turn };
        let (sentences, streamed) = tokio::sync::mpsc::unbounded_channel();
        let mut streamed = Streamed { sentences: streamed, said: String::new(), turn };
        let deciding = decide_with(ask, settings.rules, settings.llm.as_deref(), budget, history, &sentences);
        let waiting = backlog.len();
        let busy = Busy { events: &mut events, backlog: &mut backlog, streamed: &mut streamed };
        let Some(outcome) = meanwhile(&ctx, busy, &settings, &plans, deciding).await else {
            return Ok(());
        };
        streamed.drain(&ctx.bus);
        if thinking {
            ctx.bus.publish_in(Source::Agent, turn, Event::LlmThinkingChanged { thinking: false });
        }
        let superseded = backlog.len() > waiting;
        tracing::info!(utterance = %outcome.utterance, route = ?outcome.route, allowed = outcome.verdict.allowed(), superseded, "reply decided");
        decided(&ctx.bus, turn, &outcome);
        if superseded {
            tracing::info!(utterance = %outcome.utterance, "not carried out: the person said something newer meanwhile");
            continue;
        }
        let speech = outcome.verdict.speech(&outcome.decision);
        if let Some(name) = &requester.person {
            let turns = memory.entry(name.clone()).or_default();
            if turns.len() == MEMORY {
                turns.pop_front();
            }
            turns.push_back((outcome.utterance.clone(), speech.clone()));
        }
        carry_out(&ctx.bus, &plans, turn, outcome.verdict.action, streamed.rest(&speech)).await;
    }
}

/// A transcript for the agent.
#[derive(Clone, Debug)]
struct Heard {
    text: String,
    turn: Option<TurnId>,
    /// Bus time at the end of speech, which the turn's deadline counts from.
    speech_ended: Duration,
    /// A stop already carried out while another turn was decided.
    stopped: bool,
}

impl Heard {
    fn from_envelope(envelope: &botronka_bus::Envelope) -> Option<Heard> {
        let Event::UtteranceTranscribed { text, stt_ms } = &envelope.event else { return None };
        let speech_ended = envelope.since_start().saturating_sub(Duration::from_millis(u64::from(*stt_ms)));
        Some(Heard { text: text.clone(), turn: envelope.turn, speech_ended, stopped: false })
    }
}

/// The next transcript; `None` at shutdown.
async fn next_transcript(ctx: &ActorContext, events: &mut Subscriber) -> Option<Heard> {
    loop {
        let delivery = tokio::select! {
            () = ctx.shutdown.cancelled() => return None,
            delivery = events.recv() => delivery?,
        };
        match delivery {
            Delivery::Event(envelope) => {
                if let Some(heard) = Heard::from_envelope(&envelope) {
                    return Some(heard);
                }
            }
            Delivery::Resync { missed, .. } => tracing::warn!(missed, "the agent missed transcripts"),
        }
    }
}

/// A chat reply's whole sentences as the LLM streams them: each is said at once, and the rest of
/// the reply follows the decision.
struct Streamed {
    sentences: tokio::sync::mpsc::UnboundedReceiver<String>,
    /// What was said so far, exactly as it begins the decision's speech.
    said: String,
    turn: Option<TurnId>,
}

impl Streamed {
    fn say(&mut self, bus: &Bus, sentence: String) {
        say(bus, self.turn, sentence.trim().to_owned());
        self.said.push_str(&sentence);
    }

    /// Says the sentences that came just before the decision.
    fn drain(&mut self, bus: &Bus) {
        while let Ok(sentence) = self.sentences.try_recv() {
            self.say(bus, sentence);
        }
    }

    /// What is left to say of `speech`: all of it when nothing was streamed, or when the reply
    /// failed after its first sentences (they were said; the fallback follows them).
    fn rest(&self, speech: &str) -> String {
        match speech.strip_prefix(self.said.as_str()) {
            Some(rest) if !self.said.is_empty() => rest.trim().to_owned(),
            _ => speech.to_owned(),
        }
    }
}

/// What the agent minds while a turn is decided.
struct Busy<'a> {
    events: &'a mut Subscriber,
    /// Transcripts heard meanwhile.
    backlog: &'a mut VecDeque<Heard>,
    streamed: &'a mut Streamed,
}

/// Awaits a turn's decision while reading newer transcripts and saying streamed sentences: a stop
/// is carried out at once, the other transcripts wait in the backlog. `None` at shutdown.
async fn meanwhile(
    ctx: &ActorContext,
    busy: Busy<'_>,
    settings: &AgentSettings,
    plans: &Sender<AuthorizedMotion>,
    deciding: impl std::future::Future<Output = Outcome>,
) -> Option<Outcome> {
    let Busy { events, backlog, streamed } = busy;
    tokio::pin!(deciding);
    loop {
        tokio::select! {
            outcome = &mut deciding => return Some(outcome),
            Some(sentence) = streamed.sentences.recv() => streamed.say(&ctx.bus, sentence),
            heard = next_transcript(ctx, events) => {
                let mut heard = heard?;
                if is_stop(&heard.text, settings.rules.limits) {
                    stop_now(&ctx.bus, plans, &heard, settings.rules).await;
                    heard.stopped = true;
                }
                backlog.push_back(heard);
            }
        }
    }
}

/// A stop heard while another turn is decided: the fast path's answer, carried out now, for anyone.
/// It stays in the backlog (marked `stopped`), so the turn in flight counts as superseded.
async fn stop_now(bus: &Bus, plans: &Sender<AuthorizedMotion>, heard: &Heard, rules: AgentRules) {
    let requester = Requester::alone(None, botronka_bus::Trust::Unknown);
    let outcome = decide(&heard.text, &requester, rules, clock_now(), heard.turn);
    tracing::info!(utterance = %outcome.utterance, "stop heard while thinking: carried out at once");
    decided(bus, heard.turn, &outcome);
    let speech = outcome.verdict.speech(&outcome.decision);
    carry_out(bus, plans, heard.turn, outcome.verdict.action, speech).await;
}

/// Speaks a decided reply and hands its motion or beep on.
async fn carry_out(
    bus: &Bus,
    plans: &Sender<AuthorizedMotion>,
    turn: Option<TurnId>,
    action: Option<Action>,
    speech: String,
) {
    match action {
        Some(Action::Move(motion)) if motion.plan().action == MotionAction::Stop => {
            // A stop is never refused: said at once.
            say(bus, turn, speech);
            if plans.send(motion).await.is_err() {
                tracing::error!("the motion child is gone; the stop is dropped");
            }
        }
        Some(Action::Move(motion)) => {
            // Subscribed before the plan leaves, so actuation's answer cannot be missed.
            let answers = bus.subscribe("agent-motion");
            let action = motion.plan().action;
            let sent = plans.send(motion).await.is_ok();
            if !sent {
                tracing::error!("the motion child is gone; the plan is dropped");
            }
            let bus = bus.clone();
            tokio::spawn(async move {
                let answer = if sent { motion_answer(answers, turn).await } else { None };
                say(&bus, turn, motion_speech(action, speech, answer));
            });
        }
        Some(Action::Beep) => {
            say(bus, turn, speech);
            let pattern = BeepPattern::Countdown { steps: 1, interval_s: 0.05 };
            bus.publish_in(Source::Agent, turn, Event::Beep { pattern });
        }
        Some(Action::Speak) | None => say(bus, turn, speech),
    }
}

/// How long actuation may take to accept or refuse a plan before the robot says it cannot move.
pub const MOTION_ANSWER_TIMEOUT: Duration = Duration::from_secs(1);

/// What actuation made of the plan sent in `turn`: accepted, or refused with its kind and reason.
#[derive(Clone, Debug, PartialEq)]
enum MotionAnswer {
    Accepted,
    Refused { kind: RefusalKind, reason: String },
}

/// Waits for actuation's answer to the plan of `turn`; `None` when none comes in time.
async fn motion_answer(mut events: Subscriber, turn: Option<TurnId>) -> Option<MotionAnswer> {
    let wait = async {
        loop {
            let Delivery::Event(envelope) = events.recv().await? else { continue };
            if envelope.source != Source::Motion || envelope.turn != turn {
                continue;
            }
            match &envelope.event {
                Event::MotionAccepted { .. } => return Some(MotionAnswer::Accepted),
                Event::MotionRefused { kind, reason, .. } => {
                    return Some(MotionAnswer::Refused { kind: *kind, reason: reason.clone() });
                }
                _ => {}
            }
        }
    };
    tokio::time::timeout(MOTION_ANSWER_TIMEOUT, wait).await.ok().flatten()
}

/// What the robot says about a motion: the decided words once actuation carries it out, else why not.
fn motion_speech(action: MotionAction, decided: String, answer: Option<MotionAnswer>) -> String {
    let why = match answer {
        Some(MotionAnswer::Accepted) => return decided,
        Some(MotionAnswer::Refused { kind: RefusalKind::Obstacle, .. }) => "something is in the way".to_owned(),
        Some(MotionAnswer::Refused { reason, .. }) => reason,
        None => "my motors are not answering".to_owned(),
    };
    format!("I can't {}: {why}.", action.verb_phrase())
}

/// Publishes the decided reply (a record; what is spoken follows).
fn decided(bus: &Bus, turn: Option<TurnId>, outcome: &Outcome) {
    bus.publish_in(
        Source::Agent,
        turn,
        Event::ReplyDecided(Reply {
            user_text: outcome.utterance.clone(),
            route: outcome.route,
            decision: outcome.decision.clone(),
            allowed: outcome.verdict.allowed(),
            refusal: outcome.verdict.refusal.clone(),
        }),
    );
}

/// Says `text` in `turn` (nothing, when it is empty: a streamed reply may be said whole already).
fn say(bus: &Bus, turn: Option<TurnId>, text: String) {
    if !text.trim().is_empty() {
        bus.publish_in(Source::Agent, turn, Event::Say(Speech { text, kind: SpeechKind::Reply }));
    }
}

/// Speaks an administration step; a change is asked of perception in its own task, so the next
/// turn (a "stop" above all) is never held up by the wait, and its result is spoken in this turn.
fn administer(
    bus: &Bus,
    turn: Option<TurnId>,
    utterance: &str,
    step: AdminStep,
    pending: &mut Option<Pending>,
    people: &PeopleDesk,
    rules: &PeopleRules,
) {
    let (speech, change) = match step {
        AdminStep::Say(speech) => (Some(speech), None),
        AdminStep::Ask { question, pending: waiting } => {
            *pending = Some(waiting);
            (Some(question), None)
        }
        AdminStep::Change { first, change } => (first, Some(change)),
    };
    if let Some(speech) = speech {
        decided(bus, turn, &administration(utterance, &speech));
        say(bus, turn, speech);
    }
    let Some(change) = change else { return };
    if matches!(change, PeopleChange::Register { .. }) {
        bus.publish_in(Source::Agent, turn, Event::Beep { pattern: rules.countdown.clone() });
    }
    let (bus, people, answer_timeout) = (bus.clone(), people.clone(), rules.answer_timeout);
    tokio::spawn(async move {
        let announce = |request_id| {
            let request = PeopleRequest { request_id, change: change.clone() };
            bus.publish_in(Source::Agent, turn, Event::PeopleRequested(request));
        };
        let outcome = people.ask(change.clone(), answer_timeout, announce).await;
        say(&bus, turn, result_speech(&change, &outcome));
    });
}
