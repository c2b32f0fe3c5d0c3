//! The web console: a browser on the same network sees what the robot sees, feels and decides,
//! manages its people, and can always stop it.
//!
//! A supervised, non-critical child (`console`, degraded mode `NoConsole`), on unless
//! `[console] enabled = false`. It reads the bus and the state `watch` like any actor, and acts
//! only through the capabilities the robot already has: `Stop` on the bus, the people desk for
//! people (perception stays the only writer of the database), and `TextTyped` on the bus, which
//! the agent answers as it answers speech.
//!
//! ```text
//!  start ── token file read (created, mode 0600, when missing) ──▶ bind (fails: restarted, backoff)
//!    ▼
//!  serving ◀───────────────────────────────────────────────────────────────┐
//!    ├─ bus envelope ─▶ the screen, the children, the recent events ─▶ the Live view (only
//!    │                  while a browser watches) and each Events stream ──┘
//!    ├─ bus resync (the console fell behind) ─▶ the Live view is rebuilt from the state ─┘
//!    ├─ log line ─▶ the recent lines and each Logs stream ─┘
//!    ├─ camera snapshot (subscribed only while the Camera page polls) ─▶ the newest one ─┘
//!    └─ shutdown ─▶ the streams end, the server stops
//! ```
//!
//! Pages (all but the login page need a session, see [`auth`]): Live, Camera, People, Talk
//! ([`talk`]: typed words to the agent as a known person or a guest), Turns ([`turns`]: latency
//! waterfalls), Events, Logs. A slow browser never holds back the bus: the Live stream is a `watch` (a browser that
//! falls behind gets the newest view), and the Events and Logs streams are bounded broadcasts
//! whose laggards are told how much they missed.

pub mod auth;
pub mod forms;
mod http;
pub mod live;
mod pages;
pub mod talk;
pub mod turns;

use std::collections::VecDeque;
use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::people::PeopleDesk;
use botronka_bus::record::channels::{CameraSnapshot, LogLine, LogLines};
use botronka_bus::{ActorContext, Bus, Delivery, Screen, Source, Trust};
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;

use crate::auth::{LoginLimiter, Sessions};
use crate::live::{LiveView, Seen};
use crate::turns::Turns;

/// `[console]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsoleConfig {
    /// Serve the console.
    pub enabled: bool,
    /// The address to listen on.
    pub bind: String,
    /// The port (0: any free one, logged).
    pub port: u16,
}

impl Validate for ConsoleConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("bind", self.bind.parse::<IpAddr>().is_ok(), || {
            format!("{:?} is not an IP address: expected one such as 127.0.0.1", self.bind)
        });
    }
}

/// Where the console's login token is kept, in the robot's data folder.
pub fn token_path(data_dir: &std::path::Path) -> PathBuf {
    data_dir.join("console-token")
}

/// A person as the People page lists them.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Person {
    /// The person's name as stored in the people database, also their key there.
    pub name: String,
    /// Their trust level: what they may ask of the robot, and what a Talk turn as them may do.
    pub trust: Trust,
    /// How many face samples were averaged into their enrolment.
    pub photos: usize,
}

/// Reads the people database (read only: changes go through the desk).
pub type PeopleList = Arc<dyn Fn() -> Result<Vec<Person>, String> + Send + Sync>;
/// Draws a screen as the OLED shows it, as a PNG.
pub type ScreenPng = Arc<dyn Fn(&Screen) -> Result<Vec<u8>, String> + Send + Sync>;

/// What the console is given by the app, for one run.
pub struct ConsoleParts {
    /// The file with the login token.
    pub token_file: PathBuf,
    /// Where the People page's changes (enrol, trust, forget) are sent; perception carries them out.
    pub people: PeopleDesk,
    /// Lists the people database for the People and Talk pages.
    pub list_people: PeopleList,
    /// Renders the OLED's latest screen for `/display.png` on the Live page (cached per screen).
    pub screen_png: ScreenPng,
    /// The children the robot runs.
    pub children: Vec<Source>,
    /// The log's lines from now on.
    pub logs: Option<LogLines>,
    /// The camera's snapshots; `None` or `snapshot_every_s = 0`: the camera page says it is off.
    pub camera: Option<broadcast::Sender<Arc<CameraSnapshot>>>,
    /// How often vision takes a camera snapshot (`[perception.vision]`), shown on the Camera page; 0: never.
    pub snapshot_every_s: Seconds,
    /// How long a people change may take.
    pub people_timeout: Duration,
    /// How long the Talk page waits for a typed turn's reply: the turn's deadline and actuation's answer.
    pub talk_timeout: Duration,
}

