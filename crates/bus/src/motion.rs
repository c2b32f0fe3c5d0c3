//! The motion grammar: an utterance (or an LLM command) becomes a [`MotionPlan`], or is not motion.
//!
//! An utterance is a motion request only when, after leading politeness and address words
//! ("please", "hey", "can you", "could you", "now", …, and the robot's names), it
//! - begins with a motion verb (move, go, drive, turn, rotate, spin, steer, pan, head, reverse,
//!   back up, come back, follow) or a way of saying stop (stop, halt, freeze, cancel, stopping,
//!   wait, enough, that's enough, hold on, hold it, don't move, do not move), or
//! - is a bare direction phrase (forward, backward, back, left, right, straight ahead) with at most a
//!   duration or distance.
//!
//! "stop", "halt" or "freeze" anywhere is always a stop; "go ahead and `<something>`" is motion only if
//! the something is.
//! So "alright", "that's right", "I left my keys" and "copyright" are never motion: the wheels move
//! for a request, never for a word that happens to contain one.
//! Durations and distances accept digits and English number words ("two seconds", "half a second",
//! "one and a half metres"), because whisper writes small numbers as words. Stated durations are
//! capped at `max_drive_s`; distances become durations through `cm_per_s`.

use std::sync::Arc;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

named_enum! {
    /// What the robot is asked to do.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
    pub enum MotionAction {
        /// Drive forward for the requested time; the obstacle limit and the deadman still apply.
        Forward = "forward",
        /// Drive backward for the requested time (the range finder looks forward only).
        Backward = "backward",
        /// Turn left in place (steering to the left, wheels spinning).
        Left = "left",
        /// Turn right in place (steering to the right, wheels spinning).
        Right = "right",
        /// Keep the distance to the person in front.
        Follow = "follow",
        /// Stop the wheels now; allowed to anyone, whatever their trust.
        Stop = "stop",
        /// Steering only, the wheels stay still.
        SteerLeft = "steer_left",
        /// Steer to the right; the wheels stay still.
        SteerRight = "steer_right",
        /// Steering back to straight ahead; the wheels stay still.
        SteerCenter = "steer_center",
    }
}

impl MotionAction {
    /// The action as a person asks for it, for spoken answers: "I can't move forward: …".
    pub fn verb_phrase(self) -> &'static str {
        match self {
            MotionAction::Forward => "move forward",
            MotionAction::Backward => "move backward",
            MotionAction::Left => "turn left",
            MotionAction::Right => "turn right",
            MotionAction::Follow => "follow",
            MotionAction::Stop => "stop",
            MotionAction::SteerLeft | MotionAction::SteerRight | MotionAction::SteerCenter => "steer",
        }
    }

    /// The wheels turn for this action (steering-only and stop actions do not drive).
    pub fn drives(self) -> bool {
        matches!(self, MotionAction::Forward | MotionAction::Backward | MotionAction::Left | MotionAction::Right)
    }
}

/// A parsed motion request.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MotionPlan {
    /// What the robot is asked to do; decides which of the other fields apply.
    pub action: MotionAction,
    /// The stated duration (or distance as time), after the cap; `None`: the action's default applies.
    pub duration_s: Option<f64>,
    /// Follow: the distance to keep; `None`: the distance when following starts.
    pub follow_target_cm: Option<f64>,
}

impl MotionPlan {
    /// A plain stop: no duration, no follow distance.
    pub fn stop() -> MotionPlan {
        MotionPlan { action: MotionAction::Stop, duration_s: None, follow_target_cm: None }
    }
}

/// The names the robot answers to when nothing else is configured (`[audio.wake] names`).
pub const DEFAULT_NAMES: [&str; 2] = ["botronka", "biedronka"];

