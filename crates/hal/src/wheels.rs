use serde::{Deserialize, Serialize};

use botronka_bus::config::{Checker, Validate};

use crate::HalError;

/// `[actuation.wheels]`: the GPIO pins of the L298N's inputs IN1–IN4, read by the real driver and
/// by the simulated world alike; ENA/ENB are tied high, so the wheels run at full speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelPins {
    pub in1: u8,
    pub in2: u8,
    pub in3: u8,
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
    Forward,
    Backward,
    SpinLeft,
    SpinRight,
    Stop,
}

/// The drive wheels. Implementations must make `Stop` work in any state, and stop on drop.
pub trait Wheels: Send {
    fn drive(&mut self, command: WheelCommand) -> Result<(), HalError>;
}

/// Where the steering points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SteerSide {
    Left,
    #[default]
    Centre,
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
