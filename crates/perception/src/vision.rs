//! The vision actor: faces in view, who they are, and the people database.
//!
//! ```text
//!            every 1/detect_fps                      between frames
//!  FaceSource ──faces+embeddings──▶ Recognizer ──▶ IdentityObserved
//!                                      ▲
//!  PeopleJobs ──register/trust/forget──┴── PeopleDb (the only writer) ──▶ PeopleAnswered
//! ```
//!
//! Per frame: every face is matched against the database by the source's [`Metric`] (the threshold
//! belongs to the embedder); the primary (largest) face is named only when the same name matched in
//! `stable_k` of the last `stable_window` frames. When the face leaves, "a face is here" is held for
//! `presence_hold_s` with trust UNKNOWN: the hold keeps the conversation open, never the previous
//! person's trust, so a new face never inherits it.
//!
//! People jobs run between frames. Registration samples the one face that matches nobody:
//! `enroll_samples` frames `enroll_interval_s` apart, at most `enroll_max_attempts` frames, refused
//! when no new face or more than one is in view; the samples' mean, L2-normalised, is stored.
//! A registration approved after the newcomer stepped aside (`introduced_at_ms`) is enrolled from
//! the frames of the [`INTRODUCTION_LOOKBACK`] before they asked, when each of those showed that one
//! stranger and no other ([`StrangersSeen`], kept in memory for [`STRANGERS_KEPT`] only).
//!
//! The face source is the camera and face engine on the robot, and the simulated world's faces in
//! `botronka sim`; without one the actor still serves the people database and reports nobody in
//! view.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::people::{PeopleChange, PeopleJob, PeopleJobs, PeopleOutcome, PersonName};
use botronka_bus::record::channels::CameraSnapshot;
use botronka_bus::{ActorContext, Event, Face, Identity, PeopleAnswer, Source, Trust};
use serde::{Deserialize, Serialize};
use tokio::time::MissedTickBehavior;

use crate::people::{ChangeRefused, LastOwner, Metric, PeopleDb, PeopleDbError, Person, mean_unit};

/// `[perception.vision]`: the camera's frames, face detection and recognition, and enrolment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Recognition frame width, pixels.
    pub width: u32,
    /// Recognition frame height, pixels; presence detection uses half of width and height.
    pub height: u32,
    /// Presence detection rate at 320×240, frames per second, 0.1..=30 (at 5 a person is noticed within 0.2 s).
    pub detect_fps: f64,
    /// Recognition rate of new or changed faces.
    pub recognition_fps: f64,
    /// A face stays "present" this long after it was last seen.
    pub presence_hold_s: Seconds,
    /// A call of the face source that has not answered within this is late: nobody is in view
    /// until it answers.
    pub frame_timeout_s: Seconds,
    /// A call of the face source that has not answered within this is hung: the child fails.
    pub hung_after_s: Seconds,
    /// A name is stable when it is the match in `stable_k` of the last `stable_window` frames.
    pub stable_k: u32,
    /// How many recent frames the stability gate and the owner-in-view count look at; 1..=20.
    pub stable_window: u32,
    /// Trust of a recognised name that has none recorded.
    pub default_trust: Trust,
    /// YuNet keeps a face whose score reaches this, 0.1..=1.
    pub detector_score: f32,
    /// NMS drops the lower-scoring of two detections overlapping by more than this IoU; 0.05..=0.95.
    pub detector_nms: f32,
    /// YuNet model file, in `paths.models_dir`.
    pub detector_model: String,
    /// Face embedder: `dlib` (150×150, Euclidean < 0.6) or `sface` (112×112, cosine > 0.363).
    pub embedder: String,
    /// Inference backend: `tract` (the robot's) or `opencv` (builds with the `opencv` feature).
    pub backend: String,
    /// The people database is re-read when it changed, at most this often.
    pub reload_every_s: Seconds,
    /// Face samples averaged into one enrolment.
    pub enroll_samples: u32,
    /// Frames looked at, at most, to collect `enroll_samples` samples before registration gives up;
    /// at least `enroll_samples`.
    pub enroll_max_attempts: u32,
    /// Pause between two enrolment frames; 0..=5 s.
    pub enroll_interval_s: Seconds,
    /// A camera snapshot for viewers (a recording, the live view) this often; 0: never.
    pub snapshot_every_s: Seconds,
}

