//! The display and buzzer children under paused time, on the real bus.

use std::sync::Arc;
use std::time::Duration;

use botronka_bus::config::Seconds;
use botronka_bus::motion::MotionAction;
use botronka_bus::{ActorContext, BeepPattern, Emotion, Event, RangeReading, RefusalKind, Source, Trust};
use botronka_feedback::{BuzzerConfig, DisplayConfig, GpioBuzzer, run_buzzer, run_display};
use botronka_hal::SimDisplay;
use botronka_hal::WheelPins;
use botronka_hal::sim::{SimConfig, SimPin, SimWorld};
use botronka_testkit::test_bus;
use tokio::time::sleep;
use tokio_util::sync::CancellationToken;

const MS: fn(u64) -> Duration = Duration::from_millis;

fn display_config() -> DisplayConfig {
    DisplayConfig {
        i2c_bus: 1,
        address: 0x3C,
        lonely_after_s: Seconds::new(12.0),
        stuck_distance_cm: 25.0,
        stuck_after_s: Seconds::new(2.5),
        greeting_show_s: Seconds::new(2.0),
        sleepy_after_s: Seconds::new(300.0),
    }
}

/// (ms since start, emotion) of every emotion shown.
fn emotions(tap: &std::sync::mpsc::Receiver<Arc<botronka_bus::Envelope>>) -> Vec<(u128, Emotion)> {
    tap.try_iter()
        .filter_map(|e| match e.event {
            Event::EmotionShown { emotion } => Some((e.since_start().as_millis(), emotion)),
            _ => None,
        })
        .collect()
}

fn start_display(bus: &botronka_bus::Bus) -> CancellationToken {
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    tokio::spawn(async move {
        run_display(ctx, &display_config(), Box::new(SimDisplay::new(None))).await.expect("display runs")
    });
    shutdown
}

fn seen(name: Option<&str>, trust: Trust) -> Event {
    Event::IdentityObserved(botronka_testkit::one_face(name, trust))
}

#[tokio::test(start_paused = true)]
async fn lonely_then_sleepy_without_anyone() {
    let bus = test_bus();
    let tap = bus.tap();
    let _display = start_display(&bus);
    sleep(Duration::from_secs(301)).await;
    assert_eq!(emotions(&tap), [(0, Emotion::Happy), (12_000, Emotion::Lonely), (300_000, Emotion::Sleepy)]);
}

#[tokio::test(start_paused = true)]
async fn a_friend_is_greeted_for_two_seconds() {
    let bus = test_bus();
    let tap = bus.tap();
    let _display = start_display(&bus);
    sleep(MS(1000)).await;
    bus.publish(Source::Vision, seen(None, Trust::Unknown));
    sleep(MS(500)).await;
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    sleep(Duration::from_secs(5)).await;
    assert_eq!(
        emotions(&tap),
        [(0, Emotion::Happy), (1000, Emotion::Suspicious), (1500, Emotion::Greeting), (3500, Emotion::Happy)]
    );
}

#[tokio::test(start_paused = true)]
async fn stuck_after_two_and_a_half_seconds_close_and_angry_until_recovered() {
    let bus = test_bus();
    let tap = bus.tap();
    let _display = start_display(&bus);
    sleep(MS(100)).await;
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    for _ in 0..30 {
        bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 22.0 } });
        sleep(MS(100)).await;
    }
    bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 80.0 } });
    sleep(MS(100)).await;
    bus.publish(
        Source::Motion,
        Event::MotionRefused { action: MotionAction::Forward, kind: RefusalKind::Obstacle, reason: "x".into() },
    );
    sleep(MS(3000)).await;
    bus.publish(Source::Vision, Event::VisionFailed { error: "camera".into() });
    sleep(MS(1000)).await;
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    sleep(MS(10)).await;
    let shown = emotions(&tap);
    assert_eq!(
        shown,
        [
            (0, Emotion::Happy),
            (100, Emotion::Greeting),
            (2100, Emotion::Happy),
            (2600, Emotion::Stuck),
            (3100, Emotion::Happy),
            (3200, Emotion::Stuck),
            (5700, Emotion::Happy),
            (6200, Emotion::Angry),
            (7200, Emotion::Happy),
        ]
    );
}

#[tokio::test(start_paused = true)]
async fn buzzer_patterns_play_on_their_own_time_and_mute_while_they_sound() {
    let bus = test_bus();
    let tap = bus.tap();
    let world = Arc::new(SimWorld::new(
        bus.started(),
        SimConfig::default(),
        WheelPins { in1: 5, in2: 6, in3: 13, in4: 19 },
        Vec::new(),
    ));
    let buzzer = GpioBuzzer::new(SimPin::new(Arc::clone(&world), 17)).expect("buzzer");
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let config = BuzzerConfig { pin: 17, too_close_cm: 15.0 };
    tokio::spawn(async move { run_buzzer(ctx, &config, Box::new(buzzer)).await.expect("buzzer runs") });
    sleep(MS(1000)).await;
    bus.publish(Source::Agent, Event::Beep { pattern: BeepPattern::Countdown { steps: 3, interval_s: 0.6 } });
    tokio::task::yield_now().await;
    assert!(bus.snapshot().buzzer_active, "muted from the first tone");
    sleep(MS(3000)).await;
    let ons: Vec<u128> = world.pin_history(17).iter().filter(|(_, on)| *on).map(|(at, _)| at.as_millis()).collect();
    assert_eq!(ons, [1000, 1690, 2380], "three 90 ms chirps 600 ms apart");
    let active: Vec<(u128, bool)> = tap
        .try_iter()
        .filter_map(|e| match e.event {
            Event::BuzzerChanged { active } => Some((e.since_start().as_millis(), active)),
            _ => None,
        })
        .collect();
    assert_eq!(active, [(1000, true), (3070, false)]);
    assert!(!world.pin(17));
}

#[tokio::test(start_paused = true)]
async fn the_too_close_warning_sounds_once_per_approach() {
    let bus = test_bus();
    let world = Arc::new(SimWorld::new(
        bus.started(),
        SimConfig::default(),
        WheelPins { in1: 5, in2: 6, in3: 13, in4: 19 },
        Vec::new(),
    ));
    let buzzer = GpioBuzzer::new(SimPin::new(Arc::clone(&world), 17)).expect("buzzer");
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let config = BuzzerConfig { pin: 17, too_close_cm: 15.0 };
    tokio::spawn(async move { run_buzzer(ctx, &config, Box::new(buzzer)).await.expect("buzzer runs") });
    sleep(MS(10)).await;
    let reading = |cm| Event::DistanceMeasured { reading: RangeReading::Measured { cm } };
    // Ten readings within 15 cm (a beep for each would fall seconds behind), then away and back.
    for cm in [14.0, 12.0, 11.0, 10.0, 10.0, 9.0, 9.0, 9.0, 9.0, 9.0, 30.0, 14.0] {
        bus.publish(Source::Range, reading(cm));
        sleep(MS(100)).await;
    }
    sleep(MS(500)).await;
    let ons = world.pin_history(17).iter().filter(|(_, on)| *on).count();
    assert_eq!(ons, 12, "two too-close patterns of six chirps");
}
