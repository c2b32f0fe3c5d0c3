//! Scenario files: a timeline of world changes and faults, and `expect` lines checked against the bus.
//!
//! ```text
//! # comments and blank lines are ignored
//! duration 12 s
//! at 2 s: person "obama" appears
//! at 3 s: says "move forward"
//! at 4 s: robot says "hello"     # the robot is made to speak (its own voice in the room)
//! at 4 s: obstacle at 60 cm closing at 10 cm/s
//! at 7 s: obstacle cleared
//! at 5 s: person "obama" leaves
//! at 6 s: crash vision
//! at 6 s: hang motion              # its loop stops turning: the heartbeat catches it
//! at 8 s: command "move forward for two seconds" as owner
//! known "anna" as friend          # in the simulated people database from the start
//! expect by 4 s: said "moving forward"
//! expect by 3 s: recognized "anna"
//! expect by 6 s: wheels stopped
//! expect from 5 s by 5500 ms: wheels stopped   # seen again between 5 and 5.5 s
//! expect by 7 s: actor vision restarted
//! expect never: degraded no_vision
//! ```
//!
//! Times are `<number> s` or `<number> ms`. Expectation predicates are listed in [`Check`].

use std::fmt;
use std::time::Duration;

use botronka_bus::{CHILDREN, Child, DegradedMode, Emotion, Envelope, Event, RefusalKind, Source, Trust};

/// A parsed scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Where it came from, for messages.
    pub origin: String,
    /// How long the simulation runs.
    pub duration: Duration,
    /// World changes and faults, in time order.
    pub timeline: Vec<Step>,
    /// The `expect` lines, in file order, checked against the recorded bus when the run ends.
    pub expectations: Vec<Expectation>,
    /// People the robot knows at the start (`known "NAME" as TRUST`): the simulated people database.
    pub known: Vec<(String, Trust)>,
}

/// One timed line of the timeline.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// When the change happens, measured from the simulation's start (the bus's start).
    pub at: Duration,
    /// 1-based line in the scenario file.
    pub line: usize,
    /// The world change or fault written after the colon.
    pub change: WorldChange,
}

/// What happens in the world (or to the runtime) at a step.
#[derive(Clone, Debug, PartialEq)]
pub enum WorldChange {
    /// `person "NAME" appears`: the person comes into the camera's view (after those already there).
    PersonAppears {
        /// Who: the simulated face is made from the name, or is the photo `<name>_1.*` in `fixtures_dir`.
        name: String,
    },
    /// `person "NAME" leaves`: the person goes out of view.
    PersonLeaves {
        /// As it was given to [`WorldChange::PersonAppears`].
        name: String,
    },
    /// `says "TEXT"`: someone in the room speaks to the robot.
    Says {
        /// The words: a transcript for the agent, or speech into the microphone with `sim.audio = "speech"`.
        text: String,
    },
    /// The robot is made to say something (as if it had decided to): its own voice in the room.
    RobotSays {
        /// Published as a reply `Say`, so the robot's real voice speaks it.
        text: String,
    },
    /// `obstacle at N cm [closing at N cm/s]`: an obstacle appears straight ahead, replacing any other.
    Obstacle {
        /// How far ahead of the robot it appears, cm.
        distance_cm: f32,
        /// How fast it moves towards where the robot stood when it appeared, cm/s (0: it stays put).
        closing_cm_per_s: f32,
    },
    /// `obstacle cleared`: the obstacle is gone; the range finder reads beyond range again.
    ObstacleCleared,
    /// Fault injection: the child panics.
    Crash {
        /// The supervised child to crash (`crash vision`).
        child: Source,
    },
    /// Fault injection: the child's loop stops turning (only a child with a heartbeat is caught).
    Hang {
        /// The supervised child to hang (`hang motion`).
        child: Source,
    },
    /// An operator with this trust gives a command through the console (the policy gate decides).
    Command {
        /// The command as typed, e.g. `move forward for two seconds`.
        text: String,
        /// The trust the operator is given (`as owner`), which the policy gate checks.
        trust: Trust,
    },
}

