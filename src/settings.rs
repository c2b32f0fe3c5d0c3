//! Loading the configuration: defaults, one file, environment variables, validation.
//!
//! Layers, later ones winning:
//! 1. `config/default.toml`, compiled in: every key, with its comment;
//! 2. the file given by `--config FILE`, else `BOTRONKA_CONFIG`, else `/etc/botronka/botronka.toml`
//!    when it exists;
//! 3. `BOTRONKA__SECTION__KEY` variables (double underscores, so `BOTRONKA_MODELS` and friends are
//!    not read as keys);
//! 4. `BOTRONKA_MODELS`, which sets `paths.models_dir` for every subcommand.
//!
//! A key that is not in the defaults, a value of the wrong type, or a value out of range is an error
//! naming the key; the binary exits with code 78 on any of them.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use botronka_actuation::ActuationConfig;
use botronka_audio::AudioConfig;
use botronka_bus::config::{Checker, ConfigIssue, Paths, Validate};
use botronka_cognition::CognitionConfig;
use botronka_console::ConsoleConfig;
use botronka_feedback::FeedbackConfig;
use botronka_foxglove::FoxgloveConfig;
use botronka_hal::sim::SimConfig;
use botronka_perception::PerceptionConfig;
use config::{Config, Environment, File, FileFormat, Value, ValueKind};
use serde::{Deserialize, Serialize};

use crate::supervisor::SupervisorConfig;

/// The defaults, with every key the robot knows.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// Read when neither `--config` nor `BOTRONKA_CONFIG` is given, if it exists.
pub const SYSTEM_CONFIG: &str = "/etc/botronka/botronka.toml";

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// `[paths]`: the models folder (`BOTRONKA_MODELS` overrides it), the data folder and the people DB file.
    pub paths: Paths,
    /// `[log]`: the `tracing` filter and the stderr format.
    pub log: LogConfig,
    /// `[bus]`: how far a subscriber may lag before it must resync.
    pub bus: BusConfig,
    /// `[supervisor]`: restart budget and backoff, shutdown grace, and the hang watchdog for the children.
    pub supervisor: SupervisorConfig,
    /// `[perception.*]`: camera and face recognition, body health readings, the front range finder.
    pub perception: PerceptionConfig,
    /// `[audio.*]`: capture, VAD, listening, greeting, wake phrase, STT, duplex echo handling and TTS.
    pub audio: AudioConfig,
    /// `[cognition.*]`: the agent's rules (motion trust, turn deadline, registration) and the LLM.
    pub cognition: CognitionConfig,
    /// `[actuation.*]`: wheel and steering pins, and the motion rules and timings.
    pub actuation: ActuationConfig,
    /// `[feedback.*]`: the OLED face panel and the buzzer.
    pub feedback: FeedbackConfig,
    /// `[interop.*]`: the live Foxglove view.
    pub interop: InteropConfig,
    /// `[console]`: the web console's switch and listen address.
    pub console: ConsoleConfig,
    /// `[sim]`: the simulated world (speeds, sensor noise, camera and audio modes), used by `sim`, `soak`,
    /// `selftest --sim` and `safe-stop --sim`, never by `run`.
    pub sim: SimConfig,
}

/// `[interop]`: the robot in other people's tools.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InteropConfig {
    /// `[interop.foxglove]`: the live Foxglove WebSocket view; off by default, on loopback, with no login.
    pub foxglove: FoxgloveConfig,
}

/// `[log]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// `tracing` filter directives, overridden by `RUST_LOG`.
    pub filter: String,
    /// `auto` (journald under systemd, else human), `human`, `json` or `journald`.
    pub format: LogFormat,
}

/// Where and how log lines are written (`log.format`, or `--log-format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Journald when systemd runs the process (`JOURNAL_STREAM` is set), else human.
    Auto,
    /// Plain text lines on stderr.
    Human,
    /// One JSON object per line on stderr.
    Json,
    /// Straight to the systemd journal; human on stderr when the journal cannot be reached.
    Journald,
}

/// `[bus]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Envelopes a subscriber may fall behind by before it must resync.
    pub capacity: usize,
}

impl Validate for BusConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("capacity", self.capacity, 16..=1_048_576);
    }
}