/// What the grammar reads with: its limits (from `[actuation.motion]`) and the robot's names
/// (`[audio.wake] names`), which may address a request ("Botronka, stop").
#[derive(Clone, Debug, PartialEq)]
pub struct Grammar {
    /// No stated duration is longer.
    pub max_drive_s: f64,
    /// Driving speed, to turn distances into durations.
    pub cm_per_s: f64,
    /// Lower case; shared, so a clone per turn costs a count.
    names: Arc<[String]>,
}

impl Default for Grammar {
    fn default() -> Grammar {
        Grammar { max_drive_s: 5.0, cm_per_s: 25.0, names: Grammar::lower_case(&DEFAULT_NAMES) }
    }
}

impl Grammar {
    /// The same grammar answering to `names` (compared in lower case) instead.
    pub fn with_names<S: AsRef<str>>(self, names: &[S]) -> Grammar {
        Grammar { names: Grammar::lower_case(names), ..self }
    }

    /// `word` (lower case) is one of the robot's names.
    pub fn is_name(&self, word: &str) -> bool {
        self.names.iter().any(|name| name == word)
    }

    /// The name the robot calls itself: the first it answers to, capitalised ("Botronka").
    pub fn own_name(&self) -> String {
        let mut letters = self.names.first().map_or("", String::as_str).chars();
        letters.next().map_or_else(String::new, |first| first.to_uppercase().chain(letters).collect())
    }

    fn lower_case<S: AsRef<str>>(names: &[S]) -> Arc<[String]> {
        names.iter().map(|name| name.as_ref().trim().to_lowercase()).collect()
    }
}

/// Leading words that soften a request without changing it (the robot's names address it too).
const LEADING: &[&[&str]] = &[
    &["please"],
    &["hey"],
    &["hi"],
    &["ok"],
    &["okay"],
    &["can", "you"],
    &["could", "you"],
    &["would", "you"],
    &["will", "you"],
    &["now"],
    &["just"],
];

/// Words that make any utterance a stop, wherever they stand ("no, stop!", "forward stop").
pub const STOP_ANYWHERE: [&str; 3] = ["stop", "halt", "freeze"];

/// The longest utterance that may still be a motion command, in words.
pub const MAX_COMMAND_WORDS: usize = 48;

/// Parses `text` as a motion request.
pub fn parse_motion(text: &str, grammar: &Grammar) -> Option<MotionPlan> {
    let words = normalise(text);
    // Stopping is always safe.
    if words.iter().any(|word| STOP_ANYWHERE.contains(&word.as_str())) {
        return Some(MotionPlan::stop());
    }
    // A command is a sentence, not a speech: past this many words nothing is motion (a stop
    // still is, above), so a hostile text costs one pass over it.
    if words.len() > MAX_COMMAND_WORDS {
        return None;
    }
    // Leading words go one by one, and "go ahead and X" is motion only when X is: a loop, never a
    // recursion, so the work stays linear in the words however often they repeat.
    let mut rest: &[String] = &words;
    loop {
        let before = rest.len();
        for lead in LEADING {
            if starts_with(rest, lead) {
                rest = &rest[lead.len()..];
            }
        }
        if rest.first().is_some_and(|word| grammar.is_name(word)) {
            rest = &rest[1..];
        }
        if starts_with(rest, &["go", "ahead", "and"]) {
            rest = &rest[3..];
        }
        if rest.len() == before {
            break;
        }
    }
    let (verb, after) = split_verb(rest)?;
    let clause = first_clause(after);
    let quantity = find_quantity(clause);
    match verb {
        Verb::Stop => Some(MotionPlan::stop()),
        Verb::Follow => Some(MotionPlan {
            action: MotionAction::Follow,
            duration_s: None,
            follow_target_cm: quantity.and_then(Quantity::centimetres),
        }),
        Verb::Bare(action) => {
            // A bare direction allows nothing but a duration or distance after it.
            if !only_quantity(clause) || first_clause(after).len() != after.len() {
                return None;
            }
            Some(plan(action, quantity, grammar))
        }
        Verb::Drive => drive_direction(clause).map(|action| plan(action, quantity, grammar)),
        Verb::Turn => turn_direction(clause).map(|action| plan(action, quantity, grammar)),
        Verb::Steer => steer_direction(clause).map(|action| plan(action, None, grammar)),
        Verb::Head => steer_direction(clause)
            .or_else(|| drive_direction(clause).filter(|a| matches!(a, MotionAction::Forward | MotionAction::Backward)))
            .map(|action| plan(action, if action.drives() { quantity } else { None }, grammar)),
        Verb::Backward => {
            if clause.iter().any(|word| is_direction(word)) && !only_quantity(clause) {
                None
            } else {
                Some(plan(MotionAction::Backward, quantity, grammar))
            }
        }
    }
}

