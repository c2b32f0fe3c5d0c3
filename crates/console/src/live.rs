//! What the Live page shows, built from the state `watch` and what the console has seen on the
//! bus: the OLED screen, who is in view, hearing and speaking, motion and range, health, and the
//! children with their restarts. Pure: [`LiveView::of`] is a function of its inputs.

use std::collections::BTreeMap;
use std::time::Duration;

use botronka_bus::{AudioMode, Envelope, Event, RangeReading, RuntimeState, Screen, Source};
use serde::Serialize;

/// A supervised child as the console has seen it.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ChildRow {
    /// Started and not failed since: true from `ActorStarted` until `ActorFailed`.
    pub running: bool,
    /// Restarts so far, as the supervisor's latest `ActorRestarted` numbered it.
    pub restarts: u32,
    /// Its last failure, while it has not started again.
    pub failure: Option<String>,
}

/// What the console keeps from the bus for the Live page.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Seen {
    /// The newest screen and the sequence number of its `ScreenShown`.
    pub screen: Option<(u64, Screen)>,
    /// Every child the robot runs, and any other seen starting or failing, in `Source` order.
    pub children: BTreeMap<Source, ChildRow>,
}

impl Seen {
    /// The children the robot runs; they were started before the console.
    pub fn new(children: &[Source]) -> Seen {
        let running = ChildRow { running: true, ..ChildRow::default() };
        Seen { screen: None, children: children.iter().map(|child| (*child, running.clone())).collect() }
    }

    /// Takes in one envelope; `true` if the Live page changes beyond the state.
    pub fn observe(&mut self, envelope: &Envelope) -> bool {
        match &envelope.event {
            Event::ScreenShown(screen) => self.screen = Some((envelope.seq, screen.clone())),
            Event::ActorStarted { child } => {
                let row = self.children.entry(*child).or_default();
                (row.running, row.failure) = (true, None);
            }
            Event::ActorFailed { child, error, .. } => {
                let row = self.children.entry(*child).or_default();
                (row.running, row.failure) = (false, Some(error.clone()));
            }
            Event::ActorRestarted { child, restart, .. } => {
                self.children.entry(*child).or_default().restarts = *restart
            }
            _ => return false,
        }
        true
    }
}

/// The Live page's data, sent whole to each browser on every change.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LiveView {
    /// Seconds since the robot started.
    pub uptime_s: u64,
    /// Changes with every new screen: the browser fetches `/display.png?screen=N`.
    pub screen: u64,
    /// The emotion the OLED shows ("GREETING", ...), or "—" before the first screen.
    pub emotion: String,
    /// The OLED's subtitle line; empty before the first screen.
    pub subtitle: String,
    /// The OLED's microphone indicator: on while the robot is listening.
    pub mic_on: bool,
    /// The primary face in view, from the state.
    pub in_view: InView,
    /// idle, engaged, listening, thinking or speaking.
    pub mode: &'static str,
    /// The audio child is recording a listening window (not a wake probe).
    pub listening: bool,
    /// Text-to-speech is playing a phrase.
    pub speaking: bool,
    /// The LLM is at work and has not overrun the turn deadline.
    pub thinking: bool,
    /// The wheels or the steering move, as the motion child last reported.
    pub moving: bool,
    /// The front distance as shown: "42.0 cm", "clear (beyond 400 cm)", "fault: …" or "no reading".
    pub range: String,
    /// Lines about the body: the health warning, the CPU temperature, missing model files; empty when fine.
    pub health: Vec<String>,
    /// A description of each degraded mode in force, such as "no buzzer: patterns are not played".
    pub degraded: Vec<String>,
    /// One line per supervised child, in `Source` order.
    pub children: Vec<ChildLine>,
}

/// Who the Live page says is in view.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct InView {
    /// A face is in view, or held through vision's presence hold.
    pub face: bool,
    /// Stable name of the primary face, when it is someone known.
    pub person: Option<String>,
    /// The primary face's trust level as text ("FRIEND"); UNKNOWN with nobody in view.
    pub trust: String,
    /// Faces in the newest recognised frame (0 during the presence hold).
    pub faces: usize,
}

/// A child's row in the Live page's children table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChildLine {
    /// The child's name as the supervisor knows it ("vision", "motion", ...).
    pub name: &'static str,
    /// What the console has seen of it; serialised flat, beside `name`.
    #[serde(flatten)]
    pub row: ChildRow,
}

