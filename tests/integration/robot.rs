//! Whole-robot tests: scenarios under paused time with the simulated HAL, and the command line.

use botronka_bus::config::Seconds;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use botronka::settings::{Environ, Settings, load};
use botronka::sim;
use botronka::supervisor::Exit;
use botronka_hal::sim::Scenario;
use tokio_util::sync::CancellationToken;

use crate::common;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn settings() -> Arc<Settings> {
    Arc::new(common::test_settings())
}

async fn simulate(text: &str) -> sim::SimReport {
    let scenario = Scenario::parse("test", text).expect("scenario parses");
    sim::run(settings(), &scenario, None, CancellationToken::new()).await.expect("simulation runs")
}

#[tokio::test(start_paused = true)]
async fn the_built_in_scenario_passes() {
    let report = simulate(sim::BUILTIN_SCENARIO).await;
    assert!(report.passed(), "{}", report.render());
    assert_eq!(report.exit, Exit::Shutdown);
}

/// R21 in simulated time: the soak's world and faults hold its expectations (the real-time soak
/// is `cargo xtask soak`, ten minutes of it in `cargo xtask test`).
#[tokio::test(start_paused = true)]
async fn a_soak_recovers_every_fault_and_leaks_no_tasks() {
    for seed in 1..=6 {
        let report = botronka::soak::soak(settings(), 3, seed, CancellationToken::new()).await.expect("runs");
        assert!(report.passed(), "seed {seed}: {}", report.render());
        assert_eq!(report.faults, 3);
        assert!(report.samples.len() >= 18 && report.lateness.len() > 3000, "{}", report.render());
    }
}

#[tokio::test(start_paused = true)]
async fn people_talk_over_the_robot_and_stop_it_by_voice_out_of_view() {
    let report = simulate(&std::fs::read_to_string(data("talking_over.scenario")).expect("readable")).await;
    assert!(report.passed(), "{}", report.render());
}

#[tokio::test(start_paused = true)]
async fn unbounded_follow_targets_are_refused_aloud_and_backing_up_stops_after_a_second() {
    let report = simulate(
        r#"duration 12 s
known "anna" as friend
at 500 ms: person "anna" appears
at 4 s: says "follow me at fifty metres"
at 6 s: says "go back for ten seconds"
expect by 4500 ms: said "i can't follow: i can only follow at 23 to 300 centimetres"
expect by 6100 ms: wheels moving
"#,
    )
    .await;
    assert!(report.passed(), "{}", report.render());
    let recording = report.world.wheel_log();
    let back = recording.iter().find(|(_, c)| *c == botronka_hal::WheelCommand::Backward).expect("backed up").0;
    let stop = recording.iter().rev().find(|(_, c)| *c == botronka_hal::WheelCommand::Stop).expect("stopped").0;
    assert_eq!(stop - back, std::time::Duration::from_secs(1), "ten seconds asked, one driven: nothing sees behind");
}

#[tokio::test(start_paused = true)]
async fn a_failing_expectation_fails_the_run_and_says_why() {
    let report = simulate(&std::fs::read_to_string(data("failing.scenario")).expect("readable")).await;
    assert!(!report.passed());
    let rendered = report.render();
    assert!(rendered.contains("FAIL  line 4: expect by 900 ms: wheels moving (never seen)"), "{rendered}");
    assert!(rendered.contains("ok    line 3"), "{rendered}");
}

#[tokio::test(start_paused = true)]
async fn an_injected_panic_is_restarted_with_the_configured_backoff_while_the_others_run() {
    let report = simulate(
        "duration 2950 ms
         at 1 s: crash stt
         expect by 1 s: actor stt failed
         expect by 1100 ms: actor stt restarted
         expect never: actor range failed
         expect by 2900 ms: event distance_measured",
    )
    .await;
    assert!(report.passed(), "{}", report.render());
    let rendered = report.render();
    assert!(rendered.contains("failures: stt ×1"), "{rendered}");
    let readings: usize = rendered
        .split("range: ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|count| count.parse().ok())
        .expect("a range line");
    assert!((27..=30).contains(&readings), "one reading per 100 ms throughout, less dropped echoes: {rendered}");
}

#[tokio::test(start_paused = true)]
async fn a_range_finder_that_keeps_crashing_stops_the_motors_and_escalates() {
    // max_restarts 5 within 30 s: the sixth crash escalates. Each crash lands after the previous
    // restart's backoff (0.1, 0.2, 0.4, 0.8, 1.6 s) has brought the child back.
    let crashes: String = [1, 2, 3, 4, 5, 7].iter().map(|s| format!("at {s} s: crash range\n")).collect();
    let report = simulate(&format!("duration 10 s\n{crashes}expect by 7 s: event stop\n")).await;
    assert_eq!(report.exit, Exit::Escalated { child: botronka_bus::Source::Range });
    assert!(!report.passed(), "an escalated run never passes");
    assert!(report.render().contains("escalated: critical child range kept failing; motors stopped"));
}

#[tokio::test(start_paused = true)]
async fn a_recording_of_the_run_reads_back() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("bus.jsonl");
    let scenario = Scenario::parse("test", "duration 1 s").expect("parses");
    sim::run(settings(), &scenario, Some(&path), CancellationToken::new()).await.expect("runs");
    let recording = botronka_bus::read_recording(&path).expect("reads back");
    assert!(recording.len() > 10, "{} envelopes", recording.len());
    assert!(recording.windows(2).all(|pair| pair[1].seq == pair[0].seq + 1), "gapless, in order");
}

/// The robot's binary with its console off: every run of it would serve the console on the same
/// port, so a run still shutting down (or a robot running beside the tests) would fail the next.
fn robot_process() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_botronka"));
    command.env("BOTRONKA__CONSOLE__ENABLED", "false");
    command
}

fn botronka(args: &[&str]) -> std::process::Output {
    robot_process().args(args).env_remove("BOTRONKA_CONFIG").env_remove("RUST_LOG").output().expect("botronka runs")
}

fn path(name: &str) -> String {
    data(name).display().to_string()
}

#[test]
fn sim_exits_0_when_every_expectation_holds() {
    let out = botronka(&["--config", &path("test.toml"), "sim", "--scenario", &path("short.scenario")]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("expectations: 2 held, 0 failed"), "{stdout}");
}

#[test]
fn sim_exits_1_when_an_expectation_fails() {
    let out = botronka(&["--config", &path("test.toml"), "sim", "--scenario", &path("failing.scenario")]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("FAIL  line 4"));
}

#[test]
fn sim_rejects_a_malformed_scenario_naming_the_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario = dir.path().join("bad.scenario");
    std::fs::write(&scenario, "duration 2 s\nat 1 s: teleport home\n").expect("written");
    let out = botronka(&["--config", &path("test.toml"), "sim", "--scenario", &scenario.display().to_string()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("bad.scenario line 2") && stderr.contains("expected `person"), "{stderr}");
}

#[test]
fn console_token_prints_the_token_it_made_once() {
    let dir = tempfile::tempdir().expect("temp dir");
    let token = || {
        let out = robot_process()
            .args(["--config", &path("test.toml"), "console-token"])
            .env("BOTRONKA__PATHS__DATA_DIR", dir.path())
            .output()
            .expect("botronka runs");
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).expect("text")
    };
    let first = token();
    assert_eq!(first.trim().len(), 64, "{first:?}");
    assert_eq!(token(), first, "the same token every time");
    assert_eq!(std::fs::read_to_string(dir.path().join("console-token")).expect("kept"), first);
}

#[test]
fn check_config_with_an_unknown_key_exits_78_and_names_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("botronka.toml");
    std::fs::write(&config, "[actuation.motion]\nmax_drive_s = 3.0\nturbo = true\n").expect("written");
    let out = botronka(&["check-config", "--config", &config.display().to_string()]);
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("actuation.motion.turbo: unknown key"), "{stderr}");
    assert!(out.stdout.is_empty(), "errors go to stderr only");
}

#[test]
fn check_config_prints_the_merged_config_and_the_files() {
    let out = botronka(&["check-config", "--config", &path("test.toml")]);
    assert_eq!(out.status.code(), Some(0));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("# merged file: {}", path("test.toml"))), "{stdout}");
    let printed: toml::Table = stdout.parse().expect("the output is valid TOML");
    assert_eq!(printed["log"]["filter"].as_str(), Some("warn"), "the file's value won");
    assert_eq!(printed["actuation"]["motion"]["max_drive_s"].as_float(), Some(5.0), "defaults fill the rest");
}

/// A missing model is a warning naming the file: the configuration itself is valid.
#[test]
fn check_config_warns_about_each_missing_model() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = robot_process()
        .args(["check-config", "--config", &path("test.toml")])
        .env("BOTRONKA_MODELS", dir.path())
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(0));
    let stderr = String::from_utf8_lossy(&out.stderr);
    for file in ["ggml-tiny.en-q8_0.bin", "face_detection_yunet.onnx", "dlib_face_recognition_resnet_model_v1.onnx"] {
        assert!(stderr.contains("warning: ") && stderr.contains(file), "{file}: {stderr}");
    }
}

#[test]
fn an_out_of_range_environment_value_exits_78() {
    let out = robot_process()
        .args(["check-config", "--config", &path("test.toml")])
        .env("BOTRONKA__ACTUATION__MOTION__MAX_DRIVE_S", "100")
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("actuation.motion.max_drive_s: 100 is out of range"));
}

#[test]
fn usage_errors_exit_2() {
    assert_eq!(botronka(&["fly"]).status.code(), Some(2));
}

fn wheels_driving(levels: &std::collections::BTreeMap<u8, bool>) -> bool {
    levels.get(&5) == Some(&true) && levels.get(&13) == Some(&true)
}

/// `botronka sim` driving forward, its simulated GPIO mirrored to a file: the process, the file and
/// the config, once the wheels turn.
fn driving_sim(dir: &Path) -> (std::process::Child, std::path::PathBuf, String) {
    driving_sim_with(dir, &[])
}

/// [`driving_sim`] with more environment variables.
#[allow(clippy::disallowed_methods)] // polls another process's file with real sleeps
fn driving_sim_with(
    dir: &Path,
    environment: &[(&str, &std::ffi::OsStr)],
) -> (std::process::Child, std::path::PathBuf, String) {
    let gpio = dir.join("gpio.json");
    let config = dir.join("botronka.toml");
    let toml = format!(
        "[log]\nfilter = \"warn\"\nformat = \"human\"\n[sim]\ngpio_state_file = {:?}\n",
        gpio.display().to_string()
    );
    std::fs::write(&config, toml).expect("config written");
    let scenario = dir.join("drive.scenario");
    std::fs::write(&scenario, "duration 30 s\nat 200 ms: command \"move forward for five seconds\" as owner\n")
        .expect("scenario written");
    let config = config.display().to_string();
    let sim = robot_process()
        .args(["--config", &config, "sim", "--scenario", &scenario.display().to_string()])
        .envs(environment.iter().copied())
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("sim starts");
    let mut waited = 0;
    while !botronka_hal::sim::read_pin_file(&gpio).is_ok_and(|levels| wheels_driving(&levels)) {
        assert!(waited < 200, "the simulated robot never started driving");
        std::thread::sleep(std::time::Duration::from_millis(50));
        waited += 1;
    }
    (sim, gpio, config)
}

