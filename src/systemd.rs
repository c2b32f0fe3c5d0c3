//! systemd integration: `READY=1` once the robot has come up, `WATCHDOG=1` only while it is
//! healthy, `STOPPING=1` on the way out (`sd_notify` over `$NOTIFY_SOCKET`, no library needed).
//!
//! ```text
//!  bus ──▶ Vitals (pure) ──▶ ready?    every child started, a fresh range reading, no critical child down
//!                      └──▶ healthy?  motion and range running (not failed, not waiting to restart)
//!                                      and a range reading within `STALE_RANGE`
//!  every WATCHDOG_USEC / 2: healthy → WATCHDOG=1; otherwise nothing, and systemd restarts the unit
//! ```
//!
//! The motors are not part of readiness (a robot that is told nothing never moves); `botronka
//! selftest --motors` checks them by hand.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

use botronka_bus::{Bus, Delivery, Envelope, Event, RangeReading, Source};
use tokio_util::sync::CancellationToken;

/// A range reading older than this means the range finder has stopped.
pub const STALE_RANGE: Duration = Duration::from_secs(2);

/// What the service manager is told, derived from the bus.
#[derive(Clone, Debug, Default)]
pub struct Vitals {
    started: std::collections::BTreeSet<Source>,
    down: std::collections::BTreeSet<Source>,
    last_range: Option<Duration>,
    ready_sent: bool,
}

/// The children the robot cannot run without: a watchdog ping needs both running.
const CRITICAL: [Source; 2] = [Source::Motion, Source::Range];

impl Vitals {
    pub fn observe(&mut self, envelope: &Envelope) {
        match &envelope.event {
            Event::ActorStarted { child } => {
                self.started.insert(*child);
                self.down.remove(child);
            }
            Event::ActorFailed { child, .. } => {
                self.down.insert(*child);
            }
            Event::DistanceMeasured { reading } if !matches!(reading, RangeReading::Fault { .. }) => {
                self.last_range = Some(envelope.since_start());
            }
            _ => {}
        }
    }

    fn range_fresh(&self, now: Duration) -> bool {
        self.last_range.is_some_and(|at| now.saturating_sub(at) <= STALE_RANGE)
    }

    /// The robot is up: every child has started, the range finder measures, nothing critical is down.
    pub fn ready(&self, now: Duration) -> bool {
        Source::CHILDREN.iter().all(|child| self.started.contains(child)) && self.healthy(now)
    }

    /// The critical children run and the range finder measures.
    pub fn healthy(&self, now: Duration) -> bool {
        CRITICAL.iter().all(|child| self.started.contains(child) && !self.down.contains(child)) && self.range_fresh(now)
    }
}

/// `$NOTIFY_SOCKET`, when systemd started us with `Type=notify`.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    address: PathBuf,
}

impl Notifier {
    /// `None` outside systemd (no `NOTIFY_SOCKET`) or when the socket cannot be used (logged).
    pub fn from_env() -> Option<Notifier> {
        let address = std::env::var_os("NOTIFY_SOCKET")?;
        Notifier::connect(PathBuf::from(address))
            .inspect_err(|error| tracing::warn!(%error, "cannot use NOTIFY_SOCKET: systemd will not hear from us"))
            .ok()
    }

    /// A notifier for the socket at `address` (a path; abstract `@` sockets are not supported).
    pub fn connect(address: PathBuf) -> std::io::Result<Notifier> {
        if address.as_os_str().as_encoded_bytes().starts_with(b"@") {
            return Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "abstract NOTIFY_SOCKET"));
        }
        Ok(Notifier { socket: UnixDatagram::unbound()?, address })
    }

    pub fn notify(&self, state: &str) {
        if let Err(error) = self.socket.send_to(state.as_bytes(), &self.address) {
            tracing::warn!(%error, state, "cannot notify systemd");
        }
    }
}

