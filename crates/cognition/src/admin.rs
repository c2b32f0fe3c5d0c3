//! People administration by voice: who may register, promote, demote or forget whom.
//!
//! ```text
//!  "my name is Anna" (unknown face, owner seen within the approval window)
//!        └─▶ asks "Owner, shall I register Anna as a guest?" ─▶ Pending (approval_timeout_s)
//!  "yes" while Pending and the OWNER alone in view ─▶ Register{Anna, GUEST} on the people desk
//!  "yes" while Pending and anyone beside the OWNER ─▶ "Owner, please step in front of me alone…"
//!  "no" while Pending ─▶ dropped          Pending expired ─▶ "yes" is an ordinary utterance
//!  "register Anna as a friend" ─▶ OWNER only: alone, done; with anyone else in view (who may be
//!        the one speaking) asked back ─▶ Pending, and the "yes" needs the OWNER alone
//!  "make Anna a friend" / "demote Anna to guest" / "forget Anna" ─▶ the OWNER alone in view
//!  "forget me" ─▶ the recognised speaker alone in view
//! ```
//!
//! Everything is decided from the state store's identity, never from the utterance: saying "I am
//! the owner" changes nothing, and an existing name is never overwritten (perception refuses it).
//! Names are validated ([`PersonName`]) and confirmed back.

use std::time::Duration;

use botronka_bus::Trust;
use botronka_bus::motion::Grammar;
use botronka_bus::people::{BadName, PeopleChange, PeopleOutcome, PersonName};
use botronka_bus::policy::Requester;

/// An administration request recognised in an utterance.
#[derive(Clone, Debug, PartialEq)]
pub enum AdminIntent {
    /// "my name is Anna", "register me as Anna", "call me Anna": the speaker introduces themself.
    Introduce {
        /// The name they gave, or why it is no name (then said back as not understood).
        name: Result<PersonName, BadName>,
    },
    /// "register Anna" / "register Anna as a friend": the owner enrols the new face in view.
    Register {
        /// The name to enrol the face under, or why it is no name.
        name: Result<PersonName, BadName>,
        /// The level to register at: GUEST unless one is said.
        trust: Trust,
    },
    /// "promote Anna to friend", "make Anna an owner", "demote Anna to guest", "set Anna to friend".
    SetTrust {
        /// The registered person whose trust changes, or why it is no name.
        name: Result<PersonName, BadName>,
        /// Their new level.
        trust: Trust,
    },
    /// "forget me".
    ForgetMe,
    /// "forget Anna".
    Forget {
        /// The registered person to forget, or why it is no name.
        name: Result<PersonName, BadName>,
    },
    /// "yes", "sure", "I approve": approves the pending registration (with none, not administration).
    Yes,
    /// "no", "no thanks", "don't": drops the pending registration (with none, not administration).
    No,
}

/// Leading words that do not change the request (nor do the robot's names, at the start or the end).
const POLITE: &[&str] = &["please", "hey", "hi", "hello", "ok", "okay", "so", "now", "well"];

