//! The supervised children: the one registry of what each is to the robot.
//!
//! Everything that depends on which children exist reads [`CHILDREN`]: the supervisor's escalation
//! (critical or degraded), the reducer's clean-up when a child fails (the state it owns), the
//! heartbeats the supervisor and the watchdog watch, the watchdog's readiness, the simulator's `crash` and `hang` names, and the soak's dice. Adding a
//! child is a [`Source`] variant, a row here (and a [`DegradedMode`] if it brings a new one), and
//! its entry point in the binary's wiring, which a test holds to this order.

use crate::event::{DegradedMode, Source};
use BeyondIntensity::{Degrade, StopTheRobot};

/// What the robot does when a child keeps failing beyond its restart intensity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BeyondIntensity {
    /// The child is critical: the motors stop and the process exits non-zero.
    StopTheRobot,
    /// The robot runs on in this mode while the child keeps restarting at the backoff cap.
    Degrade(DegradedMode),
}

/// A piece of the runtime state that holds only while its child's work goes on: when the child
/// fails, its work ends with it, and the reducer clears what it owned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Owned {
    /// Who is in view (vision): nobody is, and the audio mode settles unless the robot speaks.
    InView,
    /// The last range reading (the range finder): none, so motion waits for a fresh one.
    Range,
    /// An utterance being recorded (audio I/O).
    Listening,
    /// A turn being decided, and whether the LLM is thinking (the agent).
    Thinking,
    /// A reply being spoken (TTS).
    Speaking,
    /// The wheels turning (motion).
    Moving,
    /// A buzzer pattern playing (the buzzer).
    Buzzing,
}

/// One supervised child.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Child {
    /// The actor this row describes; also the source of every envelope it publishes.
    pub source: Source,
    /// What the supervisor does once the child fails more often than its restart intensity allows.
    pub beyond_intensity: BeyondIntensity,
    /// What it owns in the runtime state; the health monitor owns nothing, so that a crashed
    /// monitor does not clear an under-voltage.
    pub owns: &'static [Owned],
    /// Started only when its config section enables it (`[console] enabled`,
    /// `[interop.foxglove] enabled`); the others always start.
    pub optional: bool,
    /// Its loop beats [`ActorContext::heartbeat`](crate::ActorContext::heartbeat) every turn: silent
    /// past `[supervisor] hung_after_s`, it is aborted and restarted, and systemd's watchdog goes
    /// unfed while a critical one is silent. The loops that can hang where the robot must not.
    pub beats: bool,
}

impl Child {
    /// The same row, for a child whose loop beats a heartbeat.
    const fn beating(self) -> Child {
        Child { beats: true, ..self }
    }

    /// The registry's row for `source`, when it is a child.
    pub fn of(source: Source) -> Option<&'static Child> {
        CHILDREN.iter().find(|child| child.source == source)
    }

    /// Its failing beyond the restart intensity stops the robot.
    pub fn is_critical(&self) -> bool {
        self.beyond_intensity == BeyondIntensity::StopTheRobot
    }

    /// The mode the robot runs in while this non-critical child is beyond its intensity.
    pub fn degraded(&self) -> Option<DegradedMode> {
        match self.beyond_intensity {
            BeyondIntensity::StopTheRobot => None,
            BeyondIntensity::Degrade(mode) => Some(mode),
        }
    }

    /// The children that always start, in start order.
    pub fn always_started() -> impl Iterator<Item = Source> {
        CHILDREN.iter().filter(|child| !child.optional).map(|child| child.source)
    }
}

const fn child(source: Source, beyond_intensity: BeyondIntensity, owns: &'static [Owned]) -> Child {
    Child { source, beyond_intensity, owns, optional: false, beats: false }
}

const fn optional(source: Source, mode: DegradedMode) -> Child {
    Child { source, beyond_intensity: BeyondIntensity::Degrade(mode), owns: &[], optional: true, beats: false }
}

/// Every child, in start order: the health monitor first, then the range finder (motion waits
/// for its readings), the LLM server before the agent that asks it, motion last of the robot's
/// own, and the two windows for people (console, live view) after the robot itself.
pub const CHILDREN: [Child; 13] = [
    child(Source::Health, Degrade(DegradedMode::NoHealth), &[]),
    child(Source::Range, StopTheRobot, &[Owned::Range]).beating(),
    child(Source::Buzzer, Degrade(DegradedMode::NoBuzzer), &[Owned::Buzzing]),
    child(Source::Display, Degrade(DegradedMode::NoDisplay), &[]),
    child(Source::Vision, Degrade(DegradedMode::NoVision), &[Owned::InView]),
    child(Source::AudioIo, Degrade(DegradedMode::NoHearing), &[Owned::Listening]),
    child(Source::Stt, Degrade(DegradedMode::NoHearing), &[]),
    child(Source::Llm, Degrade(DegradedMode::NoLlm), &[]),
    child(Source::Agent, Degrade(DegradedMode::NoAgent), &[Owned::Thinking]),
    child(Source::Tts, Degrade(DegradedMode::NoVoice), &[Owned::Speaking]),
    child(Source::Motion, StopTheRobot, &[Owned::Moving]).beating(),
    optional(Source::Console, DegradedMode::NoConsole),
    optional(Source::Foxglove, DegradedMode::NoLiveView),
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn each_child_is_listed_once_and_found_by_its_source() {
        let sources: BTreeSet<Source> = CHILDREN.iter().map(|child| child.source).collect();
        assert_eq!(sources.len(), CHILDREN.len());
        for child in &CHILDREN {
            assert_eq!(Child::of(child.source), Some(child));
        }
        for runtime in [Source::Supervisor, Source::Simulator] {
            assert_eq!(Child::of(runtime), None, "{runtime} is the runtime, not a child");
        }
    }

    #[test]
    fn only_motion_and_the_range_finder_are_critical_and_each_other_child_has_its_mode() {
        for child in &CHILDREN {
            let critical = matches!(child.source, Source::Motion | Source::Range);
            assert_eq!(child.is_critical(), critical, "{}", child.source);
            assert_eq!(child.degraded().is_none(), critical, "{}", child.source);
        }
    }

    #[test]
    fn every_critical_child_beats_so_that_its_hang_is_caught() {
        for child in CHILDREN.iter().filter(|child| child.is_critical()) {
            assert!(child.beats, "{}", child.source);
        }
    }

    #[test]
    fn each_piece_of_state_has_one_owner() {
        let owned: Vec<Owned> = CHILDREN.iter().flat_map(|child| child.owns.iter().copied()).collect();
        let distinct: BTreeSet<Owned> = owned.iter().copied().collect();
        assert_eq!(distinct.len(), owned.len(), "{owned:?}");
    }

    #[test]
    fn the_optional_children_start_after_every_other() {
        let first_optional = CHILDREN.iter().position(|child| child.optional).expect("the console is optional");
        assert!(CHILDREN[first_optional..].iter().all(|child| child.optional));
        assert_eq!(Child::always_started().count(), first_optional);
    }
}
