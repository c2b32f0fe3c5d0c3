//! The agent's pure core: what it hears in, the effects of each turn out. No I/O; time, the local
//! clock and the state store's snapshot are passed in. The agent child, `botronka chat` and
//! `botronka replay` all run their turns through it.
//!
//! ```text
//!                heard: administration, fast path, or no LLM ──▶ its effects, at once
//!   ┌────────┐ ──────────────────────────────────────────────┐
//!   │  Idle  │ ◀─────────────────────────────────────────────┘
//!   └────────┘ ── heard: needs the LLM ──▶ filler, THINKING on, Consult ──▶ ┌────────────┐
//!       ▲                                                                 │ Consulting │
//!       │                        heard "stop": carried out now, for anyone │  one turn  │
//!       │                        heard anything else: kept in the backlog  └────────────┘
//!       │                                                                        │ consulted
//!       └── backlog worked off in order ◀── THINKING off, decision recorded; carried out
//!           (a turn there may consult again)  unless the backlog grew meanwhile (superseded)
//! ```
//!
//! So the robot never moves for an old request after a person has said something since, and a
//! stop is never held up by a turn waiting for the LLM. Each known person's last [`MEMORY`]
//! exchanges go with their next LLM request; a turn's budget is what is left of its deadline
//! (counted from the end of speech) less [`SPEAKING_RESERVE`].

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use botronka_bus::motion::MotionAction;
use botronka_bus::people::PeopleChange;
use botronka_bus::policy::{AuthorizedMotion, Requester};
use botronka_bus::{
    BeepPattern, Decision, Envelope, Event, Reply, Route, RuntimeState, Speech, SpeechKind, Trust, TurnId,
};

use crate::admin::{AdminStep, Pending, Present, parse_admin, plan_admin};
use crate::agent::{AgentRules, FALLBACK, Outcome, TOO_SLOW, administration, decide, finish, needs_llm};
use crate::fast::{ClockTime, is_stop};
use crate::gate::Action;
use crate::llm::LlmRequest;

/// Time kept back from the LLM so the reply can start playing before the deadline.
pub const SPEAKING_RESERVE: Duration = Duration::from_secs(1);
/// Earlier exchanges remembered per known person.
pub const MEMORY: usize = 3;

/// The people-administration timings (`[cognition.agent]`).
#[derive(Clone, Debug, PartialEq)]
pub struct PeopleRules {
    /// A newcomer may introduce themself while an OWNER is in view or was seen within this long.
    pub owner_approval_window: Duration,
    /// The owner's "yes" to a pending registration counts for this long after the question.
    pub approval_timeout: Duration,
    /// Perception's answer is awaited this long.
    pub answer_timeout: Duration,
    /// The countdown beeped while a face is sampled.
    pub countdown: BeepPattern,
}

/// What the core needs to know of its settings.
#[derive(Clone, Debug, PartialEq)]
pub struct CoreSettings {
    /// The motion policy and grammar, for the fast path and the gate.
    pub rules: AgentRules,
    /// The people-administration timings and the registration countdown.
    pub people: PeopleRules,
    /// Spoken round-robin while the LLM thinks; empty for none.
    pub fillers: Vec<String>,
    /// An LLM is there to consult.
    pub llm: bool,
    /// Each turn is answered within this long of its end of speech.
    pub turn_deadline: Duration,
}

/// When a step happens: bus time, and the local time of day the clock rules answer with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Now {
    /// Monotonic time since the bus started; deadlines and approval windows count in it.
    pub since_start: Duration,
    /// The local time of day, which the time rule says.
    pub clock: ClockTime,
}

/// Something said to the robot.
#[derive(Clone, Debug, PartialEq)]
pub struct Heard {
    /// The transcript or the typed words, untrimmed.
    pub text: String,
    /// The turn it belongs to: its reply, speech and motion are published in it.
    pub turn: Option<TurnId>,
    /// Bus time at the end of speech, which the turn's deadline counts from.
    pub speech_ended: Duration,
    /// Typed by someone who says who they are (`botronka chat`, the console's Talk page): they
    /// alone are present. `None` for speech, whose speaker is who the state store saw while it
    /// was said.
    pub typed_by: Option<Requester>,
}

