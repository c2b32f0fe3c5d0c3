//! Echo cancellation: the robot's own voice taken out of what the microphone hears, against what
//! its speaker played (WebRTC's AEC3, in Rust by the `sonora-aec3` crate).
//!
//! ```text
//!  mic frame (vad.frame_ms) ─▶ 10 ms blocks ─▶ AEC3 ─┬─ linear filter's output ─▶ the frame's samples (gate, whisper)
//!  EchoReference (what TTS plays), same spans ──────┘ └─ suppressed output ─────▶ webrtc-vad's verdict
//! ```
//!
//! The framing thread runs every captured frame through an [`EchoCanceller`] before the VAD judges
//! it (`[audio.duplex] echo_canceller`). For each 10 ms block the speaker's samples over the same
//! span ([`EchoReference::played_from`]) go in as the render stream and the mic's as the capture
//! stream. The reference is stamped when the player's first sample is heard (a sound card's
//! latency included); the room's delay comes on top, and AEC3 finds it itself and adapts its
//! filter to the room.
//!
//! AEC3 gives two signals. Its linear filter's output keeps a person talking over the robot whole
//! (the filter only subtracts its model of the echo); its suppressor takes out what the filter
//! leaves, but eats into the person's words while both talk. So the frame keeps the linear output
//! (what whisper hears), and the VAD judges the suppressed one, in which the robot's voice alone
//! is silence.
//! The speaker's stream is read continuously, 10 ms a block, and only re-read from a capture
//! stamp after a gap ([`RESYNC`]): a sound card's jittery stamps must not look like a new room.
//!
//! The echo gate ([`crate::echo`]) still judges the cleaned frames against what was played: what
//! little echo is left is explained. Each frame says how much echo AEC3 estimates its linear
//! filter takes out ([`Cleaned::echo_removed_db`], its echo return loss enhancement: 0 dB until
//! the filter has converged, about 20 dB on espeak-ng's voice through a small room), and the gate
//! expects that much less echo, so a person quieter than the robot's echo can barge in. On one machine the canceller is deterministic: the same audio gives
//! the same frames, in the simulator under paused time as on the robot (its SIMD code is chosen
//! per CPU, so another CPU may differ in the last bits).
//!
//! Failure: a panic inside AEC3 is caught, the block passes uncancelled (the echo gate and the
//! own-voice filter still stand), and a fresh canceller takes over from the next block.

use std::panic::AssertUnwindSafe;
use std::time::Duration;

use sonora_aec3::block::Block;
use sonora_aec3::block_framer::BlockFramer;
use sonora_aec3::block_processor::BlockProcessor;
use sonora_aec3::config::EchoCanceller3Config;
use sonora_aec3::frame_blocker::FrameBlocker;
use tokio::time::Instant;

use crate::SAMPLE_RATE;
use crate::echo::EchoReference;
use crate::high_pass::HighPass;
use crate::mic::samples_last;

/// The canceller works on 10 ms blocks: 160 samples at 16 kHz.
pub const BLOCK: usize = SAMPLE_RATE as usize / 100;

/// AEC3's sub-frame, half a block; it processes 64-sample blocks cut from them.
const SUB_FRAME: usize = BLOCK / 2;

/// How long a block lasts.
const BLOCK_TIME: Duration = Duration::from_millis(10);

/// The speaker's stream is read on, 10 ms a block, from where the last block ended; a capture
/// stamp this far from there is a gap (an overrun, a lost buffer), and the stream is read from the
/// stamp again. Closer stamps are the sound card's jitter (a callback late by what the resampler
/// holds): following them would skip or repeat the speaker's samples, which AEC3 takes for a new
/// echo path and starts over.
const RESYNC: Duration = Duration::from_millis(60);

/// What the canceller made of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Cleaned {
    /// The linear filter's output: the echo subtracted, a person over it whole.
    pub linear: Vec<i16>,
    /// The suppressed output: what the filter left of the echo taken out too.
    pub suppressed: Vec<i16>,
    /// How much of the echo AEC3 says its linear filter takes out (its echo return loss
    /// enhancement, smoothed over the blocks in which the speaker played), dB; 0 until the filter
    /// has converged, and for a frame that passed uncancelled.
    pub echo_removed_db: f32,
}

