//! The vision child under paused time with a scripted face source: the stability gate, the presence
//! hold, and every people job against a real database file.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use botronka_bus::config::Seconds;
use botronka_bus::people::{PeopleChange, PeopleDesk, PeopleOutcome, PersonName};
use botronka_bus::{ActorContext, Event, Identity, Trust};
use botronka_perception::camera::CameraError;
use botronka_perception::people::Metric;
use botronka_perception::people::{PeopleDb, Person};
use botronka_perception::sim_faces::{SIM_MODEL, sim_embedding};
use botronka_perception::vision::{self, FaceSource, SeenFace, SightError, VisionConfig, VisionDevices};
use botronka_testkit::{Probe, test_bus};
use tokio_util::sync::CancellationToken;

/// A camera whose view the test sets: faces named by the person they belong to.
#[derive(Default)]
struct Scripted {
    view: Mutex<Vec<&'static str>>,
    /// While set, a frame with "hung" in view never returns (until cleared).
    hung: (Mutex<bool>, std::sync::Condvar),
    /// How many snapshots the camera was asked for.
    snapshots_taken: std::sync::atomic::AtomicUsize,
}

impl Scripted {
    fn show(&self, people: &[&'static str]) {
        *self.view.lock().unwrap() = people.to_vec();
    }

    /// Lets a hung frame answer.
    fn release(&self) {
        *self.hung.0.lock().unwrap() = false;
        self.hung.1.notify_all();
    }
}

impl FaceSource for Scripted {
    fn model(&self) -> &str {
        SIM_MODEL
    }

    fn metric(&self) -> Metric {
        Metric::Euclidean { max: 0.6 }
    }

    fn faces(&self) -> Result<Vec<SeenFace>, SightError> {
        if self.view.lock().unwrap().contains(&"hung") {
            let (hung, released) = &self.hung;
            drop(released.wait_while(hung.lock().unwrap(), |hung| *hung).unwrap());
        }
        let view = self.view.lock().unwrap();
        if view.contains(&"broken") {
            let reason = "unplugged".into();
            return Err(CameraError::Stopped { program: "the scripted camera".into(), reason }.into());
        }
        Ok(view
            .iter()
            .zip(0..)
            .map(|(name, at)| SeenFace { bbox: [0, 0, 200 - 50 * at, 200 - 50 * at], embedding: sim_embedding(name) })
            .collect())
    }