impl Heard {
    /// The transcript an envelope carries, or the console's typed words, if it does.
    pub fn from_envelope(envelope: &Envelope) -> Option<Heard> {
        if let Some((text, typed_by)) = envelope.typed() {
            let (turn, at) = (envelope.turn, envelope.since_start());
            return Some(Heard { text: text.to_owned(), turn, speech_ended: at, typed_by: Some(typed_by) });
        }
        let Event::UtteranceTranscribed { text, stt_ms } = &envelope.event else { return None };
        let speech_ended = envelope.since_start().saturating_sub(Duration::from_millis(u64::from(*stt_ms)));
        Some(Heard { text: text.clone(), turn: envelope.turn, speech_ended, typed_by: None })
    }
}

/// What the LLM made of the turn it was consulted on.
#[derive(Clone, Debug, PartialEq)]
pub enum Consultation {
    /// The LLM's decision, its command already typed; the gate has yet to judge it.
    Answered(Decision),
    /// No usable decision, and why.
    Failed(String),
    /// The turn's budget ran out first.
    Late,
}

/// What the core is told.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A transcript or typed words: a new turn, or the backlog's while another waits for the LLM.
    Heard(Heard),
    /// The consulted turn's answer, and the whole sentences of it already said as they streamed.
    Consulted {
        /// The LLM's decision, its failure, or its lateness.
        consultation: Consultation,
        /// What was said already, exactly as it begins the decision's speech; empty if nothing was.
        said: String,
    },
}

/// What the shell does for the core.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    /// Publish `event` as the agent in `turn`: `Say`, `ReplyDecided`, `Beep`, `LlmThinkingChanged`.
    Publish {
        /// The turn the event belongs to.
        turn: Option<TurnId>,
        /// The event, published with the agent as its source.
        event: Event,
    },
    /// Ask the LLM within `budget`; its answer comes back as [`Input::Consulted`].
    Consult {
        /// The turn consulted on; its streamed sentences are said in it.
        turn: Option<TurnId>,
        /// The utterance and the person's remembered exchanges.
        request: LlmRequest,
        /// What is left of the turn's deadline less [`SPEAKING_RESERVE`]; past it the answer is late.
        budget: Duration,
    },
    /// Hand the motion to actuation. `announce` is said once actuation accepts it (else why not);
    /// `None` for a stop, which is never refused and was said already.
    Move {
        /// The turn of the request; actuation's answer is matched to it.
        turn: Option<TurnId>,
        /// The plan the gate authorised, sent on actuation's channel.
        motion: AuthorizedMotion,
        /// Said once actuation accepts the plan; `None` for a stop.
        announce: Option<String>,
    },
    /// Ask perception for `change`; the result is said in `turn`.
    ChangePeople {
        /// The turn the result is said in.
        turn: Option<TurnId>,
        /// The registration, trust change or forget asked of perception on the people desk.
        change: PeopleChange,
    },
}

/// A transcript heard while a turn waited for the LLM.
#[derive(Clone, Debug)]
struct Backlogged {
    heard: Heard,
    /// A stop, carried out when it was heard.
    stopped: bool,
}

/// The turn waiting for the LLM.
#[derive(Clone, Debug)]
struct Consulting {
    heard: Heard,
    requester: Requester,
    /// The backlog's length when it started: anything heard after makes it superseded.
    waiting: usize,
}

/// The agent's state between turns.
#[derive(Debug)]
pub struct AgentCore {
    settings: CoreSettings,
    memory: HashMap<String, VecDeque<(String, String)>>,
    next_filler: usize,
    pending: Option<Pending>,
    consulting: Option<Consulting>,
    backlog: VecDeque<Backlogged>,
}

impl AgentCore {
    /// A core with no memory of anyone, nothing pending and no turn waiting for the LLM.
    pub fn new(settings: CoreSettings) -> AgentCore {
        AgentCore {
            settings,
            memory: HashMap::new(),
            next_filler: 0,
            pending: None,
            consulting: None,
            backlog: VecDeque::new(),
        }
    }

    /// Whether a turn waits for the LLM.
    pub fn consulting(&self) -> bool {
        self.consulting.is_some()
    }

