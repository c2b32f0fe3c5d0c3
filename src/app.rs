//! Wiring: the supervised children of the registry (`botronka_bus::CHILDREN`; the console and the
//! live view only when enabled), built from the settings and a set of devices.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use botronka_actuation::{MotionDevices, MotionRules, MotionSettings, PlanReceiver, run_motion};
use botronka_audio::echo::EchoReference;
use botronka_audio::{
    Clip, ClipInbox, HearingSettings, LoadTranscriber, Microphone, Playback, SimVoice, TurnEnd, Voice, clip_channel,
    run_audio_io, run_stt, run_tts,
};
use botronka_bus::motion::Grammar;
use botronka_bus::people::{PeopleDesk, PeopleJobs};
use botronka_bus::policy::MotionPolicy;
use botronka_bus::record::channels::{CameraSnapshot, Feeds};
use botronka_bus::{ActorContext, BeepPattern, RuntimeState, Source, StateLimits};
use botronka_cognition::llm::{LlamaServer, Llm};
use botronka_cognition::server::{ServerSettings, ServerSpec, run_llm_server};
use botronka_cognition::{AgentRules, AgentSettings, PeopleRules, run_agent};
use botronka_feedback::{GpioBuzzer, run_buzzer, run_display};
use botronka_hal::sim::{SimPin, SimRangeFinder, SimWorld};
use botronka_hal::{Buzzer, Display, HalError, RangeFinder, SimDisplay};
use botronka_perception::health::{Body, SimBody};
use botronka_perception::vision::{FaceSource, VisionDevices};
use botronka_perception::{health, range, vision};

use crate::settings::Settings;
use crate::supervisor::{ChildError, ChildSpec, SafeStop};

/// Opens a device afresh; called again whenever its child restarts.
pub type Open<T> = Arc<dyn Fn() -> Result<T, HalError> + Send + Sync>;

/// The hardware (or its simulation) the children drive.
#[derive(Clone)]
pub struct Devices {
    pub motion: Open<MotionDevices>,
    pub range_finder: Open<Box<dyn RangeFinder>>,
    pub display: Open<Box<dyn Display>>,
    pub buzzer: Open<Box<dyn Buzzer>>,
    /// The camera and face engine; `None` where this build has none.
    pub faces: Option<Arc<dyn FaceSource>>,
    /// Speech synthesis and the speaker; `None` where this build has none.
    pub voice: Option<Arc<dyn Voice>>,
    /// The microphone and the speech recogniser; `None` where this build has none (the
    /// simulator's text hearing hands transcripts to the agent directly).
    pub microphone: Option<Arc<dyn Microphone>>,
    pub transcriber: Option<LoadTranscriber>,
    /// Power, temperature, disk and memory readings.
    pub body: Arc<dyn Body>,
    /// Sets every motor pin low by the shortest path (escalation, `safe-stop`).
    pub safe_stop: SafeStop,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Devices").finish_non_exhaustive()
    }
}

/// Every motor pin: the four wheel inputs and the four steering inputs.
pub fn motor_pins(settings: &Settings) -> [u8; 8] {
    let (w, s) = (&settings.actuation.wheels, &settings.actuation.steering);
    [w.in1, w.in2, w.in3, w.in4, s.ia1, s.ia2, s.ib1, s.ib2]
}

