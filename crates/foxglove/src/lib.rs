//! The live Foxglove view: the robot's channels, as a recording has them ([`Channels`]: one per
//! event kind, the range as numbers, the OLED frame, the log), served over Foxglove's WebSocket
//! protocol while `botronka run` or `botronka sim` runs, so Foxglove or Lichtblick can open
//! `ws://HOST:PORT` and watch.
//!
//! The server is the `foxglove` crate's (subprotocols `foxglove.sdk.v1` and `foxglove.sdk.v1.1`),
//! in a context of its own, so a restarted child starts clean. It is a supervised, non-critical
//! child, off unless `[interop.foxglove] enabled`:
//!
//! ```text
//!  start ──bind fails──▶ error: the supervisor restarts it (backoff), degraded NoLiveView
//!    │ bound: every channel advertised up front (a client can subscribe before the first message)
//!    ▼
//!  serving ◀──────────────────────────────────────────────┐
//!    ├─ bus envelope ─▶ the messages of the channels some client subscribed to (a view nobody
//!    │                  watches does not render) ─▶ each client's queue ─┘
//!    ├─ bus resync (this child fell behind) ─▶ nothing: what was missed is gone from a live view
//!    ├─ log line ─▶ /botronka/log ─┘
//!    ├─ camera snapshot ─▶ /botronka/camera and its faces ─┘
//!    └─ shutdown ─▶ the server stops, its clients are closed
//! ```
//!
//! A slow client never holds back the bus: the child takes envelopes from its own subscription
//! (falling behind is a resync, never back-pressure), and each client has a bounded queue whose
//! oldest messages are dropped when it fills (`client_backlog`).

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Arc;

use botronka_bus::config::{Checker, Validate};
use botronka_bus::record::channels::{ChannelKey, Channels, Feeds, Message};
use botronka_bus::{ActorContext, Delivery};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast::error::RecvError;

/// `[interop.foxglove]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveConfig {
    /// Serve the live view.
    pub enabled: bool,
    /// The address to listen on.
    pub bind: String,
    /// The port (0: any free one, logged).
    pub port: u16,
    /// Messages queued for each client before its oldest are dropped.
    pub client_backlog: usize,
}

impl Validate for FoxgloveConfig {
    fn validate(&self, check: &mut Checker) {
        check.require("bind", self.bind.parse::<IpAddr>().is_ok(), || {
            format!("{:?} is not an IP address: expected one such as 127.0.0.1", self.bind)
        });
        check.range("client_backlog", self.client_backlog, 16..=65_536);
    }
}

/// Why the live view stopped.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    /// The WebSocket server did not start (typically the address or port cannot be bound).
    #[error("cannot serve the live Foxglove view on {bind}:{port}: {source}")]
    Serve {
        /// The listen address from `[interop.foxglove] bind`.
        bind: String,
        /// The configured port (0 asks for any free one).
        port: u16,
        /// What the `foxglove` server reported.
        source: foxglove::FoxgloveError,
    },
    /// A channel could not be created in the view's context (before the server starts).
    #[error("cannot open the live Foxglove channel {topic}: {source}")]
    Channel {
        /// The Foxglove topic of the channel, e.g. `/botronka/log`.
        topic: String,
        /// What the `foxglove` channel builder reported.
        source: foxglove::FoxgloveError,
    },
}

/// Serves the live view until shutdown: the bus and the `feeds` (views, log lines, camera
/// snapshots), as a recording has them.
pub async fn run(ctx: ActorContext, config: &FoxgloveConfig, feeds: Feeds) -> Result<(), LiveViewError> {
    // Subscribed before the server exists: nothing published while it binds is missed.
    let mut bus = ctx.bus.subscribe("foxglove");
    let Feeds { views, mut logs, mut camera } = feeds;
    let mut live = LiveChannels::open(Channels::new(views))?;
    let server = Server::start(config, &live.context).await?;
    tracing::info!(
        url = %format!("ws://{}:{}", config.bind, server.port()),
        "live Foxglove view: open this address in Foxglove or Lichtblick"
    );
    if !config.bind.parse::<IpAddr>().is_ok_and(|address| address.is_loopback()) {
        tracing::warn!(bind = %config.bind, "the live Foxglove view has no login: anyone on this network can watch");
    }
    loop {
        tokio::select! {
            () = ctx.shutdown.cancelled() => return Ok(()),
            delivery = bus.recv() => match delivery {
                Some(Delivery::Event(envelope)) => live.publish(&envelope),
                Some(Delivery::Resync { missed, .. }) => {
                    tracing::debug!(missed, "the live view fell behind the bus; those messages are not shown");
                }
                None => return Ok(()),
            },
            line = next(&mut logs) => match line {
                Ok(line) => live.log_line(&line),
                Err(RecvError::Lagged(_)) => {}
                Err(RecvError::Closed) => logs = None,
            },
            snapshot = next(&mut camera) => match snapshot {
                Ok(snapshot) => live.show(&snapshot),
                Err(RecvError::Lagged(_)) => {}
                Err(RecvError::Closed) => camera = None,
            },
        }
    }
}

