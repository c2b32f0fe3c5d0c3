//! The HC-SR04 ultrasonic sensor: trigger/echo timing on its own thread.
//!
//! One ping ([`ping`]), generic over `embedded-hal` pins and an [`EchoClock`], so the code that
//! times rppal pins on the robot is the code the tests run against scripted echoes:
//!
//! ```text
//!  echo low? ──no, within ECHO_SETTLE_TIMEOUT──▶ Fault "stuck high"   (a clone may still hold the last echo)
//!     │yes
//!  trigger high 10 µs, low
//!  echo rises within ECHO_RISE_TIMEOUT? ──no──▶ Fault "no echo"
//!     │yes
//!  echo falls within echo_timeout_ms + ECHO_FALL_MARGIN? ──no──▶ Fault "stuck high"  (never "beyond range")
//!     │yes
//!  high time → distance; longer than echo_timeout_ms or max_distance_cm → BeyondRange
//! ```
//!
//! [`HcSr04`] pings once per sensor period on a thread and keeps the newest result with the moment
//! it was measured. [`RangeFinder::read`] hands out each measurement once, with its age, so a stalled
//! thread produces no new readings and the range child reports it, instead of the last reading
//! being republished as fresh.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use botronka_bus::RangeReading;
use botronka_hal::{RangeFinder, RangeSample};
use embedded_hal::digital::{InputPin, OutputPin};

use crate::range::{RangeConfig, RangeError};

/// How long to wait for the echo line to rise after the trigger.
pub const ECHO_RISE_TIMEOUT: Duration = Duration::from_millis(25);
/// How long the echo line may still be high from the previous ping before triggering.
pub const ECHO_SETTLE_TIMEOUT: Duration = Duration::from_millis(60);
/// How much longer than `echo_timeout_ms` an echo may last before the line counts as stuck.
pub const ECHO_FALL_MARGIN: Duration = Duration::from_millis(5);
/// The trigger pulse.
const TRIGGER_PULSE: Duration = Duration::from_micros(10);

const STUCK_HIGH: &str = "the echo line is stuck high: check the sensor's wiring";

/// A monotonic clock for echo timing, read in busy-wait loops.
pub trait EchoClock {
    /// Time since an arbitrary fixed origin.
    fn now(&mut self) -> Duration;
}

/// The measuring thread's own monotonic clock (tokio's clock does not run on that thread).
#[derive(Debug)]
pub struct ThreadClock {
    origin: std::time::Instant,
}

impl ThreadClock {
    /// A clock whose origin is now.
    // Echo timing needs the wall clock of this thread, not tokio's.
    #[allow(clippy::disallowed_methods)]
    pub fn new() -> ThreadClock {
        ThreadClock { origin: std::time::Instant::now() }
    }
}

impl Default for ThreadClock {
    fn default() -> ThreadClock {
        ThreadClock::new()
    }
}

impl EchoClock for ThreadClock {
    fn now(&mut self) -> Duration {
        self.origin.elapsed()
    }
}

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

/// What went wrong in one ping.
enum PingFault {
    Pin(String),
    StuckHigh,
}

/// One ping on `trigger` and `echo`, timed by `clock`.
pub fn ping<T: OutputPin, E: InputPin, C: EchoClock>(
    trigger: &mut T,
    echo: &mut E,
    clock: &mut C,
    config: &RangeConfig,
) -> RangeReading {
    match try_ping(trigger, echo, clock, config) {
        Ok(high) => reading_from_echo(high, config),
        Err(PingFault::StuckHigh) => RangeReading::Fault { reason: STUCK_HIGH.into() },
        Err(PingFault::Pin(error)) => RangeReading::Fault { reason: format!("GPIO error: {error}") },
    }
}