impl Devices {
    /// The real motor drivers on pins of the simulated world, the simulated range finder, and
    /// `faces`, the simulated camera (see `sim::camera`).
    pub fn simulated(settings: &Settings, world: &Arc<SimWorld>, faces: Arc<dyn FaceSource>) -> Devices {
        let (motion_world, range_world, stop_world) = (Arc::clone(world), Arc::clone(world), Arc::clone(world));
        let buzzer_world = Arc::clone(world);
        let buzzer_pin = settings.feedback.buzzer.pin;
        let frames = settings.sim.display_dir.clone();
        let (wheels, steering) = (settings.actuation.wheels, settings.actuation.steering.clone());
        let pins = motor_pins(settings);
        Devices {
            motion: Arc::new(move || {
                MotionDevices::wired(&wheels, &steering, |number| Ok(SimPin::new(Arc::clone(&motion_world), number)))
            }),
            range_finder: Arc::new(move || {
                Ok(Box::new(SimRangeFinder::new(Arc::clone(&range_world))) as Box<dyn RangeFinder>)
            }),
            display: Arc::new(move || Ok(Box::new(SimDisplay::new(frames.clone())) as Box<dyn Display>)),
            buzzer: Arc::new(move || {
                Ok(Box::new(GpioBuzzer::new(SimPin::new(Arc::clone(&buzzer_world), buzzer_pin))?) as Box<dyn Buzzer>)
            }),
            faces: Some(faces),
            voice: Some(Arc::new(SimVoice::default())),
            microphone: None,
            transcriber: None,
            body: Arc::new(SimBody),
            safe_stop: Arc::new(move || {
                for pin in pins {
                    stop_world.set_pin(pin, false);
                }
            }),
        }
    }
}

#[cfg(feature = "rpi")]
impl Devices {
    /// The robot's real parts: L298N and stepper on rppal pins, HC-SR04, SSD1306 on I2C, GPIO buzzer,
    /// the Pi camera, the sound card (cpal), whisper and Piper.
    /// With `actuation.motion.dry_run` the motors are only logged.
    pub fn robot(settings: &Settings) -> Devices {
        use botronka_audio::sound_card::CpalMicrophone;
        use botronka_audio::voice::SpeakingVoice;
        use botronka_feedback::Ssd1306Panel;
        use botronka_perception::hc_sr04::HcSr04;

        let gpio_error = |error: rppal::gpio::Error| HalError::Device { device: "GPIO", reason: error.to_string() };
        let output = move |number: u8| -> Result<rppal::gpio::OutputPin, HalError> {
            Ok(rppal::gpio::Gpio::new().map_err(gpio_error)?.get(number).map_err(gpio_error)?.into_output_low())
        };
        let (wheels, steering) = (settings.actuation.wheels, settings.actuation.steering.clone());
        let dry_run = settings.actuation.motion.dry_run;
        let range = settings.perception.range.clone();
        let display = settings.feedback.display.clone();
        let buzzer_pin = settings.feedback.buzzer.pin;
        let pins = motor_pins(settings);
        Devices {
            motion: Arc::new(move || {
                if dry_run {
                    return Ok(MotionDevices { wheels: Box::new(DryRun), steering: Box::new(DryRun) });
                }
                MotionDevices::wired(&wheels, &steering, output)
            }),
            range_finder: Arc::new(move || {
                let sensor = HcSr04::open(&range)
                    .map_err(|error| HalError::Device { device: "HC-SR04", reason: error.to_string() })?;
                Ok(Box::new(sensor) as Box<dyn RangeFinder>)
            }),
            display: Arc::new(move || {
                Ok(Box::new(Ssd1306Panel::open(display.i2c_bus, display.address)?) as Box<dyn Display>)
            }),
            buzzer: Arc::new(move || Ok(Box::new(GpioBuzzer::new(output(buzzer_pin)?)?) as Box<dyn Buzzer>)),
            faces: robot_faces(settings),
            voice: Some(Arc::new(SpeakingVoice::from_config(
                &settings.audio.tts,
                &settings.paths,
                botronka_audio::voice::player(&settings.audio.tts),
            ))),
            microphone: Some(Arc::new(CpalMicrophone { device: settings.audio.capture.device.clone() })),
            body: Arc::new(botronka_perception::health::PiBody { data_dir: settings.paths.data_dir.clone() }),
            transcriber: Some(botronka_audio::resident_whisper(&settings.audio, &settings.paths.models_dir)),
            safe_stop: Arc::new(move || {
                if let Err(error) = lower_motor_pins(&pins) {
                    tracing::error!(%error, "safe stop could not lower the motor pins");
                }
            }),
        }
    }
}

