//! The agent child: the async shell around [`AgentCore`]. It feeds the core each transcript as it
//! comes, and carries out what the core decides: publishes its events, calls the LLM (saying a
//! chat reply's whole sentences as they stream), hands motion to actuation, and asks the people
//! desk. While a turn waits for the LLM the shell keeps reading transcripts, so the core can carry
//! out a stop at once and supersede the turn in flight.
//!
//! Each turn must be answered within `turn_deadline_s` of the end of speech (thesis FR-4): a late
//! LLM reply is dropped and the robot says it needs more time. `LlmThinkingChanged` brackets every
//! LLM call.
//!
//! A motion is spoken only once actuation has answered it: "Moving forward." after its
//! `MotionAccepted`, "I can't move forward: something is in the way." after its `MotionRefused`
//! (both in the plan's turn), "…: my motors are not answering." when neither comes within
//! [`MOTION_ANSWER_TIMEOUT`]. A stop is said at once: it is never refused.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::motion::MotionAction;
use botronka_bus::people::PeopleDesk;
use botronka_bus::policy::AuthorizedMotion;
use botronka_bus::{
    ActorContext, Bus, Delivery, Event, PeopleRequest, RefusalKind, Source, Speech, SpeechKind, Subscriber, TurnId,
};
use tokio::sync::mpsc::{Sender, UnboundedReceiver};

use crate::admin::result_speech;
use crate::agent::AgentRules;
use crate::core::{AgentCore, Consultation, CoreSettings, Effect, Heard, Input, Now, PeopleRules};
use crate::fast::ClockTime;
use crate::llm::{Llm, LlmRequest};

/// The local time of day.
pub fn clock_now() -> ClockTime {
    local_clock(chrono::Local::now())
}

/// The local time of day at `wall_ms` milliseconds since the Unix epoch (a recording's stamp).
pub fn clock_at(wall_ms: u64) -> ClockTime {
    let at = i64::try_from(wall_ms).ok().and_then(chrono::DateTime::from_timestamp_millis).unwrap_or_default();
    local_clock(at.with_timezone(&chrono::Local))
}

fn local_clock(at: chrono::DateTime<chrono::Local>) -> ClockTime {
    use chrono::Timelike as _;
    ClockTime { hour: at.hour(), minute: at.minute() }
}

/// The agent child's settings.
#[derive(Clone)]
pub struct AgentSettings {
    /// The motion policy and grammar, for the fast path and the gate.
    pub rules: AgentRules,
    /// The LLM to consult; `None` when disabled or its client could not be built (the fast path answers).
    pub llm: Option<Arc<dyn Llm>>,
    /// Each turn is answered within this long of its end of speech.
    pub turn_deadline: Duration,
    /// Spoken round-robin while the LLM thinks; empty for none.
    pub fillers: Vec<String>,
    /// The people-administration timings, the wait for perception's answer, the countdown.
    pub people: PeopleRules,
}

impl AgentSettings {
    /// What the pure core needs of them.
    pub fn core(&self) -> CoreSettings {
        CoreSettings {
            rules: self.rules.clone(),
            people: self.people.clone(),
            fillers: self.fillers.clone(),
            llm: self.llm.is_some(),
            turn_deadline: self.turn_deadline,
        }
    }
}

impl std::fmt::Debug for AgentSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AgentSettings")
            .field("llm", &self.llm.is_some())
            .field("turn_deadline", &self.turn_deadline)
            .finish()
    }
}

/// Asks `llm` about `request` within `budget`; a chat reply's whole sentences go to `sentences`
/// as they come.
pub async fn consult(
    llm: &dyn Llm,
    request: &LlmRequest,
    budget: Duration,
    sentences: &crate::llm::Sentences,
    rules: &AgentRules,
) -> Consultation {
    match tokio::time::timeout(budget, llm.decide(request, sentences)).await {
        Ok(Ok(reply)) => Consultation::Answered(reply.decision(&rules.grammar)),
        Ok(Err(failure)) => Consultation::Failed(failure.to_string()),
        Err(_) => Consultation::Late,
    }
}

/// The LLM call in flight, and its sentences as they stream.
struct InFlight {
    answer: Pin<Box<dyn Future<Output = Consultation> + Send>>,
    sentences: UnboundedReceiver<String>,
    /// What was said of them so far, exactly as it begins the decision's speech.
    said: String,
    turn: Option<TurnId>,
}

impl InFlight {
    fn say(&mut self, bus: &Bus, sentence: String) {
        let text = sentence.trim().to_owned();
        if !text.is_empty() {
            bus.publish_in(Source::Agent, self.turn, Event::Say(Speech { text, kind: SpeechKind::Reply }));
        }
        self.said.push_str(&sentence);
    }
}