fn plan(action: MotionAction, quantity: Option<Quantity>, grammar: &Grammar) -> MotionPlan {
    let duration_s = match action {
        MotionAction::Stop | MotionAction::SteerLeft | MotionAction::SteerRight | MotionAction::SteerCenter => None,
        _ => {
            quantity.and_then(|quantity| quantity.seconds(grammar.cm_per_s)).map(|s| s.clamp(0.0, grammar.max_drive_s))
        }
    };
    MotionPlan { action, duration_s, follow_target_cm: None }
}

/// How an utterance starts.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Verb {
    Stop,
    Follow,
    /// move, go, drive: the direction comes next.
    Drive,
    /// turn, rotate, spin.
    Turn,
    /// steer, pan.
    Steer,
    /// head: steering with left/right/centre, driving with forward/back.
    Head,
    /// reverse, back up, come back.
    Backward,
    /// A bare direction phrase.
    Bare(MotionAction),
}

fn split_verb(words: &[String]) -> Option<(Verb, &[String])> {
    let first = words.first()?.as_str();
    let two = |second: &str| words.get(1).is_some_and(|word| word == second);
    let three = |second: &str, third: &str| two(second) && words.get(2).is_some_and(|word| word == third);
    let verb = match first {
        "stop" | "halt" | "freeze" | "cancel" | "stopping" | "wait" | "enough" => Verb::Stop,
        "hold" if two("on") || two("it") => Verb::Stop,
        "don't" | "dont" if two("move") => Verb::Stop,
        "do" if three("not", "move") => Verb::Stop,
        "that's" | "thats" if two("enough") => Verb::Stop,
        "follow" => Verb::Follow,
        "move" | "go" | "drive" => Verb::Drive,
        "turn" | "rotate" | "spin" => Verb::Turn,
        "steer" | "steering" | "pan" => Verb::Steer,
        "center" | "centre"
            if words[1..].iter().any(|word| matches!(word.as_str(), "head" | "steering" | "wheels")) =>
        {
            return Some((Verb::Steer, &words[..1]));
        }
        "head" => Verb::Head,
        "reverse" => Verb::Backward,
        "back" if two("up") => return Some((Verb::Backward, &words[2..])),
        "come" if two("back") => return Some((Verb::Backward, &words[2..])),
        "straight" if two("ahead") => return Some((Verb::Bare(MotionAction::Forward), &words[2..])),
        "forward" | "forwards" => Verb::Bare(MotionAction::Forward),
        "backward" | "backwards" | "back" => Verb::Bare(MotionAction::Backward),
        "left" => Verb::Bare(MotionAction::Left),
        "right" => Verb::Bare(MotionAction::Right),
        _ => return None,
    };
    Some((verb, &words[1..]))
}

/// Words up to the first "and" or "then" ("move forward and turn left" moves forward), except the
/// "and" of "and a half".
fn first_clause(words: &[String]) -> &[String] {
    let end = (0..words.len())
        .find(|&i| {
            let word = words[i].as_str();
            word == "then" || (word == "and" && !starts_with(&words[i + 1..], &["a", "half"]))
        })
        .unwrap_or(words.len());
    &words[..end]
}

