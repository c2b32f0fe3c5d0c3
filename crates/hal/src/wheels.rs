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