impl fmt::Display for WorldChange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WorldChange::PersonAppears { name } => write!(f, "person {name:?} appears"),
            WorldChange::PersonLeaves { name } => write!(f, "person {name:?} leaves"),
            WorldChange::Says { text } => write!(f, "says {text:?}"),
            WorldChange::RobotSays { text } => write!(f, "robot says {text:?}"),
            WorldChange::Obstacle { distance_cm, closing_cm_per_s } => {
                write!(f, "obstacle at {distance_cm} cm closing at {closing_cm_per_s} cm/s")
            }
            WorldChange::ObstacleCleared => f.write_str("obstacle cleared"),
            WorldChange::Crash { child } => write!(f, "crash {child}"),
            WorldChange::Hang { child } => write!(f, "hang {child}"),
            WorldChange::Command { text, trust } => write!(f, "command {text:?} as {trust}"),
        }
    }
}

/// A claim about the recorded bus.
#[derive(Clone, Debug, PartialEq)]
pub struct Expectation {
    /// 1-based line in the scenario file.
    pub line: usize,
    /// The line as written, for the report.
    pub text: String,
    /// When the matching envelope must (or must never) be published.
    pub when: When,
    /// What a matching envelope's event looks like.
    pub check: Check,
}

/// The time window of an [`Expectation`]; times are measured from the simulation's start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum When {
    /// A matching envelope is published no later than this.
    By(Duration),
    /// A matching envelope is published between the two times (both included).
    Between {
        /// Start of the window; envelopes published earlier are ignored.
        from: Duration,
        /// End of the window, never before `from`.
        by: Duration,
    },
    /// No matching envelope is ever published.
    Never,
}

/// What an expectation looks for in an envelope.
#[derive(Clone, Debug, PartialEq)]
pub enum Check {
    /// `event <type>`: any event of that type.
    Event(&'static str),
    /// `actor <child> started|failed|restarted`.
    Actor {
        /// The supervised child the event is about.
        child: Source,
        /// Which lifecycle event is wanted.
        what: ActorFact,
    },
    /// `degraded <mode>` / `recovered <mode>`.
    Degraded {
        /// The degraded mode the event names.
        mode: DegradedMode,
        /// `true` for `degraded` (the mode was entered), `false` for `recovered` (it was left).
        entered: bool,
    },
    /// `wheels moving` / `wheels stopped`.
    Wheels {
        /// The `moving` a `MotionChanged` event must report: `true` for `moving`, `false` for `stopped`.
        moving: bool,
    },
    /// `distance below <n> cm`: a measurement closer than n.
    DistanceBelow(f32),
    /// `emotion <NAME>`: the display showed it.
    Emotion(Emotion),
    /// `motion refused` (any reason), or `motion refused for KIND` (a refusal kind: policy, obstacle, sensor, power or late).
    Refused(Option<RefusalKind>),
    /// `said "TEXT"`: the robot was asked to say something containing TEXT (any case).
    Said(String),
    /// `spoke "TEXT"`: the robot finished speaking something containing TEXT (any case).
    Spoke(String),
    /// `heard "TEXT"`: a transcript containing TEXT (any case, punctuation ignored) reached the agent.
    Heard(String),
    /// `recognized "NAME"`: vision named the primary face NAME (any case), past the stability gate.
    Recognized(String),
}

/// A supervised child's lifecycle event, as `actor CHILD started|failed|restarted` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActorFact {
    /// `ActorStarted`: the child started, at first or after a restart.
    Started,
    /// `ActorFailed`: the child returned an error or panicked.
    Failed,
    /// `ActorRestarted`: the supervisor is starting the failed child again after its backoff.
    Restarted,
}