/// What woke the agent.
enum Woke {
    Shutdown,
    Heard(Heard),
    Sentence(String),
    Consulted(Consultation),
}

/// Runs the agent until shutdown: every transcript gets a reply, in the turn it belongs to.
pub async fn run_agent(
    ctx: ActorContext,
    settings: AgentSettings,
    plans: Sender<AuthorizedMotion>,
    people: PeopleDesk,
) -> Result<(), std::convert::Infallible> {
    let mut events = ctx.bus.subscribe("agent");
    let mut core = AgentCore::new(settings.core());
    let mut in_flight: Option<InFlight> = None;
    loop {
        let woke = tokio::select! {
            () = ctx.shutdown.cancelled() => Woke::Shutdown,
            Some(woke) = flight_news(in_flight.as_mut()) => woke,
            heard = next_transcript(&mut events) => heard.map_or(Woke::Shutdown, Woke::Heard),
        };
        let input = match woke {
            Woke::Shutdown => return Ok(()),
            Woke::Sentence(sentence) => {
                if let Some(flight) = &mut in_flight {
                    flight.say(&ctx.bus, sentence);
                }
                continue;
            }
            Woke::Heard(heard) => Input::Heard(heard),
            Woke::Consulted(consultation) => {
                let mut flight = in_flight.take().expect("guarded");
                // The sentences that came just before the decision.
                while let Ok(sentence) = flight.sentences.try_recv() {
                    flight.say(&ctx.bus, sentence);
                }
                Input::Consulted { consultation, said: flight.said }
            }
        };
        let now = Now { since_start: ctx.bus.since_start(), clock: clock_now() };
        for effect in core.step(now, input, &ctx.bus.snapshot()) {
            if let Some(flight) = apply(&ctx.bus, &settings, &plans, &people, effect).await {
                in_flight = Some(flight);
            }
        }
    }
}

/// The next streamed sentence, else the answer, of the call in flight; `None` when there is none.
async fn flight_news(in_flight: Option<&mut InFlight>) -> Option<Woke> {
    let flight = in_flight?;
    Some(tokio::select! {
        biased;
        Some(sentence) = flight.sentences.recv() => Woke::Sentence(sentence),
        consultation = flight.answer.as_mut() => Woke::Consulted(consultation),
    })
}

/// The next transcript; `None` when the bus is gone.
async fn next_transcript(events: &mut Subscriber) -> Option<Heard> {
    loop {
        match events.recv().await? {
            Delivery::Event(envelope) => {
                if let Some(heard) = Heard::from_envelope(&envelope) {
                    return Some(heard);
                }
            }
            Delivery::Resync { missed, .. } => tracing::warn!(missed, "the agent missed transcripts"),
        }
    }
}

/// Carries out one of the core's effects; a consultation comes back as the call in flight.
async fn apply(
    bus: &Bus,
    settings: &AgentSettings,
    plans: &Sender<AuthorizedMotion>,
    people: &PeopleDesk,
    effect: Effect,
) -> Option<InFlight> {
    match effect {
        Effect::Publish { turn, event } => {
            bus.publish_in(Source::Agent, turn, event);
        }
        Effect::Consult { turn, request, budget } => {
            let (llm, rules) = (settings.llm.clone(), settings.rules.clone());
            let (sentences, streamed) = tokio::sync::mpsc::unbounded_channel();
            let answer = Box::pin(async move {
                match llm {
                    Some(llm) => consult(&*llm, &request, budget, &sentences, &rules).await,
                    None => Consultation::Failed("no LLM is configured".into()),
                }
            });
            return Some(InFlight { answer, sentences: streamed, said: String::new(), turn });
        }
        Effect::Move { motion, announce: None, .. } => {
            if plans.send(motion).await.is_err() {
                tracing::error!("the motion child is gone; the stop is dropped");
            }
        }
        Effect::Move { turn, motion, announce: Some(speech) } => {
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
        Effect::ChangePeople { turn, change } => {
            // In its own task, so the next turn (a "stop" above all) is never held up by the wait.
            let (bus, people, answer_timeout) = (bus.clone(), people.clone(), settings.people.answer_timeout);
            tokio::spawn(async move {
                let announce = |request_id| {
                    let request = PeopleRequest { request_id, change: change.clone() };
                    bus.publish_in(Source::Agent, turn, Event::PeopleRequested(request));
                };
                let outcome = people.ask(change.clone(), answer_timeout, announce).await;
                say(&bus, turn, result_speech(&change, &outcome));
            });
        }
    }
    None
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

/// Says `text` in `turn`.
fn say(bus: &Bus, turn: Option<TurnId>, text: String) {
    if !text.trim().is_empty() {
        bus.publish_in(Source::Agent, turn, Event::Say(Speech { text, kind: SpeechKind::Reply }));
    }
}
