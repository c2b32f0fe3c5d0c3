//! The simulated world: a pure function of tokio time.
//!
//! The robot's pose is integrated from timestamped wheel commands; the range is computed at the moment
//! the range finder reads it (with the configured sensor period, noise and dropped readings); people
//! in view and utterances come from the scenario timeline. Nothing advances on its own, so the world
//! is exact under paused time and in real time alike.

use std::collections::BTreeMap;
use std::f32::consts::PI;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use botronka_bus::RangeReading;
use botronka_bus::config::Seconds;
use serde::{Deserialize, Serialize};
use tokio::time::Instant;

use crate::sim::scenario::{Step, WorldChange};
use crate::wheels::{WheelCommand, WheelPins};

/// Physical parameters of the simulated robot and its sensor (`[sim]` in the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Real driving speed of the simulated robot, cm/s.
    pub speed_cm_per_s: f32,
    /// Spin rate when turning in place, degrees/s.
    pub turn_deg_per_s: f32,
    /// Time from a stop command until the wheels stand still.
    pub stop_latency_s: Seconds,
    /// The range finder measures once per period; reads in between return the last measurement.
    pub sensor_period_s: Seconds,
    /// Uniform noise added to each measurement, ± cm.
    pub sensor_noise_cm: f32,
    /// Fraction of measurements that get no echo (reported as a fault).
    pub sensor_drop_rate: f64,
    /// Beyond this the sensor reports "beyond range".
    pub max_distance_cm: f32,
    /// Half-angle of the ultrasonic beam, degrees.
    pub beam_half_angle_deg: f32,
    /// Seed of the sensor noise, so every run of a scenario is the same.
    pub seed: u64,
    /// Mirror the simulated GPIO pin levels to this JSON file (unset: don't), so another process
    /// (`botronka safe-stop --sim`) can see and change them.
    #[serde(with = "botronka_bus::config::unset_if_empty")]
    pub gpio_state_file: Option<PathBuf>,
    /// Write every frame the simulated OLED shows as a PNG into this folder (unset: don't).
    #[serde(with = "botronka_bus::config::unset_if_empty")]
    pub display_dir: Option<PathBuf>,
    /// Whether the simulated camera draws faces from names or shows the people's photos.
    pub camera: SimCamera,
    /// Photos of the simulated people (`<name>_1.jpg`, …); `BOTRONKA_FIXTURES` overrides it.
    pub fixtures_dir: String,
    /// Whether people speak as text or as synthesised speech, and whether replies are heard.
    pub audio: SimAudio,
    /// Where the simulated speaker writes `reply_NNN.wav` (unset: a temporary folder, logged).
    #[serde(with = "botronka_bus::config::unset_if_empty")]
    pub speaker_dir: Option<PathBuf>,
    /// What the robot's own sounds do in the room (with `audio = "speech"`).
    pub room: RoomConfig,
}

botronka_bus::named_enum! {
    /// What the simulated camera shows (`sim.camera`).
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(try_from = "String")]
    pub enum SimCamera {
        /// A person's face is drawn from their name (fast, no models).
        Names = "names",
        /// The camera shows their photo from `fixtures_dir`, and the real face engine sees it.
        Photos = "photos",
    }
}

botronka_bus::named_enum! {
    /// How people and the robot are heard in the simulator (`sim.audio`).
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(try_from = "String")]
    pub enum SimAudio {
        /// What people say reaches the agent as a transcript, and replies are silent (fast, no models).
        Text = "text",
        /// People speak (espeak-ng) into the simulated microphone, through the real VAD and whisper,
        /// and the robot answers with its real voice into WAV files in `speaker_dir`.
        Speech = "speech",
    }
}

