//! `botronka sim`: the same children with the simulated HAL, driven by a scenario.
//!
//! The world is a pure function of tokio time, so the same run works in real time (`botronka sim`)
//! and under paused time (the scenario tests). The report is measured from the recorded bus.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use botronka_audio::playback::WavSpeaker;
use botronka_audio::voice::SpeakingVoice;
use botronka_audio::{SimMicrophone, resident_whisper};
use botronka_bus::motion::parse_motion;
use botronka_bus::people::PersonName;
use botronka_bus::policy::{AuthorizedMotion, Requester, authorize};
use botronka_bus::{Bus, Envelope, Event, RefusalKind, Source, Speech, SpeechKind, Trust};
use botronka_hal::sim::{Scenario, SimAudio, SimCamera, SimWorld, WorldChange};
use botronka_perception::camera::CameraFaces;
use botronka_perception::face::FaceEngine;
use botronka_perception::people::{PeopleDb, Person, mean_unit};
use botronka_perception::sim_faces::{PhotoCamera, SIM_MODEL, WorldFaces, person_photo, sim_embedding};
use botronka_perception::vision::FaceSource;
use tokio::sync::mpsc::Sender;
use tokio::time::{MissedTickBehavior, sleep_until};
use tokio_util::sync::CancellationToken;

use crate::app::{Channels, initial_state, start_robot};
use crate::devices::Devices;
use crate::settings::Settings;
use crate::supervisor::Exit;

/// The scenario `botronka sim` runs without `--scenario`: a tour of what the robot does.
pub const BUILTIN_SCENARIO: &str = include_str!("builtin.scenario");

/// Runs `scenario` to its end (or until `interrupt` is cancelled) and reports on it.
pub async fn run(
    settings: Arc<Settings>,
    scenario: &Scenario,
    record: Option<&Path>,
    interrupt: CancellationToken,
) -> anyhow::Result<SimReport> {
    run_refitted(settings, scenario, record, interrupt, |_| {}).await
}

/// [`run`], with `refit` changing the simulated robot's devices before it starts: the bench runs
/// the original's speech recogniser and voice in the same world.
pub async fn run_refitted(
    settings: Arc<Settings>,
    scenario: &Scenario,
    record: Option<&Path>,
    interrupt: CancellationToken,
    refit: impl FnOnce(&mut Devices),
) -> anyhow::Result<SimReport> {
    let engine = match settings.sim.camera {
        SimCamera::Photos => Some(Arc::new(FaceEngine::from_config(&settings.perception.vision, &settings.paths)?)),
        SimCamera::Names => None,
    };
    let people = tempfile::tempdir().context("cannot create a folder for the simulated people database")?;
    let settings = Arc::new(with_known_people(&settings, scenario, people.path(), engine.as_deref())?);
    let bus = Bus::new(settings.bus.capacity, initial_state(&settings));
    let tap = bus.tap();
    let channels = Channels::new();
    let world = Arc::new(SimWorld::new(
        bus.started(),
        settings.sim.clone(),
        settings.actuation.wheels,
        scenario.timeline.clone(),
    ));
    let faces: Arc<dyn FaceSource> = match engine {
        Some(engine) => {
            let vision = &settings.perception.vision;
            let camera = PhotoCamera::new(Arc::clone(&world), settings.sim.fixtures(), (vision.width, vision.height));
            Arc::new(CameraFaces::new(Box::new(camera), engine))
        }
        None => Arc::new(WorldFaces::new(Arc::clone(&world))),
    };
    let mut devices = Devices::simulated(&settings, &world, faces);
    let ears =
        (settings.sim.audio == SimAudio::Speech).then(|| with_speech(&settings, &bus, &mut devices)).transpose()?;
    refit(&mut devices);
    // A simulator run by systemd is watched like the robot (READY, the watchdog).
    let robot = start_robot(&settings, &bus, &devices, &channels, record, &[])?;
    let faults = robot.faults().clone();
    tracing::info!(scenario = %scenario.origin, seconds = scenario.duration.as_secs_f64(), "simulation started");

    let timeline = async {
        for step in &scenario.timeline {
            sleep_until(bus.started() + step.at).await;
            tracing::info!(target: "world", "world at {:.3} s: {}", step.at.as_secs_f64(), step.change);
            match &step.change {
                WorldChange::Crash { child } => faults.crash(*child),
                WorldChange::Hang { child } => faults.hang(*child),
                WorldChange::Command { text, trust } => {
                    operator_command(&bus, &settings, &channels.plans, text, *trust).await
                }
                WorldChange::RobotSays { text } => {
                    bus.publish(Source::Simulator, Event::Say(Speech { text: text.clone(), kind: SpeechKind::Reply }));
                }
                WorldChange::Says { text } => match &ears {
                    Some(microphone) => say_aloud(microphone, text),
                    None => hear(&bus, text),
                },
                _ => {}
            }
        }
        sleep_until(bus.started() + scenario.duration).await;
    };
    let stop = async {
        tokio::select! {
            () = timeline => "scenario finished",
            never = log_world(&world) => match never {},
            () = interrupt.cancelled() => {
                tracing::warn!("interrupted");
                "interrupted"
            }
        }
        .to_owned()
    };
    let exit = robot.run_until(stop).await?;
    let recording: Vec<Envelope> = tap.try_iter().map(|envelope| envelope.as_ref().clone()).collect();
    let mut report = SimReport::measure(scenario, &recording, exit, bus.since_start(), world);
    if let Some(microphone) = &ears {
        report.speech_ends = microphone.speech_ends().into_iter().map(|end| end - bus.started()).collect();
    }
    Ok(report)
}

