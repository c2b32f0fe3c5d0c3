//! The front range finder loop.

use std::collections::VecDeque;
use std::time::Duration;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::{ActorContext, Event, RangeReading, Source};
use botronka_hal::RangeFinder;
use serde::{Deserialize, Serialize};
use tokio::time::MissedTickBehavior;

/// `[perception.range]`: the HC-SR04 ultrasonic sensor at the front of the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeConfig {
    /// BCM pin of the trigger.
    pub trigger_pin: u8,
    /// BCM pin of the echo (through a voltage divider).
    pub echo_pin: u8,
    /// One published reading per period, seconds.
    pub sensor_period_s: Seconds,
    /// Farther than this reads as "beyond range", cm.
    pub max_distance_cm: f32,
    /// Readings in the median filter.
    pub median_window: u32,
    /// This many pings in a row without an echo are a sensor fault (fewer are skipped).
    pub fault_after_pings: u32,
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
        check.seconds("sensor_period_s", self.sensor_period_s, 0.02..=1.0);
        check.range("max_distance_cm", self.max_distance_cm, 20.0..=400.0);
        check.range("median_window", self.median_window, 1..=15);
        check.range("fault_after_pings", self.fault_after_pings, 1..=20);
        check.range("echo_timeout_ms", self.echo_timeout_ms, 5.0..=100.0);
        check.range("speed_of_sound_m_s", self.speed_of_sound_m_s, 300.0..=400.0);
    }
}

impl RangeConfig {
    /// `sensor_period_s` as a duration: the period of both the pings and the published readings.
    pub fn period(&self) -> Duration {
        self.sensor_period_s.duration()
    }
}

/// Publishes one filtered `DistanceMeasured` per sensor period until shutdown (none for a period
/// whose ping got no echo, until `fault_after_pings` in a row make it a fault). A period without a
/// new measurement, or with one older than a period, counts as a ping without an echo: a stalled
/// sensor becomes a fault instead of its last reading being published as fresh.
pub async fn run(ctx: ActorContext, config: &RangeConfig, mut sensor: Box<dyn RangeFinder>) -> Result<(), RangeError> {
    let mut filter = RangeFilter::new(config);
    let period = config.period();
    let mut ticks = tokio::time::interval(period);
    ticks.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            _ = ticks.tick() => {
                ctx.heartbeat.beat();
                let raw = match sensor.read() {
                    Some(sample) if sample.age <= period => sample.reading,
                    _ => RangeReading::Fault { reason: STALLED.into() },
                };
                if let Some(reading) = filter.push(raw) {
                    ctx.bus.publish(Source::Range, Event::DistanceMeasured { reading });
                }
            }
        }
    }
}

/// The fault of a range finder that has stopped handing out new measurements.
pub const STALLED: &str = "the range finder has stopped measuring";

/// A median over the last readings that never hides danger: a closer new reading is reported at
/// once (a spike towards "far", a missed echo, is what the median removes). A single ping without an
/// echo is skipped; `fault_after` of them in a row are reported as a fault.
#[derive(Clone, Debug)]
pub struct RangeFilter {
    window: VecDeque<f32>,
    size: usize,
    max_cm: f32,
    fault_after: u32,
    faults_in_a_row: u32,
}

impl RangeFilter {
    /// An empty filter with the `median_window`, `max_distance_cm` and `fault_after_pings` of `config`.
    pub fn new(config: &RangeConfig) -> RangeFilter {
        let size = usize::try_from(config.median_window.max(1)).unwrap_or(1);
        RangeFilter {
            window: VecDeque::with_capacity(size),
            size,
            max_cm: config.max_distance_cm,
            fault_after: config.fault_after_pings.max(1),
            faults_in_a_row: 0,
        }
    }

    /// Adds a raw reading and returns the one to publish, if any.
    pub fn push(&mut self, raw: RangeReading) -> Option<RangeReading> {
        let cm = match raw {
            RangeReading::Fault { .. } => {
                self.faults_in_a_row += 1;
                if self.faults_in_a_row >= self.fault_after {
                    self.window.clear();
                    return Some(raw);
                }
                return None;
            }
            RangeReading::Measured { cm } => cm.clamp(0.0, self.max_cm),
            RangeReading::BeyondRange { .. } => self.max_cm,
        };
        self.faults_in_a_row = 0;
        if self.window.len() == self.size {
            self.window.pop_front();
        }
        self.window.push_back(cm);
        let mut sorted: Vec<f32> = self.window.iter().copied().collect();
        sorted.sort_by(f32::total_cmp);
        let filtered = sorted[sorted.len() / 2].min(cm);
        Some(if filtered >= self.max_cm {
            RangeReading::BeyondRange { max_cm: self.max_cm }
        } else {
            RangeReading::Measured { cm: filtered }
        })
    }
}

