//! The Turns page's figures: each conversation turn as a latency waterfall from bus timestamps,
//! and the median and 95th percentile of each stage over the last [`KEPT`] turns.
//!
//! A turn starts at the end of speech (the transcript's stamp less its `stt_ms`; a typed turn at
//! its typing) and is followed by its envelopes, each stage at its first:
//!
//! | stage | the envelope |
//! |---|---|
//! | transcript | `UtteranceTranscribed` (a typed turn: `TextTyped`) |
//! | decision | the agent's `ReplyDecided` |
//! | policy | actuation's `MotionAccepted` or `MotionRefused` for a motion; the decision itself when the gate refused it; none for speech |
//! | first audio | the turn's first `SpeechStarted` (a filler counts: it is what the person hears) |
//! | motion | the wheels turning (`MotionChanged`) after actuation accepted the turn's plan |

use std::collections::VecDeque;
use std::time::Duration;

use botronka_bus::{Command, Envelope, Event, Route, Source, TurnId};
use serde::Serialize;

/// Turns kept for the figures.
pub const KEPT: usize = 100;

/// The stages after the end of speech, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The words are known: `UtteranceTranscribed`, or `TextTyped` for a typed turn.
    Transcript,
    /// The agent's `ReplyDecided`.
    Decision,
    /// Actuation's `MotionAccepted` or `MotionRefused`, or the decision itself when the gate refused the motion.
    Policy,
    /// The turn's first `SpeechStarted`, a filler included.
    FirstAudio,
    /// The wheels start turning (`MotionChanged`) after actuation accepted the turn's plan.
    Motion,
}

impl Stage {
    /// Every stage in order; the index of a stage here is its slot in [`Turn::stages`].
    pub const ALL: [Stage; 5] = [Stage::Transcript, Stage::Decision, Stage::Policy, Stage::FirstAudio, Stage::Motion];

    /// The stage's name as the Turns page shows it.
    pub fn label(self) -> &'static str {
        match self {
            Stage::Transcript => "transcript",
            Stage::Decision => "decision",
            Stage::Policy => "policy",
            Stage::FirstAudio => "first audio",
            Stage::Motion => "motion",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// One turn's waterfall.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Turn {
    /// The conversation turn these envelopes belong to.
    pub turn: TurnId,
    /// What was heard (the transcript) or typed.
    pub utterance: String,
    /// Typed at the console, not spoken.
    pub typed: bool,
    /// Bus time at the end of speech.
    pub speech_ended: Duration,
    /// Each stage's time after the end of speech, in [`Stage::ALL`] order.
    pub stages: [Option<Duration>; 5],
    /// How the agent decided, from its `ReplyDecided`; `None` until it has.
    pub route: Option<Route>,
    /// The policy gate's verdict on the decision's command, from `ReplyDecided`; `None` until decided.
    pub allowed: Option<bool>,
}

impl Turn {
    /// When the turn reached `stage`, after the end of speech; `None` if it has not (yet).
    pub fn stage(&self, stage: Stage) -> Option<Duration> {
        self.stages[stage.index()]
    }

    fn reached(&mut self, stage: Stage, at: Duration) {
        let slot = &mut self.stages[stage.index()];
        if slot.is_none() {
            *slot = Some(at.saturating_sub(self.speech_ended));
        }
    }
}

/// A stage's median and 95th percentile, over the turns that reached it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// The stage these figures are for.
    pub stage: Stage,
    /// How many of the kept turns reached the stage: the sample size.
    pub turns: usize,
    /// Median time from the end of speech to the stage (nearest rank); `None` when no turn reached it.
    pub p50: Option<Duration>,
    /// 95th percentile of that time (nearest rank); `None` when no turn reached it.
    pub p95: Option<Duration>,
}

/// The last [`KEPT`] turns, newest last.
#[derive(Debug, Default)]
pub struct Turns {
    kept: VecDeque<Turn>,
    /// The turn whose plan actuation accepted, until its wheels turn.
    accepted: Option<TurnId>,
}