/// The settings with `paths.people_db` in `folder`, holding the scenario's known people: a
/// simulation never reads or writes the robot's own database. With the photo camera (`engine`)
/// each is enrolled from their second photo (`<name>_2`, else `<name>_1`), as the CLI would.
fn with_known_people(
    settings: &Settings,
    scenario: &Scenario,
    folder: &Path,
    engine: Option<&FaceEngine>,
) -> anyhow::Result<Settings> {
    let mut settings = settings.clone();
    settings.paths.people_db = folder.join("people.json");
    let mut db = PeopleDb::load(&settings.paths.people_db)?;
    let fixtures = settings.sim.fixtures();
    for (name, trust) in &scenario.known {
        let person_name = PersonName::parse(name).with_context(|| format!("{}: known person", scenario.origin))?;
        let person = match engine {
            None => Person::new(person_name, *trust, SIM_MODEL, sim_embedding(name), 1),
            Some(engine) => {
                let photo = person_photo(&fixtures, name, 2)
                    .or_else(|| person_photo(&fixtures, name, 1))
                    .with_context(|| format!("no photo of {name:?} in {}", fixtures.display()))?;
                let image = image::open(&photo).with_context(|| format!("cannot read {}", photo.display()))?;
                let (_, embedding) = engine
                    .faces(&image.to_rgb8())?
                    .into_iter()
                    .next()
                    .with_context(|| format!("no face in {}", photo.display()))?;
                Person::new(person_name, *trust, engine.embedder().name(), mean_unit(&[embedding]), 1)
            }
        };
        db.add(person).with_context(|| format!("{}: known person {name:?}", scenario.origin))?;
    }
    db.save()?;
    Ok(settings)
}

/// `sim.audio = "speech"`: the simulated microphone and whisper hear the people, the robot's real
/// voice speaks into WAV files (kept after the run, so they can be listened to).
fn with_speech(settings: &Settings, bus: &Bus, devices: &mut Devices) -> anyhow::Result<SimMicrophone> {
    let speaker_dir = match &settings.sim.speaker_dir {
        Some(folder) => folder.clone(),
        None => tempfile::Builder::new().prefix("botronka-sim-speaker-").tempdir()?.keep(),
    };
    tracing::info!(folder = %speaker_dir.display(), "the simulated speaker writes the robot's replies here");
    let microphone = SimMicrophone::in_room(settings.sim.room.clone());
    microphone.hears_the_robot(bus);
    devices.microphone = Some(Arc::new(microphone.clone()));
    devices.transcriber = Some(resident_whisper(&settings.audio, &settings.paths.models_dir));
    let mut paths = settings.paths.clone();
    paths.data_dir = std::env::temp_dir().join("botronka-sim");
    let speaker = WavSpeaker::new(speaker_dir).in_room(microphone.clone());
    devices.voice = Some(Arc::new(SpeakingVoice::from_config(&settings.audio.tts, &paths, Box::new(speaker))));
    Ok(microphone)
}

/// A person speaks: their words, in espeak-ng's voice, reach the simulated microphone (heard only
/// if the robot's mic is open while they play).
fn say_aloud(microphone: &SimMicrophone, text: &str) {
    let (microphone, text) = (microphone.clone(), text.to_owned());
    tokio::spawn(async move {
        if let Err(error) = microphone.say(&text).await {
            tracing::error!(%error, "a simulated person could not speak");
        }
    });
}

