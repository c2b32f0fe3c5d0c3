//! The command line. Logs go to stderr; stdout carries only command output.
//!
//! Exit codes: 0 success, 1 failure (the output says why), 2 usage error, 78 bad configuration.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};

use crate::commands;
use crate::settings::{Environ, LogFormat, load};

/// Exit code for a configuration that cannot be used (sysexits' EX_CONFIG; systemd does not restart on it).
pub const EXIT_CONFIG: u8 = 78;

#[derive(Debug, Parser)]
#[command(name = "botronka", version, about = "Companion robot runtime for the Raspberry Pi 5")]
struct Cli {
    /// Configuration file merged over the defaults (else BOTRONKA_CONFIG, else /etc/botronka/botronka.toml).
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Log format on stderr (overrides log.format).
    #[arg(long, global = true, value_enum)]
    log_format: Option<LogFormat>,
    /// Write every bus envelope to FILE: JSON lines for `.jsonl`, MCAP (Foxglove, Lichtblick) for `.mcap`.
    #[arg(long, global = true, value_name = "FILE")]
    record: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the robot on its hardware, as configured.
    Run,
    /// Run the robot in a simulated world.
    Sim {
        /// Scenario file (default: the built-in scenario).
        #[arg(long, value_name = "FILE")]
        scenario: Option<PathBuf>,
    },
    /// The simulator for a while in a world that keeps changing, with a random fault every minute:
    /// prints memory growth, live tasks, tick lateness and whether every fault was recovered in time.
    Soak {
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10_000))]
        minutes: u32,
        /// Seed of the world and its faults: the same seed, the same run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Print the merged configuration and the files merged, or the errors.
    CheckConfig,
    /// Talk to the agent in text, one utterance per line on stdin, as someone with the given trust.
    Chat {
        /// The trust of the person talking: unknown, guest, friend or owner (any case).
        #[arg(long, value_name = "LEVEL", default_value = "unknown")]
        trust: botronka_bus::Trust,
        /// Talk as this person of the people database (their name and trust); overrides --trust.
        #[arg(long = "as", value_name = "NAME", conflicts_with = "trust")]
        as_person: Option<String>,
        /// Use the fast path only, even when an LLM is configured.
        #[arg(long)]
        no_llm: bool,
        /// Print one JSON object per input line on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The people database: list, add (the first OWNER is made here), promote, remove, identify.
    People {
        /// The database file (default: `paths.people_db`).
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
        #[command(subcommand)]
        command: commands::people::PeopleCommand,
    },
    /// Run the robot's VAD, whisper and wake matching on recorded WAV files (any rate, mono or
    /// stereo): the speech segments, their text, whether each is a wake phrase, and the STT time.
    Listen {
        #[arg(required = true, value_name = "FILE.wav")]
        files: Vec<PathBuf>,
        /// Print one JSON object per file on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Feed a recording (`--record FILE`) into the pure cores and report the first divergence.
    Replay {
        #[arg(value_name = "FILE")]
        file: PathBuf,
    },
    /// Check every part once (I2C, display, buzzer, range, camera, microphone, speaker, the echo
    /// canceller; the motors with --motors): pass or fail each, exit 0 only if all pass.
    Selftest {
        /// Also pulse each wheel direction for 0.3 s and sweep the steering.
        #[arg(long)]
        motors: bool,
        /// Check the simulator's devices instead of the robot's.
        #[arg(long)]
        sim: bool,
        /// Check only this part (repeatable; the motors still need --motors).
        #[arg(long = "part", value_name = "PART", value_parser = clap::builder::PossibleValuesParser::new(commands::selftest::PARTS))]
        parts: Vec<String>,
    },
    /// Draw the seven emotions as PNG files (what `cargo xtask faces` puts in docs/faces).
    Faces {
        /// Folder to write `<EMOTION>.png` into.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Print the web console's login token (`paths.data_dir/console-token`), creating it when missing.
    ConsoleToken,
    /// Set every motor pin low, whatever state the robot was left in (systemd's ExecStopPost).
    SafeStop {
        /// Act on the simulator's GPIO state file (`sim.gpio_state_file`) instead of the real pins.
        #[arg(long)]
        sim: bool,
    },
}

/// Parses the command line, runs the command, and returns its exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let loaded = match load(cli.config.as_deref(), &Environ::current()) {
        Ok(loaded) => loaded,
        Err(error) => {
            eprintln!("botronka: {error}");
            // The wheels must stop whatever the configuration says: safe-stop still tries.
            if let Command::SafeStop { sim } = cli.command {
                let fallback = load(None, &Environ::current()).or_else(|_| load(None, &Environ::default()));
                let named = crate::settings::motor_pins_named(cli.config.as_deref(), &Environ::current());
                if let Ok(fallback) = fallback
                    && let Err(error) = commands::robot::safe_stop(&fallback.settings, &named, sim)
                {
                    eprintln!("botronka: {error:#}");
                }
            }
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let settings = Arc::new(loaded.settings.clone());
    crate::logging::init(cli.log_format.unwrap_or(settings.log.format), &settings.log.filter);
    let outcome = match cli.command {
        Command::CheckConfig => commands::config::print_config(&loaded),
        Command::Sim { scenario } => commands::robot::simulate(settings, scenario.as_deref(), cli.record.as_deref()),
        Command::Soak { minutes, seed } => commands::robot::soak(settings, minutes, seed),
        Command::Run => commands::robot::run_robot(Arc::clone(&settings), cli.record.as_deref()),
        Command::SafeStop { sim } => commands::robot::safe_stop(&settings, &[], sim),
        Command::Faces { out } => commands::faces::faces(&out),
        Command::ConsoleToken => commands::config::console_token(&settings),
        Command::People { db, command } => commands::people::run(&settings, db, command),
        Command::Listen { files, json } => commands::listen::run(&settings, &files, json),
        Command::Replay { file } => commands::replay::run(&settings, &file),
        Command::Selftest { motors, sim, parts } => {
            commands::selftest::main(Arc::clone(&settings), motors, sim, &parts)
        }
        Command::Chat { trust, as_person, no_llm, json } => {
            commands::chat::chat(&settings, trust, as_person, no_llm, json)
        }
    };
    match outcome {
        Ok(code) => code,
        Err(error) => {
            eprintln!("botronka: {error:#}");
            ExitCode::FAILURE
        }
    }
}
