//! The sound card through `cpal` (ALSA): the microphone and the speaker.
//!
//! ```text
//!  cpal callback (ALSA thread): downmix to mono f32 ──try_send──▶ "mic-capture" thread
//!      "mic-capture": rubato to 16 kHz when the device runs at another rate, f32 → i16 ──▶ framing thread
//!  a device error (unplugged…) ──▶ Raw::Lost ──▶ the audio_io child fails; the supervisor reopens with backoff
//! ```
//!
//! The callback never blocks or allocates more than one chunk; if the capture thread falls behind,
//! chunks are dropped. Playback opens the output at the WAV's own rate when the device takes it
//! (ALSA's `plug`/`dmix` devices do), otherwise at the device's rate with the sound resampled.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, Sample, SampleFormat, SizedSample};
use rubato::Resampler;

use crate::echo::{EchoReference, SoundStarts};
use crate::mic::{FrameStream, Microphone, Raw, spawn_framer};
use crate::playback::Player;
use crate::{AudioError, SAMPLE_RATE, VadConfig};

/// How errors name a device: `microphone "hw:1"`, or `the default speaker` when unset.
fn label(name: Option<&str>, input: bool) -> String {
    let what = if input { "microphone" } else { "speaker" };
    name.map_or_else(|| format!("the default {what}"), |name| format!("{what} {name:?}"))
}

/// `device`'s library failed at `action`.
fn failed(device: &str, action: &'static str, source: impl std::error::Error + Send + Sync + 'static) -> AudioError {
    AudioError::DeviceFailed { device: device.to_owned(), action, source: Box::new(source) }
}

/// An ALSA device by name (`hw:CARD=…`, `plughw:1,0`, `default`…), or the default one when unset.
fn device(name: Option<&str>, input: bool) -> Result<cpal::Device, AudioError> {
    let host = cpal::default_host();
    let what = if input { "microphone" } else { "speaker" };
    let Some(name) = name else {
        let device = if input { host.default_input_device() } else { host.default_output_device() };
        return device
            .ok_or_else(|| AudioError::Device { device: label(None, input), problem: "there is none".into() });
    };
    let devices = if input { host.input_devices() } else { host.output_devices() }
        .map_err(|error| failed(&label(Some(name), input), "list the devices", error))?;
    let mut known = Vec::new();
    for device in devices {
        let id = device.id().map(|id| id.to_string()).unwrap_or_default();
        let pcm = id.split_once(':').map_or(id.as_str(), |(_, pcm)| pcm).to_owned();
        if pcm == name || id == name || device.to_string() == name {
            return Ok(device);
        }
        known.push(pcm);
    }
    Err(AudioError::Device {
        device: label(Some(name), input),
        problem: format!("there is no {what} of that name: expected one of {}", known.join(", ")),
    })
}

/// The robot's microphone: `audio.capture.device` through cpal.
#[derive(Clone, Debug)]
pub struct CpalMicrophone {
    /// Unset: the default device.
    pub device: Option<String>,
}

/// Device audio handed from the cpal callback to the capture thread.
enum Captured {
    /// Mono samples, and when the callback received them (the last one's capture).
    Chunk(Vec<f32>, tokio::time::Instant),
    Failed(String),
}

