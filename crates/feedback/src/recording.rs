//! The OLED in an MCAP recording: each screen the display shows, rendered into the panel's own
//! frame, on `/botronka/display` as Foxglove's `foxglove.CompressedImage` (a 128×64 PNG, about
//! 300 bytes, where a `RawImage` would take 11 kB of base64 each time a distance changes), so a
//! viewer sees exactly what the robot's face showed and when.

use botronka_bus::record::channels::{ChannelSpec, View, compressed_image, compressed_image_schema};
use botronka_bus::{Envelope, Event};
use serde_json::Value;

use crate::face::render;

/// The display's channel.
pub const DISPLAY_TOPIC: &str = "/botronka/display";

/// Renders [`Event::ScreenShown`] onto [`DISPLAY_TOPIC`].
#[derive(Debug, Default)]
pub struct DisplayView;

impl View for DisplayView {
    fn channel(&self) -> ChannelSpec {
        ChannelSpec {
            topic: DISPLAY_TOPIC.into(),
            schema_name: "foxglove.CompressedImage".into(),
            schema: compressed_image_schema(),
        }
    }

    fn message(&mut self, envelope: &Envelope, time_ns: u64) -> Option<Value> {
        let Event::ScreenShown(screen) = &envelope.event else { return None };
        let png = render(screen)
            .to_png(1)
            .inspect_err(|error| tracing::error!(%error, "the display frame did not encode; not recorded"))
            .ok()?;
        Some(compressed_image(time_ns, "oled", "png", &png))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::Engine as _;
    use botronka_bus::{Bus, Emotion, RuntimeState, Screen, Source};
    use serde_json::json;

    #[test]
    fn a_screen_becomes_the_panels_own_pixels_as_a_png() {
        let bus = Bus::new(8, RuntimeState::default());
        let screen = Screen { emotion: Emotion::Happy, subtitle: "42cm ANNA FRIEND".into(), mic_on: true };
        let shown = bus.publish(Source::Display, Event::ScreenShown(screen.clone()));
        let image = DisplayView.message(&shown, 1_500_000_000).expect("an image");
        assert_eq!(image["timestamp"], json!({ "sec": 1, "nsec": 500_000_000 }));
        assert_eq!(image["format"], "png");
        let png = base64::engine::general_purpose::STANDARD.decode(image["data"].as_str().unwrap()).unwrap();
        assert!(png.len() < 1500, "{} bytes", png.len());
        let decoded = image::load_from_memory(&png).unwrap().to_luma8();
        assert_eq!(decoded.dimensions(), (128, 64));
        let frame = render(&screen);
        for (x, y, pixel) in decoded.enumerate_pixels() {
            assert_eq!(pixel.0[0] == 255, frame.get(x, y), "pixel {x},{y}");
        }
        let other = bus.publish(Source::Display, Event::EmotionShown { emotion: Emotion::Happy });
        assert_eq!(DisplayView.message(&other, 0), None);
    }
}
