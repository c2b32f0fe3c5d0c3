//! The emotion state machine: pure, time passed in.
//!
//! Priority, highest first (the first that holds is shown):
//!
//! | emotion | when |
//! |---|---|
//! | ANGRY | a subsystem reported an error (or failed, or degraded) and has not recovered since, the health monitor warns, the range finder is faulty or a model file is missing (the subtitle says what: LOW POWER, HOT 82C, RANGE FAULT, NO WHISPER…); not a turn the LLM failed, which was answered with the fallback |
//! | SLEEPY | nobody in view for `lonely_after_s` and nothing happened for `sleepy_after_s` |
//! | LONELY | nobody in view for `lonely_after_s` (counted from start-up, so the robot starts HAPPY, not LONELY) |
//! | STUCK | forward motion was refused for an obstacle or the sensor (shown `stuck_after_s`), or the distance stayed below `stuck_distance_cm` for `stuck_after_s` |
//! | SUSPICIOUS | a face is in view and its trust is UNKNOWN |
//! | GREETING | a known person came into view, for `greeting_show_s` |
//! | HAPPY | otherwise |
//!
//! ANGRY clears when its cause recovers: vision sees again, the microphone records again, STT or
//! TTS succeed again, the agent decides a reply after its child failed, a failed child is started
//! again, a degraded mode is left.

use std::collections::BTreeSet;
use std::time::Duration;

use botronka_bus::motion::MotionAction;
use botronka_bus::{DegradedMode, Emotion, Event, Part, RangeReading, RefusalKind, Source, Trust};

/// The timers of the display, from `[feedback.display]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmotionRules {
    /// LONELY once nobody has been in view this long (counted from start-up or the last face).
    pub lonely_after: Duration,
    /// A measured front distance below this (cm) starts the STUCK timer.
    pub stuck_distance_cm: f32,
    /// STUCK after the distance stays below `stuck_distance_cm` this long; also how long a refused
    /// forward drive keeps STUCK shown.
    pub stuck_after: Duration,
    /// How long GREETING is shown after a known person comes into view.
    pub greeting_show: Duration,
    /// SLEEPY instead of LONELY once, with nobody in view, no face or activity was seen this long.
    pub sleepy_after: Duration,
}

/// What makes the robot ANGRY.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Cause {
    Failing(Source),
    Degraded(DegradedMode),
    /// The health monitor warns (under-voltage, throttling, heat, disk or memory).
    Unwell,
    /// The range finder reports a fault: nothing drives until it measures again.
    RangeFault,
    /// A part's model file is missing (it stays missing until the robot is restarted with it).
    Missing(Part),
}

/// Someone the display shows as in view.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InView {
    /// Their stable name; `None` while unknown.
    pub name: Option<String>,
    /// Their trust as vision reported it: `Trust::Unknown` shows SUSPICIOUS; above it a named person is
    /// greeted once a visit.
    pub trust: Trust,
}

/// The emotion state machine.
#[derive(Clone, Debug)]
pub struct EmotionCore {
    rules: EmotionRules,
    in_view: Option<InView>,
    /// The known person greeted for the current visit.
    greeted: Option<String>,
    greeting_until: Option<Duration>,
    last_face: Duration,
    last_activity: Duration,
    below_since: Option<Duration>,
    refused_until: Option<Duration>,
    angry: BTreeSet<Cause>,
}

impl EmotionCore {
    /// A machine started at `now`.
    pub fn new(rules: EmotionRules, now: Duration) -> EmotionCore {
        EmotionCore {
            rules,
            in_view: None,
            greeted: None,
            greeting_until: None,
            last_face: now,
            last_activity: now,
            below_since: None,
            refused_until: None,
            angry: BTreeSet::new(),
        }
    }

