//! The robot's service files: the systemd unit (checked by `systemd-analyze verify` with the
//! binary under test in place of /usr/local/bin/botronka), the shipped robot configuration, and
//! `deploy/install.sh` run against a temporary root (never against this machine's `/`).

use std::path::{Path, PathBuf};
use std::process::Command;

fn deploy(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy").join(name)
}

fn unit() -> String {
    std::fs::read_to_string(deploy("botronka.service")).expect("the unit")
}

/// The value of `key=` in the unit (the first one).
fn setting(unit: &str, key: &str) -> Option<String> {
    unit.lines().find_map(|line| line.strip_prefix(&format!("{key}=")).map(str::to_owned))
}

#[test]
fn the_unit_is_a_notify_service_with_a_watchdog_that_never_restarts_a_bad_configuration() {
    let unit = unit();
    assert_eq!(setting(&unit, "Type").as_deref(), Some("notify"));
    // A freeze must stop the wheels within about 2 s: the watchdog, then SIGKILL if SIGABRT cannot act.
    assert_eq!(setting(&unit, "WatchdogSec").as_deref(), Some("1500ms"));
    assert_eq!(setting(&unit, "TimeoutAbortSec").as_deref(), Some("500ms"));
    assert_eq!(setting(&unit, "Restart").as_deref(), Some("on-failure"));
    assert_eq!(setting(&unit, "RestartPreventExitStatus").as_deref(), Some("78"));
    assert!(setting(&unit, "ExecStopPost").is_some_and(|command| command.ends_with("safe-stop")));
    assert_eq!(setting(&unit, "User").as_deref(), Some("botronka"));
    let groups = setting(&unit, "SupplementaryGroups").expect("groups");
    for group in ["gpio", "i2c", "video", "audio"] {
        assert!(groups.split_whitespace().any(|g| g == group), "{group} missing from {groups}");
    }
    assert!(setting(&unit, "DevicePolicy").is_none(), "devices come from the groups: no device filter");
    assert_eq!(setting(&unit, "UMask").as_deref(), Some("0077"), "its files are its own");
    assert_eq!(
        (setting(&unit, "IPAddressDeny").as_deref(), setting(&unit, "IPAddressAllow").as_deref()),
        (Some("any"), Some("localhost")),
        "IP on loopback only"
    );
}

#[test]
fn systemd_accepts_the_unit() {
    let dir = tempfile::tempdir().expect("temp dir");
    let copy = dir.path().join("botronka.service");
    std::fs::write(&copy, unit().replace("/usr/local/bin/botronka", env!("CARGO_BIN_EXE_botronka"))).expect("written");
    let out = Command::new("systemd-analyze").arg("verify").arg(&copy).output().expect("systemd-analyze runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.stderr.is_empty(), "warnings: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn the_shipped_robot_configuration_is_valid() {
    let out = Command::new(env!("CARGO_BIN_EXE_botronka"))
        .arg("--config")
        .arg(deploy("botronka.toml"))
        .arg("check-config")
        .env_remove("BOTRONKA_MODELS")
        .output()
        .expect("botronka runs");
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let merged = String::from_utf8_lossy(&out.stdout);
    assert!(merged.contains("spawn = true"), "the robot supervises llama-server");
}

fn install(root: &Path) -> std::process::Output {
    Command::new("sh")
        .arg(deploy("install.sh"))
        .arg("--root")
        .arg(root)
        .args(["--binary", env!("CARGO_BIN_EXE_botronka"), "--no-venv"])
        .output()
        .expect("install.sh runs")
}

#[test]
fn install_sh_sets_up_a_root_and_keeps_the_robots_own_configuration() {
    let root = tempfile::tempdir().expect("temp root");
    let first = install(root.path());
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let at = |path: &str| root.path().join(path.trim_start_matches('/'));
    for file in [
        "/usr/local/bin/botronka",
        "/etc/systemd/system/botronka.service",
        "/etc/botronka/botronka.toml",
        "/var/lib/botronka/models",
    ] {
        assert!(at(file).exists(), "{file} missing");
    }
    let passwd = std::fs::read_to_string(at("/etc/passwd")).expect("passwd");
    assert!(passwd.lines().any(|line| line.starts_with("botronka:")), "{passwd}");
    let group = std::fs::read_to_string(at("/etc/group")).expect("group");
    for name in ["gpio", "i2c", "video", "audio"] {
        let line = group.lines().find(|line| line.starts_with(&format!("{name}:"))).expect("the group");
        assert!(line.ends_with("botronka") || line.contains("botronka,") || line.contains(",botronka"), "{line}");
    }
    let uid: u32 = passwd
        .lines()
        .find(|l| l.starts_with("botronka:"))
        .and_then(|l| l.split(':').nth(2)?.parse().ok())
        .expect("uid");
    use std::os::unix::fs::MetadataExt as _;
    assert_eq!(std::fs::metadata(at("/var/lib/botronka/models")).expect("models").uid(), uid);
    let token_file = at("/var/lib/botronka/console-token");
    let token = std::fs::read_to_string(&token_file).expect("the console's token");
    assert_eq!(botronka_console::auth::parse_token(&token).map(|token| token.len()), Ok(64), "{token:?}");
    let made = std::fs::metadata(&token_file).expect("token");
    assert_eq!((made.mode() & 0o777, made.uid()), (0o600, uid), "the robot's user alone reads it");
    let installed = Command::new(at("/usr/local/bin/botronka")).arg("--version").output().expect("runs");
    assert!(installed.status.success());

    // The robot's configuration is edited on the robot: a second install keeps it.
    std::fs::write(at("/etc/botronka/botronka.toml"), "[log]\nfilter = \"debug\"\n").expect("edited");
    let again = install(root.path());
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(
        std::fs::read_to_string(at("/etc/botronka/botronka.toml")).expect("kept"),
        "[log]\nfilter = \"debug\"\n"
    );
    assert_eq!(std::fs::read_to_string(at("/etc/passwd")).expect("passwd"), passwd, "the user is created once");
    assert_eq!(std::fs::read_to_string(&token_file).expect("kept"), token, "the token is made once");
}

#[test]
fn install_sh_refuses_this_machine_without_a_root() {
    if std::env::consts::ARCH == "aarch64" {
        return; // on the robot itself the default root is the right one
    }
    let out = Command::new("sh")
        .arg(deploy("install.sh"))
        .args(["--binary", env!("CARGO_BIN_EXE_botronka"), "--no-venv"])
        .output()
        .expect("install.sh runs");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("pass --root DIR"));
}