impl Check {
    /// Whether `event` is what this check looks for (the expectation's time window aside).
    pub fn matches(&self, event: &Event) -> bool {
        match (self, event) {
            (Check::Event(name), event) => event.type_name() == *name,
            (Check::Actor { child, what: ActorFact::Started }, Event::ActorStarted { child: c })
            | (Check::Actor { child, what: ActorFact::Failed }, Event::ActorFailed { child: c, .. })
            | (Check::Actor { child, what: ActorFact::Restarted }, Event::ActorRestarted { child: c, .. }) => {
                child == c
            }
            (Check::Degraded { mode, entered: true }, Event::DegradedEntered { mode: m })
            | (Check::Degraded { mode, entered: false }, Event::DegradedLeft { mode: m }) => mode == m,
            (Check::Wheels { moving }, Event::MotionChanged { moving: m }) => moving == m,
            (Check::DistanceBelow(limit), Event::DistanceMeasured { reading }) => {
                matches!(reading, botronka_bus::RangeReading::Measured { cm } if cm < limit)
            }
            (Check::Emotion(wanted), Event::EmotionShown { emotion }) => wanted == emotion,
            (Check::Refused(wanted), Event::MotionRefused { kind, .. }) => wanted.is_none_or(|wanted| wanted == *kind),
            (Check::Said(wanted), Event::Say(speech)) => speech.text.to_lowercase().contains(wanted.as_str()),
            (Check::Spoke(wanted), Event::SpeechFinished(speech)) => {
                speech.text.to_lowercase().contains(wanted.as_str())
            }
            (Check::Heard(wanted), Event::UtteranceTranscribed { text, .. }) => {
                plain_words(text).contains(wanted.as_str())
            }
            (Check::Recognized(wanted), Event::IdentityObserved(identity)) => {
                identity.stable && identity.name.as_deref().is_some_and(|name| name.eq_ignore_ascii_case(wanted))
            }
            _ => false,
        }
    }
}

/// Lower-case words without punctuation, single-spaced: how transcripts are compared.
fn plain_words(text: &str) -> String {
    let plain: String = text.chars().map(|c| if c.is_alphanumeric() { c.to_ascii_lowercase() } else { ' ' }).collect();
    plain.split_whitespace().collect::<Vec<_>>().join(" ")
}

impl Expectation {
    /// Checks the expectation against a recording; `Err` says what was seen instead.
    pub fn verify(&self, recording: &[Envelope]) -> Result<(), String> {
        let from = match self.when {
            When::Between { from, .. } => from,
            When::By(_) | When::Never => Duration::ZERO,
        };
        let first =
            recording.iter().find(|envelope| envelope.since_start() >= from && self.check.matches(&envelope.event));
        match (self.when, first) {
            (When::Between { by, .. }, Some(envelope)) if envelope.since_start() <= by => Ok(()),
            (When::Between { from, .. }, Some(envelope)) => Err(format!(
                "first seen after {:.3} s only at {:.3} s",
                from.as_secs_f64(),
                envelope.since_start().as_secs_f64()
            )),
            (When::Between { from, .. }, None) => Err(format!("never seen after {:.3} s", from.as_secs_f64())),
            (When::By(deadline), Some(envelope)) if envelope.since_start() <= deadline => Ok(()),
            (When::By(_), Some(envelope)) => {
                Err(format!("first seen only at {:.3} s", envelope.since_start().as_secs_f64()))
            }
            (When::By(_), None) => Err("never seen".into()),
            (When::Never, None) => Ok(()),
            (When::Never, Some(envelope)) => {
                Err(format!("seen at {:.3} s (seq {})", envelope.since_start().as_secs_f64(), envelope.seq))
            }
        }
    }
}

/// A scenario line that could not be understood.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{origin} line {line}: {problem}")]
pub struct ScenarioError {
    /// Where the scenario came from (usually its path), as given to [`Scenario::parse`].
    pub origin: String,
    /// 1-based line of the scenario that was not understood.
    pub line: usize,
    /// What is wrong with it and what was expected instead.
    pub problem: String,
}

/// Simulated time after the last timed line when no `duration` is given.
const TAIL: Duration = Duration::from_secs(2);

impl Scenario {
    /// Parses a scenario; `origin` names the file in errors.
    pub fn parse(origin: &str, text: &str) -> Result<Scenario, ScenarioError> {
        let mut duration = None;
        let mut timeline = Vec::new();
        let mut expectations = Vec::new();
        let mut known = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let fail = |problem: String| ScenarioError { origin: origin.to_owned(), line, problem };
            let content = raw.split_once('#').map_or(raw, |(before, _)| before).trim();
            if content.is_empty() {
                continue;
            }
            if let Some(rest) = content.strip_prefix("duration ") {
                duration = Some(parse_time(rest).map_err(fail)?);
            } else if let Some(rest) = content.strip_prefix("known ") {
                known.push(parse_known(rest).map_err(fail)?);
            } else if let Some(rest) = content.strip_prefix("at ") {
                let (time, change) = rest.split_once(':').ok_or_else(|| fail(expected_timed_line()))?;
                let at = parse_time(time).map_err(fail)?;
                timeline.push(Step { at, line, change: parse_change(change.trim()).map_err(fail)? });
            } else {
                let claim = content.strip_prefix("expect ").unwrap_or(content).trim();
                let (when, check) = parse_claim(claim).map_err(fail)?;
                expectations.push(Expectation { line, text: content.to_owned(), when, check });
            }
        }
        timeline.sort_by_key(|step| step.at);
        let last = timeline
            .iter()
            .map(|step| step.at)
            .chain(expectations.iter().filter_map(|e| match e.when {
                When::By(at) | When::Between { by: at, .. } => Some(at),
                When::Never => None,
            }))
            .max()
            .unwrap_or_default();
        Ok(Scenario {
            origin: origin.to_owned(),
            duration: duration.unwrap_or(last + TAIL),
            timeline,
            expectations,
            known,
        })
    }
}