/// The Pi camera and the face engine; without their models nobody is ever in view (motion stays
/// locked) and the reason is logged.
#[cfg(feature = "rpi")]
fn robot_faces(settings: &Settings) -> Option<Arc<dyn FaceSource>> {
    use botronka_perception::camera::{CameraFaces, PipeCamera};
    use botronka_perception::face::FaceEngine;

    let vision = &settings.perception.vision;
    match FaceEngine::from_config(vision, &settings.paths) {
        Ok(engine) => {
            let camera = PipeCamera::rpicam(vision.width, vision.height, vision.detect_fps);
            Some(Arc::new(CameraFaces::new(Box::new(camera), Arc::new(engine))))
        }
        Err(error) => {
            tracing::error!(%error, "no face engine: nobody will be recognised");
            None
        }
    }
}

/// Motors that only log what they are told (`actuation.motion.dry_run`, for bench testing).
#[cfg(feature = "rpi")]
struct DryRun;

#[cfg(feature = "rpi")]
impl botronka_hal::Wheels for DryRun {
    fn drive(&mut self, command: botronka_hal::WheelCommand) -> Result<(), HalError> {
        tracing::info!(?command, "dry run: wheels");
        Ok(())
    }
}

#[cfg(feature = "rpi")]
impl botronka_hal::Steering for DryRun {
    fn step_towards(&mut self, side: botronka_hal::SteerSide) -> Result<bool, HalError> {
        tracing::debug!(?side, "dry run: steering");
        Ok(false)
    }

    fn release(&mut self) -> Result<(), HalError> {
        Ok(())
    }
}

/// Sets the motor pins low on the real GPIO and leaves them so when the process exits.
#[cfg(feature = "rpi")]
pub fn lower_motor_pins(pins: &[u8]) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let gpio = rppal::gpio::Gpio::new().context("cannot open the GPIO")?;
    // Every pin is tried: one that cannot be claimed must not leave the others driving.
    let mut failed = Vec::new();
    for &number in pins {
        match gpio.get(number) {
            Ok(pin) => pin.into_output_low().set_reset_on_drop(false),
            Err(error) => failed.push(format!("GPIO {number}: {error}")),
        }
    }
    anyhow::ensure!(failed.is_empty(), "could not lower {}", failed.join("; "));
    Ok(())
}

/// Without the `rpi` feature there are no real pins to lower.
#[cfg(not(feature = "rpi"))]
pub fn lower_motor_pins(_pins: &[u8]) -> anyhow::Result<()> {
    anyhow::bail!("this build has no GPIO access (built without the `rpi` feature); use --sim for the simulator")
}

/// The channels an MCAP recording (`--record FILE.mcap`) and the live view add for viewers, derived from the events.
pub fn recording_views() -> Vec<Box<dyn botronka_bus::record::channels::View>> {
    vec![Box::new(botronka_bus::record::channels::RangeView), Box::new(botronka_feedback::DisplayView)]
}

/// Who may move the robot and how a motion request is read: the one place both are built, for the
/// agent and for the simulator's operator alike.
pub fn agent_rules(settings: &Settings) -> AgentRules {
    AgentRules {
        policy: MotionPolicy::from(&settings.cognition.agent),
        grammar: Grammar::from(&settings.actuation.motion).with_names(&settings.audio.wake.names),
    }
}