impl Validate for VisionConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("width", self.width, 160..=1920);
        check.range("height", self.height, 120..=1080);
        check.range("detect_fps", self.detect_fps, 0.1..=30.0);
        check.range("recognition_fps", self.recognition_fps, 0.1..=30.0);
        check.seconds("presence_hold_s", self.presence_hold_s, 0.0..=30.0);
        check.seconds("frame_timeout_s", self.frame_timeout_s, 0.1..=30.0);
        check.seconds("hung_after_s", self.hung_after_s, self.frame_timeout_s.as_secs_f64()..=300.0);
        check.range("stable_window", self.stable_window, 1..=20);
        check.range("stable_k", self.stable_k, 1..=self.stable_window.max(1));
        check.range("detector_score", self.detector_score, 0.1..=1.0);
        check.range("detector_nms", self.detector_nms, 0.05..=0.95);
        check.require("embedder", matches!(self.embedder.as_str(), "dlib" | "sface"), || {
            format!("{:?} is not an embedder: expected dlib or sface", self.embedder)
        });
        check.require("backend", matches!(self.backend.as_str(), "tract" | "opencv"), || {
            format!("{:?} is not an inference backend: expected tract or opencv", self.backend)
        });
        check.require("backend", self.backend != "opencv" || cfg!(feature = "opencv"), || {
            "opencv: this build has no opencv backend (build with `--features opencv`)".into()
        });
        check.seconds("reload_every_s", self.reload_every_s, 0.25..=3600.0);
        check.range("enroll_samples", self.enroll_samples, 1..=20);
        check.range("enroll_max_attempts", self.enroll_max_attempts, self.enroll_samples.max(1)..=100);
        check.seconds("enroll_interval_s", self.enroll_interval_s, 0.0..=5.0);
        let every = self.snapshot_every_s.as_secs_f64();
        check.require("snapshot_every_s", every == 0.0 || (0.5..=60.0).contains(&every), || {
            format!("{every} is out of range: expected 0 (no snapshots) or 0.5 to 60")
        });
    }
}

/// One face in a frame, as the face engine saw it.
#[derive(Clone, Debug, PartialEq)]
pub struct SeenFace {
    /// `[x, y, w, h]` in frame pixels.
    pub bbox: [i32; 4],
    /// The face's embedding by the source's model, matched against the database under [`FaceSource::model`].
    pub embedding: Vec<f32>,
}

impl SeenFace {
    fn area(&self) -> i64 {
        i64::from(self.bbox[2].max(0)) * i64::from(self.bbox[3].max(0))
    }
}

/// The camera and the face engine: the faces of one frame. Blocking; run off the async runtime.
pub trait FaceSource: Send + Sync {
    /// The face model whose embeddings these are (`dlib`, `sface`, `sim`): the database key.
    fn model(&self) -> &str;
    /// How this source's embeddings compare, with the threshold of its model.
    fn metric(&self) -> Metric;
    /// The faces of the newest frame with their embeddings (recognition, at 640×480).
    fn faces(&self) -> Result<Vec<SeenFace>, SightError>;
    /// Only how many faces the newest frame holds (presence, cheaper: 320×240, no embeddings).
    fn count(&self) -> Result<usize, SightError> {
        self.faces().map(|faces| faces.len())
    }
    /// The newest frame as a picture, where the source has pictures (`botronka selftest` saves it).
    fn snapshot(&self) -> Result<Option<image::RgbImage>, SightError> {
        Ok(None)
    }
}

