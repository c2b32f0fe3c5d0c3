//! The health monitor child: the body's power, throttling, temperature, disk and memory.
//!
//! ```text
//!  every health.period_s: source.sample() ──▶ assess (warnings) ──▶ changed? ──▶ HealthChanged
//!                                                                   (flags, warning, or temperature
//!                                                                    by ≥ 2 °C)
//! ```
//!
//! The state store keeps the last report; actuation refuses to drive while `under_voltage` is set
//! (the motors can brown the Pi out), and the display shows ANGRY with the
//! warning. On the Pi the flags are the firmware's `get_throttled` (`vcgencmd get_throttled`),
//! the temperature `/sys/class/thermal/thermal_zone0/temp`, memory `/proc/meminfo`, disk
//! `statvfs(paths.data_dir)`; the simulator's body is always healthy.

use std::path::PathBuf;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::{ActorContext, BodyHealth, Event, Source};
use serde::{Deserialize, Serialize};

/// `[perception.health]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HealthConfig {
    /// How often the body is sampled, seconds.
    pub period_s: Seconds,
    /// Warn at or above this CPU temperature, °C (the Pi 5 throttles at 85 °C).
    pub hot_c: f32,
    /// Warn below this much free disk under `paths.data_dir`, MB.
    pub disk_low_mb: u64,
    /// Warn below this much available memory, MB.
    pub memory_low_mb: u64,
}

impl Validate for HealthConfig {
    fn validate(&self, check: &mut Checker) {
        check.seconds("period_s", self.period_s, 0.5..=600.0);
        check.range("hot_c", self.hot_c, 40.0..=110.0);
        check.range("disk_low_mb", self.disk_low_mb, 0..=1_000_000);
        check.range("memory_low_mb", self.memory_low_mb, 0..=1_000_000);
    }
}

/// Raw readings; anything the platform does not have is `None`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// The firmware's `get_throttled` bits.
    pub throttled_bits: Option<u32>,
    /// CPU temperature, °C (thermal zone 0 on the Pi).
    pub cpu_temperature_c: Option<f32>,
    /// Disk space available to unprivileged writers under `paths.data_dir`, MB.
    pub disk_free_mb: Option<u64>,
    /// `MemAvailable` of `/proc/meminfo`, MB.
    pub memory_available_mb: Option<u64>,
}

/// Where the readings come from.
pub trait Body: Send + Sync {
    /// Reads everything now. May block (the Pi's runs `vcgencmd`): the monitor calls it on a blocking thread.
    fn sample(&self) -> Sample;
}

/// `throttled=0x50005` (vcgencmd) or `50005` (sysfs) → the bits.
pub fn parse_throttled(text: &str) -> Result<u32, String> {
    let value = text.trim();
    let value = value.strip_prefix("throttled=").unwrap_or(value);
    let hex = value.strip_prefix("0x").unwrap_or(value);
    u32::from_str_radix(hex, 16).map_err(|_| format!("{text:?} is not get_throttled output: expected throttled=0x…"))
}

/// `/proc/meminfo` → MemAvailable in MB.
pub fn parse_meminfo(text: &str) -> Option<u64> {
    let line = text.lines().find(|line| line.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024)
}

/// The health report of a sample, with its warning (the most serious first).
pub fn assess(sample: &Sample, config: &HealthConfig) -> BodyHealth {
    let bit = |n: u32| sample.throttled_bits.is_some_and(|bits| bits & (1 << n) != 0);
    let mut health = BodyHealth {
        under_voltage: bit(0),
        frequency_capped: bit(1),
        throttled: bit(2),
        soft_temperature_limit: bit(3),
        under_voltage_occurred: bit(16),
        cpu_temperature_c: sample.cpu_temperature_c,
        disk_free_mb: sample.disk_free_mb,
        memory_available_mb: sample.memory_available_mb,
        warning: None,
    };
    health.warning = if health.under_voltage {
        Some("LOW POWER".into())
    } else if health.throttled || health.soft_temperature_limit {
        Some("THROTTLED".into())
    } else if let Some(celsius) = sample.cpu_temperature_c.filter(|&celsius| celsius >= config.hot_c) {
        Some(format!("HOT {celsius:.0}C"))
    } else if sample.disk_free_mb.is_some_and(|mb| mb < config.disk_low_mb) {
        Some("DISK FULL".into())
    } else if sample.memory_available_mb.is_some_and(|mb| mb < config.memory_low_mb) {
        Some("LOW MEMORY".into())
    } else {
        None
    };
    health
}

