//! Voice activity: frames classified by webrtc-vad, and the rules that start and end a recording.
//!
//! ```text
//!            frame (speech?)          ┌─ max_record reached ───────────────────┐
//!  open ──▶ Recording::push ──▶ … ──┼─ no speech by min_open ────────────────┼─▶ Outcome
//!                                    └─ speech, then silence_ms quiet ────────┘
//! ```
//!
//! (The utterance's end can come sooner: [`crate::endpoint`] ends a complete one after a short
//! silence.)
//!
//! [`Recording`] is pure: frames and their speech flags in, a clip (or "no speech") out. The kept
//! audio runs from `pre_roll_ms` before the first speech frame to `silence_ms` after the last,
//! and a recording with less than `min_speech_ms` of speech holds no speech. The same rules cut
//! the robot's microphone stream, the wake probes (shorter limits) and `botronka listen`'s files.
//!
//! [`Classifier`] wraps webrtc-vad. Its detector is not `Send`, so it lives on the thread that
//! made it: the microphone's framing thread, or the caller of [`segments`].

use crate::high_pass::HighPass;
use crate::{SAMPLE_RATE, VadConfig, WakeConfig};

/// One classified frame of 16 kHz mono audio.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The frame's audio, 16 kHz mono PCM, `frame_ms` long.
    pub samples: Vec<i16>,
    /// The frame is speech: webrtc-vad's verdict, narrowed by the noise floor (and in `audio_io` the echo gate).
    pub speech: bool,
    /// How much of the robot's echo the [`canceller`](crate::canceller) says it took out of
    /// `samples`, dB (0: none, or the frame passed uncancelled); the echo gate expects that much
    /// less of it.
    pub echo_removed_db: f32,
}

impl Frame {
    /// Hears this frame as silence (it held a sound the robot made itself).
    pub fn silence(&mut self) {
        self.samples.fill(0);
        self.speech = false;
    }
}

/// The recording rules, in frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Samples in a frame (16 kHz × `frame_ms`).
    pub frame_samples: usize,
    /// Frames kept before the first speech frame (`pre_roll_ms`).
    pub pre_roll: usize,
    /// Trailing silence kept after the last speech frame.
    pub hangover: usize,
    /// A recording with fewer speech frames holds no speech (`min_speech_ms`; at least 1).
    pub min_speech: usize,
    /// Without speech, the recording gives up after this many frames.
    pub min_open: usize,
    /// The recording ends at this many frames, speech or not (`max_record_s`).
    pub max_frames: usize,
    /// Quiet frames after speech that end the recording.
    pub end_silence: usize,
}

impl Limits {
    /// Normal listening. Every count divides by a frame of at least 10 ms, so a `frame_ms` of 0
    /// cannot divide by zero.
    pub fn normal(vad: &VadConfig) -> Limits {
        Limits::with_open(vad, vad.min_open_s.as_secs_f64(), vad.max_record_s.as_secs_f64())
    }

    /// A wake probe: the normal rules with the probe's shorter open and record times (a wake
    /// phrase is short).
    pub fn wake_probe(vad: &VadConfig, wake: &WakeConfig) -> Limits {
        Limits::with_open(vad, wake.min_open_s.as_secs_f64(), wake.max_record_s.as_secs_f64())
    }

    fn with_open(vad: &VadConfig, min_open_s: f64, max_record_s: f64) -> Limits {
        let frame_ms = vad.frame_ms.max(10) as usize;
        let frames_of = |seconds: f64| ((seconds.max(0.2) * 1000.0) / frame_ms as f64).ceil() as usize;
        let hangover = (vad.silence_ms as usize / frame_ms).max(1);
        Limits {
            frame_samples: SAMPLE_RATE as usize * vad.frame_ms as usize / 1000,
            pre_roll: vad.pre_roll_ms as usize / frame_ms,
            hangover,
            min_speech: (vad.min_speech_ms as usize / frame_ms).max(1),
            min_open: frames_of(min_open_s),
            max_frames: frames_of(max_record_s),
            end_silence: (vad.silence_ms as usize).div_ceil(frame_ms),
        }
    }
}

