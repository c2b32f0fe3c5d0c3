use serde::{Deserialize, Serialize};

use crate::HalError;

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