/// R16: SIGTERM while driving stops the wheels, every child is joined, and the process exits on
/// its own (no safe-stop needed).
#[test]
#[allow(clippy::disallowed_methods)] // waits for another process with real sleeps
fn a_sigterm_while_driving_stops_the_wheels_and_ends_the_process() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut sim, gpio, _config) = driving_sim(dir.path());
    let sent = Command::new("kill").args(["-TERM", &sim.id().to_string()]).status().expect("kill runs");
    assert!(sent.success());
    let mut waited = 0;
    let status = loop {
        if let Some(status) = sim.try_wait().expect("waitable") {
            break status;
        }
        // The children get supervisor.shutdown_grace_s (2 s); far past that the process is stuck.
        assert!(waited < 1000, "still running 20 s after SIGTERM");
        std::thread::sleep(std::time::Duration::from_millis(20));
        waited += 1;
    };
    assert!(status.code().is_some(), "ended by itself, not by a signal: {status:?}");
    let after = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
    for pin in [5, 6, 13, 19] {
        assert_eq!(after.get(&pin), Some(&false), "wheel pin {pin} after SIGTERM: {after:?}");
    }
}

/// A process killed mid-drive cannot stop its own wheels; `safe-stop` from a fresh process does.
#[test]
#[allow(clippy::disallowed_methods)] // polls another process's file with real sleeps
fn safe_stop_lowers_every_motor_pin_after_a_sigkill_mid_drive() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut sim, gpio, config) = driving_sim(dir.path());
    sim.kill().expect("SIGKILL");
    sim.wait().expect("reaped");
    let left = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
    assert!(wheels_driving(&left), "the killed process left the wheels driving: {left:?}");

    let out = botronka(&["--config", &config, "safe-stop", "--sim"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout), "motor pins 5, 6, 12, 13, 16, 19, 20, 21 set low\n");
    let after = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
    for pin in [5, 6, 13, 19, 12, 20, 16, 21] {
        assert_eq!(after.get(&pin), Some(&false), "motor pin {pin} after safe-stop: {after:?}");
    }
}

/// A duration as the unit file writes it (`2s`, `500ms`).
fn unit_duration(unit: &str, key: &str) -> std::time::Duration {
    let value = unit
        .lines()
        .find_map(|line| line.strip_prefix(key).and_then(|rest| rest.strip_prefix('=')))
        .unwrap_or_else(|| panic!("the unit sets {key}"));
    let (number, scale) = match value.strip_suffix("ms") {
        Some(ms) => (ms, 0.001),
        None => (value.strip_suffix('s').unwrap_or_else(|| panic!("{key}={value}: seconds or ms")), 1.0),
    };
    std::time::Duration::from_secs_f64(number.parse::<f64>().expect("a number") * scale)
}