/// Why a face source saw nothing: the camera gave no frame, or the face engine failed on it.
#[derive(Debug, thiserror::Error)]
pub enum SightError {
    /// The camera gave no frame.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// The face engine failed on the frame.
    #[error("face engine: {0}")]
    Engine(#[from] crate::face::FaceError),
    /// The call panicked (in the camera or the engine).
    #[error("face engine: {0}")]
    Crashed(#[from] tokio::task::JoinError),
    /// The frame could not be kept as a picture for viewers.
    #[error("cannot encode the snapshot as JPEG: {0}")]
    Snapshot(#[source] image::ImageError),
}

/// What the vision child works with.
#[derive(Clone)]
pub struct VisionDevices {
    /// `None` where this build has no camera pipeline: nobody is ever in view.
    pub faces: Option<Arc<dyn FaceSource>>,
    /// The people database file (`paths.people_db`): loaded at start, changed by the people jobs.
    pub people_db: PathBuf,
    /// The robot's own database: a corrupt file is moved aside and recovered from its backup.
    /// Otherwise (`botronka chat`) it is an error, and the file is left as it is.
    pub recovers: bool,
    /// People jobs (register, trust, forget) from cognition; the receiver outlives restarts of the child.
    pub jobs: PeopleJobs,
    /// Where camera snapshots go, when `snapshot_every_s` asks for them.
    pub snapshots: Option<tokio::sync::broadcast::Sender<Arc<CameraSnapshot>>>,
}

impl std::fmt::Debug for VisionDevices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionDevices")
            .field("faces", &self.faces.is_some())
            .field("people_db", &self.people_db)
            .finish_non_exhaustive()
    }
}

/// The pure per-frame logic: matching, the stability gate and the presence hold.
#[derive(Debug)]
pub struct Recognizer {
    model: String,
    metric: Metric,
    stable_k: usize,
    window: usize,
    presence_hold: Duration,
    /// The primary face's match in recent frames (`None`: no face or no match).
    history: VecDeque<Option<PersonName>>,
    /// Whether an OWNER's face was in recent frames.
    owner_history: VecDeque<bool>,
    last_face: Option<Duration>,
    owner_seen: Option<Duration>,
}

impl Recognizer {
    /// A recognizer for `model`'s embeddings compared by `metric`, with the stability gate and the
    /// presence hold of `config`, and no history yet.
    pub fn new(config: &VisionConfig, model: &str, metric: Metric) -> Recognizer {
        Recognizer {
            model: model.to_owned(),
            metric,
            stable_k: config.stable_k as usize,
            window: config.stable_window as usize,
            presence_hold: config.presence_hold_s.duration(),
            history: VecDeque::new(),
            owner_history: VecDeque::new(),
            last_face: None,
            owner_seen: None,
        }
    }

    /// The faces in `frame` that match nobody in `db`.
    pub fn strangers<'f>(&self, frame: &'f [SeenFace], db: &PeopleDb) -> Vec<&'f SeenFace> {
        frame.iter().filter(|face| db.closest(&self.model, self.metric, &face.embedding).0.is_none()).collect()
    }

    /// One frame at `now` → what the robot knows about who is in view.
    pub fn observe(&mut self, mut frame: Vec<SeenFace>, db: &PeopleDb, now: Duration) -> Identity {
        frame.sort_by_key(|face| std::cmp::Reverse(face.area()));
        let faces: Vec<(Face, Option<&Person>)> = frame
            .iter()
            .map(|seen| {
                let (person, distance) = db.closest(&self.model, self.metric, &seen.embedding);
                let face = Face {
                    bbox: seen.bbox,
                    name: person.map(|p| p.name.to_string()),
                    trust: person.map_or(Trust::Unknown, |p| p.trust),
                    distance,
                };
                (face, person)
            })
            .collect();
        let primary = faces.first().and_then(|(_, person)| *person);
        remember(&mut self.history, self.window, primary.map(|person| person.name.clone()));
        remember(&mut self.owner_history, self.window, faces.iter().any(|(face, _)| face.trust == Trust::Owner));
        let owner_in_view = self.owner_history.iter().filter(|&&owner| owner).count() >= self.stable_k;
        if owner_in_view {
            self.owner_seen = Some(now);
        }
        if !faces.is_empty() {
            self.last_face = Some(now);
        }
        let stable = primary.filter(|person| {
            self.history.iter().filter(|name| name.as_ref() == Some(&person.name)).count() >= self.stable_k
        });
        let held = self.last_face.is_some_and(|at| now.saturating_sub(at) <= self.presence_hold);
        let similarity = faces.first().and_then(|(face, _)| face.distance).unwrap_or(0.0);
        Identity {
            face_present: !faces.is_empty() || held,
            name: stable.map(|person| person.name.to_string()),
            trust: stable.map_or(Trust::Unknown, |person| person.trust),
            trust_score: stable.map_or(0, |person| self.metric.trust_score(similarity, person.trust)),
            similarity,
            stable: stable.is_some(),
            seconds_since_last_seen: stable.map(|_| 0.0),
            seconds_since_owner_seen: self.owner_seen.map(|at| now.saturating_sub(at).as_secs_f64()),
            owner_in_view,
            faces: faces.into_iter().map(|(face, _)| face).collect(),
        }
    }
}

