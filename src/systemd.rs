//! systemd integration: `READY=1` once the robot has come up, `WATCHDOG=1` only while its
//! critical loops turn, `STOPPING=1` on the way out (`sd_notify` over `$NOTIFY_SOCKET`, no library
//! needed).
//!
//! ```text
//!  bus ──▶ Vitals (pure) ──▶ ready?    every child started, no critical child down
//!                      └──▶ healthy?  motion and range running (not failed, not waiting to restart),
//!                                      the range loop published within `STALE_RANGE`, and every
//!                                      critical heartbeat beat within its deadline (a blocked loop
//!                                      is not running, though its task is)
//!  every WATCHDOG_USEC / 2: healthy → WATCHDOG=1; otherwise nothing, and systemd restarts the unit
//! ```
//!
//! A faulty range finder does not keep the robot down: its loop still publishes (faults), so the
//! robot comes up in its "no motion" mode (every drive refused aloud, ANGRY with RANGE FAULT) and
//! talks and shows its face, instead of being killed and restarted forever. The motors are not part
//! of readiness (a robot that is told nothing never moves); `botronka selftest --motors` checks them
//! by hand.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

use botronka_bus::{Bus, Child, Delivery, Envelope, Event, Heartbeat, Source};
use tokio_util::sync::CancellationToken;

/// No range event (a reading or a fault) for this long means the range loop has stopped.
pub const STALE_RANGE: Duration = Duration::from_secs(2);

/// What the service manager is told, derived from the bus.
#[derive(Clone, Debug)]
pub struct Vitals {
    /// The robot's children (the registry says which are critical).
    children: Vec<Source>,
    started: std::collections::BTreeSet<Source>,
    down: std::collections::BTreeSet<Source>,
    last_range: Option<Duration>,
    ready_sent: bool,
    /// The critical loops' heartbeats, with how long each may be silent.
    hearts: Vec<(Source, Heartbeat, Duration)>,
}

impl Vitals {
    /// The vitals of a robot made of `children` (a watchdog ping needs every critical one running),
    /// whose `hearts` must beat within their deadlines.
    pub fn new(children: Vec<Source>, hearts: Vec<(Source, Heartbeat, Duration)>) -> Vitals {
        Vitals {
            children,
            started: Default::default(),
            down: Default::default(),
            last_range: None,
            ready_sent: false,
            hearts,
        }
    }

    /// The vitals of the robot the supervisor runs `children` for: the critical ones' heartbeats
    /// watched, each silent for at most `hung_after`.
    pub fn of(children: &[crate::supervisor::ChildSpec], hung_after: Duration) -> Vitals {
        let hearts = children
            .iter()
            .filter(|child| child.is_critical())
            .filter_map(|child| child.heartbeat.as_ref().map(|heart| (child.id, heart.clone(), hung_after)))
            .collect();
        Vitals::new(children.iter().map(|child| child.id).collect(), hearts)
    }

    /// Takes in one bus envelope: child starts and failures, and range events (readings or faults), stamped
    /// with the envelope's bus time.
    pub fn observe(&mut self, envelope: &Envelope) {
        match &envelope.event {
            Event::ActorStarted { child } => {
                self.started.insert(*child);
                self.down.remove(child);
            }
            Event::ActorFailed { child, .. } => {
                self.down.insert(*child);
            }
            Event::DistanceMeasured { .. } => self.last_range = Some(envelope.since_start()),
            _ => {}
        }
    }

    fn range_loop_turns(&self, now: Duration) -> bool {
        self.last_range.is_some_and(|at| now.saturating_sub(at) <= STALE_RANGE)
    }

    fn critical_running(&self) -> bool {
        let mut critical = self.children.iter().filter(|&&child| Child::of(child).is_some_and(Child::is_critical));
        critical.all(|child| self.started.contains(child) && !self.down.contains(child))
    }

    /// The robot is up: every child has started and nothing critical is down.
    pub fn ready(&self) -> bool {
        self.children.iter().all(|child| self.started.contains(child)) && self.critical_running()
    }

