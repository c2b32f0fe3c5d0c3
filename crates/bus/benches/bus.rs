//! Bus latency and throughput: one publisher, nine subscribers (about one per supervised child).
#![allow(missing_docs, reason = "criterion_group! makes a public function without docs; a bench is no library")]

use std::time::{Duration, Instant};

use botronka_bus::{Bus, Delivery, Event, RangeReading, RuntimeState, Source, Subscriber};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use tokio::runtime::Runtime;
use tokio::sync::mpsc;

const SUBSCRIBERS: usize = 9;

fn reading() -> Event {
    Event::DistanceMeasured { reading: RangeReading::Measured { cm: 42.0 } }
}

/// Spawns nine subscribers that report every envelope's arrival on `arrivals`.
fn spawn_subscribers(runtime: &Runtime, bus: &Bus) -> mpsc::UnboundedReceiver<u64> {
    let (arrived, arrivals) = mpsc::unbounded_channel();
    for _ in 0..SUBSCRIBERS {
        let mut subscriber: Subscriber = bus.subscribe("bench");
        let arrived = arrived.clone();
        runtime.spawn(async move {
            while let Some(delivery) = subscriber.recv().await {
                if let Delivery::Event(envelope) = delivery {
                    let _ = arrived.send(envelope.seq);
                }
            }
        });
    }
    arrivals
}

/// Time from `publish` until all nine subscribers hold the envelope.
fn latency(c: &mut Criterion) {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let bus = Bus::new(1024, RuntimeState::default());
    let mut arrivals = spawn_subscribers(&runtime, &bus);
    c.bench_function("bus/latency_publish_to_9_subscribers", |b| {
        b.iter_custom(|iterations| {
            runtime.block_on(async {
                let mut total = Duration::ZERO;
                for _ in 0..iterations {
                    #[allow(clippy::disallowed_methods)] // wall-clock timing is the point of a benchmark
                    let start = Instant::now();
                    bus.publish(Source::Range, reading());
                    for _ in 0..SUBSCRIBERS {
                        arrivals.recv().await.expect("subscribers alive");
                    }
                    total += start.elapsed();
                }
                total
            })
        });
    });
}

/// Envelopes per second through the bus with nine subscribers draining.
fn throughput(c: &mut Criterion) {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let mut group = c.benchmark_group("bus/throughput_9_subscribers");
    const BATCH: u64 = 1_000;
    let bus = Bus::new(8192, RuntimeState::default());
    let mut arrivals = spawn_subscribers(&runtime, &bus);
    group.throughput(Throughput::Elements(BATCH));
    group.bench_function(BenchmarkId::from_parameter(BATCH), |b| {
        b.iter(|| {
            runtime.block_on(async {
                for _ in 0..BATCH {
                    bus.publish(Source::Range, reading());
                }
                for _ in 0..BATCH * SUBSCRIBERS as u64 {
                    arrivals.recv().await.expect("subscribers alive");
                }
            })
        });
    });
    group.finish();
}

/// Recording a batch of the robot's commonest envelopes (range readings, then who is in view) to
/// a file, from the publisher's hand-over to the file synced: JSON lines against MCAP.
fn recording(c: &mut Criterion) {
    const BATCH: u64 = 1_000;
    let bus = Bus::new(64, RuntimeState::default());
    let envelopes: Vec<std::sync::Arc<botronka_bus::Envelope>> = (0..BATCH)
        .map(|i| match i % 5 {
            4 => bus.publish(Source::Vision, Event::IdentityObserved(botronka_bus::Identity::nobody())),
            _ => bus.publish(Source::Range, reading()),
        })
        .collect();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut group = c.benchmark_group("recording/per_event");
    group.throughput(Throughput::Elements(BATCH));
    for name in ["run.jsonl", "run.mcap"] {
        let path = dir.path().join(name);
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                let (tap, taken) = std::sync::mpsc::channel();
                let views: Vec<Box<dyn botronka_bus::record::channels::View>> =
                    vec![Box::new(botronka_bus::record::channels::RangeView)];
                let feeds = botronka_bus::record::channels::Feeds { views, ..Default::default() };
                let recorder = botronka_bus::Recorder::start(&path, taken, feeds).expect("recorder");
                for envelope in &envelopes {
                    tap.send(std::sync::Arc::clone(envelope)).expect("recording");
                }
                drop(tap);
                recorder.finish().expect("written")
            });
        });
    }
    group.finish();
}

criterion_group!(benches, latency, throughput, recording);
criterion_main!(benches);