/// The simulated room's acoustics (`[sim.room]`): the robot's voice, its motors and its buzzer
/// reach the simulated microphone, mixed with what people say. Levels are linear, 1.0 = as loud
/// as played (voice) or full scale (motor noise, buzzer tone); 0 turns a sound off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomConfig {
    /// Gain of the robot's own voice at the microphone, 0..=2 (1.0: as loud as played).
    pub voice_level: f32,
    /// From the speaker to the microphone, ms.
    pub voice_delay_ms: u32,
    /// Motor hum (noise) while the wheels turn.
    pub motor_level: f32,
    /// The hum rises from nothing to `motor_level` over this long after the motors start, ms.
    pub motor_spin_up_ms: u32,
    /// The buzzer's tone while it sounds.
    pub buzzer_level: f32,
}

impl Default for RoomConfig {
    fn default() -> RoomConfig {
        RoomConfig { voice_level: 0.3, voice_delay_ms: 40, motor_level: 0.01, motor_spin_up_ms: 250, buzzer_level: 0.3 }
    }
}

impl RoomConfig {
    /// How much of `motor_level` the hum has reached `running` after the motors started: it rises
    /// in a straight line over `motor_spin_up_ms`.
    pub fn spin_up(&self, running: std::time::Duration) -> f32 {
        let spin_up = std::time::Duration::from_millis(u64::from(self.motor_spin_up_ms));
        if running >= spin_up { 1.0 } else { running.as_secs_f32() / spin_up.as_secs_f32() }
    }
}

impl botronka_bus::config::Validate for RoomConfig {
    fn validate(&self, check: &mut botronka_bus::config::Checker) {
        check.range("voice_level", self.voice_level, 0.0..=2.0);
        check.range("voice_delay_ms", self.voice_delay_ms, 0..=500);
        check.range("motor_level", self.motor_level, 0.0..=1.0);
        check.range("motor_spin_up_ms", self.motor_spin_up_ms, 0..=2000);
        check.range("buzzer_level", self.buzzer_level, 0.0..=1.0);
    }
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            speed_cm_per_s: 25.0,
            turn_deg_per_s: 90.0,
            stop_latency_s: Seconds::new(0.05),
            sensor_period_s: Seconds::new(0.1),
            sensor_noise_cm: 1.0,
            sensor_drop_rate: 0.05,
            max_distance_cm: 300.0,
            beam_half_angle_deg: 15.0,
            seed: 7,
            gpio_state_file: None,
            display_dir: None,
            camera: SimCamera::Names,
            fixtures_dir: "../shared/fixtures/faces".into(),
            audio: SimAudio::Text,
            speaker_dir: None,
            room: RoomConfig::default(),
        }
    }
}

impl botronka_bus::config::Validate for SimConfig {
    fn validate(&self, check: &mut botronka_bus::config::Checker) {
        check.range("speed_cm_per_s", self.speed_cm_per_s, 0.0..=200.0);
        check.range("turn_deg_per_s", self.turn_deg_per_s, 0.0..=720.0);
        check.seconds("stop_latency_s", self.stop_latency_s, 0.0..=2.0);
        check.seconds("sensor_period_s", self.sensor_period_s, 0.01..=2.0);
        check.range("sensor_noise_cm", self.sensor_noise_cm, 0.0..=50.0);
        check.range("sensor_drop_rate", self.sensor_drop_rate, 0.0..=1.0);
        check.range("max_distance_cm", self.max_distance_cm, 10.0..=1000.0);
        check.range("beam_half_angle_deg", self.beam_half_angle_deg, 1.0..=90.0);
        check.section("room", &self.room);
    }
}

impl SimConfig {
    /// The folder of the simulated people's photos (`BOTRONKA_FIXTURES` wins).
    pub fn fixtures(&self) -> std::path::PathBuf {
        std::env::var_os("BOTRONKA_FIXTURES").map_or_else(|| self.fixtures_dir.clone().into(), Into::into)
    }
}

/// Where the robot is: position in cm from where it started, heading in degrees (0 = initial heading).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Distance along the initial heading, cm (negative: behind the start).
    pub x_cm: f32,
    /// Distance to the left of the initial heading, cm (negative: to the right).
    pub y_cm: f32,
    /// Heading, degrees counter-clockwise (a left spin adds); not wrapped to ±180°.
    pub heading_deg: f32,
}