    /// Takes in one event.
    pub fn observe(&mut self, now: Duration, source: Source, event: &Event) {
        match event {
            Event::IdentityObserved(identity) if source == Source::Vision => {
                self.recover(Source::Vision);
                let seen = identity.face_present.then(|| InView { name: identity.name.clone(), trust: identity.trust });
                self.see(now, seen, identity.held());
            }
            Event::DistanceMeasured { reading } => {
                if matches!(reading, RangeReading::Fault { .. }) {
                    self.angry.insert(Cause::RangeFault);
                } else {
                    self.angry.remove(&Cause::RangeFault);
                }
                match reading {
                    RangeReading::Measured { cm } if *cm < self.rules.stuck_distance_cm => {
                        self.below_since.get_or_insert(now);
                    }
                    _ => self.below_since = None,
                }
            }
            Event::MotionRefused {
                action: MotionAction::Forward,
                kind: RefusalKind::Obstacle | RefusalKind::Sensor,
                ..
            } => {
                self.refused_until = Some(now + self.rules.stuck_after);
            }
            Event::VisionFailed { .. }
            | Event::AudioFailed { .. }
            | Event::TranscriptionFailed { .. }
            | Event::OwnVoiceHeard { .. }
            | Event::SpeechFailed { .. } => {
                self.angry.insert(Cause::Failing(source));
            }
            // Not `AgentFailed` (a failed or late LLM): the robot has answered with its fallback, and
            // what comes next may not need the LLM; the console and the recording show the failure.
            Event::ActorFailed { child, .. } => {
                self.angry.insert(Cause::Failing(*child));
            }
            Event::ActorStarted { child } => self.recover(*child),
            Event::DegradedEntered { mode } => {
                self.angry.insert(Cause::Degraded(*mode));
            }
            Event::DegradedLeft { mode } => {
                self.angry.remove(&Cause::Degraded(*mode));
            }
            Event::PartMissing { part, .. } => {
                self.angry.insert(Cause::Missing(*part));
            }
            Event::HealthChanged(health) => {
                if health.warning.is_some() {
                    self.angry.insert(Cause::Unwell);
                } else {
                    self.angry.remove(&Cause::Unwell);
                }
            }
            Event::ListeningStarted | Event::SpeechStarted(_) | Event::MotionChanged { moving: true } => {
                self.last_activity = now;
            }
            Event::ListeningFinished | Event::UtteranceRecorded { .. } | Event::WakeCandidateRecorded { .. } => {
                self.recover(Source::AudioIo);
            }
            Event::UtteranceTranscribed { .. } | Event::WakePhraseDetected { .. } => {
                self.recover(Source::Stt);
                self.last_activity = now;
            }
            Event::SpeechFinished(_) | Event::SpeechInterrupted(_) => self.recover(Source::Tts),
            Event::ReplyDecided(_) => self.recover(Source::Agent),
            _ => {}
        }
    }

    /// Who is in view now (`None`: nobody). During the presence hold (`held`) the face is still
    /// counted but what was shown stays: the held identity has lost its trust on purpose, and the
    /// person did not turn into a stranger.
    pub fn see(&mut self, now: Duration, in_view: Option<InView>, held: bool) {
        if in_view.is_some() {
            self.last_face = now;
            self.last_activity = now;
        }
        if held && self.in_view.is_some() {
            return;
        }
        match &in_view {
            Some(seen) => {
                let known = seen.name.clone().filter(|_| seen.trust > Trust::Unknown);
                if known.is_some() && known != self.greeted {
                    self.greeting_until = Some(now + self.rules.greeting_show);
                    self.greeted = known;
                }
            }
            None => self.greeted = None,
        }
        self.in_view = in_view;
    }

    /// Who the display shows as in view, with their trust.
    pub fn in_view(&self) -> Option<&InView> {
        self.in_view.as_ref()
    }

    fn recover(&mut self, source: Source) {
        self.angry.remove(&Cause::Failing(source));
    }

    /// The emotion to show at `now`.
    pub fn emotion(&self, now: Duration) -> Emotion {
        let since = |at: Duration| now.saturating_sub(at);
        if !self.angry.is_empty() {
            Emotion::Angry
        } else if self.in_view.is_none() && since(self.last_face) >= self.rules.lonely_after {
            if since(self.last_activity) >= self.rules.sleepy_after { Emotion::Sleepy } else { Emotion::Lonely }
        } else if self.refused_until.is_some_and(|until| now < until)
            || self.below_since.is_some_and(|below| since(below) >= self.rules.stuck_after)
        {
            Emotion::Stuck
        } else if self.in_view.as_ref().is_some_and(|seen| seen.trust == Trust::Unknown) {
            Emotion::Suspicious
        } else if self.greeting_until.is_some_and(|until| now < until) {
            Emotion::Greeting
        } else {
            Emotion::Happy
        }
    }