/// Takes the speaker's sound out of captured frames.
pub struct EchoCanceller {
    aec: Aec3,
    reference: EchoReference,
    render: [f32; BLOCK],
    /// Where the speaker's stream is read for the next block (see [`RESYNC`]).
    render_at: Option<Instant>,
    /// Blocks passed uncancelled because AEC3 panicked (logged at 1, 2, 4, …).
    panics: u64,
}

impl std::fmt::Debug for EchoCanceller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EchoCanceller").field("reference", &self.reference).finish_non_exhaustive()
    }
}

impl EchoCanceller {
    /// A canceller that takes out what `reference` says the speaker played.
    pub fn new(reference: EchoReference) -> EchoCanceller {
        EchoCanceller { aec: Aec3::new(), reference, render: [0.0; BLOCK], render_at: None, panics: 0 }
    }

    /// Cleans `frame` (16 kHz), whose last sample was captured at `at`. A trailing part shorter
    /// than a block passes as it is (frames are 10, 20 or 30 ms, whole blocks).
    pub fn clean(&mut self, frame: &[i16], at: Instant) -> Cleaned {
        let mut cleaned = Cleaned { linear: frame.to_vec(), suppressed: frame.to_vec(), echo_removed_db: 0.0 };
        let blocks = frame.len() / BLOCK;
        let mut every_block_cancelled = true;
        for (index, block) in frame.chunks_exact(BLOCK).enumerate() {
            // The block's first sample was captured this many samples before the frame's last.
            let before_last = (blocks - index) * BLOCK - 1;
            let stamped = at.checked_sub(samples_last(before_last)).unwrap_or(at);
            let first = read_from(self.render_at, stamped);
            self.render_at = Some(first + BLOCK_TIME);
            let span = index * BLOCK..(index + 1) * BLOCK;
            every_block_cancelled &=
                self.clean_block(block, first, &mut cleaned.linear[span.clone()], &mut cleaned.suppressed[span]);
        }
        if every_block_cancelled {
            cleaned.echo_removed_db = self.aec.echo_removed_db();
        }
        cleaned
    }

    /// One block; `false` when AEC3 panicked on it (a fresh canceller takes over).
    fn clean_block(&mut self, block: &[i16], first: Instant, linear: &mut [i16], suppressed: &mut [i16]) -> bool {
        self.reference.played_from(first, &mut self.render);
        // AEC3 works on samples in the 16-bit range (its levels are set for it).
        for sample in &mut self.render {
            *sample *= 32768.0;
        }
        let mut capture = [0.0_f32; BLOCK];
        for (capture, sample) in capture.iter_mut().zip(block) {
            *capture = f32::from(*sample);
        }
        let (aec, render) = (&mut self.aec, &self.render);
        let mut outputs = ([0.0_f32; BLOCK], [0.0_f32; BLOCK]);
        let processed = std::panic::catch_unwind(AssertUnwindSafe(|| {
            aec.process(render, &capture, &mut outputs.0, &mut outputs.1);
        }));
        match processed {
            Ok(()) => {
                let pcm = |sample: &f32| sample.clamp(-32768.0, 32767.0) as i16;
                for (out, sample) in linear.iter_mut().zip(&outputs.0) {
                    *out = pcm(sample);
                }
                for (out, sample) in suppressed.iter_mut().zip(&outputs.1) {
                    *out = pcm(sample);
                }
                true
            }
            Err(_) => {
                self.panics += 1;
                if self.panics.is_power_of_two() {
                    tracing::error!(
                        panics = self.panics,
                        "the echo canceller panicked; the block passes uncancelled and a fresh one takes over"
                    );
                }
                self.aec = Aec3::new();
                false
            }
        }
    }
}

/// Where the speaker's stream is read for a block stamped `stamped`: where the last block ended
/// (`due`), unless the stamp is a gap away from it.
fn read_from(due: Option<Instant>, stamped: Instant) -> Instant {
    match due {
        Some(due) if due.max(stamped) - due.min(stamped) < RESYNC => due,
        _ => stamped,
    }
}

/// AEC3's block processor at 16 kHz mono, between the blockers and framers that turn 80-sample
/// sub-frames into its 64-sample blocks and back (4 ms of delay, as in WebRTC).
struct Aec3 {
    processor: BlockProcessor,
    render_blocker: FrameBlocker,
    capture_blocker: FrameBlocker,
    output_framer: BlockFramer,
    linear_framer: BlockFramer,
    render_block: Block,
    capture_block: Block,
    linear_block: Block,
    output_view: Vec<Vec<Vec<f32>>>,
    linear_view: Vec<Vec<Vec<f32>>>,
}

