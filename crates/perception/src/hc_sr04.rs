//! The HC-SR04 ultrasonic sensor: trigger/echo timing on its own thread.
//!
//! Each period the thread raises the trigger for 10 µs, waits for the echo to rise, and times how
//! long it stays high. An echo that never rises is a fault (wiring or a dead sensor); one that stays
//! high past `echo_timeout_ms` means nothing is within range. [`RangeFinder::read`](botronka_hal::RangeFinder::read) returns the latest
//! measurement without blocking.

use std::time::Duration;

use botronka_bus::RangeReading;

use crate::range::RangeConfig;

/// How long to wait for the echo line to rise after the trigger.
pub const ECHO_RISE_TIMEOUT: Duration = Duration::from_millis(25);

/// Turns one ping's timing into a reading: `high` is how long the echo stayed high, `None` if it never rose.
pub fn reading_from_echo(high: Option<Duration>, config: &RangeConfig) -> RangeReading {
    let Some(high) = high else {
        return RangeReading::Fault { reason: "no echo: check the sensor's wiring and power".into() };
    };
    let max_cm = config.max_distance_cm;
    if high.as_secs_f64() * 1000.0 > config.echo_timeout_ms {
        return RangeReading::BeyondRange { max_cm };
    }
    let cm = high.as_secs_f64() * config.speed_of_sound_m_s * 100.0 / 2.0;
    if cm > f64::from(max_cm) { RangeReading::BeyondRange { max_cm } } else { RangeReading::Measured { cm: cm as f32 } }
}

#[cfg(feature = "rpi")]
pub use device::HcSr04;

#[cfg(feature = "rpi")]
mod device {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex, PoisonError};
    use std::thread::JoinHandle;
    use std::time::{Duration, Instant};

    use botronka_bus::RangeReading;
    use botronka_hal::RangeFinder;
    use rppal::gpio::{Gpio, InputPin, OutputPin};

    use super::{ECHO_RISE_TIMEOUT, reading_from_echo};
    use crate::range::{RangeConfig, RangeError};

    /// The sensor and its measuring thread.
    #[derive(Debug)]
    pub struct HcSr04 {
        latest: Arc<Mutex<RangeReading>>,
        running: Arc<AtomicBool>,
        thread: Option<JoinHandle<()>>,
    }

    impl HcSr04 {
        /// Claims the trigger and echo pins and starts measuring.
        pub fn open(config: &RangeConfig) -> Result<HcSr04, RangeError> {
            let unavailable = |error: rppal::gpio::Error| RangeError::Unavailable(error.to_string());
            let gpio = Gpio::new().map_err(unavailable)?;
            let trigger = gpio.get(config.trigger_pin).map_err(unavailable)?.into_output_low();
            let echo = gpio.get(config.echo_pin).map_err(unavailable)?.into_input();
            let latest = Arc::new(Mutex::new(RangeReading::Fault { reason: "no measurement yet".into() }));
            let running = Arc::new(AtomicBool::new(true));
            let thread = {
                let (latest, running, config) = (Arc::clone(&latest), Arc::clone(&running), config.clone());
                std::thread::Builder::new()
                    .name("hc-sr04".into())
                    .spawn(move || measure(trigger, echo, &config, &latest, &running))
                    .map_err(|error| RangeError::Unavailable(error.to_string()))?
            };
            Ok(HcSr04 { latest, running, thread: Some(thread) })
        }
    }

    impl RangeFinder for HcSr04 {
        fn read(&mut self) -> RangeReading {
            self.latest.lock().unwrap_or_else(PoisonError::into_inner).clone()
        }
    }

    impl Drop for HcSr04 {
        fn drop(&mut self) {
            self.running.store(false, Ordering::Relaxed);
            if let Some(thread) = self.thread.take() {
                let _ = thread.join();
            }
        }
    }

    // Echo timing needs the wall clock of this thread, not tokio's.
    #[allow(clippy::disallowed_methods)]
    fn measure(
        mut trigger: OutputPin,
        echo: InputPin,
        config: &RangeConfig,
        latest: &Mutex<RangeReading>,
        running: &AtomicBool,
    ) {
        let period = config.period();
        let give_up = Duration::from_secs_f64(config.echo_timeout_ms / 1000.0) + Duration::from_millis(5);
        while running.load(Ordering::Relaxed) {
            let started = Instant::now();
            trigger.set_high();
            spin_for(Duration::from_micros(10));
            trigger.set_low();
            let high = wait_for(&echo, true, ECHO_RISE_TIMEOUT)
                .map(|rose| wait_for(&echo, false, give_up).map_or(give_up, |fell| fell.duration_since(rose)));
            *latest.lock().unwrap_or_else(PoisonError::into_inner) = reading_from_echo(high, config);
            std::thread::sleep(period.saturating_sub(started.elapsed()));
        }
    }

    /// Busy-waits until the echo pin reaches `high`, up to `limit`; returns when it did.
    #[allow(clippy::disallowed_methods)]
    fn wait_for(echo: &InputPin, high: bool, limit: Duration) -> Option<Instant> {
        let start = Instant::now();
        while start.elapsed() < limit {
            if echo.is_high() == high {
                return Some(Instant::now());
            }
        }
        None
    }

    #[allow(clippy::disallowed_methods)]
    fn spin_for(duration: Duration) {
        let start = Instant::now();
        while start.elapsed() < duration {
            std::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> RangeConfig {
        crate::range::tests::config()
    }

    #[test]
    fn echo_times_become_distances() {
        // 2.913 ms there and back at 343.26 m/s is 50 cm.
        let RangeReading::Measured { cm } = reading_from_echo(Some(Duration::from_micros(2913)), &config()) else {
            panic!("measured");
        };
        assert!((cm - 50.0).abs() < 0.05, "{cm}");
    }

    #[test]
    fn a_long_echo_is_beyond_range_and_a_missing_one_is_a_fault() {
        assert_eq!(
            reading_from_echo(Some(Duration::from_millis(39)), &config()),
            RangeReading::BeyondRange { max_cm: 300.0 }
        );
        // 20 ms is 343 cm: farther than the 300 cm limit.
        assert_eq!(
            reading_from_echo(Some(Duration::from_millis(20)), &config()),
            RangeReading::BeyondRange { max_cm: 300.0 }
        );
        assert!(matches!(reading_from_echo(None, &config()), RangeReading::Fault { .. }));
    }
}