/// The next item of `feed`; never, without one.
async fn next<T: Clone>(feed: &mut Option<tokio::sync::broadcast::Receiver<T>>) -> Result<T, RecvError> {
    match feed {
        Some(feed) => feed.recv().await,
        None => std::future::pending().await,
    }
}

/// The server, stopped (its clients closed) when dropped: when the child ends or is aborted.
struct Server(Option<WebSocketServerHandle>);

impl Server {
    async fn start(config: &FoxgloveConfig, context: &Arc<Context>) -> Result<Server, LiveViewError> {
        let handle = WebSocketServer::new()
            .name(concat!("botronka ", env!("CARGO_PKG_VERSION")))
            .context(context)
            .bind(config.bind.clone(), config.port)
            .message_backlog_size(config.client_backlog)
            .start()
            .await
            .map_err(|source| LiveViewError::Serve { bind: config.bind.clone(), port: config.port, source })?;
        Ok(Server(Some(handle)))
    }

    fn port(&self) -> u16 {
        self.0.as_ref().map_or(0, WebSocketServerHandle::port)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(handle) = self.0.take() {
            // Dropping the shutdown handle aborts the clients' tasks at once.
            drop(handle.stop());
        }
    }
}

/// Every channel of [`Channels`], opened in a context of its own.
struct LiveChannels {
    context: Arc<Context>,
    channels: Channels,
    opened: HashMap<ChannelKey, Arc<RawChannel>>,
}

impl LiveChannels {
    fn open(channels: Channels) -> Result<LiveChannels, LiveViewError> {
        let context = Context::new();
        let mut opened = HashMap::new();
        for key in channels.keys() {
            let spec = channels.spec(key);
            let schema =
                Schema::new(spec.schema_name, "jsonschema", serde_json::to_vec(&spec.schema).unwrap_or_default());
            let channel = context
                .channel_builder(spec.topic.clone())
                .message_encoding("json")
                .schema(schema)
                .build_raw()
                .map_err(|source| LiveViewError::Channel { topic: spec.topic, source })?;
            opened.insert(key, channel);
        }
        Ok(LiveChannels { context, channels, opened })
    }

    /// Some client subscribed to the channel `key`.
    fn watched(&self, key: ChannelKey) -> bool {
        self.opened.get(&key).is_some_and(|channel| channel.has_sinks())
    }

    /// Sends what `envelope` shows to the clients subscribed to its channels.
    fn publish(&mut self, envelope: &botronka_bus::Envelope) {
        let opened = &self.opened;
        let watched = |key| opened.get(&key).is_some_and(|channel| channel.has_sinks());
        for message in self.channels.messages(envelope, watched) {
            self.log(&message);
        }
    }

    /// Sends a snapshot, when a client watches the camera (a JPEG in base64 is not made for nobody).
    fn show(&self, snapshot: &botronka_bus::record::channels::CameraSnapshot) {
        if self.watched(ChannelKey::Camera) || self.watched(ChannelKey::CameraFaces) {
            self.channels.snapshot_messages(snapshot).iter().for_each(|message| self.log(message));
        }
    }

    /// Sends a log line, when a client watches the log.
    fn log_line(&self, line: &botronka_bus::record::channels::LogLine) {
        if self.watched(ChannelKey::Log) {
            self.log(&Channels::log_message(line));
        }
    }

    fn log(&self, message: &Message) {
        if let Some(channel) = self.opened.get(&message.key) {
            channel.log_with_meta(&message.data, PartialMetadata::with_log_time(message.time_ns));
        }
    }
}
