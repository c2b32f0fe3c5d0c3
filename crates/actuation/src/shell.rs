//! The motion child's async shell: selects inputs, steps the core, drives the devices.
//!
//! Inputs: authorised plans (private channel), `Stop` from the bus, the state `watch` (the range
//! reading; actuation never depends on a lagging broadcast receiver for it), a loop tick and the
//! current lease's end. A lagging bus receiver stops the wheels: a `Stop` may have been missed.
//! A deadman watchdog, separate from this loop, stops the wheels when the loop has not fed it
//! within `deadman_s`.

use std::sync::{Arc, Mutex, PoisonError, Weak};
use std::time::Duration;

use botronka_bus::motion::MotionAction;
use botronka_bus::policy::AuthorizedMotion;
use botronka_bus::{AbortOnDrop, ActorContext, Delivery, Event, Source, StopReason, TurnId};
use botronka_hal::{SteerSide, Steering, WheelCommand, Wheels};
use tokio::sync::mpsc;
use tokio::time::{Instant, MissedTickBehavior, sleep_until};

use crate::core::{Input, MotionCore, MotionRules, Output};
use crate::{MotionError, StopOnDrop};

/// The receiving end of the authorised-motion channel, shared so a restarted motion child picks it up.
pub type PlanReceiver = Arc<tokio::sync::Mutex<mpsc::Receiver<AuthorizedMotion>>>;

/// The authorised-motion channel: cognition (and the simulator's operator) send, actuation receives.
pub fn plan_channel() -> (mpsc::Sender<AuthorizedMotion>, PlanReceiver) {
    let (sender, receiver) = mpsc::channel(8);
    (sender, Arc::new(tokio::sync::Mutex::new(receiver)))
}

/// The motors the child owns for one run.
pub struct MotionDevices {
    /// The drive wheels; the child wraps them in a [`StopOnDrop`] guard and the deadman.
    pub wheels: Box<dyn Wheels>,
    /// The steering motor, stepped one step per `step_delay` and released when idle.
    pub steering: Box<dyn Steering>,
}

impl std::fmt::Debug for MotionDevices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MotionDevices").finish_non_exhaustive()
    }
}

/// Everything the shell needs to know, derived from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionSettings {
    /// The state machine's timing and distance rules.
    pub rules: MotionRules,
    /// Period of the loop's own tick, which re-checks leases, the interlock and follow mode.
    pub loop_period: Duration,
    /// The watchdog stops turning wheels when the loop has not fed it for this long.
    pub deadman: Duration,
    /// Pause after each steering step: sets how fast the steering swings.
    pub step_delay: Duration,
    /// The steering coils are de-energised after this long without a steering move.
    pub release_after: Duration,
}