fn try_ping<T: OutputPin, E: InputPin, C: EchoClock>(
    trigger: &mut T,
    echo: &mut E,
    clock: &mut C,
    config: &RangeConfig,
) -> Result<Option<Duration>, PingFault> {
    let pin = |error: &dyn std::fmt::Debug| PingFault::Pin(format!("{error:?}"));
    wait_for(echo, clock, false, ECHO_SETTLE_TIMEOUT)?.ok_or(PingFault::StuckHigh)?;
    trigger.set_high().map_err(|error| pin(&error))?;
    let start = clock.now();
    while clock.now().saturating_sub(start) < TRIGGER_PULSE {
        std::hint::spin_loop();
    }
    trigger.set_low().map_err(|error| pin(&error))?;
    let Some(rose) = wait_for(echo, clock, true, ECHO_RISE_TIMEOUT)? else {
        return Ok(None);
    };
    let longest = Duration::from_secs_f64(config.echo_timeout_ms / 1000.0) + ECHO_FALL_MARGIN;
    let fell = wait_for(echo, clock, false, longest)?.ok_or(PingFault::StuckHigh)?;
    Ok(Some(fell.saturating_sub(rose)))
}

/// Busy-waits until `echo` reads `high`, up to `limit`; returns the clock when it did.
fn wait_for<E: InputPin, C: EchoClock>(
    echo: &mut E,
    clock: &mut C,
    high: bool,
    limit: Duration,
) -> Result<Option<Duration>, PingFault> {
    let start = clock.now();
    loop {
        let now = clock.now();
        if echo.is_high().map_err(|error| PingFault::Pin(format!("{error:?}")))? == high {
            return Ok(Some(now));
        }
        if now.saturating_sub(start) >= limit {
            return Ok(None);
        }
    }
}

/// The newest measurement and when the thread took it.
#[derive(Debug)]
struct Latest {
    reading: RangeReading,
    measured: Duration,
    /// Counts measurements, so each is handed out once.
    number: u64,
}

