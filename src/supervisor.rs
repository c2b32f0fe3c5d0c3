//! The supervisor: starts the children (the rows of `botronka_bus::CHILDREN` the wiring enables),
//! restarts them when they fail, and escalates as the registry says.
//!
//! Modelled on Erlang/OTP's one-for-one supervisor:
//!
//! ```text
//!            start ──▶ running ──(error | panic | early return)──▶ failed
//!              ▲                                                     │
//!              │            backoff(consecutive failures)            │
//!              └──────────────── restarting ◀────────────────────────┤
//!                                                                    │ more than max_restarts
//!                                                                    ▼ failures within window_s
//!                                critical child: Stop, safe-stop hook, shut everything down, exit non-zero
//!                                other child: enter its degraded mode, keep restarting at the backoff cap;
//!                                             leave it once the child has run window_s without failing
//! ```
//!
//! Backoff: `backoff_initial_s × backoff_factor^(n−1)`, capped at `backoff_max_s`, where n counts the
//! failures since the child last ran for a whole `window_s`. Every transition is published on the bus.
#![deny(clippy::unwrap_used)]

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use botronka_bus::config::{Checker, Seconds, Validate};
use botronka_bus::{ActorContext, Bus, Child, DegradedMode, Event, Heartbeat, Source, StopReason};
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;
use tokio::task::{JoinError, JoinSet};
use tokio::time::{Instant, sleep, sleep_until};
use tokio_util::sync::CancellationToken;

/// `[supervisor]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Restarts allowed within `window_s` before escalating.
    pub max_restarts: u32,
    /// Sliding window (seconds, 1..=3600) the failures are counted in; a run this long without failing also
    /// resets the backoff and ends a degraded mode.
    pub window_s: Seconds,
    /// Restart delay after a first failure (the first ever, or the first after a run of `window_s`), in seconds
    /// (0..=60).
    pub backoff_initial_s: Seconds,
    /// Cap on the restart delay, in seconds (`backoff_initial_s`..=600).
    pub backoff_max_s: Seconds,
    /// Growth of the delay with each consecutive failure (1..=10; 1 keeps it at `backoff_initial_s`).
    pub backoff_factor: f64,
    /// How long children get to finish after shutdown is requested.
    pub shutdown_grace_s: Seconds,
    /// A beating child silent this long is hung.
    pub hung_after_s: Seconds,
}

impl Validate for SupervisorConfig {
    fn validate(&self, check: &mut Checker) {
        check.range("max_restarts", self.max_restarts, 0..=100);
        check.seconds("window_s", self.window_s, 1.0..=3600.0);
        check.seconds("backoff_initial_s", self.backoff_initial_s, 0.0..=60.0);
        check.seconds("backoff_max_s", self.backoff_max_s, self.backoff_initial_s.as_secs_f64()..=600.0);
        check.range("backoff_factor", self.backoff_factor, 1.0..=10.0);
        check.seconds("shutdown_grace_s", self.shutdown_grace_s, 0.0..=30.0);
        check.seconds("hung_after_s", self.hung_after_s, 0.2..=30.0);
    }
}

impl SupervisorConfig {
    /// The delay before the restart that follows the `consecutive`-th failure (1-based).
    pub fn backoff(&self, consecutive: u32) -> Duration {
        let exponent = i32::try_from(consecutive.saturating_sub(1)).unwrap_or(i32::MAX);
        let seconds = (self.backoff_initial_s.as_secs_f64() * self.backoff_factor.powi(exponent))
            .min(self.backoff_max_s.as_secs_f64());
        Duration::try_from_secs_f64(seconds).unwrap_or(Duration::ZERO)
    }

    /// How long a beating child may be silent before it counts as hung.
    pub fn hung_after(&self) -> Duration {
        self.hung_after_s.duration()
    }

    fn window(&self) -> Duration {
        self.window_s.duration()
    }
}

/// What a child's entry point returns.
pub type ChildFuture = Pin<Box<dyn Future<Output = Result<(), ChildError>> + Send>>;
/// Why a child failed.
pub type ChildError = Box<dyn std::error::Error + Send + Sync>;
/// Builds a fresh run of a child; called again for every restart.
pub type ChildStart = Arc<dyn Fn(ActorContext) -> ChildFuture + Send + Sync>;