impl Validate for Settings {
    fn validate(&self, check: &mut Checker) {
        check.section("bus", &self.bus);
        check.section("supervisor", &self.supervisor);
        check.section("perception", &self.perception);
        check.section("audio", &self.audio);
        check.section("cognition", &self.cognition);
        check.section("actuation", &self.actuation);
        check.section("feedback", &self.feedback);
        check.section("interop.foxglove", &self.interop.foxglove);
        check.section("console", &self.console);
        check.section("sim", &self.sim);
        self.check_across_sections(check);
    }
}

impl Settings {
    /// Every GPIO pin the robot uses, by its full key.
    fn gpio_pins(&self) -> Vec<(String, u8)> {
        let (wheels, steering) = (&self.actuation.wheels, &self.actuation.steering);
        let range = &self.perception.range;
        let mut pins: Vec<(String, u8)> = [
            ("actuation.wheels.in1", wheels.in1),
            ("actuation.wheels.in2", wheels.in2),
            ("actuation.wheels.in3", wheels.in3),
            ("actuation.wheels.in4", wheels.in4),
            ("actuation.steering.ia1", steering.ia1),
            ("actuation.steering.ia2", steering.ia2),
            ("actuation.steering.ib1", steering.ib1),
            ("actuation.steering.ib2", steering.ib2),
            ("perception.range.trigger_pin", range.trigger_pin),
            ("perception.range.echo_pin", range.echo_pin),
            ("feedback.buzzer.pin", self.feedback.buzzer.pin),
        ]
        .into_iter()
        .map(|(key, pin)| (key.to_owned(), pin))
        .collect();
        // The Pi's I2C bus 1 is GPIO 2 (SDA) and 3 (SCL).
        if self.feedback.display.i2c_bus == 1 {
            pins.push(("feedback.display.i2c_bus (SDA)".into(), 2));
            pins.push(("feedback.display.i2c_bus (SCL)".into(), 3));
        }
        pins
    }

    /// Rules that join two sections; each rejection names both keys.
    fn check_across_sections(&self, check: &mut Checker) {
        // A pin shared by two parts lets one drive the other past its rules: a buzzer on a wheel
        // input turns the wheel with every beep, with no plan and no gate.
        let pins = self.gpio_pins();
        let section = |key: &str| key.rsplit_once('.').map_or(String::new(), |(section, _)| section.to_owned());
        for (index, (key, pin)) in pins.iter().enumerate() {
            let shared = pins[..index].iter().find(|(other, earlier)| earlier == pin && section(other) != section(key));
            if let Some((other, _)) = shared {
                check.reject(key, format!("GPIO {pin} is also {other}: expected a pin of its own"));
            }
        }
        let (simulated, measured) = (self.sim.sensor_period_s, self.perception.range.sensor_period_s);
        check.require("sim.sensor_period_s", simulated == measured, || {
            format!(
                "{simulated} differs from perception.range.sensor_period_s ({measured}): expected the same period, \
                 which the interlock's margin is computed from"
            )
        });
    }
}

/// Where the settings came from.
#[derive(Clone, Debug)]
pub struct Loaded {
    /// The merged and validated configuration.
    pub settings: Settings,
    /// Files merged over the defaults, in order.
    pub files: Vec<PathBuf>,
    /// Keys set from the environment.
    pub env_keys: Vec<String>,
}

/// Why the configuration was rejected.
#[derive(Debug)]
pub enum SettingsError {
    /// The file named by `--config` or `BOTRONKA_CONFIG` does not exist.
    MissingFile(PathBuf),
    /// A file or variable could not be parsed or has a value of the wrong type.
    Parse(String),
    /// Keys unknown or values out of range.
    Invalid(Vec<ConfigIssue>),
}