fn expected_timed_line() -> String {
    "expected `at <time>: <change>`, `expect by <time>: <check>`, `expect from <time> by <time>: <check>`, `expect never: <check>`, `known \"NAME\" as TRUST` or `duration <time>`".into()
}

/// `2 s`, `2.5s`, `500 ms`.
fn parse_time(text: &str) -> Result<Duration, String> {
    let text = text.trim();
    let split = text.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let scale = match unit.trim() {
        "s" => 1.0,
        "ms" => 0.001,
        _ => {
            return Err(format!(
                "time {text:?}: expected a number of seconds or milliseconds, such as `2 s` or `500 ms`"
            ));
        }
    };
    number
        .parse::<f64>()
        .ok()
        .and_then(|value| Duration::try_from_secs_f64(value * scale).ok())
        .ok_or_else(|| format!("time {text:?}: expected a non-negative number before the unit"))
}

fn parse_change(text: &str) -> Result<WorldChange, String> {
    let words: Vec<&str> = text.split_whitespace().collect();
    match words.as_slice() {
        ["person", .., "appears"] => Ok(WorldChange::PersonAppears { name: quoted(text)? }),
        ["person", .., "leaves"] => Ok(WorldChange::PersonLeaves { name: quoted(text)? }),
        ["says", ..] => Ok(WorldChange::Says { text: quoted(text)? }),
        ["robot", "says", ..] => Ok(WorldChange::RobotSays { text: quoted(text)? }),
        ["obstacle", "cleared"] => Ok(WorldChange::ObstacleCleared),
        ["obstacle", "at", distance, "cm"] => {
            Ok(WorldChange::Obstacle { distance_cm: number(distance, "obstacle distance")?, closing_cm_per_s: 0.0 })
        }
        ["obstacle", "at", distance, "cm", "closing", "at", speed, "cm/s"] => Ok(WorldChange::Obstacle {
            distance_cm: number(distance, "obstacle distance")?,
            closing_cm_per_s: number(speed, "closing speed")?,
        }),
        ["crash", child] => Ok(WorldChange::Crash { child: child_named(child)? }),
        ["hang", child] => Ok(WorldChange::Hang { child: child_named(child)? }),
        ["command", .., "as", trust] => Ok(WorldChange::Command {
            text: quoted(text)?,
            trust: trust.parse().map_err(|error: botronka_bus::UnknownTrust| error.to_string())?,
        }),
        _ => Err(format!(
            "{text:?}: expected `person \"NAME\" appears|leaves`, `says \"TEXT\"`, `robot says \"TEXT\"`, \
             `obstacle at N cm [closing at N cm/s]`, `obstacle cleared`, `crash CHILD`, \
             `hang CHILD` or `command \"TEXT\" as TRUST`"
        )),
    }
}