/// `sim.audio = "text"`: what a person says reaches the agent as a transcript when the mic is
/// open; said while the mic is closed, it is not heard.
fn hear(bus: &Bus, text: &str) {
    if bus.snapshot().can_open_mic(bus.since_start()) {
        let turn = bus.next_turn();
        bus.publish_in(Source::Simulator, Some(turn), Event::UtteranceTranscribed { text: text.to_owned(), stt_ms: 0 });
    } else {
        tracing::info!(target: "world", text, "not heard: the microphone is closed");
    }
}

/// A console operator's command: parsed by the motion grammar, decided by the policy gate for the
/// operator's trust, and handed to actuation like any authorised plan.
async fn operator_command(bus: &Bus, settings: &Settings, plans: &Sender<AuthorizedMotion>, text: &str, trust: Trust) {
    let rules = crate::app::agent_rules(settings);
    let Some(plan) = parse_motion(text, &rules.grammar) else {
        tracing::info!(text, "operator: not a motion command");
        return;
    };
    let requester = Requester::alone(None, trust);
    match authorize(plan, Trust::Unknown, &requester, rules.policy, None) {
        Ok(authorized) => {
            if plans.send(authorized).await.is_err() {
                tracing::warn!("operator: the motion child is not listening");
            }
        }
        Err(refusal) => {
            tracing::info!(text, %refusal, "operator: refused");
            let refused =
                Event::MotionRefused { action: plan.action, kind: RefusalKind::Policy, reason: refusal.reason };
            bus.publish(Source::Console, refused);
        }
    }
}

/// A line per simulated second describing the world, for the live log.
async fn log_world(world: &SimWorld) -> std::convert::Infallible {
    let mut every_second = tokio::time::interval(Duration::from_secs(1));
    every_second.set_missed_tick_behavior(MissedTickBehavior::Skip);
    loop {
        every_second.tick().await;
        let now = world.now();
        let pose = world.pose_at(now);
        let distance = world.true_distance_at(now).map_or_else(|| "clear".to_owned(), |cm| format!("{cm:.1} cm"));
        tracing::info!(
            target: "world",
            "world at {:.3} s: robot at ({:.1}, {:.1}) cm heading {:.0}°{}, obstacle {distance}, people in view {:?}",
            now.as_secs_f64(),
            pose.x_cm,
            pose.y_cm,
            pose.heading_deg,
            if world.moving_at(now) { " moving" } else { "" },
            world.people_at(now),
        );
    }
}

/// What a simulation run did, measured from the bus.
#[derive(Debug)]
pub struct SimReport {
    /// The scenario's origin: its file as given to `--scenario`, or `built-in`.
    pub origin: String,
    /// The world as it ended, for checks against the ground truth.
    pub world: Arc<SimWorld>,
    /// Bus time when the run ended: the scenario's duration, or less when interrupted.
    pub simulated: Duration,
    /// How the supervisor ended: `Shutdown`, or `Escalated` when a critical child kept failing.
    pub exit: Exit,
    /// Every `expect` line of the scenario, in file order, checked against the recorded bus.
    pub expectations: Vec<ExpectationResult>,
    /// One summary line per aspect (envelopes, starts, failures, degraded modes, range, wheels, display,
    /// buzzer), measured from the recording.
    pub facts: Vec<String>,
    /// With `sim.audio = "speech"`: when each utterance a person said ended (since the bus
    /// started), in the order they were said; empty otherwise.
    pub speech_ends: Vec<Duration>,
}

/// One `expect` line of a scenario and whether the recorded bus bore it out.
#[derive(Debug)]
pub struct ExpectationResult {
    /// 1-based line of the expectation in the scenario file.
    pub line: usize,
    /// The line as written, for the report.
    pub text: String,
    /// `Ok` when it held; `Err` says what was seen instead.
    pub outcome: Result<(), String>,
}

impl SimReport {
    fn measure(
        scenario: &Scenario,
        recording: &[Envelope],
        exit: Exit,
        simulated: Duration,
        world: Arc<SimWorld>,
    ) -> SimReport {
        let expectations = scenario
            .expectations
            .iter()
            .map(|expectation| ExpectationResult {
                line: expectation.line,
                text: expectation.text.clone(),
                outcome: expectation.verify(recording),
            })
            .collect();
        SimReport {
            origin: scenario.origin.clone(),
            world,
            simulated,
            exit,
            expectations,
            facts: facts(recording),
            speech_ends: Vec::new(),
        }
    }

