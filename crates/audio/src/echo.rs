//! The echo gate: what the robot's own voice explains is heard as silence, and a person talking
//! over it is told apart (barge-in).
//!
//! Full duplex keeps the mic open while the speaker plays. The TTS child records what it plays
//! in an [`EchoReference`] (16 kHz, with the time it started); for every captured frame,
//! `audio_io` asks the [`EchoGate`] whether the frame is explained by it: Geigel's double-talk
//! rule per frame — a frame no louder than `echo_ratio` of the loudest sample the speaker played
//! within `echo_reach_ms` before it is the robot's own voice coming back (the speaker-to-mic path
//! loses at least that much), and is no speech to the VAD, so echo alone never opens or prolongs
//! a recording; a louder frame is someone else talking. While the motors run their hum adds to the
//! echo (peaks add at most): the gate allows the noise floor's peak on top, so the robot's voice
//! over its own hum is still its own. The gate judges the frames after the
//! [`canceller`](crate::canceller) took the echo out of them, so what it still explains is the
//! residue the canceller left (all of it while its filter converges on a new room); a recording
//! that a person's words opened keeps whatever echo is left under them, whose words
//! [`own_voice`](crate::own_voice) takes out of the transcript, and the barge-in cuts the phrase
//! within `barge_in_ms` of their first unexplained speech.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::time::Instant;

/// What the speaker plays, shared by the TTS child (writer) and `audio_io` (reader).
#[derive(Clone, Debug, Default)]
pub struct EchoReference {
    playing: Arc<Mutex<Option<Playing>>>,
}

#[derive(Debug)]
struct Playing {
    /// 16 kHz, −1..1.
    samples: Arc<[f32]>,
    started: Instant,
    /// When playback ended or was cut (nothing after it was played).
    stopped: Option<Instant>,
}

impl EchoReference {
    fn lock(&self) -> std::sync::MutexGuard<'_, Option<Playing>> {
        self.playing.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The speaker starts playing `samples` (16 kHz, −1..1) now.
    pub fn playing(&self, samples: Vec<f32>) {
        *self.lock() = Some(Playing { samples: samples.into(), started: Instant::now(), stopped: None });
    }

    /// The speaker has stopped (at the end, or cut).
    pub fn stopped(&self) {
        if let Some(playing) = self.lock().as_mut() {
            playing.stopped.get_or_insert_with(Instant::now);
        }
    }

    /// What the speaker played from `from` on, one sample per 16 kHz period, into `out`: silence
    /// where it played nothing (before the phrase, after its end or its cut).
    pub fn played_from(&self, from: Instant, out: &mut [f32]) {
        out.fill(0.0);
        let guard = self.lock();
        let Some(playing) = guard.as_ref() else { return };
        let samples_between = |earlier: Instant, later: Instant| {
            (later.saturating_duration_since(earlier).as_secs_f64() * f64::from(crate::SAMPLE_RATE)).round() as usize
        };
        let end = playing.stopped.map_or(playing.samples.len(), |stopped| {
            samples_between(playing.started, stopped).min(playing.samples.len())
        });
        // The phrase's first sample lands `lead` samples into `out`, or `out` starts `skip` into it.
        let (lead, skip) = if from < playing.started {
            (samples_between(from, playing.started), 0)
        } else {
            (0, samples_between(playing.started, from))
        };
        if lead >= out.len() || skip >= end {
            return;
        }
        let played = &playing.samples[skip..end];
        for (sample, played) in out[lead..].iter_mut().zip(played) {
            *sample = *played;
        }
    }

    /// The loudest sample (absolute, 0..1) the speaker played between `from` and `to`.
    pub fn peak_between(&self, from: Instant, to: Instant) -> Option<f32> {
        let guard = self.lock();
        let playing = guard.as_ref()?;
        let to = playing.stopped.map_or(to, |stopped| stopped.min(to));
        let index = |at: Instant| {
            let since = at.saturating_duration_since(playing.started);
            ((since.as_secs_f64() * f64::from(crate::SAMPLE_RATE)) as usize).min(playing.samples.len())
        };
        let (first, last) = (index(from), index(to));
        (first < last).then(|| playing.samples[first..last].iter().fold(0.0_f32, |peak, s| peak.max(s.abs())))
    }
}

/// Geigel's rule on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EchoGate {
    /// A frame at most this fraction of the speaker's peak is its echo.
    pub ratio: f32,
    /// How long the speaker's sound may take to reach the mic and die away.
    pub reach: Duration,
}

impl EchoGate {
    /// The frame that ended `at` holds only what the speaker played, over steady noise whose
    /// peak is `noise_peak` ([`NoiseFloor::peak`](crate::vad::NoiseFloor::peak)).
    pub fn explains(
        &self,
        reference: &EchoReference,
        frame: &[i16],
        frame_length: Duration,
        at: Instant,
        noise_peak: f32,
    ) -> bool {
        let played = reference.peak_between(at.checked_sub(frame_length + self.reach).unwrap_or(at), at);
        is_echo(frame_peak(frame), played, self.ratio, noise_peak)
    }
}

