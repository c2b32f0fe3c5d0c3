use std::time::Duration;

use botronka_bus::RangeReading;

/// One measurement, and how long before it was read that the sensor took it.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeSample {
    /// The distance measured, or why there is none (no echo, beyond range).
    pub reading: RangeReading,
    /// Time from the measurement to this read (zero in the simulator); the range actor treats a
    /// sample older than its sensor period as a stalled sensor.
    pub age: Duration,
}

/// The front range finder. `read` returns the newest measurement without blocking for long, each
/// one once: drivers that need precise timing measure on their own thread and hand out what they
/// measured here, so a sensor that stopped measuring returns `None` instead of an old reading.
pub trait RangeFinder: Send {
    /// The newest measurement not handed out yet, or `None` when the sensor has taken none since.
    fn read(&mut self) -> Option<RangeSample>;
}