/// Worth a new event: a flag or the warning changed, or the temperature moved by 2 °C or more.
pub fn changed(before: &BodyHealth, now: &BodyHealth) -> bool {
    let flags = |h: &BodyHealth| {
        (h.under_voltage, h.frequency_capped, h.throttled, h.soft_temperature_limit, h.under_voltage_occurred)
    };
    let temperature_moved = match (before.cpu_temperature_c, now.cpu_temperature_c) {
        (Some(a), Some(b)) => (a - b).abs() >= 2.0,
        (a, b) => a.is_some() != b.is_some(),
    };
    flags(before) != flags(now) || before.warning != now.warning || temperature_moved
}

/// The simulator's body: cool, powered, with room to spare.
#[derive(Clone, Copy, Debug, Default)]
pub struct SimBody;

impl Body for SimBody {
    fn sample(&self) -> Sample {
        Sample {
            throttled_bits: Some(0),
            cpu_temperature_c: Some(45.0),
            disk_free_mb: Some(10_000),
            memory_available_mb: Some(4_000),
        }
    }
}

/// The Raspberry Pi's own readings.
#[derive(Clone, Debug)]
pub struct PiBody {
    /// Free disk is measured where the robot writes.
    pub data_dir: PathBuf,
}

impl Body for PiBody {
    fn sample(&self) -> Sample {
        let throttled = std::process::Command::new("vcgencmd")
            .arg("get_throttled")
            .output()
            .ok()
            .filter(|out| out.status.success())
            .and_then(|out| parse_throttled(&String::from_utf8_lossy(&out.stdout)).ok());
        let temperature = std::fs::read_to_string("/sys/class/thermal/thermal_zone0/temp")
            .ok()
            .and_then(|text| text.trim().parse::<f32>().ok())
            .map(|millidegrees| millidegrees / 1000.0);
        let memory = std::fs::read_to_string("/proc/meminfo").ok().and_then(|text| parse_meminfo(&text));
        let disk = rustix::fs::statvfs(&self.data_dir)
            .ok()
            .map(|stat| stat.f_bavail.saturating_mul(stat.f_frsize) / (1024 * 1024));
        Sample {
            throttled_bits: throttled,
            cpu_temperature_c: temperature,
            disk_free_mb: disk,
            memory_available_mb: memory,
        }
    }
}

