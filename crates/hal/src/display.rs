//! The 128×64 one-bit frame the OLED shows, the display and buzzer traits, and the simulated display.

use std::path::{Path, PathBuf};

use embedded_graphics::Pixel;
use embedded_graphics::pixelcolor::BinaryColor;
use embedded_graphics::prelude::{DrawTarget, OriginDimensions, Size};

use crate::{Cause, HalError};

/// Width of the OLED and of a [`Frame`], pixels (x runs 0..128 from the left).
pub const FRAME_WIDTH: u32 = 128;
/// Height of the OLED and of a [`Frame`], pixels (y runs 0..64 from the top); a multiple of 8, the page height.
pub const FRAME_HEIGHT: u32 = 64;
const PAGES: usize = (FRAME_HEIGHT / 8) as usize;

/// A one-bit 128×64 image in the SSD1306's page layout: byte `page × 128 + x`, bit `y % 8`.
#[derive(Clone, PartialEq, Eq)]
pub struct Frame {
    pages: [u8; FRAME_WIDTH as usize * PAGES],
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let lit = self.pages.iter().map(|byte| byte.count_ones()).sum::<u32>();
        f.debug_struct("Frame").field("lit_pixels", &lit).finish()
    }
}

impl Default for Frame {
    fn default() -> Frame {
        Frame { pages: [0; FRAME_WIDTH as usize * PAGES] }
    }
}

impl Frame {
    /// Whether pixel (`x`, `y`) is lit, counted from the top left; `false` outside the frame.
    pub fn get(&self, x: u32, y: u32) -> bool {
        x < FRAME_WIDTH && y < FRAME_HEIGHT && self.pages[index(x, y)] & (1 << (y % 8)) != 0
    }

    /// Lights (`on`) or clears pixel (`x`, `y`); a pixel outside the frame is ignored.
    pub fn set(&mut self, x: u32, y: u32, on: bool) {
        if x < FRAME_WIDTH && y < FRAME_HEIGHT {
            let bit = 1 << (y % 8);
            if on {
                self.pages[index(x, y)] |= bit;
            } else {
                self.pages[index(x, y)] &= !bit;
            }
        }
    }

    /// The bytes to upload to an SSD1306 in horizontal addressing mode.
    pub fn page_bytes(&self) -> &[u8] {
        &self.pages
    }

    /// Writes the frame as a PNG, each pixel `scale`×`scale`, lit pixels white on black.
    pub fn write_png(&self, path: &Path, scale: u32) -> Result<(), HalError> {
        let failed = |source: Cause| HalError::File { device: "simulated display", path: path.to_owned(), source };
        let png = self.to_png(scale).map_err(|error| failed(Box::new(error)))?;
        std::fs::write(path, png).map_err(|error| failed(Box::new(error)))
    }

    /// The frame as a grayscale PNG, each pixel `scale` × `scale`.
    pub fn to_png(&self, scale: u32) -> Result<Vec<u8>, image::ImageError> {
        let scale = scale.max(1);
        let image = image::GrayImage::from_fn(FRAME_WIDTH * scale, FRAME_HEIGHT * scale, |x, y| {
            image::Luma([if self.get(x / scale, y / scale) { 255 } else { 0 }])
        });
        let mut png = std::io::Cursor::new(Vec::new());
        image.write_to(&mut png, image::ImageFormat::Png)?;
        Ok(png.into_inner())
    }

    /// A terminal preview: two pixel rows per character with half blocks.
    pub fn to_text(&self) -> String {
        let mut text = String::new();
        for y in (0..FRAME_HEIGHT).step_by(2) {
            for x in 0..FRAME_WIDTH {
                text.push(match (self.get(x, y), self.get(x, y + 1)) {
                    (true, true) => '█',
                    (true, false) => '▀',
                    (false, true) => '▄',
                    (false, false) => ' ',
                });
            }
            text.push('\n');
        }
        text
    }
}

fn index(x: u32, y: u32) -> usize {
    (y / 8) as usize * FRAME_WIDTH as usize + x as usize
}

impl OriginDimensions for Frame {
    fn size(&self) -> Size {
        Size::new(FRAME_WIDTH, FRAME_HEIGHT)
    }
}

impl DrawTarget for Frame {
    type Color = BinaryColor;
    type Error = std::convert::Infallible;

    fn draw_iter<I>(&mut self, pixels: I) -> Result<(), Self::Error>
    where
        I: IntoIterator<Item = Pixel<Self::Color>>,
    {
        for Pixel(point, color) in pixels {
            if let (Ok(x), Ok(y)) = (u32::try_from(point.x), u32::try_from(point.y)) {
                self.set(x, y, color.is_on());
            }
        }
        Ok(())
    }
}

/// The OLED panel.
pub trait Display: Send {
    /// Replaces the whole picture with `frame`, which stays shown until the next call.
    fn show(&mut self, frame: &Frame) -> Result<(), HalError>;
}

/// The buzzer: on or off (an active buzzer has its own tone).
pub trait Buzzer: Send {
    /// Sounds the buzzer (`true`) or silences it (`false`) until the next call.
    fn set(&mut self, on: bool) -> Result<(), HalError>;
}

/// The simulated display: keeps the last frame and, when given a folder, writes a PNG per frame.
#[derive(Debug, Default)]
pub struct SimDisplay {
    folder: Option<PathBuf>,
    shown: u64,
    last: Frame,
}

impl SimDisplay {
    /// A blank display; with a `folder` (which must exist), each frame shown is also written there
    /// as `frame_NNNNN.png` (counted from 1, 4× scale).
    pub fn new(folder: Option<PathBuf>) -> SimDisplay {
        SimDisplay { folder, shown: 0, last: Frame::default() }
    }

    /// The frame shown most recently (blank before the first).
    pub fn last(&self) -> &Frame {
        &self.last
    }
}

impl Display for SimDisplay {
    fn show(&mut self, frame: &Frame) -> Result<(), HalError> {
        self.shown += 1;
        self.last = frame.clone();
        tracing::debug!(target: "display", "frame {}:\n{}", self.shown, frame.to_text());
        if let Some(folder) = &self.folder {
            frame.write_png(&folder.join(format!("frame_{:05}.png", self.shown)), 4)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_land_in_the_ssd1306_page_layout() {
        let mut frame = Frame::default();
        frame.set(0, 0, true);
        frame.set(5, 9, true);
        frame.set(127, 63, true);
        frame.set(200, 200, true);
        let bytes = frame.page_bytes();
        assert_eq!(bytes.len(), 1024);
        assert_eq!(bytes[0], 0b0000_0001);
        assert_eq!(bytes[128 + 5], 0b0000_0010, "y 9 is page 1, bit 1");
        assert_eq!(bytes[7 * 128 + 127], 0b1000_0000);
        assert!(frame.get(5, 9) && !frame.get(5, 8));
        frame.set(5, 9, false);
        assert!(!frame.get(5, 9));
    }

    #[test]
    fn the_text_preview_uses_half_blocks() {
        let mut frame = Frame::default();
        frame.set(0, 0, true);
        frame.set(1, 1, true);
        frame.set(2, 0, true);
        frame.set(2, 1, true);
        let text = frame.to_text();
        assert!(text.starts_with("▀▄█ "), "{:?}", &text[..12]);
        assert_eq!(text.lines().count(), 32);
    }
}
