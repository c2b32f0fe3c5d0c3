//! The buzzer child: every pattern as on/off steps, played on its own task so the bus is never
//! blocked (patterns played on the event dispatcher would hold up a stop by as much as 10.5 s).
//!
//! Patterns queue in arrival order (at most [`QUEUE`]; more are dropped with a warning).
//! `BuzzerChanged { active: true }` is published before the first step and `false` after the queue
//! runs dry, so the state store mutes the microphone exactly while it sounds. The too-close warning
//! plays once when something comes closer than `too_close_cm`, and again only after it has moved
//! away past `too_close_cm` + [`TOO_CLOSE_HYSTERESIS_CM`] (a warning lasts longer than a sensor
//! period, so one for every reading would queue up and fall behind).

use std::collections::VecDeque;
use std::time::Duration;

use botronka_bus::{ActorContext, BeepPattern, Delivery, Event, RangeReading, Source};
use botronka_hal::{Buzzer, HalError};
use embedded_hal::digital::{OutputPin, PinState};
use tokio::time::{Instant, sleep_until};

use crate::{BuzzerConfig, FeedbackError};

/// Patterns waiting at most.
pub(crate) const QUEUE: usize = 8;
/// How far past the warning distance something must move before the warning can sound again.
pub(crate) const TOO_CLOSE_HYSTERESIS_CM: f32 = 2.0;

/// A pattern as (on, how long) steps. Each pattern has its own rhythm, so the people around the
/// robot can tell by ear what it means.
pub fn timeline(pattern: &BeepPattern) -> Vec<(bool, Duration)> {
    let ms = Duration::from_millis;
    let chirps = |count: u32, on: Duration, off: Duration| -> Vec<(bool, Duration)> {
        (0..count.max(1)).flat_map(|_| [(true, on), (false, off)]).collect()
    };
    match pattern {
        BeepPattern::Chirp { on_s } => {
            vec![(true, Duration::try_from_secs_f64(*on_s).unwrap_or(ms(80))), (false, Duration::ZERO)]
        }
        BeepPattern::Stuck => chirps(3, ms(60), ms(60)),
        BeepPattern::Error => vec![(true, ms(350)), (false, ms(150)), (true, ms(350)), (false, Duration::ZERO)],
        BeepPattern::TooClose => chirps(6, ms(30), ms(30)),
        BeepPattern::Countdown { steps, interval_s } => {
            let gap = Duration::try_from_secs_f64(interval_s.max(0.05)).unwrap_or(ms(50));
            chirps(*steps, ms(90), gap)
        }
    }
}

/// An active buzzer on a GPIO output, switched through a transistor.
#[derive(Debug)]
pub struct GpioBuzzer<P> {
    pin: P,
}

impl<P: OutputPin> GpioBuzzer<P> {
    /// Takes the pin and silences it.
    pub fn new(mut pin: P) -> Result<GpioBuzzer<P>, HalError> {
        pin.set_low().map_err(buzzer_error)?;
        Ok(GpioBuzzer { pin })
    }
}

impl<P: OutputPin + Send> Buzzer for GpioBuzzer<P> {
    fn set(&mut self, on: bool) -> Result<(), HalError> {
        self.pin.set_state(PinState::from(on)).map_err(buzzer_error)
    }
}

fn buzzer_error(error: impl std::fmt::Debug) -> HalError {
    HalError::pin("buzzer", "its pin", &error)
}

/// Silences the buzzer however the child ends.
struct SilenceOnDrop(Box<dyn Buzzer>);

impl Drop for SilenceOnDrop {
    fn drop(&mut self) {
        if let Err(error) = self.0.set(false) {
            tracing::warn!(%error, "could not silence the buzzer");
        }
    }
}

/// Runs the buzzer until shutdown.
pub async fn run_buzzer(
    ctx: ActorContext,
    config: &BuzzerConfig,
    buzzer: Box<dyn Buzzer>,
) -> Result<(), FeedbackError> {
    let mut buzzer = SilenceOnDrop(buzzer);
    buzzer.0.set(false).map_err(FeedbackError::Buzzer)?;
    let mut events = ctx.bus.subscribe("buzzer");
    let mut queue: VecDeque<BeepPattern> = VecDeque::new();
    let mut steps: VecDeque<(bool, Duration)> = VecDeque::new();
    let mut next_step: Option<Instant> = None;
    let mut armed = true;
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => break,
            delivery = events.recv() => {
                let pattern = match delivery {
                    Some(Delivery::Event(envelope)) => match &envelope.event {
                        Event::Beep { pattern } => Some(pattern.clone()),
                        Event::DistanceMeasured { reading: RangeReading::Measured { cm } } => {
                            let warn = armed && *cm < config.too_close_cm;
                            if warn {
                                armed = false;
                            } else if *cm >= config.too_close_cm + TOO_CLOSE_HYSTERESIS_CM {
                                armed = true;
                            }
                            warn.then_some(BeepPattern::TooClose)
                        }
                        Event::DistanceMeasured { reading: RangeReading::BeyondRange { .. } } => {
                            armed = true;
                            None
                        }
                        _ => None,
                    },
                    Some(Delivery::Resync { .. }) => None,
                    None => break,
                };
                let Some(pattern) = pattern else { continue };
                if queue.len() >= QUEUE {
                    tracing::warn!(?pattern, "buzzer queue full; pattern dropped");
                    continue;
                }
                queue.push_back(pattern);
                if next_step.is_none() {
                    ctx.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: true });
                    next_step = Some(Instant::now());
                }
            }
            () = sleep_until(next_step.unwrap_or_else(Instant::now)), if next_step.is_some() => {
                if steps.is_empty()
                    && let Some(pattern) = queue.pop_front() {
                        steps.extend(timeline(&pattern));
                    }
                match steps.pop_front() {
                    Some((on, duration)) => {
                        buzzer.0.set(on).map_err(FeedbackError::Buzzer)?;
                        next_step = Some(Instant::now() + duration);
                    }
                    None => {
                        buzzer.0.set(false).map_err(FeedbackError::Buzzer)?;
                        next_step = None;
                        ctx.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: false });
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(pattern: &BeepPattern) -> Duration {
        timeline(pattern).iter().map(|(_, duration)| *duration).sum()
    }

    #[test]
    fn the_originals_patterns() {
        let ms = Duration::from_millis;
        assert_eq!(total(&BeepPattern::TooClose), ms(360));
        assert_eq!(total(&BeepPattern::Countdown { steps: 3, interval_s: 0.6 }), ms(2070));
        assert_eq!(total(&BeepPattern::Countdown { steps: 1, interval_s: 0.05 }), ms(140), "the wake acknowledgement");
        assert_eq!(
            total(&BeepPattern::Countdown { steps: 0, interval_s: 0.0 }),
            ms(140),
            "at least one step, 50 ms apart"
        );
        assert_eq!(total(&BeepPattern::Stuck), ms(360));
        assert_eq!(total(&BeepPattern::Error), ms(850));
        assert_eq!(timeline(&BeepPattern::Chirp { on_s: 0.08 }), [(true, ms(80)), (false, Duration::ZERO)]);
    }

    #[test]
    fn the_gpio_buzzer_switches_its_pin() {
        use embedded_hal_mock::eh1::digital::{Mock, State, Transaction};
        let mut pin =
            Mock::new(&[Transaction::set(State::Low), Transaction::set(State::High), Transaction::set(State::Low)]);
        let mut buzzer = GpioBuzzer::new(pin.clone()).expect("silenced");
        buzzer.set(true).expect("on");
        buzzer.set(false).expect("off");
        pin.done();
    }
}
