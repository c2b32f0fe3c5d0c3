//! Wiring: the supervised children of the registry (`botronka_bus::CHILDREN`; the console and the
//! live view only when enabled), built from the settings and a set of [`Devices`], and the robot
//! they make, started and stopped the same way by `botronka run` and `botronka sim`
//! ([`start_robot`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use botronka_actuation::{MotionRules, MotionSettings, PlanReceiver, run_motion};
use botronka_audio::echo::EchoReference;
use botronka_audio::{
    Clip, ClipInbox, HearingSettings, Playback, TurnEnd, clip_channel, run_audio_io, run_stt, run_tts,
};
use botronka_bus::motion::Grammar;
use botronka_bus::people::{PeopleDesk, PeopleJobs};
use botronka_bus::policy::MotionPolicy;
use botronka_bus::record::channels::{CameraSnapshot, Feeds};
use botronka_bus::{ActorContext, BeepPattern, Bus, Event, Recorder, RuntimeState, Source, StateLimits};
use botronka_cognition::llm::{LlamaServer, Llm};
use botronka_cognition::server::{ServerSettings, ServerSpec, run_llm_server};
use botronka_cognition::{AgentRules, AgentSettings, PeopleRules, run_agent};
use botronka_feedback::{run_buzzer, run_display};
use botronka_perception::vision::VisionDevices;
use botronka_perception::{health, range, vision};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::devices::{Devices, Open};
use crate::parts::MissingFile;
use crate::settings::Settings;
use crate::supervisor::{ChildError, ChildSpec, Exit, FaultInjector, Supervisor};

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
    /// Sending end of authorised motion: the agent and the simulator's operator queue plans here.
    pub plans: tokio::sync::mpsc::Sender<botronka_bus::policy::AuthorizedMotion>,
    /// Receiving end of [`Channels::plans`], taken up by each run of the motion child.
    pub plan_receiver: PlanReceiver,
    /// Asking end of the people jobs (the agent and the console): enrol, set trust or forget, then await the answer.
    pub people: PeopleDesk,
    /// The vision child's end of the people jobs: it applies each change to the people DB and answers.
    pub people_jobs: PeopleJobs,
    /// Speech from `audio_io` to `stt`.
    pub clips: tokio::sync::mpsc::Sender<Clip>,
    /// Receiving end of [`Channels::clips`], taken up by each run of `stt`.
    pub clip_inbox: ClipInbox,
    /// What the speaker plays (TTS), for the echo gate (`audio_io`).
    pub played: EchoReference,
    /// The transcriber `stt` loaded, for `audio_io`'s looks at the end of an utterance.
    pub transcriber: Arc<tokio::sync::watch::Sender<Option<Arc<dyn botronka_audio::Transcriber>>>>,
    /// The camera's snapshots (vision takes them when `snapshot_every_s` asks), for viewers.
    pub camera: tokio::sync::broadcast::Sender<Arc<CameraSnapshot>>,
}

impl Channels {
    /// Opens every channel; build it once per robot and clone it into the children, so both ends outlive restarts.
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
    let played = channels.played.clone();
    // Kept across the TTS child's restarts: the echo reference, and whether it has announced itself.
    let playback = Playback { reference: channels.played.clone(), ..Playback::default() };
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
        }),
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
            let playback = Playback { barge_in: s.audio.duplex.barge_in, ..playback.clone() };
            async move { run_tts(ctx, &s.audio.tts, voice, playback).await }
        }),
        device_child(settings, Source::Motion, &devices.motion, move |ctx, _, motors| {
            let plans = Arc::clone(&plans);
            async move { run_motion(ctx, &motion, motors, plans).await }
        }),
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

/// The robot running: the [`children`] under one supervisor on its bus, told to systemd when
/// started by it, recorded when asked.
#[derive(Debug)]
pub struct Robot {
    bus: Bus,
    shutdown: CancellationToken,
    faults: FaultInjector,
    supervised: JoinHandle<Exit>,
    /// Ends the systemd notifier (after the children have stopped, so STOPPING comes last).
    told: CancellationToken,
    systemd: Option<JoinHandle<()>>,
    recorder: Option<Recorder>,
    /// Says which parts are missing once the voice is up ([`crate::parts::announce`]).
    announcing: Option<JoinHandle<()>>,
}

/// Starts the robot made of `devices` on `bus`, recording it to `record` (MCAP) when given and
/// announcing the parts `missing` (the simulator's are checked where it builds them).
pub fn start_robot(
    settings: &Arc<Settings>,
    bus: &Bus,
    devices: &Devices,
    channels: &Channels,
    record: Option<&Path>,
    missing: &[MissingFile],
) -> anyhow::Result<Robot> {
    let recorder = record.map(|path| Recorder::start(path, bus.tap(), channels.viewer_feeds())).transpose()?;
    // Before the children start, so the recording keeps the announcement and it hears the voice start.
    let announcing = crate::parts::announce(bus, missing);
    let shutdown = CancellationToken::new();
    let children = children(settings, devices, channels);
    // Under systemd (Type=notify): READY once the robot is up, the watchdog fed while it is healthy.
    let told = shutdown.child_token();
    let systemd = crate::systemd::attend(bus, &children, settings.supervisor.hung_after(), told.clone());
    let supervisor = children.into_iter().fold(
        Supervisor::new(bus.clone(), settings.supervisor.clone(), shutdown.clone(), Arc::clone(&devices.safe_stop)),
        Supervisor::child,
    );
    let faults = supervisor.fault_injector();
    let supervised = tokio::spawn(supervisor.run());
    Ok(Robot { bus: bus.clone(), shutdown, faults, supervised, told, systemd, recorder, announcing })
}

impl Robot {
    /// Breaks running children on request (the simulator's `crash` and `hang` lines).
    pub fn faults(&self) -> &FaultInjector {
        &self.faults
    }

    /// Runs until the supervisor ends by itself (a critical child kept failing) or `stop` gives
    /// the reason to shut down, which is published; then every child stops, systemd is told, and
    /// the recording is finished.
    pub async fn run_until(self, stop: impl Future<Output = String>) -> anyhow::Result<Exit> {
        let Robot { bus, shutdown, mut supervised, told, systemd, recorder, announcing, faults: _ } = self;
        let exit = tokio::select! {
            exit = &mut supervised => exit?,
            reason = stop => {
                bus.publish(Source::Supervisor, Event::ShutdownStarted { reason });
                shutdown.cancel();
                supervised.await?
            }
        };
        if let Some(announcing) = announcing {
            announcing.abort();
        }
        told.cancel();
        if let Some(systemd) = systemd {
            let _ = systemd.await;
        }
        bus.close_taps();
        if let Some(recorder) = recorder {
            recorder.finish()?;
        }
        Ok(exit)
    }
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
    use botronka_hal::sim::{SimConfig, SimWorld};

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