/// Why the range loop stopped.
#[derive(Debug, thiserror::Error)]
pub enum RangeError {
    /// The GPIO pins could not be claimed or the measuring thread not started; the message says why.
    #[error("range finder unavailable: {0}")]
    Unavailable(String),
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use botronka_bus::{Bus, Delivery, RuntimeState};
    use botronka_hal::RangeSample;
    use tokio_util::sync::CancellationToken;

    struct Fixed(f32);

    impl RangeFinder for Fixed {
        fn read(&mut self) -> Option<RangeSample> {
            Some(RangeSample { reading: RangeReading::Measured { cm: self.0 }, age: Duration::ZERO })
        }
    }

    /// Measures `good` times, then never again (a stalled measuring thread).
    struct Stalls {
        good: u32,
    }

    impl RangeFinder for Stalls {
        fn read(&mut self) -> Option<RangeSample> {
            self.good = self.good.checked_sub(1)?;
            Some(RangeSample { reading: RangeReading::Measured { cm: 80.0 }, age: Duration::from_millis(3) })
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_sensor_that_stops_measuring_becomes_a_fault_after_fault_after_pings_periods() {
        let bus = Bus::new(64, RuntimeState::default());
        let mut probe = bus.subscribe("probe");
        let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
        tokio::spawn(async move { run(ctx, &config(), Box::new(Stalls { good: 2 })).await });
        let mut seen = Vec::new();
        while seen.len() < 3 {
            if let Some(Delivery::Event(envelope)) = probe.recv().await
                && let Event::DistanceMeasured { reading } = &envelope.event
            {
                seen.push((envelope.mono_us, reading.clone()));
            }
        }
        assert_eq!(seen[0], (0, measured(80.0)));
        assert_eq!(seen[1], (100_000, measured(80.0)));
        // Periods 2, 3 and 4 bring nothing new: the third of them is the fault.
        assert_eq!(seen[2], (400_000, RangeReading::Fault { reason: STALLED.into() }));
    }

    pub(crate) fn config() -> RangeConfig {
        RangeConfig {
            trigger_pin: 24,
            echo_pin: 23,
            sensor_period_s: Seconds::new(0.1),
            max_distance_cm: 300.0,
            median_window: 3,
            fault_after_pings: 3,
            echo_timeout_ms: 38.0,
            speed_of_sound_m_s: 343.26,
        }
    }

    fn measured(cm: f32) -> RangeReading {
        RangeReading::Measured { cm }
    }

    #[test]
    fn the_filter_removes_far_spikes_but_reports_closer_readings_at_once() {
        let mut filter = RangeFilter::new(&config());
        let beyond = RangeReading::BeyondRange { max_cm: 300.0 };
        assert_eq!(filter.push(measured(100.0)), Some(measured(100.0)));
        assert_eq!(filter.push(measured(98.0)), Some(measured(98.0)));
        assert_eq!(filter.push(beyond.clone()), Some(measured(100.0)), "a missed echo is a far spike");
        assert_eq!(filter.push(measured(40.0)), Some(measured(40.0)), "closer is reported at once");
        let mut free = RangeFilter::new(&config());
        for _ in 0..3 {
            free.push(beyond.clone());
        }
        assert_eq!(free.push(beyond.clone()), Some(beyond));
    }

    #[test]
    fn single_pings_without_echo_are_skipped_and_a_run_of_them_is_a_fault() {
        let mut filter = RangeFilter::new(&config());
        let fault = RangeReading::Fault { reason: "no echo".into() };
        filter.push(measured(100.0));
        assert_eq!(filter.push(fault.clone()), None);
        assert_eq!(filter.push(fault.clone()), None);
        assert_eq!(filter.push(measured(99.0)), Some(measured(99.0)), "an echo resets the count");
        assert_eq!(filter.push(fault.clone()), None);
        assert_eq!(filter.push(fault.clone()), None);
        assert_eq!(filter.push(fault.clone()), Some(fault.clone()), "the third in a row is a fault");
        assert_eq!(filter.push(fault.clone()), Some(fault));
    }

    #[tokio::test(start_paused = true)]
    async fn publishes_one_reading_per_period() {
        let bus = Bus::new(64, RuntimeState::default());
        let mut probe = bus.subscribe("probe");
        let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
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
