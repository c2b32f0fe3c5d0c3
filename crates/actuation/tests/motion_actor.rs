//! The motion child under paused time: the real drivers on simulated pins, the real bus.

use std::sync::Arc;
use std::time::Duration;

use botronka_actuation::{
    L298nWheels, MotionDevices, MotionError, MotionRules, MotionSettings, StepperSteering, plan_channel, run_motion,
};
use botronka_bus::config::Seconds;
use botronka_bus::motion::{Grammar, parse_motion};
use botronka_bus::policy::{AuthorizedMotion, MotionPolicy, Requester, authorize};
use botronka_bus::{ActorContext, Event, RangeReading, RefusalKind, Source, StopReason, Trust, TurnId};
use botronka_hal::sim::{SimConfig, SimPin, SimWorld};
use botronka_hal::{Described, HalError, SteerSide, Steering, WheelCommand, WheelPins};
use botronka_testkit::test_bus;
use tokio::time::{Instant, advance, sleep};
use tokio_util::sync::CancellationToken;

const MS: fn(u64) -> Duration = Duration::from_millis;
const WIRING: WheelPins = WheelPins { in1: 5, in2: 6, in3: 13, in4: 19 };

fn settings() -> MotionSettings {
    MotionSettings {
        rules: MotionRules {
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
        },
        loop_period: MS(50),
        deadman: MS(200),
        step_delay: MS(10),
        release_after: Duration::from_secs(2),
    }
}

struct Rig {
    bus: botronka_bus::Bus,
    world: Arc<SimWorld>,
    plans: tokio::sync::mpsc::Sender<AuthorizedMotion>,
    shutdown: CancellationToken,
    tap: std::sync::mpsc::Receiver<Arc<botronka_bus::Envelope>>,
}

fn rig() -> Rig {
    rig_steering(None).0
}

/// The rig with `steering` (`None`: the stepper on simulated pins), and the motion child's end.
fn rig_steering(steering: Option<Box<dyn Steering>>) -> (Rig, tokio::task::JoinHandle<Result<(), MotionError>>) {
    let bus = test_bus();
    let tap = bus.tap();
    let config = SimConfig {
        sensor_noise_cm: 0.0,
        sensor_drop_rate: 0.0,
        stop_latency_s: Seconds::new(0.0),
        ..SimConfig::default()
    };
    let world = Arc::new(SimWorld::new(bus.started(), config, WIRING, Vec::new()));
    let pin = |number| SimPin::new(Arc::clone(&world), number);
    let devices = MotionDevices {
        wheels: Box::new(L298nWheels::new(pin(5), pin(6), pin(13), pin(19)).expect("wheels")),
        steering: steering.unwrap_or_else(|| {
            Box::new(StepperSteering::new(pin(12), pin(20), pin(16), pin(21), false, 50).expect("steering"))
        }),
    };
    let (plans, receiver) = plan_channel();
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    let motion = tokio::spawn(async move { run_motion(ctx, &settings(), devices, receiver).await });
    (Rig { bus, world, plans, shutdown, tap }, motion)
}

fn allowed(text: &str) -> AuthorizedMotion {
    allowed_in(text, None)
}

fn allowed_in(text: &str, turn: Option<TurnId>) -> AuthorizedMotion {
    let plan = parse_motion(text, &Grammar::default()).expect("motion");
    authorize(plan, Trust::Unknown, &Requester::alone(Some("anna".into()), Trust::Owner), MotionPolicy::default(), turn)
        .expect("allowed")
}

/// Publishes a clear path every sensor period, as the range child would.
fn clear_path(bus: &botronka_bus::Bus) -> tokio::task::JoinHandle<()> {
    let bus = bus.clone();
    tokio::spawn(async move {
        let mut ticks = tokio::time::interval(MS(100));
        loop {
            ticks.tick().await;
            bus.publish(
                Source::Range,
                Event::DistanceMeasured { reading: RangeReading::BeyondRange { max_cm: 300.0 } },
            );
        }
    })
}

