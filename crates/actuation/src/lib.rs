//! Actuation: the only crate that drives motor pins.
//!
//! Child run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `motion` | [`run_motion`] | authorised motion plans (a private `mpsc`, never the bus), `Stop` from anyone, the range and the body's health from the state `watch` | `MotionPlanned` (a record), `MotionChanged`, `MotionRefused`, the wheel and steering pins |
//!
//! Timing rules and their keys:
//! - a plan older than `motion.command_ttl_s` on arrival is dropped;
//! - a drive lasts its stated duration, `motion.move_duration_s` / `motion.turn_duration_s` by default,
//!   never more than `motion.max_drive_s`, and backward never more than `motion.max_backward_s`
//!   (no sensor looks behind the robot, so a long reversal would be blind);
//! - the deadman stops the wheels when the loop has not refreshed it within `motion.deadman_s`;
//! - forward motion stops at `motion.stop_distance_cm` + `motion.cm_per_s` × sensor period, and when the
//!   reading is older than `motion.stale_after_s` or faulty;
//! - follow mode pulses `motion.follow_pulse_s`, re-plans every `motion.follow_replan_s`, holds within
//!   `motion.follow_tolerance_cm`;
//! - follow mode ends after `motion.follow_max_s`, so it cannot run on unattended; its backward
//!   steps last at most `motion.max_backward_s`; a said target outside the forward stop limit ..
//!   `perception.range.max_distance_cm` is refused aloud (the robot may not come closer than its
//!   stop limit, and cannot hold a distance the sensor does not measure), and an unsaid one is
//!   where the person stands, brought within that range;
//! - the steering coils are released after `steering.release_after_s` idle;
//! - while the health monitor reports under-voltage nothing moves: every plan but a stop is refused
//!   and a drive under way stops.
//!
//! Last line of defence: a native crash the process cannot catch (SIGSEGV or SIGILL in an inference
//! library, SIGKILL, the OOM killer) runs no drop guard. systemd's `ExecStopPost=botronka safe-stop`
//! then sets every motor pin low from a fresh process (`deploy/botronka.service`).
//!
//! Failure behaviour: critical. The wheels are owned by a [`StopOnDrop`] guard, so a returning or
//! panicking motion task stops them; when the child exceeds its restart intensity the supervisor stops
//! the motors and exits non-zero.
//!
//! The pure state machine is [`MotionCore`] (its diagram is in `core.rs`); [`run_motion`] is the async
//! shell around it; [`L298nWheels`] and [`StepperSteering`] drive the pins through `embedded-hal`, so
//! the same drivers run on rppal pins on the robot and on `SimPin`s in the simulator.
#![deny(clippy::unwrap_used)]

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_hal::{HalError, WheelCommand, WheelPins, Wheels};
use serde::{Deserialize, Serialize};

mod core;
mod drivers;
mod shell;

pub use core::{Input, MotionCore, MotionRules, Output};
pub use drivers::{L298nWheels, StepperSteering};
pub use shell::{MotionDevices, MotionSettings, PlanReceiver, plan_channel, run_motion};

/// `[actuation]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuationConfig {
    /// `[actuation.wheels]`: the GPIO pins of the L298N's four inputs.
    pub wheels: WheelPins,
    /// `[actuation.steering]`: the stepper's pins, travel and pacing.
    pub steering: SteeringConfig,
    /// `[actuation.motion]`: drive leases, the interlock, the deadman and follow mode.
    pub motion: MotionConfig,
}

/// `[actuation.steering]`: two L9110S boards driven as one bipolar stepper.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringConfig {
    /// GPIO pin (BCM) of coil A's first input; the four pins must differ.
    pub ia1: u8,
    /// GPIO pin (BCM) of coil A's second input.
    pub ia2: u8,
    /// GPIO pin (BCM) of coil B's first input.
    pub ib1: u8,
    /// GPIO pin (BCM) of coil B's second input.
    pub ib2: u8,
    /// Reverse the phase sequence, for a stepper that turns the wrong way as wired.
    pub invert: bool,
    /// Full steps from centre to either side (1..=2000); the stepper never steps past them.
    pub steps_per_90: u32,
    /// Pause after each steering step, 0.001..=0.1 s: sets how fast the steering swings.
    pub step_delay_s: Seconds,
    /// The coils are de-energised after this long without a steering move, 0..=60 s.
    pub release_after_s: Seconds,
}

/// `[actuation.motion]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Duration of a forward or backward drive when none was said, 0.05 s..=`max_drive_s`.
    pub move_duration_s: Seconds,
    /// Duration of a left or right spin when none was said, 0.05 s..=`max_drive_s`.
    pub turn_duration_s: Seconds,
    /// No drive lasts longer, whatever was said, 0.1..=30 s.
    pub max_drive_s: Seconds,
    /// No backward drive lasts longer (no sensor looks behind), nor a backward step in follow mode.
    pub max_backward_s: Seconds,
    /// How far the robot drives per second, 1..=200 cm/s (calibrated per robot): turns said distances
    /// into durations and predicts the gap ahead between range readings.
    pub cm_per_s: f64,
    /// Period of the motion loop's tick, 0.01..=0.2 s.
    pub loop_s: Seconds,
    /// A plan older than this on arrival is dropped, 0.05..=1 s.
    pub command_ttl_s: Seconds,
    /// The watchdog stops the wheels when the motion loop has not fed it within this, 0.05..=2 s.
    pub deadman_s: Seconds,
    /// Closest an obstacle ahead may get, 5..=200 cm, before adding one sensor period of travel.
    pub stop_distance_cm: f64,
    /// A range reading older than this counts as none, 0.05..=5 s.
    pub stale_after_s: Seconds,
    /// Follow mode holds the target distance within this, 0.5..=100 cm.
    pub follow_tolerance_cm: f64,
    /// Length of one follow-mode drive towards the target distance, 0.05..=5 s.
    pub follow_pulse_s: Seconds,
    /// Follow mode starts a new pulse at most this often, 0.05..=5 s.
    pub follow_replan_s: Seconds,
    /// Follow mode ends after this long; a fresh command continues it.
    pub follow_max_s: Seconds,
    /// Log motion instead of driving pins (bench testing).
    pub dry_run: bool,
}