    /// Takes one input; `state` is the state store's snapshot now.
    pub fn step(&mut self, now: Now, input: Input, state: &RuntimeState) -> Vec<Effect> {
        let mut effects = Vec::new();
        match input {
            Input::Heard(heard) if self.consulting.is_some() => {
                let stopped = is_stop(&heard.text, &self.settings.rules.grammar);
                if stopped {
                    self.stop_now(&heard, now.clock, &mut effects);
                }
                self.backlog.push_back(Backlogged { heard, stopped });
            }
            Input::Heard(heard) => self.answer(now, heard, state, &mut effects),
            Input::Consulted { consultation, said } => {
                let Some(consulting) = self.consulting.take() else {
                    tracing::warn!("an LLM answer with no turn waiting for it: dropped");
                    return effects;
                };
                self.conclude(consulting, consultation, &said, &mut effects);
                while self.consulting.is_none() {
                    let Some(Backlogged { heard, stopped }) = self.backlog.pop_front() else { break };
                    if !stopped {
                        self.answer(now, heard, state, &mut effects);
                    }
                }
            }
        }
        effects
    }

    /// Who said `heard`, for administration and for the gate.
    fn speaker(&self, heard: &Heard, now: Duration, state: &RuntimeState) -> (Present, Requester) {
        if let Some(typed_by) = &heard.typed_by {
            return (Present::only(typed_by), typed_by.clone());
        }
        // Who was in view while it was spoken, not who is in view now that its transcript is here.
        let heard_from = state.heard_from(heard.turn);
        let present = Present {
            person: heard_from.person.clone(),
            trust: heard_from.trust,
            owner_in_view: heard_from.owner_in_view,
            owner_alone: heard_from.owner_alone(),
            alone: heard_from.alone(),
            owner_recently_seen: state.owner_seen_within(now, self.settings.people.owner_approval_window),
        };
        (present, heard_from.requester())
    }

    /// A turn while no other waits for the LLM.
    fn answer(&mut self, now: Now, heard: Heard, state: &RuntimeState, effects: &mut Vec<Effect>) {
        let (present, requester) = self.speaker(&heard, now.since_start, state);
        let (text, turn) = (heard.text.as_str(), heard.turn);
        let people = &self.settings.people;
        let admin = parse_admin(text, &self.settings.rules.grammar).and_then(|intent| {
            plan_admin(intent, &present, &mut self.pending, now.since_start, people.approval_timeout)
        });
        if let Some(step) = admin {
            self.administer(turn, text, step, effects);
            return;
        }
        let rules = &self.settings.rules;
        if !(self.settings.llm && needs_llm(text, rules, now.clock)) {
            let outcome = decide(text, &requester, rules, now.clock, turn);
            self.carry_out(turn, &requester, &outcome, "", effects);
            return;
        }
        if !self.settings.fillers.is_empty() {
            let filler = self.settings.fillers[self.next_filler % self.settings.fillers.len()].clone();
            self.next_filler += 1;
            effects.push(publish(turn, Event::Say(Speech { text: filler, kind: SpeechKind::Filler })));
        }
        effects.push(publish(turn, Event::LlmThinkingChanged { thinking: true }));
        let history = requester
            .person
            .as_ref()
            .and_then(|name| self.memory.get(name))
            .map(|exchanges| exchanges.iter().cloned().collect())
            .unwrap_or_default();
        let deadline = heard.speech_ended + self.settings.turn_deadline;
        let budget = deadline.saturating_sub(now.since_start).saturating_sub(SPEAKING_RESERVE);
        let request = LlmRequest { utterance: text.trim().to_owned(), history };
        effects.push(Effect::Consult { turn, request, budget });
        self.consulting = Some(Consulting { heard, requester, waiting: self.backlog.len() });
    }

    /// The consulted turn's decision: recorded, and carried out unless it was superseded. A
    /// failed or late LLM is answered with a fallback, and then reported (`AgentFailed`: the
    /// console and the recording show it; the face does not).
    fn conclude(&mut self, consulting: Consulting, consultation: Consultation, said: &str, effects: &mut Vec<Effect>) {
        let Consulting { heard, requester, waiting } = consulting;
        let utterance = heard.text.trim();
        let (route, decision, failure) = match consultation {
            Consultation::Answered(decision) => (Route::Llm, decision, None),
            Consultation::Failed(failure) => {
                tracing::error!(%failure, utterance, "the LLM gave no usable decision");
                (Route::Fallback, Decision::chat(FALLBACK), Some(format!("the LLM gave no usable decision: {failure}")))
            }
            Consultation::Late => {
                tracing::error!(utterance, "the LLM missed the turn's deadline");
                (Route::Fallback, Decision::chat(TOO_SLOW), Some("the LLM missed the turn's deadline".to_owned()))
            }
        };
        let outcome = finish(utterance, route, decision, &requester, &self.settings.rules, heard.turn);
        effects.push(publish(heard.turn, Event::LlmThinkingChanged { thinking: false }));
        if self.backlog.len() > waiting {
            decided(heard.turn, &outcome, true, effects);
            tracing::info!(utterance, "not carried out: the person said something newer meanwhile");
        } else {
            self.carry_out(heard.turn, &requester, &outcome, said, effects);
        }
        if let Some(error) = failure {
            effects.push(publish(heard.turn, Event::AgentFailed { error }));
        }
    }