impl Turns {
    /// Takes in one bus envelope: a transcript or typed line starts a turn, later envelopes of it mark stages.
    pub fn observe(&mut self, envelope: &Envelope) {
        let now = envelope.since_start();
        let Some(id) = envelope.turn else {
            if let Event::MotionChanged { moving: true } = envelope.event
                && envelope.source == Source::Motion
                && let Some(id) = self.accepted.take()
                && let Some(turn) = self.find(id)
            {
                turn.reached(Stage::Motion, now);
            }
            return;
        };
        match &envelope.event {
            Event::UtteranceTranscribed { text, stt_ms } => {
                let speech_ended = now.saturating_sub(Duration::from_millis(u64::from(*stt_ms)));
                self.start(id, text, false, speech_ended).reached(Stage::Transcript, now);
            }
            Event::TextTyped { text, .. } if envelope.source == Source::Console => {
                self.start(id, text, true, now).reached(Stage::Transcript, now);
            }
            Event::ReplyDecided(reply) if envelope.source == Source::Agent => {
                let Some(turn) = self.find(id) else { return };
                if turn.stage(Stage::Decision).is_some() {
                    return;
                }
                turn.reached(Stage::Decision, now);
                turn.route = Some(reply.route);
                turn.allowed = Some(reply.allowed);
                if !reply.allowed && matches!(reply.decision.command, Some(Command::Move(_))) {
                    turn.reached(Stage::Policy, now);
                }
            }
            Event::MotionAccepted { .. } | Event::MotionRefused { .. } if envelope.source == Source::Motion => {
                let accepted = matches!(envelope.event, Event::MotionAccepted { .. });
                if let Some(turn) = self.find(id) {
                    turn.reached(Stage::Policy, now);
                    if accepted {
                        self.accepted = Some(id);
                    }
                }
            }
            Event::SpeechStarted(_) => {
                if let Some(turn) = self.find(id) {
                    turn.reached(Stage::FirstAudio, now);
                }
            }
            _ => {}
        }
    }

    fn start(&mut self, id: TurnId, text: &str, typed: bool, speech_ended: Duration) -> &mut Turn {
        if self.kept.len() == KEPT {
            self.kept.pop_front();
        }
        self.kept.push_back(Turn {
            turn: id,
            utterance: text.to_owned(),
            typed,
            speech_ended,
            stages: [None; 5],
            route: None,
            allowed: None,
        });
        self.kept.back_mut().expect("just pushed")
    }

    fn find(&mut self, id: TurnId) -> Option<&mut Turn> {
        self.kept.iter_mut().rev().find(|turn| turn.turn == id)
    }

    /// The newest `count` turns, newest first.
    pub fn latest(&self, count: usize) -> Vec<Turn> {
        self.kept.iter().rev().take(count).cloned().collect()
    }

    /// Each stage's spread over the kept turns.
    pub fn spreads(&self) -> Vec<Spread> {
        Stage::ALL
            .into_iter()
            .map(|stage| {
                let mut times: Vec<Duration> = self.kept.iter().filter_map(|turn| turn.stage(stage)).collect();
                times.sort_unstable();
                Spread { stage, turns: times.len(), p50: percentile(&times, 50), p95: percentile(&times, 95) }
            })
            .collect()
    }
}

