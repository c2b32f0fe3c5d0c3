//! The motion state machine: pure, no I/O, time passed in.
//!
//! ```text
//!                 plan (fresh, allowed by the interlock)
//!   ┌────────┐ ─────────────────────────────────────────▶ ┌──────────────────────┐
//!   │  Idle  │                                             │ Driving until lease  │
//!   └────────┘ ◀───────────────────────────────────────── └──────────────────────┘
//!     ▲    │     lease end │ stop │ obstacle │ stale or faulty range (forward only)
//!     │    │ follow
//!     │    ▼
//!   ┌──────────────────────────────┐  pulses of follow_pulse_s towards the target distance,
//!   │ Following (until follow_max) │  at most every follow_replan_s, forward only when the
//!   └──────────────────────────────┘  interlock allows; holds still when the person is lost
//! ```
//!
//! Every drive has a lease: its stated duration, or the default for the action, never more than
//! `max_drive_s`. A plan older than `command_ttl_s` on arrival is dropped (a stop never is).
//! Forward motion is refused and stopped when the front distance is at most
//! `stop_distance_cm + cm_per_s × sensor_period_s`, or the reading is older than `stale_after_s`, or
//! the sensor reports a fault. Backward and turning stay allowed near an obstacle, so the robot can
//! back away; a faulty sensor stops every drive (the "no motion" mode), and only steering and
//! stopping stay allowed.

use std::time::Duration;

use botronka_bus::motion::{MotionAction, MotionPlan};
use botronka_bus::{RangeReading, RefusalKind, StopReason, TimedRange};
use botronka_hal::{SteerSide, WheelCommand};

/// The timing and distance rules, from `[actuation.motion]` and the sensor period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionRules {
    /// Lease of a forward or backward drive whose plan states no duration.
    pub move_duration: Duration,
    /// Lease of a left or right spin whose plan states no duration.
    pub turn_duration: Duration,
    /// No drive's lease is longer, whatever duration the plan states.
    pub max_drive: Duration,
    /// No backward drive lasts longer: no sensor looks behind the robot.
    pub max_backward: Duration,
    /// The farthest follow target: what the range finder can measure.
    pub max_follow_cm: f64,
    /// A plan older than this on arrival is refused as late; a stop is never dropped.
    pub command_ttl: Duration,
    /// Closest an obstacle ahead may get, cm; [`Self::forward_limit_cm`] adds the travel in one sensor period.
    pub stop_distance_cm: f64,
    /// The robot's calibrated driving speed, cm/s: its own approach in the forward limit and the gap prediction.
    pub cm_per_s: f64,
    /// Time between two range readings (from `[perception.range]`), the reaction delay the forward limit allows.
    pub sensor_period: Duration,
    /// A range reading older than this blocks forward motion and holds follow mode still.
    pub stale_after: Duration,
    /// Follow mode drives only when the measured distance is off the target by more than this, cm.
    pub follow_tolerance_cm: f64,
    /// Lease of one follow-mode drive towards the target; a backward one is capped at `max_backward`.
    pub follow_pulse: Duration,
    /// Follow mode starts a new pulse at most this often (measured from the start of the last one).
    pub follow_replan: Duration,
    /// Follow mode ends this long after it started, so it cannot run on unattended.
    pub follow_max: Duration,
}

impl MotionRules {
    /// Why the robot cannot keep `target_cm` from someone, if it cannot: closer than it may drive
    /// towards anything, or farther than its range finder sees (a NaN or infinite target too).
    pub fn unfollowable(&self, target_cm: f64) -> Option<String> {
        let (near, far) = (self.forward_limit_cm(0.0), self.max_follow_cm);
        (!(near..=far).contains(&target_cm))
            .then(|| format!("I can only follow at {} to {} centimetres", near.ceil(), far.floor()))
    }

    /// The distance follow mode keeps when none was said: where the person is, brought within the
    /// followable range.
    pub fn kept_distance(&self, measured_cm: f64) -> f64 {
        measured_cm.clamp(self.forward_limit_cm(0.0), self.max_follow_cm.max(self.forward_limit_cm(0.0)))
    }

    /// Forward motion stops at or below this distance: the stop distance plus one sensor period of
    /// the robot's own travel, plus two periods of an obstacle's own approach towards it.
    pub fn forward_limit_cm(&self, obstacle_cm_per_s: f64) -> f64 {
        let period = self.sensor_period.as_secs_f64();
        self.stop_distance_cm + self.cm_per_s * period + obstacle_cm_per_s.max(0.0) * 2.0 * period
    }

    /// Why forward motion is not allowed now, if it is not. Between readings the gap is predicted
    /// from the last one: `own_cm_per_s` is the robot's speed towards it, `obstacle_cm_per_s` how fast
    /// the obstacle itself approaches.
    pub fn forward_blocked(
        &self,
        now: Duration,
        range: Option<&TimedRange>,
        own_cm_per_s: f64,
        obstacle_cm_per_s: f64,
    ) -> Option<(RefusalKind, String)> {
        let sensor = |reason: &str| Some((RefusalKind::Sensor, reason.to_owned()));
        let Some(range) = range else {
            return sensor("I have no distance reading");
        };
        if now.saturating_sub(range.at) > self.stale_after {
            return sensor("my distance reading is too old");
        }
        match range.reading {
            RangeReading::Fault { .. } => sensor("my distance sensor is not working"),
            RangeReading::Measured { cm } if !cm.is_finite() => sensor("my distance reading is not a number"),
            RangeReading::Measured { cm } => {
                let age = now.saturating_sub(range.at).as_secs_f64();
                let predicted = f64::from(cm) - (own_cm_per_s + obstacle_cm_per_s.max(0.0)) * age;
                (predicted <= self.forward_limit_cm(obstacle_cm_per_s))
                    .then(|| (RefusalKind::Obstacle, format!("there is something {:.0} cm ahead", predicted.max(0.0))))
            }
            RangeReading::BeyondRange { .. } => None,
        }
    }