    fn snapshot(&self) -> Result<Option<image::RgbImage>, SightError> {
        self.snapshots_taken.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(Some(image::RgbImage::from_pixel(64, 48, image::Rgb([200, 100, 50]))))
    }
}

fn config() -> VisionConfig {
    let defaults = include_str!("../../../../config/default.toml");
    let table: toml::Table = toml::from_str(defaults).unwrap();
    table["perception"]["vision"].clone().try_into().unwrap()
}

fn name(text: &str) -> PersonName {
    PersonName::parse(text).unwrap()
}

fn person(text: &str, trust: Trust) -> Person {
    Person::new(name(text), trust, SIM_MODEL, sim_embedding(text), 3)
}

struct Rig {
    bus: botronka_bus::Bus,
    camera: Arc<Scripted>,
    desk: PeopleDesk,
    db_path: std::path::PathBuf,
    shutdown: CancellationToken,
    _dir: tempfile::TempDir,
}

fn start(people: Vec<Person>) -> Rig {
    start_with(people, config(), None)
}

type SnapshotSender = tokio::sync::broadcast::Sender<Arc<botronka_bus::record::channels::CameraSnapshot>>;

fn start_with(people: Vec<Person>, config: VisionConfig, snapshots: Option<SnapshotSender>) -> Rig {
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("people.json");
    let mut db = PeopleDb::load(&db_path).unwrap();
    for p in people {
        db.add(p).unwrap();
    }
    db.save().unwrap();
    let bus = test_bus();
    let camera = Arc::new(Scripted::default());
    let (desk, jobs) = PeopleDesk::channel();
    let shutdown = CancellationToken::new();
    let devices =
        VisionDevices { faces: Some(camera.clone()), people_db: db_path.clone(), recovers: true, jobs, snapshots };
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    tokio::spawn(async move { vision::run(ctx, &config, devices).await });
    Rig { bus, camera, desk, db_path, shutdown, _dir: dir }
}

/// Snapshots come every `snapshot_every_s`, never more often, as JPEG with the faces vision last
/// reported (name and trust); with the default 0 there are none.
#[tokio::test(start_paused = true)]
async fn camera_snapshots_come_at_their_period_with_the_named_faces_and_not_by_default() {
    let (out, mut taken) = tokio::sync::broadcast::channel(64);
    let off = start_with(vec![], config(), Some(out.clone()));
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert!(taken.try_recv().is_err(), "snapshot_every_s = 0: no snapshot");
    off.shutdown.cancel();

    let (unwatched, _) = tokio::sync::broadcast::channel(4);
    let unread = start_with(vec![], VisionConfig { snapshot_every_s: Seconds::new(1.0), ..config() }, Some(unwatched));
    tokio::time::sleep(Duration::from_secs(3)).await;
    let asked = unread.camera.snapshots_taken.load(std::sync::atomic::Ordering::Relaxed);
    assert_eq!(asked, 0, "nobody takes snapshots: no frame is encoded");
    unread.shutdown.cancel();

    let rig = start_with(
        vec![person("anna", Trust::Friend)],
        VisionConfig { snapshot_every_s: Seconds::new(1.0), ..config() },
        Some(out),
    );
    rig.camera.show(&["anna"]);
    tokio::time::sleep(Duration::from_secs(6)).await;
    rig.shutdown.cancel();
    let mut snapshots = Vec::new();
    while let Ok(snapshot) = taken.try_recv() {
        snapshots.push(snapshot);
    }
    let at: Vec<u64> = snapshots.iter().map(|snapshot| snapshot.mono_us).collect();
    assert!(at.windows(2).all(|pair| pair[1] - pair[0] >= 1_000_000), "{at:?}");
    assert!((6..=7).contains(&at.len()), "one a second: {at:?}");
    let last = snapshots.last().expect("a snapshot");
    let picture = image::load_from_memory(&last.jpeg).expect("a JPEG").to_rgb8();
    assert_eq!((picture.dimensions(), last.width, last.height), ((64, 48), 64, 48));
    let faces: Vec<(Option<&str>, Trust)> = last.faces.iter().map(|face| (face.name.as_deref(), face.trust)).collect();
    assert_eq!(faces, [(Some("Anna"), Trust::Friend)], "named once stable");
}

fn identity(event: &Event) -> Option<&Identity> {
    match event {
        Event::IdentityObserved(identity) => Some(identity),
        _ => None,
    }
}

async fn ask(rig: &Rig, change: PeopleChange) -> PeopleOutcome {
    rig.desk.ask(change, Duration::from_secs(10), |_| {}).await
}

#[tokio::test(start_paused = true)]
async fn a_face_is_named_only_after_three_of_five_frames() {
    let rig = start(vec![person("anna", Trust::Friend)]);
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["anna"]);
    let mut named_at = None;
    for frame in 1..=5 {
        let envelope = probe.expect(Duration::from_secs(1), |event| identity(event).is_some()).await;
        let seen = identity(&envelope.event).unwrap();
        assert!(seen.face_present);
        if seen.stable && named_at.is_none() {
            named_at = Some(frame);
            assert_eq!((seen.name.as_deref(), seen.trust), (Some("Anna"), Trust::Friend));
            assert!(seen.trust_score >= 60 && seen.trust_score <= 90, "{}", seen.trust_score);
        }
    }
    assert_eq!(named_at, Some(3), "named at the third frame");
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn the_presence_hold_keeps_the_face_but_never_the_trust() {
    let rig = start(vec![person("owner", Trust::Owner)]);
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["owner"]);
    probe
        .expect(Duration::from_secs(2), |event| {
            identity(event).is_some_and(|i| i.trust == Trust::Owner && i.owner_in_view)
        })
        .await;
    rig.camera.show(&[]);
    let held = probe.expect(Duration::from_secs(1), |event| identity(event).is_some_and(|i| i.faces.is_empty())).await;
    let held = identity(&held.event).unwrap();
    assert!(held.face_present, "the hold keeps a face present");
    assert_eq!((held.name.as_deref(), held.trust), (None, Trust::Unknown), "but not the owner's trust");
    // A stranger stepping in during the hold is UNKNOWN from the first frame.
    rig.camera.show(&["stranger"]);
    let stranger =
        probe.expect(Duration::from_secs(1), |event| identity(event).is_some_and(|i| !i.faces.is_empty())).await;
    assert_eq!(identity(&stranger.event).unwrap().trust, Trust::Unknown);
    // The hold lasts presence_hold_s (5 s) from the last frame with a face, to one frame (200 ms).
    let last_face = stranger.since_start();
    rig.camera.show(&[]);
    let mut held_until = last_face;
    let nobody = loop {
        let envelope = probe.expect(Duration::from_secs(7), |event| identity(event).is_some()).await;
        if !identity(&envelope.event).unwrap().face_present {
            break envelope;
        }
        held_until = envelope.since_start();
    };
    let (held, gone) = (held_until - last_face, nobody.since_start() - last_face);
    assert!(held <= Duration::from_secs(5), "held for {held:?}");
    assert!(held >= Duration::from_millis(4800), "held for only {held:?}");
    assert!(gone > Duration::from_secs(5) && gone <= Duration::from_millis(5200), "nobody after {gone:?}");
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn registration_samples_the_one_new_face_and_saves_it() {
    let rig = start(vec![person("owner", Trust::Owner)]);
    rig.camera.show(&["owner", "anna"]);
    let outcome =
        ask(&rig, PeopleChange::Register { name: name("anna"), trust: Trust::Guest, introduced_at_ms: None }).await;
    assert_eq!(outcome, PeopleOutcome::Done { name: name("Anna"), trust: Some(Trust::Guest) });
    let db = PeopleDb::load(&rig.db_path).unwrap();
    let anna = db.find("ANNA").expect("saved");
    assert_eq!((anna.trust, anna.samples), (Trust::Guest, 3));
    let distance: f32 = anna
        .embedding(SIM_MODEL)
        .unwrap()
        .iter()
        .zip(sim_embedding("anna"))
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f32>()
        .sqrt();
    assert!(distance < 1e-3, "the mean of three identical samples is the face itself");
    // The new person is now recognised.
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["anna"]);
    probe
        .expect(Duration::from_secs(2), |event| identity(event).is_some_and(|i| i.name.as_deref() == Some("Anna")))
        .await;
    rig.shutdown.cancel();
}

