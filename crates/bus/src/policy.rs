//! The policy gate: the only way to turn a motion plan into something the wheels obey.
//!
//! [`AuthorizedMotion`] has private fields and no public constructor; [`authorize`] is the only code
//! that makes one. It has no `Deserialize`, so nothing recorded, replayed or injected can become one,
//! and it never travels on the broadcast bus: cognition hands it to actuation over a private channel.
//!
//! The gate decides on the parsed action and the identity the state store holds, never on text.
//! Motion needs trust ≥ `min_motion_trust` (FRIEND by default); a decision's `requires_trust` can
//! only raise the bar; stopping is always allowed.

use tokio::time::Instant;

use crate::envelope::TurnId;
use crate::motion::{MotionAction, MotionPlan};
use crate::trust::Trust;

/// A motion plan the policy gate allowed, for the person it allowed it for.
#[derive(Clone, Debug, PartialEq)]
pub struct AuthorizedMotion {
    plan: MotionPlan,
    issued_at: Instant,
    person: Option<String>,
    trust: Trust,
    turn: Option<TurnId>,
}

impl AuthorizedMotion {
    /// The plan as the gate allowed it, unchanged.
    pub fn plan(&self) -> &MotionPlan {
        &self.plan
    }

    /// When the gate allowed it; actuation drops plans that arrive too late.
    pub fn issued_at(&self) -> Instant {
        self.issued_at
    }

    /// The requester's stable name when the gate allowed it; `None` for someone unknown or unnamed.
    pub fn person(&self) -> Option<&str> {
        self.person.as_deref()
    }

    /// The requester's trust the gate judged; at least the bar for anything but a stop.
    pub fn trust(&self) -> Trust {
        self.trust
    }

    /// The conversation turn the plan answers; actuation publishes what it does with the plan in it.
    pub fn turn(&self) -> Option<TurnId> {
        self.turn
    }
}

/// Who is asking, as the state store knows them (never as the utterance or the LLM claims).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Requester {
    /// The primary face's stable name (or the typist's); `None` while unknown or not yet stable.
    pub person: Option<String>,
    /// The lowest trust among the faces in view while they spoke.
    pub trust: Trust,
    /// Others were in view beside the primary face, so `trust` may be one of theirs.
    pub company: bool,
}

impl Requester {
    /// Someone alone in view (or typing: `chat`, the simulator's console).
    pub fn alone(person: Option<String>, trust: Trust) -> Requester {
        Requester { person, trust, company: false }
    }
}

/// The gate's settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MotionPolicy {
    /// The lowest trust that may move the robot (`[cognition.agent] min_motion_trust`); stop needs none.
    pub min_motion_trust: Trust,
}

impl Default for MotionPolicy {
    fn default() -> MotionPolicy {
        MotionPolicy { min_motion_trust: Trust::Friend }
    }
}

/// Why the gate refused; `reason` is spoken after "I cannot do that right now: ".
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{reason}")]
pub struct Refusal {
    /// Who may ask for the action and why the requester is not one ("only the owner may ask me to …, and …").
    pub reason: String,
}

/// Allows `plan` for `requester`, or says why not; `requires_trust` can only raise the policy's bar.
pub fn authorize(
    plan: MotionPlan,
    requires_trust: Trust,
    requester: &Requester,
    policy: MotionPolicy,
    turn: Option<TurnId>,
) -> Result<AuthorizedMotion, Refusal> {
    if plan.action != MotionAction::Stop {
        let needed = requires_trust.max(policy.min_motion_trust);
        if requester.trust < needed {
            let allowed = if needed == Trust::Owner { "only the owner" } else { "only a friend or the owner" };
            let who = match (requester.trust, requester.company) {
                (Trust::Unknown, false) => "I do not know you",
                (Trust::Guest, false) => "you are a guest",
                (Trust::Friend, false) => "you are a friend",
                (Trust::Owner, _) => "you are the owner",
                (Trust::Unknown, true) => "I do not know everyone here",
                (Trust::Guest, true) => "a guest is here",
                (Trust::Friend, true) => "a friend is here",
            };
            return Err(Refusal {
                reason: format!("{allowed} may ask me to {}, and {who}", plan.action.verb_phrase()),
            });
        }
    }
    Ok(AuthorizedMotion {
        plan,
        issued_at: Instant::now(),
        person: requester.person.clone(),
        trust: requester.trust,
        turn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Grammar, parse_motion};

    fn requester(trust: Trust) -> Requester {
        Requester::alone((trust > Trust::Unknown).then(|| "anna".to_owned()), trust)
    }

    fn forward() -> MotionPlan {
        parse_motion("move forward", &Grammar::default()).expect("motion")
    }

    #[test]
    fn motion_needs_a_friend() {
        for trust in Trust::ALL {
            let verdict = authorize(forward(), Trust::Unknown, &requester(trust), MotionPolicy::default(), None);
            assert_eq!(verdict.is_ok(), trust >= Trust::Friend, "{trust}");
        }
    }

    #[test]
    fn stop_is_always_allowed() {
        for trust in Trust::ALL {
            assert!(
                authorize(MotionPlan::stop(), Trust::Owner, &requester(trust), MotionPolicy::default(), None).is_ok()
            );
        }
    }

    #[test]
    fn requires_trust_only_raises_the_bar() {
        let friend = requester(Trust::Friend);
        assert!(authorize(forward(), Trust::Unknown, &friend, MotionPolicy::default(), None).is_ok());
        let refusal =
            authorize(forward(), Trust::Owner, &friend, MotionPolicy::default(), None).expect_err("owner only");
        assert_eq!(refusal.reason, "only the owner may ask me to move forward, and you are a friend");
        let stranger = Requester::alone(None, Trust::Unknown);
        let refusal = authorize(forward(), Trust::Unknown, &stranger, MotionPolicy::default(), None).expect_err("no");
        assert_eq!(refusal.reason, "only a friend or the owner may ask me to move forward, and I do not know you");
    }
}