impl Validate for ActuationConfig {
    fn validate(&self, check: &mut Checker) {
        check.section("wheels", &self.wheels);
        check.section("steering", &self.steering);
        check.section("motion", &self.motion);
    }
}

impl Validate for SteeringConfig {
    fn validate(&self, check: &mut Checker) {
        check.distinct_pins(&[("ia1", self.ia1), ("ia2", self.ia2), ("ib1", self.ib1), ("ib2", self.ib2)]);
        check.range("steps_per_90", self.steps_per_90, 1..=2000);
        check.seconds("step_delay_s", self.step_delay_s, 0.001..=0.1);
        check.seconds("release_after_s", self.release_after_s, 0.0..=60.0);
    }
}

/// The motion grammar with these limits: a stated duration is capped at `max_drive_s`, a distance
/// becomes a duration at `cm_per_s` (the robot's names are the audio settings', added after).
impl From<&MotionConfig> for botronka_bus::motion::Grammar {
    fn from(motion: &MotionConfig) -> botronka_bus::motion::Grammar {
        let mut grammar = botronka_bus::motion::Grammar::default();
        (grammar.max_drive_s, grammar.cm_per_s) = (motion.max_drive_s.as_secs_f64(), motion.cm_per_s);
        grammar
    }
}

impl Validate for MotionConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("max_drive_s", self.max_drive_s, 0.1..=30.0);
        check.seconds("max_backward_s", self.max_backward_s, 0.1..=self.max_drive_s.as_secs_f64().max(0.1));
        check.seconds("move_duration_s", self.move_duration_s, 0.05..=self.max_drive_s.as_secs_f64().max(0.1));
        check.seconds("turn_duration_s", self.turn_duration_s, 0.05..=self.max_drive_s.as_secs_f64().max(0.1));
        check.range("cm_per_s", self.cm_per_s, 1.0..=200.0);
        check.seconds("loop_s", self.loop_s, 0.01..=0.2);
        check.seconds("command_ttl_s", self.command_ttl_s, 0.05..=1.0);
        check.seconds("deadman_s", self.deadman_s, 0.05..=2.0);
        check.range("stop_distance_cm", self.stop_distance_cm, 5.0..=200.0);
        check.seconds("stale_after_s", self.stale_after_s, 0.05..=5.0);
        check.range("follow_tolerance_cm", self.follow_tolerance_cm, 0.5..=100.0);
        check.seconds("follow_pulse_s", self.follow_pulse_s, 0.05..=5.0);
        check.seconds("follow_replan_s", self.follow_replan_s, 0.05..=5.0);
        check.seconds("follow_max_s", self.follow_max_s, 1.0..=3600.0);
    }
}

/// Owns the wheels and stops them when dropped: on return, on panic, on abort.
pub struct StopOnDrop {
    wheels: Box<dyn Wheels>,
}

impl std::fmt::Debug for StopOnDrop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StopOnDrop").finish_non_exhaustive()
    }
}

impl StopOnDrop {
    /// Takes the wheels without driving them: the first command comes from [`Self::drive`].
    pub fn new(wheels: Box<dyn Wheels>) -> StopOnDrop {
        StopOnDrop { wheels }
    }

    /// Sets the wheels to `command`, which holds until the next call or the drop.
    pub fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
        self.wheels.drive(command)
    }
}

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        if let Err(error) = self.wheels.drive(WheelCommand::Stop) {
            tracing::error!(%error, "could not stop the wheels");
        }
    }
}

/// Why the motion child stopped.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// A wheel pin could not be set.
    #[error("wheels: {0}")]
    Wheels(HalError),
    /// A steering pin could not be set.
    #[error("steering: {0}")]
    Steering(HalError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Log(Arc<Mutex<Vec<WheelCommand>>>);

    impl Wheels for Log {
        fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
            self.0.lock().expect("not poisoned").push(command);
            Ok(())
        }
    }

    #[test]
    fn a_panic_while_driving_stops_the_wheels() {
        let log = Log::default();
        let wheels = log.clone();
        let outcome = std::thread::spawn(move || {
            let mut guard = StopOnDrop::new(Box::new(wheels));
            guard.drive(WheelCommand::Forward).expect("drives");
            panic!("injected fault mid-drive");
        })
        .join();
        assert!(outcome.is_err(), "the thread panicked");
        let commands = log.0.lock().expect("not poisoned").clone();
        assert_eq!(commands, [WheelCommand::Forward, WheelCommand::Stop]);
    }
}
