//! `botronka selftest [--motors] [--sim]`: every part of the robot checked once, pass or fail each;
//! exit 0 only if all pass.
//!
//! | part | check |
//! |---|---|
//! | I2C | the bus scanned; the OLED's address answers (sim: the simulated panel) |
//! | display | a test pattern shown (a checkerboard with a border) |
//! | buzzer | one 0.1 s chirp |
//! | range | 10 pings: at least 8 measured, min / median / max |
//! | camera | a frame taken (saved as `selftest-frame.png` in `paths.data_dir` where there are pictures), faces counted |
//! | microphone | 2 s of level as the robot hears it (high-passed): RMS and peak in dBFS, speech frames |
//! | speaker | "Self test." spoken |
//! | canceller | a known echo (a test signal heard 40 ms late at half its level) taken out by more than 20 dB on this CPU |
//! | motors (`--motors` only) | 0.3 s per wheel direction, a stepper sweep left, right and back |
//!
//! `--sim` runs the same checks against the simulator's devices; `--part NAME` (repeatable) only
//! the parts it names.

use std::fmt::Write as _;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::RangeReading;
use botronka_hal::{FRAME_HEIGHT, FRAME_WIDTH, Frame, SteerSide, WheelCommand};
use botronka_perception::vision::SightError;

use crate::devices::Devices;
use crate::settings::Settings;

/// The parts `--part` can name, in the order they are checked (`models` on the robot only).
pub(crate) const PARTS: [&str; 10] =
    ["models", "i2c", "display", "buzzer", "range", "camera", "microphone", "speaker", "canceller", "motors"];

/// The parts to check: those `--part` named, or all of them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Wanted<'a>(&'a [String]);

impl Wanted<'_> {
    fn wants(&self, part: &str) -> bool {
        self.0.is_empty() || self.0.iter().any(|named| named == part)
    }
}

/// One part's result.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Check {
    pub part: &'static str,
    pub passed: bool,
    pub detail: String,
}

fn check(part: &'static str, outcome: Result<String, String>) -> Check {
    match outcome {
        Ok(detail) => Check { part, passed: true, detail },
        Err(detail) => Check { part, passed: false, detail },
    }
}

/// The panel's test pattern: a border and a checkerboard of 8-pixel squares.
pub(crate) fn test_pattern() -> Frame {
    let (width, height) = (FRAME_WIDTH, FRAME_HEIGHT);
    let mut frame = Frame::default();
    for y in 0..height {
        for x in 0..width {
            let border = x == 0 || y == 0 || x == width - 1 || y == height - 1;
            frame.set(x, y, border || ((x / 8) + (y / 8)) % 2 == 0);
        }
    }
    frame
}

/// The distance of an echo that came back.
fn echo_cm(reading: &RangeReading) -> Option<f32> {
    match reading {
        RangeReading::Measured { cm } => Some(*cm),
        _ => None,
    }
}

/// Minimum, median and maximum of the echoes that came back, and how many pings failed.
pub(crate) fn ping_statistics(readings: &[RangeReading]) -> (Option<(f32, f32, f32)>, usize) {
    let mut measured: Vec<f32> = readings.iter().filter_map(echo_cm).collect();
    let failed = readings.iter().filter(|reading| matches!(reading, RangeReading::Fault { .. })).count();
    measured.sort_by(f32::total_cmp);
    let stats =
        (!measured.is_empty()).then(|| (measured[0], measured[measured.len() / 2], measured[measured.len() - 1]));
    (stats, failed)
}

/// Level in dBFS of 16-bit samples (−∞ for silence is reported as −120).
pub(crate) fn dbfs(value: f64) -> f64 {
    if value <= 0.0 { -120.0 } else { 20.0 * (value / 32768.0).log10() }
}

