//! Drawing the OLED face: the emotion's name, its glyph, a subtitle and the microphone line.
//!
//! Layout (128×64): the name at the top, the glyph in a large font below it, the subtitle and the
//! mic line at the bottom, on separate rows, so no two lines overlap even by a pixel.

use botronka_bus::{Emotion, Screen};
use botronka_hal::Frame;
use embedded_graphics::mono_font::MonoTextStyle;
use embedded_graphics::mono_font::ascii::{FONT_6X10, FONT_10X20};
use embedded_graphics::pixelcolor::BinaryColor;
use embedded_graphics::prelude::*;
use embedded_graphics::text::{Baseline, Text};

/// The face of each emotion, drawn in the large font below its name.
pub fn glyph(emotion: Emotion) -> &'static str {
    match emotion {
        Emotion::Greeting => "(^_^)/",
        Emotion::Happy => "^_^",
        Emotion::Suspicious => "(o_O)",
        Emotion::Lonely => "(._.)",
        Emotion::Stuck => "(>_<)",
        Emotion::Angry => "(!)",
        Emotion::Sleepy => "(-_-) zZ",
    }
}

/// The subtitle fits the panel's width in the small font.
pub(crate) const SUBTITLE_CHARS: usize = 21;

/// Renders a screen into a frame.
pub fn render(screen: &Screen) -> Frame {
    let mut frame = Frame::default();
    let small = MonoTextStyle::new(&FONT_6X10, BinaryColor::On);
    let large = MonoTextStyle::new(&FONT_10X20, BinaryColor::On);
    let subtitle: String = screen.subtitle.chars().take(SUBTITLE_CHARS).collect();
    let mic = if screen.mic_on { "MIC: ON" } else { "MIC: OFF" };
    let lines = [
        (screen.emotion.name(), small, Point::new(0, 0)),
        (glyph(screen.emotion), large, Point::new(0, 16)),
        (subtitle.as_str(), small, Point::new(0, 42)),
        (mic, small, Point::new(0, 54)),
    ];
    for (text, style, at) in lines {
        // Drawing into a frame cannot fail.
        let _ = Text::with_baseline(text, at, style, Baseline::Top).draw(&mut frame);
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows_lit(frame: &Frame, rows: std::ops::Range<u32>) -> bool {
        rows.into_iter().any(|y| (0..128).any(|x| frame.get(x, y)))
    }

    #[test]
    fn every_emotion_draws_name_glyph_subtitle_and_mic_on_separate_rows() {
        for emotion in Emotion::ALL {
            let frame = render(&Screen { emotion, subtitle: "42cm anna FRIEND".into(), mic_on: true });
            assert!(rows_lit(&frame, 0..10), "{emotion}: name");
            assert!(rows_lit(&frame, 16..36), "{emotion}: glyph");
            assert!(rows_lit(&frame, 42..52), "{emotion}: subtitle");
            assert!(rows_lit(&frame, 54..64), "{emotion}: mic");
            assert!(!rows_lit(&frame, 52..54), "{emotion}: subtitle and mic lines do not touch");
        }
    }

    #[test]
    fn faces_differ_and_long_subtitles_are_cut() {
        let frames: Vec<Frame> = Emotion::ALL
            .iter()
            .map(|emotion| render(&Screen { emotion: *emotion, subtitle: String::new(), mic_on: false }))
            .collect();
        for (i, a) in frames.iter().enumerate() {
            for b in &frames[i + 1..] {
                assert_ne!(a, b);
            }
        }
        let long = render(&Screen { emotion: Emotion::Happy, subtitle: "x".repeat(40), mic_on: false });
        let cut = render(&Screen { emotion: Emotion::Happy, subtitle: "x".repeat(SUBTITLE_CHARS), mic_on: false });
        assert_eq!(long, cut);
    }
}
