//! End of turn: a recording of an utterance that ends as soon as the person has finished, and no
//! sooner.
//!
//! ```text
//!  speech ──▶ quiet look_ms ──▶ LOOK: the words so far go to the transcriber
//!    ▲                            │ speech again: the look is dropped (its job cancelled)
//!    └────────────────────────────┘
//!  words heard, complete ────▶ END at complete_silence_ms of quiet (the words are the transcript)
//!  words heard, not complete ─▶ END at silence_ms of quiet        (the words are the transcript)
//!  nothing heard ─────────────▶ END at silence_ms of quiet        (stt transcribes the clip)
//! ```
//!
//! Whether words are complete is cognition's judgement (`botronka_cognition::turn_end`), passed in
//! as a function: a stop or a question ends the turn after a short silence, "move forward …" waits
//! the long hangover for "… for three seconds". The words a look heard are reused at the end, as
//! long as no speech came after the look, so the clip is not transcribed twice.
//!
//! [`Endpointer`] is pure: frames and look results in, [`Step`]s out. Without looks (wake probes,
//! no transcriber, `look_ms` 0) it is the plain [`Recording`].

use crate::VadConfig;
use crate::vad::{Frame, Limits, Outcome, Recording};

/// When to look and when a complete utterance ends, in frames of quiet after speech.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LookLimits {
    /// Frames of quiet after speech before the words so far are transcribed (`look_ms`; at least 1).
    pub look_after: usize,
    /// Frames of quiet that end an utterance whose looked words are a whole request
    /// (`complete_silence_ms`; at least 1).
    pub complete_end: usize,
}

impl LookLimits {
    /// `[audio.vad]`'s `look_ms` and `complete_silence_ms`; `None` when `look_ms` is 0 (off).
    pub fn from_config(vad: &VadConfig) -> Option<LookLimits> {
        let frames = |ms: u32| ms.div_ceil(vad.frame_ms.max(10)) as usize;
        (vad.look_ms > 0).then(|| LookLimits {
            look_after: frames(vad.look_ms).max(1),
            complete_end: frames(vad.complete_silence_ms).max(1),
        })
    }
}

/// What the shell does next.
#[derive(Clone, Debug, PartialEq)]
pub enum Step {
    /// Keep recording.
    Listen,
    /// Transcribe these samples (the words so far) and hand the result to [`Endpointer::heard`].
    Look(Vec<i16>),
    /// The look in flight is stale (speech resumed): drop it.
    DropLook,
    /// The utterance is over: the clip, and its transcript when a look already heard it.
    End(Outcome, Option<String>),
    /// The utterance is over and the look in flight is of all of it: its words will be the
    /// transcript (transcribing the clip anew would only queue behind the look).
    EndWhenLooked(Outcome),
}

#[derive(Clone, Debug, PartialEq)]
enum Look {
    /// No look since the last speech.
    Idle,
    /// The words so far are being transcribed.
    Asked,
    /// The words so far (`None`: no words in them).
    Heard { words: Option<String>, complete: bool },
}

/// One utterance being recorded.
#[derive(Debug)]
pub struct Endpointer {
    recording: Recording,
    looks: Option<LookLimits>,
    look: Look,
}

impl Endpointer {
    /// A recording under `limits`; with `looks` `None` it never looks and is a plain [`Recording`].
    pub fn new(limits: Limits, looks: Option<LookLimits>) -> Endpointer {
        Endpointer { recording: Recording::new(limits), looks, look: Look::Idle }
    }

    /// Speech has started.
    pub fn heard_speech(&self) -> bool {
        self.recording.heard_speech()
    }

    /// Adds a frame.
    pub fn push(&mut self, frame: &Frame) -> Step {
        let resumed = frame.speech && self.look != Look::Idle;
        if resumed {
            self.look = Look::Idle;
        }
        if let Some(outcome) = self.recording.push(frame) {
            return self.end(outcome);
        }
        if resumed {
            return Step::DropLook;
        }
        let (Some(looks), Some(quiet)) = (self.looks, self.recording.quiet_frames()) else { return Step::Listen };
        match &self.look {
            Look::Idle if quiet >= looks.look_after => match self.recording.outcome_now() {
                Outcome::Speech { samples, .. } => {
                    self.look = Look::Asked;
                    Step::Look(samples)
                }
                Outcome::NoSpeech => Step::Listen,
            },
            Look::Heard { complete: true, .. } if quiet >= looks.complete_end => self.end_now(),
            _ => Step::Listen,
        }
    }

