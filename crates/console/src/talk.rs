//! The Talk page's turn: a typed line published as the console's `TextTyped` in a turn of its
//! own, and what the agent and actuation made of it, read back from the bus.
//!
//! ```text
//!  typed ──▶ TextTyped (console, new turn) ──▶ agent: ReplyDecided, Say… ──▶ actuation: MotionAccepted/Refused
//!                                 the page waits for: a reply said, and for a motion, actuation's answer
//!                                 (at most the turn's deadline and the motion answer's timeout)
//! ```
//!
//! The typed words become nothing but words: the agent decides them as it decides speech, for the
//! person chosen, and the gate and the interlock judge their motion.

use std::time::Duration;

use botronka_bus::{Delivery, Event, Reply, Source, SpeechKind, Subscriber, TurnId};
use tokio::time::Instant;

/// The longest line the Talk page takes.
pub const MAX_TEXT: usize = 300;

/// What a typed turn became.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Told {
    /// The typed line as published, trimmed.
    pub utterance: String,
    /// The agent's first `ReplyDecided` in the turn; `None` until it decides (or if it never does).
    pub reply: Option<Reply>,
    /// The robot's replies in the turn, in order.
    pub said: Vec<String>,
    /// Actuation's answer to the turn's motion: "accepted", or "refused: …".
    pub actuation: Option<String>,
    /// Nothing was decided in time.
    pub timed_out: bool,
}

impl Told {
    /// How the reply was decided, in lower case ("fast", "llm", "fallback"); "—" without a reply.
    pub fn route(&self) -> String {
        self.reply.as_ref().map_or_else(|| "—".to_owned(), |reply| format!("{:?}", reply.route).to_lowercase())
    }

    /// The policy gate's verdict: "allowed", "refused: …" (with the reason), "no decision in time", or "—".
    pub fn policy(&self) -> String {
        match &self.reply {
            None if self.timed_out => "no decision in time".to_owned(),
            None => "—".to_owned(),
            Some(reply) if reply.allowed => "allowed".to_owned(),
            Some(reply) => format!("refused: {}", reply.refusal.as_deref().unwrap_or("no reason given")),
        }
    }

    /// The motion the gate allowed, with its duration or follow distance ("forward for 2 s"); "none" without.
    pub fn motion(&self) -> String {
        match self.reply.as_ref().and_then(Reply::allowed_motion) {
            None => "none".to_owned(),
            Some(plan) => match (plan.follow_target_cm, plan.duration_s) {
                (Some(cm), _) => format!("{} at {cm} cm", plan.action),
                (None, Some(s)) => format!("{} for {s} s", plan.action),
                (None, None) => plan.action.to_string(),
            },
        }
    }

    /// The reply as `botronka chat --json` prints it.
    pub fn json(&self) -> String {
        self.reply.as_ref().map_or_else(
            || "null".to_owned(),
            |reply| serde_json::to_string_pretty(&reply.verdict_json()).unwrap_or_default(),
        )
    }

    /// Whether the page has all it waits for.
    fn complete(&self) -> bool {
        let awaiting_actuation =
            self.reply.as_ref().and_then(Reply::allowed_motion).is_some() && self.actuation.is_none();
        !self.said.is_empty() && !awaiting_actuation
    }

    fn observe(&mut self, source: Source, event: &Event) {
        match event {
            Event::ReplyDecided(reply) if source == Source::Agent && self.reply.is_none() => {
                self.reply = Some(reply.clone());
            }
            Event::Say(speech) if source == Source::Agent && speech.kind == SpeechKind::Reply => {
                self.said.push(speech.text.clone());
            }
            Event::MotionAccepted { .. } if source == Source::Motion => self.actuation = Some("accepted".into()),
            Event::MotionRefused { reason, .. } if source == Source::Motion => {
                self.actuation = Some(format!("refused: {reason}"));
            }
            _ => {}
        }
    }
}

/// The text of a typed line, trimmed; why not, naming what was expected.
pub fn checked_text(text: &str) -> Result<&str, String> {
    let text = text.trim();
    if text.is_empty() {
        return Err("is empty: expected something to say".into());
    }
    if text.chars().count() > MAX_TEXT {
        return Err(format!("is {} characters long: expected at most {MAX_TEXT}", text.chars().count()));
    }
    if text.chars().any(char::is_control) {
        return Err("holds control characters: expected one line of text".into());
    }
    Ok(text)
}

/// Reads `events` (subscribed before the turn was published) until the turn is told or `within`
/// has passed.
pub async fn told(mut events: Subscriber, turn: TurnId, utterance: &str, within: Duration) -> Told {
    let mut told = Told { utterance: utterance.to_owned(), ..Told::default() };
    let until = Instant::now() + within;
    while !told.complete() {
        match tokio::time::timeout_at(until, events.recv()).await {
            Ok(Some(Delivery::Event(envelope))) if envelope.turn == Some(turn) => {
                told.observe(envelope.source, &envelope.event);
            }
            Ok(Some(_)) => {}
            Ok(None) | Err(_) => {
                told.timed_out = told.reply.is_none();
                break;
            }
        }
    }
    told
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_typed_line_is_one_line_of_at_most_three_hundred_characters() {
        assert_eq!(checked_text("  move forward \n"), Ok("move forward"));
        assert!(checked_text("   ").is_err_and(|why| why.contains("expected something to say")));
        assert!(checked_text(&"a".repeat(301)).is_err_and(|why| why.contains("at most 300")));
        assert!(checked_text("stop\u{7}now").is_err_and(|why| why.contains("one line")));
    }
}