/// One supervised child: what the registry ([`botronka_bus::CHILDREN`]) says of it, and how to start it.
#[derive(Clone)]
pub struct ChildSpec {
    /// Which child this is: its row in the registry (critical, degraded mode), its name on the bus, and the
    /// target of injected faults.
    pub id: Source,
    /// The heartbeat of a child whose loop must keep turning ([`Child::beats`]): silent past
    /// `hung_after_s`, it is aborted and restarted.
    pub heartbeat: Option<Heartbeat>,
    /// Builds each run of the child with a fresh [`ActorContext`]: at the first start and at every restart.
    pub start: ChildStart,
}

impl std::fmt::Debug for ChildSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChildSpec")
            .field("id", &self.id)
            .field("critical", &self.is_critical())
            .field("degraded", &self.degraded())
            .field("beats", &self.heartbeat.is_some())
            .finish_non_exhaustive()
    }
}

impl ChildSpec {
    /// A child whose entry is an async function returning any error type; it beats a heartbeat
    /// when its registry row says so.
    pub fn new<F, Fut, E>(id: Source, start: F) -> ChildSpec
    where
        F: Fn(ActorContext) -> Fut + Send + Sync + 'static,
        Fut: Future<Output = Result<(), E>> + Send + 'static,
        E: Into<ChildError> + 'static,
    {
        ChildSpec {
            id,
            heartbeat: Child::of(id).filter(|child| child.beats).map(|_| Heartbeat::new()),
            start: Arc::new(move |ctx| {
                let run = start(ctx);
                Box::pin(async move { run.await.map_err(Into::into) })
            }),
        }
    }

    /// Exceeding the restart intensity stops the motors and the process.
    pub fn is_critical(&self) -> bool {
        Child::of(self.id).is_some_and(Child::is_critical)
    }

    /// The mode the robot runs in while this non-critical child is beyond its intensity.
    pub fn degraded(&self) -> Option<DegradedMode> {
        Child::of(self.id).and_then(Child::degraded)
    }
}

/// How the supervisor ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// Shutdown was requested and every child stopped.
    Shutdown,
    /// A critical child failed beyond its restart intensity.
    Escalated {
        /// The critical child that failed more than `max_restarts` times within `window_s`.
        child: Source,
    },
}

/// What an injected fault does to a running child.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// The child panics.
    Crash,
    /// The child's future is no longer polled: its loop stops turning where it waits, its
    /// heartbeat goes silent, and the tasks it spawned (the wheels' deadman) go on.
    Hang,
}

/// Injects faults into running children on request (the simulator's `crash` and `hang` lines,
/// fault-injection tests).
#[derive(Clone, Debug)]
pub struct FaultInjector {
    faults: broadcast::Sender<(Source, Fault)>,
}

impl FaultInjector {
    /// Makes the current run of `child` panic, a failure the supervisor counts and restarts; a child not
    /// running at that moment is left alone.
    pub fn crash(&self, child: Source) {
        self.inject(child, Fault::Crash);
    }

    /// Stops polling the current run of `child` ([`Fault::Hang`]); only a child with a heartbeat is then
    /// caught as hung and restarted.
    pub fn hang(&self, child: Source) {
        self.inject(child, Fault::Hang);
    }

    fn inject(&self, child: Source, fault: Fault) {
        // Nobody running under that name is not an error: there is simply nothing to break.
        let _ = self.faults.send((child, fault));
    }
}

/// Called once when a critical child escalates, before shutdown: stops the motors by the shortest path.
pub type SafeStop = Arc<dyn Fn() + Send + Sync>;

/// Runs children until shutdown or escalation.
pub struct Supervisor {
    bus: Bus,
    config: SupervisorConfig,
    children: Vec<ChildSpec>,
    shutdown: CancellationToken,
    safe_stop: SafeStop,
    faults: broadcast::Sender<(Source, Fault)>,
}

