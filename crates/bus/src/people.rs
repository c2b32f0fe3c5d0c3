//! People administration: validated names, the changes cognition may ask for, and the channel they
//! travel on.
//!
//! Perception is the only writer of the people database. Cognition holds the only [`PeopleDesk`]
//! (the app hands it to the agent alone), asks for a [`PeopleChange`] and waits for the answer; the
//! bus carries both as facts ([`Event::PeopleRequested`](crate::Event::PeopleRequested) and
//! [`Event::PeopleAnswered`](crate::Event::PeopleAnswered)) for the log and the recording, but a
//! replayed or injected event changes nobody's trust: only a job on the desk's channel does.

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use tokio::sync::{Mutex, mpsc, oneshot};

use crate::trust::Trust;

/// Words in a name, at most.
pub const MAX_NAME_WORDS: usize = 3;
/// Letters in one word of a name, at most.
pub const MAX_WORD_LETTERS: usize = 20;

/// A person's name: one to three words of letters (a hyphen or apostrophe may join letters inside a
/// word, as in "Anne-Marie" or "O'Neill"), each word capitalised. Names compare case-insensitively.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PersonName(String);

/// Why a text is not a name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{text:?} is not a name: {problem}")]
pub struct BadName {
    /// The text exactly as it was given, untrimmed.
    pub text: String,
    /// What is wrong with it, in words that follow "is not a name:" ("it is empty").
    pub problem: &'static str,
}

impl PersonName {
    /// Validates and capitalises `text` ("anna  smith" → "Anna Smith").
    pub fn parse(text: &str) -> Result<PersonName, BadName> {
        let bad = |problem| BadName { text: text.to_owned(), problem };
        let words: Vec<&str> = text.split_whitespace().collect();
        if words.is_empty() {
            return Err(bad("it is empty"));
        }
        if words.len() > MAX_NAME_WORDS {
            return Err(bad("expected one to three words"));
        }
        let mut name = String::new();
        for word in words {
            if word.chars().count() > MAX_WORD_LETTERS {
                return Err(bad("expected words of at most 20 letters"));
            }
            if !is_name_word(word) {
                return Err(bad("expected letters only (a hyphen or apostrophe may join two letters)"));
            }
            if !name.is_empty() {
                name.push(' ');
            }
            name.push_str(&capitalised(word));
        }
        Ok(PersonName(name))
    }

    /// The validated, capitalised name ("Anna Smith"), as stored and spoken.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The same person, however the name was capitalised.
    pub fn same_as(&self, other: &str) -> bool {
        self.0.to_lowercase() == other.trim().to_lowercase()
    }
}

/// A word typed in one case becomes "Anne-Marie"; a word in mixed case ("McKay") is kept. Only
/// letters with a one-letter counterpart change case ("ﬓ" or "ῶ" stay as they are), so a name
/// always parses back to itself.
fn capitalised(word: &str) -> String {
    let one_case = !word.chars().any(char::is_lowercase) || !word.chars().any(char::is_uppercase);
    if !one_case {
        return word.to_owned();
    }
    let single = |mapped: &mut dyn Iterator<Item = char>, original: char| match (mapped.next(), mapped.next()) {
        (Some(c), None) if c.is_alphabetic() => c,
        _ => original,
    };
    let mut after_joiner = true;
    word.chars()
        .map(|c| {
            let upper = after_joiner;
            after_joiner = !c.is_alphabetic();
            if upper { single(&mut c.to_uppercase(), c) } else { single(&mut c.to_lowercase(), c) }
        })
        .collect()
}

/// Letters, with single joiners (`-`, `'`) strictly between letters.
fn is_name_word(word: &str) -> bool {
    let chars: Vec<char> = word.chars().collect();
    chars.iter().enumerate().all(|(at, &c)| {
        c.is_alphabetic()
            || (matches!(c, '-' | '\'' | '’')
                && at > 0
                && chars.get(at + 1).is_some_and(|next| next.is_alphabetic())
                && chars[at - 1].is_alphabetic())
    })
}

impl fmt::Display for PersonName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl Serialize for PersonName {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.0)
    }
}

impl JsonSchema for PersonName {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "PersonName".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({ "type": "string", "minLength": 1, "description": "one to three words of letters" })
    }
}

impl<'de> Deserialize<'de> for PersonName {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<PersonName, D::Error> {
        let text = String::deserialize(deserializer)?;
        PersonName::parse(&text).map_err(serde::de::Error::custom)
    }
}

/// A change to the people database.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum PeopleChange {
    /// Enrol the one face that matches nobody under `name` with `trust`: the one in view now, or
    /// the one vision saw in the seconds before `introduced_at_ms` (bus time), when the newcomer
    /// asked and then stepped aside for the owner's "yes".
    Register {
        /// The name to enrol under; refused if someone of that name (in any case) is already known.
        name: PersonName,
        /// The trust the new person starts with.
        trust: Trust,
        /// When the newcomer asked, in ms since the bus started; `None`: enrol the face in view now.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        introduced_at_ms: Option<u64>,
    },
    /// Change the trust of an existing person.
    SetTrust {
        /// Who to change, matched case-insensitively against the database.
        name: PersonName,
        /// Their new trust; demoting the last owner is refused.
        trust: Trust,
    },
    /// Remove a person.
    Forget {
        /// Who to remove, matched case-insensitively; forgetting the last owner is refused.
        name: PersonName,
    },
}