    /// A stop heard while another turn waits for the LLM: the fast path's answer, carried out now,
    /// for anyone.
    fn stop_now(&self, heard: &Heard, clock: ClockTime, effects: &mut Vec<Effect>) {
        let requester = Requester::alone(None, Trust::Unknown);
        let outcome = decide(&heard.text, &requester, &self.settings.rules, clock, heard.turn);
        tracing::info!(utterance = %outcome.utterance, "stop heard while thinking: carried out at once");
        decided(heard.turn, &outcome, false, effects);
        act(heard.turn, outcome.verdict.action.clone(), outcome.verdict.speech(&outcome.decision), effects);
    }

    /// Records a decided turn, remembers it for its person, and acts on it. `said` is what was
    /// already said of its speech as it streamed.
    fn carry_out(
        &mut self,
        turn: Option<TurnId>,
        requester: &Requester,
        outcome: &Outcome,
        said: &str,
        effects: &mut Vec<Effect>,
    ) {
        decided(turn, outcome, false, effects);
        let speech = outcome.verdict.speech(&outcome.decision);
        if let Some(name) = &requester.person {
            let exchanges = self.memory.entry(name.clone()).or_default();
            if exchanges.len() == MEMORY {
                exchanges.pop_front();
            }
            exchanges.push_back((outcome.utterance.clone(), speech.clone()));
        }
        act(turn, outcome.verdict.action.clone(), rest(said, &speech), effects);
    }

    /// Speaks an administration step; a change is asked of perception, and its result said then.
    fn administer(&mut self, turn: Option<TurnId>, utterance: &str, step: AdminStep, effects: &mut Vec<Effect>) {
        let (speech, change) = match step {
            AdminStep::Say(speech) => (Some(speech), None),
            AdminStep::Ask { question, pending } => {
                self.pending = Some(pending);
                (Some(question), None)
            }
            AdminStep::Change { first, change } => (first, Some(change)),
        };
        if let Some(speech) = speech {
            decided(turn, &administration(utterance, &speech), false, effects);
            say(turn, speech, effects);
        }
        let Some(change) = change else { return };
        if matches!(change, PeopleChange::Register { .. }) {
            effects.push(publish(turn, Event::Beep { pattern: self.settings.people.countdown.clone() }));
        }
        effects.push(Effect::ChangePeople { turn, change });
    }
}

fn publish(turn: Option<TurnId>, event: Event) -> Effect {
    Effect::Publish { turn, event }
}

/// Says `text` in `turn` (nothing, when it is empty: a streamed reply may be said whole already).
fn say(turn: Option<TurnId>, text: String, effects: &mut Vec<Effect>) {
    if !text.trim().is_empty() {
        effects.push(publish(turn, Event::Say(Speech { text, kind: SpeechKind::Reply })));
    }
}

/// What is left to say of `speech` after `said`: all of it when nothing was streamed, or when
/// the reply failed after its first sentences (they were said; the fallback follows them).
fn rest(said: &str, speech: &str) -> String {
    match speech.strip_prefix(said) {
        Some(rest) if !said.is_empty() => rest.trim().to_owned(),
        _ => speech.to_owned(),
    }
}

/// The decided reply, as a record (what is spoken follows).
fn decided(turn: Option<TurnId>, outcome: &Outcome, superseded: bool, effects: &mut Vec<Effect>) {
    tracing::info!(utterance = %outcome.utterance, route = ?outcome.route, allowed = outcome.verdict.allowed(), superseded, "reply decided");
    let reply = Reply {
        user_text: outcome.utterance.clone(),
        route: outcome.route,
        decision: outcome.decision.clone(),
        allowed: outcome.verdict.allowed(),
        refusal: outcome.verdict.refusal.clone(),
    };
    effects.push(publish(turn, Event::ReplyDecided(reply)));
}

