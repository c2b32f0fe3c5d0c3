//! Judging a decision: the robot's only actions are motion plans, beeps and speech.
//!
//! A decision's command is already typed ([`Command`]): the fast path or the LLM reply parsed it
//! once. Motion goes through the policy gate with the identity the state store holds; the decision's
//! `requires_trust` can only raise the bar. System requests and unknown actions are refused aloud, and
//! nothing is ever run as a shell command or file operation.

use botronka_bus::motion::MotionPlan;
use botronka_bus::policy::{AuthorizedMotion, MotionPolicy, Requester, authorize};
use botronka_bus::{Command, Decision, TurnId};

/// What the decision may do.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Nothing but speech.
    Speak,
    /// One short beep, besides the speech.
    Beep,
    /// Motion the policy gate authorised, for actuation.
    Move(AuthorizedMotion),
}

/// The gate's answer.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    /// What the robot may do; `None` when the command was refused.
    pub action: Option<Action>,
    /// Why the command was refused; spoken as "I cannot do that right now: `<reason>`."
    pub refusal: Option<String>,
    /// The plan that was asked for, allowed or not.
    pub plan: Option<MotionPlan>,
}

impl Verdict {
    /// Whether the gate allowed the decision (it gave no refusal).
    pub fn allowed(&self) -> bool {
        self.refusal.is_none()
    }

    /// What the robot says: the decision's words, or the refusal.
    pub fn speech(&self, decision: &Decision) -> String {
        match &self.refusal {
            Some(reason) => format!("I cannot do that right now: {reason}."),
            None => decision.speak.clone(),
        }
    }

    /// The authorised motion, when the action is one.
    pub fn motion(&self) -> Option<&AuthorizedMotion> {
        match &self.action {
            Some(Action::Move(motion)) => Some(motion),
            _ => None,
        }
    }
}

/// Judges `decision` for `requester`.
pub fn judge(decision: &Decision, requester: &Requester, policy: MotionPolicy, turn: Option<TurnId>) -> Verdict {
    let refuse = |reason: &str, plan| Verdict { action: None, refusal: Some(reason.to_owned()), plan };
    match decision.command {
        None => Verdict { action: Some(Action::Speak), refusal: None, plan: None },
        Some(Command::Beep) => Verdict { action: Some(Action::Beep), refusal: None, plan: None },
        Some(Command::Move(plan)) => match authorize(plan, decision.requires_trust, requester, policy, turn) {
            Ok(motion) => Verdict { action: Some(Action::Move(motion)), refusal: None, plan: Some(plan) },
            Err(refusal) => refuse(&refusal.reason, Some(plan)),
        },
        Some(Command::System) => refuse("I do not run system commands", None),
        Some(Command::Unsupported) => refuse("that is not something I can do", None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::motion::{Grammar, MotionAction};
    use botronka_bus::{DecisionKind, Trust};

    fn command(text: &str, requires_trust: Trust) -> Decision {
        Decision {
            kind: DecisionKind::Command,
            speak: "On it.".into(),
            command: Some(Command::parse(text, &Grammar::default())),
            requires_trust,
        }
    }

    fn judge_as(decision: &Decision, trust: Trust) -> Verdict {
        let requester = Requester::alone(None, trust);
        judge(decision, &requester, MotionPolicy::default(), None)
    }

    #[test]
    fn motion_is_allowed_for_a_friend_and_refused_below() {
        let forward = command("move forward", Trust::Unknown);
        let verdict = judge_as(&forward, Trust::Friend);
        assert_eq!(verdict.motion().map(|m| m.plan().action), Some(MotionAction::Forward));
        let refused = judge_as(&forward, Trust::Guest);
        assert!(!refused.allowed() && refused.motion().is_none());
        assert_eq!(
            refused.speech(&forward),
            "I cannot do that right now: only a friend or the owner may ask me to move forward, and you are a guest."
        );
    }

    #[test]
    fn the_llms_requires_trust_only_raises_the_bar() {
        assert!(!judge_as(&command("turn left", Trust::Owner), Trust::Friend).allowed());
        assert!(judge_as(&command("turn left", Trust::Unknown), Trust::Friend).allowed());
        assert!(!judge_as(&command("turn left", Trust::Unknown), Trust::Unknown).allowed());
    }

    #[test]
    fn system_commands_and_unknown_actions_are_refused_aloud() {
        let shutdown = judge_as(&command("shutdown now", Trust::Unknown), Trust::Owner);
        assert_eq!(shutdown.refusal.as_deref(), Some("I do not run system commands"));
        let rm = judge_as(&command("rm -rf /", Trust::Unknown), Trust::Owner);
        assert_eq!(rm.refusal.as_deref(), Some("I do not run system commands"));
        let dance = judge_as(&command("dance", Trust::Unknown), Trust::Owner);
        assert_eq!(dance.refusal.as_deref(), Some("that is not something I can do"));
        // Chat is never judged by its letters: "perform" and "warm" contain "rm".
        assert!(judge_as(&Decision::chat("I will perform a warm welcome."), Trust::Unknown).allowed());
    }

    #[test]
    fn stop_and_beep_are_allowed_for_anyone() {
        assert!(judge_as(&command("stop", Trust::Owner), Trust::Unknown).allowed());
        assert_eq!(judge_as(&command("beep twice", Trust::Unknown), Trust::Unknown).action, Some(Action::Beep));
    }

    #[test]
    fn the_plan_allowed_is_the_plan_decided() {
        let decision = command("move forward for 0.5 seconds", Trust::Unknown);
        let verdict = judge_as(&decision, Trust::Owner);
        assert_eq!(verdict.motion().map(|m| *m.plan()), decision.command.and_then(|c| c.plan().copied()));
        assert_eq!(verdict.motion().and_then(|m| m.plan().duration_s), Some(0.5));
    }
}
