//! The robot's own voice in a transcript: what it said, heard back through its microphone.
//!
//! Full duplex keeps the mic open while the robot speaks, so its voice can reach a recording.
//! It is caught here, on the words: a
//! transcript recorded while a phrase played (or within `tail` after it) loses every run of two or
//! more words it shares with that phrase, and a lone word the phrase holds. Nothing left means the
//! robot heard only itself; what is left is what the person said over it.
//!
//! Stop words are never taken away: a stop is always safe, even one the robot said itself.

use std::collections::VecDeque;
use std::time::Duration;

use botronka_bus::Event;
use botronka_bus::motion::STOP_ANYWHERE;

/// A phrase the robot spoke, and when it played.
#[derive(Clone, Debug, PartialEq)]
struct Said {
    words: Vec<String>,
    from: Duration,
    /// `None` while it still plays.
    until: Option<Duration>,
}

/// The phrases the robot spoke lately.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OwnVoice {
    said: VecDeque<Said>,
    /// How long after a phrase ends it may still reach a recording (room delay, reverberation).
    tail: Duration,
}

/// Phrases kept at most (a reply, its filler and a motion answer fit several times over).
const KEPT: usize = 16;

impl OwnVoice {
    /// Nothing said yet; a phrase may reach a recording until `tail` after it ends
    /// (`duplex.own_voice_tail_s`).
    pub fn new(tail: Duration) -> OwnVoice {
        OwnVoice { said: VecDeque::new(), tail }
    }

    /// The robot started saying `text` at `at`.
    pub fn started(&mut self, text: &str, at: Duration) {
        if self.said.len() == KEPT {
            self.said.pop_front();
        }
        self.said.push_back(Said { words: keys(text), from: at, until: None });
    }

    /// The robot finished (or gave up) saying `text` at `at`.
    pub fn ended(&mut self, text: &str, at: Duration) {
        let words = keys(text);
        if let Some(said) = self.said.iter_mut().rev().find(|said| said.until.is_none() && said.words == words) {
            said.until = Some(at);
        }
    }

    /// Follows the robot's speech events on the bus.
    pub fn follow(&mut self, envelope: &botronka_bus::Envelope) {
        let at = envelope.since_start();
        match &envelope.event {
            Event::SpeechStarted(speech) => self.started(&speech.text, at),
            Event::SpeechFinished(speech) | Event::SpeechFailed { speech, .. } | Event::SpeechInterrupted(speech) => {
                self.ended(&speech.text, at);
            }
            _ => {}
        }
    }

    /// What a person said in `transcript`, recorded from `from` to `to`: the robot's own words
    /// taken away; `None` when nothing else is left.
    pub fn strip(&self, transcript: &str, from: Duration, to: Duration) -> Option<String> {
        let tokens: Vec<&str> = transcript.split_whitespace().collect();
        let heard: Vec<String> = tokens.iter().map(|token| key(token)).collect();
        let mut taken = vec![false; tokens.len()];
        let overlapping =
            self.said.iter().filter(|said| said.from <= to && said.until.is_none_or(|until| until + self.tail >= from));
        for said in overlapping {
            while let Some((start, len)) = longest_shared_run(&heard, &taken, &said.words) {
                let lone = len == 1 && taken.iter().filter(|taken| !**taken).count() == 1;
                if len < 2 && !lone {
                    break;
                }
                taken[start..start + len].iter_mut().for_each(|taken| *taken = true);
            }
        }
        for (taken, word) in taken.iter_mut().zip(&heard) {
            if STOP_ANYWHERE.contains(&word.as_str()) {
                *taken = false;
            }
        }
        let left: Vec<&str> = tokens
            .iter()
            .zip(&taken)
            .filter(|(token, taken)| !**taken && !key(token).is_empty())
            .map(|(t, _)| *t)
            .collect();
        (!left.is_empty()).then(|| left.join(" "))
    }
}

/// The longest run of words, none taken yet, that `heard` shares with `said`: (start in `heard`, length).
fn longest_shared_run(heard: &[String], taken: &[bool], said: &[String]) -> Option<(usize, usize)> {
    let mut best: Option<(usize, usize)> = None;
    for start in 0..heard.len() {
        for offset in 0..said.len() {
            let len = heard[start..]
                .iter()
                .zip(&taken[start..])
                .zip(&said[offset..])
                .take_while(|((word, taken), spoken)| !**taken && !word.is_empty() && alike(word, spoken))
                .count();
            if len > best.map_or(0, |(_, best)| best) {
                best = Some((start, len));
            }
        }
    }
    best
}