impl Pose {
    const START: Pose = Pose { x_cm: 0.0, y_cm: 0.0, heading_deg: 0.0 };

    fn advanced(self, command: WheelCommand, seconds: f32, config: &SimConfig) -> Pose {
        let (dx, dy) = heading_vector(self.heading_deg);
        let step = config.speed_cm_per_s * seconds;
        match command {
            WheelCommand::Forward => Pose { x_cm: self.x_cm + dx * step, y_cm: self.y_cm + dy * step, ..self },
            WheelCommand::Backward => Pose { x_cm: self.x_cm - dx * step, y_cm: self.y_cm - dy * step, ..self },
            WheelCommand::SpinLeft => Pose { heading_deg: self.heading_deg + config.turn_deg_per_s * seconds, ..self },
            WheelCommand::SpinRight => Pose { heading_deg: self.heading_deg - config.turn_deg_per_s * seconds, ..self },
            WheelCommand::Stop => self,
        }
    }
}

fn heading_vector(heading_deg: f32) -> (f32, f32) {
    let radians = heading_deg * PI / 180.0;
    (radians.cos(), radians.sin())
}

/// An obstacle placed by the scenario: a point that starts `distance_cm` ahead of the robot and
/// moves towards where the robot stood at `closing_cm_per_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Obstacle {
    since: Duration,
    x_cm: f32,
    y_cm: f32,
    /// Unit vector of the obstacle's travel.
    towards: (f32, f32),
    closing_cm_per_s: f32,
}

impl Obstacle {
    fn position_at(&self, t: Duration) -> (f32, f32) {
        let travelled = self.closing_cm_per_s * t.saturating_sub(self.since).as_secs_f32();
        (self.x_cm + self.towards.0 * travelled, self.y_cm + self.towards.1 * travelled)
    }
}

/// The shortest distance an ultrasonic sensor reports.
const MIN_RANGE_CM: f32 = 2.0;

/// The simulated world shared by the simulated devices.
#[derive(Debug)]
pub struct SimWorld {
    started: Instant,
    config: SimConfig,
    timeline: Vec<Step>,
    wiring: WheelPins,
    /// Wheel commands in time order, as (time since start, command).
    wheel_log: Mutex<Vec<(Duration, WheelCommand)>>,
    /// Levels of the GPIO pins that have been driven.
    pins: Mutex<BTreeMap<u8, bool>>,
    /// Every pin change, as (time since start, pin, level).
    pin_log: Mutex<Vec<(Duration, u8, bool)>>,
}

impl SimWorld {
    /// A world whose clock starts at `started` (the bus's start), whose wheels are wired as `wiring`,
    /// and which follows `timeline`.
    pub fn new(started: Instant, config: SimConfig, wiring: WheelPins, timeline: Vec<Step>) -> SimWorld {
        SimWorld {
            started,
            config,
            timeline,
            wiring,
            wheel_log: Mutex::new(Vec::new()),
            pins: Mutex::new(BTreeMap::new()),
            pin_log: Mutex::new(Vec::new()),
        }
    }

    /// When a pin changed level, and to what.
    pub fn pin_history(&self, pin: u8) -> Vec<(Duration, bool)> {
        let log = self.pin_log.lock().unwrap_or_else(PoisonError::into_inner);
        log.iter().filter(|(_, changed, _)| *changed == pin).map(|(at, _, high)| (*at, *high)).collect()
    }