/// Recognises an administration request; `None` for anything else.
pub fn parse_admin(utterance: &str, grammar: &Grammar) -> Option<AdminIntent> {
    let cleaned: String = utterance
        .chars()
        .map(|c| if c.is_alphabetic() || c == '-' || c == '\'' || c == '’' { c } else { ' ' })
        .collect::<String>()
        .to_lowercase();
    let mut words: Vec<&str> = cleaned.split_whitespace().collect();
    while words.first().is_some_and(|word| POLITE.contains(word) || grammar.is_name(word)) {
        words.remove(0);
    }
    while words.last().is_some_and(|word| *word == "please" || grammar.is_name(word)) {
        words.pop();
    }
    let rest = |from: usize| words[from..].join(" ");
    let name = |text: &str| PersonName::parse(text);
    match words.as_slice() {
        ["yes" | "yeah" | "yep" | "sure" | "approved" | "approve"]
        | ["yes", "you" | "please" | "do", ..]
        | ["i", "approve"] => Some(AdminIntent::Yes),
        ["no" | "nope"] | ["no", "thanks" | "thank" | "don't" | "do" | "please", ..] | ["don't"] => {
            Some(AdminIntent::No)
        }
        ["forget", "me"] | ["forget", "about", "me"] => Some(AdminIntent::ForgetMe),
        ["forget", "it" | "that" | "this" | "about" | "everything", ..] => None,
        ["forget", ..] if words.len() > 1 => Some(AdminIntent::Forget { name: name(&rest(1)) }),
        ["my", "name", "is", ..] if words.len() > 3 => Some(AdminIntent::Introduce { name: name(&rest(3)) }),
        ["my", "name's", ..] | ["call", "me", ..] if words.len() > 2 => {
            Some(AdminIntent::Introduce { name: name(&rest(2)) })
        }
        ["register", "me", "as", ..] if words.len() > 3 => Some(AdminIntent::Introduce { name: name(&rest(3)) }),
        ["register" | "enroll" | "enrol", ..] if words.len() > 1 => {
            let (who, trust) = split_level(&words[1..], &["as"]).unwrap_or((rest(1), Some(Trust::Guest)));
            Some(AdminIntent::Register { name: name(&who), trust: trust? })
        }
        ["promote" | "demote" | "set", ..] => {
            let (who, trust) = split_level(&words[1..], &["to", "as"])?;
            Some(AdminIntent::SetTrust { name: name(&who), trust: trust? })
        }
        ["make", ..] => {
            let (who, trust) = split_level(&words[1..], &[])?;
            Some(AdminIntent::SetTrust { name: name(&who), trust: trust? })
        }
        _ => None,
    }
}

/// `anna to a friend` → ("anna", FRIEND): the level is the last word, after an optional joiner
/// (`to`, `as`) and article. `Some((_, None))` when the last word is no level a person can have.
fn split_level(words: &[&str], joiners: &[&str]) -> Option<(String, Option<Trust>)> {
    let (&level, before) = words.split_last()?;
    let trust = match level.trim_end_matches('s') {
        "guest" => Some(Trust::Guest),
        "friend" => Some(Trust::Friend),
        "owner" => Some(Trust::Owner),
        _ => return None,
    };
    let mut before = before;
    if let [head @ .., "a" | "an" | "my" | "your"] = before {
        before = head;
    }
    if let [head @ .., joiner] = before
        && joiners.contains(joiner)
    {
        before = head;
    } else if !joiners.is_empty() {
        return None;
    }
    if before.is_empty() {
        return None;
    }
    Some((before.join(" "), trust))
}

/// Who is in front of the robot, as the state store knows it.
#[derive(Clone, Debug, PartialEq)]
pub struct Present {
    /// The primary face's stable name.
    pub person: Option<String>,
    /// The lowest trust among the faces in view.
    pub trust: Trust,
    /// An OWNER is stably in view now.
    pub owner_in_view: bool,
    /// The OWNER is stably the primary face and the only face in view.
    pub owner_alone: bool,
    /// One face is in view: whoever speaks is the primary face.
    pub alone: bool,
    /// An OWNER is in view or was within `owner_approval_window_s`.
    pub owner_recently_seen: bool,
}

impl Present {
    /// `requester` alone, as when they type to the robot and say who they are.
    pub fn only(requester: &Requester) -> Present {
        let is_owner = requester.trust == Trust::Owner;
        Present {
            person: requester.person.clone(),
            trust: requester.trust,
            owner_in_view: is_owner,
            owner_alone: is_owner && !requester.company,
            alone: !requester.company,
            owner_recently_seen: is_owner,
        }
    }
}

/// Asked when the owner is in view with someone else, who might be the one speaking.
pub const STEP_IN_ALONE: &str = "Owner, please step in front of me alone and say it again.";

/// A registration waiting for the owner's "yes".
#[derive(Clone, Debug, PartialEq)]
pub struct Pending {
    /// The name the face will be registered under.
    pub name: PersonName,
    /// The level it will be registered at (GUEST for someone who introduced themself).
    pub trust: Trust,
    /// When the question was asked; the answer counts until `approval_timeout_s` after.
    pub asked_at: Duration,
}

