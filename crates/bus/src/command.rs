//! What a decision asks the robot to do, typed: a motion plan, a beep, or a request it refuses.
//!
//! A [`Command`] is parsed once, where the request enters the robot: the fast path parses the
//! utterance itself, and the LLM's `command` text is parsed by [`Command::parse`] as soon as its
//! reply is read. From then on the command travels as this value; nothing turns it back into text
//! and parses it again, so a stated quantity ("0.5 seconds") reaches the wheels unchanged.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::motion::{Grammar, MotionPlan, parse_motion};

/// A decided command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Command {
    /// Drive, turn, steer, follow or stop, as the motion grammar parsed it.
    Move(MotionPlan),
    /// One chirp of the buzzer.
    Beep,
    /// Something the robot never does from speech (shut down, delete, run a program): refused aloud.
    System,
    /// An action the robot does not have: refused aloud.
    Unsupported,
}

/// First words of a beep request.
const BEEP_WORDS: &[&str] = &["beep", "buzz", "chirp"];

/// Words that ask for something the robot never does.
const SYSTEM_WORDS: &[&str] =
    &["shutdown", "shut", "reboot", "restart", "format", "delete", "rm", "poweroff", "sudo", "kill", "wipe"];

impl Command {
    /// Parses a command phrase (the LLM's `command` field): a beep when it starts with a beep word, a
    /// motion plan when the motion grammar reads one, else a refusal of the right kind.
    pub fn parse(text: &str, grammar: &Grammar) -> Command {
        let words: Vec<String> = text
            .to_lowercase()
            .split(|c: char| !c.is_alphanumeric())
            .filter(|word| !word.is_empty())
            .map(str::to_owned)
            .collect();
        if words.first().is_some_and(|word| BEEP_WORDS.contains(&word.as_str())) {
            return Command::Beep;
        }
        if let Some(plan) = parse_motion(text, grammar) {
            return Command::Move(plan);
        }
        if words.iter().any(|word| SYSTEM_WORDS.contains(&word.as_str())) {
            return Command::System;
        }
        Command::Unsupported
    }

    /// The motion plan, if this is motion.
    pub fn plan(&self) -> Option<&MotionPlan> {
        match self {
            Command::Move(plan) => Some(plan),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::MotionAction;

    fn parse(text: &str) -> Command {
        Command::parse(text, &Grammar::default())
    }

    #[test]
    fn commands_become_plans_beeps_or_refusals() {
        assert_eq!(parse("beep twice"), Command::Beep);
        assert_eq!(parse("move forward for 0.5 seconds").plan().and_then(|plan| plan.duration_s), Some(0.5));
        assert_eq!(parse("stop").plan().map(|plan| plan.action), Some(MotionAction::Stop));
        assert_eq!(parse("shutdown now"), Command::System);
        assert_eq!(parse("rm -rf /"), Command::System);
        assert_eq!(parse("dance"), Command::Unsupported);
        assert_eq!(parse(""), Command::Unsupported);
    }

    #[test]
    fn a_command_reads_back_from_its_json() {
        for command in [parse("turn left for 1.5 seconds"), Command::Beep, Command::System, Command::Unsupported] {
            let json = serde_json::to_string(&command).expect("serialise");
            assert_eq!(serde_json::from_str::<Command>(&json).expect("deserialise"), command, "{json}");
        }
        let json = serde_json::to_value(parse("move forward 0.5 m")).expect("serialise");
        assert_eq!(json["kind"], "move");
        assert_eq!(json["action"], "forward");
        assert_eq!(json["duration_s"], 2.0);
    }
}
