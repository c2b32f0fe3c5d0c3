//! Validation of configuration values, shared by every crate's config struct.
//!
//! Each config struct implements [`Validate`]; the binary collects every [`ConfigIssue`] at start-up
//! and refuses to run (exit code 78) with the full list, each naming its dotted key.

use std::fmt;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Inference threads: `configured`, or when it is 0 the cores less one (one is left for the rest
/// of the robot), at least one.
pub fn threads_or_automatic(configured: u32) -> u32 {
    if configured > 0 {
        return configured;
    }
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    u32::try_from(cores.saturating_sub(1).max(1)).unwrap_or(1)
}

/// A setting that may be left unset, written `""` in TOML (which has no null): `""` reads as
/// `None`, and `None` is written back as `""`. Use as `#[serde(with = "botronka_bus::config::unset_if_empty")]`.
pub mod unset_if_empty {
    use serde::{Deserialize, Deserializer, Serializer};

    /// Writes `None` as `""` and a value as its (lossily UTF-8) text.
    pub fn serialize<S: Serializer, T: AsRef<std::ffi::OsStr>>(value: &Option<T>, out: S) -> Result<S::Ok, S::Error> {
        out.serialize_str(
            &value.as_ref().map_or_else(String::new, |value| value.as_ref().to_string_lossy().into_owned()),
        )
    }

    /// Reads `""` as `None` and any other string as `Some`; a value that is not a string is an error.
    pub fn deserialize<'de, D: Deserializer<'de>, T: From<String>>(input: D) -> Result<Option<T>, D::Error> {
        let text = String::deserialize(input)?;
        Ok((!text.is_empty()).then(|| T::from(text)))
    }
}

/// A span of time in the settings: written in seconds under a key ending in `_s` (`poll_s = 0.25`),
/// held as a [`Duration`]. The one way the settings hold time. A value that is negative, infinite or
/// not a number is refused when the file is read, naming the key.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Seconds(Duration);

impl Seconds {
    /// `seconds` as a setting, for defaults and tests written in code: below zero (or not a
    /// number) is zero, too long for a `Duration` is the longest one.
    pub fn new(seconds: f64) -> Seconds {
        let seconds = if seconds.is_nan() { 0.0 } else { seconds.max(0.0) };
        Seconds(Duration::try_from_secs_f64(seconds).unwrap_or(Duration::MAX))
    }

    /// The span as a [`Duration`], for timers and deadlines.
    pub fn duration(self) -> Duration {
        self.0
    }

    /// The span in seconds, as it is written in the settings and compared against allowed ranges.
    pub fn as_secs_f64(self) -> f64 {
        self.0.as_secs_f64()
    }
}

impl From<Seconds> for Duration {
    fn from(seconds: Seconds) -> Duration {
        seconds.0
    }
}

impl From<Duration> for Seconds {
    fn from(duration: Duration) -> Seconds {
        Seconds(duration)
    }
}

impl From<Seconds> for f64 {
    fn from(seconds: Seconds) -> f64 {
        seconds.as_secs_f64()
    }
}

impl TryFrom<f64> for Seconds {
    type Error = String;

    fn try_from(seconds: f64) -> Result<Seconds, String> {
        Duration::try_from_secs_f64(seconds).map(Seconds).map_err(|_| {
            if seconds > 0.0 {
                format!("{seconds} is too long a time: expected a number of seconds no larger than {}", u64::MAX)
            } else {
                format!("{seconds} is not a time: expected a number of seconds, 0 or more")
            }
        })
    }
}

/// As it is written in the settings: `0.25`, `30`.
impl fmt::Display for Seconds {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.as_secs_f64())
    }
}

/// Where the robot keeps its models and data (`[paths]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Paths {
    /// Every model file; `BOTRONKA_MODELS` overrides it for every subcommand.
    pub models_dir: PathBuf,
    /// Captures, caches and other state.
    pub data_dir: PathBuf,
    /// The people database (names, embeddings, trust).
    pub people_db: PathBuf,
}

/// A model file that is not where the configuration says.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("model {file} not found; searched {searched} (set paths.models_dir or BOTRONKA_MODELS)")]
pub struct MissingModel {
    /// The model file as the configuration names it (relative to `models_dir`, or absolute).
    pub file: String,
    /// The folder that was looked in, for display: `models_dir`, or the absolute path's parent.
    pub searched: String,
}

impl Paths {
    /// The path of model `file`: absolute paths are taken as they are, others are looked up in `models_dir`.
    pub fn model(&self, file: &str) -> Result<PathBuf, MissingModel> {
        let candidate = Path::new(file);
        let (path, searched) = if candidate.is_absolute() {
            (candidate.to_owned(), candidate.parent().unwrap_or(candidate).display().to_string())
        } else {
            (self.models_dir.join(candidate), self.models_dir.display().to_string())
        };
        if path.is_file() { Ok(path) } else { Err(MissingModel { file: file.to_owned(), searched }) }
    }
}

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
    /// Records an issue on `check` for every value of this section that is out of bounds; keys are
    /// relative to the section, whose name the caller of [`Checker::section`] supplies.
    fn validate(&self, check: &mut Checker);
}