impl std::fmt::Debug for Supervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Supervisor").field("children", &self.children).finish_non_exhaustive()
    }
}

impl Supervisor {
    /// `shutdown` ends the run when cancelled; `safe_stop` runs on escalation.
    pub fn new(bus: Bus, config: SupervisorConfig, shutdown: CancellationToken, safe_stop: SafeStop) -> Supervisor {
        let (faults, _) = broadcast::channel(16);
        Supervisor { bus, config, children: Vec::new(), shutdown, safe_stop, faults }
    }

    /// Adds a child; [`Supervisor::run`] starts the children in the order they were added.
    pub fn child(mut self, spec: ChildSpec) -> Supervisor {
        self.children.push(spec);
        self
    }

    /// A handle that crashes or hangs this supervisor's children on request (simulator, tests).
    pub fn fault_injector(&self) -> FaultInjector {
        FaultInjector { faults: self.faults.clone() }
    }

    /// Starts every child in order and supervises them until shutdown or escalation.
    pub async fn run(self) -> Exit {
        let Supervisor { bus, config, children, shutdown, safe_stop, faults } = self;
        let mut monitors = JoinSet::new();
        for spec in children {
            let monitor = Monitor {
                bus: bus.clone(),
                config: config.clone(),
                shutdown: shutdown.clone(),
                faults: faults.subscribe(),
                spec,
            };
            monitors.spawn(monitor.run());
        }
        let mut exit = Exit::Shutdown;
        while let Some(joined) = monitors.join_next().await {
            match joined {
                Ok(Some(child)) if exit == Exit::Shutdown => {
                    tracing::error!(%child, "critical child failed beyond its restart intensity; stopping the motors");
                    bus.publish(Source::Supervisor, Event::Stop { reason: StopReason::Escalation });
                    safe_stop();
                    bus.publish(
                        Source::Supervisor,
                        Event::ShutdownStarted { reason: format!("critical child {child} kept failing") },
                    );
                    shutdown.cancel();
                    exit = Exit::Escalated { child };
                }
                Ok(_) => {}
                Err(error) => tracing::error!(%error, "a child monitor itself failed"),
            }
        }
        exit
    }
}

/// Supervises one child.
struct Monitor {
    bus: Bus,
    config: SupervisorConfig,
    shutdown: CancellationToken,
    faults: broadcast::Receiver<(Source, Fault)>,
    spec: ChildSpec,
}

enum Outcome {
    Failed { error: String, panicked: bool },
    Stopped,
}

impl Monitor {
    /// Returns the child's id when it escalates, `None` after a normal shutdown.
    async fn run(mut self) -> Option<Source> {
        let child = self.spec.id;
        let window = self.config.window();
        let mut failures: VecDeque<Instant> = VecDeque::new();
        let mut consecutive = 0u32;
        let mut restarts = 0u32;
        let mut degraded = false;
        loop {
            self.bus.publish(Source::Supervisor, Event::ActorStarted { child });
            let started = Instant::now();
            match self.run_once(started, &mut degraded).await {
                Outcome::Stopped => return None,
                Outcome::Failed { error, panicked } => {
                    tracing::warn!(%child, panicked, %error, "child failed");
                    self.bus.publish(Source::Supervisor, Event::ActorFailed { child, error, panicked });
                }
            }
            let now = Instant::now();
            if now.duration_since(started) >= window {
                consecutive = 0;
            }
            consecutive += 1;
            failures.push_back(now);
            while failures.front().is_some_and(|&at| now.duration_since(at) >= window) {
                failures.pop_front();
            }
            if failures.len() > self.config.max_restarts as usize {
                if self.spec.is_critical() {
                    return Some(child);
                }
                if let (Some(mode), false) = (self.spec.degraded(), degraded) {
                    degraded = true;
                    tracing::warn!(%child, mode = mode.describe(), "entering degraded mode");
                    self.bus.publish(Source::Supervisor, Event::DegradedEntered { mode });
                }
            }
            let delay = self.config.backoff(consecutive);
            tokio::select! {
                () = sleep(delay) => {}
                () = self.shutdown.cancelled() => return None,
            }
            restarts += 1;
            let after_ms = u64::try_from(delay.as_millis()).unwrap_or(u64::MAX);
            self.bus.publish(Source::Supervisor, Event::ActorRestarted { child, restart: restarts, after_ms });
        }
    }