/// (time, moving) of every MotionChanged so far.
fn motion_changes(rig: &Rig) -> Vec<(Duration, bool)> {
    rig.tap
        .try_iter()
        .filter_map(|e| match e.event {
            Event::MotionChanged { moving } => Some((e.since_start(), moving)),
            _ => None,
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn a_drive_lasts_exactly_its_lease() {
    let rig = rig();
    let _range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for two seconds")).await.expect("sent");
    sleep(Duration::from_secs(3)).await;
    let commands = rig.world.wheel_log();
    let forward = commands.iter().find(|(_, c)| *c == WheelCommand::Forward).expect("drove").0;
    let stop = commands.iter().rev().find(|(_, c)| *c == WheelCommand::Stop).expect("stopped").0;
    assert_eq!(stop - forward, Duration::from_secs(2));
    let changes = motion_changes(&rig);
    assert_eq!(changes.first().map(|c| c.1), Some(true));
    assert_eq!(changes.last().map(|c| c.1), Some(false));
    rig.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_stated_duration_never_exceeds_max_drive_nor_backward_max_backward() {
    for (said, moved, drove) in [
        ("turn left for a hundred seconds", WheelCommand::SpinLeft, Duration::from_secs(5)),
        ("go back for a hundred seconds", WheelCommand::Backward, Duration::from_secs(1)),
    ] {
        let rig = rig();
        let _range = clear_path(&rig.bus);
        sleep(MS(1)).await;
        rig.plans.send(allowed(said)).await.expect("sent");
        sleep(Duration::from_secs(10)).await;
        let commands = rig.world.wheel_log();
        let start = commands.iter().find(|(_, c)| *c == moved).expect("drove").0;
        let stop = commands.iter().rev().find(|(_, c)| *c == WheelCommand::Stop).expect("stopped").0;
        assert_eq!(stop - start, drove, "{said}");
    }
}

#[tokio::test(start_paused = true)]
async fn a_plan_older_than_its_ttl_is_dropped() {
    let rig = rig();
    let _range = clear_path(&rig.bus);
    let late = allowed("go back");
    advance(MS(501)).await;
    rig.plans.send(late).await.expect("sent");
    sleep(Duration::from_secs(2)).await;
    assert!(!rig.world.wheel_log().iter().any(|(_, c)| *c == WheelCommand::Backward), "never moved");
    let refused: Vec<_> = rig
        .tap
        .try_iter()
        .filter(|e| matches!(e.event, Event::MotionRefused { kind: RefusalKind::Late, .. }))
        .collect();
    assert_eq!(refused.len(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_stale_range_stops_forward_within_a_loop_period_of_going_stale() {
    let rig = rig();
    let range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for four seconds")).await.expect("sent");
    sleep(MS(1000)).await;
    range.abort();
    let last_reading = rig.bus.snapshot().range.expect("a reading").at;
    sleep(Duration::from_secs(2)).await;
    let stop = rig.world.wheel_log().iter().rev().find(|(_, c)| *c == WheelCommand::Stop).expect("stopped").0;
    let silent = stop - last_reading;
    assert!(silent > MS(300) && silent <= MS(350), "stopped {silent:?} after the last reading");
    assert!(rig.tap.try_iter().any(|e| matches!(e.event, Event::MotionRefused { kind: RefusalKind::Sensor, .. })));
}

#[tokio::test(start_paused = true)]
async fn a_stop_request_from_anyone_stops_at_once() {
    let rig = rig();
    let _range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for four seconds")).await.expect("sent");
    sleep(MS(1000)).await;
    let asked = Instant::now();
    rig.bus.publish(Source::Console, Event::Stop { reason: StopReason::Command });
    sleep(MS(100)).await;
    let stop = rig.world.wheel_log().iter().rev().find(|(_, c)| *c == WheelCommand::Stop).expect("stopped").0;
    assert_eq!(rig.bus.started() + stop, asked, "stopped in the same instant");
}

#[tokio::test(start_paused = true)]
async fn an_obstacle_reading_stops_forward_in_the_same_instant() {
    let rig = rig();
    let _range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for four seconds")).await.expect("sent");
    sleep(MS(1000)).await;
    let seen = Instant::now();
    rig.bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 22.0 } });
    sleep(MS(10)).await;
    let stop = rig.world.wheel_log().iter().rev().find(|(_, c)| *c == WheelCommand::Stop).expect("stopped").0;
    assert_eq!(rig.bus.started() + stop, seen);
}

#[tokio::test(start_paused = true)]
async fn shutdown_stops_the_wheels() {
    let rig = rig();
    let _range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for four seconds")).await.expect("sent");
    sleep(MS(500)).await;
    rig.shutdown.cancel();
    sleep(MS(10)).await;
    assert_eq!(rig.world.wheel_log().last().map(|c| c.1), Some(WheelCommand::Stop));
    assert!(!rig.world.pin(5) && !rig.world.pin(13));
}

/// Steering centred at the start, whose coils cannot be switched once it is asked to steer left.
struct JammedSteering;

impl Steering for JammedSteering {
    fn step_towards(&mut self, side: SteerSide) -> Result<bool, HalError> {
        match side {
            SteerSide::Left => {
                Err(HalError::Pin { device: "stepper", pin: "coil A", source: Described::of(&"jammed") })
            }
            _ => Ok(false),
        }
    }

    fn release(&mut self) -> Result<(), HalError> {
        Ok(())
    }
}

#[tokio::test(start_paused = true)]
async fn a_steering_pin_that_fails_ends_the_child_naming_the_steering_with_the_wheels_stopped() {
    let (rig, motion) = rig_steering(Some(Box::new(JammedSteering)));
    let _range = clear_path(&rig.bus);
    sleep(MS(1)).await;
    rig.plans.send(allowed("move forward for four seconds")).await.expect("sent");
    sleep(MS(500)).await;
    assert_eq!(rig.world.wheel_log().last().map(|c| c.1), Some(WheelCommand::Forward), "driving");
    rig.plans.send(allowed("steer left")).await.expect("sent");
    let error = motion.await.expect("no panic").expect_err("the steering failed");
    assert!(matches!(error, MotionError::Steering(_)), "{error:?}");
    assert!(error.to_string().starts_with("steering: stepper: cannot switch coil A"), "{error}");
    assert_eq!(rig.world.wheel_log().last().map(|c| c.1), Some(WheelCommand::Stop));
}

/// A steering move is motion like a drive: `MotionChanged` on and off around its 50 steps, so the
/// state store knows the robot moves, as it does during a drive.
#[tokio::test(start_paused = true)]
async fn a_steering_move_is_reported_as_motion_for_its_half_second() {
    let rig = rig();
    sleep(MS(1)).await;
    rig.plans.send(allowed("steer left")).await.expect("sent");
    sleep(Duration::from_secs(1)).await;
    let changes = motion_changes(&rig);
    // 50 steps of 10 ms: moving for half a second.
    assert_eq!(changes.len(), 2, "{changes:?}");
    assert_eq!(changes[1].0 - changes[0].0, MS(500));
}

/// The stepper holds the steering energised after its last step, then releases its coils
/// `release_after` (2 s) later, so they do not heat while nothing steers.
#[tokio::test(start_paused = true)]
async fn the_steering_coils_are_released_two_seconds_after_the_last_step() {
    let rig = rig();
    sleep(MS(1)).await;
    rig.plans.send(allowed("steer left")).await.expect("sent");
    let energised = |world: &SimWorld| [12, 20, 16, 21].into_iter().any(|pin| world.pin(pin));
    sleep(Duration::from_secs(1)).await;
    let changes = motion_changes(&rig);
    let (last_step, _) = *changes.last().expect("steering stopped");
    let released_at = last_step + Duration::from_secs(2);
    tokio::time::sleep_until(rig.bus.started() + released_at - MS(20)).await;
    assert!(energised(&rig.world), "held energised until release_after");
    tokio::time::sleep_until(rig.bus.started() + released_at + MS(20)).await;
    assert!(!energised(&rig.world), "released two seconds after the last step");
}

/// Actuation answers each plan in the plan's turn, so the agent can say what happens; with the
/// range finder faulty every drive is refused (the "no motion" mode) and nothing turns.
#[tokio::test(start_paused = true)]
async fn plans_are_answered_in_their_turn_and_a_faulty_range_finder_refuses_every_drive() {
    let rig = rig();
    let clear = clear_path(&rig.bus);
    sleep(MS(1)).await;
    let in_turn = |turn: TurnId| -> Vec<Event> {
        rig.tap.try_iter().filter(|e| e.turn == Some(turn)).map(|e| e.event.clone()).collect()
    };
    let turn = rig.bus.next_turn();
    rig.plans.send(allowed_in("go back for one second", Some(turn))).await.expect("sent");
    sleep(MS(10)).await;
    let answered = in_turn(turn);
    let names: Vec<&str> = answered.iter().map(Event::type_name).collect();
    assert_eq!(names, ["motion_planned", "motion_accepted"], "{answered:?}");
    clear.abort();
    let bus = rig.bus.clone();
    let _faults = tokio::spawn(async move {
        let mut ticks = tokio::time::interval(MS(100));
        loop {
            ticks.tick().await;
            let reading = RangeReading::Fault { reason: "no echo".into() };
            bus.publish(Source::Range, Event::DistanceMeasured { reading });
        }
    });
    sleep(MS(1500)).await;
    let turn = rig.bus.next_turn();
    rig.plans.send(allowed_in("go back", Some(turn))).await.expect("sent");
    sleep(MS(10)).await;
    let refused = in_turn(turn);
    assert!(
        refused.iter().any(|event| matches!(event, Event::MotionRefused { kind: RefusalKind::Sensor, .. })),
        "{refused:?}"
    );
    sleep(MS(500)).await;
    assert!(![5, 6, 13, 19].into_iter().any(|pin| rig.world.pin(pin)), "the wheels stayed still");
    rig.shutdown.cancel();
}