/// The agent's settings: its rules, the LLM client when enabled, the turn deadline, the fillers.
pub fn agent_settings(settings: &Settings) -> AgentSettings {
    let (agent, llm) = (&settings.cognition.agent, &settings.cognition.llm);
    let client = llm.enabled.then(|| LlamaServer::new(llm.client_settings())).transpose().unwrap_or_else(|failure| {
        tracing::error!(%failure, "no LLM client; answering with the fast path only");
        None
    });
    AgentSettings {
        rules: agent_rules(settings),
        llm: client.map(|client| Arc::new(client) as Arc<dyn Llm>),
        turn_deadline: agent.turn_deadline_s.duration(),
        fillers: if agent.filler_speech { agent.fillers.clone() } else { Vec::new() },
        people: PeopleRules {
            owner_approval_window: agent.owner_approval_window_s.duration(),
            approval_timeout: agent.approval_timeout_s.duration(),
            answer_timeout: agent.registration_timeout_s.duration(),
            countdown: BeepPattern::Countdown {
                steps: agent.countdown_steps,
                interval_s: agent.countdown_interval_s.as_secs_f64(),
            },
        },
    }
}

/// The `llm` child's settings: what to spawn (when `llm.server.spawn`), and the client it checks with.
pub fn llm_server_settings(settings: &Settings) -> ServerSettings {
    let (llm, server) = (&settings.cognition.llm, &settings.cognition.llm.server);
    let spawn = server.spawn.then(|| ServerSpec {
        binary: PathBuf::from(&server.binary),
        model: settings.paths.models_dir.join(&server.model),
        chat_template: (!server.chat_template.is_empty())
            .then(|| settings.paths.models_dir.join(&server.chat_template)),
        port: llm.port(),
        threads: botronka_bus::config::threads_or_automatic(server.threads),
        context: server.context,
    });
    ServerSettings {
        spawn,
        client: llm.client_settings(),
        startup_timeout: server.startup_timeout_s.duration(),
        health_every: server.health_every_s.duration(),
    }
}

/// The channels that never ride the bus: authorised motion (the agent and the simulator's
/// operator send, the motion child receives), people jobs (the agent asks, the vision child
/// answers) and speech clips (`audio_io` records, `stt` transcribes). Their ends outlive child restarts.
#[derive(Clone, Debug)]
pub struct Channels {
    pub plans: tokio::sync::mpsc::Sender<botronka_bus::policy::AuthorizedMotion>,
    pub plan_receiver: PlanReceiver,
    pub people: PeopleDesk,
    pub people_jobs: PeopleJobs,
    /// Speech from `audio_io` to `stt`.
    pub clips: tokio::sync::mpsc::Sender<Clip>,
    pub clip_inbox: ClipInbox,
    /// What the speaker plays (TTS), for the echo gate (`audio_io`).
    pub played: EchoReference,
    /// The transcriber `stt` loaded, for `audio_io`'s looks at the end of an utterance.
    pub transcriber: Arc<tokio::sync::watch::Sender<Option<Arc<dyn botronka_audio::Transcriber>>>>,
    /// The camera's snapshots (vision takes them when `snapshot_every_s` asks), for viewers.
    pub camera: tokio::sync::broadcast::Sender<Arc<CameraSnapshot>>,
}

impl Channels {
    pub fn new() -> Channels {
        let (plans, plan_receiver) = botronka_actuation::plan_channel();
        let (people, people_jobs) = PeopleDesk::channel();
        let (clips, clip_inbox) = clip_channel();
        Channels {
            plans,
            plan_receiver,
            people,
            people_jobs,
            clips,
            clip_inbox,
            played: EchoReference::default(),
            transcriber: botronka_audio::transcriber_slot(),
            camera: tokio::sync::broadcast::channel(SNAPSHOTS_KEPT).0,
        }
    }

    /// What viewers (a recording, the live view) get besides the bus: the views of the events,
    /// the log's lines, and the camera's snapshots.
    pub fn viewer_feeds(&self) -> Feeds {
        Feeds { views: recording_views(), logs: Some(crate::logging::lines()), camera: Some(self.camera.subscribe()) }
    }
}

impl Default for Channels {
    fn default() -> Channels {
        Channels::new()
    }
}

/// How many camera snapshots wait for a slow viewer before the oldest are lost.
const SNAPSHOTS_KEPT: usize = 32;

