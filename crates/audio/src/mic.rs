//! Microphones: a device's audio in, classified 16 kHz frames out.
//!
//! ```text
//!  device thread (cpal callback, or the simulator's speech) ──raw 16 kHz i16──▶ framing thread
//!      framing thread: cut into `vad.frame_ms` frames, webrtc-vad ──▶ bounded channel ──▶ audio_io
//! ```
//!
//! Capture runs all the time the child does; `audio_io` throws frames away while the mic may not
//! open and drains what is queued before a recording starts, so a recording never holds audio
//! from before it opened. The framing thread drops frames when `audio_io` is not reading
//! (the channel is bounded), and a lost device ends the stream with [`Captured::Lost`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use botronka_bus::AbortOnDrop;
use tokio::sync::mpsc;

use crate::vad::{Classifier, Frame};
use crate::{SAMPLE_RATE, VadConfig};

/// What a microphone delivers.
#[derive(Clone, Debug, PartialEq)]
pub enum Captured {
    Frame(Frame),
    /// The device failed; no frames follow.
    Lost(String),
}

/// Frames from an open microphone; dropping it closes the device.
pub struct FrameStream {
    frames: mpsc::Receiver<Captured>,
    _device: Box<dyn Send>,
}

impl std::fmt::Debug for FrameStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameStream").finish_non_exhaustive()
    }
}

/// How many frames may wait for `audio_io` (about 2 s of 30 ms frames).
pub const FRAME_QUEUE: usize = 64;

impl FrameStream {
    /// `device` is kept alive as long as the stream (a cpal stream, a task guard…).
    pub fn new(frames: mpsc::Receiver<Captured>, device: Box<dyn Send>) -> FrameStream {
        FrameStream { frames, _device: device }
    }

    /// The next frame; `None` when the device is gone without saying why.
    pub async fn recv(&mut self) -> Option<Captured> {
        self.frames.recv().await
    }

    /// Throws away what was captured before now.
    pub fn drain(&mut self) -> Option<String> {
        while let Ok(captured) = self.frames.try_recv() {
            if let Captured::Lost(error) = captured {
                return Some(error);
            }
        }
        None
    }
}

/// A microphone the `audio_io` child opens at every (re)start.
pub trait Microphone: Send + Sync {
    fn open(&self, vad: &VadConfig) -> Result<FrameStream, String>;
}

/// Raw 16 kHz mono audio for the framing thread.
#[derive(Debug)]
pub enum Raw {
    Samples(Vec<i16>),
    Lost(String),
}

/// Starts a framing thread: raw audio in (`SyncSender`, never blocks a device callback when
/// used with `try_send`), classified frames out.
pub fn spawn_framer(vad: &VadConfig) -> Result<(std::sync::mpsc::SyncSender<Raw>, mpsc::Receiver<Captured>), String> {
    let (raw, raw_in) = std::sync::mpsc::sync_channel::<Raw>(256);
    let (frames, frames_out) = mpsc::channel(FRAME_QUEUE);
    let frame_samples = (SAMPLE_RATE * vad.frame_ms / 1000) as usize;
    let aggressiveness = vad.aggressiveness;
    std::thread::Builder::new()
        .name("mic-frames".into())
        .spawn(move || {
            let mut classifier = Classifier::new(aggressiveness);
            let mut pending: Vec<i16> = Vec::with_capacity(frame_samples * 2);
            while let Ok(raw) = raw_in.recv() {
                match raw {
                    Raw::Samples(samples) => {
                        pending.extend_from_slice(&samples);
                        let whole = pending.len() / frame_samples * frame_samples;
                        for chunk in pending[..whole].chunks_exact(frame_samples) {
                            match frames.try_send(Captured::Frame(classifier.classify(chunk.to_vec()))) {
                                Ok(()) | Err(mpsc::error::TrySendError::Full(_)) => {}
                                Err(mpsc::error::TrySendError::Closed(_)) => return,
                            }
                        }
                        pending.drain(..whole);
                    }
                    Raw::Lost(error) => {
                        let _ = frames.blocking_send(Captured::Lost(error));
                        return;
                    }
                }
            }
        })
        .map_err(|error| format!("cannot start the microphone's framing thread: {error}"))?;
    Ok((raw, frames_out))
}

/// The simulator's microphone: the room's quiet, and what simulated people say as real audio.
///
/// `hear` queues 16 kHz speech; the microphone plays it in real time, one frame period after
/// another, through the same framing and VAD as a device would.
#[derive(Clone, Debug, Default)]
pub struct SimMicrophone {
    speech: Arc<Mutex<VecDeque<i16>>>,
}

impl SimMicrophone {
    /// Says `text` in a person's voice (espeak-ng, en-us, 150 words a minute) into the microphone.
    pub async fn say(&self, text: &str) -> Result<(), String> {
        // A file, not --stdout: espeak-ng cannot fill in a streamed WAV header's sizes.
        let wav = tempfile::Builder::new()
            .suffix(".wav")
            .tempfile()
            .map_err(|error| format!("cannot make a file for a simulated person's speech: {error}"))?;
        crate::voice::run_tool(
            tokio::process::Command::new("espeak-ng")
                .args(["-v", "en-us", "-s", "150", "-w"])
                .arg(wav.path())
                .args(["--", text]),
        )
        .await?;
        let speech = crate::stt::read_wav(wav.path())?;
        self.hear(&crate::f32_to_pcm(&speech));
        Ok(())
    }

    /// Queues speech (16 kHz mono), followed by a little silence.
    pub fn hear(&self, samples: &[i16]) {
        let mut speech = self.speech.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        speech.extend(samples);
        speech.extend(std::iter::repeat_n(0, SAMPLE_RATE as usize / 5));
    }
}

impl Microphone for SimMicrophone {
    fn open(&self, vad: &VadConfig) -> Result<FrameStream, String> {
        let (raw, frames) = spawn_framer(vad)?;
        let speech = Arc::clone(&self.speech);
        let period = Duration::from_millis(u64::from(vad.frame_ms));
        let frame_samples = (SAMPLE_RATE * vad.frame_ms / 1000) as usize;
        let playing = tokio::spawn(async move {
            let mut ticks = tokio::time::interval(period);
            ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                ticks.tick().await;
                let samples: Vec<i16> = {
                    let mut speech = speech.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                    let available = frame_samples.min(speech.len());
                    let mut samples: Vec<i16> = speech.drain(..available).collect();
                    samples.resize(frame_samples, 0);
                    samples
                };
                if let Err(std::sync::mpsc::TrySendError::Disconnected(_)) = raw.try_send(Raw::Samples(samples)) {
                    return;
                }
            }
        });
        Ok(FrameStream::new(frames, Box::new(AbortOnDrop(playing))))
    }
}