fn is_direction(word: &str) -> bool {
    matches!(
        word,
        "forward" | "forwards" | "ahead" | "straight" | "front" | "backward" | "backwards" | "back" | "left" | "right"
    )
}

/// Filler words allowed between a verb and its direction ("go to the left", "move a bit forward").
fn is_filler(word: &str) -> bool {
    matches!(
        word,
        "to" | "the" | "a" | "bit" | "little" | "your" | "yourself" | "slowly" | "please" | "now" | "towards"
    )
}

/// The first direction word of a clause, skipping fillers; anything else before it means no direction.
fn first_direction(clause: &[String]) -> Option<&str> {
    clause.iter().map(String::as_str).find(|word| !is_filler(word)).filter(|word| is_direction(word))
}

fn drive_direction(clause: &[String]) -> Option<MotionAction> {
    match first_direction(clause)? {
        "forward" | "forwards" | "ahead" | "straight" | "front" => Some(MotionAction::Forward),
        "backward" | "backwards" | "back" => Some(MotionAction::Backward),
        "left" => Some(MotionAction::Left),
        "right" => Some(MotionAction::Right),
        _ => None,
    }
}

/// turn/rotate/spin: "turn left" drives; "turn the head left" steers.
fn turn_direction(clause: &[String]) -> Option<MotionAction> {
    let steering = clause.iter().any(|word| matches!(word.as_str(), "head" | "steering" | "stepper" | "wheels"));
    let direction = clause.iter().map(String::as_str).find(|word| matches!(*word, "left" | "right"))?;
    let filler_only = clause
        .iter()
        .map(String::as_str)
        .take_while(|word| *word != direction)
        .all(|word| is_filler(word) || matches!(word, "head" | "steering" | "stepper" | "wheels" | "your"));
    if !filler_only {
        return None;
    }
    Some(match (steering, direction) {
        (true, "left") => MotionAction::SteerLeft,
        (true, _) => MotionAction::SteerRight,
        (false, "left") => MotionAction::Left,
        (false, _) => MotionAction::Right,
    })
}

fn steer_direction(clause: &[String]) -> Option<MotionAction> {
    match clause.iter().map(String::as_str).find(|word| !is_filler(word))? {
        "left" => Some(MotionAction::SteerLeft),
        "right" => Some(MotionAction::SteerRight),
        "center" | "centre" | "straight" | "middle" => Some(MotionAction::SteerCenter),
        _ => None,
    }
}

/// A stated amount: a duration or a distance.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Quantity {
    Seconds(f64),
    Centimetres(f64),
}

impl Quantity {
    fn seconds(self, cm_per_s: f64) -> Option<f64> {
        match self {
            Quantity::Seconds(seconds) => Some(seconds),
            Quantity::Centimetres(cm) if cm_per_s > 0.0 => Some(cm / cm_per_s),
            Quantity::Centimetres(_) => None,
        }
    }

    fn centimetres(self) -> Option<f64> {
        match self {
            Quantity::Centimetres(cm) => Some(cm),
            Quantity::Seconds(_) => None,
        }
    }
}

/// The clause holds nothing but a duration or distance (with "for"/"about" and fillers).
fn only_quantity(clause: &[String]) -> bool {
    let mut index = 0;
    while index < clause.len() {
        if let Some((_, used)) = read_quantity(&clause[index..]) {
            index += used;
            continue;
        }
        let word = clause[index].as_str();
        if !(matches!(word, "for" | "about" | "around" | "roughly" | "another") || is_filler(word)) {
            return false;
        }
        index += 1;
    }
    true
}

/// The first duration or distance in a clause.
fn find_quantity(clause: &[String]) -> Option<Quantity> {
    (0..clause.len()).find_map(|start| read_quantity(&clause[start..]).map(|(quantity, _)| quantity))
}