/// Runs every check on `devices`.
pub(crate) async fn run(
    settings: &Settings,
    devices: &Devices,
    motors: bool,
    i2c: impl FnOnce() -> Result<String, String>,
    wanted: Wanted<'_>,
) -> Vec<Check> {
    let mut checks = Vec::new();
    if wanted.wants("i2c") {
        checks.push(check("i2c", i2c()));
    }
    if wanted.wants("display") {
        checks.push(check(
            "display",
            (devices.display)().map_err(|e| e.to_string()).and_then(|mut panel| {
                panel.show(&test_pattern()).map_err(|e| e.to_string())?;
                Ok(format!("test pattern shown on {FRAME_WIDTH}×{FRAME_HEIGHT}"))
            }),
        ));
    }
    if wanted.wants("buzzer") {
        checks.push(check("buzzer", chirp(devices).await));
    }
    if wanted.wants("range") {
        checks.push(check("range", pings(settings, devices).await));
    }
    if wanted.wants("camera") {
        checks.push(check("camera", camera(settings, devices).await));
    }
    if wanted.wants("microphone") {
        checks.push(check("microphone", microphone(settings, devices).await));
    }
    if wanted.wants("speaker") {
        checks.push(check("speaker", speaker(devices).await));
    }
    if wanted.wants("canceller") {
        checks.push(check("canceller", echo_canceller().await));
    }
    if motors && wanted.wants("motors") {
        checks.push(check("motors", motors_pulse(devices).await));
    }
    checks
}

async fn chirp(devices: &Devices) -> Result<String, String> {
    let mut buzzer = (devices.buzzer)().map_err(|e| e.to_string())?;
    buzzer.set(true).map_err(|e| e.to_string())?;
    tokio::time::sleep(Duration::from_millis(100)).await;
    buzzer.set(false).map_err(|e| e.to_string())?;
    Ok("one 0.1 s chirp".into())
}

async fn pings(settings: &Settings, devices: &Devices) -> Result<String, String> {
    let mut sensor = (devices.range_finder)().map_err(|e| e.to_string())?;
    let period = settings.perception.range.sensor_period_s.duration();
    let mut readings = Vec::new();
    for _ in 0..10 {
        tokio::time::sleep(period).await;
        readings.push(sensor.read().map_or(RangeReading::Fault { reason: "no new measurement".into() }, |s| s.reading));
    }
    let (stats, failed) = ping_statistics(&readings);
    let measured = readings.iter().filter_map(echo_cm).count();
    let beyond = readings.iter().filter(|reading| matches!(reading, RangeReading::BeyondRange { .. })).count();
    let spread = stats.map_or(String::new(), |(min, median, max)| {
        format!(", min {min:.1} cm, median {median:.1} cm, max {max:.1} cm")
    });
    let summary = format!("{measured}/10 echoes{spread}, {beyond} beyond range, {failed} faults");
    // Nothing in front (beyond range) is a working sensor too; faults are not.
    if failed <= 2 { Ok(summary) } else { Err(summary) }
}

async fn camera(settings: &Settings, devices: &Devices) -> Result<String, String> {
    let faces = devices.faces.clone().ok_or("no camera or face engine in this build")?;
    let (count, snapshot) =
        tokio::task::spawn_blocking(move || Ok::<_, SightError>((faces.count()?, faces.snapshot()?)))
            .await
            .map_err(|e| e.to_string())?
            .map_err(|e| e.to_string())?;
    let saved = match snapshot {
        Some(frame) => {
            let path = settings.paths.data_dir.join("selftest-frame.png");
            frame.save(&path).map_err(|e| format!("cannot save {}: {e}", path.display()))?;
            format!(", saved as {}", path.display())
        }
        None => String::new(),
    };
    Ok(format!("{count} face(s) in view{saved}"))
}

async fn microphone(settings: &Settings, devices: &Devices) -> Result<String, String> {
    let microphone = devices.microphone.clone().ok_or("no microphone in this build")?;
    let mut stream = microphone.open(&settings.audio.vad, None).map_err(|e| e.to_string())?;
    let frames_wanted = 2000 / settings.audio.vad.frame_ms as usize;
    let (mut squares, mut samples, mut peak, mut speech) = (0.0_f64, 0_usize, 0_i32, 0);
    for _ in 0..frames_wanted {
        match tokio::time::timeout(Duration::from_secs(2), stream.recv()).await {
            Ok(Some(botronka_audio::mic::Captured::Frame { frame, .. })) => {
                squares += frame.samples.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>();
                samples += frame.samples.len();
                peak = peak.max(frame.samples.iter().map(|&s| i32::from(s).abs()).max().unwrap_or(0));
                speech += usize::from(frame.speech);
            }
            Ok(Some(botronka_audio::mic::Captured::Lost(error))) => return Err(format!("lost: {error}")),
            Ok(None) | Err(_) => return Err(format!("no audio after {samples} samples")),
        }
    }
    let rms = (squares / samples.max(1) as f64).sqrt();
    Ok(format!(
        "2 s, high-passed: RMS {:.1} dBFS, peak {:.1} dBFS, {speech} speech frame(s)",
        dbfs(rms),
        dbfs(f64::from(peak))
    ))
}