    /// Drives a GPIO output: the motor driver's inputs move the robot as the L298N would.
    pub fn set_pin(&self, pin: u8, high: bool) {
        let levels = {
            let mut pins = self.pins.lock().unwrap_or_else(PoisonError::into_inner);
            if pins.insert(pin, high) == Some(high) {
                return;
            }
            pins.clone()
        };
        self.pin_log.lock().unwrap_or_else(PoisonError::into_inner).push((self.now(), pin, high));
        let WheelPins { in1, in2, in3, in4 } = self.wiring;
        if [in1, in2, in3, in4].contains(&pin) {
            let level = |pin| levels.get(&pin).copied().unwrap_or(false);
            let command = wheels_from_inputs(side(level(in1), level(in2)), side(level(in3), level(in4)));
            if self.wheel_log().last().map(|(_, last)| *last) != Some(command) {
                self.command_wheels(command);
            }
        }
        if let Some(file) = &self.config.gpio_state_file
            && let Err(error) = write_pin_file(file, &levels)
        {
            tracing::warn!(%error, file = %file.display(), "cannot mirror the simulated GPIO");
        }
    }

    /// The level of a GPIO output (low if never driven).
    pub fn pin(&self, pin: u8) -> bool {
        self.pins.lock().unwrap_or_else(PoisonError::into_inner).get(&pin).copied().unwrap_or(false)
    }

    /// The physical parameters the world was created with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Time since the world started.
    pub fn now(&self) -> Duration {
        self.started.elapsed()
    }

    /// Records a wheel command at the current time.
    pub fn command_wheels(&self, command: WheelCommand) {
        let at = self.now();
        self.wheel_log.lock().unwrap_or_else(PoisonError::into_inner).push((at, command));
    }