/// Reads "<number> <unit>" at the start of `words`; returns the quantity and the words used.
fn read_quantity(words: &[String]) -> Option<(Quantity, usize)> {
    let (value, used) = read_number(words)?;
    let unit = words.get(used)?.as_str();
    let quantity = match unit {
        "s" | "sec" | "secs" | "second" | "seconds" => Quantity::Seconds(value),
        "min" | "mins" | "minute" | "minutes" => Quantity::Seconds(value * 60.0),
        "cm" | "centimeter" | "centimeters" | "centimetre" | "centimetres" => Quantity::Centimetres(value),
        "m" | "meter" | "meters" | "metre" | "metres" => Quantity::Centimetres(value * 100.0),
        "mm" | "millimeter" | "millimeters" | "millimetre" | "millimetres" => Quantity::Centimetres(value / 10.0),
        _ => return None,
    };
    let mut used = used + 1;
    // "one and a half metres" may also be said "one metre and a half".
    if starts_with(&words[used..], &["and", "a", "half"]) {
        let half = match quantity {
            Quantity::Seconds(_) => Quantity::Seconds(value + 0.5),
            Quantity::Centimetres(cm) => Quantity::Centimetres(cm + cm / value.max(f64::MIN_POSITIVE) * 0.5),
        };
        used += 3;
        return Some((half, used));
    }
    Some((quantity, used))
}

/// Reads a number in digits or words: "2", "1.5", "two", "twenty five", "a", "half a", "one and a half".
fn read_number(words: &[String]) -> Option<(f64, usize)> {
    let first = words.first()?.as_str();
    if let Ok(value) = first.parse::<f64>() {
        return value
            .is_finite()
            .then_some((value, 1))
            .filter(|(value, _)| *value >= 0.0)
            .map(|(v, used)| and_a_half(words, used).map_or((v, used), |(extra, more)| (v + extra, used + more)));
    }
    if starts_with(words, &["half", "a"]) || starts_with(words, &["half", "an"]) {
        return Some((0.5, 2));
    }
    if first == "half" {
        return Some((0.5, 1));
    }
    if starts_with(words, &["a", "couple", "of"]) {
        return Some((2.0, 3));
    }
    if first == "a" || first == "an" {
        return Some((1.0, 1));
    }
    let mut value = word_value(first)?;
    let mut used = 1;
    // "twenty five", "one hundred".
    if (20.0..100.0).contains(&value)
        && value % 10.0 == 0.0
        && let Some(unit) = words.get(used).and_then(|word| word_value(word)).filter(|unit| *unit < 10.0)
    {
        value += unit;
        used += 1;
    }
    if words.get(used).is_some_and(|word| word == "hundred") {
        value *= 100.0;
        used += 1;
    }
    if let Some((extra, more)) = and_a_half(words, used) {
        value += extra;
        used += more;
    }
    Some((value, used))
}

fn and_a_half(words: &[String], at: usize) -> Option<(f64, usize)> {
    let rest = words.get(at..)?;
    // Only when a unit follows, so "one and a half metres" is 1.5 but "one metre and a half" is read by the unit.
    (starts_with(rest, &["and", "a", "half"]) && rest.len() > 3).then_some((0.5, 3))
}

fn word_value(word: &str) -> Option<f64> {
    const WORDS: &[(&str, f64)] = &[
        ("zero", 0.0),
        ("one", 1.0),
        ("two", 2.0),
        ("three", 3.0),
        ("four", 4.0),
        ("five", 5.0),
        ("six", 6.0),
        ("seven", 7.0),
        ("eight", 8.0),
        ("nine", 9.0),
        ("ten", 10.0),
        ("eleven", 11.0),
        ("twelve", 12.0),
        ("thirteen", 13.0),
        ("fourteen", 14.0),
        ("fifteen", 15.0),
        ("sixteen", 16.0),
        ("seventeen", 17.0),
        ("eighteen", 18.0),
        ("nineteen", 19.0),
        ("twenty", 20.0),
        ("thirty", 30.0),
        ("forty", 40.0),
        ("fifty", 50.0),
        ("sixty", 60.0),
        ("seventy", 70.0),
        ("eighty", 80.0),
        ("ninety", 90.0),
        ("hundred", 100.0),
    ];
    WORDS.iter().find(|(name, _)| *name == word).map(|(_, value)| *value)
}

