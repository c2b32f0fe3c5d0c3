//! Botronka's hardware layer: narrow device traits, their simulations, and the `SimWorld`.
//!
//! Real drivers are named after their part and sit behind the `rpi` feature; simulations are named
//! `SimXxx` and are always compiled, so the simulator is the same program with a different HAL.
//! Motor drivers (L298N, stepper) live in `botronka-actuation`, the only crate that touches motor pins;
//! this crate holds the traits they implement.
//!
//! | trait | real driver | simulation |
//! |---|---|---|
//! | [`Wheels`] | `L298nWheels` in actuation, on rppal pins | the same driver on [`sim::SimPin`]s, which move the `SimWorld` robot |
//! | [`Steering`] | `StepperSteering` in actuation, on rppal pins | the same driver on [`sim::SimPin`]s |
//! | [`RangeFinder`] | `HcSr04` in perception, generic over `embedded-hal` pins | [`sim::SimRangeFinder`] measures the `SimWorld` obstacle |
//! | [`Display`] | `Ssd1306Panel` in feedback, on I2C | [`SimDisplay`]: PNG frames and a text preview |
//! | [`Buzzer`] | `GpioBuzzer` in feedback, on an rppal pin | the same driver on a [`sim::SimPin`] |
//!
//! Cameras, microphones and speakers get their traits with the issues that build their actors.

mod display;
mod range;
pub mod sim;
mod wheels;

pub use display::{Buzzer, Display, FRAME_HEIGHT, FRAME_WIDTH, Frame, SimDisplay};
pub use range::{RangeFinder, RangeSample};
pub use wheels::{Steering, WheelCommand, Wheels};

/// A device could not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum HalError {
    #[error("{device}: {reason}")]
    Device { device: &'static str, reason: String },
}