    /// The next moment a timer may change the emotion without any event.
    pub fn next_change(&self, now: Duration) -> Option<Duration> {
        let nobody = self.in_view.is_none();
        let lonely = nobody.then(|| self.last_face + self.rules.lonely_after);
        let sleepy = nobody.then(|| self.last_activity.max(self.last_face) + self.rules.sleepy_after);
        let stuck = self.below_since.map(|below| below + self.rules.stuck_after);
        [lonely, sleepy, stuck, self.refused_until, self.greeting_until]
            .into_iter()
            .flatten()
            .filter(|at| *at > now)
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::Identity;

    const MS: fn(u64) -> Duration = Duration::from_millis;
    const S: fn(u64) -> Duration = Duration::from_secs;

    fn rules() -> EmotionRules {
        EmotionRules {
            lonely_after: S(12),
            stuck_distance_cm: 25.0,
            stuck_after: MS(2500),
            greeting_show: S(2),
            sleepy_after: S(300),
        }
    }

    fn seen(name: Option<&str>, trust: Trust) -> Event {
        Event::IdentityObserved(botronka_testkit::one_face(name, trust))
    }

    /// The presence hold: the face has just left, its trust is gone.
    fn held() -> Event {
        Event::IdentityObserved(Identity { face_present: true, ..Identity::nobody() })
    }

    #[test]
    fn the_presence_hold_shows_what_was_shown() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Vision, &seen(Some("anna"), Trust::Friend));
        core.observe(S(4), Source::Vision, &held());
        assert_eq!(core.emotion(S(4)), Emotion::Happy, "not SUSPICIOUS while anna is held");
        assert_eq!(core.in_view(), Some(&InView { name: Some("anna".into()), trust: Trust::Friend }));
        core.observe(S(9), Source::Vision, &Event::IdentityObserved(Identity::nobody()));
        assert_eq!(core.in_view(), None);
        assert_eq!(core.emotion(MS(15_999)), Emotion::Happy, "lonely counts from the last face, held or not");
        assert_eq!(core.emotion(S(16)), Emotion::Lonely);
        // A stranger's hold keeps them a stranger.
        core.observe(S(30), Source::Vision, &seen(None, Trust::Unknown));
        core.observe(S(31), Source::Vision, &held());
        assert_eq!(core.emotion(S(31)), Emotion::Suspicious);
    }

    #[test]
    fn a_face_reported_by_anyone_but_vision_is_not_seen() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Console, &seen(Some("mallory"), Trust::Owner));
        assert_eq!(core.in_view(), None);
        core.observe(S(2), Source::Vision, &seen(Some("anna"), Trust::Friend));
        core.observe(S(3), Source::Simulator, &Event::IdentityObserved(Identity::nobody()));
        assert_eq!(core.in_view(), Some(&InView { name: Some("anna".into()), trust: Trust::Friend }));
    }

    fn distance(cm: f32) -> Event {
        Event::DistanceMeasured { reading: RangeReading::Measured { cm } }
    }

    #[test]
    fn a_faulty_range_finder_is_angry_until_it_measures_again() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(
            S(1),
            Source::Range,
            &Event::DistanceMeasured { reading: RangeReading::Fault { reason: "no echo".into() } },
        );
        assert_eq!(core.emotion(S(1)), Emotion::Angry);
        core.observe(S(2), Source::Range, &distance(120.0));
        assert_eq!(core.emotion(S(2)), Emotion::Happy);
    }

    #[test]
    fn a_health_warning_is_angry_until_it_clears() {
        let mut core = EmotionCore::new(rules(), S(0));
        let unwell =
            botronka_bus::BodyHealth { under_voltage: true, warning: Some("LOW POWER".into()), ..Default::default() };
        core.observe(S(1), Source::Health, &Event::HealthChanged(unwell));
        assert_eq!(core.emotion(S(1)), Emotion::Angry);
        core.observe(S(2), Source::Health, &Event::HealthChanged(botronka_bus::BodyHealth::default()));
        assert_ne!(core.emotion(S(2)), Emotion::Angry);
    }

    #[test]
    fn starts_happy_and_gets_lonely_after_twelve_seconds_without_a_face() {
        let core = EmotionCore::new(rules(), S(0));
        assert_eq!(core.emotion(S(0)), Emotion::Happy, "the original started LONELY");
        assert_eq!(core.next_change(S(0)), Some(S(12)));
        assert_eq!(core.emotion(MS(11_999)), Emotion::Happy);
        assert_eq!(core.emotion(S(12)), Emotion::Lonely);
    }

    #[test]
    fn sleepy_after_a_long_time_with_nothing_happening() {
        let core = EmotionCore::new(rules(), S(0));
        assert_eq!(core.emotion(MS(299_999)), Emotion::Lonely);
        assert_eq!(core.emotion(S(300)), Emotion::Sleepy, "unreachable in the original");
    }

    #[test]
    fn a_known_face_is_greeted_for_greeting_show_s_then_happy() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Vision, &seen(None, Trust::Unknown));
        assert_eq!(core.emotion(S(1)), Emotion::Suspicious, "not yet recognised");
        core.observe(MS(1500), Source::Vision, &seen(Some("anna"), Trust::Friend));
        assert_eq!(core.emotion(MS(1500)), Emotion::Greeting);
        core.observe(MS(2000), Source::Vision, &seen(Some("anna"), Trust::Friend));
        assert_eq!(core.emotion(MS(3499)), Emotion::Greeting, "the original showed GREETING for one frame");
        assert_eq!(core.emotion(MS(3500)), Emotion::Happy);
        // The same visit is not greeted again; a new visit is.
        core.observe(S(4), Source::Vision, &seen(Some("anna"), Trust::Friend));
        assert_eq!(core.emotion(S(4)), Emotion::Happy);
        core.observe(S(5), Source::Vision, &Event::IdentityObserved(Identity::nobody()));
        core.observe(S(6), Source::Vision, &seen(Some("anna"), Trust::Friend));
        assert_eq!(core.emotion(S(6)), Emotion::Greeting);
    }

    #[test]
    fn an_unknown_face_is_suspicious_whatever_its_spelling() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Vision, &seen(Some("someone"), Trust::Unknown));
        assert_eq!(core.emotion(S(1)), Emotion::Suspicious);
    }

    #[test]
    fn stuck_after_the_distance_stays_below_the_limit() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Range, &distance(24.0));
        core.observe(MS(1100), Source::Range, &distance(23.0));
        assert_eq!(core.next_change(MS(1100)), Some(MS(3500)));
        assert_eq!(core.emotion(MS(3499)), Emotion::Happy);
        assert_eq!(core.emotion(MS(3500)), Emotion::Stuck);
        core.observe(S(4), Source::Range, &distance(30.0));
        assert_eq!(core.emotion(S(4)), Emotion::Happy, "a clear path ends STUCK");
    }

    #[test]
    fn a_refused_forward_drive_is_stuck_at_once_but_a_policy_refusal_is_not() {
        let mut core = EmotionCore::new(rules(), S(0));
        let refusal = |kind| Event::MotionRefused { action: MotionAction::Forward, kind, reason: String::new() };
        core.observe(S(1), Source::Motion, &refusal(RefusalKind::Policy));
        assert_eq!(core.emotion(S(1)), Emotion::Happy);
        core.observe(S(1), Source::Motion, &refusal(RefusalKind::Obstacle));
        assert_eq!(core.emotion(S(1)), Emotion::Stuck);
        assert_eq!(core.emotion(MS(3500)), Emotion::Happy);
    }

    #[test]
    fn a_turn_the_llm_failed_is_answered_and_makes_nobody_angry() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Vision, &seen(Some("anna"), Trust::Friend));
        core.observe(S(4), Source::Agent, &Event::AgentFailed { error: "the LLM missed the turn's deadline".into() });
        assert_eq!(core.emotion(S(4)), Emotion::Happy);
    }

    #[test]
    fn angry_until_the_cause_recovers() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Vision, &Event::VisionFailed { error: "camera".into() });
        assert_eq!(core.emotion(S(1)), Emotion::Angry);
        core.observe(S(2), Source::Vision, &seen(Some("anna"), Trust::Owner));
        assert_eq!(core.emotion(S(2)), Emotion::Greeting, "the original stayed ANGRY forever");
        core.observe(
            S(3),
            Source::Supervisor,
            &Event::ActorFailed { child: Source::Tts, error: "boom".into(), panicked: true },
        );
        assert_eq!(core.emotion(S(3)), Emotion::Angry);
        core.observe(MS(3100), Source::Supervisor, &Event::ActorStarted { child: Source::Tts });
        assert_ne!(core.emotion(MS(3100)), Emotion::Angry);
        core.observe(S(4), Source::Supervisor, &Event::DegradedEntered { mode: DegradedMode::NoVoice });
        assert_eq!(core.emotion(S(4)), Emotion::Angry);
        core.observe(S(5), Source::Supervisor, &Event::DegradedLeft { mode: DegradedMode::NoVoice });
        assert_ne!(core.emotion(S(5)), Emotion::Angry);
    }

    #[test]
    fn angry_outranks_lonely_which_outranks_stuck() {
        let mut core = EmotionCore::new(rules(), S(0));
        core.observe(S(1), Source::Range, &distance(10.0));
        assert_eq!(core.emotion(S(13)), Emotion::Lonely);
        core.observe(S(13), Source::Stt, &Event::TranscriptionFailed { error: "x".into() });
        assert_eq!(core.emotion(S(13)), Emotion::Angry);
    }
}
