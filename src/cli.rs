//! The command line. Logs go to stderr; stdout carries only command output.
//!
//! Exit codes: 0 success, 1 failure (the output says why), 2 usage error, 78 bad configuration.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use botronka_hal::sim::Scenario;
use clap::{Parser, Subcommand};
use tokio_util::sync::CancellationToken;

use crate::output::print_stdout;
use crate::settings::{Environ, LogFormat, Settings, load};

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
        command: crate::people_cli::PeopleCommand,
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
    /// Check every part once (I2C, display, buzzer, range, camera, microphone, speaker; the motors
    /// with --motors): pass or fail each, exit 0 only if all pass.
    Selftest {
        /// Also pulse each wheel direction for 0.3 s and sweep the steering.
        #[arg(long)]
        motors: bool,
        /// Check the simulator's devices instead of the robot's.
        #[arg(long)]
        sim: bool,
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

fn console_token(settings: &Settings) -> anyhow::Result<ExitCode> {
    let token = botronka_console::auth::load_or_create_token(&botronka_console::token_path(&settings.paths.data_dir))?;
    crate::output::print_stdout(&format!("{token}\n"));
    Ok(ExitCode::SUCCESS)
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
                    && let Err(error) = safe_stop(&fallback.settings, &named, sim)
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
        Command::CheckConfig => print_config(&loaded),
        Command::Sim { scenario } => simulate(settings, scenario.as_deref(), cli.record.as_deref()),
        Command::Soak { minutes, seed } => soak(settings, minutes, seed),
        Command::Run => run_robot(Arc::clone(&settings), cli.record.as_deref()),
        Command::SafeStop { sim } => safe_stop(&settings, &[], sim),
        Command::Faces { out } => faces(&out),
        Command::ConsoleToken => console_token(&settings),
        Command::People { db, command } => crate::people_cli::run(&settings, db, command),
        Command::Listen { files, json } => crate::listen_cli::run(&settings, &files, json),
        Command::Replay { file } => crate::replay::main(&settings, &file),
        Command::Selftest { motors, sim } => crate::selftest::main(Arc::clone(&settings), motors, sim),
        Command::Chat { trust, as_person, no_llm, json } => chat(&settings, trust, as_person, no_llm, json),
    };
    match outcome {
        Ok(code) => code,
        Err(error) => {
            eprintln!("botronka: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn print_config(loaded: &crate::settings::Loaded) -> anyhow::Result<ExitCode> {
    let mut out = String::from("# defaults: built in (config/default.toml)\n");
    for file in &loaded.files {
        out.push_str(&format!("# merged file: {}\n", file.display()));
    }
    for key in &loaded.env_keys {
        out.push_str(&format!("# from the environment: {key}\n"));
    }
    out.push_str(&toml::to_string(&loaded.settings).context("cannot print the configuration as TOML")?);
    print_stdout(&out);
    // A missing model is a warning: the configuration is valid, and the rest of the robot works.
    for missing in crate::parts::missing_parts(&loaded.settings) {
        eprintln!("botronka: warning: {:?} will not work: {}", missing.part, missing.problem);
    }
    Ok(ExitCode::SUCCESS)
}

fn simulate(settings: Arc<Settings>, scenario: Option<&Path>, record: Option<&Path>) -> anyhow::Result<ExitCode> {
    let scenario = match scenario {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("cannot read scenario {}", path.display()))?;
            Scenario::parse(&path.display().to_string(), &text)?
        }
        None => Scenario::parse("built-in", crate::sim::BUILTIN_SCENARIO)?,
    };
    let report = runtime()?.block_on(async {
        let interrupt = CancellationToken::new();
        tokio::spawn(cancel_on_signal(interrupt.clone()));
        crate::sim::run(settings, &scenario, record, interrupt).await
    })?;
    print_stdout(&report.render());
    Ok(if report.passed() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn soak(settings: Arc<Settings>, minutes: u32, seed: u64) -> anyhow::Result<ExitCode> {
    let report = runtime()?.block_on(async {
        let interrupt = CancellationToken::new();
        tokio::spawn(cancel_on_signal(interrupt.clone()));
        crate::soak::soak(settings, minutes, seed, interrupt).await
    })?;
    print_stdout(&report.render());
    Ok(if report.passed() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

#[cfg(not(feature = "rpi"))]
fn run_robot(_settings: Arc<Settings>, _record: Option<&Path>) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this build has no hardware drivers (built without the `rpi` feature); run `botronka sim` instead")
}

/// The robot on its hardware until SIGINT/SIGTERM, telling systemd how it is when run as a unit.
#[cfg(feature = "rpi")]
fn run_robot(settings: Arc<Settings>, record: Option<&Path>) -> anyhow::Result<ExitCode> {
    use crate::app::{Devices, children, initial_state};
    use crate::supervisor::{Exit, Supervisor};

    runtime()?.block_on(async {
        let bus = botronka_bus::Bus::new(settings.bus.capacity, initial_state(&settings));
        let channels = crate::app::Channels::new();
        let recorder =
            record.map(|path| botronka_bus::Recorder::start(path, bus.tap(), channels.viewer_feeds())).transpose()?;
        let devices = Devices::robot(&settings);
        let shutdown = CancellationToken::new();
        tokio::spawn(cancel_on_signal(shutdown.clone()));
        let children = children(&settings, &devices, &channels);
        // Under systemd (Type=notify): READY once the robot is up, the watchdog fed while it is healthy.
        let told = shutdown.child_token();
        let systemd = crate::systemd::attend(&bus, &children, told.clone());
        let announcing = crate::parts::announce(&bus, &crate::parts::missing_parts(&settings));
        let supervisor = children.into_iter().fold(
            Supervisor::new(
                bus.clone(),
                settings.supervisor.clone(),
                shutdown,
                std::sync::Arc::clone(&devices.safe_stop),
            ),
            Supervisor::child,
        );
        let exit = supervisor.run().await;
        if let Some(announcing) = announcing {
            announcing.abort();
        }
        told.cancel();
        if let Some(systemd) = systemd {
            let _ = systemd.await;
        }
        bus.close_taps();
        if let Some(recorder) = recorder {
            recorder.finish()?;
        }
        Ok(match exit {
            Exit::Shutdown => ExitCode::SUCCESS,
            Exit::Escalated { .. } => ExitCode::FAILURE,
        })
    })
}

/// The last line of defence after a crash the process could not catch (SIGKILL, SIGSEGV, SIGILL in
/// an inference library): set every motor pin low from a fresh process.
/// Lowers every pin the robot ever drives: the configured motor pins, the ones a configuration
/// that did not load names (`named`), and, always, the compiled-in defaults (a changed or broken
/// configuration must not leave the old pins driving).
fn safe_stop(settings: &Settings, named: &[u8], sim: bool) -> anyhow::Result<ExitCode> {
    let defaults = load(None, &Environ::default()).context("the built-in configuration does not load")?;
    let mut pins: Vec<u8> = crate::app::motor_pins(settings).to_vec();
    pins.extend(crate::app::motor_pins(&defaults.settings));
    pins.extend(named);
    pins.sort_unstable();
    pins.dedup();
    if sim {
        let path = settings
            .sim
            .gpio_state_file
            .as_deref()
            .context("sim.gpio_state_file is not set: there is no simulated GPIO to stop")?;
        let mut levels = match botronka_hal::sim::read_pin_file(path) {
            Ok(levels) => levels,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => Default::default(),
            Err(error) => return Err(error).with_context(|| format!("cannot read {}", path.display())),
        };
        levels.extend(pins.iter().map(|pin| (*pin, false)));
        botronka_hal::sim::write_pin_file(path, &levels).with_context(|| format!("cannot write {}", path.display()))?;
    } else {
        crate::app::lower_motor_pins(&pins)?;
    }
    let listed: Vec<String> = pins.iter().map(u8::to_string).collect();
    print_stdout(&format!("motor pins {} set low\n", listed.join(", ")));
    Ok(ExitCode::SUCCESS)
}

/// The real agent and policy on typed text: how people try the robot without a microphone, and how
/// the agent is tested end to end.
fn chat(
    settings: &Settings,
    trust: botronka_bus::Trust,
    as_person: Option<String>,
    no_llm: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    use std::io::BufRead as _;

    use botronka_cognition::llm::{LlamaServer, Llm};
    use botronka_cognition::{AgentCore, AgentSettings, Heard, Now, clock_now};

    let (person, trust) = match as_person {
        Some(name) => {
            let db = botronka_perception::people::PeopleDb::load(&settings.paths.people_db)?;
            let known = db.find(&name).ok_or_else(|| {
                let names: Vec<&str> = db.people().iter().map(|p| p.name.as_str()).collect();
                anyhow::anyhow!(
                    "--as {name:?}: not in the people database {} (known: {})",
                    settings.paths.people_db.display(),
                    if names.is_empty() { "nobody".to_owned() } else { names.join(", ") }
                )
            })?;
            (Some(known.name.to_string()), known.trust)
        }
        None => (None, trust),
    };
    let runtime = runtime()?;
    // People administration goes to a vision child without a camera on the configured database.
    let (desk, jobs) = botronka_bus::people::PeopleDesk::channel();
    let eyes = botronka_perception::vision::VisionDevices {
        faces: None,
        people_db: settings.paths.people_db.clone(),
        recovers: false,
        jobs,
        snapshots: None,
    };
    let state = crate::app::initial_state(settings);
    let vision_ctx =
        botronka_bus::ActorContext::new(botronka_bus::Bus::new(64, state.clone()), CancellationToken::new());
    let vision_config = settings.perception.vision.clone();
    runtime.spawn(async move { botronka_perception::vision::run(vision_ctx, &vision_config, eyes).await });
    let llm = if no_llm || !settings.cognition.llm.enabled {
        None
    } else {
        let client = LlamaServer::new(settings.cognition.llm.client_settings())?;
        let ready = runtime.block_on(async { tokio::time::timeout(Duration::from_secs(2), client.ready()).await });
        if ready == Ok(true) {
            Some(Arc::new(client) as Arc<dyn Llm>)
        } else {
            tracing::warn!(url = %settings.cognition.llm.url, "llama-server is not ready; answering with the fast path only");
            None
        }
    };
    let agent = AgentSettings { llm, ..crate::app::agent_settings(settings) };
    let mut core = AgentCore::new(agent.core());
    // Whoever types is alone with the robot, with the trust they chose.
    let requester = botronka_bus::policy::Requester::alone(person, trust);
    let started = runtime.block_on(async { tokio::time::Instant::now() });
    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let now = Now { since_start: started.elapsed(), clock: clock_now() };
        let heard = Heard { text: line, turn: None, speech_ended: now.since_start, typed_by: Some(requester.clone()) };
        let told = runtime.block_on(tell(&mut core, now, heard, &agent, &desk, &state));
        print_stdout(&format!("{}\n", if json { told.json().to_string() } else { told.text() }));
    }
    Ok(ExitCode::SUCCESS)
}

/// One typed turn, carried out as far as `botronka chat` can: nothing moves, people change.
#[derive(Debug, Default)]
struct Told {
    utterance: String,
    reply: Option<botronka_bus::Reply>,
    said: Vec<String>,
    /// The people database was asked to change: the decision is what was said about it.
    administered: bool,
}

impl Told {
    /// The decided reply; for a change of people, what was said about it.
    fn reply(&self) -> botronka_bus::Reply {
        match &self.reply {
            Some(reply) if !self.administered => reply.clone(),
            _ => {
                let outcome = botronka_cognition::administration(&self.utterance, &self.said.join(" "));
                botronka_bus::Reply {
                    user_text: outcome.utterance,
                    route: outcome.route,
                    decision: outcome.decision,
                    allowed: true,
                    refusal: None,
                }
            }
        }
    }

    /// The reply as the JSON line `chat --json` prints.
    fn json(&self) -> serde_json::Value {
        self.reply().verdict_json()
    }

    /// The reply as `chat` prints it for people.
    fn text(&self) -> String {
        let mut reply = format!("> {}\n{}", self.utterance.trim(), self.said.join(" "));
        if let Some(plan) = self.reply().allowed_motion() {
            let how = match (plan.follow_target_cm, plan.duration_s) {
                (Some(cm), _) => format!(" at {cm} cm"),
                (None, Some(s)) => format!(" for {s} s"),
                (None, None) => String::new(),
            };
            reply.push_str(&format!("  [{}{how}]", plan.action));
        }
        reply
    }
}

/// Runs `heard` through the agent's core to the end of its turn: the LLM consulted, people
/// changes asked of the vision child behind `desk`; motion is only reported.
async fn tell(
    core: &mut botronka_cognition::AgentCore,
    now: botronka_cognition::Now,
    heard: botronka_cognition::Heard,
    agent: &botronka_cognition::AgentSettings,
    desk: &botronka_bus::people::PeopleDesk,
    state: &botronka_bus::RuntimeState,
) -> Told {
    use botronka_bus::{Event, SpeechKind};
    use botronka_cognition::{Effect, Input};

    let mut told = Told { utterance: heard.text.clone(), ..Told::default() };
    let mut input = Some(Input::Heard(heard));
    while let Some(next) = input.take() {
        for effect in core.step(now, next, state) {
            match effect {
                Effect::Publish { event: Event::ReplyDecided(reply), .. } => told.reply = Some(reply),
                Effect::Publish { event: Event::Say(speech), .. } if speech.kind == SpeechKind::Reply => {
                    told.said.push(speech.text);
                }
                Effect::Publish { .. } => {}
                Effect::Consult { request, budget, .. } => {
                    // The reply is printed whole: its sentences as they stream are not needed here.
                    let (sentences, _) = tokio::sync::mpsc::unbounded_channel();
                    let consultation = match &agent.llm {
                        Some(llm) => {
                            botronka_cognition::consult(&**llm, &request, budget, &sentences, &agent.rules).await
                        }
                        None => botronka_cognition::Consultation::Failed("no LLM".into()),
                    };
                    input = Some(Input::Consulted { consultation, said: String::new() });
                }
                // Reported by the reply's verdict; nothing moves here.
                Effect::Move { announce, .. } => told.said.extend(announce),
                Effect::ChangePeople { change, .. } => {
                    let outcome = desk.ask(change.clone(), agent.people.answer_timeout, |_| {}).await;
                    told.said.push(botronka_cognition::admin::result_speech(&change, &outcome));
                    told.administered = true;
                }
            }
        }
    }
    told
}

fn faces(out: &Path) -> anyhow::Result<ExitCode> {
    use botronka_feedback::{Screen, render};
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    for emotion in botronka_bus::Emotion::ALL {
        let screen =
            Screen { emotion, subtitle: "42cm anna FRIEND".into(), mic_on: emotion == botronka_bus::Emotion::Happy };
        let path = out.join(format!("{emotion}.png"));
        render(&screen).write_png(&path, 4)?;
        print_stdout(&format!("{}\n", path.display()));
    }
    Ok(ExitCode::SUCCESS)
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")
}

/// Cancels `token` on SIGINT or SIGTERM.
async fn cancel_on_signal(token: CancellationToken) {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = terminate => {}
    }
    tracing::info!("signal received; shutting down");
    token.cancel();
}
