//! The simulator's half of the HAL: the world and the devices that live in it.

mod scenario;
mod world;

use std::sync::Arc;
use std::time::Duration;

pub use scenario::{ActorFact, Check, Expectation, Scenario, ScenarioError, Step, When, WorldChange};
pub use world::{Pose, RoomConfig, SimAudio, SimCamera, SimConfig, SimWorld, read_pin_file, write_pin_file};

use crate::{RangeFinder, RangeSample};

/// A GPIO output pin of the simulated robot (an `embedded-hal` pin, so the real motor drivers run on it).
#[derive(Debug)]
pub struct SimPin {
    world: Arc<SimWorld>,
    pin: u8,
}

impl SimPin {
    /// The output `pin` (BCM number) of `world`: switching it calls [`SimWorld::set_pin`].
    pub fn new(world: Arc<SimWorld>, pin: u8) -> SimPin {
        SimPin { world, pin }
    }
}

impl embedded_hal::digital::ErrorType for SimPin {
    type Error = std::convert::Infallible;
}

impl embedded_hal::digital::OutputPin for SimPin {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.world.set_pin(self.pin, false);
        Ok(())
    }

    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.world.set_pin(self.pin, true);
        Ok(())
    }
}

/// A range finder that measures the simulated obstacle.
#[derive(Debug)]
pub struct SimRangeFinder {
    world: Arc<SimWorld>,
}

impl SimRangeFinder {
    /// A range finder on `world`: every read returns [`SimWorld::range_at`] now, with age zero.
    pub fn new(world: Arc<SimWorld>) -> SimRangeFinder {
        SimRangeFinder { world }
    }
}

impl RangeFinder for SimRangeFinder {
    fn read(&mut self) -> Option<RangeSample> {
        Some(RangeSample { reading: self.world.range_at(self.world.now()), age: Duration::ZERO })
    }
}
