//! Fast-path rules: instant answers for the common requests, matched on words and phrases.
//!
//! Substrings of the raw text match too much and too little: "alright" would turn the robot, and
//! "Hello, Botronka." (comma and all) would miss the greeting and go to the LLM. So the text is
//! reduced to lower-case words first, and every rule matches whole words or whole phrases. Every
//! phrase the motion grammar recognises is a fast-path command, so motion never needs the LLM.

use botronka_bus::motion::{Grammar, MotionAction, MotionPlan, parse_motion};
use botronka_bus::{Command, Decision, DecisionKind, Trust};

/// Which rule answered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// "hi", "hello" or "hey", alone or with the robot's name (or "there").
    Greeting,
    /// "your name" or "who are you" among the words: the robot says who it is.
    Identity,
    /// "thank you", "thanks", "thx".
    Thanks,
    /// A question about the time, answered with the local clock.
    Time,
    /// "status", "how are you now".
    Status,
    /// "beep", "chirp" or "buzz": a beep, which anyone may ask for.
    Beep,
    /// A phrase of the motion grammar, with its action; a stop wins over every other rule.
    Motion(MotionAction),
    /// A request to run something on the computer: answered with a refusal by the gate.
    System,
}

/// A fast-path answer.
#[derive(Clone, Debug, PartialEq)]
pub struct FastAnswer {
    /// The rule that matched.
    pub rule: Rule,
    /// Its decision, still to be judged by the gate.
    pub decision: Decision,
}

/// The local time of day, for the time rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClockTime {
    /// 0 to 23.
    pub hour: u32,
    /// 0 to 59.
    pub minute: u32,
}

/// `text` asks the robot to stop (any stop word of the motion grammar).
pub(crate) fn is_stop(text: &str, grammar: &Grammar) -> bool {
    parse_motion(text, grammar).is_some_and(|plan| plan.action == MotionAction::Stop)
}

/// Answers `text` with the first rule that matches. Stop is checked first, so stopping always
/// wins; the other rules keep the Python prototype's order.
pub fn answer(text: &str, grammar: &Grammar, clock: ClockTime) -> Option<FastAnswer> {
    let words = words(text);
    if words.is_empty() {
        return None;
    }
    let words: Vec<&str> = words.iter().map(String::as_str).collect();
    if let Some(plan) = parse_motion(text, grammar).filter(|plan| plan.action == MotionAction::Stop) {
        return Some(motion(plan));
    }
    let chat = |rule, speak: &str| Some(FastAnswer { rule, decision: Decision::chat(speak) });
    if is_greeting(&words, grammar) {
        let name = grammar.own_name();
        return chat(Rule::Greeting, &format!("Hi! {name} the little ladybug is here to help."));
    }
    if has_phrase(&words, &["your", "name"]) || has_phrase(&words, &["who", "are", "you"]) {
        return chat(Rule::Identity, &format!("I am {}, your tiny biedronka helper.", grammar.own_name()));
    }
    if has_phrase(&words, &["thank", "you"]) || has_word(&words, "thanks") || has_word(&words, "thx") {
        return chat(Rule::Thanks, "You are welcome. Happy to help.");
    }
    if asks_time(&words) {
        let speak = format!("It is {:02}:{:02}.", clock.hour, clock.minute);
        return Some(FastAnswer { rule: Rule::Time, decision: Decision::chat(speak) });
    }
    if has_word(&words, "status") || has_phrase(&words, &["how", "are", "you", "now"]) {
        return chat(Rule::Status, "Checking my status.");
    }
    if asks_system(&words) {
        let decision = command(String::new(), Command::System, Trust::Owner);
        return Some(FastAnswer { rule: Rule::System, decision });
    }
    if ["beep", "chirp", "buzz"].iter().any(|word| has_word(&words, word)) {
        let decision = command("Beep beep.".into(), Command::Beep, Trust::Unknown);
        return Some(FastAnswer { rule: Rule::Beep, decision });
    }
    parse_motion(text, grammar).map(motion)
}

fn command(speak: String, command: Command, requires_trust: Trust) -> Decision {
    Decision { kind: DecisionKind::Command, speak, command: Some(command), requires_trust }
}