/// Appends to a window of the last `window` frames.
fn remember<T>(history: &mut VecDeque<T>, window: usize, value: T) {
    if history.len() == window {
        history.pop_front();
    }
    history.push_back(value);
}

/// A vision child that cannot go on: the supervisor restarts it.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The people database could not be opened (or, for the robot's own, recovered) at start.
    #[error(transparent)]
    Database(#[from] PeopleDbError),
    /// A face source call did not answer within `hung_after_s` (the value carried).
    #[error("the face engine did not answer within {0:?}: the camera or the engine is hung")]
    Hung(Duration),
}

/// A call of the face source that did not come to an answer.
#[derive(Debug)]
enum FaceCallError {
    /// It answered with an error.
    Failed(SightError),
    /// It has not answered within `hung_after_s`.
    Hung(Duration),
}

impl From<FaceCallError> for String {
    fn from(error: FaceCallError) -> String {
        match error {
            FaceCallError::Failed(error) => error.to_string(),
            FaceCallError::Hung(limit) => format!("the camera did not answer within {limit:?}"),
        }
    }
}

/// Runs until shutdown: frames at `detect_fps`, people jobs between them.
pub async fn run(ctx: ActorContext, config: &VisionConfig, devices: VisionDevices) -> Result<(), VisionError> {
    let (mut db, recovered) = if devices.recovers {
        PeopleDb::open_recovering(&devices.people_db)?
    } else {
        (PeopleDb::load(&devices.people_db)?, None)
    };
    if let Some(report) = recovered {
        tracing::error!("{report}");
        ctx.bus.publish(Source::Vision, Event::VisionFailed { error: report });
    }
    tracing::info!(people = db.people().len(), path = %devices.people_db.display(), "people database loaded");
    let Some(source) = devices.faces.clone() else {
        tracing::info!("no camera pipeline in this build yet: nobody is ever in view");
        return serve_jobs_only(&ctx, &devices, &mut db).await;
    };
    let mut recognizer = Recognizer::new(config, source.model(), source.metric());
    let mut frames = tokio::time::interval(Duration::from_secs_f64(1.0 / config.detect_fps));
    frames.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut jobs = devices.jobs.lock().await;
    let mut camera_failed = false;
    let mut reload = Reload::new(config, &db);
    let mut pace = Pace::new(config);
    let limits = CallLimits::of(config);
    let mut strangers_seen = StrangersSeen::default();
    let mut snapshots = Snapshots::new(config, devices.snapshots.clone());
    let mut in_view: Vec<Face> = Vec::new();
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            _ = frames.tick() => {
                let now = ctx.bus.since_start();
                reload.check(&mut db, now);
                if let Some(snapshots) = snapshots.as_mut().filter(|snapshots| snapshots.due(now)) {
                    snapshots.take(&source, limits, &ctx.bus, &in_view, now).await;
                }
                let looked = if pace.presence_first(now) {
                    blocking(&source, limits, &ctx.bus, |source| source.count()).await.map(|count| pace.needs_recognition(count))
                } else {
                    Ok(true)
                };
                let seen = match looked {
                    Ok(false) => continue,
                    Ok(true) => blocking(&source, limits, &ctx.bus, |source| source.faces()).await,
                    Err(error) => Err(error),
                };
                match seen {
                    Ok(faces) => {
                        if std::mem::take(&mut camera_failed) {
                            tracing::info!("the camera is back");
                        }
                        pace.recognised(now, faces.len());
                        let strangers = recognizer.strangers(&faces, &db).iter().map(|face| face.embedding.clone()).collect();
                        strangers_seen.saw(now, strangers);
                        let identity = recognizer.observe(faces, &db, now);
                        in_view.clone_from(&identity.faces);
                        ctx.bus.publish(Source::Vision, Event::IdentityObserved(identity));
                    }
                    Err(FaceCallError::Hung(limit)) => {
                        // The call may never return: a fresh child starts over (the supervisor's
                        // intensity bounds the threads left hanging).
                        tracing::error!(?limit, "the face engine is hung");
                        ctx.bus.publish(Source::Vision, Event::IdentityObserved(Identity::nobody()));
                        return Err(VisionError::Hung(limit));
                    }
                    Err(FaceCallError::Failed(error)) => {
                        if !std::mem::replace(&mut camera_failed, true) {
                            tracing::warn!(%error, "the camera failed");
                        }
                        in_view.clear();
                        ctx.bus.publish(Source::Vision, Event::VisionFailed { error: error.to_string() });
                        ctx.bus.publish(Source::Vision, Event::IdentityObserved(Identity::nobody()));
                    }
                }
            }
            job = jobs.recv() => {
                let Some(job) = job else { return Ok(()) };
                let enrol = Enrolment { config, seen: &strangers_seen, source: &source, recognizer: &recognizer, shutdown: &ctx.shutdown, bus: &ctx.bus, limits };
                serve(&ctx, &mut db, job, Some(enrol)).await;
                reload.saw(&db);
            }
        }
    }
}