/// How a recording ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Speech was found: the kept audio and where it lies in the recording, in frames.
    Speech {
        /// The kept audio: from the pre-roll before the first speech frame to the hangover after the last.
        samples: Vec<i16>,
        /// Index of the first kept frame in the recording.
        first_frame: usize,
        /// Index one past the last kept frame in the recording.
        end_frame: usize,
    },
    /// Nothing long enough to be speech.
    NoSpeech,
}

/// One recording in progress.
#[derive(Debug)]
pub struct Recording {
    limits: Limits,
    samples: Vec<i16>,
    frames: usize,
    speech_frames: usize,
    first_speech: Option<usize>,
    last_speech: usize,
}

impl Recording {
    /// An empty recording, ended by `limits`.
    pub fn new(limits: Limits) -> Recording {
        Recording { limits, samples: Vec::new(), frames: 0, speech_frames: 0, first_speech: None, last_speech: 0 }
    }

    /// Speech has started in this recording.
    pub fn heard_speech(&self) -> bool {
        self.first_speech.is_some()
    }

    /// Frames recorded so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Adds a frame; `Some` when the recording is over.
    pub fn push(&mut self, frame: &Frame) -> Option<Outcome> {
        let index = self.frames;
        self.samples.extend_from_slice(&frame.samples);
        self.frames += 1;
        if frame.speech {
            self.speech_frames += 1;
            self.first_speech.get_or_insert(index);
            self.last_speech = index;
        }
        // Once someone has spoken, their silence ends the recording, even before min_open:
        // waiting for min_open as well would hold up a quick "stop" by up to 1.3 s.
        let over = self.frames >= self.limits.max_frames
            || match self.quiet_frames() {
                Some(quiet) => quiet >= self.limits.end_silence,
                None => self.frames >= self.limits.min_open,
            };
        over.then(|| self.outcome())
    }

    /// Frames since the last speech frame (`None` before any speech).
    pub fn quiet_frames(&self) -> Option<usize> {
        self.first_speech.map(|_| self.frames - 1 - self.last_speech)
    }

    /// The recording as if it ended now.
    pub fn outcome_now(&self) -> Outcome {
        self.outcome()
    }

    /// The stream ended: the recording is over with what it has.
    pub fn finish(self) -> Outcome {
        self.outcome()
    }

    fn outcome(&self) -> Outcome {
        let Some(first_speech) = self.first_speech.filter(|_| self.speech_frames >= self.limits.min_speech) else {
            return Outcome::NoSpeech;
        };
        let first_frame = first_speech.saturating_sub(self.limits.pre_roll);
        let end_frame = (self.last_speech + self.limits.hangover + 1).min(self.frames);
        let n = self.limits.frame_samples;
        let samples =
            self.samples[(first_frame * n).min(self.samples.len())..(end_frame * n).min(self.samples.len())].to_vec();
        if samples.is_empty() {
            return Outcome::NoSpeech;
        }
        Outcome::Speech { samples, first_frame, end_frame }
    }
}

/// webrtc-vad at 16 kHz, with an energy test for frames it cannot judge.
pub struct Classifier {
    vad: webrtc_vad::Vad,
}

impl std::fmt::Debug for Classifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Classifier").finish_non_exhaustive()
    }
}

/// The energy test for a frame webrtc-vad cannot judge: it is speech when its RMS amplitude is at
/// least this.
const SPEECH_RMS: f64 = 250.0;

impl Classifier {
    /// webrtc-vad at `aggressiveness` 0 (least) to 3 (most); anything above 3 is 3.
    pub fn new(aggressiveness: u8) -> Classifier {
        let mode = match aggressiveness {
            0 => webrtc_vad::VadMode::Quality,
            1 => webrtc_vad::VadMode::LowBitrate,
            2 => webrtc_vad::VadMode::Aggressive,
            _ => webrtc_vad::VadMode::VeryAggressive,
        };
        Classifier { vad: webrtc_vad::Vad::new_with_rate_and_mode(webrtc_vad::SampleRate::Rate16kHz, mode) }
    }