fn parse_claim(text: &str) -> Result<(When, Check), String> {
    let (when, check) = text.split_once(':').ok_or_else(expected_timed_line)?;
    let when = match when.trim() {
        "never" => When::Never,
        other => match other.strip_prefix("from ").and_then(|rest| rest.split_once(" by ")) {
            Some((from, by)) => {
                let (from, by) = (parse_time(from)?, parse_time(by)?);
                if by < from {
                    return Err(format!("{other:?}: expected the `by` time after the `from` time"));
                }
                When::Between { from, by }
            }
            None => When::By(parse_time(other.strip_prefix("by ").ok_or_else(expected_timed_line)?)?),
        },
    };
    let words: Vec<&str> = check.split_whitespace().collect();
    let check = match words.as_slice() {
        ["event", name] => {
            Check::Event(Event::TYPE_NAMES.iter().find(|known| *known == name).ok_or_else(|| {
                format!("unknown event type {name:?}: expected one of {}", Event::TYPE_NAMES.join(", "))
            })?)
        }
        ["actor", child, fact] => Check::Actor {
            child: child_named(child)?,
            what: match *fact {
                "started" => ActorFact::Started,
                "failed" => ActorFact::Failed,
                "restarted" => ActorFact::Restarted,
                other => return Err(format!("actor fact {other:?}: expected started, failed or restarted")),
            },
        },
        ["degraded", mode] => Check::Degraded { mode: mode_named(mode)?, entered: true },
        ["recovered", mode] => Check::Degraded { mode: mode_named(mode)?, entered: false },
        ["wheels", "moving"] => Check::Wheels { moving: true },
        ["wheels", "stopped"] => Check::Wheels { moving: false },
        ["distance", "below", limit, "cm"] => Check::DistanceBelow(number(limit, "distance")?),
        ["emotion", name] => Check::Emotion(named("emotion", name)?),
        ["said", ..] => Check::Said(quoted(check)?.to_lowercase()),
        ["spoke", ..] => Check::Spoke(quoted(check)?.to_lowercase()),
        ["heard", ..] => Check::Heard(plain_words(&quoted(check)?)),
        ["recognized", ..] => Check::Recognized(quoted(check)?),
        ["motion", "refused"] => Check::Refused(None),
        ["motion", "refused", "for", kind] => Check::Refused(Some(named("refusal", kind)?)),
        _ => {
            return Err(format!(
                "check {:?}: expected `event TYPE`, `actor CHILD started|failed|restarted`, `degraded MODE`, \
                 `recovered MODE`, `wheels moving|stopped`, `distance below N cm`, `emotion NAME`, `said|spoke|heard \"TEXT\"`, `recognized \"NAME\"` or `motion refused`",
                check.trim()
            ));
        }
    };
    Ok((when, check))
}

/// `"anna" as friend`.
fn parse_known(text: &str) -> Result<(String, Trust), String> {
    let name = quoted(text)?;
    let trust = text
        .rsplit_once(" as ")
        .ok_or_else(|| format!("{text:?}: expected `known \"NAME\" as TRUST`"))?
        .1
        .parse::<Trust>()
        .map_err(|error| error.to_string())?;
    Ok((name, trust))
}

fn quoted(text: &str) -> Result<String, String> {
    let start = text.find('"').ok_or_else(|| format!("{text:?}: expected a quoted name or text"))?;
    let rest = &text[start + 1..];
    let end = rest.find('"').ok_or_else(|| format!("{text:?}: the quote is not closed"))?;
    let inner = rest[..end].trim();
    if inner.is_empty() {
        return Err(format!("{text:?}: the quotes are empty"));
    }
    Ok(inner.to_owned())
}

fn number(text: &str, what: &str) -> Result<f32, String> {
    text.parse::<f32>()
        .ok()
        .filter(|value| value.is_finite() && *value >= 0.0)
        .ok_or_else(|| format!("{what} {text:?}: expected a non-negative number"))
}

fn child_named(name: &str) -> Result<Source, String> {
    Source::from_name(name).filter(|&source| Child::of(source).is_some()).ok_or_else(|| {
        let names: Vec<&str> = CHILDREN.iter().map(|child| child.source.name()).collect();
        format!("child {name:?}: expected one of {}", names.join(", "))
    })
}

fn mode_named(name: &str) -> Result<DegradedMode, String> {
    named("degraded mode", name)
}