async fn speaker(devices: &Devices) -> Result<String, String> {
    let voice = devices.voice.clone().ok_or("no voice in this build")?;
    let text = "Self test.";
    let prepared = voice.prepare(text).await.map_err(|e| e.to_string())?;
    tokio::time::timeout(
        prepared.duration + botronka_audio::PLAYBACK_MARGIN,
        voice.play(&prepared, text, botronka_audio::echo::SoundStarts::unknown()),
    )
    .await
    .map_err(|_| "playback hung".to_owned())?
    .map_err(|e| e.to_string())?;
    Ok(format!("\"{text}\" spoken ({:.1} s)", prepared.duration.as_secs_f64()))
}

/// The echo canceller on this CPU (AEC3 picks its SIMD code per CPU): a known echo taken out.
async fn echo_canceller() -> Result<String, String> {
    let removed = tokio::task::spawn_blocking(botronka_audio::canceller::echo_removed_from_a_test_echo_db)
        .await
        .map_err(|error| format!("the check stopped: {error}"))?;
    let detail = format!("a test echo down by {removed:.0} dB");
    if removed > MIN_ECHO_REMOVED_DB {
        Ok(detail)
    } else {
        Err(format!("{detail}: expected more than {MIN_ECHO_REMOVED_DB} dB"))
    }
}

/// What the canceller must take out of the test echo.
const MIN_ECHO_REMOVED_DB: f64 = 20.0;

