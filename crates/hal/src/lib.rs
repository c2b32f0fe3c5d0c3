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

/// The error a device's own library gave, kept as the cause of a [`HalError`].
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A device could not do what it was asked. Each names the device and keeps what its library said.
#[derive(Debug, thiserror::Error)]
pub enum HalError {
    /// A pin of the board could not be claimed (the Pi's GPIO, by number).
    #[error("cannot claim GPIO {pin} for the {device}: {source}")]
    Gpio {
        /// The part that wanted the pin, as messages name it (`motors`, `buzzer`).
        device: &'static str,
        /// The pin's BCM GPIO number, as configured.
        pin: u8,
        /// The GPIO library's error (rppal's on the Pi).
        source: Cause,
    },
    /// A pin a driver holds could not be switched; `pin` is its role on the part (`IN1`, `coil A`).
    #[error("{device}: cannot switch {pin}: {source}")]
    Pin {
        /// The part whose driver holds the pin (`L298N`, `stepper`).
        device: &'static str,
        /// The pin's role on the part, not its GPIO number.
        pin: &'static str,
        /// The pin error's `Debug` text.
        source: Described,
    },
    /// A bus (I2C) could not be opened, or a transfer on it failed.
    #[error("{device}: {action} failed: {source}")]
    Bus {
        /// The part on the bus (`SSD1306`).
        device: &'static str,
        /// What was being done, as a phrase for the message: `opening /dev/i2c-1`, `an I2C transfer`.
        action: String,
        /// What the bus library reported.
        source: Cause,
    },
    /// The device could not be started at all.
    #[error("{device} is not available: {source}")]
    Unavailable {
        /// The part that could not be started (`HC-SR04`).
        device: &'static str,
        /// What its driver reported.
        source: Cause,
    },
    /// A file the device writes (the simulated panel's PNG frames).
    #[error("{device}: cannot write {}: {source}", path.display())]
    File {
        /// The part that writes the file (`simulated display`).
        device: &'static str,
        /// The file that could not be written.
        path: std::path::PathBuf,
        /// The encoder's or the file system's error.
        source: Cause,
    },
}

impl HalError {
    /// `pin` of `device` could not be switched; `error` is the pin's own (`embedded-hal` promises
    /// only that it is `Debug`).
    pub fn pin(device: &'static str, pin: &'static str, error: &impl std::fmt::Debug) -> HalError {
        HalError::Pin { device, pin, source: Described::of(error) }
    }
}

/// An error its library describes only with `Debug` (embedded-hal's pin errors, display-interface's),
/// kept as that description.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Described(String);

impl Described {
    /// Keeps `error`'s `Debug` text (`{error:?}`) as the description.
    pub fn of(error: &impl std::fmt::Debug) -> Described {
        Described(format!("{error:?}"))
    }
}