impl LiveView {
    /// The view of `state` and `seen` at `now` (time since the robot started).
    pub fn of(state: &RuntimeState, seen: &Seen, now: Duration) -> LiveView {
        let (screen, shown) = match &seen.screen {
            Some((seq, screen)) => (*seq, Some(screen)),
            None => (0, None),
        };
        let mut health = Vec::new();
        if let Some(warning) = &state.health.warning {
            health.push(warning.clone());
        }
        if let Some(celsius) = state.health.cpu_temperature_c {
            health.push(format!("CPU {celsius:.0} °C"));
        }
        health.extend(state.missing.iter().map(|part| format!("missing: {part:?}")));
        LiveView {
            uptime_s: now.as_secs(),
            screen,
            emotion: shown.map_or_else(|| "—".to_owned(), |screen| screen.emotion.name().to_owned()),
            subtitle: shown.map(|screen| screen.subtitle.clone()).unwrap_or_default(),
            mic_on: shown.is_some_and(|screen| screen.mic_on),
            in_view: InView {
                face: state.face_present,
                person: state.person.clone(),
                trust: state.trust.to_string(),
                faces: state.faces_in_view,
            },
            mode: match state.mode_at(now) {
                AudioMode::Idle => "idle",
                AudioMode::Engaged => "engaged",
                AudioMode::Listening => "listening",
                AudioMode::Thinking => "thinking",
                AudioMode::Speaking => "speaking",
            },
            listening: state.listening,
            speaking: state.tts_playing,
            thinking: state.llm_busy(now),
            moving: state.moving,
            range: match state.range.as_ref().map(|timed| &timed.reading) {
                Some(RangeReading::Measured { cm }) => format!("{cm:.1} cm"),
                Some(RangeReading::BeyondRange { max_cm }) => format!("clear (beyond {max_cm:.0} cm)"),
                Some(RangeReading::Fault { reason }) => format!("fault: {reason}"),
                None => "no reading".to_owned(),
            },
            health,
            degraded: state.degraded.iter().map(|mode| mode.describe().to_owned()).collect(),
            children: seen
                .children
                .iter()
                .map(|(child, row)| ChildLine { name: child.name(), row: row.clone() })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use botronka_bus::{Bus, DegradedMode, Emotion, Identity, Trust};

    use super::*;

    #[test]
    fn the_live_view_follows_the_state_the_screen_and_the_children() {
        let bus = Bus::new(64, RuntimeState::default());
        let mut seen = Seen::new(&[Source::Vision, Source::Motion]);
        let observe = |seen: &mut Seen, source, event| seen.observe(&bus.publish(source, event));
        let anna = Identity {
            face_present: true,
            name: Some("anna".into()),
            trust: Trust::Friend,
            stable: true,
            ..Identity::nobody()
        };
        let screen = Screen { emotion: Emotion::Greeting, subtitle: "HI ANNA".into(), mic_on: true };
        assert!(observe(&mut seen, Source::Display, Event::ScreenShown(screen)));
        observe(&mut seen, Source::Motion, Event::MotionChanged { moving: true });
        observe(&mut seen, Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 42.0 } });
        let failure = Event::ActorFailed { child: Source::Vision, error: "camera lost".into(), panicked: false };
        assert!(observe(&mut seen, Source::Supervisor, failure));
        observe(
            &mut seen,
            Source::Supervisor,
            Event::ActorRestarted { child: Source::Vision, restart: 1, after_ms: 500 },
        );
        observe(&mut seen, Source::Supervisor, Event::DegradedEntered { mode: DegradedMode::NoBuzzer });
        assert!(!observe(&mut seen, Source::Vision, Event::IdentityObserved(anna)), "in the state, not seen here");
        let view = LiveView::of(&bus.snapshot(), &seen, bus.since_start());
        assert_eq!((view.emotion.as_str(), view.subtitle.as_str(), view.mic_on), ("GREETING", "HI ANNA", true));
        assert_eq!(view.in_view, InView { face: true, person: Some("anna".into()), trust: "FRIEND".into(), faces: 0 });
        assert!(view.moving);
        assert_eq!(view.range, "42.0 cm");
        assert_eq!(view.degraded, ["no buzzer: patterns are not played"]);
        let vision = &view.children.iter().find(|line| line.name == "vision").unwrap().row;
        assert_eq!(vision, &ChildRow { running: false, restarts: 1, failure: Some("camera lost".into()) });
        observe(&mut seen, Source::Supervisor, Event::ActorStarted { child: Source::Vision });
        let view = LiveView::of(&bus.snapshot(), &seen, bus.since_start());
        let vision = &view.children.iter().find(|line| line.name == "vision").unwrap().row;
        assert_eq!(vision, &ChildRow { running: true, restarts: 1, failure: None });
    }
}
