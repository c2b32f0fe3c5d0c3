//! Validation of configuration values, shared by every crate's config struct.
//!
//! Each config struct implements [`Validate`]; the binary collects every [`ConfigIssue`] at start-up
//! and refuses to run (exit code 78) with the full list, each naming its dotted key.

use std::fmt;
use std::ops::RangeInclusive;

/// One rejected configuration value.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigIssue {
    /// Dotted key, such as `actuation.motion.max_drive_s`.
    pub key: String,
    /// What was wrong and what is allowed.
    pub problem: String,
}

impl fmt::Display for ConfigIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.problem)
    }
}

/// Collects issues under a key prefix.
#[derive(Debug, Default)]
pub struct Checker {
    prefix: Vec<String>,
    issues: Vec<ConfigIssue>,
}

/// A config section that can check its own values.
pub trait Validate {
    fn validate(&self, check: &mut Checker);
}

impl Checker {
    pub fn new() -> Checker {
        Checker::default()
    }

    /// Validates `section` under the key `name`.
    pub fn section(&mut self, name: &str, section: &dyn Validate) {
        self.prefix.push(name.to_owned());
        section.validate(self);
        self.prefix.pop();
    }

    /// Rejects `value` unless it lies in `allowed`.
    pub fn range<T>(&mut self, key: &str, value: T, allowed: RangeInclusive<T>)
    where
        T: PartialOrd + fmt::Display + Copy,
    {
        if !allowed.contains(&value) {
            let problem = format!(
                "{value} is out of range: expected {} to {}",
                allowed.start(),
                allowed.end()
            );
            self.reject(key, problem);
        }
    }

    /// Rejects the key with `problem` unless `ok`.
    pub fn require(&mut self, key: &str, ok: bool, problem: impl FnOnce() -> String) {
        if !ok {
            self.reject(key, problem());
        }
    }

    /// Records an issue for `key` (relative to the current section).
    pub fn reject(&mut self, key: &str, problem: String) {
        let mut path = self.prefix.clone();
        path.push(key.to_owned());
        self.issues.push(ConfigIssue {
            key: path.join("."),
            problem,
        });
    }

    pub fn into_issues(self) -> Vec<ConfigIssue> {
        self.issues
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Motion {
        max_drive_s: f64,
    }

    impl Validate for Motion {
        fn validate(&self, check: &mut Checker) {
            check.range("max_drive_s", self.max_drive_s, 0.1..=30.0);
        }
    }

    #[test]
    fn names_the_dotted_key_and_the_allowed_range() {
        let mut check = Checker::new();
        check.section("motion", &Motion { max_drive_s: 100.0 });
        check.section("motion", &Motion { max_drive_s: 5.0 });
        let issues = check.into_issues();
        assert_eq!(issues.len(), 1);
        assert_eq!(
            issues[0].to_string(),
            "motion.max_drive_s: 100 is out of range: expected 0.1 to 30"
        );
    }
}
