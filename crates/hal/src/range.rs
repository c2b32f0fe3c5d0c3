use std::time::Duration;

use botronka_bus::RangeReading;

/// One measurement, and how long before it was read that the sensor took it.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeSample {
    pub reading: RangeReading,
    pub age: Duration,
}

/// The front range finder. `read` returns the newest measurement without blocking for long, each
/// one once: drivers that need precise timing measure on their own thread and hand out what they
/// measured here, so a sensor that stopped measuring returns `None` instead of an old reading.
pub trait RangeFinder: Send {
    fn read(&mut self) -> Option<RangeSample>;
}