/// The motion shell's settings from the configuration.
pub fn motion_settings(settings: &Settings) -> MotionSettings {
    let motion = &settings.actuation.motion;
    MotionSettings {
        rules: MotionRules {
            move_duration: motion.move_duration_s.duration(),
            turn_duration: motion.turn_duration_s.duration(),
            max_drive: motion.max_drive_s.duration(),
            max_backward: motion.max_backward_s.duration(),
            max_follow_cm: f64::from(settings.perception.range.max_distance_cm),
            command_ttl: motion.command_ttl_s.duration(),
            stop_distance_cm: motion.stop_distance_cm,
            cm_per_s: motion.cm_per_s,
            sensor_period: settings.perception.range.sensor_period_s.duration(),
            stale_after: motion.stale_after_s.duration(),
            follow_tolerance_cm: motion.follow_tolerance_cm,
            follow_pulse: motion.follow_pulse_s.duration(),
            follow_replan: motion.follow_replan_s.duration(),
            follow_max: motion.follow_max_s.duration(),
        },
        loop_period: motion.loop_s.duration(),
        deadman: motion.deadman_s.duration(),
        step_delay: settings.actuation.steering.step_delay_s.duration(),
        release_after: settings.actuation.steering.release_after_s.duration(),
    }
}

/// The initial runtime state for these settings.
pub fn initial_state(settings: &Settings) -> RuntimeState {
    let thinking_timeout = settings.cognition.agent.turn_deadline_s.duration();
    RuntimeState::new(StateLimits { thinking_timeout })
}

/// The children in the registry's start order ([`botronka_bus::CHILDREN`]), the console and the
/// live Foxglove view only when enabled.
pub fn children(settings: &Arc<Settings>, devices: &Devices, channels: &Channels) -> Vec<ChildSpec> {
    let motion = motion_settings(settings);
    let (plan_sender, plans) = (channels.plans.clone(), Arc::clone(&channels.plan_receiver));
    let desk = channels.people.clone();
    let voice = devices.voice.clone();
    let (microphone, clips) = (devices.microphone.clone(), channels.clips.clone());
    let (played, played_back) = (channels.played.clone(), channels.played.clone());
    let hearing = HearingSettings {
        audio: settings.audio.clone(),
        load: devices.transcriber.clone(),
        inbox: Arc::clone(&channels.clip_inbox),
        loaded: Arc::clone(&channels.transcriber),
    };
    let turn_end = TurnEnd {
        transcriber: channels.transcriber.subscribe(),
        complete: Arc::new(botronka_cognition::turn_end::judge_with(agent_rules(settings).grammar)),
    };
    let eyes = VisionDevices {
        faces: devices.faces.clone(),
        people_db: settings.paths.people_db.clone(),
        recovers: true,
        jobs: Arc::clone(&channels.people_jobs),
        snapshots: Some(channels.camera.clone()),
    };
    let agent = agent_settings(settings);
    let llm_server = llm_server_settings(settings);
    let body = Arc::clone(&devices.body);
    let mut children = vec![
        child(settings, Source::Health, move |ctx, s| {
            let body = Arc::clone(&body);
            async move { health::run(ctx, &s.perception.health, body).await }
        }),
        device_child(settings, Source::Range, &devices.range_finder, |ctx, s, sensor| async move {
            range::run(ctx, &s.perception.range, sensor).await
        })
        .beats_within(settings.supervisor.hung_after()),
        device_child(settings, Source::Buzzer, &devices.buzzer, |ctx, s, buzzer| async move {
            run_buzzer(ctx, &s.feedback.buzzer, buzzer).await
        }),
        device_child(settings, Source::Display, &devices.display, |ctx, s, panel| async move {
            run_display(ctx, &s.feedback.display, panel).await
        }),
        child(settings, Source::Vision, move |ctx, s| {
            let eyes = eyes.clone();
            async move { vision::run(ctx, &s.perception.vision, eyes).await }
        }),
        child(settings, Source::AudioIo, move |ctx, s| {
            let (microphone, clips, played, turn_end) =
                (microphone.clone(), clips.clone(), played.clone(), turn_end.clone());
            async move { run_audio_io(ctx, &s.audio, microphone, clips, played, Some(turn_end)).await }
        }),
        child(settings, Source::Stt, move |ctx, _| run_stt(ctx, hearing.clone())),
        child(settings, Source::Llm, move |ctx, _| run_llm_server(ctx, llm_server.clone())),
        child(settings, Source::Agent, move |ctx, _| run_agent(ctx, agent.clone(), plan_sender.clone(), desk.clone())),
        child(settings, Source::Tts, move |ctx, s| {
            let voice = voice.clone();
            let playback = Playback { reference: played_back.clone(), barge_in: s.audio.duplex.barge_in };
            async move { run_tts(ctx, &s.audio.tts, voice, playback).await }
        }),
        device_child(settings, Source::Motion, &devices.motion, move |ctx, _, motors| {
            let plans = Arc::clone(&plans);
            async move { run_motion(ctx, &motion, motors, plans).await }
        })
        .beats_within(settings.supervisor.hung_after()),
    ];
    if settings.console.enabled {
        let parts = console_parts(settings, channels, children.iter().map(|child| child.id).collect());
        children.push(child(settings, Source::Console, move |ctx, s| {
            let parts = parts();
            async move { botronka_console::run(ctx, &s.console, parts).await }
        }));
    }
    if settings.interop.foxglove.enabled {
        let channels = channels.clone();
        children.push(child(settings, Source::Foxglove, move |ctx, s| {
            let feeds = channels.viewer_feeds();
            async move { botronka_foxglove::run(ctx, &s.interop.foxglove, feeds).await }
        }));
    }
    children
}

