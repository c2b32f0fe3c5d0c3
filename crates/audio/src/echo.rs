//! The echo gate: what the robot's own voice explains is heard as silence, and a person talking
//! over it is told apart (barge-in).
//!
//! Full duplex keeps the mic open while the speaker plays. What it plays is kept in an
//! [`EchoReference`] (16 kHz), stamped by the player with when its first sample was heard
//! ([`SoundStarts`]); for every captured frame,
//! `audio_io` asks the [`EchoGate`] whether the frame is explained by it: Geigel's double-talk
//! rule per frame — a frame no louder than `echo_ratio` of the loudest sample the speaker played
//! within `echo_reach_ms` before it is the robot's own voice coming back (the speaker-to-mic path
//! loses at least that much), and is no speech to the VAD, so echo alone never opens or prolongs
//! a recording; a louder frame is someone else talking. While the motors run their hum adds to the
//! echo (peaks add at most): the gate allows the noise floor's peak on top, so the robot's voice
//! over its own hum is still its own. The gate judges the frames after the
//! [`canceller`](crate::canceller) took the echo out of them, so what it still explains is the
//! residue the canceller left: a frame the canceller says it took `d` dB of echo out of
//! ([`Frame::echo_removed_db`], believed up to `canceller_trust_db`) is the robot's voice up to
//! `echo_ratio` × 10^(−d/20) of what was played, so a person softer than the robot's own voice can
//! still talk over it. While the canceller's filter converges on a new room (or for a frame that
//! passed uncancelled) it says 0 dB, and the whole `echo_ratio` stands; so it does for the first
//! [`CANCELLER_SETTLES`] of each phrase, while the canceller finds the phrase's delay again; a recording
//! that a person's words opened keeps whatever echo is left under them, whose words
//! [`own_voice`](crate::own_voice) takes out of the transcript, and the barge-in cuts the phrase
//! within `barge_in_ms` of their first unexplained speech.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::time::Instant;

use crate::vad::Frame;

/// What the speaker plays, shared by the TTS child and its player (writers) and `audio_io` and
/// the canceller (readers).
#[derive(Clone, Debug, Default)]
pub struct EchoReference {
    speaker: Arc<Mutex<Speaker>>,
}

#[derive(Debug, Default)]
struct Speaker {
    /// The phrase playing, or played last.
    playing: Option<Playing>,
    /// The phrase before it. Its tail is still coming back, and still being read by a canceller a
    /// frame behind, when the next phrase starts right after it (the next sentence of a reply).
    before: Option<Playing>,
    /// Counts the phrases handed to a player and the stops: a [`SoundStarts`] stamps its phrase
    /// only while this is still its number, so a phrase cut before its sound started (a sound
    /// card still opening) is never stamped as playing.
    due: u64,
}

#[derive(Debug)]
struct Playing {
    /// 16 kHz, −1..1.
    samples: Arc<[f32]>,
    started: Instant,
    /// When playback ended or was cut (nothing after it was played).
    stopped: Option<Instant>,
}

impl Playing {
    /// The samples it played: all of them, or those before its cut.
    fn played(&self) -> &[f32] {
        let end = self
            .stopped
            .map_or(self.samples.len(), |stopped| samples_between(self.started, stopped).min(self.samples.len()));
        &self.samples[..end]
    }

    /// Adds what it played from `from` on into `out`, one sample per 16 kHz period.
    fn add_from(&self, from: Instant, out: &mut [f32]) {
        // Its first sample lands `lead` samples into `out`, or `out` starts `skip` into it.
        let (lead, skip) = if from < self.started {
            (samples_between(from, self.started), 0)
        } else {
            (0, samples_between(self.started, from))
        };
        let played = self.played();
        if lead >= out.len() || skip >= played.len() {
            return;
        }
        for (sample, played) in out[lead..].iter_mut().zip(&played[skip..]) {
            *sample += *played;
        }
    }

    /// Its loudest sample (absolute, 0..1) between `from` and `to`.
    fn peak_between(&self, from: Instant, to: Instant) -> Option<f32> {
        let played = self.played();
        let index = |at: Instant| samples_between(self.started, at).min(played.len());
        let (first, last) = (index(from), index(to));
        (first < last).then(|| played[first..last].iter().fold(0.0_f32, |peak, s| peak.max(s.abs())))
    }
}