/// Runs the motion child until shutdown.
pub async fn run_motion(
    ctx: ActorContext,
    settings: &MotionSettings,
    devices: MotionDevices,
    plans: PlanReceiver,
) -> Result<(), MotionError> {
    let MotionDevices { wheels, mut steering } = devices;
    let deadman = Arc::new(Deadman::new(StopOnDrop::new(wheels))?);
    let watchdog = AbortOnDrop(tokio::spawn(watch_deadman(Arc::downgrade(&deadman), settings.deadman)));
    let mut plans = plans.lock().await;
    let mut plans_open = true;
    let mut events = ctx.bus.subscribe("motion");
    let mut state = ctx.bus.watch_state();
    let mut ticker = tokio::time::interval(settings.loop_period);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut core = MotionCore::new(settings.rules);
    let mut steer = SteeringState::default();
    let mut published_moving = false;
    let started = ctx.bus.started();
    loop {
        let deadline = core.next_deadline(state.borrow().range.as_ref()).map(|at| started + at);
        // The plan this step answers: its turn and action, so the answer lands in the asking turn.
        let mut answering: Option<(Option<TurnId>, MotionAction)> = None;
        let input = tokio::select! {
            biased;
            () = ctx.shutdown.cancelled() => break,
            delivery = events.recv() => match delivery {
                Some(Delivery::Event(envelope)) => match envelope.event {
                    Event::Stop { reason } => Input::Stop(reason),
                    _ => continue,
                },
                Some(Delivery::Resync { missed, .. }) => {
                    tracing::warn!(missed, "motion missed bus events; stopping in case one was a stop");
                    Input::Stop(StopReason::Doubt)
                }
                None => break,
            },
            plan = plans.recv(), if plans_open => match plan {
                Some(plan) => {
                    tracing::info!(action = %plan.plan().action, person = ?plan.person(), trust = %plan.trust(), "motion plan");
                    let age = plan.issued_at().elapsed();
                    let age_ms = u64::try_from(age.as_millis()).unwrap_or(u64::MAX);
                    ctx.bus.publish_in(Source::Motion, plan.turn(), Event::MotionPlanned { plan: *plan.plan(), age_ms });
                    answering = Some((plan.turn(), plan.plan().action));
                    Input::Plan { plan: *plan.plan(), age }
                }
                None => {
                    plans_open = false;
                    continue;
                }
            },
            () = sleep_until(deadline.unwrap_or_else(Instant::now)), if deadline.is_some() => Input::Tick,
            changed = state.changed() => match changed {
                Ok(()) => Input::Tick,
                Err(_) => break,
            },
            _ = ticker.tick() => Input::Tick,
            () = sleep_until(steer.next_step), if steer.busy => {
                steer.step(steering.as_mut(), settings)?;
                Input::Tick
            }
            () = sleep_until(steer.release_at), if steer.energised && !steer.busy => {
                steering.release().map_err(MotionError::Steering)?;
                steer.energised = false;
                Input::Tick
            }
        };
        deadman.feed();
        ctx.heartbeat.beat();
        let input = if deadman.take_trip() { Input::Stop(StopReason::Doubt) } else { input };
        let now = ctx.bus.since_start();
        let range = {
            let state = state.borrow_and_update();
            core.set_power_low(state.health.under_voltage);
            state.range.clone()
        };
        let mut refused = false;
        let turn = answering.and_then(|(turn, _)| turn);
        for output in core.step(now, input, range.as_ref()) {
            match output {
                Output::Wheels(command) => deadman.drive(command)?,
                Output::Steer(side) => steer.aim(side),
                Output::Refused { action, kind, reason } => {
                    tracing::info!(%action, ?kind, %reason, "motion refused");
                    refused = true;
                    ctx.bus.publish_in(Source::Motion, turn, Event::MotionRefused { action, kind, reason });
                }
            }
        }
        if let Some((turn, action)) = answering.filter(|_| !refused) {
            ctx.bus.publish_in(Source::Motion, turn, Event::MotionAccepted { action });
        }
        let moving = core.driving() || steer.busy;
        if moving != published_moving {
            published_moving = moving;
            ctx.bus.publish(Source::Motion, Event::MotionChanged { moving });
        }
    }
    deadman.drive(WheelCommand::Stop)?;
    steering.release().map_err(MotionError::Steering)?;
    if published_moving {
        ctx.bus.publish(Source::Motion, Event::MotionChanged { moving: false });
    }
    drop(watchdog);
    Ok(())
}

/// Where the steering is heading, paced one step per `step_delay`.
#[derive(Debug)]
struct SteeringState {
    target: SteerSide,
    busy: bool,
    energised: bool,
    next_step: Instant,
    release_at: Instant,
}

impl Default for SteeringState {
    fn default() -> SteeringState {
        let now = Instant::now();
        SteeringState { target: SteerSide::Centre, busy: false, energised: false, next_step: now, release_at: now }
    }
}

impl SteeringState {
    fn aim(&mut self, side: SteerSide) {
        if side != self.target || !self.busy {
            self.target = side;
            self.busy = true;
            self.next_step = Instant::now();
        }
    }