    /// Every wheel command so far.
    pub fn wheel_log(&self) -> Vec<(Duration, WheelCommand)> {
        self.wheel_log.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    /// The wheels are turning at `t` (a stop takes `stop_latency_s` to take hold).
    pub fn moving_at(&self, t: Duration) -> bool {
        self.segments_until(t).last().is_some_and(|segment| segment.command != WheelCommand::Stop)
    }

    /// The robot's pose at `t`, integrated from the wheel commands.
    pub fn pose_at(&self, t: Duration) -> Pose {
        self.segments_until(t).iter().fold(Pose::START, |pose, segment| {
            let seconds = segment.until.saturating_sub(segment.from).as_secs_f32();
            pose.advanced(segment.command, seconds, &self.config)
        })
    }

    /// Piecewise-constant wheel motion up to `t`, with the stop latency applied.
    fn segments_until(&self, t: Duration) -> Vec<Segment> {
        let log = self.wheel_log.lock().unwrap_or_else(PoisonError::into_inner);
        let latency = self.config.stop_latency_s.duration();
        let mut segments: Vec<Segment> = Vec::new();
        for &(at, command) in log.iter() {
            // Stopping coasts for the latency; starting takes hold at once.
            let effective = if command == WheelCommand::Stop { at + latency } else { at };
            if effective > t {
                break;
            }
            if let Some(last) = segments.last_mut() {
                last.until = effective.max(last.from);
            }
            segments.push(Segment { from: effective, until: t, command });
        }
        segments
    }

    /// The obstacle in place at `t`, if any.
    fn obstacle_at(&self, t: Duration) -> Option<Obstacle> {
        let mut obstacle = None;
        for step in self.timeline.iter().take_while(|step| step.at <= t) {
            match step.change {
                WorldChange::Obstacle { distance_cm, closing_cm_per_s } => {
                    let pose = self.pose_at(step.at);
                    let (dx, dy) = heading_vector(pose.heading_deg);
                    obstacle = Some(Obstacle {
                        since: step.at,
                        x_cm: pose.x_cm + dx * distance_cm,
                        y_cm: pose.y_cm + dy * distance_cm,
                        towards: (-dx, -dy),
                        closing_cm_per_s,
                    });
                }
                WorldChange::ObstacleCleared => obstacle = None,
                _ => {}
            }
        }
        obstacle
    }

    /// The true distance to the obstacle at `t` along the sensor's beam, without sensor effects.
    pub fn true_distance_at(&self, t: Duration) -> Option<f32> {
        let obstacle = self.obstacle_at(t)?;
        let pose = self.pose_at(t);
        let (ox, oy) = obstacle.position_at(t);
        let (rx, ry) = (ox - pose.x_cm, oy - pose.y_cm);
        let distance = (rx * rx + ry * ry).sqrt();
        let bearing = ry.atan2(rx) * 180.0 / PI;
        let off_axis = (bearing - pose.heading_deg + 180.0).rem_euclid(360.0) - 180.0;
        (off_axis.abs() <= self.config.beam_half_angle_deg).then_some(distance.max(MIN_RANGE_CM))
    }

    /// What the range finder reads at `t`: the measurement of the latest sensor period.
    pub fn range_at(&self, t: Duration) -> RangeReading {
        // Whole nanoseconds, so a read exactly on a period boundary belongs to that period.
        let period = self.config.sensor_period_s.duration().max(Duration::from_millis(1));
        let index = u64::try_from(t.as_nanos() / period.as_nanos().max(1)).unwrap_or(u64::MAX);
        let measured_at = period * u32::try_from(index).unwrap_or(u32::MAX);
        let draw = Draw::new(self.config.seed, index);
        if draw.unit(0) < self.config.sensor_drop_rate {
            return RangeReading::Fault { reason: "no echo".into() };
        }
        let max_cm = self.config.max_distance_cm;
        match self.true_distance_at(measured_at) {
            Some(distance) => {
                let noise = (draw.unit(1) as f32 * 2.0 - 1.0) * self.config.sensor_noise_cm;
                let cm = (distance + noise).max(MIN_RANGE_CM);
                if cm > max_cm { RangeReading::BeyondRange { max_cm } } else { RangeReading::Measured { cm } }
            }
            None => RangeReading::BeyondRange { max_cm },
        }
    }

    /// Names of the people in view at `t`, in the order they appeared.
    pub fn people_at(&self, t: Duration) -> Vec<String> {
        let mut people: Vec<String> = Vec::new();
        for step in self.timeline.iter().take_while(|step| step.at <= t) {
            match &step.change {
                WorldChange::PersonAppears { name } if !people.contains(name) => people.push(name.clone()),
                WorldChange::PersonLeaves { name } => people.retain(|person| person != name),
                _ => {}
            }
        }
        people
    }

    /// Utterances that started in `(after, until]`.
    pub fn utterances_between(&self, after: Duration, until: Duration) -> Vec<&str> {
        self.timeline
            .iter()
            .filter(|step| step.at > after && step.at <= until)
            .filter_map(|step| match &step.change {
                WorldChange::Says { text } => Some(text.as_str()),
                _ => None,
            })
            .collect()
    }
}

/// What one side of an L298N does with its two inputs: forward (1, 0), backward (0, 1), else still.
fn side(a: bool, b: bool) -> i8 {
    match (a, b) {
        (true, false) => 1,
        (false, true) => -1,
        _ => 0,
    }
}

/// The robot's motion from its left and right sides (one side alone pivots towards the other).
fn wheels_from_inputs(left: i8, right: i8) -> WheelCommand {
    match (left, right) {
        (1, 1) => WheelCommand::Forward,
        (-1, -1) => WheelCommand::Backward,
        (-1, 1) | (0, 1) | (-1, 0) => WheelCommand::SpinLeft,
        (1, -1) | (1, 0) | (0, -1) => WheelCommand::SpinRight,
        _ => WheelCommand::Stop,
    }
}

/// Reads a GPIO state file written by [`SimWorld::set_pin`].
pub fn read_pin_file(path: &Path) -> std::io::Result<BTreeMap<u8, bool>> {
    let text = std::fs::read_to_string(path)?;
    serde_json::from_str(&text).map_err(|error| std::io::Error::new(std::io::ErrorKind::InvalidData, error))
}

/// Writes a GPIO state file atomically (temporary file, then rename).
pub fn write_pin_file(path: &Path, levels: &BTreeMap<u8, bool>) -> std::io::Result<()> {
    let json = serde_json::to_string(levels).map_err(std::io::Error::other)?;
    let temporary = path.with_extension("tmp");
    std::fs::write(&temporary, json)?;
    std::fs::rename(&temporary, path)
}

#[derive(Clone, Copy, Debug)]
struct Segment {
    from: Duration,
    until: Duration,
    command: WheelCommand,
}

/// Deterministic pseudo-random numbers per (seed, sensor period): the same reading every time it is asked.
struct Draw {
    seed: u64,
    index: u64,
}

impl Draw {
    fn new(seed: u64, index: u64) -> Draw {
        Draw { seed, index }
    }