impl Microphone for CpalMicrophone {
    fn open(&self, vad: &VadConfig, echo: Option<EchoReference>) -> Result<FrameStream, AudioError> {
        let (raw, frames) = spawn_framer(vad, echo)?;
        let (opened, open_result) = std::sync::mpsc::channel::<Result<(), AudioError>>();
        let name = self.device.clone();
        std::thread::Builder::new()
            .name("mic-capture".into())
            .spawn(move || {
                let (chunks, incoming) = std::sync::mpsc::sync_channel::<Captured>(64);
                let started = start_capture(name.as_deref(), chunks);
                let (stream, rate) = match started {
                    Ok(started) => started,
                    Err(error) => {
                        let _ = opened.send(Err(error));
                        return;
                    }
                };
                let _ = opened.send(Ok(()));
                tracing::info!(device = name.as_deref().unwrap_or("default"), rate, "microphone open");
                let mut to_16k = match Resampling::new(rate) {
                    Ok(resampling) => resampling,
                    Err(error) => {
                        let _ = raw.send(Raw::Lost(error.to_string()));
                        return;
                    }
                };
                for captured in incoming {
                    match captured {
                        Captured::Chunk(samples, at) => {
                            let pcm: Vec<i16> = to_16k.push(&samples).into_iter().map(i16::from_sample).collect();
                            if !pcm.is_empty() && raw.send(Raw::Samples { samples: pcm, at }).is_err() {
                                break;
                            }
                        }
                        Captured::Failed(error) => {
                            let _ = raw.send(Raw::Lost(error));
                            break;
                        }
                    }
                }
                drop(stream);
            })
            .map_err(|error| AudioError::Thread { thread: "capture", problem: format!("cannot start: {error}") })?;
        open_result
            .recv()
            .map_err(|_| AudioError::Thread { thread: "capture", problem: "stopped while opening".into() })??;
        Ok(FrameStream::new(frames, Box::new(())))
    }
}

fn start_capture(
    name: Option<&str>,
    chunks: std::sync::mpsc::SyncSender<Captured>,
) -> Result<(cpal::Stream, u32), AudioError> {
    let label = label(name, true);
    let device = device(name, true)?;
    let supported = device.default_input_config().map_err(|error| failed(&label, "tell its format", error))?;
    let (channels, rate) = (usize::from(supported.channels()), supported.sample_rate());
    let config = supported.config();
    let report = chunks.clone();
    let on_error = move |error: cpal::Error| {
        tracing::warn!(%error, "microphone error");
        if matches!(error.kind(), cpal::ErrorKind::Xrun) {
            return;
        }
        let _ = report.try_send(Captured::Failed(error.to_string()));
    };
    fn build<T: SizedSample + Send + 'static>(
        device: &cpal::Device,
        config: cpal::StreamConfig,
        channels: usize,
        chunks: std::sync::mpsc::SyncSender<Captured>,
        on_error: impl FnMut(cpal::Error) + Send + 'static,
    ) -> Result<cpal::Stream, cpal::Error>
    where
        f32: FromSample<T>,
    {
        device.build_input_stream(
            config,
            move |data: &[T], _: &cpal::InputCallbackInfo| {
                let mono = data
                    .chunks(channels)
                    .map(|frame| frame.iter().map(|&s| f32::from_sample(s)).sum::<f32>() / channels as f32)
                    .collect();
                let _ = chunks.try_send(Captured::Chunk(mono, tokio::time::Instant::now()));
            },
            on_error,
            Some(Duration::from_millis(500)),
        )
    }
    let stream = match supported.sample_format() {
        SampleFormat::F32 => build::<f32>(&device, config, channels, chunks, on_error),
        SampleFormat::I16 => build::<i16>(&device, config, channels, chunks, on_error),
        SampleFormat::I32 => build::<i32>(&device, config, channels, chunks, on_error),
        SampleFormat::U8 => build::<u8>(&device, config, channels, chunks, on_error),
        other => {
            let problem = format!("it delivers {other:?} samples: expected f32, i16, i32 or u8");
            return Err(AudioError::Device { device: label, problem });
        }
    }
    .map_err(|error| failed(&label, "open", error))?;
    stream.play().map_err(|error| failed(&label, "start", error))?;
    Ok((stream, rate))
}

/// Streaming conversion of one channel to 16 kHz (nothing to do at 16 kHz).
enum Resampling {
    None,
    Fft { resampler: Box<rubato::Fft<f32>>, pending: Vec<f32>, out: Vec<f32> },
}