/// What to do about an administration request.
#[derive(Clone, Debug, PartialEq)]
pub enum AdminStep {
    /// Say this; nothing changes.
    Say(String),
    /// Ask the owner, and wait for their answer.
    Ask {
        /// Spoken to the owner.
        question: String,
        /// Kept until the owner answers or `approval_timeout_s` passes.
        pending: Pending,
    },
    /// Say `first`, then ask perception for `change`; the result is spoken by [`result_speech`].
    Change {
        /// Said before the change is asked ("Anna, please look at me."); `None` to say nothing first.
        first: Option<String>,
        /// The change asked of perception on the people desk.
        change: PeopleChange,
    },
}

fn bad_name(error: &BadName) -> AdminStep {
    tracing::info!(%error, "not a name");
    AdminStep::Say("I did not catch a name I can use. Please say just your name, in one to three words.".into())
}

fn article(trust: Trust) -> &'static str {
    match trust {
        Trust::Owner => "an owner",
        Trust::Friend => "a friend",
        Trust::Guest => "a guest",
        Trust::Unknown => "a stranger",
    }
}

/// Decides `intent` for `present`; `None` when it is no administration after all ("yes" with
/// nothing to approve), so the utterance goes on to the other rules. `pending` is taken when
/// answered and kept otherwise.
pub fn plan_admin(
    intent: AdminIntent,
    present: &Present,
    pending: &mut Option<Pending>,
    now: Duration,
    approval_timeout: Duration,
) -> Option<AdminStep> {
    if pending.as_ref().is_some_and(|waiting| now.saturating_sub(waiting.asked_at) > approval_timeout) {
        *pending = None;
    }
    // The owner may be the one speaking; whether they are the only one who may be is `owner_alone`.
    let is_owner = present.owner_in_view;
    let only_owner = |what: &str| AdminStep::Say(format!("Only my owner can {what}."));
    Some(match intent {
        AdminIntent::Introduce { name } => {
            let name = match name {
                Ok(name) => name,
                Err(error) => return Some(bad_name(&error)),
            };
            // Someone unknown beside a known face may be the one introducing themself.
            let known = present.person.as_ref().filter(|_| present.alone || present.trust > Trust::Unknown);
            match known {
                Some(known) if name.same_as(known) => AdminStep::Say(format!("I know you already, {known}.")),
                Some(known) => AdminStep::Say(format!("I already know you as {known}.")),
                None if !present.owner_recently_seen => {
                    AdminStep::Say("I can only meet new people while my owner is here.".into())
                }
                None => AdminStep::Ask {
                    question: format!("Owner, shall I register {name} as a guest?"),
                    pending: Pending { name, trust: Trust::Guest, asked_at: now },
                },
            }
        }
        AdminIntent::Yes => {
            let waiting = pending.as_ref()?;
            if !present.owner_in_view {
                return Some(AdminStep::Say(format!(
                    "Only my owner can approve {}, and I do not see them.",
                    waiting.name
                )));
            }
            // With anyone else in view the "yes" may be theirs: the newcomer could approve themself.
            if !present.owner_alone {
                return Some(AdminStep::Say(STEP_IN_ALONE.into()));
            }
            // The newcomer has stepped aside: vision enrols the face it saw when they asked.
            let Pending { name, trust, asked_at } = pending.take()?;
            let introduced_at_ms = Some(u64::try_from(asked_at.as_millis()).unwrap_or(u64::MAX));
            AdminStep::Change {
                first: Some(format!("Registering {name}.")),
                change: PeopleChange::Register { name, trust, introduced_at_ms },
            }
        }
        AdminIntent::No => {
            let waiting = pending.take()?;
            AdminStep::Say(format!("All right, I will not register {}.", waiting.name))
        }
        AdminIntent::Register { .. } | AdminIntent::SetTrust { .. } | AdminIntent::Forget { .. } if !is_owner => {
            only_owner("change who I know")
        }
        // Registering needs the newcomer in view too; changing or forgetting someone needs the owner alone.
        AdminIntent::SetTrust { .. } | AdminIntent::Forget { .. } if !present.owner_alone => {
            AdminStep::Say(STEP_IN_ALONE.into())
        }
        AdminIntent::Register { name, trust } => match name {
            Err(error) => bad_name(&error),
            Ok(name) if present.owner_alone => AdminStep::Change {
                first: Some(format!("{name}, please look at me.")),
                change: PeopleChange::Register { name, trust, introduced_at_ms: None },
            },
            // The newcomer beside the owner could be the one asking ("register Eve as an owner").
            Ok(name) => AdminStep::Ask {
                question: format!("Owner, shall I register {name} as {}?", article(trust)),
                pending: Pending { name, trust, asked_at: now },
            },
        },
        AdminIntent::SetTrust { name, trust } => match name {
            Err(error) => bad_name(&error),
            Ok(name) => AdminStep::Change { first: None, change: PeopleChange::SetTrust { name, trust } },
        },
        AdminIntent::Forget { name } => match name {
            Err(error) => bad_name(&error),
            Ok(name) => AdminStep::Change { first: None, change: PeopleChange::Forget { name } },
        },
        // With anyone else in view "forget me" may not be the recognised face's words.
        AdminIntent::ForgetMe if present.person.is_some() && !present.alone => {
            AdminStep::Say("Please step in front of me alone and say it again.".into())
        }
        AdminIntent::ForgetMe => match present.person.as_deref().map(PersonName::parse) {
            Some(Ok(name)) => AdminStep::Change { first: None, change: PeopleChange::Forget { name } },
            _ => AdminStep::Say("I do not know you, so there is nothing to forget.".into()),
        },
    })
}