/// What each run of the console child is given: the robot's own capabilities (the people desk,
/// the bus), the database read only, the panel's renderer, the log and the camera's snapshots.
fn console_parts(
    settings: &Settings,
    channels: &Channels,
    children: Vec<Source>,
) -> impl Fn() -> botronka_console::ConsoleParts + Send + Sync + 'static {
    let token_file = botronka_console::token_path(&settings.paths.data_dir);
    let (people, camera) = (channels.people.clone(), channels.camera.clone());
    let people_db = settings.paths.people_db.clone();
    let snapshot_every_s = settings.perception.vision.snapshot_every_s;
    let people_timeout = settings.cognition.agent.registration_timeout_s.duration();
    // A typed turn is answered within the turn's deadline; its motion within actuation's answer time.
    let talk_timeout = settings.cognition.agent.turn_deadline_s.duration()
        + botronka_cognition::MOTION_ANSWER_TIMEOUT
        + Duration::from_secs(1);
    move || {
        let people_db = people_db.clone();
        botronka_console::ConsoleParts {
            token_file: token_file.clone(),
            people: people.clone(),
            list_people: Arc::new(move || {
                let db = botronka_perception::people::PeopleDb::load(&people_db).map_err(|error| error.to_string())?;
                Ok(db
                    .people()
                    .iter()
                    .map(|person| botronka_console::Person {
                        name: person.name.to_string(),
                        trust: person.trust,
                        photos: person.samples as usize,
                    })
                    .collect())
            }),
            screen_png: Arc::new(|screen| {
                botronka_feedback::render(screen).to_png(3).map_err(|error| error.to_string())
            }),
            children: children.clone(),
            logs: Some(crate::logging::lines()),
            camera: Some(camera.clone()),
            snapshot_every_s,
            people_timeout,
            talk_timeout,
        }
    }
}

/// A child that needs only the settings.
fn child<F, Fut, E>(settings: &Arc<Settings>, id: Source, run: F) -> ChildSpec
where
    F: Fn(ActorContext, Arc<Settings>) -> Fut + Send + Sync + 'static,
    Fut: Future<Output = Result<(), E>> + Send + 'static,
    E: Into<ChildError> + 'static,
{
    let settings = Arc::clone(settings);
    ChildSpec::new(id, move |ctx: ActorContext| run(ctx, Arc::clone(&settings)))
}