    fn step(&mut self, steering: &mut dyn Steering, settings: &MotionSettings) -> Result<(), MotionError> {
        if steering.step_towards(self.target).map_err(MotionError::Steering)? {
            self.energised = true;
            self.next_step = Instant::now() + settings.step_delay;
        } else {
            self.busy = false;
            self.release_at = Instant::now() + settings.release_after;
        }
        Ok(())
    }
}

/// The wheels, with the time the motion loop last proved it was alive.
struct Deadman {
    inner: Mutex<DeadmanState>,
}

struct DeadmanState {
    wheels: StopOnDrop,
    command: WheelCommand,
    fed: Instant,
    tripped: bool,
}

impl Deadman {
    fn new(mut wheels: StopOnDrop) -> Result<Deadman, MotionError> {
        wheels.drive(WheelCommand::Stop).map_err(MotionError::Wheels)?;
        let state = DeadmanState { wheels, command: WheelCommand::Stop, fed: Instant::now(), tripped: false };
        Ok(Deadman { inner: Mutex::new(state) })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, DeadmanState> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn feed(&self) {
        self.lock().fed = Instant::now();
    }

    fn drive(&self, command: WheelCommand) -> Result<(), MotionError> {
        let mut state = self.lock();
        state.wheels.drive(command).map_err(MotionError::Wheels)?;
        state.command = command;
        Ok(())
    }

    /// Whether the watchdog stopped the wheels since the last call.
    fn take_trip(&self) -> bool {
        std::mem::take(&mut self.lock().tripped)
    }

    /// Stops the wheels if they turn and the loop has not fed the deadman within `limit`.
    fn check(&self, limit: Duration) {
        let mut state = self.lock();
        if state.command != WheelCommand::Stop && state.fed.elapsed() > limit {
            tracing::error!(
                silent_ms = state.fed.elapsed().as_millis(),
                "motion loop stalled; deadman stops the wheels"
            );
            if let Err(error) = state.wheels.drive(WheelCommand::Stop) {
                tracing::error!(%error, "the deadman could not stop the wheels");
            }
            state.command = WheelCommand::Stop;
            state.tripped = true;
        }
    }
}

/// Checks the deadman four times per `limit` until the motion child is gone.
async fn watch_deadman(deadman: Weak<Deadman>, limit: Duration) {
    let mut checks = tokio::time::interval(limit / 4);
    checks.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        checks.tick().await;
        let Some(deadman) = deadman.upgrade() else { return };
        deadman.check(limit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use botronka_hal::HalError;

    #[derive(Clone, Default)]
    struct Log(Arc<Mutex<Vec<(Instant, WheelCommand)>>>);

    impl Wheels for Log {
        fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
            self.0.lock().unwrap_or_else(PoisonError::into_inner).push((Instant::now(), command));
            Ok(())
        }
    }

    #[tokio::test(start_paused = true)]
    async fn the_deadman_stops_wheels_the_loop_stopped_feeding() {
        let start = Instant::now();
        let log = Log::default();
        let deadman = Arc::new(Deadman::new(StopOnDrop::new(Box::new(log.clone()))).expect("stopped"));
        let _watchdog = AbortOnDrop(tokio::spawn(watch_deadman(Arc::downgrade(&deadman), Duration::from_millis(200))));
        deadman.drive(WheelCommand::Forward).expect("drives");
        for _ in 0..10 {
            tokio::time::sleep(Duration::from_millis(50)).await;
            deadman.feed();
        }
        assert!(!deadman.take_trip(), "fed every 50 ms: no trip");
        // The loop stalls now: the last feed was at 500 ms.
        tokio::time::sleep(Duration::from_secs(1)).await;
        assert!(deadman.take_trip());
        let commands = log.0.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let (at, command) = *commands.last().expect("commands");
        assert_eq!(command, WheelCommand::Stop);
        let at = at - start;
        assert!(at > Duration::from_millis(700) && at <= Duration::from_millis(750), "stopped at {at:?}");
    }
}
