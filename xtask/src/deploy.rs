//! `cargo xtask deploy --host HOST|DIR [--dry-run] [--profile P]`: the robot's release binary for
//! `aarch64-unknown-linux-gnu` with `--features robot`, checked, then copied with its service files
//! and the missing models, and the service restarted.
//!
//! ```text
//!  cross toolchain (rustup's target if installed, else Debian's rustc-web route)
//!    ─▶ cargo build --target aarch64-unknown-linux-gnu --features robot
//!    ─▶ check: ELF machine is AArch64; needed libraries are the robot's system ones;
//!              `--version` and `check-config` of deploy/botronka.toml under qemu-aarch64-static
//!    ─▶ bundle: botronka, botronka.service, botronka.toml, install.sh, gemma3.jinja, README.md
//!    ─▶ DIR:  rsync into DIR/opt/botronka/bundle, install.sh --root DIR, models into DIR/var/lib/botronka/models
//!       HOST: rsync over ssh, `sudo install.sh` there (enables and restarts the unit), models rsynced
//! ```
//!
//! Models are copied only when missing on the robot (`rsync --ignore-existing`). `--dry-run`
//! builds and checks, then shows what rsync would copy and the commands it would run.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

use crate::{cache_dir, install_apt_packages, run};

pub(crate) const TARGET: &str = "aarch64-unknown-linux-gnu";

/// Debian's route to an aarch64 build on a machine where rustup cannot add the target.
pub(crate) const CROSS_APT_PACKAGES: &[&str] = &[
    "rustc-web",
    "cargo-web",
    "libstd-rust-web-dev:arm64",
    "gcc-aarch64-linux-gnu",
    "g++-aarch64-linux-gnu",
    "libasound2-dev:arm64",
    "qemu-user-static",
    "cmake",
    "rsync",
];

/// Libraries the robot's Raspberry Pi OS (Debian 12, arm64) has: the binary may need no others.
const SYSTEM_LIBRARIES: &[&str] =
    &["libc.so.6", "libm.so.6", "libgcc_s.so.1", "libstdc++.so.6", "libasound.so.2", "ld-linux-aarch64.so.1"];

/// Where to deploy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Destination {
    /// A folder standing for the robot's `/` (CI and tests).
    Folder(PathBuf),
    /// An ssh host (`pi@botronka.local`).
    Host(String),
}

impl Destination {
    /// A path-looking argument (absolute, `./…`, or an existing folder) is a folder; anything else a host.
    pub(crate) fn parse(argument: &str) -> Destination {
        let path = Path::new(argument);
        if path.is_absolute() || argument.starts_with('.') || path.is_dir() {
            Destination::Folder(path.to_owned())
        } else {
            Destination::Host(argument.to_owned())
        }
    }
}

pub(crate) struct Deploy<'a> {
    pub root: &'a Path,
    pub destination: Destination,
    pub dry_run: bool,
    pub profile: String,
    pub models: PathBuf,
    pub yes: bool,
}

pub(crate) fn deploy(options: &Deploy<'_>) -> anyhow::Result<()> {
    install_apt_packages(CROSS_APT_PACKAGES, options.yes, &["arm64"])?;
    let binary = cross_build(options.root, &options.profile)?;
    check(options.root, &binary)?;
    let bundle = bundle(options.root, &binary)?;
    match &options.destination {
        Destination::Folder(dir) => to_folder(options, &bundle, dir),
        Destination::Host(host) => to_host(options, &bundle, host),
    }
}

