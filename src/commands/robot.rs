//! The robot itself: `botronka run` on its hardware, `botronka sim` and `botronka soak` in the
//! simulated world, and `botronka safe-stop`, the motors' last line of defence.

use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context as _;
use botronka_hal::sim::Scenario;
use tokio_util::sync::CancellationToken;

use super::{cancel_on_signal, runtime};
use crate::output::print_stdout;
use crate::settings::{Environ, Settings, load};

pub(crate) fn simulate(
    settings: Arc<Settings>,
    scenario: Option<&Path>,
    record: Option<&Path>,
) -> anyhow::Result<ExitCode> {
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

pub(crate) fn soak(settings: Arc<Settings>, minutes: u32, seed: u64) -> anyhow::Result<ExitCode> {
    let report = runtime()?.block_on(async {
        let interrupt = CancellationToken::new();
        tokio::spawn(cancel_on_signal(interrupt.clone()));
        crate::soak::soak(settings, minutes, seed, interrupt).await
    })?;
    print_stdout(&report.render());
    Ok(if report.passed() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

#[cfg(not(feature = "rpi"))]
pub(crate) fn run_robot(_settings: Arc<Settings>, _record: Option<&Path>) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this build has no hardware drivers (built without the `rpi` feature); run `botronka sim` instead")
}

/// The robot on its hardware until SIGINT/SIGTERM, telling systemd how it is when run as a unit.
#[cfg(feature = "rpi")]
pub(crate) fn run_robot(settings: Arc<Settings>, record: Option<&Path>) -> anyhow::Result<ExitCode> {
    use crate::app::{Channels, initial_state, start_robot};
    use crate::devices::Devices;
    use crate::supervisor::Exit;

    runtime()?.block_on(async {
        let bus = botronka_bus::Bus::new(settings.bus.capacity, initial_state(&settings));
        let interrupt = CancellationToken::new();
        tokio::spawn(cancel_on_signal(interrupt.clone()));
        let (devices, channels) = (Devices::robot(&settings), Channels::new());
        let missing = crate::parts::missing_parts(&settings);
        let robot = start_robot(&settings, &bus, &devices, &channels, record, &missing)?;
        let exit = robot
            .run_until(async {
                interrupt.cancelled().await;
                "signal received".to_owned()
            })
            .await?;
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
pub(crate) fn safe_stop(settings: &Settings, named: &[u8], sim: bool) -> anyhow::Result<ExitCode> {
    let defaults = load(None, &Environ::default()).context("the built-in configuration does not load")?;
    let mut pins: Vec<u8> = crate::devices::motor_pins(settings).to_vec();
    pins.extend(crate::devices::motor_pins(&defaults.settings));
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
        crate::devices::lower_motor_pins(&pins)?;
    }
    let listed: Vec<String> = pins.iter().map(u8::to_string).collect();
    print_stdout(&format!("motor pins {} set low\n", listed.join(", ")));
    Ok(ExitCode::SUCCESS)
}