impl Speaker {
    /// The phrases it remembers, the older first.
    fn phrases(&self) -> impl Iterator<Item = &Playing> {
        self.before.iter().chain(&self.playing)
    }
}

impl EchoReference {
    fn lock(&self) -> std::sync::MutexGuard<'_, Speaker> {
        self.speaker.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The speaker starts playing `samples` (16 kHz, −1..1) now.
    pub fn playing(&self, samples: Vec<f32>) {
        SoundStarts::of(self, samples).now();
    }

    /// The number of the next phrase handed to a player.
    fn hand_out(&self) -> u64 {
        let mut speaker = self.lock();
        speaker.due += 1;
        speaker.due
    }

    /// Phrase `due`'s first sample (16 kHz, −1..1) is heard at `started`, unless it was stopped
    /// or another phrase handed out since. The phrase before last is let go after the lock is.
    fn playing_from(&self, samples: Arc<[f32]>, started: Instant, due: u64) {
        let mut speaker = self.lock();
        if speaker.due != due {
            return;
        }
        let mut newest = speaker.playing.replace(Playing { samples, started, stopped: None });
        if let Some(older) = newest.as_mut() {
            // One speaker: nothing of it plays after the next began (a child restarted mid-phrase never said it stopped).
            older.stopped.get_or_insert(started);
        }
        let forgotten = std::mem::replace(&mut speaker.before, newest);
        drop(speaker);
        drop(forgotten);
    }

    /// The speaker has stopped (at the end, or cut); a phrase whose sound has not started yet never will.
    pub fn stopped(&self) {
        let mut speaker = self.lock();
        speaker.due += 1;
        if let Some(playing) = speaker.playing.as_mut() {
            playing.stopped.get_or_insert_with(Instant::now);
        }
    }

    /// What the speaker played from `from` on, one sample per 16 kHz period, into `out`: silence
    /// where it played nothing (before a phrase, after its end or its cut).
    pub fn played_from(&self, from: Instant, out: &mut [f32]) {
        out.fill(0.0);
        for phrase in self.lock().phrases() {
            phrase.add_from(from, out);
        }
    }

    /// When the phrase the speaker plays (or played last) started.
    pub fn started(&self) -> Option<Instant> {
        self.lock().playing.as_ref().map(|playing| playing.started)
    }

    /// The loudest sample (absolute, 0..1) the speaker played between `from` and `to`.
    pub fn peak_between(&self, from: Instant, to: Instant) -> Option<f32> {
        self.lock().phrases().filter_map(|phrase| phrase.peak_between(from, to)).reduce(f32::max)
    }
}

/// Tells the [`EchoReference`] when a phrase's sound really starts. The TTS child hands one to the
/// player with each phrase, and the player says when its first sample is heard (a sound card's
/// first callback plus its latency, the simulated room's first sample): stamped any earlier, each
/// phrase would come back at its own delay (whatever opening the device or reading the file took),
/// and the canceller would take every phrase for a new room.
#[derive(Debug)]
#[must_use = "the echo reference learns of the phrase only when its start is told"]
pub struct SoundStarts {
    /// The reference, the phrase's samples and its number there.
    phrase: Option<(EchoReference, Arc<[f32]>, u64)>,
}

impl SoundStarts {
    /// `samples` (16 kHz, −1..1) are about to play, as `reference` is to learn.
    pub fn of(reference: &EchoReference, samples: Vec<f32>) -> SoundStarts {
        let due = reference.hand_out();
        SoundStarts { phrase: Some((reference.clone(), samples.into(), due)) }
    }

    /// A sound the echo reference does not know (it could not be read).
    pub fn unknown() -> SoundStarts {
        SoundStarts { phrase: None }
    }

    /// The phrase's samples (16 kHz, −1..1), when known: a simulated room plays them as they are.
    pub fn sound(&self) -> Option<&[f32]> {
        self.phrase.as_ref().map(|(_, samples, _)| &samples[..])
    }

    /// The first sample is heard now.
    pub fn now(self) {
        self.at(Instant::now());
    }

    /// The first sample is heard at `heard` (nothing, if the phrase was stopped before).
    pub fn at(self, heard: Instant) {
        if let Some((reference, samples, due)) = self.phrase {
            reference.playing_from(samples, heard, due);
        }
    }
}