/// Re-reads the database when another writer (the `botronka people` CLI) changed the file, at
/// most every `reload_every_s`; a file that does not load keeps the database in memory.
struct Reload {
    every: Duration,
    next: Duration,
    seen: Option<std::time::SystemTime>,
}

impl Reload {
    fn new(config: &VisionConfig, db: &PeopleDb) -> Reload {
        let every = config.reload_every_s.duration();
        Reload { every, next: every, seen: PeopleDb::modified(db.path()) }
    }

    fn saw(&mut self, db: &PeopleDb) {
        self.seen = PeopleDb::modified(db.path());
    }

    fn check(&mut self, db: &mut PeopleDb, now: Duration) {
        if now < self.next {
            return;
        }
        self.next = now + self.every;
        let modified = PeopleDb::modified(db.path());
        if modified == self.seen {
            return;
        }
        self.seen = modified;
        match PeopleDb::load(db.path()) {
            Ok(fresh) => {
                tracing::info!(people = fresh.people().len(), "the people database changed; reloaded");
                *db = fresh;
            }
            Err(error) => {
                tracing::error!(%error, "the changed people database did not load; keeping the one in memory")
            }
        }
    }
}

async fn serve_jobs_only(ctx: &ActorContext, devices: &VisionDevices, db: &mut PeopleDb) -> Result<(), VisionError> {
    let mut jobs = devices.jobs.lock().await;
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            job = jobs.recv() => {
                let Some(job) = job else { return Ok(()) };
                serve(ctx, db, job, None).await;
            }
        }
    }
}

/// Camera snapshots for viewers: every `snapshot_every_s`, the newest frame as a JPEG with the
/// faces vision last reported (a failed or empty snapshot is skipped; the face calls judge the camera).
struct Snapshots {
    every: Duration,
    last: Option<Duration>,
    out: tokio::sync::broadcast::Sender<Arc<CameraSnapshot>>,
}

/// JPEG quality of a snapshot: about 30 kB at 640×480.
const SNAPSHOT_QUALITY: u8 = 75;

impl Snapshots {
    /// `None` when snapshots are off, or nobody takes them.
    fn new(
        config: &VisionConfig,
        out: Option<tokio::sync::broadcast::Sender<Arc<CameraSnapshot>>>,
    ) -> Option<Snapshots> {
        let out = out.filter(|_| !config.snapshot_every_s.duration().is_zero())?;
        Some(Snapshots { every: config.snapshot_every_s.duration(), last: None, out })
    }

    /// A snapshot is due, and someone (a recording, the live view) takes it: no frame is encoded for nobody.
    fn due(&self, now: Duration) -> bool {
        self.out.receiver_count() > 0 && self.last.is_none_or(|last| now.saturating_sub(last) >= self.every)
    }

    async fn take(
        &mut self,
        source: &Arc<dyn FaceSource>,
        limits: CallLimits,
        bus: &botronka_bus::Bus,
        faces: &[Face],
        now: Duration,
    ) {
        self.last = Some(now);
        let taken = blocking(source, limits, bus, |source| {
            let Some(frame) = source.snapshot()? else { return Ok(None) };
            let mut jpeg = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, SNAPSHOT_QUALITY)
                .encode_image(&frame)
                .map_err(SightError::Snapshot)?;
            Ok(Some((jpeg, frame.width(), frame.height())))
        });
        match taken.await {
            Ok(Some((jpeg, width, height))) => {
                let mono_us = u64::try_from(now.as_micros()).unwrap_or(u64::MAX);
                let snapshot = CameraSnapshot { mono_us, jpeg, width, height, faces: faces.to_vec() };
                // Nobody watching is not an error: the snapshot is simply not kept.
                drop(self.out.send(Arc::new(snapshot)));
            }
            Ok(None) => {}
            Err(error) => tracing::debug!(?error, "no camera snapshot"),
        }
    }
}

