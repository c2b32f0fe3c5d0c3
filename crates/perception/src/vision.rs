//! The vision actor: camera, face engine, stability gate, presence hold, people database.
//!
//! Its behaviour is built by the vision issue; until then it runs, publishes nothing and stops on
//! shutdown, so the state store keeps reporting nobody in view (everyone UNKNOWN, motion locked).

use botronka_bus::config::{Checker, Validate};
use botronka_bus::{ActorContext, Source, Trust};
use serde::{Deserialize, Serialize};

/// `[perception.vision]` (seed §1.3 `vision`, effective values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Recognition frame size, pixels.
    pub width: u32,
    pub height: u32,
    /// Presence detection rate at 320×240 (thesis FR-1: at least 5).
    pub detect_fps: f64,
    /// Recognition rate of new or changed faces.
    pub recognition_fps: f64,
    /// A face stays "present" this long after it was last seen.
    pub presence_hold_s: f64,
    /// A name is stable when it is the match in `stable_k` of the last `stable_window` frames.
    pub stable_k: u32,
    pub stable_window: u32,
    /// Trust of a recognised name that has none recorded.
    pub default_trust: Trust,
    /// YuNet score threshold and NMS IoU.
    pub detector_score: f32,
    pub detector_nms: f32,
    /// YuNet model file, in `paths.models_dir`.
    pub detector_model: String,
    /// Face embedder: `dlib` (150×150, Euclidean < 0.6) or `sface` (112×112, cosine > 0.6).
    pub embedder: String,
    /// The people database is re-read when it changed, at most this often.
    pub reload_every_s: f64,
    /// Enrolment: samples averaged, attempts at most, seconds between attempts.
    pub enroll_samples: u32,
    pub enroll_max_attempts: u32,
    pub enroll_interval_s: f64,
}

impl Validate for VisionConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("width", self.width, 160..=1920);
        check.range("height", self.height, 120..=1080);
        check.range("detect_fps", self.detect_fps, 0.1..=30.0);
        check.range("recognition_fps", self.recognition_fps, 0.1..=30.0);
        check.range("presence_hold_s", self.presence_hold_s, 0.0..=30.0);
        check.range("stable_window", self.stable_window, 1..=20);
        check.range("stable_k", self.stable_k, 1..=self.stable_window.max(1));
        check.range("detector_score", self.detector_score, 0.1..=1.0);
        check.range("detector_nms", self.detector_nms, 0.05..=0.95);
        check.require("embedder", matches!(self.embedder.as_str(), "dlib" | "sface"), || {
            format!("{:?} is not an embedder: expected dlib or sface", self.embedder)
        });
        check.range("reload_every_s", self.reload_every_s, 0.25..=3600.0);
        check.range("enroll_samples", self.enroll_samples, 1..=20);
        check.range("enroll_max_attempts", self.enroll_max_attempts, self.enroll_samples.max(1)..=100);
        check.range("enroll_interval_s", self.enroll_interval_s, 0.0..=5.0);
    }
}

/// Runs until shutdown. Publishes nothing yet (see the module docs).
pub async fn run(ctx: ActorContext, _config: &VisionConfig) -> Result<(), std::convert::Infallible> {
    ctx.idle_until_shutdown(Source::Vision, "no camera pipeline in this build yet: nobody is ever in view").await;
    Ok(())
}
