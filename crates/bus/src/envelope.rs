//! The envelope every event travels in.

use std::fmt;
use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::event::{Event, Identity, Source};
use crate::policy::Requester;

/// Version of the envelope and event JSON; recordings carry it on every line.
/// Version 2: a decision's command is typed (a motion plan, a beep or a refusal), its trust a name.
pub const SCHEMA_VERSION: u16 = 2;

/// Identifies one conversation turn, from end of speech to the reply; stale results are dropped by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(transparent)]
pub struct TurnId(pub u64);

impl fmt::Display for TurnId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "turn {}", self.0)
    }
}

/// One published event with its ordering and timing facts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Envelope {
    /// [`SCHEMA_VERSION`] of the writer.
    pub schema: u16,
    /// Publication order, from 1, without gaps.
    pub seq: u64,
    /// Monotonic (tokio) time since the bus started, in microseconds.
    pub mono_us: u64,
    /// Wall-clock time of publication, in milliseconds since the Unix epoch (for humans and logs only).
    pub wall_ms: u64,
    /// Who published it; facts such as `IdentityObserved` and `TextTyped` count only from their own source.
    pub source: Source,
    /// The conversation turn this event belongs to, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn: Option<TurnId>,
    /// The message itself: a fact that happened or a command to act on.
    pub event: Event,
}

impl Envelope {
    /// Monotonic time since the bus started.
    pub fn since_start(&self) -> Duration {
        Duration::from_micros(self.mono_us)
    }

    /// Who is in view, if this is the vision child's observation. Trust comes from faces the
    /// vision child recognised, never from a publisher that says so: an `IdentityObserved` from
    /// any other source (a console, a forged or replayed event) is no observation.
    pub fn observed_identity(&self) -> Option<&Identity> {
        match &self.event {
            Event::IdentityObserved(identity) if self.source == Source::Vision => Some(identity),
            _ => None,
        }
    }

    /// What was typed at the console, and who typed it, if this is the console's `TextTyped`. A
    /// person chosen at the console holds the console's login, which can already make anyone an
    /// OWNER; from any other source it is nobody's words.
    pub fn typed(&self) -> Option<(&str, Requester)> {
        match &self.event {
            Event::TextTyped { text, person, trust } if self.source == Source::Console => {
                Some((text, Requester::alone(person.clone(), *trust)))
            }
            _ => None,
        }
    }
}