async fn motors_pulse(devices: &Devices) -> Result<String, String> {
    let mut motors = (devices.motion)().map_err(|e| e.to_string())?;
    for command in [WheelCommand::Forward, WheelCommand::Backward, WheelCommand::SpinLeft, WheelCommand::SpinRight] {
        motors.wheels.drive(command).map_err(|e| e.to_string())?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        motors.wheels.drive(WheelCommand::Stop).map_err(|e| e.to_string())?;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let mut steps = 0;
    for side in [SteerSide::Left, SteerSide::Right, SteerSide::Centre] {
        while motors.steering.step_towards(side).map_err(|e| e.to_string())? {
            steps += 1;
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    motors.steering.release().map_err(|e| e.to_string())?;
    Ok(format!("0.3 s each way on the wheels, steering swept ({steps} steps)"))
}

/// The report, a line per part.
pub(crate) fn render(checks: &[Check]) -> String {
    let mut text = String::new();
    for c in checks {
        let _ = writeln!(text, "{:<5} {:<11} {}", if c.passed { "ok" } else { "FAIL" }, c.part, c.detail);
    }
    let failed = checks.iter().filter(|c| !c.passed).count();
    let _ = writeln!(text, "{} of {} parts pass", checks.len() - failed, checks.len());
    text
}

/// `botronka selftest`.
pub(crate) fn main(settings: Arc<Settings>, motors: bool, sim: bool, parts: &[String]) -> anyhow::Result<ExitCode> {
    let named = |part: &str| parts.iter().any(|named| named == part);
    anyhow::ensure!(!named("motors") || motors, "--part motors needs --motors (it drives the wheels)");
    anyhow::ensure!(!named("models") || !sim, "--part models is checked on the robot only, not with --sim");
    let wanted = Wanted(parts);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let checks = runtime.block_on(async {
        if sim {
            let devices = sim_devices(&settings)?;
            let i2c = || Ok(format!("simulated bus: the OLED at {:#04x}", settings.feedback.display.address));
            anyhow::Ok(run(&settings, &devices, motors, i2c, wanted).await)
        } else {
            robot(&settings, motors, wanted).await
        }
    })?;
    crate::output::print_stdout(&render(&checks));
    Ok(if checks.iter().all(|c| c.passed) { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// The simulator's devices, with its microphone and a camera that sees nobody.
fn sim_devices(settings: &Settings) -> anyhow::Result<Devices> {
    use botronka_hal::sim::SimWorld;
    let world = Arc::new(SimWorld::new(
        tokio::time::Instant::now(),
        settings.sim.clone(),
        settings.actuation.wheels,
        Vec::new(),
    ));
    let faces = Arc::new(botronka_perception::sim_faces::WorldFaces::new(Arc::clone(&world)));
    let mut devices = Devices::simulated(settings, &world, faces);
    devices.microphone = Some(Arc::new(botronka_audio::SimMicrophone::default()));
    Ok(devices)
}

#[cfg(feature = "rpi")]
async fn robot(settings: &Settings, motors: bool, wanted: Wanted<'_>) -> anyhow::Result<Vec<Check>> {
    let devices = Devices::robot(settings);
    let i2c = || i2c_scan(settings.feedback.display.i2c_bus, u16::from(settings.feedback.display.address));
    let mut checks = Vec::new();
    if wanted.wants("models") {
        checks.push(check("models", models(settings)));
    }
    checks.extend(run(settings, &devices, motors, i2c, wanted).await);
    Ok(checks)
}

/// Every model file a part needs is there and readable; a failure names each missing file.
#[cfg(feature = "rpi")]
pub(crate) fn models(settings: &Settings) -> Result<String, String> {
    let missing = crate::parts::missing_parts(settings);
    if missing.is_empty() {
        return Ok(format!("every model file is in {}", settings.paths.models_dir.display()));
    }
    Err(missing.iter().map(|m| format!("{:?}: {}", m.part, m.problem)).collect::<Vec<_>>().join("; "))
}

#[cfg(not(feature = "rpi"))]
async fn robot(_settings: &Settings, _motors: bool, _wanted: Wanted<'_>) -> anyhow::Result<Vec<Check>> {
    anyhow::bail!("this build has no hardware drivers (built without the `rpi` feature); use --sim")
}

/// Addresses that answer on the I2C bus; passes when the OLED's is among them.
#[cfg(feature = "rpi")]
fn i2c_scan(bus: u8, oled: u16) -> Result<String, String> {
    let mut i2c = rppal::i2c::I2c::with_bus(bus).map_err(|e| format!("cannot open I2C bus {bus}: {e}"))?;
    let found: Vec<u16> = (0x03..=0x77)
        .filter(|&address| i2c.set_slave_address(address).is_ok() && i2c.smbus_receive_byte().is_ok())
        .collect();
    let listed: Vec<String> = found.iter().map(|address| format!("{address:#04x}")).collect();
    if found.contains(&oled) {
        Ok(format!("bus {bus}: {}", listed.join(" ")))
    } else {
        Err(format!("bus {bus}: the OLED ({oled:#04x}) does not answer; found [{}]", listed.join(" ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ping_statistics_use_measured_pings_and_count_faults() {
        let readings = [
            RangeReading::Measured { cm: 50.0 },
            RangeReading::Measured { cm: 40.0 },
            RangeReading::Fault { reason: "no echo".into() },
            RangeReading::Measured { cm: 60.0 },
            RangeReading::BeyondRange { max_cm: 300.0 },
        ];
        assert_eq!(ping_statistics(&readings), (Some((40.0, 50.0, 60.0)), 1));
        assert_eq!(ping_statistics(&[]), (None, 0));
    }

    #[test]
    fn levels_are_in_dbfs() {
        assert!((dbfs(32768.0) - 0.0).abs() < 1e-9);
        assert!((dbfs(3276.8) + 20.0).abs() < 1e-9);
        assert_eq!(dbfs(0.0), -120.0);
    }

    #[test]
    fn the_pattern_has_a_border_and_squares() {
        let frame = test_pattern();
        assert!(frame.get(0, 0) && frame.get(127, 63) && frame.get(64, 0));
        assert!(frame.get(1, 1) && !frame.get(9, 1) && frame.get(17, 1));
    }
}
