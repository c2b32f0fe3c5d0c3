//! Trust levels: UNKNOWN < GUEST < FRIEND < OWNER.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How far the robot trusts the person in front of it.
///
/// Serialised in upper case (`"FRIEND"`); parsed case-insensitively, so the Python prototype's
/// mixed-case `"Guest"`/`"Friend"` files read back and no spelling of a level (`"FRIEND"`, `"friend"`)
/// is mistaken for UNKNOWN.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Trust {
    /// No stable match in the people database, or nobody in view; the least trusted level.
    #[default]
    Unknown = 0,
    /// A registered person who may talk with the robot but, by default, not move it.
    Guest = 1,
    /// A registered person who may ask for motion under the default policy.
    Friend = 2,
    /// May do anything, including approving newcomers and changing or forgetting who the robot knows.
    Owner = 3,
}

impl Trust {
    /// Every level, lowest first (so index equals [`Trust::level`]).
    pub const ALL: [Trust; 4] = [Trust::Unknown, Trust::Guest, Trust::Friend, Trust::Owner];

    /// The level as a number, 0 (UNKNOWN) to 3 (OWNER), as the LLM's `requires_trust` states it.
    pub fn level(self) -> u8 {
        self as u8
    }

    /// The trust of numeric `level`; `None` above 3.
    pub fn from_level(level: u8) -> Option<Trust> {
        Trust::ALL.get(usize::from(level)).copied()
    }

    /// The upper-case name used when serialising and displaying (`"FRIEND"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Trust::Unknown => "UNKNOWN",
            Trust::Guest => "GUEST",
            Trust::Friend => "FRIEND",
            Trust::Owner => "OWNER",
        }
    }
}

impl fmt::Display for Trust {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A trust level that is not one of the four names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown trust level {0:?}: expected one of unknown, guest, friend, owner")]
pub struct UnknownTrust(pub String);

impl FromStr for Trust {
    type Err = UnknownTrust;

    fn from_str(text: &str) -> Result<Trust, UnknownTrust> {
        Trust::ALL
            .into_iter()
            .find(|trust| trust.as_str().eq_ignore_ascii_case(text.trim()))
            .ok_or_else(|| UnknownTrust(text.to_owned()))
    }
}

impl Serialize for Trust {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl schemars::JsonSchema for Trust {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Trust".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let names: Vec<&str> = Trust::ALL.iter().map(|trust| trust.as_str()).collect();
        schemars::json_schema!({ "type": "string", "enum": names })
    }
}

impl<'de> Deserialize<'de> for Trust {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Trust, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_any_case_and_the_originals_spellings() {
        assert_eq!("Guest".parse(), Ok(Trust::Guest));
        assert_eq!("FRIEND".parse(), Ok(Trust::Friend));
        assert_eq!(" owner ".parse(), Ok(Trust::Owner));
        assert_eq!("unknown".parse(), Ok(Trust::Unknown));
        assert!("superuser".parse::<Trust>().is_err());
    }

    #[test]
    fn orders_by_level() {
        assert!(Trust::Unknown < Trust::Guest && Trust::Guest < Trust::Friend && Trust::Friend < Trust::Owner);
        assert_eq!(Trust::from_level(2), Some(Trust::Friend));
        assert_eq!(Trust::from_level(4), None);
    }

    #[test]
    fn serialises_upper_case() {
        assert_eq!(serde_json::to_string(&Trust::Friend).expect("serialises"), "\"FRIEND\"");
        let parsed: Trust = serde_json::from_str("\"Friend\"").expect("parses");
        assert_eq!(parsed, Trust::Friend);
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn parsing_never_panics_and_round_trips(text in "\\PC{0,12}") {
            if let Ok(trust) = text.parse::<Trust>() {
                prop_assert_eq!(trust.as_str().parse::<Trust>(), Ok(trust));
                prop_assert!(trust.as_str().eq_ignore_ascii_case(text.trim()));
            }
        }
    }
}