/// A child that opens its device afresh for every run (a failed open is a failed run).
fn device_child<D, F, Fut, E>(settings: &Arc<Settings>, id: Source, open: &Open<D>, run: F) -> ChildSpec
where
    D: Send + 'static,
    F: Fn(ActorContext, Arc<Settings>, D) -> Fut + Send + Sync + 'static,
    Fut: Future<Output = Result<(), E>> + Send + 'static,
    E: Into<ChildError> + 'static,
{
    let (settings, open) = (Arc::clone(settings), Arc::clone(open));
    ChildSpec::new(id, move |ctx: ActorContext| {
        let run = open().map(|device| run(ctx, Arc::clone(&settings), device));
        async move {
            match run {
                Ok(run) => run.await.map_err(Into::into),
                Err(error) => Err(ChildError::from(error)),
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_bus::{CHILDREN, Child};
    use botronka_hal::sim::SimConfig;

    fn children_of(settings: &Arc<Settings>) -> Vec<ChildSpec> {
        let world = Arc::new(SimWorld::new(
            tokio::time::Instant::now(),
            SimConfig::default(),
            settings.actuation.wheels,
            Vec::new(),
        ));
        let faces = Arc::new(botronka_perception::sim_faces::WorldFaces::new(Arc::clone(&world)));
        children(settings, &Devices::simulated(settings, &world, faces), &Channels::new())
    }

    fn default_settings() -> Settings {
        crate::settings::load(None, &crate::settings::Environ::default()).expect("defaults load").settings
    }

    fn ids(settings: Settings) -> Vec<Source> {
        children_of(&Arc::new(settings)).iter().map(|child| child.id).collect()
    }

    #[test]
    fn the_robot_answers_to_the_names_it_is_configured_with() {
        let mut settings = default_settings();
        settings.audio.wake.names = vec!["Rex".into()];
        let grammar = agent_rules(&settings).grammar;
        let plan = botronka_bus::motion::parse_motion("Rex, move forward for two seconds.", &grammar);
        assert_eq!(plan.map(|plan| plan.action), Some(botronka_bus::motion::MotionAction::Forward));
        let noon = botronka_cognition::ClockTime { hour: 12, minute: 0 };
        let greeting = botronka_cognition::answer("Hello, Rex.", &grammar, noon).map(|answer| answer.rule);
        assert_eq!(greeting, Some(botronka_cognition::Rule::Greeting));
        let intent = botronka_cognition::admin::parse_admin("Rex, forget me", &grammar);
        assert_eq!(intent, Some(botronka_cognition::admin::AdminIntent::ForgetMe));
        assert!(botronka_cognition::turn_end::is_complete("Rex, move forward for two seconds.", &grammar));
        // The default name is no address of a robot renamed.
        assert_eq!(botronka_bus::motion::parse_motion("Botronka, move forward.", &grammar), None);
    }

    #[test]
    fn every_child_of_the_registry_is_wired_in_its_start_order() {
        let mut settings = default_settings();
        settings.interop.foxglove.enabled = true;
        let registry: Vec<Source> = CHILDREN.iter().map(|child| child.source).collect();
        assert_eq!(ids(settings), registry);
    }

    #[test]
    fn the_console_and_the_live_view_are_children_only_when_enabled() {
        let mut settings = default_settings();
        let always: Vec<Source> = Child::always_started().collect();
        assert_eq!(
            ids(settings.clone()),
            [always.clone(), vec![Source::Console]].concat(),
            "the console is on by default"
        );
        settings.console.enabled = false;
        assert_eq!(ids(settings.clone()), always);
        settings.interop.foxglove.enabled = true;
        assert_eq!(ids(settings), [always, vec![Source::Foxglove]].concat());
    }
}