    /// The look's result: its words (`None`: none, or the transcriber failed) and whether they are
    /// a whole request.
    pub fn heard(&mut self, words: Option<String>, complete: bool) -> Step {
        if self.look != Look::Asked {
            return Step::Listen;
        }
        let complete = complete && words.is_some();
        self.look = Look::Heard { words, complete };
        match (self.looks, self.recording.quiet_frames()) {
            (Some(looks), Some(quiet)) if complete && quiet >= looks.complete_end => self.end_now(),
            _ => Step::Listen,
        }
    }

    fn end_now(&mut self) -> Step {
        let outcome = self.recording.outcome_now();
        self.end(outcome)
    }

    fn end(&mut self, outcome: Outcome) -> Step {
        match std::mem::replace(&mut self.look, Look::Idle) {
            Look::Heard { words, .. } => Step::End(outcome, words),
            Look::Asked if matches!(outcome, Outcome::Speech { .. }) => Step::EndWhenLooked(outcome),
            Look::Asked | Look::Idle => Step::End(outcome, None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            frame_samples: 480,
            pre_roll: 6,
            hangover: 23,
            min_speech: 8,
            min_open: 67,
            max_frames: 167,
            end_silence: 24,
        }
    }

    const LOOKS: LookLimits = LookLimits { look_after: 4, complete_end: 9 };

    fn frame(speech: bool) -> Frame {
        Frame { samples: vec![if speech { 3000 } else { 0 }; 480], speech, echo_removed_db: 0.0 }
    }

    /// Pushes frames until the end; the steps other than `Listen`, with the frame index they came at.
    fn push(endpointer: &mut Endpointer, at: &mut usize, speech: bool, count: usize) -> Vec<(usize, Step)> {
        let mut steps = Vec::new();
        for _ in 0..count {
            let step = endpointer.push(&frame(speech));
            *at += 1;
            if step != Step::Listen {
                let end = matches!(step, Step::End(..) | Step::EndWhenLooked(_));
                steps.push((*at - 1, step));
                if end {
                    break;
                }
            }
        }
        steps
    }

    /// Steps without their samples, for messages.
    fn summary(steps: &[(usize, Step)]) -> Vec<(usize, String)> {
        let name = |step: &Step| match step {
            Step::Listen => "listen".to_owned(),
            Step::Look(samples) => format!("look at {} frames", samples.len() / 480),
            Step::DropLook => "drop the look".to_owned(),
            Step::End(Outcome::NoSpeech, words) => format!("end, no speech, {words:?}"),
            Step::EndWhenLooked(outcome) => format!("end when looked, {outcome:?}").chars().take(40).collect(),
            Step::End(Outcome::Speech { samples, .. }, words) => {
                format!("end, {} frames, {words:?}", samples.len() / 480)
            }
        };
        steps.iter().map(|(at, step)| (*at, name(step))).collect()
    }

    fn is_look(step: &Step) -> bool {
        matches!(step, Step::Look(_))
    }

    #[test]
    fn a_complete_utterance_ends_after_the_short_silence_with_the_looked_words() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        assert!(push(&mut endpointer, &mut at, true, 20).is_empty());
        let steps = push(&mut endpointer, &mut at, false, 4);
        assert_eq!(steps.len(), 1);
        assert!(is_look(&steps[0].1) && steps[0].0 == 23, "looked after 4 quiet frames: {:?}", summary(&steps));
        assert_eq!(endpointer.heard(Some("Stop.".into()), true), Step::Listen, "only 4 frames of quiet yet");
        let steps = push(&mut endpointer, &mut at, false, 10);
        let [(index, Step::End(Outcome::Speech { .. }, words))] = &steps[..] else { panic!("{:?}", summary(&steps)) };
        assert_eq!((*index, words.as_deref()), (28, Some("Stop.")), "9 quiet frames: 270 ms, not 720");
    }