/// How a change ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum PeopleOutcome {
    /// Done; `trust` is the person's trust now (`None` once forgotten).
    Done {
        /// The person changed, spelled as the database holds the name.
        name: PersonName,
        /// Their trust after the change; `None` once forgotten.
        trust: Option<Trust>,
    },
    /// Not done; `reason` is spoken after "I could not …".
    Refused {
        /// Why, as a phrase the robot speaks ("the face database did not answer in time").
        reason: String,
    },
}

/// One change in flight: the request and where its answer goes.
#[derive(Debug)]
pub struct PeopleJob {
    /// Numbered by the desk from 1, unique per desk; ties the job to its `PeopleRequested` and `PeopleAnswered`.
    pub request_id: u64,
    /// What cognition asks perception to change.
    pub change: PeopleChange,
    /// Where perception sends the outcome; the asker may have timed out, and the change stands anyway.
    pub answer: oneshot::Sender<PeopleOutcome>,
}

/// The receiving end, shared by every run of the perception child that serves it (it survives restarts).
pub type PeopleJobs = Arc<Mutex<mpsc::Receiver<PeopleJob>>>;

/// Cognition's end: asks for a change and waits, within a timeout, for the answer.
#[derive(Clone, Debug)]
pub struct PeopleDesk {
    jobs: mpsc::Sender<PeopleJob>,
    next_id: Arc<std::sync::atomic::AtomicU64>,
}

/// What the robot says when perception did not answer in time.
pub const PEOPLE_TIMEOUT: &str = "the face database did not answer in time";

impl PeopleDesk {
    /// A desk and the jobs it sends.
    pub fn channel() -> (PeopleDesk, PeopleJobs) {
        let (jobs, receiver) = mpsc::channel(4);
        (PeopleDesk { jobs, next_id: Arc::default() }, Arc::new(Mutex::new(receiver)))
    }

    /// Asks for `change`; `announce` sees the request id first (to publish `PeopleRequested`).
    pub async fn ask(&self, change: PeopleChange, timeout: Duration, announce: impl FnOnce(u64)) -> PeopleOutcome {
        let request_id = self.next_id.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        announce(request_id);
        let (answer, answered) = oneshot::channel();
        let asked = async {
            self.jobs.send(PeopleJob { request_id, change, answer }).await.ok()?;
            answered.await.ok()
        };
        match tokio::time::timeout(timeout, asked).await {
            Ok(Some(outcome)) => outcome,
            Ok(None) => PeopleOutcome::Refused { reason: "the face database is not running".into() },
            Err(_) => PeopleOutcome::Refused { reason: PEOPLE_TIMEOUT.into() },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn names_are_one_to_three_words_of_letters_capitalised() {
        assert_eq!(PersonName::parse("anna").unwrap().as_str(), "Anna");
        assert_eq!(PersonName::parse("  mary   ANN smith ").unwrap().as_str(), "Mary Ann Smith");
        assert_eq!(PersonName::parse("anne-marie o'neill").unwrap().as_str(), "Anne-Marie O'Neill");
        assert_eq!(PersonName::parse("zoë").unwrap().as_str(), "Zoë");
        assert_eq!(PersonName::parse("McKay").unwrap().as_str(), "McKay");
        // Found by the property test: letters whose capital is two characters keep their case.
        for odd in ["\u{fb13}", "\u{1ff6}"] {
            let name = PersonName::parse(odd).unwrap();
            assert_eq!(PersonName::parse(name.as_str()).unwrap(), name);
        }
        for bad in ["", "  ", "john and i like cats", "r2d2", "anna.", "-anna", "anna-", "a--b", "rm -rf /"] {
            let error = PersonName::parse(bad).unwrap_err();
            assert_eq!(error.text, bad);
        }
        assert!(PersonName::parse(&"a".repeat(21)).is_err());
    }

    #[test]
    fn names_compare_case_insensitively_and_deserialise_validated() {
        assert!(PersonName::parse("Anna").unwrap().same_as("ANNA "));
        let name: PersonName = serde_json::from_str("\"bob\"").unwrap();
        assert_eq!(name.as_str(), "Bob");
        let error = serde_json::from_str::<PersonName>("\"bob42\"").unwrap_err();
        assert!(error.to_string().contains("\"bob42\" is not a name"), "{error}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_desk_nobody_serves_times_out_and_a_closed_one_says_so() {
        let (desk, jobs) = PeopleDesk::channel();
        let forget = PeopleChange::Forget { name: PersonName::parse("anna").unwrap() };
        let outcome = desk.ask(forget.clone(), Duration::from_secs(3), |_| {}).await;
        assert_eq!(outcome, PeopleOutcome::Refused { reason: PEOPLE_TIMEOUT.into() });
        drop(jobs);
        let outcome = desk.ask(forget, Duration::from_secs(3), |_| {}).await;
        assert_eq!(outcome, PeopleOutcome::Refused { reason: "the face database is not running".into() });
    }

    proptest! {
        #[test]
        fn parsing_any_text_never_panics_and_a_parsed_name_parses_to_itself(text in "\\PC{0,40}") {
            if let Ok(name) = PersonName::parse(&text) {
                prop_assert_eq!(PersonName::parse(name.as_str()).unwrap(), name.clone());
                prop_assert!(name.as_str().split(' ').count() <= MAX_NAME_WORDS);
            }
        }
    }
}