/// A named enum's variant; the error says `what` was given and every name expected.
fn named<T: TryFrom<String, Error = String>>(what: &str, name: &str) -> Result<T, String> {
    T::try_from(name.to_owned()).map_err(|error| format!("{what} {error}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
        # a comment
        at 2 s: person "obama" appears
        at 3 s: says "move forward"   # trailing comment
        at 4 s: obstacle at 60 cm closing at 10 cm/s
        at 500 ms: crash vision
        at 600 ms: hang range
        at 5 s: command "move forward" as friend
        expect by 6 s: wheels stopped
        by 7.5s: actor vision restarted
        expect never: degraded no_vision
        expect by 1 s: event actor_started
    "#;

    #[test]
    fn parses_timeline_and_expectations() {
        let scenario = Scenario::parse("example", EXAMPLE).expect("parses");
        let changes: Vec<_> = scenario.timeline.iter().map(|step| (step.at, step.change.clone())).collect();
        assert_eq!(
            changes,
            vec![
                (Duration::from_millis(500), WorldChange::Crash { child: Source::Vision }),
                (Duration::from_millis(600), WorldChange::Hang { child: Source::Range }),
                (Duration::from_secs(2), WorldChange::PersonAppears { name: "obama".into() }),
                (Duration::from_secs(3), WorldChange::Says { text: "move forward".into() }),
                (Duration::from_secs(4), WorldChange::Obstacle { distance_cm: 60.0, closing_cm_per_s: 10.0 }),
                (Duration::from_secs(5), WorldChange::Command { text: "move forward".into(), trust: Trust::Friend }),
            ]
        );
        let checks: Vec<_> = scenario.expectations.iter().map(|e| (e.when, e.check.clone())).collect();
        assert_eq!(
            checks,
            vec![
                (When::By(Duration::from_secs(6)), Check::Wheels { moving: false }),
                (
                    When::By(Duration::from_millis(7500)),
                    Check::Actor { child: Source::Vision, what: ActorFact::Restarted }
                ),
                (When::Never, Check::Degraded { mode: DegradedMode::NoVision, entered: true }),
                (When::By(Duration::from_secs(1)), Check::Event("actor_started")),
            ]
        );
        assert_eq!(scenario.duration, Duration::from_millis(9500), "last time plus the tail");
    }

    #[test]
    fn errors_name_the_line_and_what_was_expected() {
        let cases = [
            ("at 2 s: person obama appears", "line 1", "quoted"),
            ("at two s: says \"hi\"", "line 1", "seconds or milliseconds"),
            ("at . s: says \"hi\"", "line 1", "non-negative number"),
            ("\n\nat 2 s: dance", "line 3", "expected `person"),
            ("expect by 2 s: actor kitchen started", "line 1", "expected one of health, range"),
            ("expect by 2 s: event teleported", "line 1", "unknown event type"),
            ("expect soon: wheels stopped", "line 1", "expected `at <time>"),
            ("at 2 minutes: says \"hi\"", "line 1", "seconds or milliseconds"),
            ("expect from 3 s by 2 s: wheels stopped", "line 1", "the `by` time after the `from` time"),
        ];
        for (text, line, expected) in cases {
            let error = Scenario::parse("bad.scenario", text).expect_err(text).to_string();
            assert!(error.starts_with(&format!("bad.scenario {line}:")), "{error}");
            assert!(error.contains(expected), "{text:?} gave {error}");
        }
    }
}

#[test]
fn a_window_expectation_wants_a_match_inside_the_window() {
    let scenario = Scenario::parse("window", "expect from 5 s by 5500 ms: wheels stopped").expect("parses");
    let expectation = &scenario.expectations[0];
    assert_eq!(expectation.when, When::Between { from: Duration::from_secs(5), by: Duration::from_millis(5500) });
    let stopped_at = |ms: u64| Envelope {
        schema: botronka_bus::SCHEMA_VERSION,
        seq: ms,
        mono_us: ms * 1000,
        wall_ms: 0,
        source: Source::Motion,
        turn: None,
        event: Event::MotionChanged { moving: false },
    };
    assert_eq!(expectation.verify(&[stopped_at(1000), stopped_at(5200)]), Ok(()));
    let late = expectation.verify(&[stopped_at(1000), stopped_at(5600)]).expect_err("too late");
    assert!(late.contains("only at 5.600 s"), "{late}");
    let never = expectation.verify(&[stopped_at(1000)]).expect_err("only before");
    assert!(never.contains("never seen after 5.000 s"), "{never}");
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever the file holds, parsing returns a scenario or an error naming a line; it never panics.
        #[test]
        fn parsing_never_panics(text in "(at |expect |by |never|duration |[0-9. ]{0,6}(s|ms)?|: |person |\"[a-z ]{0,8}\"|obstacle |crash |wheels |actor |event |\n|[ -~]{0,12}){0,24}") {
            match Scenario::parse("fuzz", &text) {
                Ok(scenario) => prop_assert!(scenario.timeline.windows(2).all(|pair| pair[0].at <= pair[1].at)),
                Err(error) => prop_assert!(error.line >= 1 && error.line <= text.lines().count()),
            }
        }
    }
}