/// Builds the robot binary; returns its path.
fn cross_build(root: &Path, profile: &str) -> anyhow::Result<PathBuf> {
    let target_dir = cache_dir()?.join("target-aarch64");
    crate::claim_target(&target_dir, root)?;
    let mut cargo = match rustup_has_target() {
        true => Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into())),
        // Debian's cargo and rustc 1.96 with the arm64 standard library (rustc-web).
        false => {
            let mut cargo = Command::new("/usr/bin/cargo");
            cargo.env("RUSTC", "/usr/bin/rustc");
            cargo
        }
    };
    let toolchain = root.join("deploy/aarch64-linux-gnu.cmake");
    cargo
        .current_dir(root)
        .args(["build", "--profile", profile, "--target", TARGET, "--features", "robot", "--bin", "botronka"])
        .env("CARGO_TARGET_DIR", &target_dir)
        .env("CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER", "aarch64-linux-gnu-gcc")
        .env("CC_aarch64_unknown_linux_gnu", "aarch64-linux-gnu-gcc")
        .env("CXX_aarch64_unknown_linux_gnu", "aarch64-linux-gnu-g++")
        .env("CMAKE_TOOLCHAIN_FILE_aarch64_unknown_linux_gnu", &toolchain)
        .env("PKG_CONFIG_ALLOW_CROSS", "1")
        .env("PKG_CONFIG_LIBDIR", "/usr/lib/aarch64-linux-gnu/pkgconfig")
        .env("GGML_NATIVE", "OFF");
    run(&mut cargo)?;
    let directory = if profile == "dev" { "debug" } else { profile };
    Ok(target_dir.join(TARGET).join(directory).join("botronka"))
}

fn rustup_has_target() -> bool {
    Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
        .is_ok_and(|out| String::from_utf8_lossy(&out.stdout).lines().any(|line| line.trim() == TARGET))
}

/// The ELF header's machine field (`e_machine`, little-endian at offset 18).
pub(crate) fn elf_machine(bytes: &[u8]) -> Option<u16> {
    (bytes.len() >= 20 && bytes.starts_with(b"\x7fELF")).then(|| u16::from_le_bytes([bytes[18], bytes[19]]))
}

/// `EM_AARCH64`.
pub(crate) const AARCH64: u16 = 183;