    /// Judges one frame of 16 kHz PCM; a length webrtc-vad cannot take (not 10, 20 or 30 ms) is judged
    /// by its RMS.
    pub fn classify(&mut self, samples: Vec<i16>) -> Frame {
        let speech = self.vad.is_voice_segment(&samples).unwrap_or_else(|()| rms(&samples) >= SPEECH_RMS);
        Frame { samples, speech, echo_removed_db: 0.0 }
    }
}

/// Frames the noise floor is the minimum of (about 1 s of 30 ms frames).
pub const NOISE_WINDOW: usize = 33;

/// The least noise floor, RMS on the 16-bit scale: one step (−90 dBFS), for digital silence.
const SILENT_RMS: f64 = 1.0;

/// A frame is speech only if it is also `noise_margin_db` above the quietest frame of the last
/// [`NOISE_WINDOW`] frames, so a steady hum (a fan) stops counting as speech within a second of
/// starting (webrtc-vad alone calls it speech). A hum the robot starts itself (its motors) is known
/// at once: [`NoiseFloor::relearn`] forgets the quiet before it, so not even its first second is
/// speech (it was: whisper heard "I'm a robot." in the motors' start).
///
/// A motor's hum rises while it spins up. For `hum_follow_ms` after a relearn the floor follows it
/// up: it is the loudest frame since the relearn, not the quietest, so the rising hum is never
/// `noise_margin_db` above it; a voice over it still is (a voice that rises more slowly than
/// that would carry the floor up with it, but only until its first pause after the spin-up). Then
/// the floor is the quietest of the last second again, from the top of the ramp.
#[derive(Clone, Debug)]
pub struct NoiseFloor {
    /// RMS and peak (0..1) of the last frames, newest last; while rising, the loudest hum only.
    recent: std::collections::VecDeque<(f64, f32)>,
    /// The factor (in RMS) a frame must be above the floor.
    margin: f64,
    /// Frames after a relearn in which the floor follows a rising sound.
    spin_up: usize,
    /// Frames left in which it still does.
    rising: usize,
}

impl NoiseFloor {
    /// A floor that has heard no frame yet; speech must be `noise_margin_db` above it, and for
    /// `spin_up_frames` after a relearn the floor follows the sound up.
    pub fn new(noise_margin_db: f64, spin_up_frames: usize) -> NoiseFloor {
        NoiseFloor {
            recent: std::collections::VecDeque::with_capacity(NOISE_WINDOW + 1),
            margin: 10f64.powf(noise_margin_db / 20.0),
            spin_up: spin_up_frames,
            rising: 0,
        }
    }

    /// `[audio.vad]`'s floor: `noise_margin_db`, following a spin-up for `hum_follow_ms`.
    pub fn from_config(vad: &crate::VadConfig) -> NoiseFloor {
        NoiseFloor::new(vad.noise_margin_db, vad.hum_follow_ms.div_ceil(vad.frame_ms.max(10)) as usize)
    }

    /// Takes the frame's level into the floor; a frame not above it is no speech.
    pub fn judge(&mut self, frame: &mut Frame) {
        let level = rms(&frame.samples);
        if self.rising > 0 {
            self.rising -= 1;
            let hum = self.recent.back().copied();
            let above = hum.is_some_and(|(floor, _)| self.above(level, floor));
            frame.speech &= above;
            if !above && hum.is_none_or(|(floor, _)| level > floor) {
                self.recent.clear();
                self.recent.push_back((level, crate::echo::frame_peak(&frame.samples)));
            }
            return;
        }
        if self.recent.len() == NOISE_WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back((level, crate::echo::frame_peak(&frame.samples)));
        let floor = self.recent.iter().map(|(rms, _)| *rms).fold(f64::INFINITY, f64::min);
        frame.speech &= self.above(level, floor);
    }