impl std::fmt::Debug for ConsoleParts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConsoleParts")
            .field("token_file", &self.token_file)
            .field("children", &self.children)
            .field("snapshot_every_s", &self.snapshot_every_s)
            .finish_non_exhaustive()
    }
}

/// Why the console stopped.
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    /// The login token could not be read or created.
    #[error(transparent)]
    Token(#[from] auth::TokenError),
    /// The listening socket could not be opened.
    #[error("cannot serve the console on {bind}:{port}: {source}")]
    Bind {
        /// The configured `[console] bind` address.
        bind: String,
        /// The configured `[console] port`.
        port: u16,
        /// Why binding failed (address in use, not permitted, ...).
        source: std::io::Error,
    },
    /// The HTTP server stopped with an error while serving.
    #[error("the console's server failed: {0}")]
    Serve(std::io::Error),
}

/// Recent events and log lines kept for a page that opens.
const RECENT: usize = 200;
/// Lines waiting for a slow Events or Logs stream before it misses the oldest.
const STREAM_BACKLOG: usize = 256;
/// The camera is subscribed to while the Camera page asked within this long.
const CAMERA_INTEREST: Duration = Duration::from_secs(3);

/// One line of the Events or Logs page, serialised once for every stream.
#[derive(Debug, Serialize)]
pub(crate) struct Line {
    /// When: seconds since the robot started, or the log's UTC time of day.
    pub at: String,
    /// The event kind, or the log level.
    pub kind: String,
    /// The publisher, or the log's target.
    pub origin: String,
    /// The event as JSON, or the log message.
    pub what: String,
    /// All of it as JSON, for the streams.
    #[serde(skip)]
    pub json: String,
}

impl Line {
    fn new(at: String, kind: String, origin: String, what: String) -> Line {
        let mut line = Line { at, kind, origin, what, json: String::new() };
        line.json = serde_json::to_string(&line).unwrap_or_default();
        line
    }
}

/// What the handlers share.
pub(crate) struct Console {
    pub bus: Bus,
    pub token: String,
    pub parts: ConsoleParts,
    pub sessions: Mutex<Sessions>,
    pub logins: Mutex<LoginLimiter>,
    pub live: watch::Sender<Arc<LiveView>>,
    pub seen: Mutex<Seen>,
    pub events: broadcast::Sender<Arc<Line>>,
    pub logs: broadcast::Sender<Arc<Line>>,
    pub recent_events: Mutex<VecDeque<Arc<Line>>>,
    pub recent_logs: Mutex<VecDeque<Arc<Line>>>,
    pub camera: Mutex<CameraState>,
    /// The last screen drawn, by its `ScreenShown` sequence number.
    pub drawn: Mutex<Option<(u64, Arc<Vec<u8>>)>>,
    pub turns: Mutex<Turns>,
}

/// The newest snapshot, and until when someone wants them.
#[derive(Debug, Default)]
pub(crate) struct CameraState {
    pub latest: Option<Arc<CameraSnapshot>>,
    pub wanted_until: Option<Instant>,
}

/// Locks, whatever a panicking holder left.
pub(crate) fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Console {
    fn live_now(&self) -> LiveView {
        LiveView::of(&self.bus.snapshot(), &lock(&self.seen), self.bus.since_start())
    }

    /// Rebuilds the Live view, if a browser watches.
    fn refresh_live(&self) {
        if self.live.receiver_count() > 0 {
            let view = self.live_now();
            self.live.send_if_modified(|shown| {
                let changed = **shown != view;
                if changed {
                    *shown = Arc::new(view);
                }
                changed
            });
        }
    }

    fn keep(recent: &Mutex<VecDeque<Arc<Line>>>, stream: &broadcast::Sender<Arc<Line>>, line: Line) {
        let line = Arc::new(line);
        let mut recent = lock(recent);
        if recent.len() == RECENT {
            recent.pop_front();
        }
        recent.push_back(Arc::clone(&line));
        // No stream open is not an error.
        let _ = stream.send(line);
    }

    fn log_line(&self, line: &LogLine) {
        let of_day = line.time_ns / 1_000_000 % 86_400_000;
        let at = format!(
            "{:02}:{:02}:{:02}.{:03}",
            of_day / 3_600_000,
            of_day / 60_000 % 60,
            of_day / 1000 % 60,
            of_day % 1000
        );
        let level = format!("{:?}", line.level).to_lowercase();
        let line = Line::new(at, level, line.target.clone(), line.message.clone());
        Console::keep(&self.recent_logs, &self.logs, line);
    }

    fn event_line(&self, envelope: &botronka_bus::Envelope) {
        let what = serde_json::to_string(&envelope.event).unwrap_or_default();
        let at = format!("{:.3}", envelope.since_start().as_secs_f64());
        let line = Line::new(at, envelope.event.type_name().to_owned(), envelope.source.name().to_owned(), what);
        Console::keep(&self.recent_events, &self.events, line);
    }
}