/// How long a call of the face source may take. A busy machine (a model loading beside it) makes
/// calls late; only a call that never comes back is hung, and restarting for a late one would
/// only add a second call beside the first.
#[derive(Clone, Copy, Debug)]
struct CallLimits {
    /// Unanswered this long, the call is late.
    late: Duration,
    /// Unanswered this long, the call is hung.
    hung: Duration,
}

impl CallLimits {
    fn of(config: &VisionConfig) -> CallLimits {
        let late = config.frame_timeout_s.duration();
        CallLimits { late, hung: config.hung_after_s.duration().max(late) }
    }
}

/// Runs a blocking call of the face source off the async runtime. Unanswered within
/// `limits.late`, nobody is in view on `bus` until it answers, whatever the call is for (a frame,
/// a snapshot, an enrolment sample: no stale trust meanwhile); it is given up as hung after
/// `limits.hung`.
async fn blocking<T: Send + 'static>(
    source: &Arc<dyn FaceSource>,
    limits: CallLimits,
    bus: &botronka_bus::Bus,
    call: impl FnOnce(&dyn FaceSource) -> Result<T, SightError> + Send + 'static,
) -> Result<T, FaceCallError> {
    let source = Arc::clone(source);
    let mut answer = tokio::task::spawn_blocking(move || call(source.as_ref()));
    let answered = match tokio::time::timeout(limits.late, &mut answer).await {
        Ok(answered) => answered,
        Err(_) => {
            tracing::warn!(late = ?limits.late, "the face engine is late: nobody is in view until it answers");
            bus.publish(Source::Vision, Event::IdentityObserved(Identity::nobody()));
            let rest = limits.hung.saturating_sub(limits.late);
            tokio::time::timeout(rest, answer).await.map_err(|_| FaceCallError::Hung(limits.hung))?
        }
    };
    match answered {
        Err(error) => Err(FaceCallError::Failed(error.into())),
        Ok(answer) => answer.map_err(FaceCallError::Failed),
    }
}

/// When a frame is recognised: every `1/recognition_fps` while faces are in view, at once when
/// the number of faces changes, and every frame while nobody is (the presence hold runs out on time).
/// The other frames only count faces (presence, at `detect_fps`).
#[derive(Debug)]
struct Pace {
    every: Duration,
    last: Option<(Duration, usize)>,
}

impl Pace {
    fn new(config: &VisionConfig) -> Pace {
        Pace { every: Duration::from_secs_f64(1.0 / config.recognition_fps), last: None }
    }

    /// This frame starts with a presence count (recognition is not yet due).
    fn presence_first(&self, now: Duration) -> bool {
        self.last.is_some_and(|(at, faces)| faces > 0 && now.saturating_sub(at) < self.every)
    }

    /// After a presence count: recognise when the number of faces changed.
    fn needs_recognition(&self, count: usize) -> bool {
        self.last.is_none_or(|(_, faces)| faces != count)
    }

    fn recognised(&mut self, now: Duration, faces: usize) {
        self.last = Some((now, faces));
    }
}

/// How far back before a newcomer asked to be registered their face is looked for.
pub const INTRODUCTION_LOOKBACK: Duration = Duration::from_secs(10);
/// How long strangers' faces stay in memory: the lookback plus the owner's time to approve
/// (`cognition.agent.approval_timeout_s`, 20 s by default), with room. Never written anywhere.
pub const STRANGERS_KEPT: Duration = Duration::from_secs(45);

/// The embeddings of the strangers in each recognised frame lately, newest last.
#[derive(Debug, Default)]
pub struct StrangersSeen {
    frames: VecDeque<(Duration, Vec<Vec<f32>>)>,
}

impl StrangersSeen {
    /// A frame at `now` with these strangers in it (none is a frame too: it shows who was not there).
    pub fn saw(&mut self, now: Duration, strangers: Vec<Vec<f32>>) {
        while self.frames.front().is_some_and(|(at, _)| now.saturating_sub(*at) > STRANGERS_KEPT) {
            self.frames.pop_front();
        }
        self.frames.push_back((now, strangers));
    }