impl Aec3 {
    fn new() -> Aec3 {
        let mut config = EchoCanceller3Config::default();
        config.filter.export_linear_aec_output = true;
        config.validate();
        let view = || vec![vec![vec![0.0_f32; SUB_FRAME]]];
        Aec3 {
            processor: BlockProcessor::new(&config, SAMPLE_RATE as usize, 1, 1),
            render_blocker: FrameBlocker::new(1, 1),
            capture_blocker: FrameBlocker::new(1, 1),
            output_framer: BlockFramer::new(1, 1),
            linear_framer: BlockFramer::new(1, 1),
            render_block: Block::new(1, 1),
            capture_block: Block::new(1, 1),
            linear_block: Block::new(1, 1),
            output_view: view(),
            linear_view: view(),
        }
    }

    /// AEC3's estimate of the echo its linear filter takes out, dB (0 or more).
    fn echo_removed_db(&self) -> f32 {
        (self.processor.get_metrics().echo_return_loss_enhancement as f32).max(0.0)
    }

    /// One 10 ms block: the speaker's `render` and the mic's `capture` in; the linear filter's
    /// and the suppressor's outputs out.
    fn process(
        &mut self,
        render: &[f32; BLOCK],
        capture: &[f32; BLOCK],
        linear: &mut [f32; BLOCK],
        suppressed: &mut [f32; BLOCK],
    ) {
        for half in render.chunks_exact(SUB_FRAME) {
            self.render_blocker.insert_sub_frame_and_extract_block(&[vec![half]], &mut self.render_block);
            self.processor.buffer_render(&self.render_block);
        }
        if self.render_blocker.is_block_available() {
            self.render_blocker.extract_block(&mut self.render_block);
            self.processor.buffer_render(&self.render_block);
        }
        for (index, half) in capture.chunks_exact(SUB_FRAME).enumerate() {
            self.capture_blocker.insert_sub_frame_and_extract_block(&[vec![half]], &mut self.capture_block);
            self.processor.process_capture(false, false, Some(&mut self.linear_block), &mut self.capture_block);
            self.output_framer.insert_block_and_extract_sub_frame(&self.capture_block, &mut self.output_view);
            self.linear_framer.insert_block_and_extract_sub_frame(&self.linear_block, &mut self.linear_view);
            let span = index * SUB_FRAME..(index + 1) * SUB_FRAME;
            suppressed[span.clone()].copy_from_slice(&self.output_view[0][0]);
            linear[span].copy_from_slice(&self.linear_view[0][0]);
        }
        if self.capture_blocker.is_block_available() {
            self.capture_blocker.extract_block(&mut self.capture_block);
            self.processor.process_capture(false, false, Some(&mut self.linear_block), &mut self.capture_block);
            self.output_framer.insert_block(&self.capture_block);
            self.linear_framer.insert_block(&self.linear_block);
        }
    }
}

/// How much of a known echo the canceller takes out on this machine, dB: 8 s of a voice-like test
/// signal on the speaker, heard 40 ms later at half its level, measured on the suppressed output
/// after the 2 s AEC3 takes to converge. `botronka selftest` checks it (AEC3 picks its SIMD code
/// per CPU, so this is the check that it cancels on the robot's); 35 dB on this x86 machine.
pub fn echo_removed_from_a_test_echo_db() -> f64 {
    let played = test_voice(8.0, 180.0, 7);
    let echo_only = test_room(&played, &[], 640);
    let cleaned = cancel_recording(&played, &echo_only);
    // Against the echo as the canceller got it, high-passed.
    let heard = HighPass::default().filter(&echo_only);
    let (before, after) = (energy(&heard[32_000..]), energy(&cleaned.suppressed[32_000..]));
    10.0 * (before / after.max(1.0)).log10()
}

/// A voice-like test signal: two tones with a slow syllable envelope, and a deterministic hiss.
fn test_voice(seconds: f32, pitch: f32, seed: u32) -> Vec<f32> {
    let mut noise = seed;
    (0..(seconds * SAMPLE_RATE as f32) as usize)
        .map(|i| {
            let t = i as f32 / SAMPLE_RATE as f32;
            noise ^= noise << 13;
            noise ^= noise >> 17;
            noise ^= noise << 5;
            let hiss = noise as f32 / u32::MAX as f32 - 0.5;
            let envelope = 0.5 + 0.5 * (std::f32::consts::TAU * 3.0 * t).sin();
            let tones =
                (std::f32::consts::TAU * pitch * t).sin() + 0.5 * (std::f32::consts::TAU * 2.7 * pitch * t).sin();
            0.25 * envelope * (tones + 0.3 * hiss)
        })
        .collect()
}