    /// One run of the child, until it ends or shutdown; leaves degraded mode once it has run stably.
    async fn run_once(&mut self, started: Instant, degraded: &mut bool) -> Outcome {
        let child = self.spec.id;
        let token = self.shutdown.child_token();
        let mut ctx = ActorContext::new(self.bus.clone(), token.clone());
        if let Some(heart) = &self.spec.heartbeat {
            heart.beat();
            ctx.heartbeat = heart.clone();
        }
        let run = (self.spec.start)(ctx);
        let mut faults = self.faults.resubscribe();
        let mut task = tokio::spawn(async move {
            tokio::select! {
                result = run => result,
                fault = fault_requested(&mut faults, child) => match fault {
                    Fault::Crash => panic!("injected fault: {child} crashed on request"),
                    Fault::Hang => {
                        tracing::warn!(%child, "injected fault: hangs on request");
                        std::future::pending().await
                    }
                },
            }
        });
        let stable_at = started + self.config.window();
        let deadline = self.config.hung_after();
        let mut pulse = self.spec.heartbeat.as_ref().map(|_| tokio::time::interval(deadline / 4));
        loop {
            tokio::select! {
                joined = &mut task => return self.outcome(joined),
                _ = async { pulse.as_mut()?.tick().await; Some(()) }, if pulse.is_some() => {
                    if let Some(heart) = &self.spec.heartbeat {
                        let silent = heart.silent_for();
                        if silent > deadline {
                            // An abort takes effect at the task's next await; a loop blocked for good
                            // stays behind, and its replacement finds its devices still taken.
                            task.abort();
                            let error = format!("hung: its loop has not turned for {silent:?} (deadline {deadline:?})");
                            return Outcome::Failed { error, panicked: false };
                        }
                    }
                }
                () = self.shutdown.cancelled() => {
                    let grace = self.config.shutdown_grace_s.duration();
                    if tokio::time::timeout(grace, &mut task).await.is_err() {
                        tracing::warn!(%child, "did not stop within the shutdown grace; aborting");
                        task.abort();
                    }
                    return Outcome::Stopped;
                }
                () = sleep_until(stable_at), if *degraded => {
                    *degraded = false;
                    if let Some(mode) = self.spec.degraded() {
                        tracing::info!(%child, "leaving degraded mode");
                        self.bus.publish(Source::Supervisor, Event::DegradedLeft { mode });
                    }
                }
            }
        }
    }

    fn outcome(&self, joined: Result<Result<(), ChildError>, JoinError>) -> Outcome {
        match joined {
            Ok(Ok(())) if self.shutdown.is_cancelled() => Outcome::Stopped,
            Ok(Ok(())) => Outcome::Failed { error: "returned before shutdown".into(), panicked: false },
            Ok(Err(error)) => Outcome::Failed { error: error.to_string(), panicked: false },
            Err(join) => Outcome::Failed { error: panic_message(join), panicked: true },
        }
    }
}

async fn fault_requested(faults: &mut broadcast::Receiver<(Source, Fault)>, child: Source) -> Fault {
    loop {
        match faults.recv().await {
            Ok((target, fault)) if target == child => return fault,
            Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => {}
            Err(broadcast::error::RecvError::Closed) => std::future::pending::<()>().await,
        }
    }
}

