//! The simulator's half of the HAL: the world and the devices that live in it.

mod scenario;
mod world;

use std::sync::Arc;

use botronka_bus::RangeReading;

pub use scenario::{ActorFact, Check, Expectation, Scenario, ScenarioError, Step, When, WorldChange};
pub use world::{Pose, SimConfig, SimWorld};

use crate::{HalError, RangeFinder, WheelCommand, Wheels};

/// Wheels that move the simulated robot.
#[derive(Debug)]
pub struct SimWheels {
    world: Arc<SimWorld>,
}

impl SimWheels {
    pub fn new(world: Arc<SimWorld>) -> SimWheels {
        SimWheels { world }
    }
}

impl Wheels for SimWheels {
    fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
        self.world.command_wheels(command);
        Ok(())
    }
}

impl Drop for SimWheels {
    fn drop(&mut self) {
        self.world.command_wheels(WheelCommand::Stop);
    }
}

/// A range finder that measures the simulated obstacle.
#[derive(Debug)]
pub struct SimRangeFinder {
    world: Arc<SimWorld>,
}

impl SimRangeFinder {
    pub fn new(world: Arc<SimWorld>) -> SimRangeFinder {
        SimRangeFinder { world }
    }
}

impl RangeFinder for SimRangeFinder {
    fn read(&mut self) -> RangeReading {
        self.world.range_at(self.world.now())
    }
}