/// The nearest-rank percentile of sorted `times`.
fn percentile(times: &[Duration], percent: usize) -> Option<Duration> {
    let rank = (times.len() * percent).div_ceil(100).max(1);
    times.get(rank - 1).copied()
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::motion::{MotionAction, MotionPlan};
    use botronka_bus::{Decision, Reply, Speech, SpeechKind};

    fn envelope(ms: u64, source: Source, turn: Option<u64>, event: Event) -> Envelope {
        Envelope {
            schema: botronka_bus::SCHEMA_VERSION,
            seq: ms,
            mono_us: ms * 1000,
            wall_ms: 0,
            source,
            turn: turn.map(TurnId),
            event,
        }
    }

    fn reply(text: &str, allowed: bool, command: Option<Command>) -> Event {
        let decision = Decision { command, ..Decision::chat("Moving forward.") };
        Event::ReplyDecided(Reply { user_text: text.into(), route: Route::Fast, decision, allowed, refusal: None })
    }

    fn forward() -> Option<Command> {
        Some(Command::Move(MotionPlan { action: MotionAction::Forward, duration_s: None, follow_target_cm: None }))
    }

    #[test]
    fn a_spoken_motion_turn_has_every_stage_after_its_end_of_speech() {
        let mut turns = Turns::default();
        let said = Speech { text: "Moving forward.".into(), kind: SpeechKind::Reply };
        for envelope in [
            envelope(
                1_600,
                Source::Stt,
                Some(1),
                Event::UtteranceTranscribed { text: "move forward".into(), stt_ms: 600 },
            ),
            envelope(1_610, Source::Agent, Some(1), reply("move forward", true, forward())),
            envelope(1_640, Source::Motion, Some(1), Event::MotionAccepted { action: MotionAction::Forward }),
            envelope(1_650, Source::Motion, None, Event::MotionChanged { moving: true }),
            envelope(1_900, Source::Tts, Some(1), Event::SpeechStarted(said)),
        ] {
            turns.observe(&envelope);
        }
        let ms = |ms| Some(Duration::from_millis(ms));
        let turn = &turns.latest(1)[0];
        assert_eq!(turn.stages, [ms(600), ms(610), ms(640), ms(900), ms(650)]);
        assert_eq!((turn.route, turn.allowed, turn.typed), (Some(Route::Fast), Some(true), false));
    }

    #[test]
    fn a_refused_motion_has_its_policy_at_the_decision_and_speech_has_none() {
        let mut turns = Turns::default();
        turns.observe(&envelope(
            0,
            Source::Console,
            Some(1),
            Event::TextTyped { text: "move forward".into(), person: None, trust: botronka_bus::Trust::Guest },
        ));
        turns.observe(&envelope(5, Source::Agent, Some(1), reply("move forward", false, forward())));
        turns.observe(&envelope(
            10,
            Source::Stt,
            Some(2),
            Event::UtteranceTranscribed { text: "hi".into(), stt_ms: 0 },
        ));
        turns.observe(&envelope(12, Source::Agent, Some(2), reply("hi", true, None)));
        // A MotionChanged with no accepted plan belongs to no turn.
        turns.observe(&envelope(20, Source::Motion, None, Event::MotionChanged { moving: true }));
        let [hi, typed] = &turns.latest(2)[..] else { unreachable!() };
        assert_eq!(typed.stage(Stage::Policy), Some(Duration::from_millis(5)));
        assert!(typed.typed);
        assert_eq!((hi.stage(Stage::Policy), hi.stage(Stage::Motion)), (None, None));
    }

    #[test]
    fn the_spread_is_over_the_last_hundred_turns_that_reached_each_stage() {
        let mut turns = Turns::default();
        for turn in 0..150u64 {
            let at = turn * 10_000;
            turns.observe(&envelope(
                at + turn,
                Source::Stt,
                Some(turn),
                Event::UtteranceTranscribed { text: "hi".into(), stt_ms: u32::try_from(turn).expect("small") },
            ));
        }
        let transcript = turns.spreads()[0];
        // The kept turns took 50..=149 ms: the median is the 50th of them, the 95th the 95th.
        assert_eq!(transcript.turns, KEPT);
        assert_eq!(transcript.p50, Some(Duration::from_millis(99)));
        assert_eq!(transcript.p95, Some(Duration::from_millis(144)));
        assert_eq!(turns.spreads()[1].p50, None);
    }
}
