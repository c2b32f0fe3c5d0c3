use serde::{Deserialize, Serialize};

use botronka_bus::config::{Checker, Validate};

use crate::HalError;

/// `[actuation.wheels]`: the GPIO pins of the L298N's inputs IN1–IN4, read by the real driver and
/// by the simulated world alike; ENA/ENB are tied high, so the wheels run at full speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelPins {
    /// BCM GPIO of IN1: high (with IN2 low) turns the left wheel forward.
    pub in1: u8,
    /// BCM GPIO of IN2: high (with IN1 low) turns the left wheel backward.
    pub in2: u8,
    /// BCM GPIO of IN3: high (with IN4 low) turns the right wheel forward.
    pub in3: u8,
    /// BCM GPIO of IN4: high (with IN3 low) turns the right wheel backward.
    pub in4: u8,
}

impl Validate for WheelPins {
    fn validate(&self, check: &mut Checker) {
        check.distinct_pins(&[("in1", self.in1), ("in2", self.in2), ("in3", self.in3), ("in4", self.in4)]);
    }
}

/// What the drive wheels do: a direction only, since they have no speed control (they always run
/// at full speed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WheelCommand {
    /// Both wheels forward.
    Forward,
    /// Both wheels backward.
    Backward,
    /// Turn left in place: left wheel backward, right wheel forward.
    SpinLeft,
    /// Turn right in place: left wheel forward, right wheel backward.
    SpinRight,
    /// Both wheels braked to a standstill (the L298N driver sets all four inputs low).
    Stop,
}

/// The drive wheels. Implementations must make `Stop` work in any state, and stop on drop.
pub trait Wheels: Send {
    /// Sets the wheels to `command` at once; they keep doing it until the next call.
    fn drive(&mut self, command: WheelCommand) -> Result<(), HalError>;
}

/// Where the steering points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SteerSide {
    /// Turned fully left: 90° from centre (`steps_per_90` steps).
    Left,
    /// Straight ahead; the stepper driver counts its steps from here, assuming it starts centred.
    #[default]
    Centre,
    /// Turned fully right: 90° from centre (`steps_per_90` steps).
    Right,
}

impl SteerSide {
    /// −1 left, 0 centre, +1 right: the sign of its steps from centre (positive: right).
    pub fn sign(self) -> i32 {
        match self {
            SteerSide::Left => -1,
            SteerSide::Centre => 0,
            SteerSide::Right => 1,
        }
    }
}

/// The steering motor. Each call moves at most one step, so the caller paces the motion and can
/// stop at any time.
pub trait Steering: Send {
    /// One step towards `side`; `Ok(false)` once there.
    fn step_towards(&mut self, side: SteerSide) -> Result<bool, HalError>;
    /// De-energises the coils.
    fn release(&mut self) -> Result<(), HalError>;
}
