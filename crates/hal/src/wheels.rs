use serde::{Deserialize, Serialize};

use crate::HalError;

/// What the drive wheels do (seed §9.1: direction only, full speed).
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

/// The steering motor. Each call moves at most one step, so the caller paces the motion and can
/// stop at any time.
pub trait Steering: Send {
    /// One step towards a side (−1 left, 0 centre, +1 right); `Ok(false)` once there.
    fn step_towards(&mut self, side: i8) -> Result<bool, HalError>;
    /// De-energises the coils.
    fn release(&mut self) -> Result<(), HalError>;
}