    /// A number in [0, 1) for the `stream`-th draw of this period.
    fn unit(&self, stream: u64) -> f64 {
        let mixed = splitmix64(self.seed ^ splitmix64(self.index.wrapping_mul(2).wrapping_add(stream)));
        (mixed >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::time::advance;

    const WIRING: WheelPins = WheelPins { in1: 5, in2: 6, in3: 13, in4: 19 };

    fn quiet() -> SimConfig {
        SimConfig {
            sensor_noise_cm: 0.0,
            sensor_drop_rate: 0.0,
            stop_latency_s: Seconds::new(0.0),
            ..SimConfig::default()
        }
    }

    fn obstacle(at_s: u64, distance_cm: f32, closing_cm_per_s: f32) -> Step {
        Step { at: Duration::from_secs(at_s), line: 0, change: WorldChange::Obstacle { distance_cm, closing_cm_per_s } }
    }

    #[tokio::test(start_paused = true)]
    async fn driving_forward_integrates_the_pose() {
        let world = SimWorld::new(Instant::now(), quiet(), WIRING, Vec::new());
        world.command_wheels(WheelCommand::Forward);
        advance(Duration::from_secs(2)).await;
        world.command_wheels(WheelCommand::Stop);
        advance(Duration::from_secs(1)).await;
        let pose = world.pose_at(world.now());
        assert!((pose.x_cm - 50.0).abs() < 1e-3, "{pose:?}");
        assert!(!world.moving_at(world.now()));
        assert!(world.moving_at(Duration::from_secs(1)));
    }

    #[tokio::test(start_paused = true)]
    async fn a_stop_coasts_for_the_stop_latency() {
        let config = SimConfig { stop_latency_s: Seconds::new(0.2), ..quiet() };
        let world = SimWorld::new(Instant::now(), config, WIRING, Vec::new());
        world.command_wheels(WheelCommand::Forward);
        advance(Duration::from_secs(1)).await;
        world.command_wheels(WheelCommand::Stop);
        assert!(world.moving_at(Duration::from_millis(1_199)));
        assert!(!world.moving_at(Duration::from_millis(1_200)));
        assert!((world.pose_at(Duration::from_secs(5)).x_cm - 30.0).abs() < 1e-3);
    }

    #[tokio::test(start_paused = true)]
    async fn the_range_closes_as_robot_and_obstacle_approach() {
        let world = SimWorld::new(Instant::now(), quiet(), WIRING, vec![obstacle(1, 100.0, 10.0)]);
        assert_eq!(world.range_at(Duration::from_millis(500)), RangeReading::BeyondRange { max_cm: 300.0 });
        advance(Duration::from_secs(2)).await;
        assert_eq!(world.true_distance_at(world.now()), Some(90.0));
        world.command_wheels(WheelCommand::Forward);
        advance(Duration::from_secs(1)).await;
        // The obstacle closed 10 cm and the robot drove 25 cm.
        assert!((world.true_distance_at(world.now()).expect("in the beam") - 55.0).abs() < 1e-3);
    }

    #[tokio::test(start_paused = true)]
    async fn turning_away_takes_the_obstacle_out_of_the_beam() {
        let world = SimWorld::new(Instant::now(), quiet(), WIRING, vec![obstacle(0, 50.0, 0.0)]);
        world.command_wheels(WheelCommand::SpinLeft);
        advance(Duration::from_secs(1)).await;
        assert_eq!(world.true_distance_at(world.now()), None);
    }

    #[test]
    fn readings_are_noisy_drop_sometimes_and_repeat_within_a_period() {
        let config = SimConfig { sensor_noise_cm: 1.0, sensor_drop_rate: 0.05, ..SimConfig::default() };
        let world = SimWorld::new(Instant::now(), config, WIRING, vec![obstacle(0, 100.0, 0.0)]);
        let readings: Vec<RangeReading> =
            (0..2000).map(|i| world.range_at(Duration::from_millis(i * 100 + 50))).collect();
        let drops = readings.iter().filter(|r| matches!(r, RangeReading::Fault { .. })).count();
        assert!((50..=150).contains(&drops), "about 5 % dropped, got {drops}");
        assert!(readings.iter().filter_map(RangeReading::cm).all(|cm| (99.0..=101.0).contains(&cm)));
        assert_eq!(world.range_at(Duration::from_millis(110)), world.range_at(Duration::from_millis(190)));
        assert_ne!(
            world.range_at(Duration::from_millis(299)),
            world.range_at(Duration::from_millis(300)),
            "300 ms opens a period"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn the_l298n_inputs_drive_the_simulated_robot() {
        let world = SimWorld::new(Instant::now(), quiet(), WIRING, Vec::new());
        let drive = |levels: [bool; 4]| {
            for (pin, level) in [5, 6, 13, 19].into_iter().zip(levels) {
                world.set_pin(pin, level);
            }
        };
        drive([true, false, true, false]);
        advance(Duration::from_secs(1)).await;
        drive([false, true, true, false]);
        advance(Duration::from_millis(500)).await;
        drive([false, false, false, false]);
        let commands: Vec<WheelCommand> = world.wheel_log().into_iter().map(|(_, command)| command).collect();
        // Setting the four pins one by one passes through intermediate states; the robot ends where the table says.
        assert_eq!(commands.first(), Some(&WheelCommand::SpinRight), "IN1 alone pivots right");
        assert!(commands.contains(&WheelCommand::Forward) && commands.contains(&WheelCommand::SpinLeft));
        assert_eq!(commands.last(), Some(&WheelCommand::Stop));
        let pose = world.pose_at(world.now());
        assert!((pose.x_cm - 25.0).abs() < 1e-3 && (pose.heading_deg - 45.0).abs() < 1e-3, "{pose:?}");
    }

    #[test]
    fn pin_levels_are_mirrored_to_the_state_file() {
        let dir = std::env::temp_dir().join(format!("botronka-gpio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let file = dir.join("gpio.json");
        let config = SimConfig { gpio_state_file: Some(file.clone()), ..quiet() };
        let world = SimWorld::new(Instant::now(), config, WIRING, Vec::new());
        world.set_pin(5, true);
        world.set_pin(17, true);
        world.set_pin(17, false);
        let levels = read_pin_file(&file).expect("written");
        assert_eq!(levels, BTreeMap::from([(5, true), (17, false)]));
        std::fs::remove_dir_all(&dir).expect("cleaned up");
    }

    #[test]
    fn people_come_and_go_with_the_timeline() {
        let step = |at_s, change| Step { at: Duration::from_secs(at_s), line: 0, change };
        let timeline = vec![
            step(1, WorldChange::PersonAppears { name: "obama".into() }),
            step(2, WorldChange::PersonAppears { name: "biden".into() }),
            step(3, WorldChange::PersonLeaves { name: "obama".into() }),
            step(4, WorldChange::Says { text: "move forward".into() }),
        ];
        let world = SimWorld::new(Instant::now(), quiet(), WIRING, timeline);
        assert!(world.people_at(Duration::ZERO).is_empty());
        assert_eq!(world.people_at(Duration::from_secs(2)), ["obama", "biden"]);
        assert_eq!(world.people_at(Duration::from_secs(3)), ["biden"]);
        assert_eq!(world.utterances_between(Duration::from_secs(3), Duration::from_secs(4)), ["move forward"]);
        assert!(world.utterances_between(Duration::from_secs(4), Duration::from_secs(9)).is_empty());
    }
}