/// Geigel's rule over steady noise: the mic's peak is no more than `ratio` of what was played,
/// plus the noise's peak. Noise alone, with nothing played, is no echo.
pub fn is_echo(heard_peak: f32, played_peak: Option<f32>, ratio: f32, noise_peak: f32) -> bool {
    played_peak.is_some_and(|played| played > 0.0 && heard_peak <= ratio * played + noise_peak)
}

/// The loudest sample of a frame, 0..1.
pub fn frame_peak(frame: &[i16]) -> f32 {
    frame.iter().map(|&s| f32::from(s).abs() / 32768.0).fold(0.0, f32::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME: Duration = Duration::from_millis(30);

    fn gate() -> EchoGate {
        EchoGate { ratio: 0.5, reach: Duration::from_millis(250) }
    }

    fn frame(level: f32) -> Vec<i16> {
        (0..480).map(|i| if i % 2 == 0 { (level * 32767.0) as i16 } else { -(level * 32767.0) as i16 }).collect()
    }

    #[test]
    fn geigels_rule() {
        assert!(is_echo(0.2, Some(0.8), 0.5, 0.0));
        assert!(is_echo(0.4, Some(0.8), 0.5, 0.0), "exactly half");
        assert!(!is_echo(0.41, Some(0.8), 0.5, 0.0), "louder than the echo can be: someone talks");
        assert!(!is_echo(0.0, None, 0.5, 0.0), "nothing played: nothing to explain");
        assert!(!is_echo(0.0, Some(0.0), 0.5, 0.0), "silence played explains nothing");
    }

    #[test]
    fn over_the_motors_hum_the_echo_may_be_as_loud_as_both() {
        assert!(is_echo(0.55, Some(0.8), 0.5, 0.2), "the robot's voice over its hum");
        assert!(!is_echo(0.65, Some(0.8), 0.5, 0.2), "louder than voice and hum together: someone talks");
        assert!(!is_echo(0.2, None, 0.5, 0.2), "the hum alone is for the noise floor, not the echo gate");
    }

    #[tokio::test(start_paused = true)]
    async fn the_echo_of_a_phrase_is_explained_during_it_and_within_its_reach_after() {
        let reference = EchoReference::default();
        reference.playing(vec![0.8; 16_000]);
        tokio::time::advance(Duration::from_millis(500)).await;
        let now = Instant::now();
        assert!(gate().explains(&reference, &frame(0.3), FRAME, now, 0.0), "echo at −8 dB");
        assert!(!gate().explains(&reference, &frame(0.6), FRAME, now, 0.0), "a person louder than the echo");
        reference.stopped();
        tokio::time::advance(Duration::from_millis(200)).await;
        assert!(gate().explains(&reference, &frame(0.3), FRAME, Instant::now(), 0.0), "the tail still reaches the mic");
        tokio::time::advance(Duration::from_millis(100)).await;
        assert!(!gate().explains(&reference, &frame(0.3), FRAME, Instant::now(), 0.0), "past its reach");
    }

    #[tokio::test(start_paused = true)]
    async fn what_was_played_is_read_back_sample_by_sample_with_silence_around_it() {
        let reference = EchoReference::default();
        let mut out = [1.0_f32; 8];
        reference.played_from(Instant::now(), &mut out);
        assert_eq!(out, [0.0; 8], "nothing played yet");
        let before = Instant::now();
        tokio::time::advance(Duration::from_secs(1)).await;
        reference.playing((1..=16).map(|i| i as f32 / 100.0).collect());
        let started = Instant::now();
        let sample = Duration::from_micros(62_500) / 1000; // one 16 kHz period
        reference.played_from(started - sample * 3, &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 0.01, 0.02, 0.03, 0.04, 0.05], "the phrase starts within the span");
        reference.played_from(started + sample * 12, &mut out);
        assert_eq!(out, [0.13, 0.14, 0.15, 0.16, 0.0, 0.0, 0.0, 0.0], "and ends within it");
        reference.played_from(before, &mut out);
        assert_eq!(out, [0.0; 8], "a span before the phrase");
        tokio::time::advance(sample * 4).await;
        reference.stopped();
        reference.played_from(started, &mut out);
        assert_eq!(out, [0.01, 0.02, 0.03, 0.04, 0.0, 0.0, 0.0, 0.0], "nothing after the cut");
    }

    #[tokio::test(start_paused = true)]
    async fn a_cut_phrase_explains_nothing_after_the_cut() {
        let reference = EchoReference::default();
        reference.playing(vec![0.8; 160_000]);
        tokio::time::advance(Duration::from_millis(300)).await;
        reference.stopped();
        tokio::time::advance(Duration::from_secs(1)).await;
        assert_eq!(reference.peak_between(Instant::now() - Duration::from_millis(280), Instant::now()), None);
    }
}