    /// The loops whose heartbeat is silent past its deadline.
    pub fn hung(&self) -> Vec<Source> {
        self.hearts
            .iter()
            .filter(|(_, heart, deadline)| heart.silent_for() > *deadline)
            .map(|(child, ..)| *child)
            .collect()
    }

    /// The critical children run, their loops beat, and the range loop turns (measuring, or
    /// reporting its fault).
    pub fn healthy(&self, now: Duration) -> bool {
        self.critical_running() && self.range_loop_turns(now) && self.hung().is_empty()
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
        let socket = UnixDatagram::unbound()?;
        // A full queue must never block the runtime: the message is dropped and logged instead.
        socket.set_nonblocking(true)?;
        Ok(Notifier { socket, address })
    }

    /// Sends `state`, newline-separated `KEY=value` assignments such as `READY=1` or `WATCHDOG=1`, in one
    /// datagram; a failure (a full queue included) is logged and dropped, never waited on.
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

/// When systemd started us (`NOTIFY_SOCKET`): tells it how the robot made of `children` is, until
/// `shutdown`, watching the critical children's heartbeats. `botronka run` and `botronka sim` both
/// call it before their supervisor starts.
pub fn attend(
    bus: &Bus,
    children: &[crate::supervisor::ChildSpec],
    hung_after: Duration,
    shutdown: CancellationToken,
) -> Option<tokio::task::JoinHandle<()>> {
    let notifier = Notifier::from_env()?;
    let vitals = Vitals::of(children, hung_after);
    Some(tokio::spawn(run(bus.clone(), notifier, watchdog_period(), vitals, shutdown)))
}

/// Tells systemd how the robot is until `shutdown`: READY once, WATCHDOG while healthy, STOPPING at
/// the end. It subscribes when called, so nothing published after the call is missed.
pub fn run(
    bus: Bus,
    notifier: Notifier,
    watchdog: Option<Duration>,
    vitals: Vitals,
    shutdown: CancellationToken,
) -> impl std::future::Future<Output = ()> {
    let events = bus.subscribe("systemd");
    tell(bus, events, notifier, watchdog, vitals, shutdown)
}

async fn tell(
    bus: Bus,
    mut events: botronka_bus::Subscriber,
    notifier: Notifier,
    watchdog: Option<Duration>,
    mut vitals: Vitals,
    shutdown: CancellationToken,
) {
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
                if !vitals.ready_sent && vitals.ready() {
                    notifier.notify("READY=1\nSTATUS=every part is up");
                    vitals.ready_sent = true;
                    tracing::info!("ready: told systemd");
                }
                if watchdog.is_some() {
                    if vitals.healthy(now) {
                        notifier.notify("WATCHDOG=1");
                    } else {
                        tracing::warn!(hung = ?vitals.hung(), "not healthy: the systemd watchdog is not fed");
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
    use botronka_bus::{RangeReading, RuntimeState};

    /// The robot's children that always start.
    fn robot(hearts: Vec<(Source, Heartbeat, Duration)>) -> Vitals {
        Vitals::new(Child::always_started().collect(), hearts)
    }

    fn publish_all_started(bus: &Bus) {
        for child in Child::always_started() {
            bus.publish(Source::Supervisor, Event::ActorStarted { child });
        }
    }

    fn range(bus: &Bus) {
        bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 80.0 } });
    }

    fn fault(bus: &Bus) {
        let reading = RangeReading::Fault { reason: "no echo: check the sensor's wiring and power".into() };
        bus.publish(Source::Range, Event::DistanceMeasured { reading });
    }

    fn recv(socket: &UnixDatagram) -> Vec<String> {
        let mut buffer = [0u8; 256];
        let mut got = Vec::new();
        while let Ok(n) = socket.recv(&mut buffer) {
            got.push(String::from_utf8_lossy(&buffer[..n]).into_owned());
        }
        got
    }