/// The speech and the action of a decided reply. A stop is said at once; any other motion once
/// actuation answers it.
fn act(turn: Option<TurnId>, action: Option<Action>, speech: String, effects: &mut Vec<Effect>) {
    match action {
        Some(Action::Move(motion)) if motion.plan().action == MotionAction::Stop => {
            say(turn, speech, effects);
            effects.push(Effect::Move { turn, motion, announce: None });
        }
        Some(Action::Move(motion)) => effects.push(Effect::Move { turn, motion, announce: Some(speech) }),
        Some(Action::Beep) => {
            say(turn, speech, effects);
            let pattern = BeepPattern::Countdown { steps: 1, interval_s: 0.05 };
            effects.push(publish(turn, Event::Beep { pattern }));
        }
        Some(Action::Speak) | None => say(turn, speech, effects),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::motion::Grammar;
    use botronka_bus::policy::MotionPolicy;
    use botronka_bus::{Source, StateLimits};

    const NOON: ClockTime = ClockTime { hour: 12, minute: 0 };

    fn settings(llm: bool) -> CoreSettings {
        CoreSettings {
            rules: AgentRules { policy: MotionPolicy::default(), grammar: Grammar::default() },
            people: PeopleRules {
                owner_approval_window: Duration::from_secs(10),
                approval_timeout: Duration::from_secs(20),
                answer_timeout: Duration::from_secs(18),
                countdown: BeepPattern::Countdown { steps: 3, interval_s: 0.6 },
            },
            fillers: vec!["Let me think.".into(), "Hmm.".into()],
            llm,
            turn_deadline: Duration::from_secs(15),
        }
    }

    fn at(ms: u64) -> Now {
        Now { since_start: Duration::from_millis(ms), clock: NOON }
    }

    fn nobody() -> RuntimeState {
        RuntimeState::new(StateLimits::default())
    }

    /// `text` typed by `person` with `trust`, in turn `turn`, its speech ended at `ended_ms`.
    fn typed(text: &str, person: Option<&str>, trust: Trust, turn: u64, ended_ms: u64) -> Input {
        Input::Heard(Heard {
            text: text.into(),
            turn: Some(TurnId(turn)),
            speech_ended: Duration::from_millis(ended_ms),
            typed_by: Some(Requester::alone(person.map(str::to_owned), trust)),
        })
    }

    fn anna(text: &str, turn: u64, ended_ms: u64) -> Input {
        typed(text, Some("Anna"), Trust::Friend, turn, ended_ms)
    }

    fn answered(speak: &str) -> Input {
        Input::Consulted { consultation: Consultation::Answered(Decision::chat(speak)), said: String::new() }
    }

    /// The effects as short words: "say: …", "decided: …", "move: …", "consult: …", "thinking: …".
    fn words(effects: &[Effect]) -> Vec<String> {
        effects
            .iter()
            .map(|effect| match effect {
                Effect::Publish { event: Event::Say(speech), .. } => format!("say: {}", speech.text),
                Effect::Publish { event: Event::ReplyDecided(reply), .. } => {
                    format!("decided: {} ({:?}, allowed {})", reply.user_text, reply.route, reply.allowed)
                }
                Effect::Publish { event: Event::LlmThinkingChanged { thinking }, .. } => {
                    format!("thinking: {thinking}")
                }
                Effect::Publish { event: Event::Beep { .. }, .. } => "beep".into(),
                Effect::Publish { event, .. } => format!("publish: {}", event.type_name()),
                Effect::Consult { request, .. } => format!("consult: {}", request.utterance),
                Effect::Move { motion, announce, .. } => {
                    format!("move: {} then {announce:?}", motion.plan().action)
                }
                Effect::ChangePeople { change, .. } => format!("people: {change:?}"),
            })
            .collect()
    }

    #[test]
    fn a_fast_turn_is_decided_and_carried_out_at_once_in_its_own_turn() {
        let mut core = AgentCore::new(settings(true));
        let effects = core.step(at(1_000), anna("Move forward for two seconds.", 7, 400), &nobody());
        assert_eq!(
            words(&effects),
            [
                "decided: Move forward for two seconds. (Fast, allowed true)",
                "move: forward then Some(\"Moving forward.\")"
            ]
        );
        assert!(effects.iter().all(|effect| match effect {
            Effect::Publish { turn, .. } | Effect::Move { turn, .. } => *turn == Some(TurnId(7)),
            _ => false,
        }));
        assert!(!core.consulting());
    }

    #[test]
    fn a_turn_for_the_llm_gets_a_filler_thinking_and_what_is_left_of_its_deadline() {
        let mut core = AgentCore::new(settings(true));
        // Spoken until 1.0 s, transcribed at 1.6 s: 15 s from the end of speech, less the reserve.
        let effects = core.step(at(1_600), anna("tell me a joke", 1, 1_000), &nobody());
        assert_eq!(words(&effects), ["say: Let me think.", "thinking: true", "consult: tell me a joke"]);
        let Some(Effect::Consult { budget, .. }) = effects.last() else { unreachable!() };
        assert_eq!(*budget, Duration::from_millis(16_000 - 1_600) - SPEAKING_RESERVE);
        assert!(core.consulting());
        let effects = core.step(at(3_000), answered("A ladybug walks into a bar."), &nobody());
        assert_eq!(
            words(&effects),
            ["thinking: false", "decided: tell me a joke (Llm, allowed true)", "say: A ladybug walks into a bar."]
        );
        // The next LLM turn gets the next filler; one heard long after its end of speech has no time left.
        let effects = core.step(at(40_000), anna("and another", 2, 20_000), &nobody());
        assert_eq!(words(&effects)[0], "say: Hmm.");
        assert!(matches!(effects.last(), Some(Effect::Consult { budget: Duration::ZERO, .. })));
    }

    #[test]
    fn without_an_llm_an_unknown_request_gets_the_fallback() {
        let mut core = AgentCore::new(settings(false));
        let effects = core.step(at(0), anna("tell me a joke", 1, 0), &nobody());
        assert_eq!(
            words(&effects),
            ["decided: tell me a joke (Fallback, allowed true)".to_owned(), format!("say: {FALLBACK}")]
        );
    }

    /// A stop is carried out while the LLM thinks, and the turn it interrupted is recorded but
    /// neither said nor acted on.
    #[test]
    fn a_stop_while_the_llm_thinks_is_carried_out_at_once_and_supersedes_the_turn() {
        let mut core = AgentCore::new(settings(true));
        core.step(at(1_000), anna("tell me a joke", 1, 500), &nobody());
        // From a stranger: a stop is anyone's.
        let effects = core.step(at(1_500), typed("stop", None, Trust::Unknown, 2, 1_200), &nobody());
        assert_eq!(
            words(&effects),
            ["decided: stop (Fast, allowed true)", "say: Stopping now.", "move: stop then None"]
        );
        let effects = core.step(at(4_000), answered("A ladybug walks into a bar."), &nobody());
        assert_eq!(words(&effects), ["thinking: false", "decided: tell me a joke (Llm, allowed true)"]);
        assert!(!core.consulting());
    }

    #[test]
    fn what_was_said_while_the_llm_thought_is_answered_in_order_after_it() {
        let mut core = AgentCore::new(settings(true));
        core.step(at(1_000), anna("tell me a joke", 1, 500), &nobody());
        assert!(core.step(at(1_500), anna("move forward", 2, 1_200), &nobody()).is_empty());
        assert!(core.step(at(1_700), anna("tell me about the moon", 3, 1_600), &nobody()).is_empty());
        let effects = core.step(at(4_000), answered("A ladybug walks into a bar."), &nobody());
        assert_eq!(
            words(&effects),
            [
                "thinking: false",
                "decided: tell me a joke (Llm, allowed true)",
                "decided: move forward (Fast, allowed true)",
                "move: forward then Some(\"Moving forward.\")",
                "say: Hmm.",
                "thinking: true",
                "consult: tell me about the moon",
            ]
        );
        // The moon turn is the one waiting now, and it is not superseded by what came before it.
        let effects = core.step(at(6_000), answered("The moon is far."), &nobody());
        assert_eq!(
            words(&effects),
            ["thinking: false", "decided: tell me about the moon (Llm, allowed true)", "say: The moon is far."]
        );
    }

    #[test]
    fn a_late_or_failed_llm_is_answered_aloud_and_what_streamed_is_not_said_twice() {
        let mut core = AgentCore::new(settings(true));
        for (consultation, said) in [
            (Consultation::Late, format!("say: {TOO_SLOW}")),
            (Consultation::Failed("no JSON".into()), format!("say: {FALLBACK}")),
        ] {
            core.step(at(0), anna("tell me a joke", 1, 0), &nobody());
            let effects = core.step(at(14_000), Input::Consulted { consultation, said: String::new() }, &nobody());
            assert_eq!(words(&effects)[2], said);
            assert_eq!(words(&effects).last().map(String::as_str), Some("publish: agent_failed"), "and reported");
        }
        core.step(at(0), anna("tell me a joke", 1, 0), &nobody());
        let consultation = Consultation::Answered(Decision::chat("Why not? It walks. Into a bar."));
        let effects =
            core.step(at(2_000), Input::Consulted { consultation, said: "Why not? It walks. ".into() }, &nobody());
        assert_eq!(words(&effects)[2], "say: Into a bar.");
        assert!(!words(&effects).contains(&"publish: agent_failed".to_owned()), "an answer is no failure");
    }

    #[test]
    fn each_person_s_last_three_exchanges_go_with_their_next_llm_request() {
        let mut core = AgentCore::new(settings(true));
        for (turn, text) in ["hello", "who are you", "what time is it", "thank you"].into_iter().enumerate() {
            core.step(at(0), anna(text, turn as u64, 0), &nobody());
        }
        let effects = core.step(at(0), anna("tell me a joke", 9, 0), &nobody());
        let Some(Effect::Consult { request, .. }) = effects.last() else { unreachable!() };
        let asked: Vec<&str> = request.history.iter().map(|(user, _)| user.as_str()).collect();
        assert_eq!(asked, ["who are you", "what time is it", "thank you"]);
        core.step(at(1_000), answered("A joke."), &nobody());
        // Someone else, and a stranger, start with nothing.
        for who in [Some("Ben"), None] {
            let effects = core.step(at(2_000), typed("tell me a joke", who, Trust::Friend, 10, 2_000), &nobody());
            let Some(Effect::Consult { request, .. }) = effects.last() else { unreachable!() };
            assert!(request.history.is_empty(), "{who:?}");
            core.step(at(3_000), answered("A joke."), &nobody());
        }
    }

    #[test]
    fn speech_acts_for_who_was_in_view_while_it_was_said() {
        let mut state = nobody();
        let stranger = botronka_bus::Identity { face_present: true, ..botronka_bus::Identity::nobody() };
        let seen = Envelope {
            schema: botronka_bus::SCHEMA_VERSION,
            seq: 1,
            mono_us: 0,
            wall_ms: 0,
            source: Source::Vision,
            turn: None,
            event: Event::IdentityObserved(stranger),
        };
        state.apply(&seen);
        let mut core = AgentCore::new(settings(false));
        let heard =
            Heard { text: "move forward".into(), turn: Some(TurnId(1)), speech_ended: Duration::ZERO, typed_by: None };
        let effects = core.step(at(100), Input::Heard(heard), &state);
        assert_eq!(
            words(&effects),
            [
                "decided: move forward (Fast, allowed false)",
                "say: I cannot do that right now: only a friend or the owner may ask me to move forward, and I do not know you."
            ]
        );
    }

    #[test]
    fn the_owner_administers_and_a_registration_beeps_its_countdown_first() {
        let mut core = AgentCore::new(settings(true));
        let owner = |text: &str| typed(text, Some("Yassine"), Trust::Owner, 1, 0);
        let effects = core.step(at(0), owner("make anna a friend"), &nobody());
        assert_eq!(words(&effects), ["people: SetTrust { name: PersonName(\"Anna\"), trust: Friend }"]);
        let effects = core.step(at(0), owner("register Bob as a guest"), &nobody());
        assert_eq!(
            words(&effects)[..3],
            ["decided: register Bob as a guest (Fast, allowed true)", "say: Bob, please look at me.", "beep"]
        );
        // A guest may not.
        let effects = core.step(at(0), typed("make anna an owner", Some("Ben"), Trust::Guest, 2, 0), &nobody());
        assert_eq!(words(&effects)[1], "say: Only my owner can change who I know.");
    }

    #[test]
    fn an_answer_with_no_turn_waiting_does_nothing() {
        let mut core = AgentCore::new(settings(true));
        assert!(core.step(at(0), answered("Hello."), &nobody()).is_empty());
    }
}