    /// A frame at `level` is loud enough over `floor` to be speech. A floor of digital silence
    /// counts as [`SILENT_RMS`], so a silent frame is never above it: webrtc-vad's own hangover
    /// calls up to 90 ms of zeros after speech speech, which only delayed the end of a turn.
    fn above(&self, level: f64, floor: f64) -> bool {
        level >= floor.max(SILENT_RMS) * self.margin
    }

    /// The steady noise's peak (0..1): the least of the recent frames' peaks, 0 before any frame.
    /// The echo gate allows for it while the motors run (their hum under the robot's voice).
    pub fn peak(&self) -> f32 {
        self.recent.iter().map(|(_, peak)| *peak).reduce(f32::min).unwrap_or(0.0)
    }

    /// The sound has changed for a known reason (the motors started): the floor is learned anew
    /// from the next frame, following the sound up while the motors spin up.
    pub fn relearn(&mut self) {
        self.recent.clear();
        self.rising = self.spin_up;
    }
}

fn rms(samples: &[i16]) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    (samples.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / samples.len() as f64).sqrt()
}

/// A stretch of speech found in a longer recording.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Where it starts, seconds from the start of the audio.
    pub start_s: f64,
    /// Where it ends (exclusive), seconds from the start of the audio.
    pub end_s: f64,
    /// Its audio, 16 kHz mono PCM, high-passed as the microphone's frames are, pre-roll and
    /// hangover included.
    pub samples: Vec<i16>,
}