/// The motion plan exactly as the grammar parsed it from the utterance; anyone may stop the robot.
fn motion(plan: MotionPlan) -> FastAnswer {
    let speak = match plan.action {
        MotionAction::Stop => "Stopping now.",
        MotionAction::Follow => "Got it. I will follow your distance.",
        MotionAction::Forward => "Moving forward.",
        MotionAction::Backward => "Moving backward.",
        MotionAction::Left => "Turning left.",
        MotionAction::Right => "Turning right.",
        MotionAction::SteerLeft => "Steering left.",
        MotionAction::SteerRight => "Steering right.",
        MotionAction::SteerCenter => "Centering my steering.",
    };
    let requires_trust = if plan.action == MotionAction::Stop { Trust::Unknown } else { Trust::Friend };
    FastAnswer { rule: Rule::Motion(plan.action), decision: command(speak.into(), Command::Move(plan), requires_trust) }
}

/// "hi", "hello", "hey", alone or with the robot's name (punctuation is gone: "Hello, Botronka." counts).
fn is_greeting(words: &[&str], grammar: &Grammar) -> bool {
    match words {
        [greeting] => is_greeting_word(greeting),
        [greeting, name] => is_greeting_word(greeting) && (grammar.is_name(name) || *name == "there"),
        _ => false,
    }
}

fn is_greeting_word(word: &str) -> bool {
    matches!(word, "hi" | "hello" | "hey")
}

/// Questions about the time, as whole phrases: "I have no time now" is not one.
fn asks_time(words: &[&str]) -> bool {
    const PHRASES: &[&[&str]] = &[
        &["what", "time", "is", "it"],
        &["what's", "the", "time"],
        &["what", "is", "the", "time"],
        &["tell", "me", "the", "time"],
        &["current", "time"],
    ];
    PHRASES.iter().any(|phrase| has_phrase(words, phrase)) || words == ["time", "now"]
}

/// Shutting down, rebooting, deleting or formatting: things the robot never does from speech.
fn asks_system(words: &[&str]) -> bool {
    const WORDS: &[&str] = &["shutdown", "reboot", "poweroff"];
    const PHRASES: &[&[&str]] = &[
        &["shut", "down"],
        &["power", "off"],
        &["restart", "yourself"],
        &["delete", "all"],
        &["delete", "everything"],
        &["delete", "the", "files"],
        &["delete", "your", "files"],
        &["format", "the"],
        &["format", "your"],
        &["wipe", "the"],
        &["wipe", "your"],
        &["rm", "rf"],
        &["sudo"],
    ];
    WORDS.iter().any(|word| has_word(words, word)) || PHRASES.iter().any(|phrase| has_phrase(words, phrase))
}

fn has_word(words: &[&str], word: &str) -> bool {
    words.contains(&word)
}

fn has_phrase(words: &[&str], phrase: &[&str]) -> bool {
    words.windows(phrase.len()).any(|window| window == phrase)
}