/// The sensor and its measuring thread.
#[derive(Debug)]
pub struct HcSr04 {
    latest: Arc<Mutex<Option<Latest>>>,
    served: u64,
    clock: ThreadClock,
    running: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl HcSr04 {
    /// Claims the trigger and echo pins and starts measuring.
    #[cfg(feature = "rpi")]
    pub fn open(config: &RangeConfig) -> Result<HcSr04, RangeError> {
        let unavailable = |error: rppal::gpio::Error| RangeError::Unavailable(error.to_string());
        let gpio = rppal::gpio::Gpio::new().map_err(unavailable)?;
        let trigger = gpio.get(config.trigger_pin).map_err(unavailable)?.into_output_low();
        let echo = gpio.get(config.echo_pin).map_err(unavailable)?.into_input();
        HcSr04::start(trigger, echo, config)
    }

    /// Starts measuring on `trigger` and `echo` once per sensor period.
    pub fn start<T, E>(mut trigger: T, mut echo: E, config: &RangeConfig) -> Result<HcSr04, RangeError>
    where
        T: OutputPin + Send + 'static,
        E: InputPin + Send + 'static,
    {
        let clock = ThreadClock::new();
        let latest: Arc<Mutex<Option<Latest>>> = Arc::new(Mutex::new(None));
        let running = Arc::new(AtomicBool::new(true));
        let thread = {
            let (latest, running, config) = (Arc::clone(&latest), Arc::clone(&running), config.clone());
            let mut clock = ThreadClock { origin: clock.origin };
            std::thread::Builder::new()
                .name("hc-sr04".into())
                .spawn(move || {
                    let period = config.period();
                    let mut number = 0;
                    while running.load(Ordering::Relaxed) {
                        let started = clock.now();
                        let reading = ping(&mut trigger, &mut echo, &mut clock, &config);
                        number += 1;
                        let measured = clock.now();
                        *latest.lock().unwrap_or_else(PoisonError::into_inner) =
                            Some(Latest { reading, measured, number });
                        pause(period.saturating_sub(clock.now().saturating_sub(started)));
                    }
                })
                .map_err(|error| RangeError::Unavailable(error.to_string()))?
        };
        Ok(HcSr04 { latest, served: 0, clock, running, thread: Some(thread) })
    }
}

// The measuring thread paces itself with the thread's clock, not tokio's.
#[allow(clippy::disallowed_methods)]
fn pause(duration: Duration) {
    std::thread::sleep(duration);
}

impl RangeFinder for HcSr04 {
    fn read(&mut self) -> Option<RangeSample> {
        let latest = self.latest.lock().unwrap_or_else(PoisonError::into_inner);
        let newest = latest.as_ref().filter(|latest| latest.number > self.served)?;
        self.served = newest.number;
        Some(RangeSample { reading: newest.reading.clone(), age: self.clock.now().saturating_sub(newest.measured) })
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

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::convert::Infallible;
    use std::rc::Rc;

    use embedded_hal::digital::{ErrorType, InputPin, OutputPin};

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

    /// How the simulated sensor answers a trigger, in µs of the simulated clock.
    #[derive(Clone, Copy, Debug)]
    enum Echo {
        /// High from `after` µs past the trigger's fall, for `high` µs.
        Pulse { after: u64, high: u64 },
        /// Never rises.
        Silent,
        /// Always high.
        StuckHigh,
    }

    /// The wires between the driver and a simulated sensor: a clock that advances 1 µs per reading,
    /// the trigger's last fall, and the echo high from the start until `held_until` (a clone still
    /// holding its previous echo).
    struct Wires {
        now_us: Cell<u64>,
        trigger_high: Cell<bool>,
        trigger_fell_us: Cell<Option<u64>>,
        held_until_us: u64,
        echo: Echo,
    }

    struct Trigger(Rc<Wires>);
    struct EchoLine(Rc<Wires>);
    struct Clock(Rc<Wires>);

    impl ErrorType for Trigger {
        type Error = Infallible;
    }
    impl ErrorType for EchoLine {
        type Error = Infallible;
    }

    impl OutputPin for Trigger {
        fn set_low(&mut self) -> Result<(), Infallible> {
            if self.0.trigger_high.replace(false) {
                self.0.trigger_fell_us.set(Some(self.0.now_us.get()));
            }
            Ok(())
        }

        fn set_high(&mut self) -> Result<(), Infallible> {
            self.0.trigger_high.set(true);
            Ok(())
        }
    }

    impl InputPin for EchoLine {
        fn is_high(&mut self) -> Result<bool, Infallible> {
            let wires = &self.0;
            let now = wires.now_us.get();
            if now < wires.held_until_us {
                return Ok(true);
            }
            Ok(match (wires.echo, wires.trigger_fell_us.get()) {
                (Echo::StuckHigh, _) => true,
                (Echo::Silent, _) | (_, None) => false,
                (Echo::Pulse { after, high }, Some(fell)) => now >= fell + after && now < fell + after + high,
            })
        }

        fn is_low(&mut self) -> Result<bool, Infallible> {
            self.is_high().map(|high| !high)
        }
    }

    impl EchoClock for Clock {
        fn now(&mut self) -> Duration {
            let now = self.0.now_us.get() + 1;
            self.0.now_us.set(now);
            Duration::from_micros(now)
        }
    }

    fn ping_with(echo: Echo, held_until_us: u64) -> (RangeReading, Rc<Wires>) {
        let wires = Rc::new(Wires {
            now_us: Cell::new(0),
            trigger_high: Cell::new(false),
            trigger_fell_us: Cell::new(None),
            held_until_us,
            echo,
        });
        let (mut trigger, mut line, mut clock) =
            (Trigger(Rc::clone(&wires)), EchoLine(Rc::clone(&wires)), Clock(Rc::clone(&wires)));
        (ping(&mut trigger, &mut line, &mut clock, &config()), wires)
    }

    fn measured_cm(reading: &RangeReading) -> f32 {
        let RangeReading::Measured { cm } = reading else { panic!("measured: {reading:?}") };
        *cm
    }

    #[test]
    fn a_normal_echo_is_a_distance() {
        let (reading, _) = ping_with(Echo::Pulse { after: 400, high: 2913 }, 0);
        assert!((measured_cm(&reading) - 50.0).abs() < 0.1, "{reading:?}");
    }

    #[test]
    fn no_echo_is_a_fault() {
        let (reading, wires) = ping_with(Echo::Silent, 0);
        assert!(matches!(&reading, RangeReading::Fault { reason } if reason.starts_with("no echo")), "{reading:?}");
        assert!(wires.trigger_fell_us.get().is_some(), "the sensor was triggered");
    }

    /// An echo line stuck high once read as "beyond range", so the road looked clear.
    #[test]
    fn an_echo_stuck_high_is_a_fault_never_beyond_range() {
        let (reading, wires) = ping_with(Echo::StuckHigh, 0);
        assert_eq!(reading, RangeReading::Fault { reason: STUCK_HIGH.into() });
        assert_eq!(wires.trigger_fell_us.get(), None, "never triggered while the line was high");
        // An echo that rises and then never falls in time is stuck too.
        let (reading, _) = ping_with(Echo::Pulse { after: 100, high: 1_000_000 }, 0);
        assert_eq!(reading, RangeReading::Fault { reason: STUCK_HIGH.into() });
        // A long echo that does fall is nothing in range.
        let (reading, _) = ping_with(Echo::Pulse { after: 100, high: 39_000 }, 0);
        assert_eq!(reading, RangeReading::BeyondRange { max_cm: 300.0 });
    }

    /// Some clones hold the echo high for a while after a pulse: the driver waits for the line to
    /// fall before it triggers, so the old echo is never timed as the new one.
    #[test]
    fn a_clone_holding_the_last_echo_is_waited_for_before_the_trigger() {
        let (reading, wires) = ping_with(Echo::Pulse { after: 400, high: 1457 }, 30_000);
        assert!((measured_cm(&reading) - 25.0).abs() < 0.1, "{reading:?}");
        assert!(wires.trigger_fell_us.get().is_some_and(|fell| fell >= 30_000), "triggered only after the line fell");
    }

    /// A scripted pin that can block, for the thread-level tests.
    struct Gate(Arc<Mutex<bool>>);

    impl ErrorType for Gate {
        type Error = Infallible;
    }

    impl InputPin for Gate {
        fn is_high(&mut self) -> Result<bool, Infallible> {
            // While the test holds the lock, the measuring thread stalls here.
            Ok(*self.0.lock().unwrap_or_else(PoisonError::into_inner))
        }

        fn is_low(&mut self) -> Result<bool, Infallible> {
            self.is_high().map(|high| !high)
        }
    }

    struct Sink;

    impl ErrorType for Sink {
        type Error = Infallible;
    }

    impl OutputPin for Sink {
        fn set_low(&mut self) -> Result<(), Infallible> {
            Ok(())
        }

        fn set_high(&mut self) -> Result<(), Infallible> {
            Ok(())
        }
    }

    /// Each measurement is handed out once with its age; a stalled thread gives nothing new.
    #[test]
    #[allow(clippy::disallowed_methods)]
    fn a_stalled_measuring_thread_produces_no_fresh_readings() {
        let level = Arc::new(Mutex::new(false));
        let mut sensor = HcSr04::start(Sink, Gate(Arc::clone(&level)), &config()).expect("started");
        let first = (0..200)
            .find_map(|_| {
                std::thread::sleep(Duration::from_millis(10));
                sensor.read()
            })
            .expect("a first measurement within 2 s");
        assert!(matches!(first.reading, RangeReading::Fault { .. }), "a silent line is no echo");
        // Stall the thread inside a ping, and let everything it measured be served.
        let stalled = level.lock().unwrap_or_else(PoisonError::into_inner);
        std::thread::sleep(Duration::from_millis(300));
        while sensor.read().is_some() {}
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(sensor.read(), None, "nothing new while the thread is stalled");
        drop(stalled);
    }
}