/// Mean square of 16-bit samples.
fn energy(samples: &[i16]) -> f64 {
    samples.iter().map(|&s| f64::from(s) * f64::from(s)).sum::<f64>() / samples.len().max(1) as f64
}

/// A test room: the speaker's sound `delay` samples later at half its level, plus what `near` says.
fn test_room(played: &[f32], near: &[f32], delay: usize) -> Vec<i16> {
    (0..played.len())
        .map(|i| {
            let echo = if i >= delay { 0.5 * played[i - delay] } else { 0.0 };
            let near = near.get(i).copied().unwrap_or(0.0);
            ((echo + near).clamp(-1.0, 1.0) * 32767.0) as i16
        })
        .collect()
}

/// Runs `mic` high-passed through a fresh canceller 30 ms frame by 30 ms frame, as the framing
/// thread does, with `played` starting on the speaker as the first frame is captured (the frames'
/// capture stamps are reckoned from there, not waited for).
fn cancel_recording(played: &[f32], mic: &[i16]) -> Cleaned {
    let mic = HighPass::default().filter(mic);
    let reference = EchoReference::default();
    let mut canceller = EchoCanceller::new(reference.clone());
    let start = Instant::now();
    crate::echo::SoundStarts::of(&reference, played.to_vec()).at(start);
    let mut out = Cleaned {
        linear: Vec::with_capacity(mic.len()),
        suppressed: Vec::with_capacity(mic.len()),
        echo_removed_db: 0.0,
    };
    for (frame, ends) in mic.chunks_exact(3 * BLOCK).zip(1u32..) {
        let cleaned = canceller.clean(frame, start + 3 * BLOCK_TIME * ends - samples_last(1));
        out.linear.extend(cleaned.linear);
        out.suppressed.extend(cleaned.suppressed);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_robots_own_voice_is_taken_out_and_a_person_over_it_is_kept() {
        // After two seconds to converge, the echo is down by more than 20 dB where the VAD listens.
        let erle_db = echo_removed_from_a_test_echo_db();
        assert!(erle_db > 20.0, "echo down by {erle_db:.1} dB");

        // A person starts talking over the robot at 4 s: what they say stays.
        let played = test_voice(8.0, 180.0, 7);
        let person: Vec<f32> = [vec![0.0; 64_000], test_voice(4.0, 120.0, 99)].concat();
        let both = test_room(&played, &person, 640);
        let cleaned = cancel_recording(&played, &both);
        let person_alone: Vec<i16> = person.iter().map(|s| (s * 32767.0) as i16).collect();
        let (kept, said) = (energy(&cleaned.linear[72_000..]), energy(&person_alone[72_000..]));
        let kept_db = 10.0 * (kept / said).log10();
        assert!(kept_db > -3.0, "the person kept at {kept_db:.1} dB of their level where whisper listens");
    }

    #[test]
    fn the_speaker_is_read_on_through_the_sound_cards_jitter_and_from_the_stamp_after_a_gap() {
        let start = Instant::now();
        let ms = Duration::from_millis;
        assert_eq!(read_from(None, start), start, "the first block reads from its stamp");
        assert_eq!(read_from(Some(start + ms(10)), start + ms(31)), start + ms(10), "21 ms late: jitter");
        assert_eq!(read_from(Some(start + ms(40)), start + ms(10)), start + ms(40), "a burst stamped early");
        assert_eq!(read_from(Some(start + ms(10)), start + ms(200)), start + ms(200), "a gap: read from the stamp");
    }

    #[test]
    fn with_nothing_played_a_person_passes_unchanged_in_level() {
        let person = test_voice(3.0, 140.0, 3);
        let mic = test_room(&vec![0.0; person.len()], &person, 0);
        let cleaned = cancel_recording(&[], &mic);
        for (output, samples) in [("linear", &cleaned.linear), ("suppressed", &cleaned.suppressed)] {
            let kept_db = 10.0 * (energy(&samples[8_000..]) / energy(&mic[8_000..])).log10();
            assert!(kept_db.abs() < 1.0, "{output}: level changed by {kept_db:.1} dB");
        }
    }
}