fn panic_message(join: JoinError) -> String {
    if !join.is_panic() {
        return join.to_string();
    }
    let payload = join.into_panic();
    payload
        .downcast_ref::<&str>()
        .map(|text| (*text).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panicked".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};

    use botronka_testkit::test_bus;

    fn config() -> SupervisorConfig {
        SupervisorConfig {
            max_restarts: 3,
            window_s: Seconds::new(10.0),
            backoff_initial_s: Seconds::new(0.1),
            backoff_max_s: Seconds::new(1.0),
            backoff_factor: 2.0,
            shutdown_grace_s: Seconds::new(0.5),
            hung_after_s: Seconds::new(1.0),
        }
    }

    #[derive(Debug, thiserror::Error)]
    #[error("boom")]
    struct Boom;

    /// A child that runs until shutdown.
    fn steady(id: Source) -> ChildSpec {
        ChildSpec::new(id, |ctx: ActorContext| async move {
            ctx.shutdown.cancelled().await;
            Ok::<(), Boom>(())
        })
    }

    /// A child that panics as soon as it starts, every time.
    fn panicking(id: Source) -> ChildSpec {
        ChildSpec::new(id, |_ctx: ActorContext| async move {
            tokio::task::yield_now().await;
            panic!("injected panic");
            #[allow(unreachable_code)]
            Ok::<(), Boom>(())
        })
    }

    fn no_safe_stop() -> SafeStop {
        Arc::new(|| {})
    }

    fn events(tap: &std::sync::mpsc::Receiver<Arc<botronka_bus::Envelope>>) -> Vec<Arc<botronka_bus::Envelope>> {
        tap.try_iter().collect()
    }

    #[test]
    fn backoff_doubles_and_caps() {
        let delays: Vec<u128> = (1..=6).map(|n| config().backoff(n).as_millis()).collect();
        assert_eq!(delays, [100, 200, 400, 800, 1000, 1000]);
    }

    #[tokio::test(start_paused = true)]
    async fn restarts_follow_the_backoff_exactly() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let config = SupervisorConfig { max_restarts: 100, ..config() };
        let supervisor =
            Supervisor::new(bus.clone(), config, shutdown.clone(), no_safe_stop()).child(panicking(Source::Display));
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_millis(3_550)).await;
        shutdown.cancel();
        assert_eq!(run.await.expect("joined"), Exit::Shutdown);

        let all = events(&tap);
        let failed: Vec<u64> = all
            .iter()
            .filter(|e| matches!(e.event, Event::ActorFailed { panicked: true, .. }))
            .map(|e| e.mono_us / 1000)
            .collect();
        let restarted: Vec<(u64, u64)> = all
            .iter()
            .filter_map(|e| match e.event {
                Event::ActorRestarted { after_ms, .. } => Some((e.mono_us / 1000, after_ms)),
                _ => None,
            })
            .collect();
        // Fails at once each time; restarts after 100, 200, 400, 800, then 1000 ms (the cap).
        assert_eq!(failed, [0, 100, 300, 700, 1500, 2500, 3500]);
        assert_eq!(restarted, [(100, 100), (300, 200), (700, 400), (1500, 800), (2500, 1000), (3500, 1000)]);
    }

    #[tokio::test(start_paused = true)]
    async fn a_child_panicking_repeatedly_never_stops_the_others() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let ticks = Arc::new(AtomicU32::new(0));
        let counter = Arc::clone(&ticks);
        let ticking = ChildSpec::new(Source::Range, move |ctx: ActorContext| {
            let counter = Arc::clone(&counter);
            async move {
                let mut interval = tokio::time::interval(Duration::from_millis(100));
                loop {
                    tokio::select! {
                        () = ctx.shutdown.cancelled() => return Ok::<(), Boom>(()),
                        _ = interval.tick() => {
                            // The range finder beats, by its registry row.
                            ctx.heartbeat.beat();
                            counter.fetch_add(1, Ordering::SeqCst);
                        }
                    }
                }
            }
        });
        let supervisor = Supervisor::new(bus.clone(), config(), shutdown.clone(), no_safe_stop())
            .child(ticking)
            .child(panicking(Source::Vision));
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_millis(5_050)).await;
        shutdown.cancel();
        assert_eq!(run.await.expect("joined"), Exit::Shutdown);

        assert_eq!(ticks.load(Ordering::SeqCst), 51, "the healthy child ticked every 100 ms throughout");
        let all = events(&tap);
        let failures =
            all.iter().filter(|e| matches!(e.event, Event::ActorFailed { child: Source::Vision, .. })).count();
        assert!(failures >= 6, "vision kept failing and restarting: {failures}");
        assert!(!all.iter().any(|e| matches!(e.event, Event::ActorFailed { child: Source::Range, .. })));
        let degraded_at: Vec<u64> = all
            .iter()
            .filter(|e| matches!(e.event, Event::DegradedEntered { mode: DegradedMode::NoVision }))
            .map(|e| e.mono_us / 1000)
            .collect();
        assert_eq!(degraded_at, [700], "the 4th failure within the window exceeds max_restarts 3");
        assert_eq!(bus.snapshot().degraded.len(), 1);
    }

    #[tokio::test(start_paused = true)]
    async fn a_critical_child_beyond_its_intensity_stops_the_motors_and_escalates() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let stopped = Arc::new(AtomicU32::new(0));
        let safe_stop: SafeStop = {
            let stopped = Arc::clone(&stopped);
            Arc::new(move || {
                stopped.fetch_add(1, Ordering::SeqCst);
            })
        };
        let supervisor = Supervisor::new(bus.clone(), config(), shutdown.clone(), safe_stop)
            .child(steady(Source::Display))
            .child(panicking(Source::Motion));
        let exit = supervisor.run().await;
        assert_eq!(exit, Exit::Escalated { child: Source::Motion });
        assert_eq!(stopped.load(Ordering::SeqCst), 1);
        assert!(shutdown.is_cancelled(), "everything else was shut down");
        let all = events(&tap);
        let stop = all.iter().find(|e| matches!(e.event, Event::Stop { reason: StopReason::Escalation }));
        assert_eq!(stop.map(|e| e.mono_us / 1000), Some(700), "failures at 0, 100, 300, 700 ms");
        assert!(all.iter().any(|e| matches!(e.event, Event::ShutdownStarted { .. })));
    }

    #[tokio::test(start_paused = true)]
    async fn degraded_mode_is_left_once_the_child_runs_stably() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let starts = Arc::new(AtomicU32::new(0));
        let counter = Arc::clone(&starts);
        // Fails four times at once, then recovers.
        let flaky = ChildSpec::new(Source::Tts, move |ctx: ActorContext| {
            let attempt = counter.fetch_add(1, Ordering::SeqCst);
            async move {
                if attempt < 4 {
                    return Err(Boom);
                }
                ctx.shutdown.cancelled().await;
                Ok(())
            }
        });
        let supervisor = Supervisor::new(bus.clone(), config(), shutdown.clone(), no_safe_stop()).child(flaky);
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_secs(20)).await;
        shutdown.cancel();
        run.await.expect("joined");
        let all = events(&tap);
        let at = |wanted: fn(&Event) -> bool| all.iter().find(|e| wanted(&e.event)).map(|e| e.mono_us / 1000);
        assert_eq!(at(|e| matches!(e, Event::DegradedEntered { mode: DegradedMode::NoVoice })), Some(700));
        // Restarted at 1500 ms after an 800 ms backoff, then stable for the 10 s window.
        assert_eq!(at(|e| matches!(e, Event::DegradedLeft { mode: DegradedMode::NoVoice })), Some(11_500));
        assert!(bus.snapshot().degraded.is_empty());
        assert!(
            all.iter()
                .any(|e| matches!(&e.event, Event::ActorFailed { error, panicked: false, .. } if error == "boom"))
        );
    }

    /// A loop that stops turning keeps its task alive: its silence past `hung_after_s` (1 s here)
    /// is what fails it. Motion beats, by its registry row.
    #[tokio::test(start_paused = true)]
    async fn a_child_silent_past_its_heartbeat_deadline_is_aborted_and_restarted() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let starts = Arc::new(AtomicU32::new(0));
        let counter = Arc::clone(&starts);
        // The first run beats for 500 ms, then waits for ever without beating; the second beats on.
        let stalling = ChildSpec::new(Source::Motion, move |ctx: ActorContext| {
            let attempt = counter.fetch_add(1, Ordering::SeqCst);
            async move {
                for _ in 0..10 {
                    ctx.heartbeat.beat();
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                if attempt == 0 {
                    std::future::pending::<()>().await;
                }
                beat_until_shutdown(ctx).await
            }
        });
        let supervisor = Supervisor::new(bus.clone(), config(), shutdown.clone(), no_safe_stop()).child(stalling);
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_secs(10)).await;
        shutdown.cancel();
        assert_eq!(run.await.expect("joined"), Exit::Shutdown, "restarted once, then fine");
        let all = events(&tap);
        let failed: Vec<(u64, &str)> = all
            .iter()
            .filter_map(|e| match &e.event {
                Event::ActorFailed { error, .. } => Some((e.mono_us / 1000, error.as_str())),
                _ => None,
            })
            .collect();
        assert_eq!(failed.len(), 1, "{failed:?}");
        let (at, error) = failed[0];
        // Last beat at 450 ms; looked at every 250 ms; silent past 1 s at the 1500 ms look.
        assert_eq!(at, 1500, "{error}");
        assert!(error.starts_with("hung: its loop has not turned for"), "{error}");
        assert_eq!(starts.load(Ordering::SeqCst), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn an_injected_crash_is_a_real_panic_that_is_restarted() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let supervisor =
            Supervisor::new(bus.clone(), config(), shutdown.clone(), no_safe_stop()).child(steady(Source::Stt));
        let faults = supervisor.fault_injector();
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_secs(1)).await;
        faults.crash(Source::Stt);
        tokio::time::sleep(Duration::from_secs(1)).await;
        shutdown.cancel();
        run.await.expect("joined");
        let names: Vec<(&str, u64)> = events(&tap).iter().map(|e| (e.event.type_name(), e.mono_us / 1000)).collect();
        assert_eq!(
            names,
            [("actor_started", 0), ("actor_failed", 1000), ("actor_restarted", 1100), ("actor_started", 1100)]
        );
    }

    /// A loop that beats every 50 ms until shutdown.
    async fn beat_until_shutdown(ctx: ActorContext) -> Result<(), Boom> {
        loop {
            ctx.heartbeat.beat();
            tokio::select! {
                () = ctx.shutdown.cancelled() => return Ok(()),
                () = tokio::time::sleep(Duration::from_millis(50)) => {}
            }
        }
    }

    #[tokio::test(start_paused = true)]
    async fn an_injected_hang_silences_the_heartbeat_and_the_child_is_restarted() {
        let bus = test_bus();
        let tap = bus.tap();
        let shutdown = CancellationToken::new();
        let beating = ChildSpec::new(Source::Motion, |ctx: ActorContext| beat_until_shutdown(ctx));
        let supervisor = Supervisor::new(bus.clone(), config(), shutdown.clone(), no_safe_stop()).child(beating);
        let faults = supervisor.fault_injector();
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_millis(1020)).await;
        faults.hang(Source::Motion);
        tokio::time::sleep(Duration::from_secs(4)).await;
        shutdown.cancel();
        assert_eq!(run.await.expect("joined"), Exit::Shutdown);
        let names: Vec<(&str, u64)> = events(&tap).iter().map(|e| (e.event.type_name(), e.mono_us / 1000)).collect();
        // Last beat at 1000 ms; looked at every 250 ms; silent past 1 s at the 2250 ms look.
        assert_eq!(
            names,
            [("actor_started", 0), ("actor_failed", 2250), ("actor_restarted", 2350), ("actor_started", 2350)]
        );
    }

    #[tokio::test(start_paused = true)]
    async fn a_child_that_ignores_shutdown_is_aborted_after_the_grace() {
        let bus = test_bus();
        let shutdown = CancellationToken::new();
        let stubborn = ChildSpec::new(Source::Display, |_ctx: ActorContext| async move {
            std::future::pending::<()>().await;
            Ok::<(), Boom>(())
        });
        let supervisor = Supervisor::new(bus, config(), shutdown.clone(), no_safe_stop()).child(stubborn);
        let run = tokio::spawn(supervisor.run());
        tokio::time::sleep(Duration::from_secs(1)).await;
        shutdown.cancel();
        let before = Instant::now();
        assert_eq!(run.await.expect("joined"), Exit::Shutdown);
        assert_eq!(before.elapsed(), Duration::from_millis(500));
    }
}