/// Serves the console on `[console] bind:port` until shutdown.
pub async fn run(ctx: ActorContext, config: &ConsoleConfig, parts: ConsoleParts) -> Result<(), ConsoleError> {
    let address = (config.bind.parse::<IpAddr>().unwrap_or(IpAddr::from([127, 0, 0, 1])), config.port);
    let listener = tokio::net::TcpListener::bind(address).await.map_err(|source| ConsoleError::Bind {
        bind: config.bind.clone(),
        port: config.port,
        source,
    })?;
    if !address.0.is_loopback() {
        tracing::warn!(bind = %config.bind, "the console is open to the network over plain HTTP; anyone with the token can drive the robot");
    }
    serve(ctx, listener, parts).await
}

/// Serves the console on `listener` until shutdown.
pub async fn serve(
    ctx: ActorContext,
    listener: tokio::net::TcpListener,
    mut parts: ConsoleParts,
) -> Result<(), ConsoleError> {
    let mut bus = ctx.bus.subscribe("console");
    let token = auth::load_or_create_token(&parts.token_file)?;
    if let Ok(bound) = listener.local_addr() {
        tracing::info!(url = %format!("http://{bound}"), "console: open this address in a browser");
    }
    let mut logs = parts.logs.take();
    let seen = Seen::new(&parts.children);
    let live = watch::channel(Arc::new(LiveView::of(&ctx.bus.snapshot(), &seen, ctx.bus.since_start()))).0;
    let console = Arc::new(Console {
        bus: ctx.bus.clone(),
        token,
        seen: Mutex::new(seen),
        live,
        parts,
        sessions: Mutex::default(),
        logins: Mutex::default(),
        events: broadcast::channel(STREAM_BACKLOG).0,
        logs: broadcast::channel(STREAM_BACKLOG).0,
        recent_events: Mutex::default(),
        recent_logs: Mutex::default(),
        camera: Mutex::default(),
        drawn: Mutex::default(),
        turns: Mutex::default(),
    });
    let shutdown = ctx.shutdown.clone();
    let server = axum::serve(listener, http::router(Arc::clone(&console), shutdown.clone()))
        .with_graceful_shutdown(shutdown.clone().cancelled_owned());
    let mut server = std::pin::pin!(server.into_future());
    let mut camera: Option<broadcast::Receiver<Arc<CameraSnapshot>>> = None;
    let mut every_second = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            served = &mut server => return served.map_err(ConsoleError::Serve),
            delivery = bus.recv() => match delivery {
                Some(Delivery::Event(envelope)) => {
                    lock(&console.seen).observe(&envelope);
                    lock(&console.turns).observe(&envelope);
                    console.event_line(&envelope);
                    console.refresh_live();
                }
                Some(Delivery::Resync { .. }) => console.refresh_live(),
                None => return Ok(()),
            },
            line = next_log(&mut logs) => match line {
                Ok(line) => console.log_line(&line),
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => logs = None,
            },
            snapshot = next_snapshot(&mut camera) => match snapshot {
                Ok(snapshot) => lock(&console.camera).latest = Some(snapshot),
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => camera = None,
            },
            _ = every_second.tick() => {
                // Snapshots only while someone looks: vision encodes none for nobody.
                let wanted = lock(&console.camera).wanted_until.is_some_and(|until| Instant::now() < until);
                match (&camera, &console.parts.camera) {
                    (None, Some(feed)) if wanted => camera = Some(feed.subscribe()),
                    (Some(_), _) if !wanted => {
                        camera = None;
                        lock(&console.camera).latest = None;
                    }
                    _ => {}
                }
                console.refresh_live();
            }
        }
    }
}

async fn next_log(logs: &mut Option<LogLines>) -> Result<Arc<LogLine>, broadcast::error::RecvError> {
    match logs {
        Some(logs) => logs.recv().await,
        None => std::future::pending().await,
    }
}

async fn next_snapshot(
    camera: &mut Option<broadcast::Receiver<Arc<CameraSnapshot>>>,
) -> Result<Arc<CameraSnapshot>, broadcast::error::RecvError> {
    match camera {
        Some(camera) => camera.recv().await,
        None => std::future::pending().await,
    }
}