/// The newcomer asked beside the owner, then stepped aside so the owner's "yes" was alone: the face
/// seen when she asked is enrolled, without her coming back.
#[tokio::test(start_paused = true)]
async fn an_approved_newcomer_is_enrolled_as_seen_when_she_asked() {
    let rig = start(vec![person("owner", Trust::Owner)]);
    rig.camera.show(&["owner", "eve"]);
    tokio::time::sleep(Duration::from_secs(4)).await;
    let asked_ms = rig.bus.since_start().as_millis() as u64;
    rig.camera.show(&["owner"]);
    tokio::time::sleep(Duration::from_secs(8)).await;
    let change = PeopleChange::Register { name: name("eve"), trust: Trust::Guest, introduced_at_ms: Some(asked_ms) };
    let outcome = ask(&rig, change).await;
    assert_eq!(outcome, PeopleOutcome::Done { name: name("Eve"), trust: Some(Trust::Guest) });
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["eve"]);
    probe
        .expect(Duration::from_secs(2), |event| identity(event).is_some_and(|i| i.name.as_deref() == Some("Eve")))
        .await;
    // Two strangers beside the owner when she asked: no telling which is Eve, so the face must be
    // in view now, and it is not.
    rig.camera.show(&["owner", "bob", "carol"]);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let asked_ms = rig.bus.since_start().as_millis() as u64;
    rig.camera.show(&["owner"]);
    let change = PeopleChange::Register { name: name("bob"), trust: Trust::Guest, introduced_at_ms: Some(asked_ms) };
    assert_eq!(
        ask(&rig, change).await,
        PeopleOutcome::Refused { reason: "I do not see a face I do not know yet".into() }
    );
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn registration_is_refused_without_exactly_one_new_face_and_never_overwrites() {
    let rig = start(vec![person("owner", Trust::Owner), person("anna", Trust::Guest)]);
    let before = std::fs::read_to_string(&rig.db_path).unwrap();
    rig.camera.show(&["owner"]);
    let none =
        ask(&rig, PeopleChange::Register { name: name("bob"), trust: Trust::Guest, introduced_at_ms: None }).await;
    assert_eq!(none, PeopleOutcome::Refused { reason: "I do not see a face I do not know yet".into() });
    rig.camera.show(&["owner", "bob", "carol"]);
    let two =
        ask(&rig, PeopleChange::Register { name: name("bob"), trust: Trust::Guest, introduced_at_ms: None }).await;
    assert_eq!(
        two,
        PeopleOutcome::Refused { reason: "I see 2 new faces; only the new person should be in view".into() }
    );
    rig.camera.show(&["bob"]);
    let taken =
        ask(&rig, PeopleChange::Register { name: name("ANNA"), trust: Trust::Owner, introduced_at_ms: None }).await;
    assert_eq!(taken, PeopleOutcome::Refused { reason: "Anna is already registered".into() });
    assert_eq!(std::fs::read_to_string(&rig.db_path).unwrap(), before, "nothing was written");
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn trust_changes_and_forgetting_are_saved_and_answered_on_the_bus() {
    let rig = start(vec![person("owner", Trust::Owner), person("anna", Trust::Guest)]);
    let mut probe = Probe::new(&rig.bus);
    let promoted = ask(&rig, PeopleChange::SetTrust { name: name("anna"), trust: Trust::Friend }).await;
    assert_eq!(promoted, PeopleOutcome::Done { name: name("Anna"), trust: Some(Trust::Friend) });
    probe.expect(Duration::from_secs(1), |event| matches!(event, Event::PeopleAnswered(_))).await;
    assert_eq!(PeopleDb::load(&rig.db_path).unwrap().find("anna").map(|p| p.trust), Some(Trust::Friend));
    let last_owner = ask(&rig, PeopleChange::SetTrust { name: name("owner"), trust: Trust::Guest }).await;
    assert!(
        matches!(last_owner, PeopleOutcome::Refused { reason } if reason.starts_with("there must always be an owner"))
    );
    let forgotten = ask(&rig, PeopleChange::Forget { name: name("anna") }).await;
    assert_eq!(forgotten, PeopleOutcome::Done { name: name("Anna"), trust: None });
    assert!(PeopleDb::load(&rig.db_path).unwrap().find("anna").is_none());
    let unknown = ask(&rig, PeopleChange::Forget { name: name("zed") }).await;
    assert_eq!(unknown, PeopleOutcome::Refused { reason: "Zed is not registered".into() });
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_failing_camera_reports_and_shows_nobody_then_recovers() {
    let rig = start(vec![person("anna", Trust::Friend)]);
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["broken"]);
    probe
        .expect(
            Duration::from_secs(1),
            |event| matches!(event, Event::VisionFailed { error } if error == "the camera (the scripted camera) stopped: unplugged"),
        )
        .await;
    rig.camera.show(&["anna"]);
    probe.expect(Duration::from_secs(2), |event| identity(event).is_some_and(|i| i.stable)).await;
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_corrupt_database_is_moved_aside_reported_and_the_robot_starts_empty() {
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("people.json");
    std::fs::write(&db_path, "{broken").unwrap();
    let (_desk, jobs) = PeopleDesk::channel();
    let devices = VisionDevices { faces: None, people_db: db_path.clone(), recovers: true, jobs, snapshots: None };
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    tokio::spawn(async move { vision::run(ctx, &config(), devices).await });
    let reported = probe.expect(Duration::from_secs(1), |event| matches!(event, Event::VisionFailed { .. })).await;
    let Event::VisionFailed { error } = &reported.event else { unreachable!() };
    assert!(error.contains(&db_path.display().to_string()) && error.contains("moved to"), "{error}");
    let kept = std::fs::read_dir(dir.path()).unwrap().flatten().any(|entry| {
        entry.file_name().to_string_lossy().contains("corrupt-")
            && std::fs::read_to_string(entry.path()).unwrap() == "{broken"
    });
    assert!(kept, "the corrupt file is kept aside, not lost");
    shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_database_changed_by_another_writer_is_reloaded() {
    let rig = start(vec![person("owner", Trust::Owner)]);
    let mut probe = Probe::new(&rig.bus);
    rig.camera.show(&["bob"]);
    probe
        .expect(Duration::from_secs(1), |event| {
            identity(event).is_some_and(|i| !i.faces.is_empty() && i.name.is_none())
        })
        .await;
    // The CLI adds Bob while the robot runs, just after the 2 s check: the next is at 4 s.
    tokio::time::sleep_until(rig.bus.started() + Duration::from_millis(2100)).await;
    let mut db = PeopleDb::load(&rig.db_path).unwrap();
    db.add(person("bob", Trust::Friend)).unwrap();
    db.save().unwrap();
    let matched = |i: &Identity| i.faces.first().is_some_and(|face| face.name.as_deref() == Some("Bob"));
    let first = probe.expect(Duration::from_secs(4), |event| identity(event).is_some_and(matched)).await;
    let at = first.since_start();
    assert!(at >= Duration::from_secs(4), "reloaded at {at:?}, before reload_every_s had passed");
    assert!(at <= Duration::from_millis(4500), "reloaded at {at:?}: expected the first recognised frame after 4 s");
    probe
        .expect(Duration::from_secs(3), |event| identity(event).is_some_and(|i| i.name.as_deref() == Some("Bob")))
        .await;
    rig.shutdown.cancel();
}

/// A camera call that never returns: the owner is not "in view" once it is late (the last identity
/// used to stay with its trust for ever), and the child fails once it is hung, so the supervisor
/// restarts it.
#[tokio::test]
async fn a_hung_camera_leaves_nobody_in_view_and_fails_the_child() {
    let mut rig = HangRig::start(VisionConfig {
        frame_timeout_s: Seconds::new(0.3),
        hung_after_s: Seconds::new(1.0),
        detect_fps: 10.0,
        ..config()
    });
    rig.hang().await;
    let outcome = tokio::time::timeout(Duration::from_secs(10), rig.child).await.expect("the child gave up").unwrap();
    // Failed at the hung limit, not when the call was late.
    let error = outcome.expect_err("a hung camera fails the child").to_string();
    assert!(error.contains("did not answer within 1s"), "{error}");
    let state = rig.bus.snapshot();
    assert!(!state.face_present && state.trust == Trust::Unknown, "nobody is in view: {state:?}");
    rig.camera.release();
}

/// A camera call that is late but answers (a busy machine): nobody is in view while it is late,
/// the answer puts the owner back, and the child never fails.
#[tokio::test]
async fn a_late_camera_leaves_nobody_in_view_until_it_answers_and_the_child_goes_on() {
    let mut rig = HangRig::start(VisionConfig {
        frame_timeout_s: Seconds::new(0.3),
        hung_after_s: Seconds::new(10.0),
        detect_fps: 10.0,
        ..config()
    });
    rig.hang().await;
    rig.camera.show(&["owner"]);
    rig.camera.release();
    rig.probe.expect(Duration::from_secs(5), |event| identity(event).is_some_and(|i| i.trust == Trust::Owner)).await;
    assert!(!rig.child.is_finished(), "a late call is not a hang");
    rig.child.abort();
}

/// The vision child with the owner in the database, in front of a camera that can hang.
struct HangRig {
    bus: botronka_bus::Bus,
    probe: Probe,
    camera: Arc<Scripted>,
    child: tokio::task::JoinHandle<Result<(), vision::VisionError>>,
    _desk: PeopleDesk,
    _dir: tempfile::TempDir,
}

impl HangRig {
    fn start(config: VisionConfig) -> HangRig {
        let dir = tempfile::tempdir().unwrap();
        let db_path = dir.path().join("people.json");
        let mut db = PeopleDb::load(&db_path).unwrap();
        db.add(person("owner", Trust::Owner)).unwrap();
        db.save().unwrap();
        let bus = test_bus();
        let probe = Probe::new(&bus);
        let camera = Arc::new(Scripted::default());
        let (desk, jobs) = PeopleDesk::channel();
        let devices =
            VisionDevices { faces: Some(camera.clone()), people_db: db_path, recovers: true, jobs, snapshots: None };
        let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
        let child = tokio::spawn(async move { vision::run(ctx, &config, devices).await });
        HangRig { bus, probe, camera, child, _desk: desk, _dir: dir }
    }

    /// The owner is seen, then the camera hangs: nobody is in view once the call is late.
    async fn hang(&mut self) {
        self.camera.show(&["owner"]);
        self.probe
            .expect(Duration::from_secs(5), |event| identity(event).is_some_and(|i| i.trust == Trust::Owner))
            .await;
        *self.camera.hung.0.lock().unwrap() = true;
        self.camera.show(&["hung"]);
        self.probe.expect(Duration::from_secs(5), |event| identity(event).is_some_and(|i| !i.face_present)).await;
        let state = self.bus.snapshot();
        assert!(!state.face_present && state.trust == Trust::Unknown, "nobody is in view: {state:?}");
    }
}
