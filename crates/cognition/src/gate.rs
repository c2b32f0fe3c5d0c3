//! Judging a decision: the robot's only actions are motion plans, beeps and speech.
//!
//! A command is parsed into one of those, whoever proposed it (a fast-path rule or the LLM); anything
//! else is refused aloud, and nothing is ever run as a shell command or file operation. Motion goes
//! through the policy gate with the identity the state store holds; the decision's `requires_trust`
//! can only raise the bar.

use botronka_bus::motion::{GrammarLimits, MotionPlan, parse_motion};
use botronka_bus::policy::{AuthorizedMotion, MotionPolicy, Requester, authorize};
use botronka_bus::{Decision, Trust, TurnId};

use crate::fast::words;

/// What the decision may do.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Nothing but speech.
    Speak,
    Beep,
    Move(AuthorizedMotion),
}

/// The gate's answer.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub action: Option<Action>,
    /// Why the command was refused; spoken as "I cannot do that right now: `<reason>`."
    pub refusal: Option<String>,
    /// The plan that was asked for, allowed or not.
    pub plan: Option<MotionPlan>,
}

impl Verdict {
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

    pub fn motion(&self) -> Option<&AuthorizedMotion> {
        match &self.action {
            Some(Action::Move(motion)) => Some(motion),
            _ => None,
        }
    }
}

/// Words that ask for something the robot never does.
const SYSTEM_WORDS: &[&str] =
    &["shutdown", "shut", "reboot", "restart", "format", "delete", "rm", "poweroff", "sudo", "kill"];

/// Judges `decision` for `requester`.
pub fn judge(
    decision: &Decision,
    requester: &Requester,
    policy: MotionPolicy,
    limits: GrammarLimits,
    turn: Option<TurnId>,
) -> Verdict {
    let Some(command) = decision.command.as_deref().map(str::trim).filter(|command| !command.is_empty()) else {
        return Verdict { action: Some(Action::Speak), refusal: None, plan: None };
    };
    let refuse = |reason: &str, plan| Verdict { action: None, refusal: Some(reason.to_owned()), plan };
    let words = words(command);
    if words.first().is_some_and(|word| matches!(word.as_str(), "beep" | "buzz" | "chirp")) {
        return Verdict { action: Some(Action::Beep), refusal: None, plan: None };
    }
    if let Some(plan) = parse_motion(command, limits) {
        let asked = Trust::from_level(decision.requires_trust.min(3));
        return match authorize(plan, asked, requester, policy, turn) {
            Ok(motion) => Verdict { action: Some(Action::Move(motion)), refusal: None, plan: Some(plan) },
            Err(refusal) => refuse(&refusal.reason, Some(plan)),
        };
    }
    if words.iter().any(|word| SYSTEM_WORDS.contains(&word.as_str())) {
        return refuse("I do not run system commands", None);
    }
    refuse("that is not something I can do", None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::DecisionKind;
    use botronka_bus::motion::MotionAction;

    fn command(text: &str, requires_trust: u8) -> Decision {
        Decision { kind: DecisionKind::Command, speak: "On it.".into(), command: Some(text.into()), requires_trust }
    }

    fn judge_as(decision: &Decision, trust: Trust) -> Verdict {
        let requester = Requester { person: None, trust };
        judge(decision, &requester, MotionPolicy::default(), GrammarLimits::default(), None)
    }

    #[test]
    fn motion_is_allowed_for_a_friend_and_refused_below() {
        let forward = command("move forward", 0);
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
        assert!(!judge_as(&command("turn left", 3), Trust::Friend).allowed());
        assert!(judge_as(&command("turn left", 0), Trust::Friend).allowed());
        assert!(!judge_as(&command("turn left", 0), Trust::Unknown).allowed());
    }

    #[test]
    fn system_commands_and_unknown_actions_are_refused_aloud() {
        let shutdown = judge_as(&command("shutdown now", 0), Trust::Owner);
        assert_eq!(shutdown.refusal.as_deref(), Some("I do not run system commands"));
        let rm = judge_as(&command("rm -rf /", 0), Trust::Owner);
        assert_eq!(rm.refusal.as_deref(), Some("I do not run system commands"));
        let dance = judge_as(&command("dance", 0), Trust::Owner);
        assert_eq!(dance.refusal.as_deref(), Some("that is not something I can do"));
        // The original denied these because they contain "rm".
        let chat = Decision {
            kind: DecisionKind::Chat,
            speak: "I will perform a warm welcome.".into(),
            command: None,
            requires_trust: 0,
        };
        assert!(judge_as(&chat, Trust::Unknown).allowed());
    }

    #[test]
    fn stop_and_beep_are_allowed_for_anyone() {
        assert!(judge_as(&command("stop", 3), Trust::Unknown).allowed());
        assert_eq!(judge_as(&command("beep twice", 0), Trust::Unknown).action, Some(Action::Beep));
    }
}
