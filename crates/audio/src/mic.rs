//! Microphones: a device's audio in, classified 16 kHz frames out.
//!
//! ```text
//!  device thread (cpal callback, or the simulator's speech) ──raw 16 kHz i16──▶ framing thread
//!      framing thread: cut into `vad.frame_ms` frames, high-passed (no DC offset, no 50/60 Hz),
//!      the robot's voice cancelled (AEC3, against what the speaker played), webrtc-vad
//!      ──▶ bounded channel ──▶ audio_io
//! ```
//!
//! Capture runs all the time the child does; `audio_io` throws frames away while the mic may not
//! open and drains what is queued before a recording starts, so a recording never holds audio
//! from before it opened. The framing thread drops frames when `audio_io` is not reading
//! (the channel is bounded), and a lost device ends the stream with [`Captured::Lost`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use botronka_bus::{AbortOnDrop, Bus, RuntimeState};
use botronka_hal::sim::RoomConfig;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use crate::canceller::EchoCanceller;
use crate::echo::EchoReference;
use crate::high_pass::HighPass;
use crate::vad::{Classifier, Frame};
use crate::{AudioError, SAMPLE_RATE, VadConfig};

/// What a microphone delivers.
#[derive(Clone, Debug, PartialEq)]
pub enum Captured {
    /// A frame, and when its last sample was captured (the echo gate compares it with what the
    /// speaker played then, however late `audio_io` reads it).
    Frame {
        /// The classified frame, `vad.frame_ms` of 16 kHz audio.
        frame: Frame,
        /// When its last sample was captured (tokio's clock), however late it is read.
        at: Instant,
    },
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
    /// Opens the device and frames what it captures with `vad`'s frame length and aggressiveness,
    /// cancelling what `echo` says the speaker played when given; dropping the stream closes the
    /// device.
    fn open(&self, vad: &VadConfig, echo: Option<EchoReference>) -> Result<FrameStream, AudioError>;
}

/// Raw 16 kHz mono audio for the framing thread.
#[derive(Debug)]
pub enum Raw {
    /// Samples, and when the last of them was captured.
    Samples {
        /// 16 kHz mono PCM in capture order, any number of samples (the framer cuts the frames).
        samples: Vec<i16>,
        /// When the last of them was captured (tokio's clock).
        at: Instant,
    },
    /// The device failed (its error, for the log): the framer passes it on as [`Captured::Lost`] and stops.
    Lost(String),
}

