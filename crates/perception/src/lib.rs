//! Perception: who is in front of the robot (vision), how far the way ahead is clear (range), and
//! how the body itself is (health).
//!
//! Children run by the supervisor:
//!
//! | child | entry | inputs | outputs |
//! |---|---|---|---|
//! | `health` | [`health::run`] | a [`Body`](health::Body): `get_throttled`, CPU temperature, disk, memory | `HealthChanged` when something changes |
//! | `range` | [`range::run`] | a [`RangeFinder`](botronka_hal::RangeFinder) | `DistanceMeasured` every `perception.range.sensor_period_s` |
//! | `vision` | [`vision::run`] | a face source, the people database, jobs on the people desk | `IdentityObserved`, `VisionFailed`, `PeopleAnswered` |
//!
//! Timing rules and their keys:
//! - the body sampled every `health.period_s` (5 s); a change is published at once;
//! - one range reading per `range.sensor_period_s` (0.1 s); a late tick is not made up; a period
//!   without a measurement taken within it counts as a missed echo, `range.fault_after_pings` in a
//!   row are a fault (a stalled sensor thread is a fault, never a fresh-looking old reading);
//! - vision: detection at `vision.detect_fps`, recognition at `vision.recognition_fps`,
//!   stability gate `vision.stable_k` of `vision.stable_window`, presence hold `vision.presence_hold_s`,
//!   database reload every `vision.reload_every_s`, enrolment `vision.enroll_*`; a camera or face
//!   engine call unanswered after `vision.frame_timeout_s` (2 s) is late: nobody is in view until
//!   it answers, so a stalled camera never leaves the last face and its trust in force; unanswered
//!   after `vision.hung_after_s` (15 s) it is hung, and the child fails.
//!
//! Failure behaviour: each child returns an error (or panics) and is restarted by the supervisor;
//! `range` is critical (motion stops and the process exits when it cannot be kept running; a sensor
//! that only reports faults keeps it running, in the "no motion" mode), `vision`
//! degrades to `no_vision` (everyone UNKNOWN, motion locked), `health` to `no_health` (its last
//! report stands: a crashed monitor never clears an under-voltage).
//!
//! The pieces: the health monitor ([`health`]); the range loop with its filter and the HC-SR04 driver; the people database
//! ([`people`]) and the vision child ([`vision`]: matching, stability gate, presence hold, people
//! jobs, reload on change) over a [`FaceSource`](vision::FaceSource): on the robot
//! [`camera::CameraFaces`] (the Pi camera through `rpicam-vid`, and the [`face`] engine: YuNet +
//! dlib/SFace through `tract-onnx`), in the simulator [`sim_faces`].

use botronka_bus::config::{Checker, Validate};
use serde::{Deserialize, Serialize};

pub mod camera;
pub mod face;
pub mod hc_sr04;
pub mod health;
pub mod people;
pub mod range;
pub mod sim_faces;
pub mod vision;

/// `[perception]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptionConfig {
    /// `[perception.vision]`: the camera, face detection and recognition, enrolment.
    pub vision: vision::VisionConfig,
    /// `[perception.range]`: the front HC-SR04 range finder and its filter.
    pub range: range::RangeConfig,
    /// `[perception.health]`: how often the body is sampled and when it warns.
    pub health: health::HealthConfig,
}

impl Validate for PerceptionConfig {
    fn validate(&self, check: &mut Checker) {
        check.section("vision", &self.vision);
        check.section("range", &self.range);
        check.section("health", &self.health);
    }
}
