//! Wiring: the nine supervised children, built from the settings and a set of devices.

use std::sync::Arc;

use botronka_actuation::run_motion;
use botronka_audio::{run_audio_io, run_stt, run_tts};
use botronka_bus::{ActorContext, DegradedMode, RuntimeState, Source, StateLimits};
use botronka_cognition::run_agent;
use botronka_feedback::{run_buzzer, run_display};
use botronka_hal::sim::{SimRangeFinder, SimWheels, SimWorld};
use botronka_hal::{HalError, RangeFinder, WheelCommand, Wheels};
use botronka_perception::{range, vision};

use crate::settings::Settings;
use crate::supervisor::{ChildError, ChildSpec, SafeStop};

/// Opens a device afresh; called again whenever its child restarts.
pub type Open<T> = Arc<dyn Fn() -> Result<T, HalError> + Send + Sync>;

/// The hardware (or its simulation) the children drive.
#[derive(Clone)]
pub struct Devices {
    pub wheels: Open<Box<dyn Wheels>>,
    pub range_finder: Open<Box<dyn RangeFinder>>,
    /// Stops the motors by the shortest path (escalation, `safe-stop`).
    pub safe_stop: SafeStop,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Devices").finish_non_exhaustive()
    }
}

impl Devices {
    /// Devices that live in the simulated world.
    pub fn simulated(world: &Arc<SimWorld>) -> Devices {
        let wheels_world = Arc::clone(world);
        let range_world = Arc::clone(world);
        let stop_world = Arc::clone(world);
        Devices {
            wheels: Arc::new(move || Ok(Box::new(SimWheels::new(Arc::clone(&wheels_world))) as Box<dyn Wheels>)),
            range_finder: Arc::new(move || {
                Ok(Box::new(SimRangeFinder::new(Arc::clone(&range_world))) as Box<dyn RangeFinder>)
            }),
            safe_stop: Arc::new(move || stop_world.command_wheels(WheelCommand::Stop)),
        }
    }
}

/// The initial runtime state for these settings.
pub fn initial_state(settings: &Settings) -> RuntimeState {
    let thinking_timeout = std::time::Duration::from_secs_f64(settings.cognition.agent.turn_deadline_s);
    RuntimeState::new(StateLimits { thinking_timeout })
}

/// The nine children in start order: motion and the range finder are critical, the others degrade.
pub fn children(settings: &Arc<Settings>, devices: &Devices) -> Vec<ChildSpec> {
    let range = {
        let (settings, open) = (Arc::clone(settings), Arc::clone(&devices.range_finder));
        ChildSpec::new(Source::Range, move |ctx: ActorContext| {
            let (settings, open) = (Arc::clone(&settings), Arc::clone(&open));
            async move {
                range::run(ctx, &settings.perception.range, open()?)
                    .await
                    .map_err(ChildError::from)
            }
        })
        .critical()
    };
    let motion = {
        let (settings, open) = (Arc::clone(settings), Arc::clone(&devices.wheels));
        ChildSpec::new(Source::Motion, move |ctx: ActorContext| {
            let (settings, open) = (Arc::clone(&settings), Arc::clone(&open));
            async move {
                run_motion(ctx, &settings.actuation.motion, open()?)
                    .await
                    .map_err(ChildError::from)
            }
        })
        .critical()
    };
    vec![
        range,
        child(settings, Source::Buzzer, DegradedMode::NoBuzzer, |ctx, s| async move {
            run_buzzer(ctx, &s.feedback.buzzer).await
        }),
        child(
            settings,
            Source::Display,
            DegradedMode::NoDisplay,
            |ctx, s| async move { run_display(ctx, &s.feedback.display).await },
        ),
        child(settings, Source::Vision, DegradedMode::NoVision, |ctx, s| async move {
            vision::run(ctx, &s.perception.vision).await
        }),
        child(
            settings,
            Source::AudioIo,
            DegradedMode::NoHearing,
            |ctx, s| async move { run_audio_io(ctx, &s.audio).await },
        ),
        child(settings, Source::Stt, DegradedMode::NoHearing, |ctx, s| async move {
            run_stt(ctx, &s.audio.stt).await
        }),
        child(settings, Source::Agent, DegradedMode::NoAgent, |ctx, s| async move {
            run_agent(ctx, &s.cognition).await
        }),
        child(settings, Source::Tts, DegradedMode::NoVoice, |ctx, s| async move {
            run_tts(ctx, &s.audio.tts).await
        }),
        motion,
    ]
}

/// A non-critical child that needs only the settings.
fn child<F, Fut, E>(settings: &Arc<Settings>, id: Source, mode: DegradedMode, run: F) -> ChildSpec
where
    F: Fn(ActorContext, Arc<Settings>) -> Fut + Send + Sync + Copy + 'static,
    Fut: Future<Output = Result<(), E>> + Send,
    E: Into<ChildError> + 'static,
{
    let settings = Arc::clone(settings);
    ChildSpec::new(id, move |ctx: ActorContext| {
        let settings = Arc::clone(&settings);
        async move { run(ctx, Arc::clone(&settings)).await }
    })
    .degrades_to(mode)
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_hal::sim::SimConfig;

    #[test]
    fn the_nine_children_start_in_order_with_motion_and_range_critical() {
        let settings = Arc::new(
            crate::settings::load(None, &crate::settings::Environ::default())
                .expect("defaults load")
                .settings,
        );
        let world = Arc::new(SimWorld::new(
            tokio::time::Instant::now(),
            SimConfig::default(),
            Vec::new(),
        ));
        let children = children(&settings, &Devices::simulated(&world));
        let ids: Vec<Source> = children.iter().map(|child| child.id).collect();
        assert_eq!(ids, Source::CHILDREN);
        for child in &children {
            let critical = matches!(child.id, Source::Motion | Source::Range);
            assert_eq!(child.critical, critical, "{}", child.id);
            assert_eq!(
                child.degraded.is_none(),
                critical,
                "{} has a degraded mode unless critical",
                child.id
            );
        }
    }
}
