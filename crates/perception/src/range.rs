//! The front range finder loop.

use std::time::Duration;

use botronka_bus::config::{Checker, Validate};
use botronka_bus::{ActorContext, Event, Source};
use botronka_hal::RangeFinder;
use serde::{Deserialize, Serialize};
use tokio::time::MissedTickBehavior;

/// `[perception.range]`: the HC-SR04 ultrasonic sensor (seed §13).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeConfig {
    /// BCM pin of the trigger.
    pub trigger_pin: u8,
    /// BCM pin of the echo (through a voltage divider).
    pub echo_pin: u8,
    /// One published reading per period, seconds.
    pub sensor_period_s: f64,
    /// Farther than this reads as "beyond range", cm.
    pub max_distance_cm: f32,
    /// Readings in the median filter.
    pub median_window: u32,
    /// An echo longer than this means nothing is within range, ms.
    pub echo_timeout_ms: f64,
    /// Speed of sound used to convert echo time to distance, m/s.
    pub speed_of_sound_m_s: f64,
}

impl Validate for RangeConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("trigger_pin", self.trigger_pin, 0..=27);
        check.range("echo_pin", self.echo_pin, 0..=27);
        check.require("echo_pin", self.echo_pin != self.trigger_pin, || {
            format!("{} is also the trigger pin: expected two different pins", self.echo_pin)
        });
        check.range("sensor_period_s", self.sensor_period_s, 0.02..=1.0);
        check.range("max_distance_cm", self.max_distance_cm, 20.0..=400.0);
        check.range("median_window", self.median_window, 1..=15);
        check.range("echo_timeout_ms", self.echo_timeout_ms, 5.0..=100.0);
        check.range("speed_of_sound_m_s", self.speed_of_sound_m_s, 300.0..=400.0);
    }
}

impl RangeConfig {
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.sensor_period_s)
    }
}

/// Publishes one `DistanceMeasured` per sensor period until shutdown.
pub async fn run(ctx: ActorContext, config: &RangeConfig, mut sensor: Box<dyn RangeFinder>) -> Result<(), RangeError> {
    let mut ticks = tokio::time::interval(config.period());
    ticks.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            _ = ticks.tick() => {
                let reading = sensor.read();
                ctx.bus.publish(Source::Range, Event::DistanceMeasured { reading });
            }
        }
    }
}

/// Why the range loop stopped.
#[derive(Debug, thiserror::Error)]
pub enum RangeError {
    #[error("range finder unavailable: {0}")]
    Unavailable(String),
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::{Bus, Delivery, RangeReading, RuntimeState};
    use tokio_util::sync::CancellationToken;

    struct Fixed(f32);

    impl RangeFinder for Fixed {
        fn read(&mut self) -> RangeReading {
            RangeReading::Measured { cm: self.0 }
        }
    }

    fn config() -> RangeConfig {
        RangeConfig {
            trigger_pin: 24,
            echo_pin: 23,
            sensor_period_s: 0.1,
            max_distance_cm: 300.0,
            median_window: 3,
            echo_timeout_ms: 38.0,
            speed_of_sound_m_s: 343.26,
        }
    }

    #[tokio::test(start_paused = true)]
    async fn publishes_one_reading_per_period() {
        let bus = Bus::new(64, RuntimeState::default());
        let mut probe = bus.subscribe("probe");
        let ctx = ActorContext {
            bus: bus.clone(),
            shutdown: CancellationToken::new(),
        };
        let shutdown = ctx.shutdown.clone();
        let task = tokio::spawn(async move { run(ctx, &config(), Box::new(Fixed(42.0))).await });
        let mut stamps = Vec::new();
        while stamps.len() < 4 {
            if let Some(Delivery::Event(envelope)) = probe.recv().await {
                stamps.push(envelope.mono_us);
            }
        }
        assert_eq!(stamps, [0, 100_000, 200_000, 300_000]);
        shutdown.cancel();
        task.await.expect("joined").expect("clean shutdown");
    }
}
