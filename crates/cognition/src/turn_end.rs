//! End of turn: is what a person has said so far a whole request, or are they still going?
//!
//! The microphone side (`audio_io`) transcribes the words so far at the first pause and asks this;
//! a complete utterance ends the turn after a short silence, an incomplete one after the long
//! hangover (`audio.vad`). Being wrong one way costs a person their last words (they become the
//! next turn); the other way only the long hangover. So only these are complete:
//!
//! - a stop, however it is said;
//! - a fast-path answer (a greeting, "what time is it", "who are you", a beep, …);
//! - motion that has all it can take: a stated duration or distance, a follow distance, or a
//!   steering direction ("turn left" may go on: "… for two seconds");
//! - anything else (for the LLM, or people administration) that whisper ended as a sentence
//!   ("." "?" "!"), whose last word does not ask for more ("tell me about the", "my name is").

use botronka_bus::motion::{Grammar, MotionAction, MotionPlan, parse_motion};

use crate::fast::{Rule, answer, words};

/// Words a sentence does not end on: articles, prepositions, conjunctions, auxiliaries,
/// possessives and fillers.
const CONTINUING: &[&str] = &[
    "a", "an", "the", "and", "or", "but", "so", "because", "if", "then", "than", "that", "which", "who", "to", "for",
    "of", "about", "at", "by", "with", "in", "on", "from", "into", "onto", "like", "is", "are", "was", "were", "be",
    "am", "my", "your", "his", "her", "their", "our", "its", "um", "uh", "er", "erm", "hmm", "can", "could", "would",
    "will", "should", "i", "what", "how", "why", "where", "when",
];

/// `text` (a transcript of the words so far) is a whole request.
pub fn is_complete(text: &str, grammar: &Grammar) -> bool {
    let said = words(text);
    let Some(last) = said.last() else { return false };
    if let Some(plan) = parse_motion(text, grammar) {
        return motion_is_whole(plan);
    }
    if let Some(fast) = answer(text, grammar, crate::ClockTime { hour: 0, minute: 0 }) {
        return !matches!(fast.rule, Rule::Motion(_));
    }
    let trimmed = text.trim_end();
    let ends_a_sentence = trimmed.ends_with(['.', '?', '!']) && !trimmed.ends_with("..");
    ends_a_sentence && !CONTINUING.contains(&last.as_str())
}

/// The judgement `audio_io` asks at the first pause, reading with the robot's `grammar`.
pub fn judge_with(grammar: Grammar) -> impl Fn(&str) -> bool + Send + Sync {
    move |text| is_complete(text, &grammar)
}

fn motion_is_whole(plan: MotionPlan) -> bool {
    match plan.action {
        MotionAction::Stop | MotionAction::SteerLeft | MotionAction::SteerRight | MotionAction::SteerCenter => true,
        MotionAction::Follow => plan.follow_target_cm.is_some(),
        MotionAction::Forward | MotionAction::Backward | MotionAction::Left | MotionAction::Right => {
            plan.duration_s.is_some()
        }
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn whole(text: &str) -> bool {
        is_complete(text, &Grammar::default())
    }

    #[test]
    fn stops_questions_and_whole_commands_are_complete() {
        for text in [
            "Stop.",
            "stop",
            "Wait!",
            "Hold on.",
            "What time is it?",
            "Hello, Botronka.",
            "Who are you?",
            "Thank you.",
            "Move forward for 3 seconds.",
            "Turn left for two seconds.",
            "Follow me at one metre.",
            "Steer left.",
            "Beep.",
        ] {
            assert!(whole(text), "{text:?} is whole");
        }
    }

    #[test]
    fn motion_that_can_take_more_is_not_complete() {
        for text in ["Move forward.", "Turn left.", "Follow me.", "Go back.", "Move forward for"] {
            assert!(!whole(text), "{text:?} may go on");
        }
    }

    #[test]
    fn a_sentence_is_complete_unless_it_ends_asking_for_more() {
        assert!(whole("Tell me something about the moon."));
        assert!(whole("Make Anna a friend."));
        assert!(whole("Yes."));
        assert!(whole("My name is Eve."));
        for text in [
            "Tell me something about the.",
            "My name is.",
            "Make Anna a",
            "I want to...",
            "Tell me something about the moon",
            "What is the weather like and",
            "",
            "   ",
        ] {
            assert!(!whole(text), "{text:?} is not whole");
        }
    }

    proptest! {
        #[test]
        fn any_text_is_judged_without_panicking(text in "\\PC{0,120}") {
            let _ = whole(&text);
        }

        #[test]
        fn a_stop_anywhere_is_always_complete(before in "[a-z ]{0,30}", after in "[a-z ]{0,30}") {
            let text = format!("{before} stop {after}");
            prop_assert!(whole(&text));
        }
    }
}