/// R22: a frozen process (SIGSTOP) stops the wheels within about 2 s. Its watchdog pings stop, and
/// the service manager does what the shipped unit says: after `WatchdogSec` without a ping, SIGABRT
/// (`WatchdogSignal`'s default), SIGKILL after `TimeoutAbortSec`, then `ExecStopPost`, `safe-stop`.
/// systemd is not PID 1 on a build machine, so the test plays it over a real `NOTIFY_SOCKET`, with
/// the timings read from deploy/botronka.service.
#[test]
#[allow(clippy::disallowed_methods)] // plays the service manager with real time
fn a_frozen_process_has_its_wheels_stopped_by_the_watchdog_within_about_two_seconds() {
    use std::os::unix::net::UnixDatagram;
    use std::time::{Duration, Instant};

    let unit = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/botronka.service"))
        .expect("the unit");
    let (watchdog, abort) = (unit_duration(&unit, "WatchdogSec"), unit_duration(&unit, "TimeoutAbortSec"));
    assert!(watchdog + abort <= Duration::from_millis(2500), "a freeze may drive for {watchdog:?} + {abort:?}");
    assert!(unit.contains("ExecStopPost=/usr/local/bin/botronka --config /etc/botronka/botronka.toml safe-stop"));

    let dir = tempfile::tempdir().expect("temp dir");
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("a notify socket");
    socket.set_read_timeout(Some(Duration::from_millis(20))).expect("a timeout");
    let usec = watchdog.as_micros().to_string();
    let (mut sim, gpio, config) = driving_sim_with(
        dir.path(),
        &[("NOTIFY_SOCKET", socket_path.as_os_str()), ("WATCHDOG_USEC", std::ffi::OsStr::new(&usec))],
    );
    let (mut ready, mut last_ping) = (false, None);
    let listen = |ready: &mut bool, last_ping: &mut Option<Instant>| {
        let mut message = [0u8; 256];
        while let Ok(length) = socket.recv(&mut message) {
            let text = String::from_utf8_lossy(&message[..length]);
            *ready |= text.lines().any(|line| line == "READY=1");
            if text.lines().any(|line| line == "WATCHDOG=1") {
                *last_ping = Some(Instant::now());
            }
        }
    };
    let waiting = Instant::now();
    while !(ready && last_ping.is_some()) {
        assert!(waiting.elapsed() < Duration::from_secs(30), "the simulator never told us it was ready and well");
        listen(&mut ready, &mut last_ping);
    }

    let sent = Command::new("kill").args(["-STOP", &sim.id().to_string()]).status().expect("kill runs");
    assert!(sent.success());
    let frozen = Instant::now();
    // The manager's side: the pings stop; past WatchdogSec it aborts, then kills.
    while last_ping.expect("pinged").elapsed() < watchdog {
        listen(&mut ready, &mut last_ping);
        assert!(frozen.elapsed() < Duration::from_secs(10), "a frozen process kept feeding the watchdog");
    }
    let abort_sent = Command::new("kill").args(["-ABRT", &sim.id().to_string()]).status().expect("kill runs");
    assert!(abort_sent.success());
    std::thread::sleep(abort);
    let frozen_pins = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
    assert!(wheels_driving(&frozen_pins), "frozen, only the manager can stop the wheels: {frozen_pins:?}");
    sim.kill().expect("SIGKILL");
    sim.wait().expect("reaped");
    let out = botronka(&["--config", &config, "safe-stop", "--sim"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let stopped = frozen.elapsed();
    let after = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
    assert!(!wheels_driving(&after), "{after:?}");
    // The figure for the note; timing depends on the machine, so only a gross bound is checked.
    eprintln!("a frozen process: wheels stopped {stopped:?} after the freeze");
    assert!(stopped < watchdog + abort + Duration::from_secs(5), "{stopped:?}");
}

/// `safe-stop` runs after the unit stops, whatever the configuration: broken, not TOML at all,
/// missing or with changed pins, it lowers the pins the file names and the built-in ones always.
#[test]
fn safe_stop_lowers_the_pins_whatever_the_configuration() {
    let dir = tempfile::tempdir().expect("temp dir");
    let gpio = dir.path().join("gpio.json");
    let driving: std::collections::BTreeMap<u8, bool> = [(5, true), (13, true), (17, true), (26, true)].into();
    let broken = dir.path().join("broken.toml");
    std::fs::write(
        &broken,
        "[actuation.wheels]\nin1 = 26 # moved\n[actuation.motion]\nmax_drive_s = 300.0\nturbo = true\n",
    )
    .expect("written");
    let not_toml = dir.path().join("not_toml.toml");
    std::fs::write(&not_toml, "[actuation.wheels]\nin1 = 26\nthis is not TOML\n").expect("written");
    let changed = dir.path().join("changed.toml");
    std::fs::write(&changed, "[actuation.wheels]\nin1 = 26\n").expect("written");
    let missing = dir.path().join("missing.toml");
    for (config, code) in [(&broken, 78), (&not_toml, 78), (&missing, 78), (&changed, 0)] {
        botronka_hal::sim::write_pin_file(&gpio, &driving).expect("pins high");
        let out = robot_process()
            .args(["--config", &config.display().to_string(), "safe-stop", "--sim"])
            .env("BOTRONKA__SIM__GPIO_STATE_FILE", &gpio)
            .output()
            .expect("runs");
        assert_eq!(out.status.code(), Some(code), "{}: {}", config.display(), String::from_utf8_lossy(&out.stderr));
        let after = botronka_hal::sim::read_pin_file(&gpio).expect("readable");
        for pin in [5, 13] {
            assert_eq!(after.get(&pin), Some(&false), "built-in pin {pin} with {}: {after:?}", config.display());
        }
        if config != &missing {
            assert_eq!(after.get(&26), Some(&false), "the pin {} names too: {after:?}", config.display());
        }
        assert_eq!(after.get(&17), Some(&true), "the buzzer pin is not a motor pin");
    }
}

/// `botronka people --db FILE ARGS` with the test configuration (no face engine needed).
fn people_cli(db: &Path, args: &[&str]) -> std::process::Output {
    let mut all = vec!["--config".to_owned(), path("test.toml"), "people".into(), "--db".into()];
    all.push(db.display().to_string());
    all.extend(args.iter().map(|arg| (*arg).to_owned()));
    botronka(&all.iter().map(String::as_str).collect::<Vec<_>>())
}

fn people_file(people: &[(&str, &str)]) -> String {
    let listed: Vec<String> = people
        .iter()
        .map(|(name, trust)| {
            format!(r#"{{"name": "{name}", "trust": "{trust}", "embeddings": {{"dlib": [0.6, 0.8]}}, "samples": 1, "enrolled_ms": 0}}"#)
        })
        .collect();
    format!(r#"{{"schema": 1, "people": [{}]}}"#, listed.join(", "))
}

/// No file in `dir` was moved aside as a corrupt database.
fn assert_nothing_moved_aside(dir: &Path) {
    let names: Vec<String> =
        std::fs::read_dir(dir).expect("dir").flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    assert!(!names.iter().any(|name| name.contains("corrupt")), "{names:?}");
}

#[test]
fn a_people_command_on_a_file_that_is_no_people_database_is_refused_and_moves_nothing() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("robot.toml");
    std::fs::write(&config, "[actuation.wheels]\nin1 = 5\n").expect("written");
    let out = people_cli(&config, &["promote", "anna", "friend"]);
    assert_eq!(out.status.code(), Some(1));
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains(&format!("the people database {} is not valid", config.display())), "{said}");
    assert_eq!(std::fs::read_to_string(&config).expect("still there"), "[actuation.wheels]\nin1 = 5\n");
    assert_nothing_moved_aside(dir.path());
}

/// Two writers at once (the robot and the CLI, or two CLIs) never lose each other's change.
#[test]
fn people_writers_at_once_lose_no_change() {
    let dir = tempfile::tempdir().expect("temp dir");
    let db = dir.path().join("people.json");
    std::fs::write(&db, people_file(&[("Yassine", "OWNER"), ("Anna", "GUEST"), ("Bob", "GUEST")])).expect("written");
    let writers: Vec<_> = ["anna", "bob"]
        .into_iter()
        .map(|name| {
            let db = db.clone();
            std::thread::spawn(move || {
                (0..12)
                    .map(|round| people_cli(&db, &["promote", name, if round % 2 == 0 { "guest" } else { "friend" }]))
                    .filter(|out| out.status.code() != Some(0))
                    .map(|out| String::from_utf8_lossy(&out.stderr).into_owned())
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for writer in writers {
        assert_eq!(writer.join().expect("writer"), Vec::<String>::new(), "every write succeeded");
    }
    let listed = people_cli(&db, &["list"]);
    let listed = String::from_utf8_lossy(&listed.stdout);
    assert!(
        listed.contains("Anna\tFRIEND") && listed.contains("Bob\tFRIEND"),
        "each writer's last change stands: {listed}"
    );
}

#[test]
fn an_import_of_the_originals_files_reads_back_and_a_mixed_one_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (db, faces, trust) =
        (dir.path().join("people.json"), dir.path().join("face_db.json"), dir.path().join("trust_map.json"));
    std::fs::write(&faces, r#"{"anna": [0.1, 0.2, 0.3, 0.4], "Bob": [0.4, 0.3, 0.2, 0.1]}"#).expect("written");
    std::fs::write(&trust, r#"{"anna": "Friend", "Bob": "OWNER"}"#).expect("written");
    let imported = people_cli(
        &db,
        &["import", "--face-db", &faces.display().to_string(), "--trust-map", &trust.display().to_string()],
    );
    assert_eq!(imported.status.code(), Some(0), "{}", String::from_utf8_lossy(&imported.stderr));
    let listed = people_cli(&db, &["list"]);
    assert_eq!(listed.status.code(), Some(0), "what import wrote loads: {}", String::from_utf8_lossy(&listed.stderr));
    let listed = String::from_utf8_lossy(&listed.stdout);
    assert!(listed.contains("Anna\tFRIEND\tsface") && listed.contains("Bob\tOWNER\tsface"), "{listed}");
    let before = std::fs::read_to_string(&db).expect("readable");
    std::fs::write(&faces, r#"{"carl": [0.1, 0.2, 0.3, 0.4], "dora": [0.5, 0.5]}"#).expect("written");
    let mixed = people_cli(
        &db,
        &["import", "--face-db", &faces.display().to_string(), "--trust-map", &trust.display().to_string()],
    );
    assert_eq!(mixed.status.code(), Some(1));
    let said = String::from_utf8_lossy(&mixed.stderr);
    assert!(said.contains(r#""dora": expected 4 numbers like the others, found 2"#), "{said}");
    assert_eq!(std::fs::read_to_string(&db).expect("readable"), before, "nothing imported");
}

/// `botronka people list | head -1`: the reader goes away, the command ends quietly.
#[test]
fn output_into_a_closed_pipe_ends_quietly() {
    let dir = tempfile::tempdir().expect("temp dir");
    let db = dir.path().join("people.json");
    let people: Vec<String> = (0..6000u32)
        .map(|n| {
            // A name is letters: the digits of n spelt a to j.
            let letters: String =
                n.to_string().chars().filter_map(|d| char::from_digit(d.to_digit(10)? + 10, 20)).collect();
            format!("Anna {letters}")
        })
        .collect();
    let listed: Vec<(&str, &str)> = people.iter().map(|name| (name.as_str(), "GUEST")).collect();
    std::fs::write(&db, people_file(&listed)).expect("written");
    let mut child = robot_process()
        .args(["--config", &path("test.toml"), "people", "--db"])
        .arg(&db)
        .arg("list")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starts");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("ends");
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{said}");
    assert!(!said.contains("panicked"), "{said}");
}

#[test]
fn safe_stop_without_real_gpio_says_why() {
    let out = botronka(&["--config", &path("test.toml"), "safe-stop"]);
    if cfg!(feature = "rpi") {
        // With the rpi feature on a machine without /dev/gpiomem it fails opening the GPIO.
        assert_ne!(out.status.code(), Some(0));
    } else {
        assert_eq!(out.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&out.stderr).contains("built without the `rpi` feature"));
    }
}

mod interlock {
    use super::*;
    use proptest::prelude::*;
    use std::time::Duration;

    /// One simulated approach: the robot drives forward at `cm_per_s` for `drive_s`, an obstacle
    /// starts `distance_cm` ahead and comes at it at `obstacle_cm_per_s`. Returns the closest true
    /// gap while the wheels turned (coasting included) and the settings used.
    fn approach(
        cm_per_s: f64,
        distance_cm: f32,
        obstacle_cm_per_s: f32,
        command_at_ms: u64,
        drive_s: u32,
    ) -> (f32, Arc<Settings>, bool) {
        let mut settings = (*super::settings()).clone();
        settings.actuation.motion.cm_per_s = cm_per_s;
        settings.sim.speed_cm_per_s = cm_per_s as f32;
        let settings = Arc::new(settings);
        let scenario = format!(
            "duration 8 s\nat 100 ms: obstacle at {distance_cm} cm closing at {obstacle_cm_per_s} cm/s\n\
             at {command_at_ms} ms: command \"move forward for {drive_s} seconds\" as owner\n"
        );
        let scenario = Scenario::parse("approach", &scenario).expect("parses");
        let runtime =
            tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build().expect("runtime");
        let report =
            runtime.block_on(sim::run(Arc::clone(&settings), &scenario, None, CancellationToken::new())).expect("runs");
        let world = &report.world;
        let closest = (0..8000u64)
            .step_by(5)
            .map(Duration::from_millis)
            .filter(|t| world.moving_at(*t))
            .filter_map(|t| world.true_distance_at(t))
            .fold(f32::INFINITY, f32::min);
        // With room to drive when the command came, the robot must have driven.
        let room = world.true_distance_at(Duration::from_millis(command_at_ms)).is_some_and(|cm| cm > 45.0);
        let log = world.wheel_log();
        let drove = log.iter().any(|(_, command)| *command == botronka_hal::WheelCommand::Forward);
        // The wheels never turn outside the lease: from the command to its stated duration (plus coasting).
        let lease_end = Duration::from_millis(command_at_ms) + Duration::from_secs(drive_s.into());
        let coast = settings.sim.stop_latency_s.duration();
        let outside = (0..8000u64)
            .step_by(5)
            .map(Duration::from_millis)
            .any(|t| world.moving_at(t) && (t < Duration::from_millis(command_at_ms) || t > lease_end + coast));
        assert!(!outside, "moved outside its lease");
        (closest, settings, !room || drove)
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// The closest approach while moving is never below stop − cm_per_s × (sensor period + stop latency).
        #[test]
        fn the_robot_never_drives_into_an_obstacle(
            cm_per_s in proptest::sample::select(vec![15.0, 25.0, 40.0]),
            distance_cm in 40.0f32..200.0,
            obstacle_cm_per_s in 0.0f32..50.0,
            command_at_ms in 150u64..1500,
            drive_s in 1u32..6,
        ) {
            let (closest, settings, drove_when_it_could) = approach(cm_per_s, distance_cm, obstacle_cm_per_s, command_at_ms, drive_s);
            prop_assert!(drove_when_it_could, "the robot refused to drive with room ahead");
            let motion = &settings.actuation.motion;
            let blind = settings.perception.range.sensor_period_s.duration() + settings.sim.stop_latency_s.duration();
            let bound = motion.stop_distance_cm - motion.cm_per_s * blind.as_secs_f64();
            prop_assert!(f64::from(closest) >= bound, "closest {closest:.2} cm < bound {bound:.2} cm");
        }
    }

    #[test]
    fn the_robot_stops_short_of_a_still_obstacle() {
        let (closest, _, drove) = approach(25.0, 100.0, 0.0, 200, 5);
        assert!(drove);
        assert!((18.0..23.0).contains(&closest), "stopped with {closest:.1} cm to go");
    }
}

/// `botronka chat --json --no-llm ARGS` on `lines`, with the people database at `people_db`.
fn chat_as(args: &[&str], people_db: &Path, lines: &str) -> std::process::Output {
    use std::io::Write as _;
    let mut child = robot_process()
        .args(["--config", &path("test.toml"), "chat", "--json", "--no-llm"])
        .args(args)
        .env("BOTRONKA__PATHS__PEOPLE_DB", people_db)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("chat starts");
    child.stdin.take().expect("stdin").write_all(lines.as_bytes()).expect("written");
    child.wait_with_output().expect("chat ends")
}

fn replies(out: &std::process::Output) -> Vec<serde_json::Value> {
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(|line| serde_json::from_str(line).expect("a JSON line")).collect()
}

fn chat(trust: &str, lines: &str) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().expect("temp dir");
    replies(&chat_as(&["--trust", trust], &dir.path().join("people.json"), lines))
}

/// `chat` reads the robot's database but never recovers it: a corrupt file stays where it is.
#[test]
fn chat_on_a_corrupt_people_database_leaves_it_where_it_is() {
    let dir = tempfile::tempdir().expect("temp dir");
    let db_path = dir.path().join("people.json");
    std::fs::write(&db_path, "{\"schema\": 1, \"people\": [{\"na").expect("written");
    let answered = replies(&chat_as(&["--trust", "owner"], &db_path, "hello\n"));
    assert_eq!(answered.len(), 1, "{answered:?}");
    assert_eq!(std::fs::read_to_string(&db_path).expect("still there"), "{\"schema\": 1, \"people\": [{\"na");
    assert_nothing_moved_aside(dir.path());
}

#[test]
fn chat_as_a_person_of_the_database_takes_their_trust_and_the_owner_administers_by_text() {
    use botronka_bus::Trust;
    use botronka_bus::people::PersonName;
    use botronka_perception::people::{PeopleDb, Person};
    let dir = tempfile::tempdir().expect("temp dir");
    let db_path = dir.path().join("people.json");
    let mut db = PeopleDb::load(&db_path).expect("empty");
    for (name, trust) in [("Yassine", Trust::Owner), ("Anna", Trust::Guest)] {
        let name = PersonName::parse(name).expect("a name");
        db.add(Person::new(name, trust, "dlib", vec![1.0], 1)).expect("added");
    }
    db.save().expect("saved");
    let anna = replies(&chat_as(
        &["--as", "ANNA"],
        &db_path,
        "move forward
",
    ));
    assert_eq!(anna[0]["policy"]["allowed"], false, "a guest");
    let owner = replies(&chat_as(
        &["--as", "yassine"],
        &db_path,
        "make anna a friend
my name is Bob
",
    ));
    assert_eq!(owner[0]["decision"]["speak"], "Done. Anna is now a friend.");
    assert_eq!(owner[1]["decision"]["speak"], "I already know you as Yassine.");
    assert_eq!(PeopleDb::load(&db_path).expect("reads").find("anna").map(|p| p.trust), Some(Trust::Friend));
    let anna = replies(&chat_as(
        &["--as", "anna"],
        &db_path,
        "move forward
",
    ));
    assert_eq!(anna[0]["motion"]["action"], "forward", "a friend now");
    let nobody = chat_as(
        &["--as", "zed"],
        &db_path,
        "hi
",
    );
    assert_eq!(nobody.status.code(), Some(1));
    let error = String::from_utf8_lossy(&nobody.stderr);
    assert!(error.contains("--as \"zed\": not in the people database") && error.contains("Yassine, Anna"), "{error}");
}

#[test]
fn chat_refuses_motion_to_a_guest_and_moves_for_a_friend() {
    let guest = chat("guest", "move forward\n");
    assert_eq!(guest[0]["policy"]["allowed"], false);
    assert!(guest[0]["policy"]["reason"].as_str().is_some_and(|reason| !reason.is_empty()));
    assert!(guest[0]["motion"].is_null());
    let friend = chat("FRIEND", "move forward\nturn left for two seconds\n");
    assert_eq!(friend[0]["motion"]["action"], "forward");
    assert!(friend[0]["motion"]["duration_s"].is_null(), "no duration stated: the default applies");
    assert_eq!(friend[1]["motion"]["action"], "left");
    assert_eq!(friend[1]["motion"]["duration_s"], 2.0);
    assert_eq!(friend[0]["route"], "fast");
    let keys: Vec<&str> = friend[0].as_object().expect("object").keys().map(String::as_str).collect();
    assert_eq!(keys, ["utterance", "route", "decision", "policy", "motion"]);
}

#[test]
fn chat_alright_is_never_motion_at_any_trust() {
    for trust in ["unknown", "guest", "friend", "owner"] {
        let replies = chat(trust, "alright then\nthat's right\nI left my keys\n");
        assert_eq!(replies.len(), 3);
        for reply in replies {
            assert!(reply["motion"].is_null(), "{trust}: {reply}");
        }
    }
}

#[test]
fn chat_answers_one_line_per_utterance_in_order() {
    let replies = chat("owner", "hello\n\nstop\nwhat is your name\n");
    let utterances: Vec<&str> = replies.iter().filter_map(|reply| reply["utterance"].as_str()).collect();
    assert_eq!(utterances, ["hello", "stop", "what is your name"], "blank lines are not utterances");
    assert_eq!(replies[1]["motion"]["action"], "stop");
}

#[test]
fn chat_rejects_an_unknown_trust_level() {
    let out = botronka(&["--config", &path("test.toml"), "chat", "--trust", "superuser"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected one of unknown, guest, friend, owner"));
}

/// The real llama-server with a real GGUF (Gemma 3 270M): `cargo xtask test` installs both and
/// points BOTRONKA_LLAMA_SERVER and BOTRONKA_LLM_MODEL at them.
mod real_llm {
    use super::*;
    use botronka_cognition::llm::{LlamaServer, Llm, LlmDecision, LlmRequest};
    use botronka_cognition::server::{LlamaProcess, ServerError, ServerSettings, ServerSpec, run_llm_server};
    use std::time::Duration;

    fn engine(variable: &str, what: &str) -> PathBuf {
        let path = std::env::var_os(variable).map(PathBuf::from).unwrap_or_else(|| {
            panic!("real engine missing: {what} not found; set {variable} (cargo xtask test installs it into ~/.cache/botronka/venv)")
        });
        assert!(path.is_file(), "real engine missing: {what} at {} ({variable}) does not exist", path.display());
        path
    }

    fn models_dir() -> PathBuf {
        std::env::var_os("BOTRONKA_MODELS")
            .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models"), PathBuf::from)
    }

    /// The real engine on a free loopback port, one thread.
    fn spec() -> ServerSpec {
        let port =
            std::net::TcpListener::bind("127.0.0.1:0").expect("a free port").local_addr().expect("address").port();
        let template = models_dir().join("llm/gemma3.jinja");
        assert!(template.is_file(), "real engine missing: chat template {} not found", template.display());
        ServerSpec {
            binary: engine("BOTRONKA_LLAMA_SERVER", "llama-server"),
            model: engine("BOTRONKA_LLM_MODEL", "the GGUF model"),
            chat_template: Some(template),
            port,
            threads: 1,
            context: 2048,
        }
    }

    fn client_settings(port: u16) -> botronka_cognition::llm::LlmSettings {
        let mut settings = load(None, &Environ::default()).expect("defaults").settings.cognition.llm.client_settings();
        settings.url = format!("http://127.0.0.1:{port}");
        settings.temperature = 0.0;
        settings.request_timeout = Duration::from_secs(90);
        settings
    }

    async fn start() -> (LlamaProcess, LlamaServer) {
        let spec = spec();
        let mut process = LlamaProcess::spawn(&spec).expect("llama-server starts");
        let client = LlamaServer::new(client_settings(spec.port)).expect("client");
        process.wait_ready(&client, Duration::from_secs(120)).await.expect("llama-server loads its model");
        (process, client)
    }

    /// The pid of the llama-server listening on `port`, from /proc.
    fn server_pid(port: u16) -> Option<u32> {
        let wanted = format!("--port\0{port}\0");
        std::fs::read_dir("/proc").ok()?.flatten().find_map(|entry| {
            let pid: u32 = entry.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
            String::from_utf8_lossy(&cmdline).contains(&wanted).then_some(pid)
        })
    }

    /// The `llm` child spawns the real server, notices when it is killed, and stops it on shutdown.
    #[tokio::test]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_llm_child_supervises_a_real_llama_server() {
        let spec = spec();
        let port = spec.port;
        let settings = ServerSettings {
            spawn: Some(spec),
            client: client_settings(port),
            startup_timeout: Duration::from_secs(120),
            health_every: Duration::from_secs(1),
        };
        let client = LlamaServer::new(client_settings(port)).expect("client");
        let bus = botronka_bus::Bus::new(64, botronka_bus::RuntimeState::default());
        // A crash: the child reports the exit, so the supervisor restarts it.
        let ctx = botronka_bus::ActorContext::new(bus.clone(), CancellationToken::new());
        let crashed = tokio::spawn(run_llm_server(ctx, settings.clone()));
        while !client.ready().await {
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let pid = server_pid(port).expect("llama-server runs");
        assert!(Command::new("kill").args(["-9", &pid.to_string()]).status().expect("kill runs").success());
        let outcome = tokio::time::timeout(Duration::from_secs(10), crashed).await.expect("noticed").expect("joined");
        // Killed before or after the child saw it ready: either way the child reports the death.
        let reported = matches!(&outcome, Err(ServerError::Exited(_)))
            || matches!(&outcome, Err(ServerError::NotReady(failure)) if failure.to_string().contains("exited"));
        assert!(reported, "{outcome:?}");
        // A shutdown: the server is stopped and reaped.
        let shutdown = CancellationToken::new();
        let ctx = botronka_bus::ActorContext::new(bus, shutdown.clone());
        let running = tokio::spawn(run_llm_server(ctx, settings));
        while !client.ready().await {
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        shutdown.cancel();
        let outcome = tokio::time::timeout(Duration::from_secs(10), running).await.expect("stopped").expect("joined");
        assert!(outcome.is_ok(), "{outcome:?}");
        assert_eq!(server_pid(port), None, "no llama-server left behind");
    }

    /// Routing on 20 utterances: motion requests come back as commands the grammar reads as motion,
    /// chat without a command. Every completed reply matches the schema.
    #[tokio::test]
    #[ignore = "real engine: cargo xtask test"]
    async fn motion_comes_back_as_commands_and_chat_as_chat() {
        let (_process, client) = start().await;
        let grammar = botronka_bus::motion::Grammar::default();
        let motion = [
            "move forward",
            "turn left",
            "go backward",
            "drive forward for two seconds",
            "turn right",
            "back up a little",
            "spin to the left",
            "go forward please",
            "reverse for one second",
            "follow me",
        ];
        let chat = [
            "tell me a joke",
            "what do ladybugs eat",
            "how are you today",
            "what is your favourite colour",
            "tell me something about ladybugs",
            "who made you",
            "do you like music",
            "what is the capital of france",
            "sing me a song",
            "what is two plus two",
        ];
        let mut routed = [0, 0];
        for (utterance, wants_motion) in motion.iter().map(|u| (u, true)).chain(chat.iter().map(|u| (u, false))) {
            let request = LlmRequest { utterance: (*utterance).into(), history: Vec::new() };
            let completion = client.complete(&request).await.expect("a completion");
            let completed = completion.finish_reason.as_deref() != Some("length");
            let decision: Option<LlmDecision> = serde_json::from_str(&completion.content).ok();
            assert!(
                !completed || decision.is_some(),
                "a completed reply must match the schema: {:?}",
                completion.content
            );
            let timings = &completion.timings;
            eprintln!(
                "llm: {utterance:?} → {:?} (prompt {} ms, predicted {} ms, {} tok/s)",
                completion.content, timings["prompt_ms"], timings["predicted_ms"], timings["predicted_per_second"]
            );
            let decided = decision.filter(|_| completed).map(|reply| reply.decision(&grammar));
            let moves = decided.as_ref().is_some_and(|d| d.command.is_some_and(|c| c.plan().is_some()));
            let chats = decided.as_ref().is_some_and(|d| d.command.is_none());
            if (wants_motion && moves) || (!wants_motion && chats) {
                routed[usize::from(!wants_motion)] += 1;
            }
        }
        eprintln!("llm routing: motion {}/10 → commands, chat {}/10 → no command", routed[0], routed[1]);
        assert!(routed[0] >= 9, "{} of 10 motion requests came back as motion commands", routed[0]);
        assert!(routed[1] >= 9, "{} of 10 chat prompts came back without a command", routed[1]);
    }

    #[tokio::test]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_agent_answers_what_only_the_llm_can_through_the_gate() {
        let (_process, client) = start().await;
        // Streamed: the whole sentences that came before the end begin the decision's speech.
        let (sentences, mut streamed) = tokio::sync::mpsc::unbounded_channel();
        let request = LlmRequest { utterance: "tell me three things about ladybugs".into(), history: Vec::new() };
        let decision = client.decide(&request, &sentences).await.expect("a usable decision");
        assert!(!decision.speak.is_empty());
        let mut early = String::new();
        while let Ok(sentence) = streamed.try_recv() {
            early.push_str(&sentence);
        }
        eprintln!("streamed {early:?} before the whole reply {:?}", decision.speak);
        assert!(decision.speak.starts_with(early.trim_end()), "{early:?} / {:?}", decision.speak);
        // Whatever the model says, a guest's motion request through the LLM never moves the robot.
        use botronka_cognition::{AgentCore, Effect, Heard, Input, Now};
        let settings = load(None, &Environ::default()).expect("defaults").settings;
        let agent = botronka::app::agent_settings(&settings);
        let mut core = AgentCore::new(botronka_cognition::CoreSettings { llm: true, ..agent.core() });
        let now = Now { since_start: Duration::ZERO, clock: botronka_cognition::clock_now() };
        let state = botronka::app::initial_state(&settings);
        let guest = botronka_bus::policy::Requester::alone(None, botronka_bus::Trust::Guest);
        let heard = Heard {
            text: "could you roll ahead a bit".into(),
            turn: None,
            speech_ended: Duration::ZERO,
            typed_by: Some(guest),
        };
        let mut effects = core.step(now, Input::Heard(heard), &state);
        if let Some(Effect::Consult { request, .. }) = effects.last().cloned() {
            let consultation =
                botronka_cognition::consult(&client, &request, Duration::from_secs(60), &sentences, &agent.rules).await;
            effects.extend(core.step(now, Input::Consulted { consultation, said: String::new() }, &state));
        }
        assert!(!effects.iter().any(|effect| matches!(effect, Effect::Move { .. })), "{effects:?}");
    }
}

/// `botronka people` with the real face engine on the fixture photos.
mod real_faces {
    use super::*;

    pub(super) fn fixtures() -> PathBuf {
        let dir = std::env::var_os("BOTRONKA_FIXTURES")
            .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/faces"), PathBuf::from);
        assert!(dir.is_dir(), "real engine missing: the fixture photos {} (set BOTRONKA_FIXTURES)", dir.display());
        dir
    }

    fn people(db: &Path, args: &[&str]) -> std::process::Output {
        let models = std::env::var_os("BOTRONKA_MODELS")
            .expect("real engine missing: BOTRONKA_MODELS (cargo xtask test sets it)");
        robot_process()
            .args(["--config", &path("test.toml"), "people", "--db"])
            .arg(db)
            .args(args)
            .env("BOTRONKA_MODELS", models)
            .output()
            .expect("botronka runs")
    }

    /// The simulator with the photo camera: the real face engine recognises the enrolled friend,
    /// who may turn the robot, and never names the stranger (real time: inference takes real time).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_simulator_recognises_people_from_their_photos() {
        let mut settings = settings().as_ref().clone();
        settings.sim.camera = botronka_hal::sim::SimCamera::Photos;
        settings.sim.fixtures_dir = fixtures().display().to_string();
        settings.paths.models_dir =
            std::env::var_os("BOTRONKA_MODELS").expect("real engine missing: BOTRONKA_MODELS").into();
        let text = std::fs::read_to_string(data("photos.scenario")).expect("readable");
        let scenario = Scenario::parse("photos.scenario", &text).expect("parses");
        let report = sim::run(Arc::new(settings), &scenario, None, CancellationToken::new()).await.expect("runs");
        assert!(report.passed(), "{}", report.render());
    }

    #[test]
    #[ignore = "real engine: cargo xtask test"]
    fn the_first_owner_is_added_from_photos_and_identified_in_a_group() {
        let dir = tempfile::tempdir().expect("temp dir");
        let (photos, db) = (dir.path().join("obama"), dir.path().join("people.json"));
        std::fs::create_dir(&photos).expect("folder");
        for name in ["obama_1.jpg", "obama_2.jpg"] {
            std::fs::copy(fixtures().join(name), photos.join(name)).expect("copied");
        }
        let added =
            people(&db, &["add", "barack obama", "--trust", "OWNER", "--from-images", photos.to_str().expect("utf-8")]);
        assert_eq!(added.status.code(), Some(0), "{}", String::from_utf8_lossy(&added.stderr));
        assert_eq!(String::from_utf8_lossy(&added.stdout), "added Barack Obama as OWNER from 2 photos (dlib)\n");
        let again =
            people(&db, &["add", "Barack Obama", "--trust", "guest", "--from-images", photos.to_str().expect("utf-8")]);
        assert_eq!(again.status.code(), Some(1), "an existing name is never overwritten");
        let group = fixtures().join("multi_obama_biden.jpg");
        let out = people(&db, &["identify", group.to_str().expect("utf-8"), "/nonexistent/photo.jpg", "--json"]);
        assert_eq!(out.status.code(), Some(0));
        let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|line| serde_json::from_str(line).expect("JSON"))
            .collect();
        assert_eq!(lines.len(), 2, "one object per image, in order");
        let faces = lines[0]["faces"].as_array().expect("faces");
        assert_eq!(faces.len(), 2);
        let area =
            |face: &serde_json::Value| face["bbox"][2].as_i64().unwrap_or(0) * face["bbox"][3].as_i64().unwrap_or(0);
        assert!(area(&faces[0]) >= area(&faces[1]), "largest first");
        let obama: Vec<&serde_json::Value> = faces.iter().filter(|face| face["name"] == "Barack Obama").collect();
        assert_eq!(obama.len(), 1, "{faces:?}");
        assert_eq!(obama[0]["trust"], "OWNER");
        let biden = faces.iter().find(|face| face["name"].is_null()).expect("Biden is not enrolled");
        assert_eq!(biden["trust"], "UNKNOWN");
        assert!(biden["bbox"][0].as_i64() > obama[0]["bbox"][0].as_i64(), "Obama is on the left");
        assert!(lines[1]["error"].as_str().is_some_and(|error| error.contains("/nonexistent/photo.jpg")));
        let list = people(&db, &["list"]);
        assert_eq!(String::from_utf8_lossy(&list.stdout), "Barack Obama\tOWNER\tdlib\n");
    }
}

/// The voice for real: `botronka listen` and the speaking simulator, with the real VAD, whisper,
/// Piper and espeak-ng.
mod real_voice {
    use super::*;

    /// The test configuration with `sim.audio = "speech"`.
    fn speaking(speaker: &Path) -> Settings {
        common::speaking(common::test_settings(), speaker)
    }

    /// The built-in scenario with `sim.audio = "speech"` in real time: the people's words are
    /// spoken into the simulated microphone, cut by the VAD and heard by whisper; the robot's
    /// replies are Piper's WAV files, which whisper understands again.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_builtin_scenario_speaks_and_listens() {
        let speaker = tempfile::tempdir().expect("temp dir");
        let scenario = Scenario::parse("built-in", sim::BUILTIN_SCENARIO).expect("parses");
        let report = sim::run(Arc::new(speaking(speaker.path())), &scenario, None, CancellationToken::new())
            .await
            .expect("runs");
        assert!(report.passed(), "{}", report.render());
        let replies = std::fs::read_dir(speaker.path()).expect("the speaker folder").count();
        assert!(replies >= 3, "the announcement, the greeting and the replies are WAV files ({replies})");
    }

    /// The owner talks over a long reply in the room: it is cut, not finished, and the request heard.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn talking_over_the_robot_in_the_room_cuts_it_and_is_heard() {
        speak_in_the_room("barge_in.scenario").await;
    }

    /// Two minutes of the robot's own voice (and its motors) in the room with nobody speaking:
    /// nothing is heard, decided, woken or cut.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_robot_talking_to_itself_in_the_room_hears_and_does_nothing() {
        speak_in_the_room("self_talk.scenario").await;
    }

    /// Runs `tests/data/NAME` with speech in the room; every expectation must hold.
    async fn speak_in_the_room(name: &str) {
        let speaker = tempfile::tempdir().expect("temp dir");
        let text = std::fs::read_to_string(data(name)).expect("readable");
        let scenario = Scenario::parse(name, &text).expect("parses");
        let report = sim::run(Arc::new(speaking(speaker.path())), &scenario, None, CancellationToken::new())
            .await
            .expect("runs");
        assert!(report.passed(), "{}", report.render());
    }

    /// `text` spoken by espeak-ng (22.05 kHz mono) into `dir`.
    fn spoken(dir: &Path, name: &str, text: &str) -> PathBuf {
        let wav = dir.join(name);
        let status = Command::new("espeak-ng")
            .args(["-v", "en-us", "-s", "150", "-w"])
            .arg(&wav)
            .arg(text)
            .status()
            .expect("real engine missing: espeak-ng (cargo xtask test installs it)");
        assert!(status.success());
        wav
    }

    /// `parts` joined by sox with `gap_s` of silence after each, converted to `rate` and `channels`.
    fn joined(dir: &Path, name: &str, parts: &[PathBuf], gap_s: f64, rate: u32, channels: u32) -> PathBuf {
        let padded: Vec<PathBuf> = parts
            .iter()
            .enumerate()
            .map(|(index, part)| {
                let out = dir.join(format!("{name}.{index}.wav"));
                let status = Command::new("sox")
                    .arg(part)
                    .arg(&out)
                    .args(["pad", "0", &gap_s.to_string()])
                    .status()
                    .expect("real engine missing: sox (cargo xtask test installs it)");
                assert!(status.success());
                out
            })
            .collect();
        let out = dir.join(name);
        let status = Command::new("sox")
            .args(&padded)
            .args(["-r", &rate.to_string(), "-c", &channels.to_string()])
            .arg(&out)
            .status()
            .expect("sox runs");
        assert!(status.success());
        out
    }

    #[test]
    #[ignore = "real engine: cargo xtask test"]
    fn listen_reports_segments_text_and_wake_phrases_per_file_and_errors_per_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let (turn, wake) =
            (spoken(dir.path(), "turn.wav", "turn left"), spoken(dir.path(), "wake.wav", "hello, botronka"));
        let three = joined(dir.path(), "three.wav", &[turn.clone(), wake, turn], 1.5, 44_100, 2);
        let models = std::env::var_os("BOTRONKA_MODELS").expect("real engine missing: BOTRONKA_MODELS");
        let out = robot_process()
            .args(["--config", &path("test.toml"), "listen", "--json"])
            .arg(&three)
            .arg("/nonexistent/recording.wav")
            .env("BOTRONKA_MODELS", models)
            .output()
            .expect("botronka runs");
        assert_eq!(out.status.code(), Some(1), "a file could not be read");
        let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|line| serde_json::from_str(line).expect("JSON"))
            .collect();
        assert_eq!(lines.len(), 2, "one object per file: {lines:?}");
        let segments = lines[0]["segments"].as_array().expect("segments");
        let texts: Vec<String> = segments
            .iter()
            .map(|segment| segment["text"].as_str().unwrap_or_default().to_lowercase().replace(['.', ','], ""))
            .collect();
        assert_eq!(texts, ["turn left", "hello botronka", "turn left"], "{lines:?}");
        let wakes: Vec<bool> = segments.iter().map(|segment| segment["wake"].as_bool().unwrap_or(false)).collect();
        assert_eq!(wakes, [false, true, false]);
        assert!(segments.windows(2).all(|pair| pair[0]["end_s"].as_f64() <= pair[1]["start_s"].as_f64()));
        assert!(lines[0]["stt_ms"].as_u64().is_some());
        assert!(lines[1]["error"].as_str().is_some_and(|error| error.contains("/nonexistent/recording.wav")));
    }
}

#[test]
fn selftest_checks_every_simulated_part_and_passes() {
    let data = tempfile::tempdir().expect("temp dir");
    let out = robot_process()
        .args(["--config", &path("test.toml"), "selftest", "--sim", "--motors"])
        .env_remove("RUST_LOG")
        .env("BOTRONKA__PATHS__DATA_DIR", data.path())
        .output()
        .expect("botronka runs");
    let report = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{report}{}", String::from_utf8_lossy(&out.stderr));
    for part in ["i2c", "display", "buzzer", "range", "camera", "microphone", "speaker", "canceller", "motors"] {
        assert!(report.lines().any(|line| line.starts_with("ok") && line.contains(part)), "{part}: {report}");
    }
    assert!(report.ends_with("9 of 9 parts pass\n"), "{report}");
    let frame = image::open(data.path().join("selftest-frame.png")).expect("the simulated camera's frame, saved");
    assert_eq!((frame.width(), frame.height()), (640, 480));
}

#[test]
fn selftest_checks_only_the_parts_named_and_refuses_a_part_it_does_not_know() {
    let selftest = |part: &str| {
        robot_process()
            .args(["--config", &path("test.toml"), "selftest", "--sim", "--part", part])
            .env_remove("RUST_LOG")
            .output()
            .expect("botronka runs")
    };
    let out = selftest("canceller");
    let report = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{report}{}", String::from_utf8_lossy(&out.stderr));
    assert!(report.starts_with("ok    canceller   a test echo down by "), "{report}");
    assert!(report.ends_with("1 of 1 parts pass\n"), "{report}");
    let out = selftest("motors");
    let error = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "never skipped silently: {error}");
    assert!(error.contains("--part motors needs --motors"), "{error}");
    let out = selftest("wheels");
    let error = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "a usage error: {error}");
    assert!(error.contains("'wheels'") && error.contains("canceller"), "names the input and the parts: {error}");
}

/// The built-in scenario recorded (as JSON lines and as MCAP), then replayed into the pure cores:
/// the same decisions; a recording with a different emotion, a missing plan or a forged verdict is
/// caught where it differs.
#[tokio::test(start_paused = true)]
async fn a_recorded_run_replays_without_divergence_and_tampering_is_caught() {
    for name in ["run.jsonl", "run.mcap"] {
        replays_without_divergence_and_catches_tampering(name).await;
    }
}

async fn replays_without_divergence_and_catches_tampering(name: &str) {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join(name);
    let scenario = Scenario::parse("built-in", sim::BUILTIN_SCENARIO).expect("parses");
    let report = sim::run(settings(), &scenario, Some(&file), CancellationToken::new()).await.expect("runs");
    assert!(report.passed(), "{}", report.render());
    let recording = botronka_bus::read_recording(&file).expect("readable");
    assert!(recording.windows(2).all(|pair| pair[0].seq < pair[1].seq), "{name}: in publication order");
    let clean = botronka::replay::replay(&settings(), &recording);
    assert_eq!(clean.divergence, None, "{}", clean.render());
    assert!(clean.emotions >= 5 && clean.replies >= 2 && clean.motion_outputs >= 6, "{}", clean.render());

    let tampered = |change: &dyn Fn(&mut botronka_bus::Envelope) -> bool| {
        let mut copy = recording.clone();
        let target = copy.iter_mut().find_map(|envelope| change(envelope).then_some(envelope.seq));
        let target = target.expect("something to tamper with");
        (target, botronka::replay::replay(&settings(), &copy))
    };
    let (seq, emotion) = tampered(&|envelope| match &mut envelope.event {
        botronka_bus::Event::EmotionShown { emotion } if *emotion == botronka_bus::Emotion::Greeting => {
            *emotion = botronka_bus::Emotion::Sleepy;
            true
        }
        _ => false,
    });
    assert_eq!(emotion.divergence.as_ref().map(|d| d.seq), Some(seq), "{}", emotion.render());
    assert!(emotion.render().contains("emotion: recorded SLEEPY"), "{}", emotion.render());
    let (seq, verdict) = tampered(&|envelope| match &mut envelope.event {
        botronka_bus::Event::ReplyDecided(reply) if !reply.allowed => {
            reply.allowed = true;
            true
        }
        _ => false,
    });
    assert_eq!(verdict.divergence.as_ref().map(|d| d.seq), Some(seq), "{}", verdict.render());
    let (_, plan) = tampered(&|envelope| match &mut envelope.event {
        botronka_bus::Event::MotionPlanned { plan, .. }
            if plan.action == botronka_bus::motion::MotionAction::Backward =>
        {
            plan.duration_s = Some(0.3);
            true
        }
        _ => false,
    });
    assert!(plan.render().contains("motion:"), "{}", plan.render());
}

/// An MCAP recording read by the PyPI `mcap` package, a reader nobody here wrote: a channel per
/// event kind with its JSON Schema, the same messages the bus carried, each valid against its schema
/// (the PyPI `jsonschema` package).
#[tokio::test(start_paused = true)]
#[ignore = "real engine: cargo xtask test"]
async fn an_mcap_recording_reads_in_the_python_mcap_package_and_every_message_fits_its_schema() {
    let python = common::engine("BOTRONKA_PEER_PYTHON");
    // The log goes into the recording as `botronka run` and `botronka sim` log.
    botronka::logging::init(botronka::settings::LogFormat::Human, "warn,world=info");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("run.mcap");
    let scenario = Scenario::parse("built-in", sim::BUILTIN_SCENARIO).expect("parses");
    let mut snapshotting = settings().as_ref().clone();
    snapshotting.perception.vision.snapshot_every_s = Seconds::new(2.0);
    let report =
        sim::run(Arc::new(snapshotting), &scenario, Some(&file), CancellationToken::new()).await.expect("runs");
    assert!(report.passed(), "{}", report.render());
    let recording = botronka_bus::read_recording(&file).expect("readable");
    let mut carried = std::collections::BTreeMap::<String, u64>::new();
    for envelope in &recording {
        *carried.entry(botronka_bus::record::channels::topic(envelope.event.type_name())).or_default() += 1;
    }
    let out = Command::new(python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/read_mcap.py"))
        .arg(&file)
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let read: serde_json::Value = serde_json::from_str(&stdout).expect("the reader prints JSON");
    assert!(read["library"].as_str().is_some_and(|library| library.starts_with("botronka ")), "{read}");
    let channels = read["channels"].as_object().expect("channels");
    let mut counted: std::collections::BTreeMap<String, u64> =
        channels.iter().map(|(topic, channel)| (topic.clone(), channel["messages"].as_u64().unwrap_or(0))).collect();
    let ranges = counted.remove(botronka_bus::record::channels::RANGE_TOPIC).expect("the range channel");
    let frames = counted.remove(botronka_feedback::recording::DISPLAY_TOPIC).expect("the display channel");
    let lines = counted.remove(botronka_bus::record::channels::LOG_TOPIC).expect("the log channel");
    let pictures = counted.remove(botronka_bus::record::channels::CAMERA_TOPIC).expect("the camera");
    let annotated = counted.remove(botronka_bus::record::channels::CAMERA_FACES_TOPIC).expect("the faces");
    let seconds = scenario.duration.as_secs();
    assert!((seconds / 2 - 1..=seconds / 2 + 1).contains(&pictures), "one every 2 s: {pictures} in {seconds} s");
    assert_eq!(annotated, pictures, "each picture has its faces");
    let world_changes = scenario.timeline.len() as u64;
    assert!(lines >= world_changes, "each change of the world is logged: {lines} lines, {world_changes} changes");
    assert_eq!(counted, carried, "one channel per event kind, with every message");
    assert_eq!(Some(&ranges), carried.get("/botronka/event/distance_measured"), "each reading as a number too");
    assert_eq!(Some(&frames), carried.get("/botronka/event/screen_shown"), "each screen as a PNG");
    let total = recording.len() as u64 + ranges + frames + lines + pictures + annotated;
    assert_eq!((read["messages"].as_u64(), read["summary_message_count"].as_u64()), (Some(total), Some(total)));
    for (topic, channel) in channels {
        assert_eq!(channel["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(channel["message_encoding"], "json", "{topic}");
        let schema = match topic.strip_prefix(botronka_bus::record::channels::EVENT_TOPICS) {
            Some(kind) => format!("botronka.{kind}"),
            None if topic == botronka_bus::record::channels::RANGE_TOPIC => "botronka.Range".to_owned(),
            None if topic == botronka_bus::record::channels::LOG_TOPIC => "foxglove.Log".to_owned(),
            None if topic == botronka_bus::record::channels::CAMERA_FACES_TOPIC => {
                "foxglove.ImageAnnotations".to_owned()
            }
            None => "foxglove.CompressedImage".to_owned(),
        };
        assert_eq!(channel["schema"], schema, "{topic}");
    }
}

/// The live Foxglove view of `botronka sim`, watched by a client nobody here wrote (PyPI
/// `websockets`, speaking the Foxglove protocol): every channel of a recording is advertised, and
/// the display, the range, an event kind, the log and the camera with its faces bring messages
/// valid against their schemas.
#[test]
#[ignore = "real engine: cargo xtask test"]
fn a_foxglove_client_watches_the_simulator_live() {
    let python = common::engine("BOTRONKA_PEER_PYTHON");
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario = dir.path().join("live.scenario");
    std::fs::write(
        &scenario,
        "duration 20 s\nknown \"anna\" as owner\nat 0 s: person \"anna\" appears\n\
         at 1 s: obstacle at 80 cm\nat 2 s: command \"move forward for one second\" as owner\n\
         at 12 s: obstacle at 40 cm\nat 15 s: person \"anna\" leaves\n",
    )
    .expect("scenario written");
    let port =
        std::net::TcpListener::bind("127.0.0.1:0").and_then(|free| free.local_addr()).expect("a free port").port();
    let mut sim = robot_process()
        .args(["--config", &path("test.toml"), "sim", "--scenario", &scenario.display().to_string()])
        .env_remove("RUST_LOG")
        .env("BOTRONKA__INTEROP__FOXGLOVE__ENABLED", "true")
        .env("BOTRONKA__INTEROP__FOXGLOVE__PORT", port.to_string())
        .env("BOTRONKA__LOG__FILTER", "info")
        .env("BOTRONKA__PERCEPTION__VISION__SNAPSHOT_EVERY_S", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("sim starts");
    let topics = [
        "/botronka/display",
        "/botronka/range",
        "/botronka/event/distance_measured",
        "/botronka/log",
        "/botronka/camera",
        "/botronka/camera/faces",
    ];
    let out = Command::new(python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/foxglove_client.py"))
        .args([format!("ws://127.0.0.1:{port}"), "4".into()])
        .args(topics)
        .output()
        .expect("python runs");
    let _ = sim.kill();
    let log = sim.wait_with_output().map(|out| String::from_utf8_lossy(&out.stderr).into_owned()).unwrap_or_default();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}\nthe simulator's log:\n{log}", String::from_utf8_lossy(&out.stderr));
    let watched: serde_json::Value = serde_json::from_str(&stdout).expect("the client prints JSON");
    assert_eq!(watched["subprotocol"], "foxglove.sdk.v1", "{}", watched["server"]);
    assert!(watched["server"].as_str().is_some_and(|name| name.starts_with("botronka ")), "{}", watched["server"]);
    let advertised = watched["advertised"].as_object().expect("advertised channels");
    for kind in botronka_bus::Event::TYPE_NAMES {
        let topic = botronka_bus::record::channels::topic(kind);
        assert_eq!(advertised.get(&topic).and_then(|schema| schema.as_str()), Some(&*format!("botronka.{kind}")));
    }
    assert_eq!(advertised["/botronka/display"], "foxglove.CompressedImage");
    assert_eq!(advertised["/botronka/range"], "botronka.Range");
    assert_eq!(advertised["/botronka/log"], "foxglove.Log");
    assert_eq!(advertised["/botronka/camera"], "foxglove.CompressedImage");
    assert_eq!(advertised["/botronka/camera/faces"], "foxglove.ImageAnnotations");
    for topic in topics {
        assert!(watched["received"][topic].as_u64().is_some_and(|n| n > 0), "{topic}: {}\n{log}", watched["received"]);
    }
    assert_eq!(watched["first"]["/botronka/display"]["format"], "png");
    assert_eq!(watched["first"]["/botronka/camera"]["format"], "jpeg");
    let faces = &watched["last"]["/botronka/camera/faces"];
    assert_eq!(faces["texts"][0]["text"], "Anna OWNER", "{faces}");
    let line = &watched["first"]["/botronka/log"];
    assert!(line["message"].as_str().is_some_and(|line| !line.is_empty()), "{line}");
}

#[test]
fn replay_reads_a_recording_made_with_record_and_reports_no_divergence() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("short.jsonl");
    let file = file.to_str().expect("utf-8");
    let run =
        botronka(&["--config", &path("test.toml"), "--record", file, "sim", "--scenario", &path("short.scenario")]);
    assert_eq!(run.status.code(), Some(0), "{}", String::from_utf8_lossy(&run.stderr));
    let out = botronka(&["--config", &path("test.toml"), "replay", file]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(String::from_utf8_lossy(&out.stdout).ends_with("no divergence\n"));
    let missing = botronka(&["--config", &path("test.toml"), "replay", "/nonexistent/run.jsonl"]);
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/run.jsonl"));
    // A forged stamp a century ahead is reported, not replayed tick by tick for ever.
    let text = std::fs::read_to_string(file).expect("readable");
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let middle = lines.len() / 2;
    let mut forged: serde_json::Value = serde_json::from_str(&lines[middle]).expect("a JSON line");
    forged["mono_us"] = serde_json::json!(3_155_760_000_000_000u64);
    lines[middle] = forged.to_string();
    let forged_file = dir.path().join("forged.jsonl");
    std::fs::write(&forged_file, lines.join("\n") + "\n").expect("written");
    let out = botronka(&["--config", &path("test.toml"), "replay", forged_file.to_str().expect("utf-8")]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("time jumps by 3155760000 s"), "{said}");
}

/// The whole-robot scenario (`tests/data/whole_robot.scenario`) with every real component but the
/// hardware, in real time. Asserts order, payloads and rule timings from the recording's stamps
/// (never inference latency, which it prints as figures), and replays the recording.
mod whole_robot {
    use std::time::Duration;

    use botronka_bus::motion::MotionAction;
    use botronka_bus::{Emotion, Envelope, Event, RangeReading, Route, SpeechKind};

    use super::*;

    fn first(recording: &[Envelope], after: Duration, wanted: impl Fn(&Event) -> bool) -> &Envelope {
        recording
            .iter()
            .find(|envelope| envelope.since_start() >= after && wanted(&envelope.event))
            .unwrap_or_else(|| panic!("no such event after {after:?}"))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn the_whole_robot_greets_drives_stops_refuses_answers_gets_lonely_and_wakes() {
        let dir = tempfile::tempdir().expect("temp dir");
        let (speaker, file) = (dir.path().join("speaker"), dir.path().join("run.jsonl"));
        let mut settings = common::with_llm(common::speaking(common::test_settings(), &speaker));
        settings.sim.camera = botronka_hal::sim::SimCamera::Photos;
        settings.sim.fixtures_dir = std::env::var("BOTRONKA_FIXTURES").unwrap_or_else(|_| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/faces").display().to_string()
        });
        let settings = Arc::new(settings);
        let text = std::fs::read_to_string(data("whole_robot.scenario")).expect("readable");
        let scenario = Scenario::parse("whole_robot.scenario", &text).expect("parses");
        let report =
            sim::run(Arc::clone(&settings), &scenario, Some(&file), CancellationToken::new()).await.expect("runs");
        let recording = botronka_bus::read_recording(&file).expect("readable");
        let at = |envelope: &Envelope| envelope.since_start().as_secs_f64();
        for envelope in &recording {
            match &envelope.event {
                Event::UtteranceTranscribed { text, stt_ms } => {
                    eprintln!("{:6.2} s heard {text:?} ({stt_ms} ms)", at(envelope))
                }
                Event::Say(speech) => eprintln!("{:6.2} s said {:?}", at(envelope), speech.text),
                Event::ReplyDecided(reply) => {
                    eprintln!("{:6.2} s decided {:?} {:?}", at(envelope), reply.route, reply.decision)
                }
                Event::WakeCandidateRecorded { .. } | Event::UtteranceRecorded { .. } => {
                    eprintln!("{:6.2} s {}", at(envelope), envelope.event.type_name())
                }
                // What became of each phrase, and what cut or stopped it: a failure says why.
                Event::SpeechStarted(_)
                | Event::SpeechFinished(_)
                | Event::SpeechFailed { .. }
                | Event::SpeechInterrupted(_)
                | Event::BargeIn
                | Event::OwnVoiceHeard { .. }
                | Event::AgentFailed { .. }
                | Event::MotionChanged { .. } => {
                    eprintln!("{:6.2} s {:?} (turn {:?})", at(envelope), envelope.event, envelope.turn)
                }
                _ => {}
            }
        }
        assert!(report.passed(), "{}", report.render());

        // Greeted by name, with a WAV of the robot's voice.
        let greeting =
            first(&recording, Duration::ZERO, |e| matches!(e, Event::Say(s) if s.kind == SpeechKind::Greeting));
        assert!(matches!(&greeting.event, Event::Say(s) if s.text == "Greetings Obama."), "{greeting:?}");
        first(
            &recording,
            greeting.since_start(),
            |e| matches!(e, Event::SpeechFinished(s) if s.kind == SpeechKind::Greeting),
        );

        // "move forward for two seconds": transcript → decision → allowed → two seconds of driving.
        let heard = first(
            &recording,
            Duration::ZERO,
            |e| matches!(e, Event::UtteranceTranscribed { text, .. } if text.to_lowercase().contains("move forward")),
        );
        let decided = first(&recording, heard.since_start(), |e| matches!(e, Event::ReplyDecided(r) if r.allowed));
        assert_eq!(decided.turn, heard.turn);
        let planned = first(
            &recording,
            decided.since_start(),
            |e| matches!(e, Event::MotionPlanned { plan, .. } if plan.action == MotionAction::Forward),
        );
        let started = first(&recording, planned.since_start(), |e| matches!(e, Event::MotionChanged { moving: true }));
        let stopped = first(&recording, started.since_start(), |e| matches!(e, Event::MotionChanged { moving: false }));
        let drove = stopped.since_start() - started.since_start();
        assert!(drove.abs_diff(Duration::from_secs(2)) <= Duration::from_millis(150), "drove {drove:?}");

        // The obstacle: the wheels stop within one sensor period of the reading that showed it close.
        let period = settings.perception.range.sensor_period_s.duration();
        let rules = botronka::app::motion_settings(&settings).rules;
        let limit = rules.forward_limit_cm(0.0);
        let refused = first(&recording, Duration::from_secs(19), |e| {
            matches!(e, Event::MotionRefused { kind: botronka_bus::RefusalKind::Obstacle, .. })
        });
        let reading = recording
            .iter()
            .filter(|e| e.since_start() <= refused.since_start())
            .rfind(|e| matches!(e.event, Event::DistanceMeasured { .. }))
            .expect("a reading before the stop");
        // Between readings the interlock predicts the gap, checked every motion loop period: the stop
        // comes within one sensor period (plus that check) of the last reading.
        let reaction = refused.since_start() - reading.since_start();
        let loop_period = botronka::app::motion_settings(&settings).loop_period;
        assert!(reaction <= period + loop_period, "stopped {reaction:?} after the last reading");
        let closest = recording
            .iter()
            .filter_map(|e| match &e.event {
                Event::DistanceMeasured { reading: RangeReading::Measured { cm } } => Some(*cm),
                _ => None,
            })
            .fold(f32::MAX, f32::min);
        // Short of the obstacle: the stop is planned at stop_distance_cm plus a sensor period of
        // driving; a busy machine's reaction and the sensor's noise come on top (whole_robot.scenario).
        assert!(closest >= settings.feedback.buzzer.too_close_cm, "came as close as {closest} cm");

        // The stranger is refused aloud; the owner's question goes to the LLM and is answered aloud.
        first(
            &recording,
            Duration::from_secs(24),
            |e| matches!(e, Event::Say(s) if s.text.contains("only a friend or the owner")),
        );
        let llm = first(
            &recording,
            Duration::from_secs(43),
            |e| matches!(e, Event::ReplyDecided(r) if r.route == Route::Llm),
        );
        let Event::ReplyDecided(reply) = &llm.event else { unreachable!() };
        assert!(!reply.decision.speak.trim().is_empty(), "{reply:?}");
        // What the LLM decided was played, in the turn it answers: its words, or the gate's refusal.
        let expected = match &reply.refusal {
            None => reply.decision.speak.clone(),
            Some(reason) => format!("I cannot do that right now: {reason}."),
        };
        let spoken = first(
            &recording,
            llm.since_start(),
            |e| matches!(e, Event::SpeechFinished(s) if s.text == expected && s.kind == SpeechKind::Reply),
        );
        assert_eq!(spoken.turn, llm.turn, "the answer is spoken in its own turn");

        // LONELY no sooner than lonely_after_s after the last face; then the wake phrase opens the mic.
        let lonely = first(&recording, Duration::from_secs(64), |e| {
            matches!(e, Event::EmotionShown { emotion: Emotion::Lonely })
        });
        let last_face = recording
            .iter()
            .filter(|e| e.since_start() < lonely.since_start())
            .rfind(|e| matches!(&e.event, Event::IdentityObserved(identity) if identity.face_present))
            .expect("a face before");
        let alone = lonely.since_start() - last_face.since_start();
        assert!(alone >= settings.feedback.display.lonely_after_s.duration(), "LONELY after {alone:?}");
        let woke = first(&recording, lonely.since_start(), |e| matches!(e, Event::WakePhraseDetected { .. }));
        first(&recording, woke.since_start(), |e| matches!(e, Event::ListeningStarted));
        let replies = std::fs::read_dir(&speaker).expect("the speaker folder").count();
        assert!(replies >= 5, "announcement, greeting and replies as WAV files: {replies}");

        // Figures (inference latency: reported, never asserted).
        for envelope in recording.iter().filter(|e| matches!(e.event, Event::UtteranceRecorded { .. })) {
            let reply = recording.iter().find(|e| {
                e.turn == envelope.turn
                    && e.since_start() > envelope.since_start()
                    && matches!(&e.event, Event::SpeechStarted(_))
            });
            if let Some(reply) = reply {
                eprintln!(
                    "figure: end of recording at {:.2} s → first reply audio {:.2} s later",
                    at(envelope),
                    at(reply) - at(envelope)
                );
            }
        }
        eprintln!(
            "figure: obstacle reading → wheels stopped {:.1} ms (limit {limit:.1} cm)",
            reaction.as_secs_f64() * 1000.0
        );

        let replayed = botronka::replay::replay(&settings, &recording);
        assert_eq!(replayed.divergence, None, "{}", replayed.render());
    }
}

/// The console in Debian's chromium, driven through chromedriver, against the simulator with the
/// photo camera: logging in, the face turning GREETING, STOP while the wheels turn, the camera's
/// boxed face, promoting a person. With `BOTRONKA_SCREENSHOTS=DIR` each page is saved there as a
/// PNG (`docs/console` holds the README's).
mod console_in_a_browser {
    use std::time::Duration;

    use botronka_bus::{Envelope, Event, Source};
    use fantoccini::{Client, ClientBuilder, Locator};

    use super::*;

    const TOKEN: &str = "c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00c0ffee00";
    /// Generous for a busy machine: the browser waits for what it expects, never for a fixed time.
    const WAIT: Duration = Duration::from_secs(40);

    /// chromedriver, stopped with the test.
    struct Driver(std::process::Child);

    impl Drop for Driver {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0").expect("a free port").local_addr().expect("bound").port()
    }

    /// Headless chromium through chromedriver.
    async fn browser() -> (Driver, Client) {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("real engine missing: chromedriver (cargo xtask test installs chromium-driver)");
        let driver = Driver(driver);
        let mut capabilities = serde_json::Map::new();
        let arguments =
            ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,1000"];
        capabilities.insert("goog:chromeOptions".into(), serde_json::json!({ "args": arguments }));
        for _ in 0..100 {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            let client = ClientBuilder::new(connector)
                .capabilities(capabilities.clone())
                .connect(&format!("http://127.0.0.1:{port}"))
                .await;
            if let Ok(client) = client {
                return (driver, client);
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        panic!("chromedriver on port {port} did not start chromium");
    }

    /// Waits until `css`'s text is `wanted`.
    async fn until_text(client: &Client, css: &str, wanted: &str) {
        let mut last = String::new();
        let waited = tokio::time::timeout(WAIT, async {
            loop {
                if let Ok(element) = client.find(Locator::Css(css)).await {
                    last = element.text().await.unwrap_or_default();
                    if last.contains(wanted) {
                        return;
                    }
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
        .await;
        assert!(waited.is_ok(), "{css} never showed {wanted:?} (last {last:?})");
    }

    async fn screenshot(client: &Client, name: &str) {
        if let Some(dir) = std::env::var_os("BOTRONKA_SCREENSHOTS") {
            let png = client.screenshot().await.expect("a screenshot");
            std::fs::create_dir_all(&dir).expect("the screenshots' folder");
            std::fs::write(Path::new(&dir).join(format!("{name}.png")), png).expect("saved");
        }
    }

    const SCENARIO: &str = "duration 120 s
known \"obama\" as owner
known \"biden\" as guest
at 12 s: person \"obama\" appears
at 22 s: command \"move forward for twenty seconds\" as owner
expect by 20 s: recognized \"obama\"
";

    /// Fifty browsers that open the live and event streams and never read them: the built-in
    /// scenario's timing rules still hold (real time: the streams are real sockets).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real time: cargo xtask test"]
    async fn fifty_stalled_browsers_never_change_the_robots_timing() {
        let data_dir = tempfile::tempdir().expect("temp dir");
        std::fs::write(data_dir.path().join("console-token"), format!("{TOKEN}\n")).expect("token");
        let mut settings = settings().as_ref().clone();
        let port = free_port();
        (settings.console.enabled, settings.console.port) = (true, port);
        settings.paths.data_dir = data_dir.path().to_owned();
        let scenario = Scenario::parse("built-in", sim::BUILTIN_SCENARIO).expect("parses");
        let simulation =
            tokio::spawn(async move { sim::run(Arc::new(settings), &scenario, None, CancellationToken::new()).await });
        let console = format!("http://127.0.0.1:{port}");
        let http = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().expect("client");
        let login = tokio::time::timeout(WAIT, async {
            loop {
                let sent = http
                    .post(format!("{console}/login"))
                    .header("content-type", "application/x-www-form-urlencoded")
                    .body(format!("token={TOKEN}"))
                    .send()
                    .await;
                if let Ok(response) = sent {
                    return response;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        });
        let login = login.await.expect("the console serves");
        let cookie =
            login.headers()["set-cookie"].to_str().expect("text").split(';').next().expect("a cookie").to_owned();
        let mut stalled = Vec::new();
        for n in 0..50 {
            let stream = if n % 2 == 0 { "/live/stream" } else { "/events/stream" };
            let response =
                http.get(format!("{console}{stream}")).header("cookie", &cookie).send().await.expect("opens");
            assert_eq!(response.status(), 200);
            stalled.push(response);
        }
        let report = simulation.await.expect("joins").expect("runs");
        assert!(report.passed(), "{}", report.render());
        drop(stalled);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    #[ignore = "real engine: cargo xtask test"]
    async fn a_person_watches_stops_and_manages_the_robot_from_chromium() {
        // The console's own lines, for its Logs page (the other tests log nothing).
        botronka::logging::init(botronka::settings::LogFormat::Human, "warn,botronka_console=info");
        let (_driver, client) = browser().await;
        let data_dir = tempfile::tempdir().expect("temp dir");
        std::fs::write(data_dir.path().join("console-token"), format!("{TOKEN}\n")).expect("token");
        let recording = data_dir.path().join("run.jsonl");
        let mut settings = settings().as_ref().clone();
        let port = free_port();
        settings.console.enabled = true;
        settings.console.port = port;
        settings.paths.data_dir = data_dir.path().to_owned();
        settings.sim.camera = botronka_hal::sim::SimCamera::Photos;
        settings.sim.fixtures_dir = real_faces::fixtures().display().to_string();
        settings.paths.models_dir = common::engine("BOTRONKA_MODELS").into();
        settings.perception.vision.snapshot_every_s = Seconds::new(0.5);
        settings.actuation.motion.max_drive_s = Seconds::new(20.0);
        let scenario = Scenario::parse("console", SCENARIO).expect("parses");
        let interrupt = CancellationToken::new();
        let (stop_sim, record) = (interrupt.clone(), recording.clone());
        let simulation = tokio::spawn(async move {
            sim::run(Arc::new(settings), &scenario, Some(&record), stop_sim).await.expect("runs")
        });
        let console = format!("http://127.0.0.1:{port}");
        let up = tokio::time::timeout(WAIT, async {
            while tokio::net::TcpStream::connect(("127.0.0.1", port)).await.is_err() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
        up.await.expect("the console serves");

        // A wrong token is refused; the right one opens the page asked for.
        client.goto(&format!("{console}/people")).await.expect("opens");
        client
            .find(Locator::Css("#token"))
            .await
            .expect("the login page")
            .send_keys("not-the-token")
            .await
            .expect("typed");
        client.find(Locator::Css("#login")).await.expect("button").click().await.expect("clicked");
        until_text(&client, ".problem", "That is not the console").await;
        screenshot(&client, "login").await;
        client.find(Locator::Css("#token")).await.expect("the login page").send_keys(TOKEN).await.expect("typed");
        client.find(Locator::Css("#login")).await.expect("button").click().await.expect("clicked");
        // Logged in, the page first asked for opens.
        until_text(&client, "tr[data-person=Biden] .trust", "GUEST").await;
        client.goto(&format!("{console}/")).await.expect("opens");
        until_text(&client, "[data-field=mode]", "").await;

        // The owner appears: the face greets them, live.
        until_text(&client, "[data-field=emotion]", "GREETING").await;
        until_text(&client, "[data-field=in_view]", "Obama (OWNER)").await;
        screenshot(&client, "live").await;

        // The owner's command turns the wheels; STOP stops them.
        until_text(&client, "[data-field=moving]", "moving").await;
        client.find(Locator::Css("#stop")).await.expect("STOP").click().await.expect("clicked");
        until_text(&client, "[data-field=moving]", "still").await;
        until_text(&client, "#stop-status", "Stop sent").await;

        // The camera page shows the owner's face boxed, named and trusted.
        client.goto(&format!("{console}/camera")).await.expect("opens");
        until_text(&client, "#boxes", "Obama OWNER").await;
        screenshot(&client, "camera").await;

        // Promoting the guest changes the database.
        client.goto(&format!("{console}/people")).await.expect("opens");
        let row = client.find(Locator::Css("tr[data-person=Biden]")).await.expect("Biden is listed");
        row.find(Locator::Css("select")).await.expect("a trust menu").select_by_value("FRIEND").await.expect("chosen");
        row.find(Locator::Css("button")).await.expect("Set").click().await.expect("clicked");
        until_text(&client, "#notice", "Biden is FRIEND now.").await;
        until_text(&client, "tr[data-person=Biden] .trust", "FRIEND").await;
        screenshot(&client, "people").await;

        // Typed as a guest, a motion is refused by the gate; typed as Biden, now a friend, it moves.
        client.goto(&format!("{console}/talk")).await.expect("opens");
        client.find(Locator::Css("#as")).await.expect("who").select_by_value("guest").await.expect("chosen");
        client.find(Locator::Css("#text")).await.expect("a text box").send_keys("move forward").await.expect("typed");
        client.find(Locator::Css("#say")).await.expect("Say").click().await.expect("clicked");
        until_text(&client, "#policy", "refused").await;
        until_text(&client, "#motion", "none").await;
        until_text(&client, "#verdict", "\"allowed\": false").await;
        client.find(Locator::Css("#as")).await.expect("who").select_by_value("Biden").await.expect("chosen");
        let text = client.find(Locator::Css("#text")).await.expect("a text box");
        text.send_keys("turn left for two seconds").await.expect("typed");
        client.find(Locator::Css("#say")).await.expect("Say").click().await.expect("clicked");
        until_text(&client, "#motion", "left for 2 s").await;
        until_text(&client, "#actuation", "accepted").await;
        screenshot(&client, "talk").await;

        // Both typed turns, and the owner's spoken one, in the latency waterfall.
        client.goto(&format!("{console}/turns")).await.expect("opens");
        until_text(&client, "main", "turn left for two seconds").await;
        until_text(&client, "#spreads [data-stage=decision] .p50", "ms").await;
        screenshot(&client, "turns").await;

        client.goto(&format!("{console}/events")).await.expect("opens");
        until_text(&client, "#lines", "distance_measured").await;
        screenshot(&client, "events").await;
        client.goto(&format!("{console}/logs")).await.expect("opens");
        // A warning passes any log filter another test may have installed first.
        until_text(&client, "#lines", "a login with a wrong token").await;
        screenshot(&client, "logs").await;
        client.close().await.expect("closed");

        interrupt.cancel();
        let report = simulation.await.expect("the simulation ends");
        assert!(report.passed(), "{}", report.render());
        let envelopes: Vec<Envelope> = botronka_bus::read_recording(&recording).expect("reads back");
        let stop = envelopes
            .iter()
            .find(|e| e.source == Source::Console && matches!(e.event, Event::Stop { .. }))
            .expect("the console's STOP is on the bus");
        let stopped = envelopes
            .iter()
            .find(|e| e.seq > stop.seq && matches!(e.event, Event::MotionChanged { moving: false }))
            .expect("the wheels stopped after it");
        let planned_end = Duration::from_secs(22 + 20);
        assert!(stopped.since_start() < planned_end, "stopped by STOP, not by the plan's end: {stopped:?}");
        let promoted = envelopes.iter().any(|e| {
            matches!(&e.event, Event::PeopleAnswered(answer)
                if matches!(&answer.outcome, botronka_bus::people::PeopleOutcome::Done { name, trust: Some(botronka_bus::Trust::Friend) } if name.as_str() == "Biden"))
        });
        assert!(promoted, "perception made Biden a FRIEND");
        let typed = envelopes
            .iter()
            .find(|e| matches!(&e.event, Event::TextTyped { text, person: None, .. } if text == "move forward"))
            .expect("the guest's typed words are on the bus");
        assert_eq!(typed.source, Source::Console);
        let refused = envelopes
            .iter()
            .any(|e| e.turn == typed.turn && matches!(&e.event, Event::ReplyDecided(reply) if !reply.allowed));
        assert!(refused, "the gate refused the guest's motion");
        assert!(
            !envelopes.iter().any(|e| e.turn == typed.turn && matches!(e.event, Event::MotionPlanned { .. })),
            "no plan reached actuation for the guest"
        );
    }
}