    /// Every expectation held and no critical child escalated.
    pub fn passed(&self) -> bool {
        self.exit == Exit::Shutdown && self.expectations.iter().all(|e| e.outcome.is_ok())
    }

    /// The summary printed on stdout.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "scenario {} ({:.1} s simulated)", self.origin, self.simulated.as_secs_f64());
        for fact in &self.facts {
            let _ = writeln!(out, "  {fact}");
        }
        if let Exit::Escalated { child } = self.exit {
            let _ = writeln!(out, "  escalated: critical child {child} kept failing; motors stopped");
        }
        let failed = self.expectations.iter().filter(|e| e.outcome.is_err()).count();
        let _ = writeln!(out, "expectations: {} held, {failed} failed", self.expectations.len() - failed);
        for expectation in &self.expectations {
            match &expectation.outcome {
                Ok(()) => {
                    let _ = writeln!(out, "  ok    line {}: {}", expectation.line, expectation.text);
                }
                Err(why) => {
                    let _ = writeln!(out, "  FAIL  line {}: {} ({why})", expectation.line, expectation.text);
                }
            }
        }
        out
    }
}

/// Facts measured from the recording, one line each.
fn facts(recording: &[Envelope]) -> Vec<String> {
    let mut by_type: BTreeMap<&str, usize> = BTreeMap::new();
    let mut started: BTreeMap<Source, usize> = BTreeMap::new();
    let mut failed: BTreeMap<Source, usize> = BTreeMap::new();
    let mut degraded = Vec::new();
    let (mut readings, mut faults, mut closest) = (0usize, 0usize, f32::INFINITY);
    let (mut moving_since, mut moving_for) = (None, Duration::ZERO);
    let mut emotions = Vec::new();
    let mut beeping_for = Duration::ZERO;
    let mut beeping_since = None;
    for envelope in recording {
        *by_type.entry(envelope.event.type_name()).or_default() += 1;
        match &envelope.event {
            Event::ActorStarted { child } => *started.entry(*child).or_default() += 1,
            Event::ActorFailed { child, .. } => *failed.entry(*child).or_default() += 1,
            Event::DegradedEntered { mode } => degraded.push(format!("{mode:?} at {:.1} s", envelope_s(envelope))),
            Event::DistanceMeasured { reading } => {
                readings += 1;
                match reading.cm() {
                    Some(cm) => closest = closest.min(cm),
                    None => faults += 1,
                }
            }
            Event::MotionChanged { moving: true } => moving_since = moving_since.or(Some(envelope.since_start())),
            Event::MotionChanged { moving: false } => {
                if let Some(since) = moving_since.take() {
                    moving_for += envelope.since_start().saturating_sub(since);
                }
            }
            Event::EmotionShown { emotion } => emotions.push(format!("{emotion} at {:.1} s", envelope_s(envelope))),
            Event::BuzzerChanged { active: true } => beeping_since = beeping_since.or(Some(envelope.since_start())),
            Event::BuzzerChanged { active: false } => {
                if let Some(since) = beeping_since.take() {
                    beeping_for += envelope.since_start().saturating_sub(since);
                }
            }
            _ => {}
        }
    }
    let list = |counts: &BTreeMap<Source, usize>| {
        counts.iter().map(|(child, n)| format!("{child} ×{n}")).collect::<Vec<_>>().join(", ")
    };
    let mut facts = vec![format!(
        "bus: {} envelopes ({})",
        recording.len(),
        by_type.iter().map(|(name, n)| format!("{name} {n}")).collect::<Vec<_>>().join(", ")
    )];
    facts.push(format!("children started: {}", list(&started)));
    facts.push(if failed.is_empty() { "failures: none".into() } else { format!("failures: {}", list(&failed)) });
    facts.push(if degraded.is_empty() {
        "degraded: never".into()
    } else {
        format!("degraded: {}", degraded.join(", "))
    });
    facts.push(if closest.is_finite() {
        format!("range: {readings} readings, closest {closest:.1} cm, {faults} faults")
    } else {
        format!("range: {readings} readings, none measured, {faults} faults")
    });
    facts.push(format!("wheels: moved for {:.2} s", moving_for.as_secs_f64()));
    facts.push(format!("display: {}", if emotions.is_empty() { "nothing shown".into() } else { emotions.join(", ") }));
    facts.push(format!("buzzer: sounded for {:.2} s", beeping_for.as_secs_f64()));
    facts
}

fn envelope_s(envelope: &Envelope) -> f64 {
    envelope.since_start().as_secs_f64()
}