fn starts_with(words: &[String], prefix: &[&str]) -> bool {
    words.len() >= prefix.len() && words.iter().zip(prefix).all(|(word, wanted)| word == wanted)
}

/// Lower-case words, with numbers split from their units ("10cm" → "10 cm") and punctuation dropped
/// (a decimal point between digits is kept).
fn normalise(text: &str) -> Vec<String> {
    let mut spaced = String::with_capacity(text.len() + 8);
    let chars: Vec<char> = text.chars().collect();
    for (index, &c) in chars.iter().enumerate() {
        let previous = index.checked_sub(1).map(|i| chars[i]);
        let next = chars.get(index + 1).copied();
        if c.is_alphanumeric() || c == '\'' {
            let boundary = previous.is_some_and(|p| p.is_ascii_digit() != c.is_ascii_digit() && p.is_alphanumeric());
            if boundary {
                spaced.push(' ');
            }
            spaced.extend(c.to_lowercase());
        } else if c == '.' && previous.is_some_and(|p| p.is_ascii_digit()) && next.is_some_and(|n| n.is_ascii_digit()) {
            spaced.push('.');
        } else if c == '-' && previous.is_some_and(char::is_alphabetic) && next.is_some_and(char::is_alphabetic) {
            // "twenty-five" → "twenty five"
            spaced.push(' ');
        } else {
            spaced.push(' ');
        }
    }
    spaced.split_whitespace().map(|word| word.trim_matches('\'').to_owned()).filter(|w| !w.is_empty()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use MotionAction::*;

    /// (action, duration_s, follow_target_cm)
    type Parsed = (MotionAction, Option<f64>, Option<f64>);

    fn parse(text: &str) -> Option<Parsed> {
        parse_motion(text, &Grammar::default()).map(|plan| (plan.action, plan.duration_s, plan.follow_target_cm))
    }

    /// "go ahead and …" repeated thousands of times once recursed (33 s and 452 MB for 2000, a
    /// stack overflow on a 2 MiB thread): it is a loop now, and a text longer than any command
    /// is no motion at all (but a stop anywhere in it still stops).
    #[test]
    fn every_action_is_written_as_its_serde_name_and_parses_back() {
        crate::names::assert_names_round_trip(&MotionAction::ALL, |action| action.name(), MotionAction::from_name);
    }

    #[test]
    fn repeated_lead_phrases_are_read_in_linear_time_without_recursion() {
        let text = format!("{}move forward", "go ahead and ".repeat(10));
        assert_eq!(parse(&text), Some((Forward, None, None)));
        let text = format!("{}move forward", "go ahead and ".repeat(20_000));
        assert_eq!(parse(&text), None, "longer than any command");
        let text = format!("{}tell me a joke", "please go ahead and ".repeat(20_000));
        assert_eq!(parse(&text), None);
        let text = format!("{}stop", "go ahead and ".repeat(20_000));
        assert_eq!(parse(&text), Some((Stop, None, None)), "stopping is always safe");
    }

    #[test]
    fn every_way_of_saying_stop_stops_and_harmless_speech_around_the_words_does_not() {
        for stop in [
            "Wait!",
            "wait, wait",
            "Hold on.",
            "hold it",
            "Don't move!",
            "do not move",
            "Enough.",
            "okay, that's enough",
            "Stopping.",
            "please stop it",
            "Botronka, hold on a second",
            "no, freeze",
        ] {
            assert_eq!(parse(stop), Some((Stop, None, None)), "{stop:?}");
        }
        for harmless in [
            "I can't wait to see you",
            "I have had enough of the rain",
            "tell me when you have had enough",
            "I will hold the door",
            "they don't move much",
            "the waiter is here",
            "we do not know",
        ] {
            assert_eq!(parse(harmless), None, "{harmless:?}");
        }
    }

    /// The Python prototype's grammar examples, with this grammar's outcomes; a comment gives the
    /// rule where the prototype's outcome was wrong.
    #[test]
    fn the_originals_examples_with_corrected_outcomes() {
        let table: &[(&str, Option<Parsed>)] = &[
            ("", None),
            ("move forward for 1.5s", Some((Forward, Some(1.5), None))),
            ("forward 3secs", Some((Forward, Some(3.0), None))),
            ("go forward 2 seconds", Some((Forward, Some(2.0), None))),
            ("move forward for 2 minutes", Some((Forward, Some(5.0), None))),
            ("stop", Some((Stop, None, None))),
            ("halt", Some((Stop, None, None))),
            ("cancel", Some((Stop, None, None))),
            ("freeze", Some((Stop, None, None))),
            ("forward stop", Some((Stop, None, None))),
            ("stop beeping", Some((Stop, None, None))),
            ("stopwatch", None),
            ("follow me", Some((Follow, None, None))),
            ("follow me at 50 cm", Some((Follow, None, Some(50.0)))),
            ("follow me at 1 m", Some((Follow, None, Some(100.0)))),
            ("follow me for 3 seconds", Some((Follow, None, None))),
            ("steer left", Some((SteerLeft, None, None))),
            ("steering center", Some((SteerCenter, None, None))),
            ("center the head", Some((SteerCenter, None, None))),
            ("pan right", Some((SteerRight, None, None))),
            ("head left", Some((SteerLeft, None, None))),
            // Steering only: the head is the steering.
            ("turn the head left", Some((SteerLeft, None, None))),
            ("turn left", Some((Left, None, None))),
            ("turn right", Some((Right, None, None))),
            ("go left", Some((Left, None, None))),
            // The first instruction wins.
            ("move forward and turn left", Some((Forward, None, None))),
            ("back left", None),
            ("come back", Some((Backward, None, None))),
            ("in front", None),
            ("center", None),
            ("rotate", None),
            ("spin around", None),
            ("dance", None),
            ("drive for 3 minutes", None),
            // A distance becomes a duration at `cm_per_s`.
            ("move forward 10cm", Some((Forward, Some(0.4), None))),
            // A stated duration is capped at `max_drive_s`.
            ("forward 100 seconds", Some((Forward, Some(5.0), None))),
            ("forward 0 s", Some((Forward, Some(0.0), None))),
        ];
        for (text, expected) in table {
            assert_eq!(parse(text), *expected, "{text:?}");
        }
    }

    /// Motion words inside other words or other speech: none of these is motion, so no chat slips
    /// a drive past the trust gate.
    #[test]
    fn words_inside_other_speech_are_not_motion() {
        for text in [
            "alright",
            "alright then",
            "that's right",
            "I left my keys",
            "copyright",
            "go ahead and tell me a joke",
            "roll forward",
            "Hello, Botronka.",
            "what is the right answer",
            "I want to go home",
            "the back door is open",
            "turn off the lights",
        ] {
            assert_eq!(parse(text), None, "{text:?}");
        }
    }

    #[test]
    fn politeness_address_and_number_words() {
        let table: &[(&str, Parsed)] = &[
            ("please move forward", (Forward, None, None)),
            ("Botronka, can you turn left for two seconds?", (Left, Some(2.0), None)),
            ("hey botronka could you please go back", (Backward, None, None)),
            ("straight ahead", (Forward, None, None)),
            ("left", (Left, None, None)),
            ("right for a second", (Right, Some(1.0), None)),
            ("backward", (Backward, None, None)),
            ("back", (Backward, None, None)),
            ("reverse", (Backward, None, None)),
            ("back up half a metre", (Backward, Some(2.0), None)),
            ("forward half a second", (Forward, Some(0.5), None)),
            ("move forward for two and a half seconds", (Forward, Some(2.5), None)),
            ("drive forward one and a half metres", (Forward, Some(5.0), None)),
            ("go forward twenty five centimetres", (Forward, Some(1.0), None)),
            ("move forward a couple of seconds", (Forward, Some(2.0), None)),
            ("go ahead", (Forward, None, None)),
            ("go ahead and move forward", (Forward, None, None)),
            ("Move forward for two seconds.", (Forward, Some(2.0), None)),
            ("No, stop!", (Stop, None, None)),
            ("move to the left", (Left, None, None)),
        ];
        for (text, expected) in table {
            assert_eq!(parse(text), Some(*expected), "{text:?}");
        }
    }

    #[test]
    fn distances_use_the_calibrated_speed() {
        let limits = Grammar { cm_per_s: 40.0, ..Grammar::default() };
        let plan = parse_motion("forward 1 m", &limits).expect("motion");
        assert_eq!(plan.duration_s, Some(2.5));
    }

    #[test]
    fn a_request_may_be_addressed_by_the_names_the_robot_answers_to() {
        let rex = Grammar::default().with_names(&["Rex"]);
        let action = |text: &str, grammar: &Grammar| parse_motion(text, grammar).map(|plan| plan.action);
        assert_eq!(action("Rex, move forward.", &rex), Some(MotionAction::Forward));
        assert_eq!(action("hey rex turn left", &rex), Some(MotionAction::Left));
        assert_eq!(action("Botronka, move forward.", &Grammar::default()), Some(MotionAction::Forward));
        assert_eq!(action("Biedronka, move forward.", &Grammar::default()), Some(MotionAction::Forward));
        // A name the robot does not answer to is not an address: the request is not motion.
        assert_eq!(action("Botronka, move forward.", &rex), None);
        // A stop is a stop whoever is named.
        assert_eq!(action("Botronka, stop!", &rex), Some(MotionAction::Stop));
        assert_eq!((rex.own_name(), Grammar::default().own_name()), ("Rex".into(), "Botronka".into()));
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    const WORDS: &[&str] = &[
        "please",
        "botronka",
        "move",
        "go",
        "turn",
        "left",
        "right",
        "forward",
        "back",
        "up",
        "come",
        "follow",
        "stop",
        "and",
        "then",
        "for",
        "two",
        "half",
        "a",
        "one",
        "seconds",
        "s",
        "cm",
        "m",
        "minutes",
        "ahead",
        "head",
        "steer",
        "center",
        "1.5",
        "100",
        "-3",
        "1e309",
        "and a half",
        "alright",
        "keys",
        "",
    ];

    proptest! {
        #[test]
        fn never_panics_on_any_text(text in "\\PC{0,40}") {
            let _ = parse_motion(&text, &Grammar::default());
        }

        #[test]
        fn durations_stay_within_the_cap(words in proptest::collection::vec(proptest::sample::select(WORDS), 0..10),
                                         max in 0.1f64..30.0) {
            let limits = Grammar { max_drive_s: max, ..Grammar::default() };
            if let Some(plan) = parse_motion(&words.join(" "), &limits) {
                if let Some(duration) = plan.duration_s {
                    prop_assert!((0.0..=max).contains(&duration), "{duration} for {words:?}");
                }
                if let Some(target) = plan.follow_target_cm {
                    prop_assert!(target.is_finite() && target >= 0.0);
                }
            }
        }

        #[test]
        fn stop_anywhere_is_a_stop(before in "[a-z ]{0,20}", after in "[a-z ]{0,20}") {
            let text = format!("{before} stop {after}");
            prop_assert_eq!(parse_motion(&text, &Grammar::default()).map(|p| p.action), Some(MotionAction::Stop));
        }
    }
}