    /// The last `wanted` looks at the one stranger in view in the lookback before `asked_at`: only
    /// when no frame then showed two strangers, and every look matches the latest by `metric`
    /// (one newcomer, not two in turn).
    pub fn the_one_before(&self, asked_at: Duration, wanted: usize, metric: Metric) -> Option<Vec<Vec<f32>>> {
        let from = asked_at.saturating_sub(INTRODUCTION_LOOKBACK);
        let frames: Vec<&Vec<Vec<f32>>> =
            self.frames.iter().filter(|(at, _)| (from..=asked_at).contains(at)).map(|(_, faces)| faces).collect();
        if frames.iter().any(|faces| faces.len() > 1) {
            return None;
        }
        let looks: Vec<&Vec<f32>> = frames.iter().filter_map(|faces| faces.first()).collect();
        let latest = *looks.last()?;
        let last: Vec<Vec<f32>> = looks.iter().rev().take(wanted).map(|look| (*look).clone()).collect();
        (last.len() == wanted && last.iter().all(|look| metric.compare(look, latest).1)).then_some(last)
    }
}

/// What registration needs to sample a new face.
struct Enrolment<'a> {
    config: &'a VisionConfig,
    seen: &'a StrangersSeen,
    source: &'a Arc<dyn FaceSource>,
    recognizer: &'a Recognizer,
    shutdown: &'a tokio_util::sync::CancellationToken,
    bus: &'a botronka_bus::Bus,
    limits: CallLimits,
}

impl Enrolment<'_> {
    /// The mean embedding of the newcomer: as seen before `introduced_at` when they still match
    /// nobody, else sampled from the one face in view that matches nobody.
    async fn sample(&self, db: &PeopleDb, introduced_at: Option<Duration>) -> Result<(Vec<f32>, u32), String> {
        let wanted = self.config.enroll_samples as usize;
        let metric = self.source.metric();
        let remembered = introduced_at
            .and_then(|at| self.seen.the_one_before(at, wanted, metric))
            .filter(|looks| looks.iter().all(|look| db.closest(self.source.model(), metric, look).0.is_none()));
        if let Some(looks) = remembered {
            tracing::info!(samples = looks.len(), "enrolling the newcomer as seen when they asked");
            return Ok((mean_unit(&looks), wanted as u32));
        }
        let interval = self.config.enroll_interval_s.duration();
        let mut samples: Vec<Vec<f32>> = Vec::new();
        for attempt in 0..self.config.enroll_max_attempts {
            if attempt > 0 {
                tokio::select! {
                    () = self.shutdown.cancelled() => return Err("I am shutting down".into()),
                    () = tokio::time::sleep(interval) => {}
                }
            }
            let faces = blocking(self.source, self.limits, self.bus, |source| source.faces()).await?;
            match self.recognizer.strangers(&faces, db).as_slice() {
                [] => {}
                [one] => samples.push(one.embedding.clone()),
                several => {
                    return Err(format!("I see {} new faces; only the new person should be in view", several.len()));
                }
            }
            if samples.len() == wanted {
                return Ok((mean_unit(&samples), wanted as u32));
            }
        }
        match samples.len() {
            0 => Err("I do not see a face I do not know yet".into()),
            got => Err(format!("I saw the new face only {got} of {wanted} times; please hold still")),
        }
    }
}

/// Does one job, saves, answers, and records the answer on the bus. The change is made to the file
/// as it is now, under its write lock: `botronka people` may have changed it since it was read.
async fn serve(ctx: &ActorContext, db: &mut PeopleDb, job: PeopleJob, enrolment: Option<Enrolment<'_>>) {
    let path = db.path().to_owned();
    let locked = tokio::task::spawn_blocking(move || PeopleDb::lock(&path)).await;
    let lock = match locked.map_err(|error| error.to_string()).and_then(|lock| lock.map_err(|error| error.to_string()))
    {
        Ok(lock) => Some(lock),
        Err(error) => {
            tracing::error!(%error, "no write lock on the people database: changing it regardless");
            None
        }
    };
    match PeopleDb::load(db.path()) {
        Ok(fresh) => *db = fresh,
        Err(error) => tracing::error!(%error, "the people database did not load; changing the one in memory"),
    }
    let outcome = match change(db, job.change, enrolment).await {
        Ok((updated, outcome)) => match updated.save() {
            Ok(()) => {
                *db = updated;
                outcome
            }
            Err(error) => {
                tracing::error!(%error, "the people database was not changed");
                PeopleOutcome::Refused { reason: "I could not save the face database".into() }
            }
        },
        Err(reason) => PeopleOutcome::Refused { reason },
    };
    drop(lock);
    tracing::info!(request_id = job.request_id, ?outcome, "people job done");
    ctx.bus.publish(
        Source::Vision,
        Event::PeopleAnswered(PeopleAnswer { request_id: job.request_id, outcome: outcome.clone() }),
    );
    // The asker may have given up (its timeout is spoken); the change stands either way.
    let _ = job.answer.send(outcome);
}