/// What the robot says when perception answered `change` with `outcome`.
pub fn result_speech(change: &PeopleChange, outcome: &PeopleOutcome) -> String {
    match (change, outcome) {
        (PeopleChange::Register { .. }, PeopleOutcome::Done { name, trust }) => {
            format!("{name} has been registered as {}.", article(trust.unwrap_or(Trust::Guest)))
        }
        (PeopleChange::SetTrust { .. }, PeopleOutcome::Done { name, trust }) => {
            format!("Done. {name} is now {}.", article(trust.unwrap_or(Trust::Guest)))
        }
        (PeopleChange::Forget { .. }, PeopleOutcome::Done { name, .. }) => format!("Done. I have forgotten {name}."),
        (PeopleChange::Register { name, .. }, PeopleOutcome::Refused { reason }) => {
            format!("I could not register {name}: {reason}.")
        }
        (PeopleChange::SetTrust { name, .. }, PeopleOutcome::Refused { reason }) => {
            format!("I could not change {name}'s trust: {reason}.")
        }
        (PeopleChange::Forget { name }, PeopleOutcome::Refused { reason }) => {
            format!("I could not forget {name}: {reason}.")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heard(utterance: &str) -> Option<AdminIntent> {
        parse_admin(utterance, &Grammar::default())
    }
    use proptest::prelude::*;

    fn name(text: &str) -> PersonName {
        PersonName::parse(text).unwrap()
    }

    #[test]
    fn administration_phrases_are_recognised_on_words() {
        let cases = [
            ("My name is Anna.", AdminIntent::Introduce { name: Ok(name("Anna")) }),
            ("please register me as anna smith", AdminIntent::Introduce { name: Ok(name("Anna Smith")) }),
            ("Botronka, call me Ola!", AdminIntent::Introduce { name: Ok(name("Ola")) }),
            ("register Bob as a friend", AdminIntent::Register { name: Ok(name("Bob")), trust: Trust::Friend }),
            ("register Bob", AdminIntent::Register { name: Ok(name("Bob")), trust: Trust::Guest }),
            ("promote Anna to friend", AdminIntent::SetTrust { name: Ok(name("anna")), trust: Trust::Friend }),
            ("Make ANNA an owner", AdminIntent::SetTrust { name: Ok(name("anna")), trust: Trust::Owner }),
            ("demote anna to a guest", AdminIntent::SetTrust { name: Ok(name("anna")), trust: Trust::Guest }),
            ("forget me", AdminIntent::ForgetMe),
            ("forget Anna", AdminIntent::Forget { name: Ok(name("anna")) }),
            ("Yes.", AdminIntent::Yes),
            ("yes you may", AdminIntent::Yes),
            ("no thanks", AdminIntent::No),
        ];
        for (text, intent) in cases {
            assert_eq!(heard(text), Some(intent), "{text:?}");
        }
    }

    #[test]
    fn other_sentences_are_not_administration() {
        for text in [
            "what is my name",
            "promote yourself",
            "make me a sandwich",
            "make a left turn",
            "set the timer to five",
            "move forward",
            "yesterday was nice",
            "I am the owner",
            "move back to my friend",
            "forget it",
            "",
        ] {
            assert_eq!(heard(text), None, "{text:?}");
        }
    }

    #[test]
    fn a_long_sentence_after_my_name_is_is_not_taken_as_a_name() {
        // A name is one to three words: "John and I like cats" is not one.
        let Some(AdminIntent::Introduce { name: Err(error) }) = heard("My name is John and I like cats") else {
            panic!("an introduction with a bad name");
        };
        assert_eq!(error.problem, "expected one to three words");
    }

    /// Who is in view: the primary face `person` with `trust`, alone unless it is a stranger (who
    /// is seen with the owner when `owner_in_view`).
    fn present(person: Option<&str>, trust: Trust, owner_in_view: bool, owner_recently_seen: bool) -> Present {
        let alone = person.is_some() || !owner_in_view;
        let owner_alone = trust == Trust::Owner && owner_in_view;
        Present { person: person.map(str::to_owned), trust, owner_in_view, owner_alone, alone, owner_recently_seen }
    }

    /// `present` with someone else in view too.
    fn with_someone(mut present: Present) -> Present {
        present.alone = false;
        present.owner_alone = false;
        present
    }

    const TIMEOUT: Duration = Duration::from_secs(20);

    #[test]
    fn a_stranger_is_registered_only_after_the_owner_says_yes() {
        let stranger_with_owner = present(None, Trust::Unknown, true, true);
        let mut pending = None;
        let asked =
            plan_admin(heard("my name is anna").unwrap(), &stranger_with_owner, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(
            asked,
            Some(AdminStep::Ask {
                question: "Owner, shall I register Anna as a guest?".into(),
                pending: Pending { name: name("Anna"), trust: Trust::Guest, asked_at: Duration::ZERO },
            })
        );
        let Some(AdminStep::Ask { pending: waiting, .. }) = asked else { unreachable!() };
        pending = Some(waiting);
        // A "yes" while the newcomer is still in view may be the newcomer's own: not counted.
        let not_alone =
            plan_admin(AdminIntent::Yes, &stranger_with_owner, &mut pending, Duration::from_secs(2), TIMEOUT);
        assert_eq!(not_alone, Some(AdminStep::Say(STEP_IN_ALONE.into())));
        assert!(pending.is_some(), "still waiting for the owner");
        let owner_with_guest = with_someone(present(Some("Yassine"), Trust::Owner, true, true));
        let not_alone = plan_admin(AdminIntent::Yes, &owner_with_guest, &mut pending, Duration::from_secs(2), TIMEOUT);
        assert_eq!(not_alone, Some(AdminStep::Say(STEP_IN_ALONE.into())));
        // The owner alone in front of the robot says yes.
        let owner_alone = present(Some("Yassine"), Trust::Owner, true, true);
        let yes = plan_admin(AdminIntent::Yes, &owner_alone, &mut pending, Duration::from_secs(3), TIMEOUT);
        assert_eq!(
            yes,
            Some(AdminStep::Change {
                first: Some("Registering Anna.".into()),
                change: PeopleChange::Register { name: name("Anna"), trust: Trust::Guest, introduced_at_ms: Some(0) },
            }),
            "Anna need not come back: vision enrols the face it saw when she asked"
        );
        assert_eq!(pending, None, "answered");
    }

    #[test]
    fn without_the_owner_nobody_is_registered() {
        let alone = present(None, Trust::Unknown, false, false);
        let mut pending = None;
        let step = plan_admin(heard("my name is anna").unwrap(), &alone, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(step, Some(AdminStep::Say("I can only meet new people while my owner is here.".into())));
        // The owner was seen recently but has left when "yes" comes: not approved, still pending.
        let owner_left = present(None, Trust::Unknown, false, true);
        pending = Some(Pending { name: name("Anna"), trust: Trust::Guest, asked_at: Duration::ZERO });
        let yes = plan_admin(AdminIntent::Yes, &owner_left, &mut pending, Duration::from_secs(1), TIMEOUT);
        assert!(matches!(yes, Some(AdminStep::Say(text)) if text.contains("I do not see them")));
        assert!(pending.is_some());
        // After the approval timeout "yes" is just an utterance.
        let late =
            plan_admin(AdminIntent::Yes, &present(None, Trust::Owner, true, true), &mut pending, TIMEOUT * 2, TIMEOUT);
        assert_eq!(late, None);
        assert_eq!(pending, None);
    }

    #[test]
    fn a_known_person_is_never_renamed() {
        let anna = present(Some("Anna"), Trust::Guest, true, true);
        let mut pending = None;
        let as_owner = plan_admin(heard("my name is Yassine").unwrap(), &anna, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(as_owner, Some(AdminStep::Say("I already know you as Anna.".into())));
        assert_eq!(pending, None);
    }

    #[test]
    fn only_the_owner_changes_trust_and_anyone_known_can_be_forgotten() {
        let mut pending = None;
        let friend = present(Some("Bob"), Trust::Friend, false, false);
        let refused = plan_admin(heard("make Bob an owner").unwrap(), &friend, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(refused, Some(AdminStep::Say("Only my owner can change who I know.".into())));
        let owner = present(Some("Yassine"), Trust::Owner, true, true);
        let promote =
            plan_admin(heard("promote bob to friend").unwrap(), &owner, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(
            promote,
            Some(AdminStep::Change {
                first: None,
                change: PeopleChange::SetTrust { name: name("Bob"), trust: Trust::Friend }
            })
        );
        let forget_me = plan_admin(AdminIntent::ForgetMe, &friend, &mut pending, Duration::ZERO, TIMEOUT);
        assert_eq!(
            forget_me,
            Some(AdminStep::Change { first: None, change: PeopleChange::Forget { name: name("Bob") } })
        );
        let stranger = present(None, Trust::Unknown, false, false);
        assert!(matches!(
            plan_admin(AdminIntent::ForgetMe, &stranger, &mut pending, Duration::ZERO, TIMEOUT),
            Some(AdminStep::Say(_))
        ));
    }

    #[test]
    fn the_owner_alone_registers_at_once_and_beside_someone_who_may_be_asking_confirms_alone() {
        let owner = present(Some("Yassine"), Trust::Owner, true, true);
        let mut pending = None;
        let register = heard("register Bob as a friend").unwrap();
        assert_eq!(
            plan_admin(register, &owner, &mut pending, Duration::ZERO, TIMEOUT),
            Some(AdminStep::Change {
                first: Some("Bob, please look at me.".into()),
                change: PeopleChange::Register { name: name("Bob"), trust: Trust::Friend, introduced_at_ms: None },
            })
        );
        // Eve stands beside the owner and asks herself.
        let owner_with_eve = with_someone(owner.clone());
        let asked = plan_admin(
            heard("register eve as an owner").unwrap(),
            &owner_with_eve,
            &mut pending,
            Duration::ZERO,
            TIMEOUT,
        );
        let Some(AdminStep::Ask { question, pending: waiting }) = asked else { panic!("asked back: {asked:?}") };
        assert_eq!(question, "Owner, shall I register Eve as an owner?");
        pending = Some(waiting);
        let her_yes = plan_admin(AdminIntent::Yes, &owner_with_eve, &mut pending, Duration::from_secs(1), TIMEOUT);
        assert_eq!(her_yes, Some(AdminStep::Say(STEP_IN_ALONE.into())), "a yes beside the owner may be hers");
        let owners_yes = plan_admin(AdminIntent::Yes, &owner, &mut pending, Duration::from_secs(2), TIMEOUT);
        assert!(matches!(
            owners_yes,
            Some(AdminStep::Change { change: PeopleChange::Register { trust: Trust::Owner, .. }, .. })
        ));
    }

    #[test]
    fn beside_someone_the_owner_changes_and_forgets_nobody_and_forget_me_needs_the_speaker_alone() {
        let owner_with_eve = with_someone(present(Some("Yassine"), Trust::Owner, true, true));
        let mut pending = None;
        for text in ["make eve an owner", "promote eve to friend", "demote anna to guest", "forget anna", "forget me"] {
            let step = plan_admin(heard(text).unwrap(), &owner_with_eve, &mut pending, Duration::ZERO, TIMEOUT);
            assert!(matches!(step, Some(AdminStep::Say(_))), "{text:?}: {step:?}");
        }
        let anna_with_bob = with_someone(present(Some("Anna"), Trust::Guest, false, false));
        let forget_me = plan_admin(AdminIntent::ForgetMe, &anna_with_bob, &mut pending, Duration::ZERO, TIMEOUT);
        assert!(matches!(forget_me, Some(AdminStep::Say(_))), "Bob may be the one asking: {forget_me:?}");
    }

    #[test]
    fn results_are_spoken_with_the_name_confirmed() {
        let register = PeopleChange::Register { name: name("anna"), trust: Trust::Guest, introduced_at_ms: None };
        let done = PeopleOutcome::Done { name: name("Anna"), trust: Some(Trust::Guest) };
        assert_eq!(result_speech(&register, &done), "Anna has been registered as a guest.");
        let refused = PeopleOutcome::Refused { reason: "Anna is already registered".into() };
        assert_eq!(result_speech(&register, &refused), "I could not register Anna: Anna is already registered.");
        let promote = PeopleChange::SetTrust { name: name("anna"), trust: Trust::Friend };
        let promoted = PeopleOutcome::Done { name: name("Anna"), trust: Some(Trust::Friend) };
        assert_eq!(result_speech(&promote, &promoted), "Done. Anna is now a friend.");
    }

    proptest! {
        /// Below OWNER, no utterance changes anyone but the speaker (forget me): a "yes" counts only
        /// from the owner alone in view, so a newcomer standing beside them cannot approve themself.
        #[test]
        fn below_owner_nothing_but_forget_me(
            text in "(my name is|register|promote|make|demote|forget|call me|yes|no|set|please|to|as|a|friend|owner|guest|anna|bob|me| ){1,8}",
            trust in proptest::sample::select(vec![Trust::Unknown, Trust::Guest, Trust::Friend]),
            owner_in_view: bool,
        ) {
            let mut pending = Some(Pending { name: name("Zed"), trust: Trust::Guest, asked_at: Duration::ZERO });
            let who = present((trust != Trust::Unknown).then_some("Bob"), trust, owner_in_view, owner_in_view);
            if let Some(intent) = heard(&text)
                && let Some(AdminStep::Change { change, .. }) = plan_admin(intent, &who, &mut pending, Duration::ZERO, TIMEOUT)
            {
                match change {
                    PeopleChange::Register { .. } => prop_assert!(false, "a yes counted without the owner alone in view"),
                    PeopleChange::Forget { name: forgotten } => prop_assert_eq!(forgotten, name("Bob")),
                    PeopleChange::SetTrust { .. } => prop_assert!(false, "trust changed below OWNER"),
                }
            }
        }
    }
}
