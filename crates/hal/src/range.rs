use botronka_bus::RangeReading;

/// The front range finder. `read` returns the latest measurement without blocking for long:
/// drivers that need precise timing measure on their own thread and serve the latest result here.
pub trait RangeFinder: Send {
    fn read(&mut self) -> RangeReading;
}