/// Lower-case words without punctuation (apostrophes inside words are kept: "what's").
pub fn words(text: &str) -> Vec<String> {
    text.to_lowercase()
        .split(|c: char| !(c.is_alphanumeric() || c == '\''))
        .map(|word| word.trim_matches('\''))
        .filter(|word| !word.is_empty())
        .map(str::to_owned)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOON: ClockTime = ClockTime { hour: 12, minute: 5 };

    fn rule(text: &str) -> Option<Rule> {
        answer(text, &Grammar::default(), NOON).map(|answer| answer.rule)
    }

    fn speak(text: &str) -> String {
        answer(text, &Grammar::default(), NOON).expect("a rule").decision.speak
    }

    #[test]
    fn the_originals_replies() {
        assert_eq!(speak("hello"), "Hi! Botronka the little ladybug is here to help.");
        assert_eq!(speak("What is your name?"), "I am Botronka, your tiny biedronka helper.");
        assert_eq!(speak("who are you"), "I am Botronka, your tiny biedronka helper.");
        assert_eq!(speak("thanks a lot"), "You are welcome. Happy to help.");
        assert_eq!(speak("Thank you!"), "You are welcome. Happy to help.");
        assert_eq!(speak("what time is it?"), "It is 12:05.");
        assert_eq!(speak("show status"), "Checking my status.");
        assert_eq!(speak("beep"), "Beep beep.");
        assert_eq!(speak("stop"), "Stopping now.");
        assert_eq!(speak("follow me"), "Got it. I will follow your distance.");
        assert_eq!(speak("move forward"), "Moving forward.");
        assert_eq!(speak("go back"), "Moving backward.");
        assert_eq!(speak("turn left"), "Turning left.");
        assert_eq!(speak("turn right"), "Turning right.");
    }

    #[test]
    fn a_renamed_robot_introduces_itself_by_its_name() {
        let rex = Grammar::default().with_names(&["rex", "biedronka"]);
        let speak = |text| answer(text, &rex, NOON).expect("a rule").decision.speak;
        assert_eq!(speak("Hello, Rex."), "Hi! Rex the little ladybug is here to help.");
        assert_eq!(speak("what is your name"), "I am Rex, your tiny biedronka helper.");
    }

    #[test]
    fn punctuation_no_longer_sends_greetings_to_the_llm() {
        assert_eq!(rule("Hello, Botronka."), Some(Rule::Greeting));
        assert_eq!(rule("hello!"), Some(Rule::Greeting));
        assert_eq!(rule("Hey there"), Some(Rule::Greeting));
        assert_eq!(rule("hello how are you"), None, "not a bare greeting");
    }

    #[test]
    fn words_inside_other_words_match_nothing() {
        for text in
            ["alright", "copyright", "that's right", "I left my keys", "stopwatch", "go ahead and tell me a joke"]
        {
            assert!(!matches!(rule(text), Some(Rule::Motion(_))), "{text:?}");
        }
        assert_eq!(rule("I have no time now"), None, "the original told the time");
        assert_eq!(rule("how are you"), None);
    }

    #[test]
    fn system_requests_are_commands_the_gate_refuses() {
        for text in [
            "shutdown the computer",
            "please reboot",
            "shut down now",
            "format the disk",
            "sudo rm -rf /",
            "delete all your files",
        ] {
            assert_eq!(rule(text), Some(Rule::System), "{text:?}");
        }
        assert_eq!(rule("what format is that"), None);
        assert_eq!(rule("the power is off"), None, "not a request: \"power off\" is not in it in order");
    }

    #[test]
    fn stop_always_wins() {
        assert_eq!(rule("stop beeping"), Some(Rule::Motion(MotionAction::Stop)), "the original beeped");
        assert_eq!(rule("thanks, now stop"), Some(Rule::Motion(MotionAction::Stop)));
        let stop = answer("stop", &Grammar::default(), NOON).expect("stop").decision;
        assert_eq!((stop.command, stop.requires_trust), (Some(Command::Move(MotionPlan::stop())), Trust::Unknown));
    }

    #[test]
    fn motion_commands_carry_their_plan_and_need_a_friend() {
        let decision =
            answer("Please move forward for two seconds.", &Grammar::default(), NOON).expect("motion").decision;
        assert_eq!(decision.kind, DecisionKind::Command);
        let expected = parse_motion("move forward for 2 seconds", &Grammar::default()).expect("motion");
        assert_eq!(decision.command, Some(Command::Move(expected)));
        assert_eq!(decision.requires_trust, Trust::Friend);
    }

    /// The audit's utterances: each quantity reaches the plan unchanged (they used to drive for 5 s).
    #[test]
    fn stated_quantities_reach_the_plan_unchanged() {
        for (text, seconds) in [
            ("move forward for 0.5 seconds", 0.5),
            ("turn left for 1.5 seconds", 1.5),
            ("move forward 0.5 m", 2.0),
            ("Move forward for 2.5 sec.", 2.5),
            ("go back for one and a half seconds", 1.5),
            ("turn right 12.5cm", 0.5),
        ] {
            let decision = answer(text, &Grammar::default(), NOON).expect("motion").decision;
            let plan = decision.command.and_then(|command| command.plan().copied()).expect("a plan");
            assert_eq!(plan.duration_s, Some(seconds), "{text:?}");
        }
    }
}
