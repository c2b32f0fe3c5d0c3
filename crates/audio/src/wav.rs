//! WAV files and PCM samples: read at any rate and channel count, checked, and brought to the
//! 16 kHz mono f32 that whisper and the echo gate work with.

use std::path::Path;

use crate::{AudioError, SAMPLE_RATE, WavError};

/// 16-bit PCM (the VAD's and the microphone's) as whisper's f32 in −1..1.
pub fn pcm_to_f32(samples: &[i16]) -> Vec<f32> {
    samples.iter().map(|&s| f32::from(s) / 32768.0).collect()
}

/// f32 audio (a WAV's, whisper's) as 16-bit PCM, clipped to full scale.
pub fn f32_to_pcm(samples: &[f32]) -> Vec<i16> {
    samples.iter().map(|&s| (s.clamp(-1.0, 1.0) * 32767.0) as i16).collect()
}

/// Reads a WAV file as 16 kHz mono f32 (any rate, any channel count, 16/24/32-bit or float).
pub fn read_wav(path: &Path) -> Result<Vec<f32>, AudioError> {
    let decoded = std::fs::File::open(path)
        .map_err(|error| WavError::Format(error.into()))
        .and_then(|file| decode_wav(std::io::BufReader::new(file)));
    decoded.map_err(|source| AudioError::Wav { path: path.to_owned(), source })
}

/// Writes 16-bit mono PCM at `rate` as a WAV file; the error names the file.
pub fn write_wav(path: &Path, rate: u32, samples: &[i16]) -> Result<(), AudioError> {
    let spec =
        hound::WavSpec { channels: 1, sample_rate: rate, bits_per_sample: 16, sample_format: hound::SampleFormat::Int };
    let written = hound::WavWriter::create(path, spec).and_then(|mut writer| {
        samples.iter().try_for_each(|&sample| writer.write_sample(sample))?;
        writer.finalize()
    });
    written.map_err(|error| AudioError::File {
        action: "write",
        path: path.to_owned(),
        source: std::io::Error::other(error),
    })
}

/// A WAV's bytes as 16 kHz mono f32; the error says what in them is wrong.
pub fn decode_wav<R: std::io::Read>(source: R) -> Result<Vec<f32>, WavError> {
    let (mono, rate) = decode_mono(hound::WavReader::new(source)?)?;
    if !(MIN_WAV_RATE..=MAX_WAV_RATE).contains(&rate) {
        return Err(WavError::Rate { rate });
    }
    if let Some(at) = mono.iter().position(|sample| !sample.is_finite()) {
        return Err(WavError::NotANumber { at, value: mono[at] });
    }
    Ok(resample(&mono, rate, SAMPLE_RATE))
}

/// The sample rates a WAV may have (telephone to studio).
pub(crate) const MIN_WAV_RATE: u32 = 4_000;
pub(crate) const MAX_WAV_RATE: u32 = 384_000;

/// A WAV's samples as mono f32 at its own rate (channels averaged).
pub fn decode_mono<R: std::io::Read>(mut reader: hound::WavReader<R>) -> Result<(Vec<f32>, u32), hound::Error> {
    let spec = reader.spec();
    let channels = usize::from(spec.channels.max(1));
    let samples: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Float => reader.samples::<f32>().collect::<Result<_, _>>(),
        hound::SampleFormat::Int => {
            if !(1..=32).contains(&spec.bits_per_sample) {
                return Err(hound::Error::FormatError("integer samples must have 1 to 32 bits"));
            }
            let scale = 1.0 / (1u64 << (spec.bits_per_sample - 1)) as f32;
            reader.samples::<i32>().map(|s| s.map(|s| s as f32 * scale)).collect::<Result<_, _>>()
        }
    }?;
    let mono = samples.chunks(channels).map(|frame| frame.iter().sum::<f32>() / frame.len() as f32).collect();
    Ok((mono, spec.sample_rate))
}

/// Linear-interpolation resampling (speech band only; enough for whisper).
pub fn resample(samples: &[f32], from: u32, to: u32) -> Vec<f32> {
    if from == to || samples.is_empty() {
        return samples.to_vec();
    }
    if from == 0 || to == 0 {
        return Vec::new();
    }
    let ratio = f64::from(from) / f64::from(to);
    let len = (samples.len() as f64 / ratio).floor() as usize;
    (0..len)
        .map(|i| {
            let position = i as f64 * ratio;
            let at = position as usize;
            let fraction = (position - at as f64) as f32;
            let next = samples.get(at + 1).copied().unwrap_or(samples[at]);
            samples[at] * (1.0 - fraction) + next * fraction
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wav_whose_header_says_0_hz_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("zero.wav");
        write_wav(&path, 16_000, &[0; 1600]).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        // The sample rate, and the byte rate that must agree with it.
        bytes[24..28].copy_from_slice(&0u32.to_le_bytes());
        bytes[28..32].copy_from_slice(&0u32.to_le_bytes());
        std::fs::write(&path, bytes).unwrap();
        let error = read_wav(&path).unwrap_err();
        assert!(matches!(error, AudioError::Wav { source: WavError::Rate { rate: 0 }, .. }), "{error:?}");
        let message = error.to_string();
        assert!(message.contains("zero.wav") && message.contains("0 Hz: expected 4000 to 384000 Hz"), "{message}");
        assert!(resample(&[0.5; 10], 0, SAMPLE_RATE).is_empty(), "no endless resampling");
    }

    #[test]
    fn resampling_keeps_duration_and_level() {
        let tone: Vec<f32> =
            (0..22_050).map(|i| (i as f32 / 22_050.0 * 440.0 * std::f32::consts::TAU).sin() * 0.5).collect();
        let resampled = resample(&tone, 22_050, 16_000);
        assert_eq!(resampled.len(), 16_000);
        let peak = resampled.iter().fold(0.0f32, |m, s| m.max(s.abs()));
        assert!((peak - 0.5).abs() < 0.02, "{peak}");
    }
}