impl Resampling {
    fn new(rate: u32) -> Result<Resampling, AudioError> {
        if rate == SAMPLE_RATE {
            return Ok(Resampling::None);
        }
        let resampler = rubato::Fft::<f32>::new(rate as usize, SAMPLE_RATE as usize, 1024, 1, rubato::FixedSync::Input)
            .map_err(|error| AudioError::Device {
                device: "the microphone's resampler".into(),
                problem: format!("cannot resample {rate} Hz to {SAMPLE_RATE} Hz: {error}"),
            })?;
        let out = vec![0.0; resampler.output_frames_max()];
        Ok(Resampling::Fft { resampler: Box::new(resampler), pending: Vec::new(), out })
    }

    fn push(&mut self, samples: &[f32]) -> Vec<f32> {
        let Resampling::Fft { resampler, pending, out } = self else { return samples.to_vec() };
        pending.extend_from_slice(samples);
        let mut converted = Vec::new();
        loop {
            let needed = resampler.input_frames_next();
            if pending.len() < needed {
                return converted;
            }
            let capacity = out.len();
            let input = rubato::audioadapter_buffers::direct::InterleavedSlice::new(&pending[..needed], 1, needed);
            let output = rubato::audioadapter_buffers::direct::InterleavedSlice::new_mut(&mut out[..], 1, capacity);
            let (Ok(input), Ok(mut output)) = (input, output) else { return converted };
            match resampler.process_into_buffer(&input, &mut output, None) {
                Ok((_, written)) => converted.extend_from_slice(&out[..written]),
                Err(error) => tracing::warn!(%error, "resampling failed; a chunk was dropped"),
            }
            pending.drain(..needed);
        }
    }
}

/// The robot's speaker: `audio.tts.device` through cpal.
#[derive(Clone, Debug)]
pub struct CpalPlayer {
    /// Unset: the default device.
    pub device: Option<String>,
}

impl Player for CpalPlayer {
    fn play<'a>(
        &'a self,
        wav: &'a Path,
        _text: &'a str,
        _duration: Duration,
        starts: SoundStarts,
    ) -> std::pin::Pin<Box<dyn Future<Output = Result<(), AudioError>> + Send + 'a>> {
        Box::pin(async move {
            let (done, finished) = tokio::sync::oneshot::channel();
            let stop = Arc::new(AtomicBool::new(false));
            let (name, wav, stopping) = (self.device.clone(), wav.to_owned(), Arc::clone(&stop));
            std::thread::Builder::new()
                .name("speaker".into())
                .spawn(move || {
                    let _ = done.send(play_blocking(name.as_deref(), &wav, &stopping, starts));
                })
                .map_err(|error| AudioError::Thread {
                    thread: "playback",
                    problem: format!("cannot start: {error}"),
                })?;
            // The TTS child's timeout drops this future: the thread then stops the stream.
            let _stop_on_drop = StopOnDrop(stop);
            finished
                .await
                .map_err(|_| AudioError::Thread { thread: "playback", problem: "stopped without an answer".into() })?
        })
    }
}

struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

