//! Botronka's hardware layer: narrow device traits, their simulations, and the `SimWorld`.
//!
//! This crate holds no driver: the real ones live in the crate of the part they serve (motors in
//! `botronka-actuation`, the only crate that touches motor pins; the range finder in perception;
//! the OLED and buzzer in feedback), generic over `embedded-hal` pins or buses. The Raspberry Pi's
//! own pins and buses come with the `rpi` features: the `botronka` binary's hands rppal pins to the
//! motors and the buzzer, perception's lets `HcSr04` claim its rppal pins, and feedback's opens the
//! OLED's I2C bus (linux-embedded-hal). Simulations are named `SimXxx` and are always compiled, so
//! the simulator is the same program with a different HAL.
//!
//! | trait | real driver | simulation |
//! |---|---|---|
//! | [`Wheels`] | `L298nWheels` in actuation, on rppal pins | the same driver on [`sim::SimPin`]s, which move the `SimWorld` robot |
//! | [`Steering`] | `StepperSteering` in actuation, on rppal pins | the same driver on [`sim::SimPin`]s |
//! | [`RangeFinder`] | `HcSr04` in perception, generic over `embedded-hal` pins | [`sim::SimRangeFinder`] measures the `SimWorld` obstacle |
//! | [`Display`] | `Ssd1306Panel` in feedback, on I2C | [`SimDisplay`]: PNG frames and a text preview |
//! | [`Buzzer`] | `GpioBuzzer` in feedback, on an rppal pin | the same driver on a [`sim::SimPin`] |
//!
//! Cameras, microphones and speakers have their traits beside their actors (perception's
//! `FaceSource`, audio's `Microphone` and `Player`), as only those actors use them.

mod display;
mod range;
pub mod sim;
mod wheels;

pub use display::{Buzzer, Display, FRAME_HEIGHT, FRAME_WIDTH, Frame, SimDisplay};
pub use range::{RangeFinder, RangeSample};
pub use wheels::{SteerSide, Steering, WheelCommand, WheelPins, Wheels};

/// A device could not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum HalError {
    #[error("{device}: {reason}")]
    Device { device: &'static str, reason: String },
}