/// How long into a phrase the gate waits before it believes the canceller: its filter adapts to
/// each phrase's start (a stamp is as good as the player's: aplay's is only about right), and in
/// the simulated room frames 640 ms into a phrase still held twice the echo it claimed to leave.
pub const CANCELLER_SETTLES: Duration = Duration::from_millis(800);

/// How many 16 kHz sample periods pass from `earlier` to `later` (0 if `later` is not later).
fn samples_between(earlier: Instant, later: Instant) -> usize {
    (later.saturating_duration_since(earlier).as_secs_f64() * f64::from(crate::SAMPLE_RATE)).round() as usize
}

/// Geigel's rule on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EchoGate {
    /// A frame at most this fraction of the speaker's peak is its echo.
    pub ratio: f32,
    /// How long the speaker's sound may take to reach the mic and die away.
    pub reach: Duration,
    /// The most of the canceller's own estimate of the echo it took out that the gate believes, dB.
    pub canceller_trust_db: f32,
}

impl EchoGate {
    /// The frame that ended `at` holds only what the speaker played, over steady noise whose
    /// peak is `noise_peak` ([`NoiseFloor::peak`](crate::vad::NoiseFloor::peak)).
    pub fn explains(
        &self,
        reference: &EchoReference,
        frame: &Frame,
        frame_length: Duration,
        at: Instant,
        noise_peak: f32,
    ) -> bool {
        let played = reference.peak_between(at.checked_sub(frame_length + self.reach).unwrap_or(at), at);
        // Until the canceller has adapted to this phrase, what it says it took out is not believed.
        let settled =
            reference.started().is_some_and(|started| at.saturating_duration_since(started) >= CANCELLER_SETTLES);
        let removed = if settled { frame.echo_removed_db } else { 0.0 };
        is_echo(frame_peak(&frame.samples), played, self.ratio_after(removed), noise_peak)
    }

    /// The fraction of the speaker's peak that a frame may hold and still be its echo, once the
    /// canceller took `echo_removed_db` of that echo out: `ratio`, lowered by as much of it as the
    /// gate believes.
    pub fn ratio_after(&self, echo_removed_db: f32) -> f32 {
        let believed = echo_removed_db.clamp(0.0, self.canceller_trust_db.max(0.0));
        self.ratio * 10_f32.powf(-believed / 20.0)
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
    /// One 16 kHz sample period (62.5 µs).
    const SAMPLE: Duration = Duration::from_nanos(62_500);

    fn gate() -> EchoGate {
        EchoGate { ratio: 0.5, reach: Duration::from_millis(250), canceller_trust_db: 12.0 }
    }

    /// A frame whose samples are ±`level`, that the canceller took `echo_removed_db` out of.
    fn cleaned(level: f32, echo_removed_db: f32) -> Frame {
        let samples =
            (0..480).map(|i| if i % 2 == 0 { (level * 32767.0) as i16 } else { -(level * 32767.0) as i16 }).collect();
        Frame { samples, speech: true, echo_removed_db }
    }

    fn frame(level: f32) -> Frame {
        cleaned(level, 0.0)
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
    async fn a_frame_the_canceller_cleaned_may_hold_only_the_echo_it_left_and_a_softer_voice_is_someone() {
        let reference = EchoReference::default();
        reference.playing(vec![0.8; 32_000]);
        tokio::time::advance(CANCELLER_SETTLES - Duration::from_millis(30)).await;
        assert!(
            gate().explains(&reference, &cleaned(0.2, 12.0), FRAME, Instant::now(), 0.0),
            "early in a phrase the canceller is not believed yet"
        );
        tokio::time::advance(Duration::from_millis(30)).await;
        let now = Instant::now();
        let explains = |frame: &Frame| gate().explains(&reference, frame, FRAME, now, 0.0);
        // 12 dB out: the echo left may reach 0.8 × 0.5 × 0.25 = 0.1.
        assert!(explains(&cleaned(0.09, 12.0)), "the echo the canceller left");
        assert!(!explains(&cleaned(0.2, 12.0)), "a person half as loud as the robot's echo could be");
        assert!(explains(&cleaned(0.2, 0.0)), "the same frame, uncancelled: it may be all echo");
        assert!(explains(&cleaned(0.2, 6.0)), "6 dB out: the echo left may reach 0.2");
        assert!(
            !explains(&cleaned(0.11, 40.0)),
            "believed up to 12 dB (this gate's), however much the canceller claims"
        );
        let untrusting = EchoGate { canceller_trust_db: 0.0, ..gate() };
        assert!(untrusting.explains(&reference, &cleaned(0.2, 12.0), FRAME, now, 0.0), "trust 0: Geigel's 0.5 alone");
        assert!((gate().ratio_after(-3.0) - 0.5).abs() < 1e-6, "no negative removal");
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
        reference.played_from(started - SAMPLE * 3, &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 0.01, 0.02, 0.03, 0.04, 0.05], "the phrase starts within the span");
        reference.played_from(started + SAMPLE * 12, &mut out);
        assert_eq!(out, [0.13, 0.14, 0.15, 0.16, 0.0, 0.0, 0.0, 0.0], "and ends within it");
        reference.played_from(before, &mut out);
        assert_eq!(out, [0.0; 8], "a span before the phrase");
        tokio::time::advance(SAMPLE * 4).await;
        reference.stopped();
        reference.played_from(started, &mut out);
        assert_eq!(out, [0.01, 0.02, 0.03, 0.04, 0.0, 0.0, 0.0, 0.0], "nothing after the cut");
    }

    #[tokio::test(start_paused = true)]
    async fn the_phrase_before_is_still_known_when_the_next_starts_right_after_it() {
        let reference = EchoReference::default();
        reference.playing(vec![0.8; 16]);
        let first = Instant::now();
        tokio::time::advance(SAMPLE * 16).await;
        reference.stopped();
        // The next sentence, soft, at once: a frame a little behind still holds the first's end.
        reference.playing(vec![0.1; 16]);
        let mut out = [1.0_f32; 8];
        reference.played_from(first + SAMPLE * 12, &mut out);
        assert_eq!(out, [0.8, 0.8, 0.8, 0.8, 0.1, 0.1, 0.1, 0.1], "the first's end, then the second");
        tokio::time::advance(Duration::from_millis(100)).await;
        let now = Instant::now();
        assert!(
            gate().explains(&reference, &frame(0.3), FRAME, now, 0.0),
            "the first's tail is still within reach, louder than the second could explain"
        );
        assert_eq!(reference.started(), Some(first + SAMPLE * 16), "the newest phrase's start");
        reference.stopped();
        reference.playing(vec![0.2; 16]);
        reference.played_from(first + SAMPLE * 12, &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 0.0, 0.1, 0.1, 0.1, 0.1], "two phrases on, the first is forgotten");
    }

