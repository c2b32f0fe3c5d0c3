//! Latency from a range reading below the threshold to the wheels' stop call, in real time on the
//! multi-threaded runtime: the motion child driving forward, the reading published on the bus, the
//! stop observed inside the wheel driver. Prints median and p99 over many approaches.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use botronka_actuation::{MotionDevices, MotionRules, MotionSettings, plan_channel, run_motion};
use botronka_bus::motion::{Grammar, parse_motion};
use botronka_bus::policy::{MotionPolicy, Requester, authorize};
use botronka_bus::{ActorContext, Bus, Event, RangeReading, RuntimeState, Source, Trust};
use botronka_hal::{HalError, SteerSide, Steering, WheelCommand, Wheels};
use tokio_util::sync::CancellationToken;

/// Reports the instant every command reaches the wheels.
struct TimedWheels(mpsc::Sender<(Instant, WheelCommand)>);

impl Wheels for TimedWheels {
    #[allow(clippy::disallowed_methods)] // wall-clock timing is what this measures
    fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
        let _ = self.0.send((Instant::now(), command));
        Ok(())
    }
}

struct NoSteering;

impl Steering for NoSteering {
    fn step_towards(&mut self, _side: SteerSide) -> Result<bool, HalError> {
        Ok(false)
    }
    fn release(&mut self) -> Result<(), HalError> {
        Ok(())
    }
}

fn settings() -> MotionSettings {
    let ms = Duration::from_millis;
    MotionSettings {
        rules: MotionRules {
            move_duration: ms(800),
            turn_duration: ms(600),
            max_drive: Duration::from_secs(5),
            max_backward: Duration::from_secs(1),
            max_follow_cm: 300.0,
            command_ttl: ms(500),
            stop_distance_cm: 20.0,
            cm_per_s: 25.0,
            sensor_period: ms(100),
            stale_after: ms(300),
            follow_tolerance_cm: 5.0,
            follow_pulse: ms(500),
            follow_replan: ms(500),
            follow_max: Duration::from_secs(60),
        },
        loop_period: ms(50),
        deadman: ms(200),
        step_delay: ms(10),
        release_after: Duration::from_secs(2),
    }
}

#[allow(clippy::disallowed_methods, clippy::print_stdout)] // a benchmark times and prints
fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let samples = 500;
    let latencies = runtime.block_on(async {
        let bus = Bus::new(1024, RuntimeState::default());
        let (commands, observed) = mpsc::channel();
        let (plans, receiver) = plan_channel();
        let devices = MotionDevices { wheels: Box::new(TimedWheels(commands)), steering: Box::new(NoSteering) };
        let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
        tokio::spawn(async move { run_motion(ctx, &settings(), devices, receiver).await });
        let forward = parse_motion("move forward for five seconds", &Grammar::default()).expect("motion");
        let owner = Requester::alone(None, Trust::Owner);
        let mut latencies = Vec::with_capacity(samples);
        for _ in 0..samples {
            bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 200.0 } });
            plans
                .send(authorize(forward, Trust::Unknown, &owner, MotionPolicy::default(), None).expect("allowed"))
                .await
                .expect("sent");
            while observed.recv().expect("wheels").1 != WheelCommand::Forward {}
            tokio::time::sleep(Duration::from_millis(2)).await;
            let published = Instant::now();
            bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 21.0 } });
            let stopped = loop {
                let (at, command) = observed.recv().expect("wheels");
                if command == WheelCommand::Stop {
                    break at;
                }
            };
            latencies.push(stopped - published);
        }
        latencies
    });
    let mut sorted = latencies;
    sorted.sort();
    let percentile = |p: f64| sorted[((sorted.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "interlock/reading_to_stop_call: median {:.1} µs, p99 {:.1} µs, max {:.1} µs over {} approaches (sensor period 100 ms)",
        percentile(0.5).as_secs_f64() * 1e6,
        percentile(0.99).as_secs_f64() * 1e6,
        sorted[sorted.len() - 1].as_secs_f64() * 1e6,
        sorted.len()
    );
}