    /// When [`Self::forward_blocked`] must be asked again if no reading comes: the first millisecond
    /// at which the gap predicted from this reading is at the limit, or the reading is stale. `None`
    /// when forward motion is blocked by the reading already (a fault, a missing reading).
    pub fn forward_check_at(
        &self,
        range: Option<&TimedRange>,
        own_cm_per_s: f64,
        obstacle_cm_per_s: f64,
    ) -> Option<Duration> {
        let range = range?;
        let stale = range.at + self.stale_after + Duration::from_millis(1);
        match range.reading {
            RangeReading::Measured { cm } if cm.is_finite() => {
                let closing = own_cm_per_s + obstacle_cm_per_s.max(0.0);
                let margin = f64::from(cm) - self.forward_limit_cm(obstacle_cm_per_s);
                if closing <= 0.0 {
                    return Some(stale);
                }
                // Rounded up to the next whole millisecond: at that instant the prediction is past the limit.
                let millis = (margin.max(0.0) / closing * 1000.0).floor() + 1.0;
                let crossing = Duration::try_from_secs_f64(millis / 1000.0).map_or(stale, |gap| range.at + gap);
                Some(crossing.min(stale))
            }
            RangeReading::BeyondRange { .. } => Some(stale),
            RangeReading::Measured { .. } | RangeReading::Fault { .. } => None,
        }
    }
}

/// What the core is told.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// An authorised plan, `age` after the gate allowed it.
    Plan {
        /// What to do; a `Stop` action is obeyed whatever its age.
        plan: MotionPlan,
        /// Time since the policy gate issued the plan; above `command_ttl` the plan is refused as late.
        age: Duration,
    },
    /// Stop now, whoever asks.
    Stop(StopReason),
    /// Time passed or the range changed: check leases, the interlock and follow mode.
    Tick,
}