/// The database after `change`, or why not. Nothing is changed on disk or in memory until saved.
async fn change(
    db: &PeopleDb,
    change: PeopleChange,
    enrolment: Option<Enrolment<'_>>,
) -> Result<(PeopleDb, PeopleOutcome), String> {
    let mut updated = db.clone();
    let refused = |error: ChangeRefused| error.to_string();
    let outcome = match change {
        PeopleChange::Register { name, trust, introduced_at_ms } => {
            if db.find(name.as_str()).is_some() {
                return Err(refused(ChangeRefused::AlreadyRegistered(name)));
            }
            let enrolment = enrolment.ok_or_else(|| "I cannot see faces in this build".to_owned())?;
            let (embedding, samples) = enrolment.sample(db, introduced_at_ms.map(Duration::from_millis)).await?;
            let model = enrolment.source.model();
            updated.add(Person::new(name.clone(), trust, model, embedding, samples)).map_err(refused)?;
            PeopleOutcome::Done { name, trust: Some(trust) }
        }
        PeopleChange::SetTrust { name, trust } => {
            updated.set_trust(&name, trust, LastOwner::Protect).map_err(refused)?;
            let name = updated.find(name.as_str()).map_or(name, |person| person.name.clone());
            PeopleOutcome::Done { name, trust: Some(trust) }
        }
        PeopleChange::Forget { name } => {
            let person = updated.remove(&name, LastOwner::Protect).map_err(refused)?;
            PeopleOutcome::Done { name: person.name, trust: None }
        }
    };
    Ok((updated, outcome))
}

#[cfg(test)]
mod tests {
    use super::*;

    const METRIC: Metric = Metric::Euclidean { max: 0.6 };
    const S: fn(u64) -> Duration = Duration::from_secs;

    fn face(x: f32) -> Vec<f32> {
        vec![x, 0.0, 0.0]
    }

    #[test]
    fn the_newcomer_is_the_one_stranger_seen_in_the_lookback_before_they_asked() {
        let mut seen = StrangersSeen::default();
        for second in 0..6 {
            seen.saw(S(second), if second < 4 { vec![face(1.0 + second as f32 * 0.01)] } else { Vec::new() });
        }
        let looks = seen.the_one_before(S(5), 3, METRIC).expect("three looks at her");
        assert_eq!(looks, [face(1.03), face(1.02), face(1.01)], "the latest three");
        assert_eq!(seen.the_one_before(S(5), 5, METRIC), None, "only four looks");
        assert_eq!(seen.the_one_before(S(30), 3, METRIC), None, "she asked more than the lookback before");
    }

    #[test]
    fn two_strangers_at_once_or_in_turn_are_no_newcomer() {
        let mut together = StrangersSeen::default();
        together.saw(S(1), vec![face(1.0)]);
        together.saw(S(2), vec![face(1.0), face(5.0)]);
        together.saw(S(3), vec![face(1.0)]);
        together.saw(S(4), vec![face(1.0)]);
        assert_eq!(together.the_one_before(S(4), 3, METRIC), None, "someone else stood beside her");
        let mut in_turn = StrangersSeen::default();
        for (second, x) in [(1, 1.0), (2, 1.0), (3, 5.0)] {
            in_turn.saw(S(second), vec![face(x)]);
        }
        assert_eq!(in_turn.the_one_before(S(3), 3, METRIC), None, "two people one after the other");
    }

    #[test]
    fn strangers_are_forgotten_after_a_while() {
        let mut seen = StrangersSeen::default();
        seen.saw(S(0), vec![face(1.0)]);
        seen.saw(STRANGERS_KEPT + S(1), Vec::new());
        assert_eq!(seen.frames.len(), 1, "the old frame is gone from memory");
    }
}