// The speaker thread is a device thread: it waits in real time for the sound card.
#[allow(clippy::disallowed_methods)]
fn play_blocking(name: Option<&str>, wav: &Path, stop: &AtomicBool, starts: SoundStarts) -> Result<(), AudioError> {
    let unreadable = |error: hound::Error| AudioError::Wav { path: wav.to_owned(), source: error.into() };
    let (mut sound, rate) =
        crate::wav::decode_mono(hound::WavReader::open(wav).map_err(unreadable)?).map_err(unreadable)?;
    let label = label(name, false);
    let device = device(name, false)?;
    let at_wav_rate = device
        .supported_output_configs()
        .map_err(|error| failed(&label, "list its formats", error))?
        .filter(|range| range.sample_format() == SampleFormat::F32 || range.sample_format() == SampleFormat::I16)
        .find_map(|range| range.try_with_sample_rate(rate));
    let supported = match at_wav_rate {
        Some(supported) => supported,
        None => device.default_output_config().map_err(|error| failed(&label, "tell its format", error))?,
    };
    if supported.sample_rate() != rate {
        sound = crate::wav::resample(&sound, rate, supported.sample_rate());
    }
    let channels = usize::from(supported.channels());
    let total = sound.len();
    let sound = Arc::new(sound);
    let position = Arc::new(AtomicUsize::new(0));
    let (errors, failure) = std::sync::mpsc::channel::<cpal::Error>();
    let on_error = move |error: cpal::Error| {
        let _ = errors.send(error);
    };
    fn build<T: SizedSample + FromSample<f32> + Send + 'static>(
        device: &cpal::Device,
        config: cpal::StreamConfig,
        channels: usize,
        sound: Arc<Vec<f32>>,
        position: Arc<AtomicUsize>,
        heard: Arc<OnceLock<tokio::time::Instant>>,
        on_error: impl FnMut(cpal::Error) + Send + 'static,
    ) -> Result<cpal::Stream, cpal::Error> {
        device.build_output_stream(
            config,
            move |out: &mut [T], info: &cpal::OutputCallbackInfo| {
                if heard.get().is_none() {
                    // The first samples are heard when the device plays what this callback fills.
                    // (Only noted here: the speaker thread tells the echo reference.)
                    let timestamp = info.timestamp();
                    let latency = timestamp.playback.duration_since(timestamp.callback);
                    let _ = heard.set(tokio::time::Instant::now() + latency);
                }
                let start = position.load(Ordering::Relaxed);
                for (index, frame) in out.chunks_mut(channels).enumerate() {
                    let sample = sound.get(start + index).copied().unwrap_or(0.0);
                    frame.fill(T::from_sample(sample));
                }
                // Release: whoever sees the new position also sees the first callback's instant.
                position.store(start + out.len() / channels, Ordering::Release);
            },
            on_error,
            Some(Duration::from_millis(500)),
        )
    }
    // When the first samples are heard, as the first callback notes it.
    let heard = Arc::new(OnceLock::new());
    let first = Arc::clone(&heard);
    let config = supported.config();
    let stream = match supported.sample_format() {
        SampleFormat::I16 => build::<i16>(&device, config, channels, sound, Arc::clone(&position), first, on_error),
        SampleFormat::F32 => build::<f32>(&device, config, channels, sound, Arc::clone(&position), first, on_error),
        SampleFormat::I32 => build::<i32>(&device, config, channels, sound, Arc::clone(&position), first, on_error),
        other => {
            let problem = format!("it takes {other:?} samples: expected i16, f32 or i32");
            return Err(AudioError::Device { device: label, problem });
        }
    }
    .map_err(|error| failed(&label, "open", error))?;
    stream.play().map_err(|error| failed(&label, "start", error))?;
    let mut starts = Some(starts);
    loop {
        if stop.load(Ordering::Relaxed) {
            return Err(AudioError::Device { device: label, problem: "playback was stopped".into() });
        }
        // Read before the stamp: a sound shorter than one callback may have played meanwhile.
        let played = position.load(Ordering::Acquire) >= total;
        if let Some(heard) = heard.get()
            && let Some(starts) = starts.take()
        {
            starts.at(*heard);
        }
        if played {
            break;
        }
        if let Ok(error) = failure.try_recv() {
            return Err(failed(&label, "keep playing", error));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the device's buffer play out before the stream closes.
    std::thread::sleep(Duration::from_millis(100));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_48k_to_16k_keeps_the_duration() {
        let mut resampling = Resampling::new(48_000).expect("a resampler");
        let tone: Vec<f32> = (0..48_000).map(|i| (i as f32 * 0.05).sin() * 0.5).collect();
        let out: usize = tone.chunks(480).map(|chunk| resampling.push(chunk).len()).sum();
        assert!((15_000..=16_000).contains(&out), "{out} samples for one second");
        assert!(matches!(Resampling::new(16_000), Ok(Resampling::None)));
    }
}