/// Cuts 16 kHz mono audio into speech segments with the robot's own rules: recordings follow one
/// another back to back, as the microphone would open them.
pub fn segments(audio: &[i16], vad: &VadConfig) -> Vec<Segment> {
    let limits = Limits::normal(vad);
    let mut classifier = Classifier::new(vad.aggressiveness);
    let mut high_pass = HighPass::default();
    let mut floor = NoiseFloor::from_config(vad);
    let seconds = |frame: usize| (frame * limits.frame_samples) as f64 / f64::from(SAMPLE_RATE);
    let mut found = Vec::new();
    let mut opened_at = 0;
    let mut recording = Recording::new(limits);
    let mut collect = |outcome: Outcome, opened_at: usize| {
        if let Outcome::Speech { samples, first_frame, end_frame } = outcome {
            found.push(Segment {
                start_s: seconds(opened_at + first_frame),
                end_s: seconds(opened_at + end_frame),
                samples,
            });
        }
    };
    for (index, chunk) in audio.chunks_exact(limits.frame_samples).enumerate() {
        let mut frame = classifier.classify(high_pass.filter(chunk));
        floor.judge(&mut frame);
        if let Some(outcome) = recording.push(&frame) {
            collect(outcome, opened_at);
            opened_at = index + 1;
            recording = Recording::new(limits);
        }
    }
    if recording.frames() > 0 {
        collect(recording.finish(), opened_at);
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::config::Seconds;

    fn vad() -> VadConfig {
        VadConfig {
            frame_ms: 30,
            aggressiveness: 2,
            noise_margin_db: 10.0,
            hum_follow_ms: 300,
            silence_ms: 700,
            look_ms: 60,
            complete_silence_ms: 250,
            min_speech_ms: 250,
            min_open_s: Seconds::new(2.0),
            pre_roll_ms: 180,
            max_record_s: Seconds::new(5.0),
        }
    }

    /// Frame `i` holds the sample value `i`, so kept ranges can be read back.
    fn run(pattern: &[(bool, usize)], limits: Limits) -> (Outcome, usize) {
        let mut recording = Recording::new(limits);
        let mut index = 0;
        for &(speech, count) in pattern {
            for _ in 0..count {
                let frame = Frame { samples: vec![index as i16; limits.frame_samples], speech, echo_removed_db: 0.0 };
                index += 1;
                if let Some(outcome) = recording.push(&frame) {
                    return (outcome, index);
                }
            }
        }
        (recording.finish(), index)
    }

    fn kept_frames(outcome: &Outcome, limits: Limits) -> Vec<i16> {
        let Outcome::Speech { samples, .. } = outcome else { panic!("no speech: {outcome:?}") };
        samples.chunks(limits.frame_samples).map(|frame| frame[0]).collect()
    }

    #[test]
    fn derived_frame_counts_match_the_original() {
        let limits = Limits::normal(&vad());
        assert_eq!((limits.frame_samples, limits.pre_roll, limits.hangover, limits.min_speech), (480, 6, 23, 8));
        assert_eq!((limits.min_open, limits.max_frames), (67, 167));
        let wake = WakeConfig::shipped_with_names(&["botronka"]);
        let probe = Limits::wake_probe(&vad(), &wake);
        assert_eq!((probe.min_open, probe.max_frames), (37, 74));
    }

    #[test]
    fn kept_audio_runs_from_pre_roll_to_hangover() {
        // Seed §5.6: 10 silent, 20 voiced, 30 silent frames keep frames 4–52.
        let limits = Limits::normal(&vad());
        let (outcome, _) = run(&[(false, 10), (true, 20), (false, 30)], limits);
        assert_eq!(kept_frames(&outcome, limits), (4..=52).collect::<Vec<_>>());
        assert!(matches!(outcome, Outcome::Speech { first_frame: 4, end_frame: 53, .. }));
    }

    #[test]
    fn eight_voiced_frames_are_speech_and_seven_are_not() {
        let limits = Limits::normal(&vad());
        assert_eq!(run(&[(true, 7), (false, 100)], limits).0, Outcome::NoSpeech);
        assert!(matches!(run(&[(true, 8), (false, 100)], limits).0, Outcome::Speech { .. }));
    }

    #[test]
    fn silence_gives_up_at_min_open() {
        let limits = Limits::normal(&vad());
        assert_eq!(run(&[(false, 500)], limits), (Outcome::NoSpeech, 67));
    }

    #[test]
    fn end_of_speech_is_silence_even_before_min_open() {
        let limits = Limits::normal(&vad());
        // Speech ends at frame 9: 700 ms (24 frames) later, although min_open is 67 frames (the
        // original waited for frame 67).
        assert_eq!(run(&[(true, 10), (false, 500)], limits).1, 10 + 24);
        // Speech until frame 79: stops 24 quiet frames later.
        assert_eq!(run(&[(true, 80), (false, 500)], limits).1, 80 + 24);
    }

    #[test]
    fn nobody_talks_longer_than_max_record() {
        let limits = Limits::normal(&vad());
        let (outcome, frames) = run(&[(true, 1000)], limits);
        assert_eq!(frames, 167);
        assert_eq!(kept_frames(&outcome, limits).len(), 167);
    }

    #[test]
    fn quiet_audio_is_not_speech() {
        // Seed §5.6: RMS about 140 is rejected.
        let mut classifier = Classifier::new(2);
        let hum: Vec<i16> = (0..480).map(|i| if i % 2 == 0 { 140 } else { -140 }).collect();
        assert!(!classifier.classify(hum).speech);
        assert!(!classifier.classify(vec![0; 480]).speech);
    }

    /// webrtc-vad's verdict, then the noise floor's.
    fn heard(classifier: &mut Classifier, floor: &mut NoiseFloor, samples: Vec<i16>) -> bool {
        let mut frame = classifier.classify(samples);
        floor.judge(&mut frame);
        frame.speech
    }

    /// Broadband noise at `level`, a new stretch on each call.
    fn noise_source() -> impl FnMut(f32) -> Vec<i16> {
        let mut state = 0x2545_f491_u32;
        move |level: f32| -> Vec<i16> {
            (0..480)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 17;
                    state ^= state << 5;
                    ((state as f32 / u32::MAX as f32 * 2.0 - 1.0) * level) as i16
                })
                .collect()
        }
    }

    #[test]
    fn a_hum_the_robot_starts_is_never_speech_once_the_floor_relearns() {
        let (mut classifier, mut floor, mut noise) = (Classifier::new(2), NoiseFloor::new(10.0, 0), noise_source());
        for _ in 0..40 {
            heard(&mut classifier, &mut floor, noise(30.0));
        }
        // Without relearning, the start of a loud hum is speech for up to a second.
        let mut unknown = floor.clone();
        let verdicts: Vec<bool> = (0..10).map(|_| heard(&mut classifier, &mut unknown, noise(3000.0))).collect();
        assert!(verdicts.iter().filter(|speech| **speech).count() >= 5, "{verdicts:?}");
        floor.relearn();
        let verdicts: Vec<bool> = (0..40).map(|_| heard(&mut classifier, &mut floor, noise(3000.0))).collect();
        assert!(verdicts.iter().all(|speech| !speech), "the motors started: their hum is the floor: {verdicts:?}");
    }

    #[test]
    fn a_motor_spinning_up_is_never_speech_and_a_voice_over_it_is() {
        // The hum rises 20 dB over its first 300 ms (10 frames), then stays.
        let ramp = |frame: usize| 300.0 * 10f32.powf(frame.min(10) as f32 / 10.0);
        let spin_up = |floor: &mut NoiseFloor, classifier: &mut Classifier| -> Vec<bool> {
            let mut noise = noise_source();
            for _ in 0..40 {
                heard(classifier, floor, noise(30.0));
            }
            floor.relearn();
            (0..40).map(|frame| heard(classifier, floor, noise(ramp(frame)))).collect()
        };
        let mut classifier = Classifier::new(2);
        let unfollowed = spin_up(&mut NoiseFloor::new(10.0, 0), &mut classifier);
        assert!(unfollowed.iter().any(|speech| *speech), "without following it, the ramp is speech: {unfollowed:?}");
        let followed = spin_up(&mut NoiseFloor::new(10.0, 12), &mut classifier);
        assert!(followed.iter().all(|speech| !speech), "followed up, the ramp is no speech: {followed:?}");

        // Someone says "stop" as the motors spin up: a voice well above the hum is speech.
        let mut floor = NoiseFloor::new(10.0, 12);
        let mut noise = noise_source();
        floor.relearn();
        for frame in 0..3 {
            heard(&mut classifier, &mut floor, noise(ramp(frame)));
        }
        let voice = |frame: usize, noise: &mut dyn FnMut(f32) -> Vec<i16>| -> Vec<i16> {
            noise(ramp(frame))
                .iter()
                .enumerate()
                .map(|(i, n)| n + (12_000.0 * (2.0 * std::f64::consts::PI * 220.0 * i as f64 / 16_000.0).sin()) as i16)
                .collect()
        };
        let over = (3..11).filter(|&frame| heard(&mut classifier, &mut floor, voice(frame, &mut noise))).count();
        assert!(over >= 6, "a voice over the spinning-up hum is speech ({over} of 8)");
        let after: Vec<bool> = (11..60).map(|frame| heard(&mut classifier, &mut floor, noise(ramp(frame)))).collect();
        assert!(
            after[NOISE_WINDOW..].iter().all(|speech| !speech),
            "and the hum after it is the floor again: {after:?}"
        );
    }

    #[test]
    fn the_noise_peak_is_the_quietest_recent_frames_peak_and_relearning_forgets_it() {
        let (mut classifier, mut floor, mut noise) = (Classifier::new(2), NoiseFloor::new(10.0, 0), noise_source());
        assert_eq!(floor.peak(), 0.0, "nothing heard yet");
        for _ in 0..NOISE_WINDOW {
            heard(&mut classifier, &mut floor, noise(3000.0));
        }
        let hum = floor.peak();
        assert!((0.08..=3000.0 / 32768.0).contains(&hum), "about the hum's peak: {hum}");
        let voice: Vec<i16> = (0..480).map(|i| if i % 2 == 0 { 20_000 } else { -20_000 }).collect();
        heard(&mut classifier, &mut floor, voice);
        assert_eq!(floor.peak(), hum, "a loud frame does not raise the floor");
        floor.relearn();
        assert_eq!(floor.peak(), 0.0);
    }

    #[test]
    fn a_steady_hum_stops_being_speech_within_the_noise_window_and_speech_over_it_is_speech() {
        let (mut classifier, mut floor) = (Classifier::new(2), NoiseFloor::new(10.0, 0));
        // Loud broadband noise: webrtc-vad calls much of it speech.
        let mut noise = noise_source();
        let verdicts: Vec<bool> = (0..100).map(|_| heard(&mut classifier, &mut floor, noise(3000.0))).collect();
        assert!(verdicts[NOISE_WINDOW..].iter().all(|speech| !speech), "the hum is the floor: {verdicts:?}");
        let voice: Vec<i16> = noise(3000.0)
            .iter()
            .enumerate()
            .map(|(i, n)| n + (12_000.0 * (2.0 * std::f64::consts::PI * 220.0 * i as f64 / 16_000.0).sin()) as i16)
            .collect();
        let over = (0..10).filter(|_| heard(&mut classifier, &mut floor, voice.clone())).count();
        assert!(over >= 8, "a voice well above the hum is speech ({over} of 10)");
    }

    #[test]
    fn digital_silence_after_speech_is_never_speech_though_webrtc_vad_hangs_over() {
        let voice: Vec<i16> = (0..480)
            .map(|i| (12_000.0 * (2.0 * std::f64::consts::PI * 220.0 * i as f64 / 16_000.0).sin()) as i16)
            .collect();
        let speak = |classifier: &mut Classifier, floor: &mut NoiseFloor| {
            for _ in 0..20 {
                heard(classifier, floor, vec![0; 480]);
            }
            for _ in 0..40 {
                heard(classifier, floor, voice.clone());
            }
        };
        let mut classifier = Classifier::new(2);
        speak(&mut classifier, &mut NoiseFloor::new(10.0, 0));
        let hangover = (0..5).filter(|_| classifier.classify(vec![0; 480]).speech).count();
        assert!(hangover > 0, "webrtc-vad alone calls the zeros after speech speech");
        let (mut classifier, mut floor) = (Classifier::new(2), NoiseFloor::new(10.0, 0));
        speak(&mut classifier, &mut floor);
        let after: Vec<bool> = (0..5).map(|_| heard(&mut classifier, &mut floor, vec![0; 480])).collect();
        assert!(after.iter().all(|speech| !speech), "the silence after speech is none: {after:?}");
        // The floor alone, whatever webrtc-vad says: over digital silence, a frame two steps loud is
        // not 10 dB above it.
        let mut faint = Frame { samples: vec![2; 480], speech: true, echo_removed_db: 0.0 };
        floor.judge(&mut faint);
        assert!(!faint.speech, "nor is a frame a step or two above silence");
    }

    #[test]
    fn a_soft_voice_over_a_microphones_dc_offset_is_one_segment() {
        // A cheap microphone's offset of 4000 steps was the noise floor, and a voice half as loud
        // was never 10 dB above it: the high-pass filter takes the offset out first.
        let mut noise = noise_source();
        let mut second = |voice: bool| -> Vec<i16> {
            (0..33)
                .flat_map(|_| noise(30.0))
                .enumerate()
                .map(|(i, hiss)| {
                    let tone = 2_000.0 * (2.0 * std::f64::consts::PI * 220.0 * i as f64 / 16_000.0).sin();
                    hiss + 4_000 + if voice { tone as i16 } else { 0 }
                })
                .collect()
        };
        let audio = [second(false), second(true), second(false)].concat();
        let found = segments(&audio, &vad());
        assert_eq!(found.len(), 1, "{} segments", found.len());
        assert!((0.8..=1.2).contains(&found[0].start_s), "starts with the voice: {} s", found[0].start_s);
    }

    #[test]
    fn silence_has_no_segments() {
        assert!(segments(&vec![0; 16_000 * 3], &vad()).is_empty());
    }
}
