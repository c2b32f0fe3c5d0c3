//! The microphone's high-pass filter: a DC offset, the mains' 50/60 Hz fundamental and rumble below
//! about 85 Hz are taken out of every captured sample before anything judges it, as WebRTC's audio
//! processing does before its echo canceller (the speaker's reference is not filtered, as in WebRTC).
//!
//! A cheap microphone's DC offset is not speech, but it is loud: the noise floor (the quietest
//! frame of the last second) would hold it, and a voice is speech only `noise_margin_db` above
//! the floor, so a soft voice over the offset was never heard. The echo canceller cannot model
//! it either (the speaker never played it). Speech lies above 100 Hz, where the filter passes
//! within 0.5 dB.

use sonora_common_audio::cascaded_biquad_filter::{BiQuadCoefficients, CascadedBiQuadFilter};

/// WebRTC's high-pass filter at 16 kHz (`modules/audio_processing/high_pass_filter.cc`, BSD-3-Clause,
/// the WebRTC project authors): three biquads, −68 dB at 50 Hz, −45 dB at 60 Hz, −14 dB at 80 Hz,
/// within 0.5 dB from 100 Hz up.
const COEFFICIENTS_16KHZ: [BiQuadCoefficients; 3] = [
    BiQuadCoefficients { b: [0.877_353_97, -1.754_684, 0.877_353_97], a: [-1.881_687_3, 0.888_058_5] },
    BiQuadCoefficients { b: [1.0, -1.999_810_1, 1.0], a: [-1.976_035_5, 0.977_970_84] },
    BiQuadCoefficients { b: [1.0, -1.999_669_2, 1.0], a: [-1.994_265_8, 0.995_486_14] },
];

/// A high-pass filter over one stream of 16 kHz samples (it keeps the stream's state between calls).
pub struct HighPass {
    filter: CascadedBiQuadFilter,
    buffer: Vec<f32>,
}

impl std::fmt::Debug for HighPass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("HighPass(16 kHz)")
    }
}

impl Default for HighPass {
    fn default() -> HighPass {
        HighPass { filter: CascadedBiQuadFilter::new(&COEFFICIENTS_16KHZ), buffer: Vec::new() }
    }
}

impl HighPass {
    /// The next samples of the stream, filtered.
    pub fn filter(&mut self, samples: &[i16]) -> Vec<i16> {
        self.buffer.clear();
        self.buffer.extend(samples.iter().map(|&sample| f32::from(sample)));
        self.filter.process_in_place(&mut self.buffer);
        // `as` saturates: a step past full scale comes out as full scale, never wrapped.
        self.buffer.iter().map(|&sample| sample.round() as i16).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RMS of a tone of `hz` at amplitude `level`, plus `offset`, after a second through the filter.
    fn rms_after(hz: f32, level: f32, offset: f32) -> f64 {
        let mut high_pass = HighPass::default();
        let tone: Vec<i16> = (0..32_000)
            .map(|i| (offset + level * (std::f32::consts::TAU * hz * i as f32 / 16_000.0).sin()) as i16)
            .collect();
        // Fed in frames, as the microphone's framer does: the state carries over.
        let out: Vec<i16> = tone.chunks(480).flat_map(|frame| high_pass.filter(frame)).collect();
        let settled = &out[16_000..];
        (settled.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / settled.len() as f64).sqrt()
    }

    #[test]
    fn a_dc_offset_and_mains_hum_are_taken_out_and_a_voices_frequencies_pass() {
        assert!(rms_after(0.0, 0.0, 3_000.0) < 1.0, "a DC offset of 3000");
        assert!(rms_after(50.0, 5_000.0, 0.0) < 5_000.0 / 2f64.sqrt() * 0.001, "50 Hz mains hum −60 dB");
        for hz in [120.0, 300.0, 1_000.0, 3_400.0] {
            let passed = rms_after(hz, 10_000.0, 2_000.0) / (10_000.0 / 2f64.sqrt());
            assert!((0.94..=1.06).contains(&passed), "{hz} Hz over a DC offset: {passed}");
        }
    }
}