/// Starts a framing thread: raw audio in (`SyncSender`, never blocks a device callback when
/// used with `try_send`), classified frames out: high-passed ([`HighPass`]: no DC offset, no 50/60 Hz
/// mains fundamental), then the speaker's sound taken out of them when `echo` says what it played.
pub fn spawn_framer(
    vad: &VadConfig,
    echo: Option<EchoReference>,
) -> Result<(std::sync::mpsc::SyncSender<Raw>, mpsc::Receiver<Captured>), AudioError> {
    let (raw, raw_in) = std::sync::mpsc::sync_channel::<Raw>(256);
    let (frames, frames_out) = mpsc::channel(FRAME_QUEUE);
    let frame_samples = (SAMPLE_RATE * vad.frame_ms / 1000) as usize;
    let aggressiveness = vad.aggressiveness;
    std::thread::Builder::new()
        .name("mic-frames".into())
        .spawn(move || {
            let mut classifier = Classifier::new(aggressiveness);
            let mut high_pass = HighPass::default();
            let mut canceller = echo.map(EchoCanceller::new);
            let mut pending: Vec<i16> = Vec::with_capacity(frame_samples * 2);
            let mut last_at: Option<Instant> = None;
            // Frames dropped because `audio_io` fell behind, said at 1, 2, 4, 8, … so a long stall
            // is visible without flooding the log.
            let mut dropped: u64 = 0;
            while let Ok(raw) = raw_in.recv() {
                match raw {
                    Raw::Samples { samples, at } => {
                        pending.extend_from_slice(&samples);
                        let whole = pending.len() / frame_samples * frame_samples;
                        for (index, chunk) in pending[..whole].chunks_exact(frame_samples).enumerate() {
                            // The samples captured after this frame's last one.
                            let later = pending.len() - (index + 1) * frame_samples;
                            // Never before the frame before (a device may hand over audio in bursts).
                            let at = at.checked_sub(samples_last(later)).unwrap_or(at);
                            let at = *last_at.insert(last_at.map_or(at, |last| at.max(last)));
                            let chunk = high_pass.filter(chunk);
                            let frame = match canceller.as_mut() {
                                Some(canceller) => {
                                    let cleaned = canceller.clean(&chunk, at);
                                    let speech = classifier.classify(cleaned.suppressed).speech;
                                    Frame { samples: cleaned.linear, speech, echo_removed_db: cleaned.echo_removed_db }
                                }
                                None => classifier.classify(chunk),
                            };
                            match frames.try_send(Captured::Frame { frame, at }) {
                                Ok(()) => {}
                                Err(mpsc::error::TrySendError::Full(_)) => {
                                    dropped += 1;
                                    if dropped.is_power_of_two() {
                                        tracing::warn!(dropped, "audio_io is behind: microphone frames dropped");
                                    }
                                }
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
        .map_err(|error| AudioError::Thread {
            thread: "microphone's framing",
            problem: format!("cannot start: {error}"),
        })?;
    Ok((raw, frames_out))
}

/// How long `samples` samples at 16 kHz last.
pub(crate) fn samples_last(samples: usize) -> Duration {
    Duration::from_secs_f64(samples as f64 / f64::from(SAMPLE_RATE))
}

/// The simulator's microphone: what simulated people say as real audio, and the room.
///
/// `hear` queues 16 kHz speech; the microphone plays it in real time through the same framing
/// and VAD as a device would. The room keeps its own clock, as a sound card does: a frame for
/// every frame period that has passed, stamped with when it ends, so a busy machine delays
/// frames but never slows or shifts the room's sound against the speaker's. With a [`RoomConfig`] the robot's
/// own sounds are mixed in: what its speaker plays ([`SimMicrophone::robot_plays`], at
/// `voice_level` after `voice_delay_ms`), motor hum while the wheels turn and the buzzer's tone
/// while it sounds, as the state says ([`SimMicrophone::hears_the_robot`]): the hum starts with
/// the sample of the state's `moving_since`, however late the room reads it.
#[derive(Clone, Debug, Default)]
pub struct SimMicrophone {
    sound: Arc<Mutex<RoomSound>>,
}

/// What reaches the simulated microphone next.
#[derive(Debug, Default)]
struct RoomSound {
    room: RoomConfig,
    /// People's speech, queued one utterance after another.
    people: VecDeque<i16>,
    /// People's samples played so far.
    people_played: u64,
    /// Where each queued utterance's last audible sample is, counted as `people_played` counts.
    speech_ends: VecDeque<u64>,
    /// When the last audible sample of each utterance reached the microphone.
    finished: Vec<Instant>,
    /// The robot's voice as the microphone will hear it (level and delay applied), mixed.
    voice: VecDeque<f32>,
    /// The robot's state, for its motors and buzzer, and the instant its clock counts from.
    robot: Option<(watch::Receiver<RuntimeState>, Instant)>,
    /// Samples played so far (the buzzer's phase, the noise generator's state).
    clock: u64,
    /// When the last sample played so far was heard.
    heard_until: Option<Instant>,
    noise: u32,
}

/// The buzzer's tone in the room, Hz (a square wave).
const BUZZER_HZ: u64 = 2_000;

/// A sample louder than this is speech, for telling when a person's words end.
const AUDIBLE: u16 = 300;

impl RoomSound {
    /// The next `len` samples, the last of them heard at `now`.
    fn next_frame(&mut self, len: usize, now: Instant) -> Vec<i16> {
        self.heard_until = Some(now);
        let (motor, buzzer) = match &self.robot {
            Some((state, started)) => {
                let state = state.borrow();
                (Some((state.moving, *started + state.moving_since)), state.buzzer_active)
            }
            None => (None, false),
        };
        let first = now.checked_sub(samples_last(len.saturating_sub(1))).unwrap_or(now);
        let frame = (0..len)
            .map(|index| {
                let at = first + samples_last(index);
                let hum = motor.map_or(0.0, |(moving, since)| match (moving, at >= since) {
                    (true, true) => self.room.spin_up(at - since),
                    (false, false) => 1.0,
                    _ => 0.0,
                });
                let person = self.people.pop_front();
                self.people_played += u64::from(person.is_some());
                let mut sample = f32::from(person.unwrap_or(0)) / 32768.0;
                sample += self.voice.pop_front().unwrap_or(0.0);
                if hum > 0.0 {
                    // xorshift32: a hum that is the same in every run.
                    self.noise ^= self.noise << 13;
                    self.noise ^= self.noise >> 17;
                    self.noise ^= self.noise << 5;
                    sample += hum * self.room.motor_level * (self.noise as f32 / u32::MAX as f32 * 2.0 - 1.0);
                }
                if buzzer {
                    let high = (self.clock * BUZZER_HZ * 2 / u64::from(SAMPLE_RATE)).is_multiple_of(2);
                    sample += if high { self.room.buzzer_level } else { -self.room.buzzer_level };
                }
                self.clock += 1;
                (sample.clamp(-1.0, 1.0) * 32767.0) as i16
            })
            .collect();
        while self.speech_ends.front().is_some_and(|&end| end < self.people_played) {
            self.speech_ends.pop_front();
            self.finished.push(now);
        }
        frame
    }
}

impl RoomSound {
    /// How many samples from the next one to be heard the speaker's sound of now reaches the mic:
    /// `voice_delay_ms`, plus the time that passed since the last sample was heard.
    fn voice_reaches_mic(&self) -> usize {
        let since_heard =
            self.heard_until.map_or(Duration::ZERO, |heard| Instant::now().saturating_duration_since(heard));
        let delay = Duration::from_millis(u64::from(self.room.voice_delay_ms)) + since_heard;
        (delay.as_secs_f64() * f64::from(SAMPLE_RATE)) as usize
    }
}

impl SimMicrophone {
    /// A microphone in a room where the robot's own sounds are heard as `room` says.
    pub fn in_room(room: RoomConfig) -> SimMicrophone {
        let sound = RoomSound { room, noise: 0x2545_f491, ..RoomSound::default() };
        SimMicrophone { sound: Arc::new(Mutex::new(sound)) }
    }

    fn sound(&self) -> std::sync::MutexGuard<'_, RoomSound> {
        self.sound.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Says `text` in a person's voice (espeak-ng, en-us, 150 words a minute) into the microphone.
    pub async fn say(&self, text: &str) -> Result<(), AudioError> {
        // A file, not --stdout: espeak-ng cannot fill in a streamed WAV header's sizes.
        let wav = tempfile::Builder::new().suffix(".wav").tempfile().map_err(|source| AudioError::File {
            action: "make a file for a simulated person's speech in",
            path: std::env::temp_dir(),
            source,
        })?;
        crate::tool::run_tool(
            tokio::process::Command::new("espeak-ng")
                .args(["-v", "en-us", "-s", "150", "-w"])
                .arg(wav.path())
                .args(["--", text]),
        )
        .await?;
        let speech = crate::wav::read_wav(wav.path())?;
        self.hear(&crate::wav::f32_to_pcm(&speech));
        Ok(())
    }

    /// Queues speech (16 kHz mono), followed by a little silence.
    pub fn hear(&self, samples: &[i16]) {
        let mut sound = self.sound();
        if let Some(last) = samples.iter().rposition(|sample| sample.unsigned_abs() > AUDIBLE) {
            let end = sound.people_played + sound.people.len() as u64 + last as u64;
            sound.speech_ends.push_back(end);
        }
        sound.people.extend(samples);
        sound.people.extend(std::iter::repeat_n(0, SAMPLE_RATE as usize / 5));
    }

    /// The robot's speaker starts playing `samples` (16 kHz, −1..1) now.
    pub fn robot_plays(&self, samples: &[f32]) {
        let mut sound = self.sound();
        let level = sound.room.voice_level;
        if level == 0.0 {
            return;
        }
        let delay = sound.voice_reaches_mic();
        let end = delay + samples.len();
        if sound.voice.len() < end {
            sound.voice.resize(end, 0.0);
        }
        for (at, sample) in sound.voice.iter_mut().skip(delay).zip(samples) {
            *at += level * sample;
        }
    }

    /// The robot's speaker stops: what it had not played yet never reaches the room.
    pub fn robot_stops(&self) {
        let mut sound = self.sound();
        let delay = sound.voice_reaches_mic();
        sound.voice.truncate(delay);
    }

    /// When each utterance [`SimMicrophone::hear`]d so far ended: the frame with its last audible
    /// sample reached the microphone (within one frame period of the true end).
    pub fn speech_ends(&self) -> Vec<Instant> {
        self.sound().finished.clone()
    }

    /// The room hears the motors while `bus`'s state says the wheels turn (from `moving_since`
    /// on) and the buzzer while it says it sounds.
    pub fn hears_the_robot(&self, bus: &Bus) {
        self.sound().robot = Some((bus.watch_state(), bus.started()));
    }
}

impl Microphone for SimMicrophone {
    fn open(&self, vad: &VadConfig, echo: Option<EchoReference>) -> Result<FrameStream, AudioError> {
        let (raw, frames) = spawn_framer(vad, echo)?;
        let sound = Arc::clone(&self.sound);
        let period = Duration::from_millis(u64::from(vad.frame_ms));
        let frame_samples = (SAMPLE_RATE * vad.frame_ms / 1000) as usize;
        let playing = tokio::spawn(async move {
            // Missed ticks come at once (`Burst`): the room's clock never falls behind.
            let mut ticks = tokio::time::interval(period);
            loop {
                let at = ticks.tick().await;
                let samples =
                    sound.lock().unwrap_or_else(std::sync::PoisonError::into_inner).next_frame(frame_samples, at);
                if let Err(std::sync::mpsc::TrySendError::Disconnected(_)) = raw.try_send(Raw::Samples { samples, at })
                {
                    return;
                }
            }
        });
        Ok(FrameStream::new(frames, Box::new(AbortOnDrop(playing))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_utterance_ends_with_the_frame_that_holds_its_last_audible_sample() {
        let microphone = SimMicrophone::default();
        let words: Vec<i16> = [vec![0; 100], vec![5_000; 400], vec![10; 100]].concat();
        microphone.hear(&words);
        microphone.hear(&words);
        let start = Instant::now();
        let heard_at = |frame: u32| start + Duration::from_millis(30) * frame;
        for frame in 0..10 {
            microphone.sound().next_frame(480, heard_at(frame));
        }
        // Each utterance is 600 samples and 0.2 s (3 200 samples) of silence: the last loud
        // samples are 499 (frame 1 of 480) and 3 800 + 499 (frame 8).
        assert_eq!(microphone.speech_ends(), [heard_at(1), heard_at(8)]);
    }
}