    #[tokio::test(start_paused = true)]
    async fn a_phrase_never_said_stopped_ends_where_the_next_begins() {
        let reference = EchoReference::default();
        reference.playing(vec![0.8; 32]);
        let first = Instant::now();
        tokio::time::advance(SAMPLE * 8).await;
        // The TTS child restarted mid-phrase: nobody said the first phrase stopped.
        reference.playing(vec![0.1; 32]);
        let mut out = [1.0_f32; 12];
        reference.played_from(first + SAMPLE * 4, &mut out);
        assert_eq!(out, [0.8, 0.8, 0.8, 0.8, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1], "one phrase at a time");
        assert_eq!(reference.peak_between(first + SAMPLE * 9, first + SAMPLE * 20), Some(0.1));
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

    #[tokio::test(start_paused = true)]
    async fn a_phrase_cut_before_its_sound_started_is_never_stamped_as_playing() {
        let reference = EchoReference::default();
        reference.playing(vec![0.3; 16_000]);
        tokio::time::advance(Duration::from_secs(2)).await;
        let first = reference.started();
        // A sound card still opening when the phrase is cut: its first callback comes after the stop.
        let starts = SoundStarts::of(&reference, vec![0.8; 160_000]);
        reference.stopped();
        starts.now();
        assert_eq!(reference.started(), first, "the cut phrase was never heard");
        assert_eq!(reference.peak_between(Instant::now() - Duration::from_millis(280), Instant::now()), None);
        // A phrase handed out after another: only the newer one may start.
        let (older, newer) = (SoundStarts::of(&reference, vec![0.8; 16]), SoundStarts::of(&reference, vec![0.2; 16]));
        older.now();
        assert_eq!(reference.started(), first, "a phrase handed out before the newest is stale");
        newer.now();
        assert_eq!(reference.started(), Some(Instant::now()));
    }
}