impl Checker {
    /// A checker at the top level (no key prefix) with no issues yet.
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
            let problem = format!("{value} is out of range: expected {} to {}", allowed.start(), allowed.end());
            self.reject(key, problem);
        }
    }

    /// Records an issue for `key` unless its time is within `allowed` (in seconds).
    pub fn seconds(&mut self, key: &str, value: Seconds, allowed: RangeInclusive<f64>) {
        self.range(key, value.as_secs_f64(), allowed);
    }

    /// Records an issue for each key whose pin is no BCM GPIO (0–27) or is also an earlier key's.
    pub fn distinct_pins(&mut self, pins: &[(&str, u8)]) {
        for (index, &(key, pin)) in pins.iter().enumerate() {
            self.range(key, pin, 0..=27);
            if let Some((other, _)) = pins[..index].iter().find(|(_, earlier)| *earlier == pin) {
                self.reject(key, format!("{pin} is also {other}: expected a pin of its own"));
            }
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
        self.issues.push(ConfigIssue { key: path.join("."), problem });
    }

    /// Every issue recorded, in the order found; empty when the configuration is valid.
    pub fn into_issues(self) -> Vec<ConfigIssue> {
        self.issues
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_setting_is_unset_and_an_unset_one_is_written_empty() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Folder {
            #[serde(with = "unset_if_empty")]
            dir: Option<PathBuf>,
        }
        let read = |json: &str| serde_json::from_str::<Folder>(json).expect("a folder setting");
        assert_eq!(read(r#"{"dir": ""}"#), Folder { dir: None });
        assert_eq!(read(r#"{"dir": "/tmp/frames"}"#), Folder { dir: Some("/tmp/frames".into()) });
        assert_eq!(serde_json::to_string(&Folder { dir: None }).expect("written"), r#"{"dir":""}"#);
        assert!(serde_json::from_str::<Folder>(r#"{"dir": 3}"#).is_err(), "a number is no folder");
    }

    #[test]
    fn a_time_is_written_in_seconds_and_read_as_a_duration() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Wait {
            poll_s: Seconds,
        }
        let read = |json: &str| serde_json::from_str::<Wait>(json);
        let wait = read(r#"{"poll_s": 0.25}"#).expect("a time");
        assert_eq!(wait.poll_s.duration(), Duration::from_millis(250));
        assert_eq!(read(r#"{"poll_s": 3}"#).expect("whole seconds").poll_s.duration(), Duration::from_secs(3));
        assert_eq!(serde_json::to_string(&wait).expect("written"), r#"{"poll_s":0.25}"#);
        let error = read(r#"{"poll_s": -1.5}"#).expect_err("negative").to_string();
        assert!(error.contains("-1.5 is not a time: expected a number of seconds, 0 or more"), "{error}");
        assert!(read(r#"{"poll_s": "soon"}"#).is_err(), "words are no time");
        let error = read(r#"{"poll_s": 1e20}"#).expect_err("too long").to_string();
        assert!(error.contains("is too long a time: expected a number of seconds no larger than"), "{error}");
        assert_eq!(wait.poll_s.to_string(), "0.25");
        assert_eq!((Seconds::new(-2.0), Seconds::new(f64::NAN)), (Seconds::default(), Seconds::default()));
        assert_eq!(Seconds::new(f64::INFINITY).duration(), Duration::MAX);
    }

    #[test]
    fn a_time_out_of_range_names_the_key_and_the_range_in_seconds() {
        let mut check = Checker::new();
        check.seconds("poll_s", Seconds::new(9.0), 0.01..=5.0);
        check.seconds("window_s", Seconds::new(1.5), 0.5..=120.0);
        assert_eq!(
            check.issues.iter().map(ToString::to_string).collect::<Vec<_>>(),
            ["poll_s: 9 is out of range: expected 0.01 to 5"]
        );
    }

    #[test]
    fn a_missing_model_names_the_file_and_the_folder_searched() {
        let dir = tempfile::tempdir().expect("temp dir");
        std::fs::write(dir.path().join("present.bin"), b"weights").expect("written");
        let paths =
            Paths { models_dir: dir.path().to_owned(), data_dir: dir.path().into(), people_db: "p.json".into() };
        assert_eq!(paths.model("present.bin"), Ok(dir.path().join("present.bin")));
        let error = paths.model("ggml-tiny.en.bin").expect_err("missing").to_string();
        assert!(error.starts_with("model ggml-tiny.en.bin not found; searched "), "{error}");
        assert!(error.contains(&dir.path().display().to_string()), "{error}");
    }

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
        assert_eq!(issues[0].to_string(), "motion.max_drive_s: 100 is out of range: expected 0.1 to 30");
    }
}