/// The same word, or the same long word spelt another way ("kilometres", "kilometers"): whisper
/// does not always write back what Piper read.
fn alike(heard: &str, said: &str) -> bool {
    let shared = heard.chars().zip(said.chars()).take_while(|(a, b)| a == b).count();
    let shorter = heard.chars().count().min(said.chars().count());
    heard == said || (shorter >= 6 && shared >= 5.max(shorter * 2 / 3))
}

fn keys(text: &str) -> Vec<String> {
    text.split_whitespace().map(key).filter(|word| !word.is_empty()).collect()
}

/// A word as compared: lower case, letters and digits only ("Forward." is "forward", "can't" "cant").
fn key(token: &str) -> String {
    token.chars().filter(|c| c.is_alphanumeric()).flat_map(char::to_lowercase).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn s(seconds: f64) -> Duration {
        Duration::from_secs_f64(seconds)
    }

    /// The robot said `text` from 1 s to 3 s.
    fn voice(text: &str) -> OwnVoice {
        let mut voice = OwnVoice::new(s(0.5));
        voice.started(text, s(1.0));
        voice.ended(text, s(3.0));
        voice
    }

    #[test]
    fn the_robot_hearing_itself_hears_nothing() {
        let voice = voice("The moon is about 384,000 kilometres away.");
        assert_eq!(voice.strip("the moon is about 384,000 kilometers away", s(1.2), s(3.2)), None);
        assert_eq!(voice.strip("Moon is about.", s(1.2), s(2.0)), None, "a fragment of it");
        assert_eq!(voice.strip("away", s(2.5), s(3.1)), None, "a lone word of it");
    }

    #[test]
    fn what_a_person_says_over_the_robot_is_kept() {
        let voice = voice("Moving forward.");
        assert_eq!(voice.strip("Moving forward. Turn left.", s(1.0), s(3.0)).as_deref(), Some("Turn left."));
        assert_eq!(voice.strip("what time is it", s(1.0), s(3.0)).as_deref(), Some("what time is it"));
        assert_eq!(voice.strip("forward please", s(1.0), s(3.0)).as_deref(), Some("forward please"), "one shared word");
        let voice = super::tests::voice("I can't move forward: something is in the way.");
        assert_eq!(voice.strip("I can't move forwards. Turn around!", s(1.0), s(3.0)).as_deref(), Some("Turn around!"));
    }

    #[test]
    fn a_stop_word_is_never_taken_even_from_the_robot_itself() {
        let voice = voice("I will stop here.");
        assert_eq!(voice.strip("I will stop here.", s(1.0), s(3.0)).as_deref(), Some("stop"));
        assert_eq!(voice.strip("stop", s(1.0), s(3.0)).as_deref(), Some("stop"));
    }

    #[test]
    fn only_what_played_during_the_recording_or_just_before_counts() {
        let voice = voice("Greetings Anna.");
        assert_eq!(voice.strip("greetings anna", s(3.4), s(5.0)), None, "within the tail");
        assert_eq!(voice.strip("greetings anna", s(3.6), s(5.0)).as_deref(), Some("greetings anna"), "after it");
        assert_eq!(voice.strip("greetings anna", s(0.0), s(0.9)).as_deref(), Some("greetings anna"), "before it");
        let mut playing = OwnVoice::new(s(0.5));
        playing.started("Greetings Anna.", s(1.0));
        assert_eq!(playing.strip("greetings anna", s(60.0), s(61.0)), None, "still playing");
    }

    proptest! {
        /// Whatever was said and heard, stripping never panics, never adds a word, and keeps every stop word.
        #[test]
        fn stripping_only_takes_words_away(said in "[a-z ,.!]{0,60}", heard in "[a-z ,.!]{0,60}") {
            let voice = voice(&said);
            let left = voice.strip(&heard, s(1.0), s(2.0)).unwrap_or_default();
            let heard_words: Vec<&str> = heard.split_whitespace().collect();
            let mut rest = heard_words.iter();
            for word in left.split_whitespace() {
                prop_assert!(rest.any(|heard| heard == &word), "{word:?} was not heard in order");
            }
            let stops = |text: &str| text.split_whitespace().filter(|w| STOP_ANYWHERE.contains(&key(w).as_str())).count();
            prop_assert_eq!(stops(&left), stops(&heard));
        }
    }
}
