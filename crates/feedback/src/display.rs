//! The display child: events in, the emotion machine, a frame out whenever the screen changes.

use std::time::Duration;

use botronka_bus::{ActorContext, AudioMode, Delivery, Event, RangeReading, RuntimeState, Screen, Source};
use botronka_hal::Display;
use tokio::time::sleep_until;

use crate::emotion::{EmotionCore, EmotionRules, InView};
use crate::face::{glyph, render};
use crate::{DisplayConfig, FeedbackError};

/// The subtitle while the range finder reports a fault.
pub(crate) const RANGE_FAULT: &str = "RANGE FAULT";

/// The subtitle line: a health warning and the missing parts first, then the front distance (or
/// RANGE FAULT), then who is in view and their trust as the display shows them.
pub fn subtitle(state: &RuntimeState, in_view: Option<&InView>) -> String {
    let mut parts: Vec<String> = state.health.warning.iter().cloned().collect();
    parts.extend(state.missing.iter().map(|part| part.subtitle().to_owned()));
    match state.range.as_ref().map(|range| &range.reading) {
        Some(RangeReading::Fault { .. }) => parts.push(RANGE_FAULT.into()),
        Some(reading) => parts.extend(reading.cm().map(|cm| format!("{cm:.0}cm"))),
        None => {}
    }
    if let Some(seen) = in_view {
        parts.push(seen.name.clone().unwrap_or_else(|| "UNKNOWN".into()));
        parts.push(seen.trust.as_str().to_owned());
    }
    parts.join(" ")
}

impl EmotionRules {
    /// The emotion timers of `[feedback.display]`, seconds turned into durations.
    pub fn from_config(config: &DisplayConfig) -> EmotionRules {
        EmotionRules {
            lonely_after: config.lonely_after_s.duration(),
            stuck_distance_cm: config.stuck_distance_cm,
            stuck_after: config.stuck_after_s.duration(),
            greeting_show: config.greeting_show_s.duration(),
            sleepy_after: config.sleepy_after_s.duration(),
        }
    }
}

/// Runs the display until shutdown.
pub async fn run_display(
    ctx: ActorContext,
    config: &DisplayConfig,
    mut panel: Box<dyn Display>,
) -> Result<(), FeedbackError> {
    let started = ctx.bus.started();
    let mut core = EmotionCore::new(EmotionRules::from_config(config), ctx.bus.since_start());
    let mut events = ctx.bus.subscribe("display");
    let state = ctx.bus.watch_state();
    // A restarted display rebuilds its view from the state.
    resync(&mut core, &state.borrow(), ctx.bus.since_start());
    let mut shown: Option<Screen> = None;
    loop {
        let now = ctx.bus.since_start();
        let snapshot = state.borrow().clone();
        let screen = Screen {
            emotion: core.emotion(now),
            subtitle: subtitle(&snapshot, core.in_view()),
            mic_on: snapshot.mode_at(now) == AudioMode::Listening,
        };
        if shown.as_ref() != Some(&screen) {
            panel.show(&render(&screen)).map_err(FeedbackError::Display)?;
            if shown.as_ref().map(|previous| previous.emotion) != Some(screen.emotion) {
                tracing::info!(emotion = %screen.emotion, face = glyph(screen.emotion), subtitle = %screen.subtitle, "display");
                ctx.bus.publish(Source::Display, Event::EmotionShown { emotion: screen.emotion });
            }
            ctx.bus.publish(Source::Display, Event::ScreenShown(screen.clone()));
            shown = Some(screen);
        }
        let wake = core.next_change(now).map(|at| started + at);
        tokio::select! {
            () = ctx.shutdown.cancelled() => break,
            delivery = events.recv() => match delivery {
                Some(Delivery::Event(envelope)) => core.observe(envelope.since_start(), envelope.source, &envelope.event),
                Some(Delivery::Resync { state, .. }) => resync(&mut core, &state, ctx.bus.since_start()),
                None => break,
            },
            () = sleep_until(wake.unwrap_or_else(tokio::time::Instant::now)), if wake.is_some() => {}
        }
    }
    Ok(())
}

/// Feeds the machine what the state knows: who is in view, the range and the missing parts (a
/// restarted display, and `botronka replay`).
pub fn resync(core: &mut EmotionCore, state: &RuntimeState, now: Duration) {
    let in_view = state.face_present.then(|| InView { name: state.person.clone(), trust: state.trust });
    core.see(now, in_view, false);
    if let Some(range) = &state.range {
        core.observe(now, Source::Range, &Event::DistanceMeasured { reading: range.reading.clone() });
    }
    for part in &state.missing {
        core.observe(now, Source::Supervisor, &Event::PartMissing { part: *part, file: String::new() });
    }
}
