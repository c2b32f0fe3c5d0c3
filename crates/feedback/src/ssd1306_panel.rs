//! The SSD1306 OLED over I2C, through the `ssd1306` crate.
//!
//! Initialised in horizontal addressing mode, so a whole [`Frame`] uploads as its 1024 page bytes.
//! Generic over `embedded-hal` I2C: `linux-embedded-hal`'s `I2cdev` on the robot, a recording bus in
//! the tests (which check the contract, not the crate's private byte order).

use botronka_hal::{Described, Display, Frame, HalError};
use ssd1306::command::AddrMode;
use ssd1306::mode::BasicMode;
use ssd1306::prelude::{DisplayRotation, DisplaySize128x64, I2CInterface};
use ssd1306::{I2CDisplayInterface, Ssd1306};

/// The panel.
pub struct Ssd1306Panel<I> {
    display: Ssd1306<I2CInterface<I>, DisplaySize128x64, BasicMode>,
}

impl<I> std::fmt::Debug for Ssd1306Panel<I> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ssd1306Panel").finish_non_exhaustive()
    }
}

impl<I: embedded_hal::i2c::I2c> Ssd1306Panel<I> {
    /// Initialises the panel at `address` (0x3C on the robot) and clears it.
    pub fn new(i2c: I, address: u8) -> Result<Ssd1306Panel<I>, HalError> {
        let interface = I2CDisplayInterface::new_custom_address(i2c, address);
        let mut display = Ssd1306::new(interface, DisplaySize128x64, DisplayRotation::Rotate0);
        display.init_with_addr_mode(AddrMode::Horizontal).map_err(panel_error)?;
        let mut panel = Ssd1306Panel { display };
        panel.upload(&Frame::default())?;
        Ok(panel)
    }

    fn upload(&mut self, frame: &Frame) -> Result<(), HalError> {
        self.display.set_draw_area((0, 0), (128, 64)).map_err(panel_error)?;
        self.display.draw(frame.page_bytes()).map_err(panel_error)
    }
}

#[cfg(feature = "rpi")]
impl Ssd1306Panel<linux_embedded_hal::I2cdev> {
    /// Opens `/dev/i2c-<bus>`: the bus is configured (`i2c_bus`), so the panel may sit on any of the
    /// board's I2C buses.
    pub fn open(bus: u8, address: u8) -> Result<Self, HalError> {
        let path = format!("/dev/i2c-{bus}");
        let i2c = linux_embedded_hal::I2cdev::new(&path).map_err(|error| HalError::Bus {
            device: "SSD1306",
            action: format!("opening {path}"),
            source: Box::new(error),
        })?;
        Ssd1306Panel::new(i2c, address)
    }
}

impl<I: embedded_hal::i2c::I2c + Send> Display for Ssd1306Panel<I> {
    fn show(&mut self, frame: &Frame) -> Result<(), HalError> {
        self.upload(frame)
    }
}

fn panel_error(error: display_interface::DisplayError) -> HalError {
    HalError::Bus { device: "SSD1306", action: "an I2C transfer".into(), source: Box::new(Described::of(&error)) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};

    /// Every write as (address, bytes).
    type Writes = Vec<(u8, Vec<u8>)>;

    /// Records every write; shared so the test can read what the panel sent.
    #[derive(Clone, Default)]
    struct RecordingBus {
        writes: Arc<Mutex<Writes>>,
        fail: bool,
    }

    impl RecordingBus {
        fn taken(&self) -> Writes {
            std::mem::take(&mut *self.writes.lock().expect("not poisoned"))
        }
    }

    impl ErrorType for RecordingBus {
        type Error = ErrorKind;
    }

    impl I2c for RecordingBus {
        fn transaction(&mut self, address: u8, operations: &mut [Operation<'_>]) -> Result<(), Self::Error> {
            if self.fail {
                return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
            }
            let mut writes = self.writes.lock().expect("not poisoned");
            for operation in operations {
                if let Operation::Write(bytes) = operation {
                    writes.push((address, bytes.to_vec()));
                }
            }
            Ok(())
        }
    }

    fn commands(writes: &[(u8, Vec<u8>)]) -> Vec<u8> {
        writes.iter().filter(|(_, bytes)| bytes[0] == 0x00).flat_map(|(_, bytes)| bytes[1..].to_vec()).collect()
    }

    fn data(writes: &[(u8, Vec<u8>)]) -> Vec<u8> {
        writes.iter().filter(|(_, bytes)| bytes[0] == 0x40).flat_map(|(_, bytes)| bytes[1..].to_vec()).collect()
    }

    #[test]
    fn init_turns_the_panel_off_configures_it_turns_it_on_and_clears_it() {
        let bus = RecordingBus::default();
        Ssd1306Panel::new(bus.clone(), 0x3C).expect("initialised");
        let writes = bus.taken();
        assert!(writes.iter().all(|(address, _)| *address == 0x3C));
        let commands = commands(&writes);
        assert_eq!(commands.first(), Some(&0xAE), "display off first");
        let on = commands.iter().position(|c| *c == 0xAF).expect("display on");
        assert!(commands[..on].windows(2).any(|w| w == [0x8D, 0x14]), "charge pump enabled before display on");
        assert!(commands[..on].windows(2).any(|w| w == [0x20, 0x00]), "horizontal addressing");
        assert_eq!(data(&writes), vec![0; 1024], "cleared");
    }

    #[test]
    fn a_frame_uploads_as_its_page_bytes() {
        let bus = RecordingBus::default();
        let mut panel = Ssd1306Panel::new(bus.clone(), 0x3C).expect("initialised");
        bus.taken();
        let mut frame = Frame::default();
        frame.set(0, 0, true);
        frame.set(127, 63, true);
        frame.set(10, 20, true);
        panel.show(&frame).expect("shown");
        let upload = bus.taken();
        assert!(commands(&upload).windows(3).any(|w| w == [0x21, 0, 127]), "column range 0..=127");
        assert_eq!(data(&upload), frame.page_bytes().to_vec());
    }

    #[test]
    fn a_bus_error_is_reported_not_panicked() {
        let error = Ssd1306Panel::new(RecordingBus { fail: true, ..RecordingBus::default() }, 0x3C).expect_err("fails");
        assert!(error.to_string().contains("SSD1306"), "{error}");
    }
}