/// Samples the body every `period_s` until shutdown, publishing changes (the first sample always).
pub async fn run(
    ctx: ActorContext,
    config: &HealthConfig,
    body: std::sync::Arc<dyn Body>,
) -> Result<(), std::convert::Infallible> {
    let mut every = tokio::time::interval(config.period_s.duration());
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last: Option<BodyHealth> = None;
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            _ = every.tick() => {}
        }
        let sampling = std::sync::Arc::clone(&body);
        let Ok(sample) = tokio::task::spawn_blocking(move || sampling.sample()).await else { continue };
        let health = assess(&sample, config);
        if last.as_ref().is_none_or(|before| changed(before, &health)) {
            if let Some(warning) = &health.warning {
                tracing::warn!(warning, ?health, "the body is not well");
            }
            ctx.bus.publish(Source::Health, Event::HealthChanged(health.clone()));
            last = Some(health);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn config() -> HealthConfig {
        HealthConfig { period_s: Seconds::new(5.0), hot_c: 80.0, disk_low_mb: 200, memory_low_mb: 100 }
    }

    fn sample(bits: u32, celsius: f32) -> Sample {
        Sample {
            throttled_bits: Some(bits),
            cpu_temperature_c: Some(celsius),
            disk_free_mb: Some(5000),
            memory_available_mb: Some(2000),
        }
    }

    #[test]
    fn reads_get_throttled_in_both_spellings() {
        assert_eq!(parse_throttled("throttled=0x50005\n"), Ok(0x50005));
        assert_eq!(parse_throttled("0"), Ok(0));
        assert!(parse_throttled("throttled=banana").is_err_and(|error| error.contains("expected throttled=0x")));
    }

    #[test]
    fn flags_and_warnings_follow_the_firmware_bits() {
        let now = assess(&sample(0x50005, 60.0), &config());
        assert!(now.under_voltage && now.throttled && now.under_voltage_occurred && !now.frequency_capped);
        assert_eq!(now.warning.as_deref(), Some("LOW POWER"));
        let past = assess(&sample(0x50000, 60.0), &config());
        assert!(!past.under_voltage && past.under_voltage_occurred);
        assert_eq!(past.warning, None, "under-voltage in the past is recorded, not warned about");
        assert_eq!(assess(&sample(0, 82.0), &config()).warning.as_deref(), Some("HOT 82C"));
        let full = Sample { disk_free_mb: Some(50), ..sample(0, 50.0) };
        assert_eq!(assess(&full, &config()).warning.as_deref(), Some("DISK FULL"));
    }

    #[test]
    fn memory_comes_from_meminfo() {
        assert_eq!(parse_meminfo("MemTotal: 8000000 kB\nMemAvailable:    2048000 kB\n"), Some(2000));
        assert_eq!(parse_meminfo("nothing"), None);
    }

    #[test]
    fn small_temperature_moves_are_not_news() {
        let a = assess(&sample(0, 50.0), &config());
        assert!(!changed(&a, &assess(&sample(0, 51.5), &config())));
        assert!(changed(&a, &assess(&sample(0, 52.0), &config())));
        assert!(changed(&a, &assess(&sample(1, 50.0), &config())));
    }

    /// Samples in order, the last one repeated.
    struct Sequence(std::sync::Mutex<Vec<Sample>>);

    impl Body for Sequence {
        fn sample(&self) -> Sample {
            let mut samples = self.0.lock().unwrap();
            if samples.len() > 1 { samples.remove(0) } else { samples[0].clone() }
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_flag_sequence_publishes_only_the_changes_and_the_state_keeps_the_last() {
        let bus = botronka_bus::Bus::new(64, botronka_bus::RuntimeState::default());
        let mut probe = bus.subscribe("test");
        let ctx = ActorContext::new(bus.clone(), tokio_util::sync::CancellationToken::new());
        let body = Sequence(std::sync::Mutex::new(vec![
            sample(0, 50.0),
            sample(0, 50.5),
            sample(0x50005, 51.0),
            sample(0x50005, 51.0),
            sample(0x50000, 51.0),
        ]));
        tokio::spawn(async move { run(ctx, &config(), std::sync::Arc::new(body)).await });
        let mut seen = Vec::new();
        let until = tokio::time::Instant::now() + Duration::from_secs(30);
        while let Ok(Some(delivery)) = tokio::time::timeout_at(until, probe.recv()).await {
            if let botronka_bus::Delivery::Event(envelope) = delivery
                && let Event::HealthChanged(health) = &envelope.event
            {
                seen.push((envelope.since_start().as_secs(), health.under_voltage, health.under_voltage_occurred));
            }
        }
        assert_eq!(seen, [(0, false, false), (10, true, true), (20, false, true)]);
        assert!(!bus.snapshot().health.under_voltage);
        assert!(bus.snapshot().health.under_voltage_occurred);
    }
}