impl fmt::Display for SettingsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SettingsError::MissingFile(path) => write!(f, "config file {} does not exist", path.display()),
            SettingsError::Parse(message) => write!(f, "{message}"),
            SettingsError::Invalid(issues) => {
                write!(f, "invalid configuration:")?;
                for issue in issues {
                    write!(f, "\n  {issue}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for SettingsError {}

/// The environment the loader reads, passed in so tests never depend on the real one (nor on `/etc`).
#[derive(Clone, Debug, Default)]
pub struct Environ {
    vars: Vec<(String, String)>,
    /// The system-wide file to fall back on; `None` in tests.
    system_config: Option<PathBuf>,
}

impl Environ {
    /// The process environment, with [`SYSTEM_CONFIG`] as the fallback file.
    pub fn current() -> Environ {
        Environ { vars: std::env::vars().collect(), system_config: Some(PathBuf::from(SYSTEM_CONFIG)) }
    }

    /// Just these variables, and no system file.
    pub fn from_pairs<const N: usize>(pairs: [(&str, &str); N]) -> Environ {
        let vars = pairs.iter().map(|(key, value)| ((*key).to_owned(), (*value).to_owned())).collect();
        Environ { vars, system_config: None }
    }

    fn get(&self, key: &str) -> Option<&str> {
        self.vars.iter().find(|(name, _)| name == key).map(|(_, value)| value.as_str())
    }
}

/// The motor pin keys, by section: what `safe-stop` looks for in a file that does not load.
const MOTOR_PIN_KEYS: [(&str, [&str; 4]); 2] =
    [("actuation.wheels", ["in1", "in2", "in3", "in4"]), ("actuation.steering", ["ia1", "ia2", "ib1", "ib2"])];

/// Every motor pin the configuration names, read line by line so that a file that does not
/// load (a typo, a value out of range, broken TOML) still gives the pins it changed. For
/// `safe-stop` only: a pin read this way is lowered, never driven.
pub fn motor_pins_named(explicit: Option<&Path>, environ: &Environ) -> Vec<u8> {
    let chosen = explicit.map(Path::to_owned).or_else(|| environ.get("BOTRONKA_CONFIG").map(PathBuf::from));
    let files: Vec<PathBuf> = chosen.into_iter().chain(environ.system_config.clone()).collect();
    let mut pins = Vec::new();
    for text in files.iter().filter_map(|file| std::fs::read_to_string(file).ok()) {
        let mut section = String::new();
        for line in text.lines().map(|line| line.split('#').next().unwrap_or_default().trim()) {
            if let Some(header) = line.strip_prefix('[').and_then(|rest| rest.strip_suffix(']')) {
                section = header.trim().to_owned();
            } else if let Some((key, value)) = line.split_once('=') {
                let named = MOTOR_PIN_KEYS.iter().any(|(s, keys)| *s == section && keys.contains(&key.trim()));
                pins.extend(value.trim().parse::<u8>().ok().filter(|_| named));
            }
        }
    }
    for (section, keys) in MOTOR_PIN_KEYS {
        for key in keys {
            let variable = format!("BOTRONKA__{}__{}", section.replace('.', "__"), key).to_uppercase();
            pins.extend(environ.get(&variable).and_then(|value| value.trim().parse::<u8>().ok()));
        }
    }
    pins.retain(|pin| *pin <= 27);
    pins
}

/// Loads and validates the configuration; `explicit` is `--config FILE`.
pub fn load(explicit: Option<&Path>, environ: &Environ) -> Result<Loaded, SettingsError> {
    let defaults = File::from_str(DEFAULT_TOML, FileFormat::Toml);
    let known = keys_of(&Config::builder().add_source(defaults.clone()).build().map_err(parse_error)?);

    let mut builder = Config::builder().add_source(defaults);
    let mut files = Vec::new();
    let chosen = explicit.map(Path::to_owned).or_else(|| environ.get("BOTRONKA_CONFIG").map(PathBuf::from));
    match chosen {
        Some(path) if !path.is_file() => return Err(SettingsError::MissingFile(path)),
        Some(path) => files.push(path),
        None => files.extend(environ.system_config.iter().filter(|path| path.is_file()).cloned()),
    }
    for file in &files {
        builder = builder.add_source(File::from(file.as_path()).format(FileFormat::Toml).required(true));
    }
    let env_source = Environment::with_prefix("BOTRONKA")
        .prefix_separator("__")
        .separator("__")
        .try_parsing(true)
        .source(Some(environ.vars.iter().cloned().collect()));
    let env_keys = keys_of(&Config::builder().add_source(env_source.clone()).build().map_err(parse_error)?);
    builder = builder.add_source(env_source);
    if let Some(models) = environ.get("BOTRONKA_MODELS") {
        builder = builder.set_override("paths.models_dir", models).map_err(parse_error)?;
    }
    let merged = builder.build().map_err(parse_error)?;

    let mut issues: Vec<ConfigIssue> = keys_of(&merged)
        .difference(&known)
        .map(|key| ConfigIssue { key: key.clone(), problem: "unknown key: not a setting of Botronka".into() })
        .collect();
    if !issues.is_empty() {
        return Err(SettingsError::Invalid(issues));
    }
    let settings: Settings = merged.try_deserialize().map_err(parse_error)?;
    let mut check = Checker::new();
    settings.validate(&mut check);
    issues = check.into_issues();
    if !issues.is_empty() {
        return Err(SettingsError::Invalid(issues));
    }
    Ok(Loaded { settings, files, env_keys: env_keys.into_iter().collect() })
}

fn parse_error(error: config::ConfigError) -> SettingsError {
    SettingsError::Parse(error.to_string())
}

/// Every leaf key of a config, dotted.
fn keys_of(config: &Config) -> BTreeSet<String> {
    let mut keys = BTreeSet::new();
    if let Ok(table) = config.cache.clone().into_table() {
        for (key, value) in table {
            collect_keys(&key, &value, &mut keys);
        }
    }
    keys
}

fn collect_keys(prefix: &str, value: &Value, keys: &mut BTreeSet<String>) {
    match &value.kind {
        ValueKind::Table(table) => {
            for (key, child) in table {
                collect_keys(&format!("{prefix}.{key}"), child, keys);
            }
        }
        _ => {
            keys.insert(prefix.to_owned());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_audio::PlayerKind;
    use botronka_bus::config::Seconds;
    use botronka_hal::sim::{SimAudio, SimCamera};

    fn write(dir: &tempfile::TempDir, text: &str) -> PathBuf {
        let path = dir.path().join("botronka.toml");
        std::fs::write(&path, text).expect("written");
        path
    }

    /// Every key of `config/default.toml` is read by code other than its declaration and its range
    /// check: a key that nothing reads is a promise the robot does not keep. (A key whose name is
    /// shared with a read field elsewhere can slip through; distinct names are the norm here.)
    #[test]
    fn every_configuration_key_is_read_somewhere() {
        fn leaves(table: &toml::Table, path: &str, out: &mut Vec<(String, String)>) {
            for (key, value) in table {
                match value {
                    toml::Value::Table(inner) => leaves(inner, &format!("{path}{key}."), out),
                    _ => out.push((format!("{path}{key}"), key.clone())),
                }
            }
        }
        fn sources(dir: &Path, out: &mut String) {
            let Ok(entries) = std::fs::read_dir(dir) else { return };
            for entry in entries.flatten() {
                let path = entry.path();
                if path.is_dir() {
                    sources(&path, out);
                } else if path.extension().is_some_and(|ext| ext == "rs") {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    // Only code: no comments, no field declarations, no range checks.
                    let code = text.lines().map(str::trim).filter(|line| {
                        !(line.starts_with("//") || line.starts_with("pub ") || line.contains("check."))
                    });
                    for line in code {
                        out.push_str(line);
                        out.push('\n');
                    }
                }
            }
        }
        let defaults: toml::Table = toml::from_str(DEFAULT_TOML).expect("the defaults parse");
        let mut keys = Vec::new();
        leaves(&defaults, "", &mut keys);
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut code = String::new();
        sources(&root.join("src"), &mut code);
        for krate in std::fs::read_dir(root.join("crates")).expect("crates").flatten() {
            sources(&krate.path().join("src"), &mut code);
        }
        let read = |key: &str| {
            let field = format!(".{key}");
            code.match_indices(&field).any(|(at, _)| {
                code[at + field.len()..].chars().next().is_none_or(|next| !(next.is_alphanumeric() || next == '_'))
            })
        };
        let unread: Vec<&str> = keys.iter().filter(|(_, key)| !read(key)).map(|(path, _)| path.as_str()).collect();
        assert!(unread.is_empty(), "keys of config/default.toml that no code reads: {unread:?}");
    }

    #[test]
    fn the_defaults_are_valid_and_hold_the_originals_values() {
        let loaded = load(None, &Environ::default()).expect("defaults load");
        let settings = loaded.settings;
        assert_eq!(settings.actuation.wheels.in1, 5);
        assert_eq!(settings.perception.range.trigger_pin, 24);
        assert_eq!(settings.feedback.buzzer.pin, 17);
        assert_eq!(settings.feedback.display.address, 0x3C);
        assert_eq!(settings.audio.vad.silence_ms, 700);
        assert_eq!(settings.perception.vision.stable_k, 3);
        assert_eq!(settings.actuation.motion.max_drive_s, Seconds::new(5.0));
        assert_eq!(settings.paths.models_dir, PathBuf::from("/var/lib/botronka/models"));
    }

    #[test]
    fn a_file_overrides_the_defaults_key_by_key() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_drive_s = 3.0\n");
        let loaded = load(Some(&path), &Environ::default()).expect("loads");
        assert_eq!(loaded.settings.actuation.motion.max_drive_s, Seconds::new(3.0));
        assert_eq!(
            loaded.settings.actuation.motion.move_duration_s,
            Seconds::new(0.8),
            "untouched keys keep their defaults"
        );
        assert_eq!(loaded.files, [path]);
    }

    #[test]
    fn unknown_keys_are_rejected_by_name() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_speed = 3.0\n[camera]\nfps = 10\n");
        let error = load(Some(&path), &Environ::default()).expect_err("unknown keys").to_string();
        assert!(error.contains("actuation.motion.max_speed: unknown key"), "{error}");
        assert!(error.contains("camera.fps: unknown key"), "{error}");
    }

    #[test]
    fn a_mode_is_one_of_its_names_and_an_empty_setting_is_unset() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[sim]\ncamera = \"photos\"\naudio = \"speech\"\nspeaker_dir = \"/tmp/replies\"\n");
        let sim = load(Some(&path), &Environ::default()).expect("loads").settings.sim;
        assert_eq!((sim.camera, sim.audio), (SimCamera::Photos, SimAudio::Speech));
        assert_eq!((sim.speaker_dir, sim.display_dir), (Some(PathBuf::from("/tmp/replies")), None));
        let defaults = load(None, &Environ::default()).expect("defaults load").settings;
        assert_eq!((defaults.audio.tts.player, defaults.audio.tts.device), (PlayerKind::Cpal, None));

        let path = write(&dir, "[sim]\ncamera = \"video\"\n");
        let error = load(Some(&path), &Environ::default()).expect_err("no such camera").to_string();
        assert!(error.contains(r#""video": expected one of names, photos"#) && error.contains("sim.camera"), "{error}");
    }

    #[test]
    fn a_time_is_seconds_whole_or_not_and_never_negative() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_drive_s = 3\nloop_s = 0.025\n");
        let motion = load(Some(&path), &Environ::default()).expect("loads").settings.actuation.motion;
        assert_eq!(motion.max_drive_s.duration(), std::time::Duration::from_secs(3));
        assert_eq!(motion.loop_s.duration(), std::time::Duration::from_millis(25));
        let path = write(&dir, "[actuation.motion]\ndeadman_s = -0.5\n");
        let error = load(Some(&path), &Environ::default()).expect_err("negative").to_string();
        assert!(error.contains("-0.5 is not a time: expected a number of seconds, 0 or more"), "{error}");
        assert!(error.contains("deadman_s"), "{error}");
    }

    #[test]
    fn each_name_of_the_robot_is_one_word() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[audio.wake]\nnames = [\"botronka\", \"little bot\"]\n");
        let error = load(Some(&path), &Environ::default()).expect_err("two words").to_string();
        assert!(error.contains(r#"audio.wake.names: "little bot" is not one word: expected letters only"#), "{error}");
    }

    #[test]
    fn out_of_range_values_name_the_key_and_the_range() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_drive_s = 100.0\n[audio.vad]\naggressiveness = 7\n");
        let error = load(Some(&path), &Environ::default()).expect_err("out of range").to_string();
        assert!(error.contains("actuation.motion.max_drive_s: 100 is out of range: expected 0.1 to 30"), "{error}");
        assert!(error.contains("audio.vad.aggressiveness: 7 is out of range: expected 0 to 3"), "{error}");
    }

    #[test]
    fn the_live_view_is_off_on_loopback_by_default_and_its_address_must_be_one() {
        let defaults = load(None, &Environ::default()).expect("defaults load").settings.interop.foxglove;
        assert_eq!((defaults.enabled, defaults.bind.as_str(), defaults.port), (false, "127.0.0.1", 8765));
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[interop.foxglove]\nbind = \"localhost:8765\"\n");
        let error = load(Some(&path), &Environ::default()).expect_err("not an address").to_string();
        assert!(
            error.contains(
                "interop.foxglove.bind: \"localhost:8765\" is not an IP address: expected one such as 127.0.0.1"
            ),
            "{error}"
        );
    }

    #[test]
    fn a_pin_shared_by_two_parts_is_rejected_naming_both_keys() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[feedback.buzzer]\npin = 5\n[perception.range]\necho_pin = 3\n");
        let error = load(Some(&path), &Environ::default()).expect_err("shared pins").to_string();
        assert!(
            error.contains("feedback.buzzer.pin: GPIO 5 is also actuation.wheels.in1: expected a pin of its own"),
            "a beep would turn the left wheel: {error}"
        );
        assert!(error.contains("feedback.display.i2c_bus (SCL): GPIO 3 is also perception.range.echo_pin"), "{error}");
        let path = write(&dir, "[feedback.display]\ni2c_bus = 3\n[perception.range]\necho_pin = 3\n");
        load(Some(&path), &Environ::default()).expect("I2C bus 3 leaves GPIO 3 free");
    }

    #[test]
    fn the_simulated_sensor_measures_at_perceptions_period_and_plans_live_at_most_a_second() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[sim]\nsensor_period_s = 0.3\n[actuation.motion]\ncommand_ttl_s = 2.0\n");
        let error = load(Some(&path), &Environ::default()).expect_err("inconsistent").to_string();
        assert!(
            error.contains("sim.sensor_period_s: 0.3 differs from perception.range.sensor_period_s (0.1)"),
            "{error}"
        );
        assert!(error.contains("actuation.motion.command_ttl_s: 2 is out of range: expected 0.05 to 1"), "{error}");
    }

    #[test]
    fn motor_pins_are_read_from_a_file_that_does_not_load_and_from_the_environment() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path =
            write(&dir, "[actuation.steering]\nia1 = 7 # moved\nib2 = 99\n[feedback.buzzer]\npin = 8\nnot toml\n");
        let environ = Environ::from_pairs([("BOTRONKA__ACTUATION__WHEELS__IN4", "9")]);
        assert!(load(Some(&path), &environ).is_err());
        assert_eq!(motor_pins_named(Some(&path), &environ), [7, 9], "no GPIO 99, and the buzzer is no motor");
    }

    #[test]
    fn wrong_types_name_the_key() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_drive_s = \"fast\"\n");
        let error = load(Some(&path), &Environ::default()).expect_err("wrong type").to_string();
        assert!(error.contains("max_drive_s"), "{error}");
    }

    #[test]
    fn a_missing_explicit_file_is_an_error() {
        let error = load(Some(Path::new("/nonexistent/botronka.toml")), &Environ::default()).expect_err("missing");
        assert_eq!(error.to_string(), "config file /nonexistent/botronka.toml does not exist");
    }

    #[test]
    fn environment_variables_override_files_and_models_dir() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = write(&dir, "[actuation.motion]\nmax_drive_s = 3.0\n");
        let environ = Environ::from_pairs([
            ("BOTRONKA_CONFIG", path.to_str().expect("utf-8")),
            ("BOTRONKA__ACTUATION__MOTION__MAX_DRIVE_S", "4"),
            ("BOTRONKA_MODELS", "../shared/models"),
            ("BOTRONKA_LLAMA_SERVER", "/opt/llama-server"),
        ]);
        let loaded = load(None, &environ).expect("loads");
        assert_eq!(loaded.settings.actuation.motion.max_drive_s, Seconds::new(4.0));
        assert_eq!(loaded.settings.paths.models_dir, PathBuf::from("../shared/models"));
        assert_eq!(loaded.files, [path]);
        assert_eq!(loaded.env_keys, ["actuation.motion.max_drive_s"]);
    }

    #[test]
    fn an_unknown_environment_key_is_rejected() {
        let environ = Environ::from_pairs([("BOTRONKA__MOTION__MAX_DRIVE_S", "4")]);
        let error = load(None, &environ).expect_err("unknown").to_string();
        assert!(error.contains("motion.max_drive_s: unknown key"), "{error}");
    }
}
