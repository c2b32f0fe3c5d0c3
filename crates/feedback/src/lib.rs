//! Feedback: the OLED face and the buzzer.
//!
//! Children run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `display` | [`run_display`] | state `watch`, `IdentityObserved`, `DistanceMeasured`, audio and error events | the emotion on the OLED |
//! | `buzzer` | [`run_buzzer`] | `Beep`, `DistanceMeasured` (too close) | `BuzzerChanged` |
//!
//! Timing rules and their keys:
//! - LONELY after `display.lonely_after_s` without a face; STUCK after `display.stuck_after_s` below
//!   `display.stuck_distance_cm`; GREETING shown at least `display.greeting_show_s`; SLEEPY after
//!   `display.sleepy_after_s` idle;
//! - the too-close pattern plays below `buzzer.too_close_cm`, never blocking the bus.
//!
//! Failure behaviour: degrade to `no_display` / `no_buzzer`; the state store clears `buzzer_active`
//! when the buzzer child fails.
//!
//! The pure cores are [`EmotionCore`] (its priority table is in `emotion.rs`) and [`timeline`] (every
//! buzzer pattern as on/off steps); [`run_display`] and [`run_buzzer`] are their async shells.
//! [`render`] draws a [`Screen`] with `embedded-graphics`; `Ssd1306Panel` (feature `rpi`) uploads it
//! over I2C; [`GpioBuzzer`] switches an `embedded-hal` pin, rppal's on the robot or a `SimPin`.

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_hal::HalError;
use serde::{Deserialize, Serialize};

mod buzzer;
mod display;
mod emotion;
mod face;
pub mod recording;
mod ssd1306_panel;

pub use botronka_bus::Screen;
pub use buzzer::{GpioBuzzer, run_buzzer, timeline};
pub use display::{resync, run_display, subtitle};
pub use emotion::{EmotionCore, EmotionRules, InView};
pub use face::{glyph, render};
pub use recording::DisplayView;
pub use ssd1306_panel::Ssd1306Panel;

/// `[feedback]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedbackConfig {
    /// `[feedback.display]`: the OLED panel and the emotion timers.
    pub display: DisplayConfig,
    /// `[feedback.buzzer]`: the buzzer pin and the too-close distance.
    pub buzzer: BuzzerConfig,
}

/// `[feedback.display]`: the OLED panel on I2C, and the timers that choose the emotion it shows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisplayConfig {
    /// Linux I2C bus number of the SSD1306 panel (`/dev/i2c-N`; 1 on the robot), 0..=22.
    pub i2c_bus: u8,
    /// 7-bit I2C address of the panel (usually 0x3C), 0x03..=0x77.
    pub address: u8,
    /// LONELY after this long with nobody in view, counted from start-up or the last face; 1..=3600 s.
    pub lonely_after_s: Seconds,
    /// Front distance in cm that counts as blocked for STUCK; 2..=300.
    pub stuck_distance_cm: f32,
    /// STUCK once the distance stays below `stuck_distance_cm` this long, and how long a refused forward
    /// drive shows STUCK; 0..=60 s.
    pub stuck_after_s: Seconds,
    /// How long GREETING stays shown when a known person comes into view; 0..=30 s.
    pub greeting_show_s: Seconds,
    /// SLEEPY instead of LONELY once nobody is in view and nothing happened this long; 1..=86400 s.
    pub sleepy_after_s: Seconds,
}

/// `[feedback.buzzer]`: the buzzer's pin and the distance that sounds the too-close warning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuzzerConfig {
    /// BCM pin of the active buzzer (never a PWM pin: 12, 13, 18, 19 include motor inputs).
    pub pin: u8,
    /// Distance in cm below which the too-close pattern plays once (re-armed after moving away); 2..=300.
    pub too_close_cm: f32,
}

impl Validate for FeedbackConfig {
    fn validate(&self, check: &mut Checker) {
        check.section("display", &self.display);
        check.section("buzzer", &self.buzzer);
    }
}

impl Validate for DisplayConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("i2c_bus", self.i2c_bus, 0..=22);
        check.range("address", self.address, 0x03..=0x77);
        check.seconds("lonely_after_s", self.lonely_after_s, 1.0..=3600.0);
        check.range("stuck_distance_cm", self.stuck_distance_cm, 2.0..=300.0);
        check.seconds("stuck_after_s", self.stuck_after_s, 0.0..=60.0);
        check.seconds("greeting_show_s", self.greeting_show_s, 0.0..=30.0);
        check.seconds("sleepy_after_s", self.sleepy_after_s, 1.0..=86_400.0);
    }
}

impl Validate for BuzzerConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("pin", self.pin, 0..=27);
        check.require("pin", !matches!(self.pin, 12 | 13 | 18 | 19), || {
            format!("{} is a hardware PWM pin shared with the motors: expected another pin", self.pin)
        });
        check.range("too_close_cm", self.too_close_cm, 2.0..=300.0);
    }
}

/// Why a feedback child stopped.
#[derive(Debug, thiserror::Error)]
pub enum FeedbackError {
    /// The OLED panel failed to take a frame; the display child stops.
    #[error("display: {0}")]
    Display(HalError),
    /// Switching the buzzer pin failed; the buzzer child stops.
    #[error("buzzer: {0}")]
    Buzzer(HalError),
}