    /// A range loop publishing `reading` every 100 ms while `measuring` is set.
    fn range_finder(bus: &Bus, reading: fn(&Bus)) -> Arc<AtomicBool> {
        let measuring = Arc::new(AtomicBool::new(false));
        let (bus, flag) = (bus.clone(), Arc::clone(&measuring));
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_millis(100));
            loop {
                every.tick().await;
                if flag.load(Ordering::Relaxed) {
                    reading(&bus);
                }
            }
        });
        measuring
    }

    /// A bus and `run` telling a listening socket, with a watchdog of `watchdog`.
    fn notifying(
        watchdog: Duration,
        vitals: Vitals,
    ) -> (tempfile::TempDir, UnixDatagram, Bus, CancellationToken, tokio::task::JoinHandle<()>) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let listener = UnixDatagram::bind(&path).unwrap();
        listener.set_nonblocking(true).unwrap();
        let bus = Bus::new(256, RuntimeState::default());
        let shutdown = CancellationToken::new();
        let notifier = Notifier::connect(path).unwrap();
        let task = tokio::spawn(run(bus.clone(), notifier, Some(watchdog), vitals, shutdown.clone()));
        (dir, listener, bus, shutdown, task)
    }

    /// An unplugged HC-SR04 reports faults: the robot still comes up (no motion) and is fed.
    #[tokio::test(start_paused = true)]
    async fn a_faulty_range_finder_is_ready_and_fed_without_a_restart_loop() {
        let (_dir, listener, bus, shutdown, task) = notifying(Duration::from_secs(2), robot(Vec::new()));
        let faulting = range_finder(&bus, fault);
        publish_all_started(&bus);
        faulting.store(true, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_secs(10)).await;
        let told = recv(&listener);
        assert_eq!(told.iter().filter(|m| m.starts_with("READY=1")).count(), 1, "{told:?}");
        assert!(told.iter().filter(|m| *m == "WATCHDOG=1").count() >= 9, "fed every second: {told:?}");
        shutdown.cancel();
        task.await.unwrap();
    }

    #[tokio::test(start_paused = true)]
    async fn ready_once_when_everything_is_up_and_the_watchdog_only_while_healthy() {
        let (_dir, listener, bus, shutdown, task) = notifying(Duration::from_secs(10), robot(Vec::new()));
        let measuring = range_finder(&bus, range);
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
        assert_eq!(pings(&recv(&listener)), 0, "the range loop stopped: not fed");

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

    /// A motion loop blocked in a call keeps its task, so it still counts as started: its
    /// heartbeat is what tells, and systemd is not fed while it is silent.
    #[tokio::test(start_paused = true)]
    async fn a_critical_loop_that_stops_beating_starves_the_watchdog() {
        let heart = Heartbeat::new();
        let vitals = robot(vec![(Source::Motion, heart.clone(), Duration::from_secs(1))]);
        let (_dir, listener, bus, shutdown, task) = notifying(Duration::from_secs(2), vitals);
        let measuring = range_finder(&bus, range);
        measuring.store(true, Ordering::Relaxed);
        publish_all_started(&bus);
        let beating = Arc::new(AtomicBool::new(true));
        let flag = Arc::clone(&beating);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_millis(50)).await;
                if flag.load(Ordering::Relaxed) {
                    heart.beat();
                }
            }
        });
        let pings = |told: &[String]| told.iter().filter(|m| *m == "WATCHDOG=1").count();
        tokio::time::sleep(Duration::from_secs(5)).await;
        assert!(pings(&recv(&listener)) >= 4, "beating: fed every second");
        beating.store(false, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_millis(1500)).await;
        recv(&listener);
        tokio::time::sleep(Duration::from_secs(5)).await;
        assert_eq!(pings(&recv(&listener)), 0, "silent past its deadline: not fed");
        beating.store(true, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_secs(3)).await;
        assert!(pings(&recv(&listener)) >= 2, "beating again: fed again");
        shutdown.cancel();
        task.await.unwrap();
    }

    #[test]
    fn a_child_that_never_started_keeps_the_robot_not_ready() {
        let bus = Bus::new(64, RuntimeState::default());
        let tap = bus.tap();
        for child in Child::always_started().filter(|&child| child != Source::Tts) {
            bus.publish(Source::Supervisor, Event::ActorStarted { child });
        }
        range(&bus);
        let mut vitals = robot(Vec::new());
        while let Ok(envelope) = tap.try_recv() {
            vitals.observe(&envelope);
        }
        let now = bus.since_start();
        assert!(vitals.healthy(now));
        assert!(!vitals.ready());
    }
}