/// What the shell must do.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// Set the wheels to this command; emitted only when the command changes.
    Wheels(WheelCommand),
    /// Move the steering to a side.
    Steer(SteerSide),
    /// A plan was refused or cut short.
    Refused {
        /// The refused plan's action, or the action of the drive cut short (`Follow` for follow mode).
        action: MotionAction,
        /// Which rule refused it: the interlock, the sensor, lateness or power.
        kind: RefusalKind,
        /// A first-person sentence the agent can say aloud ("there is something 12 cm ahead").
        reason: String,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Drive {
    action: MotionAction,
    command: WheelCommand,
    until: Duration,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Follow {
    target_cm: Option<f64>,
    last_pulse: Option<Duration>,
    until: Duration,
}

/// The motion state machine.
#[derive(Clone, Debug)]
pub struct MotionCore {
    rules: MotionRules,
    drive: Option<Drive>,
    follow: Option<Follow>,
    /// The last few measured distances, to tell how fast an obstacle closes in by itself.
    approach: Approach,
    /// The health monitor reports under-voltage: nothing moves.
    power_low: bool,
}

/// Why nothing moves while the supply sags.
const POWER_LOW: &str = "my power supply is too weak to move safely (under-voltage)";

impl MotionCore {
    /// An idle core: no drive, no follow mode, power assumed fine until told otherwise.
    pub fn new(rules: MotionRules) -> MotionCore {
        MotionCore { rules, drive: None, follow: None, approach: Approach::default(), power_low: false }
    }

    /// Under-voltage as the health monitor last reported it (from the state `watch`).
    pub fn set_power_low(&mut self, low: bool) {
        self.power_low = low;
    }

    fn forward_blocked(&self, now: Duration, range: Option<&TimedRange>) -> Option<(RefusalKind, String)> {
        let (own, obstacle) = self.speeds();
        self.rules.forward_blocked(now, range, own, obstacle)
    }

    /// The robot's own speed towards what is ahead, and the obstacle's own approach, cm/s.
    fn speeds(&self) -> (f64, f64) {
        let own = if self.forward() { self.rules.cm_per_s } else { 0.0 };
        (own, self.approach.closing_cm_per_s() - own)
    }

    fn forward(&self) -> bool {
        self.drive.is_some_and(|drive| drive.command == WheelCommand::Forward)
    }

    /// The wheels are commanded to turn.
    pub fn driving(&self) -> bool {
        self.drive.is_some()
    }

    /// Follow mode is on (it may be holding still between pulses or while the person is lost).
    pub fn following(&self) -> bool {
        self.follow.is_some()
    }

    /// The next moment a tick must happen even if nothing else does: the end of the current lease,
    /// and while driving forward, the moment the gap predicted from `range` (the latest reading)
    /// reaches the limit or the reading goes stale, so an interlock stop never waits for the loop's
    /// next period.
    pub fn next_deadline(&self, range: Option<&TimedRange>) -> Option<Duration> {
        let drive = self.drive?;
        let (own, obstacle) = self.speeds();
        let interlock = self.forward().then(|| self.rules.forward_check_at(range, own, obstacle)).flatten();
        Some(interlock.map_or(drive.until, |at| at.min(drive.until)))
    }

    /// Advances the machine; `range` is the latest reading from the state `watch`.
    pub fn step(&mut self, now: Duration, input: Input, range: Option<&TimedRange>) -> Vec<Output> {
        self.approach.observe(range);
        let mut out = Vec::new();
        match input {
            Input::Stop(_) => {
                self.follow = None;
                self.halt(&mut out);
            }
            Input::Plan { plan, age } => self.start(now, plan, age, range, &mut out),
            Input::Tick => {}
        }
        self.check(now, range, &mut out);
        out
    }

    fn start(
        &mut self,
        now: Duration,
        plan: MotionPlan,
        age: Duration,
        range: Option<&TimedRange>,
        out: &mut Vec<Output>,
    ) {
        if plan.action == MotionAction::Stop {
            self.follow = None;
            self.halt(out);
            return;
        }
        if age > self.rules.command_ttl {
            let reason = "the command came too late".into();
            out.push(Output::Refused { action: plan.action, kind: RefusalKind::Late, reason });
            return;
        }
        if self.power_low {
            out.push(Output::Refused { action: plan.action, kind: RefusalKind::Power, reason: POWER_LOW.into() });
            return;
        }
        if (plan.action.drives() || plan.action == MotionAction::Follow)
            && let Some(reason) = sensor_fault(range)
        {
            self.follow = None;
            self.halt(out);
            out.push(Output::Refused { action: plan.action, kind: RefusalKind::Sensor, reason });
            return;
        }
        // Every other action ends follow mode: the latest command is the one obeyed.
        self.follow = None;
        match plan.action {
            MotionAction::SteerLeft => out.push(Output::Steer(SteerSide::Left)),
            MotionAction::SteerRight => out.push(Output::Steer(SteerSide::Right)),
            MotionAction::SteerCenter => out.push(Output::Steer(SteerSide::Centre)),
            MotionAction::Follow => {
                if let Some(reason) = plan.follow_target_cm.and_then(|target| self.rules.unfollowable(target)) {
                    out.push(Output::Refused { action: plan.action, kind: RefusalKind::Sensor, reason });
                    return;
                }
                self.halt(out);
                out.push(Output::Steer(SteerSide::Centre));
                let target_cm = plan
                    .follow_target_cm
                    .or_else(|| fresh_cm(now, range, &self.rules).map(|cm| self.rules.kept_distance(cm)));
                self.follow = Some(Follow { target_cm, last_pulse: None, until: now + self.rules.follow_max });
            }
            MotionAction::Forward | MotionAction::Backward | MotionAction::Left | MotionAction::Right => {
                let (command, side, default) = match plan.action {
                    MotionAction::Forward => (WheelCommand::Forward, SteerSide::Centre, self.rules.move_duration),
                    MotionAction::Backward => (WheelCommand::Backward, SteerSide::Centre, self.rules.move_duration),
                    MotionAction::Left => (WheelCommand::SpinLeft, SteerSide::Left, self.rules.turn_duration),
                    _ => (WheelCommand::SpinRight, SteerSide::Right, self.rules.turn_duration),
                };
                if command == WheelCommand::Forward {
                    // Judged at the speed the drive would have, as `check` will judge it the moment
                    // the wheels turn: never a drive started only to be stopped in the same step.
                    let obstacle =
                        self.approach.closing_cm_per_s() - if self.forward() { self.rules.cm_per_s } else { 0.0 };
                    if let Some((kind, reason)) = self.rules.forward_blocked(now, range, self.rules.cm_per_s, obstacle)
                    {
                        self.halt(out);
                        out.push(Output::Refused { action: plan.action, kind, reason });
                        return;
                    }
                }
                let stated = plan.duration_s.and_then(|s| Duration::try_from_secs_f64(s).ok());
                let limit =
                    if command == WheelCommand::Backward { self.rules.max_backward } else { self.rules.max_drive };
                let lease = stated.unwrap_or(default).min(limit);
                out.push(Output::Steer(side));
                self.drive_for(now, plan.action, command, lease, out);
            }
            // Handled before the match: a stop is never dropped.
            MotionAction::Stop => {}
        }
    }

    /// Lease ends, the interlock, and follow pulses.
    fn check(&mut self, now: Duration, range: Option<&TimedRange>, out: &mut Vec<Output>) {
        if self.power_low && (self.drive.is_some() || self.follow.is_some()) {
            let action = self.drive.map_or(MotionAction::Follow, |drive| drive.action);
            self.follow = None;
            self.halt(out);
            out.push(Output::Refused { action, kind: RefusalKind::Power, reason: POWER_LOW.into() });
            return;
        }
        if let Some(drive) = self.drive {
            if now >= drive.until {
                self.halt(out);
            } else if let Some(reason) = sensor_fault(range) {
                self.follow = None;
                self.halt(out);
                out.push(Output::Refused { action: drive.action, kind: RefusalKind::Sensor, reason });
                return;
            } else if drive.command == WheelCommand::Forward
                && let Some((kind, reason)) = self.forward_blocked(now, range)
            {
                self.halt(out);
                out.push(Output::Refused { action: drive.action, kind, reason });
            }
        }
        let Some(mut follow) = self.follow else { return };
        if now >= follow.until {
            self.follow = None;
            self.halt(out);
            return;
        }
        if self.drive.is_some() {
            return;
        }
        // Hold still unless the person is measured, fresh and in range.
        let Some(cm) = fresh_cm(now, range, &self.rules) else { return };
        let Some(target) = follow.target_cm else {
            follow.target_cm = Some(self.rules.kept_distance(cm));
            self.follow = Some(follow);
            return;
        };
        let error = cm - target;
        let replanned = follow.last_pulse.is_none_or(|at| now.saturating_sub(at) >= self.rules.follow_replan);
        if error.abs() <= self.rules.follow_tolerance_cm || !replanned {
            return;
        }
        let (action, command) = if error > 0.0 {
            (MotionAction::Forward, WheelCommand::Forward)
        } else {
            (MotionAction::Backward, WheelCommand::Backward)
        };
        if command == WheelCommand::Forward && self.forward_blocked(now, range).is_some() {
            return;
        }
        follow.last_pulse = Some(now);
        self.follow = Some(follow);
        let pulse = if command == WheelCommand::Backward {
            self.rules.follow_pulse.min(self.rules.max_backward)
        } else {
            self.rules.follow_pulse
        };
        self.drive_for(now, action, command, pulse, out);
    }

    fn drive_for(
        &mut self,
        now: Duration,
        action: MotionAction,
        command: WheelCommand,
        lease: Duration,
        out: &mut Vec<Output>,
    ) {
        if lease.is_zero() {
            self.halt(out);
            return;
        }
        if self.drive.map(|drive| drive.command) != Some(command) {
            out.push(Output::Wheels(command));
        }
        self.drive = Some(Drive { action, command, until: now + lease });
    }

    fn halt(&mut self, out: &mut Vec<Output>) {
        if self.drive.take().is_some() {
            out.push(Output::Wheels(WheelCommand::Stop));
        }
    }
}

/// A faulty range finder stops all driving, not only forward: the robot is in its "no motion" mode
/// until the sensor measures again (steering and stopping stay allowed).
fn sensor_fault(range: Option<&TimedRange>) -> Option<String> {
    match range.map(|range| &range.reading) {
        Some(RangeReading::Fault { .. }) => Some("my distance sensor is not working".into()),
        _ => None,
    }
}

/// Distances measured over the last two sensor periods.
#[derive(Clone, Debug, Default)]
struct Approach {
    recent: std::collections::VecDeque<(Duration, f64)>,
}

impl Approach {
    const KEPT: usize = 3;

    fn observe(&mut self, range: Option<&TimedRange>) {
        let Some(range) = range else { return };
        if self.recent.back().is_some_and(|(at, _)| *at == range.at) {
            return;
        }
        match range.reading {
            RangeReading::Measured { cm } => {
                if self.recent.len() == Self::KEPT {
                    self.recent.pop_front();
                }
                self.recent.push_back((range.at, f64::from(cm)));
            }
            RangeReading::BeyondRange { .. } | RangeReading::Fault { .. } => self.recent.clear(),
        }
    }

    /// How fast the gap shrinks, cm/s (0 without two readings).
    fn closing_cm_per_s(&self) -> f64 {
        match (self.recent.front(), self.recent.back()) {
            (Some((first_at, first)), Some((last_at, last))) if last_at > first_at => {
                (first - last) / (*last_at - *first_at).as_secs_f64()
            }
            _ => 0.0,
        }
    }
}

/// The measured distance, if the reading is fresh and an echo came back within range.
fn fresh_cm(now: Duration, range: Option<&TimedRange>, rules: &MotionRules) -> Option<f64> {
    let range = range?;
    if now.saturating_sub(range.at) > rules.stale_after {
        return None;
    }
    match range.reading {
        RangeReading::Measured { cm } => Some(f64::from(cm)),
        RangeReading::BeyondRange { .. } | RangeReading::Fault { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: fn(u64) -> Duration = Duration::from_millis;

    fn rules() -> MotionRules {
        MotionRules {
            move_duration: MS(800),
            turn_duration: MS(600),
            max_drive: Duration::from_secs(5),
            max_backward: Duration::from_secs(1),
            max_follow_cm: 300.0,
            command_ttl: MS(500),
            stop_distance_cm: 20.0,
            cm_per_s: 25.0,
            sensor_period: MS(100),
            stale_after: MS(300),
            follow_tolerance_cm: 5.0,
            follow_pulse: MS(500),
            follow_replan: MS(500),
            follow_max: Duration::from_secs(60),
        }
    }

    fn plan(action: MotionAction, duration_s: Option<f64>) -> Input {
        Input::Plan { plan: MotionPlan { action, duration_s, follow_target_cm: None }, age: Duration::ZERO }
    }

    fn at(cm: f32, ms: u64) -> TimedRange {
        TimedRange { reading: RangeReading::Measured { cm }, at: MS(ms) }
    }

    fn wheels(out: &[Output]) -> Vec<WheelCommand> {
        out.iter().filter_map(|o| if let Output::Wheels(c) = o { Some(*c) } else { None }).collect()
    }

    #[test]
    fn nothing_moves_under_voltage_and_a_drive_under_way_stops() {
        let mut core = MotionCore::new(rules());
        let clear = at(200.0, 0);
        core.set_power_low(true);
        let out = core.step(MS(0), plan(MotionAction::Backward, Some(1.0)), Some(&clear));
        assert!(wheels(&out).is_empty());
        assert!(matches!(&out[..], [Output::Refused { kind: RefusalKind::Power, .. }]), "{out:?}");
        assert!(matches!(
            core.step(MS(0), plan(MotionAction::SteerLeft, None), Some(&clear))[..],
            [Output::Refused { .. }]
        ));
        // A stop is always obeyed.
        assert!(
            !core
                .step(MS(0), plan(MotionAction::Stop, None), Some(&clear))
                .iter()
                .any(|o| matches!(o, Output::Refused { .. }))
        );

        core.set_power_low(false);
        let out = core.step(MS(10), plan(MotionAction::Forward, Some(2.0)), Some(&at(200.0, 10)));
        assert_eq!(wheels(&out), [WheelCommand::Forward]);
        core.set_power_low(true);
        let out = core.step(MS(50), Input::Tick, Some(&at(200.0, 50)));
        assert_eq!(wheels(&out), [WheelCommand::Stop], "the supply sagged mid-drive");
        assert!(out.iter().any(|o| matches!(o, Output::Refused { kind: RefusalKind::Power, .. })));
        assert!(!core.driving());
    }

    #[test]
    fn the_forward_limit_adds_one_sensor_period_of_travel() {
        assert!((rules().forward_limit_cm(0.0) - 22.5).abs() < 1e-9);
        assert!((rules().forward_limit_cm(40.0) - 30.5).abs() < 1e-9, "an approaching obstacle widens the margin");
    }

    #[test]
    fn a_forward_drive_lasts_its_lease() {
        let mut core = MotionCore::new(rules());
        let out = core.step(MS(0), plan(MotionAction::Forward, None), Some(&at(100.0, 0)));
        assert_eq!(wheels(&out), [WheelCommand::Forward]);
        assert!(out.contains(&Output::Steer(SteerSide::Centre)), "forward centres the steering");
        assert_eq!(core.next_deadline(Some(&at(100.0, 700))), Some(MS(800)), "far and fresh: the lease ends first");
        assert!(wheels(&core.step(MS(799), Input::Tick, Some(&at(100.0, 700)))).is_empty());
        assert_eq!(wheels(&core.step(MS(800), Input::Tick, Some(&at(100.0, 800)))), [WheelCommand::Stop]);
        assert!(!core.driving());
    }

    #[test]
    fn stated_durations_are_capped_and_turns_default_shorter() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Right, Some(100.0)), None);
        assert_eq!(core.next_deadline(None), Some(Duration::from_secs(5)));
        let out = core.step(MS(0), plan(MotionAction::Left, None), None);
        assert_eq!(wheels(&out), [WheelCommand::SpinLeft]);
        assert!(out.contains(&Output::Steer(SteerSide::Left)));
        assert_eq!(core.next_deadline(None), Some(MS(600)));
    }

    #[test]
    fn a_late_plan_is_dropped_but_a_late_stop_still_stops() {
        let mut core = MotionCore::new(rules());
        let late = Input::Plan {
            plan: MotionPlan { action: MotionAction::Backward, duration_s: None, follow_target_cm: None },
            age: MS(501),
        };
        let out = core.step(MS(0), late, None);
        assert!(wheels(&out).is_empty() && matches!(out[0], Output::Refused { .. }));
        core.step(MS(0), plan(MotionAction::Backward, None), None);
        let late_stop = Input::Plan { plan: MotionPlan::stop(), age: Duration::from_secs(9) };
        assert_eq!(wheels(&core.step(MS(10), late_stop, None)), [WheelCommand::Stop]);
    }

    #[test]
    fn forward_is_refused_near_an_obstacle_or_stale_but_backward_is_not() {
        let cases = [
            (Some(at(22.5, 1000)), "there is something 22 cm ahead"),
            (Some(at(100.0, 0)), "my distance reading is too old"),
            (None, "I have no distance reading"),
            // A NaN distance once let forward motion through: every comparison with it is false.
            (Some(at(f32::NAN, 1000)), "my distance reading is not a number"),
            (Some(at(f32::INFINITY, 1000)), "my distance reading is not a number"),
        ];
        for (range, reason) in cases {
            let mut core = MotionCore::new(rules());
            let out = core.step(MS(1000), plan(MotionAction::Forward, None), range.as_ref());
            let kind = if reason.contains("cm ahead") { RefusalKind::Obstacle } else { RefusalKind::Sensor };
            assert_eq!(out, [Output::Refused { action: MotionAction::Forward, kind, reason: reason.into() }]);
            let out = core.step(MS(1000), plan(MotionAction::Backward, None), range.as_ref());
            assert_eq!(wheels(&out), [WheelCommand::Backward], "backing away is always allowed");
        }
    }

    /// Decided: spinning in place stays allowed however close the obstacle is. The wheels turn
    /// opposite ways, so the robot turns within its own footprint and travels towards nothing; it
    /// is how a robot stuck facing a wall gets away (with backing off, capped at `max_backward`).
    #[test]
    fn spinning_in_place_is_allowed_right_next_to_an_obstacle() {
        for (action, command) in
            [(MotionAction::Left, WheelCommand::SpinLeft), (MotionAction::Right, WheelCommand::SpinRight)]
        {
            let mut core = MotionCore::new(rules());
            let out = core.step(MS(1000), plan(action, None), Some(&at(5.0, 1000)));
            assert_eq!(wheels(&out), [command], "{action:?} at 5 cm");
            assert!(core.step(MS(1100), Input::Tick, Some(&at(5.0, 1100))).is_empty(), "not stopped by the interlock");
        }
    }

    /// A faulty range finder is the "no motion" mode: no drive in any direction, no follow, and a
    /// drive under way stops; steering and stopping still work, and a good reading ends it.
    #[test]
    fn a_faulty_range_finder_refuses_every_drive_but_steering_and_stop() {
        let fault = TimedRange { reading: RangeReading::Fault { reason: "no echo".into() }, at: MS(1000) };
        let reason = "my distance sensor is not working";
        for action in [MotionAction::Forward, MotionAction::Backward, MotionAction::Left, MotionAction::Follow] {
            let mut core = MotionCore::new(rules());
            let out = core.step(MS(1000), plan(action, None), Some(&fault));
            assert_eq!(out, [Output::Refused { action, kind: RefusalKind::Sensor, reason: reason.into() }], "{action}");
            assert!(!core.driving() && !core.following());
        }
        let mut core = MotionCore::new(rules());
        assert_eq!(
            core.step(MS(1000), plan(MotionAction::SteerLeft, None), Some(&fault)),
            [Output::Steer(SteerSide::Left)]
        );
        core.step(MS(1000), plan(MotionAction::Backward, None), Some(&at(100.0, 1000)));
        assert!(core.driving());
        let out = core.step(MS(1100), Input::Tick, Some(&TimedRange { at: MS(1100), ..fault.clone() }));
        assert_eq!(wheels(&out), [WheelCommand::Stop], "a drive under way stops when the sensor fails");
        let out = core.step(MS(1200), plan(MotionAction::Backward, None), Some(&at(100.0, 1200)));
        assert_eq!(wheels(&out), [WheelCommand::Backward], "a good reading ends the no-motion mode");
    }

    #[test]
    fn a_closing_obstacle_stops_a_forward_drive() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(25.0, 0)));
        assert!(core.step(MS(100), Input::Tick, Some(&at(23.0, 100))).is_empty());
        let out = core.step(MS(200), Input::Tick, Some(&at(22.0, 200)));
        assert_eq!(wheels(&out), [WheelCommand::Stop]);
        assert!(
            matches!(&out[1], Output::Refused { action: MotionAction::Forward, kind: RefusalKind::Obstacle, reason } if reason.contains("22 cm"))
        );
    }

    #[test]
    fn an_obstacle_coming_at_the_robot_is_stopped_for_earlier() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(100.0, 0)));
        // The gap shrinks 8 cm per 100 ms: 2.5 from the robot, 5.5 from the obstacle (55 cm/s), so the
        // limit is 22.5 + 2 × 0.1 s × 55 cm/s = 33.5 cm.
        for (step, cm) in (1..).zip((36..=92).rev().step_by(8)) {
            assert!(core.step(MS(step * 100), Input::Tick, Some(&at(cm as f32, step * 100))).is_empty(), "{cm} cm");
        }
        let out = core.step(MS(900), Input::Tick, Some(&at(28.0, 900)));
        assert_eq!(wheels(&out), [WheelCommand::Stop], "a still obstacle would only stop at 22.5 cm");
    }

    #[test]
    fn between_readings_the_gap_is_predicted() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(30.0, 0)));
        // No new reading (a dropped echo): after 250 ms at 25 cm/s the gap is about 23.75 cm.
        assert!(core.step(MS(250), Input::Tick, Some(&at(30.0, 0))).is_empty());
        let out = core.step(MS(300), Input::Tick, Some(&at(30.0, 0)));
        assert_eq!(wheels(&out), [WheelCommand::Stop], "30 − 7.5 = 22.5 cm: at the limit");
    }

    /// Found replaying a real-time run: standing 23 cm from a wall with a 90 ms old reading, a
    /// forward plan was started (own speed 0) and stopped in the same step (own speed 25 cm/s): a
    /// wheel pulse, a steering move and "moving" for 2 ms. It is refused up front now.
    #[test]
    fn a_forward_plan_the_interlock_would_stop_at_once_is_refused_without_a_pulse() {
        let mut core = MotionCore::new(rules());
        let reading = at(23.5, 0);
        let out = core.step(MS(90), plan(MotionAction::Forward, None), Some(&reading));
        assert!(
            matches!(&out[..], [Output::Refused { kind: RefusalKind::Obstacle, .. }]),
            "23.5 − 25 × 0.09 = 21.25 cm ahead once moving: {out:?}"
        );
        assert!(!core.driving());
        let room = core.step(MS(90), plan(MotionAction::Forward, None), Some(&at(26.0, 0)));
        assert_eq!(wheels(&room), [WheelCommand::Forward], "26 − 2.25 = 23.75 cm: room to start");
    }

    #[test]
    fn the_loop_is_woken_the_millisecond_the_predicted_gap_reaches_the_limit() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(26.0, 0)));
        // 3.5 cm above the 22.5 cm limit at 25 cm/s: 140 ms, not the loop's next period.
        let deadline = core.next_deadline(Some(&at(26.0, 0))).expect("driving");
        assert_eq!(deadline, MS(141));
        assert!(core.step(MS(139), Input::Tick, Some(&at(26.0, 0))).is_empty());
        assert_eq!(wheels(&core.step(deadline, Input::Tick, Some(&at(26.0, 0)))), [WheelCommand::Stop]);
    }

    proptest::proptest! {
        #[test]
        fn the_interlock_deadline_is_never_late_and_never_early(
            cm in 0.0f32..400.0,
            reading_ms in 0u64..10_000,
            own in 1.0f64..60.0,
            obstacle in -20.0f64..60.0,
        ) {
            let rules = rules();
            let reading = at(cm, reading_ms);
            let deadline = rules.forward_check_at(Some(&reading), own, obstacle).expect("a measured reading");
            proptest::prop_assert!(rules.forward_blocked(deadline, Some(&reading), own, obstacle).is_some());
            if let Some(before) = deadline.checked_sub(MS(2)).filter(|before| *before >= reading.at) {
                proptest::prop_assert!(rules.forward_blocked(before, Some(&reading), own, obstacle).is_none());
            }
        }
    }

    proptest::proptest! {
        /// R2: a forward drive with room to spare is never stopped early, however the sensor's and
        /// the loop's periods jitter (±30 %) and the readings are noisy (±1 cm). The loop wakes on
        /// its jittered tick, on each reading and at the interlock's deadline, as the actor does.
        #[test]
        fn jitter_of_the_sensor_and_the_loop_never_stops_a_drive_with_room(
            seconds in 0.5f64..4.0,
            spare_cm in 0.0f64..150.0,
            sensor in proptest::collection::vec(0.7f64..1.3, 64),
            ticks in proptest::collection::vec(0.7f64..1.3, 128),
            noise in proptest::collection::vec(-1.0f64..1.0, 64),
        ) {
            let rules = rules();
            // At the lease's end the gap is still 3.5 cm above the 22.5 cm limit, plus the spare.
            let start_cm = rules.forward_limit_cm(0.0) + 3.5 + rules.cm_per_s * seconds + spare_cm;
            let gap_at = |t: Duration| start_cm - rules.cm_per_s * t.as_secs_f64().min(seconds);
            let jittered = |period: Duration, factor: f64| period.mul_f64(factor);
            let mut core = MotionCore::new(rules);
            let mut reading = TimedRange { reading: RangeReading::Measured { cm: start_cm as f32 }, at: MS(0) };
            let started = core.step(MS(0), plan(MotionAction::Forward, Some(seconds)), Some(&reading));
            proptest::prop_assert_eq!(wheels(&started), [WheelCommand::Forward]);
            let (mut next_reading, mut next_tick) = (jittered(rules.sensor_period, sensor[0]), jittered(MS(50), ticks[0]));
            let (mut readings, mut tick_count) = (1, 1);
            let end = Duration::from_secs_f64(seconds);
            while core.driving() {
                let deadline = core.next_deadline(Some(&reading)).unwrap_or(Duration::MAX);
                let now = next_reading.min(next_tick).min(deadline);
                if now == next_reading {
                    let cm = gap_at(now) + noise[readings % noise.len()];
                    reading = TimedRange { reading: RangeReading::Measured { cm: cm as f32 }, at: now };
                    next_reading += jittered(rules.sensor_period, sensor[readings % sensor.len()]);
                    readings += 1;
                }
                if now == next_tick {
                    next_tick += jittered(MS(50), ticks[tick_count % ticks.len()]);
                    tick_count += 1;
                }
                let out = core.step(now, Input::Tick, Some(&reading));
                let refused = out.iter().find(|output| matches!(output, Output::Refused { .. }));
                proptest::prop_assert!(refused.is_none(), "at {now:?} of {end:?}: {refused:?}");
                if wheels(&out).contains(&WheelCommand::Stop) {
                    proptest::prop_assert!(now >= end, "stopped at {now:?}, {:.1} cm ahead, before {end:?}", gap_at(now));
                }
            }
        }
    }

    #[test]
    fn without_new_readings_the_loop_is_woken_when_the_last_one_goes_stale() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(200.0, 0)));
        assert_eq!(core.next_deadline(Some(&at(200.0, 0))), Some(MS(301)));
        let beyond = TimedRange { reading: RangeReading::BeyondRange { max_cm: 300.0 }, at: MS(100) };
        assert_eq!(core.next_deadline(Some(&beyond)), Some(MS(401)), "nothing in range goes stale too");
    }

    #[test]
    fn a_range_that_goes_stale_stops_a_forward_drive() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Forward, Some(3.0)), Some(&at(200.0, 0)));
        assert!(core.step(MS(300), Input::Tick, Some(&at(200.0, 0))).is_empty(), "300 ms old is still fresh");
        assert_eq!(wheels(&core.step(MS(301), Input::Tick, Some(&at(200.0, 0)))), [WheelCommand::Stop]);
    }

    #[test]
    fn a_stop_request_ends_drives_and_follow_mode() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Follow, None), Some(&at(80.0, 0)));
        assert!(core.following());
        core.step(MS(0), Input::Stop(StopReason::Command), Some(&at(80.0, 0)));
        assert!(!core.following() && !core.driving());
    }

    #[test]
    fn follow_keeps_the_distance_with_pulses_and_replans() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Follow, None), Some(&at(80.0, 0)));
        // Within tolerance: nothing.
        assert!(wheels(&core.step(MS(100), Input::Tick, Some(&at(84.0, 100)))).is_empty());
        // The person walked away: a forward pulse of 500 ms.
        assert_eq!(wheels(&core.step(MS(200), Input::Tick, Some(&at(100.0, 200)))), [WheelCommand::Forward]);
        assert_eq!(core.next_deadline(Some(&at(100.0, 600))), Some(MS(700)));
        assert_eq!(
            wheels(&core.step(MS(700), Input::Tick, Some(&at(90.0, 700)))),
            [WheelCommand::Stop, WheelCommand::Forward],
            "the pulse ends; 500 ms since the last pulse, so it re-plans at once"
        );
        // Too close: back off.
        assert_eq!(
            wheels(&core.step(MS(1200), Input::Tick, Some(&at(60.0, 1200)))),
            [WheelCommand::Stop, WheelCommand::Backward]
        );
    }

    #[test]
    fn follow_holds_still_when_the_person_is_lost_and_never_drives_into_them() {
        let mut core = MotionCore::new(rules());
        core.step(MS(0), plan(MotionAction::Follow, None), Some(&at(80.0, 0)));
        let beyond = TimedRange { reading: RangeReading::BeyondRange { max_cm: 300.0 }, at: MS(600) };
        assert!(wheels(&core.step(MS(600), Input::Tick, Some(&beyond))).is_empty(), "the original drove forward here");
        let fault = TimedRange { reading: RangeReading::Fault { reason: "no echo".into() }, at: MS(700) };
        assert!(
            wheels(&core.step(MS(700), Input::Tick, Some(&fault))).is_empty(),
            "the original drove backward on 0.0"
        );
        // Someone closer than the stop limit: the robot keeps the limit, backing off in short steps.
        let mut close = MotionCore::new(MotionRules { stop_distance_cm: 50.0, ..rules() });
        let out = close.step(MS(0), plan(MotionAction::Follow, None), Some(&at(40.0, 0)));
        assert_eq!(wheels(&out), [WheelCommand::Backward]);
        assert!(close.driving() && close.next_deadline(Some(&at(40.0, 0))) == Some(MS(500)));
    }

    fn follow_at(target_cm: f64) -> Input {
        let plan = MotionPlan { action: MotionAction::Follow, duration_s: None, follow_target_cm: Some(target_cm) };
        Input::Plan { plan, age: Duration::ZERO }
    }

    #[test]
    fn follow_targets_beyond_the_sensor_or_inside_the_stop_limit_are_refused_aloud() {
        for target in [5_000.0, f64::INFINITY, f64::NAN, 10.0, 22.0] {
            let mut core = MotionCore::new(rules());
            let out = core.step(MS(0), follow_at(target), Some(&at(100.0, 0)));
            assert!(
                matches!(&out[..], [Output::Refused { kind: RefusalKind::Sensor, reason, .. }]
                    if reason == "I can only follow at 23 to 300 centimetres"),
                "{target}: {out:?}"
            );
            assert!(!core.following());
            assert!(wheels(&core.step(MS(600), Input::Tick, Some(&at(30.0, 600)))).is_empty(), "{target}: no pulse");
        }
        for target in [23.0, 150.0, 300.0] {
            let mut core = MotionCore::new(rules());
            core.step(MS(0), follow_at(target), Some(&at(100.0, 0)));
            assert!(core.following(), "{target} cm is followable");
        }
    }

    #[test]
    fn backward_drives_and_follow_steps_back_are_capped_at_max_backward() {
        let mut core = MotionCore::new(rules());
        let clear = at(200.0, 0);
        assert_eq!(
            wheels(&core.step(MS(0), plan(MotionAction::Backward, Some(5.0)), Some(&clear))),
            [WheelCommand::Backward]
        );
        assert_eq!(
            core.next_deadline(Some(&clear)),
            Some(Duration::from_secs(1)),
            "5 s asked, 1 s driven: nothing sees behind"
        );
        let mut core = MotionCore::new(MotionRules { max_backward: MS(200), ..rules() });
        core.step(MS(0), follow_at(100.0), Some(&at(100.0, 0)));
        assert_eq!(wheels(&core.step(MS(100), Input::Tick, Some(&at(60.0, 100)))), [WheelCommand::Backward]);
        assert_eq!(core.next_deadline(Some(&at(60.0, 100))), Some(MS(300)), "a short step back, not a 500 ms pulse");
        assert_eq!(
            wheels(&core.step(MS(1000), Input::Tick, Some(&at(140.0, 1000)))),
            [WheelCommand::Stop, WheelCommand::Forward],
            "forward pulses keep their length"
        );
        assert_eq!(core.next_deadline(Some(&at(140.0, 1400))), Some(MS(1500)));
    }

    #[test]
    fn follow_ends_after_its_maximum() {
        let mut core = MotionCore::new(MotionRules { follow_max: Duration::from_secs(2), ..rules() });
        core.step(MS(0), plan(MotionAction::Follow, None), Some(&at(80.0, 0)));
        core.step(MS(1999), Input::Tick, Some(&at(80.0, 1999)));
        assert!(core.following());
        core.step(MS(2000), Input::Tick, Some(&at(80.0, 2000)));
        assert!(!core.following());
    }

    #[test]
    fn steering_moves_without_driving() {
        let mut core = MotionCore::new(rules());
        assert_eq!(core.step(MS(0), plan(MotionAction::SteerRight, None), None), [Output::Steer(SteerSide::Right)]);
        assert!(!core.driving());
    }

    #[test]
    fn a_zero_duration_is_an_immediate_stop() {
        let mut core = MotionCore::new(rules());
        let out = core.step(MS(0), plan(MotionAction::Backward, Some(0.0)), None);
        assert!(wheels(&out).is_empty() && !core.driving());
    }
}