/// The `NEEDED` entries of an ELF file, from the cross binutils' `readelf -d`.
fn needed_libraries(binary: &Path) -> anyhow::Result<Vec<String>> {
    let out = Command::new("aarch64-linux-gnu-readelf").arg("-d").arg(binary).output().context("cannot run readelf")?;
    if !out.status.success() {
        bail!("readelf failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|line| line.contains("(NEEDED)"))
        .filter_map(|line| Some(line.split('[').nth(1)?.trim_end_matches(']').to_owned()))
        .collect())
}

fn qemu(binary: &Path) -> Command {
    let mut command = Command::new("qemu-aarch64-static");
    command.args(["-L", "/usr/aarch64-linux-gnu"]).arg(binary);
    command
}

fn check(root: &Path, binary: &Path) -> anyhow::Result<()> {
    let header = std::fs::read(binary).with_context(|| format!("cannot read {}", binary.display()))?;
    let machine = elf_machine(&header).with_context(|| format!("{} is not an ELF file", binary.display()))?;
    anyhow::ensure!(
        machine == AARCH64,
        "{} is for ELF machine {machine}, expected AArch64 ({AARCH64})",
        binary.display()
    );
    let needed = needed_libraries(binary)?;
    let foreign: Vec<&String> = needed.iter().filter(|library| !SYSTEM_LIBRARIES.contains(&library.as_str())).collect();
    anyhow::ensure!(foreign.is_empty(), "the robot binary needs libraries the robot may not have: {foreign:?}");
    eprintln!("xtask: {} is AArch64 and needs {}", binary.display(), needed.join(", "));
    let version = qemu(binary).arg("--version").output().context("cannot run qemu-aarch64-static")?;
    anyhow::ensure!(
        version.status.success(),
        "the robot binary does not run under qemu: {}",
        String::from_utf8_lossy(&version.stderr)
    );
    eprintln!("xtask: under qemu: {}", String::from_utf8_lossy(&version.stdout).trim());
    let config = root.join("deploy/botronka.toml");
    let checked =
        qemu(binary).arg("--config").arg(&config).arg("check-config").env_remove("BOTRONKA_MODELS").output()?;
    anyhow::ensure!(
        checked.status.success(),
        "the robot binary rejects {}: {}",
        config.display(),
        String::from_utf8_lossy(&checked.stderr)
    );
    eprintln!("xtask: under qemu: check-config accepts {}", config.display());
    Ok(())
}

/// The files that go to the robot, in one folder.
fn bundle(root: &Path, binary: &Path) -> anyhow::Result<PathBuf> {
    let bundle = cache_dir()?.join("deploy-bundle");
    std::fs::create_dir_all(&bundle)?;
    let copy = |from: &Path, name: &str| {
        std::fs::copy(from, bundle.join(name)).with_context(|| format!("cannot copy {}", from.display()))
    };
    copy(binary, "botronka")?;
    for name in ["botronka.service", "botronka.toml", "install.sh", "gemma3.jinja"] {
        copy(&root.join("deploy").join(name), name)?;
    }
    copy(&root.join("README.md"), "README.md")?;
    Ok(bundle)
}

fn rsync(dry_run: bool) -> Command {
    let mut command = Command::new("rsync");
    command.args(["-a", "--info=stats1,name1"]);
    if dry_run {
        command.arg("--dry-run");
    }
    command
}

/// Runs `step`, or with `--dry-run` says what it would run.
fn step(dry_run: bool, what: &str, command: &mut Command) -> anyhow::Result<()> {
    if dry_run {
        eprintln!("xtask: dry run: would {what}: {command:?}");
        Ok(())
    } else {
        run(command)
    }
}

fn to_folder(options: &Deploy<'_>, bundle: &Path, dir: &Path) -> anyhow::Result<()> {
    let staged = dir.join("opt/botronka/bundle");
    let models = dir.join("var/lib/botronka/models");
    if !options.dry_run {
        for folder in [&staged, &models] {
            std::fs::create_dir_all(folder).with_context(|| format!("cannot create {}", folder.display()))?;
        }
    }
    run(rsync(options.dry_run).arg("--mkpath").arg(format!("{}/", bundle.display())).arg(&staged))?;
    run(rsync(options.dry_run)
        .args(["--ignore-existing", "--mkpath"])
        .arg(format!("{}/", options.models.display()))
        .arg(&models))?;
    step(
        options.dry_run,
        "install",
        Command::new("sh").arg(staged.join("install.sh")).arg("--root").arg(dir).arg("--no-venv"),
    )?;
    if options.dry_run {
        eprintln!("xtask: dry run into {}: nothing was copied or installed", dir.display());
    } else {
        eprintln!("xtask: deployed into the folder {} (a robot would restart botronka.service now)", dir.display());
    }
    Ok(())
}

fn to_host(options: &Deploy<'_>, bundle: &Path, host: &str) -> anyhow::Result<()> {
    let (staged, models) = ("/tmp/botronka-bundle", "/var/lib/botronka/models");
    run(rsync(options.dry_run).arg(format!("{}/", bundle.display())).arg(format!("{host}:{staged}/")))?;
    // Missing models only; install.sh then hands them to the botronka user.
    run(rsync(options.dry_run)
        .args(["--ignore-existing", "--mkpath", "--rsync-path", "sudo rsync"])
        .arg(format!("{}/", options.models.display()))
        .arg(format!("{host}:{models}/")))?;
    // install.sh on the robot enables and restarts the service.
    let install = format!("sudo sh {staged}/install.sh --binary {staged}/botronka");
    step(options.dry_run, &format!("run on {host}"), Command::new("ssh").arg(host).arg(install))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_folders_and_names_are_hosts() {
        assert_eq!(Destination::parse("/tmp/robot"), Destination::Folder("/tmp/robot".into()));
        assert_eq!(Destination::parse("./robot"), Destination::Folder("./robot".into()));
        assert_eq!(Destination::parse("pi@botronka.local"), Destination::Host("pi@botronka.local".into()));
    }

    #[test]
    fn reads_the_elf_machine() {
        let mut header = b"\x7fELF".to_vec();
        header.resize(20, 0);
        header[18..20].copy_from_slice(&AARCH64.to_le_bytes());
        assert_eq!(elf_machine(&header), Some(AARCH64));
        assert_eq!(elf_machine(b"#!/bin/sh\n"), None);
    }
}