/// The watchdog period systemd asked for (`WATCHDOG_USEC`), when it did.
pub fn watchdog_period() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// Tells systemd how the robot is until `shutdown`: READY once, WATCHDOG while healthy, STOPPING at the end.
pub async fn run(bus: Bus, notifier: Notifier, watchdog: Option<Duration>, shutdown: CancellationToken) {
    let mut events = bus.subscribe("systemd");
    let mut vitals = Vitals::default();
    // Half the period, as sd_watchdog_enabled(3) advises; without a watchdog, check readiness often.
    let mut tick = tokio::time::interval(watchdog.map_or(Duration::from_millis(500), |period| period / 2));
    loop {
        tokio::select! {
            () = shutdown.cancelled() => break,
            delivery = events.recv() => match delivery {
                Some(Delivery::Event(envelope)) => vitals.observe(&envelope),
                Some(Delivery::Resync { .. }) => {}
                None => break,
            },
            _ = tick.tick() => {
                let now = bus.since_start();
                if !vitals.ready_sent && vitals.ready(now) {
                    notifier.notify("READY=1\nSTATUS=every part is up");
                    vitals.ready_sent = true;
                    tracing::info!("ready: told systemd");
                }
                if watchdog.is_some() {
                    if vitals.healthy(now) {
                        notifier.notify("WATCHDOG=1");
                    } else {
                        tracing::warn!("not healthy: the systemd watchdog is not fed");
                    }
                }
            }
        }
    }
    notifier.notify("STOPPING=1");
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    use super::*;
    use botronka_bus::RuntimeState;

    fn publish_all_started(bus: &Bus) {
        for child in Source::CHILDREN {
            bus.publish(Source::Supervisor, Event::ActorStarted { child });
        }
    }

    fn range(bus: &Bus) {
        bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 80.0 } });
    }

    fn recv(socket: &UnixDatagram) -> Vec<String> {
        let mut buffer = [0u8; 256];
        let mut got = Vec::new();
        while let Ok(n) = socket.recv(&mut buffer) {
            got.push(String::from_utf8_lossy(&buffer[..n]).into_owned());
        }
        got
    }

    /// A range finder measuring every 100 ms while `measuring` is set.
    fn range_finder(bus: &Bus) -> Arc<AtomicBool> {
        let measuring = Arc::new(AtomicBool::new(false));
        let (bus, flag) = (bus.clone(), Arc::clone(&measuring));
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_millis(100));
            loop {
                every.tick().await;
                if flag.load(Ordering::Relaxed) {
                    range(&bus);
                }
            }
        });
        measuring
    }

    #[tokio::test(start_paused = true)]
    async fn ready_once_when_everything_is_up_and_the_watchdog_only_while_healthy() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let listener = UnixDatagram::bind(&path).unwrap();
        listener.set_nonblocking(true).unwrap();
        let bus = Bus::new(256, RuntimeState::default());
        let shutdown = CancellationToken::new();
        let notifier = Notifier::connect(path).unwrap();
        let task = tokio::spawn(run(bus.clone(), notifier, Some(Duration::from_secs(10)), shutdown.clone()));
        let measuring = range_finder(&bus);
        let pings = |told: &[String]| told.iter().filter(|m| *m == "WATCHDOG=1").count();
        tokio::time::sleep(Duration::from_secs(6)).await;
        assert!(recv(&listener).is_empty(), "nothing before the robot is up");

        publish_all_started(&bus);
        measuring.store(true, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_secs(6)).await;
        let told = recv(&listener);
        assert_eq!(told.iter().filter(|m| m.starts_with("READY=1")).count(), 1, "{told:?}");
        assert!(pings(&told) >= 1, "{told:?}");

        measuring.store(false, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_secs(6)).await;
        assert_eq!(pings(&recv(&listener)), 0, "the range finder stopped: not fed");

        measuring.store(true, Ordering::Relaxed);
        bus.publish(
            Source::Supervisor,
            Event::ActorFailed { child: Source::Motion, error: "x".into(), panicked: true },
        );
        tokio::time::sleep(Duration::from_secs(6)).await;
        assert_eq!(pings(&recv(&listener)), 0, "motion down: not fed");

        bus.publish(Source::Supervisor, Event::ActorStarted { child: Source::Motion });
        tokio::time::sleep(Duration::from_secs(6)).await;
        let back = recv(&listener);
        assert!(pings(&back) >= 1, "{back:?}");
        assert!(!back.iter().any(|m| m.starts_with("READY")), "READY only once");
        shutdown.cancel();
        task.await.unwrap();
        assert_eq!(recv(&listener).last().map(String::as_str), Some("STOPPING=1"));
    }

    #[test]
    fn a_child_that_never_started_keeps_the_robot_not_ready() {
        let bus = Bus::new(64, RuntimeState::default());
        let tap = bus.tap();
        for child in Source::CHILDREN.into_iter().filter(|&child| child != Source::Tts) {
            bus.publish(Source::Supervisor, Event::ActorStarted { child });
        }
        range(&bus);
        let mut vitals = Vitals::default();
        while let Ok(envelope) = tap.try_recv() {
            vitals.observe(&envelope);
        }
        let now = bus.since_start();
        assert!(vitals.healthy(now));
        assert!(!vitals.ready(now));
    }
}