    #[test]
    fn a_look_that_answers_late_ends_at_once() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 15);
        let Step::End(_, words) = endpointer.heard(Some("What time is it?".into()), true) else { panic!() };
        assert_eq!(words.as_deref(), Some("What time is it?"));
    }

    #[test]
    fn an_incomplete_utterance_waits_the_long_silence_and_keeps_its_words() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 4);
        assert_eq!(endpointer.heard(Some("Move forward.".into()), false), Step::Listen);
        let steps = push(&mut endpointer, &mut at, false, 30);
        let [(index, Step::End(_, words))] = &steps[..] else { panic!("{:?}", summary(&steps)) };
        assert_eq!((*index, words.as_deref()), (19 + 24, Some("Move forward.")), "the long hangover");
    }

    #[test]
    fn speaking_again_drops_the_look_and_the_whole_utterance_is_kept() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 6);
        assert_eq!(endpointer.heard(Some("Move forward.".into()), false), Step::Listen);
        let steps = push(&mut endpointer, &mut at, true, 1);
        assert_eq!(steps, [(26, Step::DropLook)], "the pause was mid-sentence");
        push(&mut endpointer, &mut at, true, 20);
        let steps = push(&mut endpointer, &mut at, false, 4);
        let [(_, Step::Look(samples))] = &steps[..] else { panic!("a new look: {:?}", summary(&steps)) };
        assert_eq!(samples.len(), 51 * 480, "from the start of speech: all of it");
        assert_eq!(endpointer.heard(Some("Move forward for three seconds.".into()), true), Step::Listen);
        let steps = push(&mut endpointer, &mut at, false, 5);
        let [(_, Step::End(_, words))] = &steps[..] else { panic!("{:?}", summary(&steps)) };
        assert_eq!(words.as_deref(), Some("Move forward for three seconds."));
    }

    #[test]
    fn a_look_answered_after_speech_resumed_is_ignored() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 4);
        assert_eq!(push(&mut endpointer, &mut at, true, 1), [(24, Step::DropLook)]);
        assert_eq!(endpointer.heard(Some("Move".into()), true), Step::Listen, "stale");
        let steps = push(&mut endpointer, &mut at, false, 30);
        assert!(steps.iter().all(|(_, step)| !matches!(step, Step::End(_, Some(_)))), "{:?}", summary(&steps));
    }

    #[test]
    fn a_look_with_no_words_leaves_the_clip_to_stt() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 4);
        assert_eq!(endpointer.heard(None, true), Step::Listen, "nothing heard is never complete");
        let steps = push(&mut endpointer, &mut at, false, 30);
        let [(index, Step::End(Outcome::Speech { .. }, None))] = &steps[..] else { panic!("{:?}", summary(&steps)) };
        assert_eq!(*index, 19 + 24);
    }

    #[test]
    fn too_little_speech_is_not_looked_at_and_without_looks_it_is_a_plain_recording() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 3);
        let steps = push(&mut endpointer, &mut at, false, 30);
        assert_eq!(steps, [(26, Step::End(Outcome::NoSpeech, None))], "a click is no speech");

        let mut plain = Endpointer::new(limits(), None);
        let mut at = 0;
        push(&mut plain, &mut at, true, 20);
        let steps = push(&mut plain, &mut at, false, 30);
        let [(index, Step::End(Outcome::Speech { .. }, None))] = &steps[..] else { panic!("{:?}", summary(&steps)) };
        assert_eq!(*index, 19 + 24, "the recording's own rules");
    }

    #[test]
    fn a_look_still_running_at_the_end_gives_the_words_and_a_stale_one_none() {
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 4);
        let steps = push(&mut endpointer, &mut at, false, 30);
        let [(43, Step::EndWhenLooked(Outcome::Speech { .. }))] = &steps[..] else { panic!("{:?}", summary(&steps)) };

        // Speaking on to max_record: the look was of the start only.
        let mut endpointer = Endpointer::new(limits(), Some(LOOKS));
        let mut at = 0;
        push(&mut endpointer, &mut at, true, 20);
        push(&mut endpointer, &mut at, false, 4);
        let steps = push(&mut endpointer, &mut at, true, 200);
        assert!(matches!(steps[..], [(24, Step::DropLook), (166, Step::End(_, None))]), "{:?}", summary(&steps));
    }
}
