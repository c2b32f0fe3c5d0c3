//! Ordering, lag and recording guarantees of the bus.

use std::time::Duration;

use botronka_bus::record::channels::Feeds;
use botronka_bus::{
    Bus, Delivery, Event, Identity, RangeReading, Recorder, RuntimeState, Source, Trust, read_recording,
};

fn reading(cm: f32) -> Event {
    Event::DistanceMeasured { reading: RangeReading::Measured { cm } }
}

#[tokio::test]
async fn a_receiver_of_envelope_n_sees_the_state_after_n() {
    let bus = Bus::new(4096, RuntimeState::default());
    let mut subscriber = bus.subscribe("test");
    let publisher = {
        let bus = bus.clone();
        tokio::spawn(async move {
            for i in 0..2000u16 {
                bus.publish(Source::Range, reading(f32::from(i)));
                if i % 64 == 0 {
                    tokio::task::yield_now().await;
                }
            }
        })
    };
    let mut received = 0;
    while received < 2000 {
        match subscriber.recv().await.expect("bus open") {
            Delivery::Event(envelope) => {
                assert!(subscriber.state().seq >= envelope.seq, "state lags envelope {}", envelope.seq);
                received += 1;
            }
            Delivery::Resync { .. } => panic!("capacity 4096 cannot lag 2000 envelopes"),
        }
    }
    publisher.await.expect("publisher ran");
}

#[tokio::test]
async fn sequence_numbers_are_gapless_across_publishers() {
    let bus = Bus::new(8192, RuntimeState::default());
    let mut subscriber = bus.subscribe("test");
    let tasks: Vec<_> = (0..4)
        .map(|_| {
            let bus = bus.clone();
            tokio::spawn(async move {
                for _ in 0..500 {
                    bus.publish(Source::Range, reading(1.0));
                }
            })
        })
        .collect();
    for task in tasks {
        task.await.expect("publisher ran");
    }
    for expected in 1..=2000 {
        let Some(Delivery::Event(envelope)) = subscriber.recv().await else { panic!("expected an event") };
        assert_eq!(envelope.seq, expected);
    }
}

/// A flood with one consumer that never reads: the fast consumer still gets every envelope, the slow
/// one is told how much it missed and resyncs to the right state.
#[tokio::test]
async fn a_slow_consumer_never_delays_others_nor_corrupts_state() {
    let bus = Bus::new(64, RuntimeState::default());
    let mut fast = bus.subscribe("fast");
    let mut slow = bus.subscribe("slow");
    let consumer = tokio::spawn(async move {
        let mut last_seq = 0;
        while last_seq < 10_000 {
            match fast.recv().await.expect("bus open") {
                Delivery::Event(envelope) => {
                    assert_eq!(envelope.seq, last_seq + 1, "the fast consumer misses nothing");
                    last_seq = envelope.seq;
                }
                Delivery::Resync { .. } => panic!("the fast consumer never lags"),
            }
        }
        last_seq
    });
    for i in 0..10_000u16 {
        bus.publish(Source::Range, reading(f32::from(i)));
        if i % 32 == 0 {
            tokio::task::yield_now().await;
        }
    }
    bus.publish(
        Source::Vision,
        Event::IdentityObserved(Identity {
            face_present: true,
            name: Some("anna".into()),
            trust: Trust::Friend,
            ..Identity::nobody()
        }),
    );
    assert_eq!(tokio::time::timeout(Duration::from_secs(10), consumer).await.expect("in time").expect("ran"), 10_000);

    let Some(Delivery::Resync { missed, state }) = slow.recv().await else { panic!("the slow consumer lags") };
    assert!(missed > 9_000, "missed {missed}");
    assert_eq!(slow.missed(), missed);
    assert_eq!(state.trust, Trust::Friend, "the resync state is the latest truth");
    assert_eq!(state.range.expect("a reading").reading.cm(), Some(9_999.0));
    assert_eq!(state.seq, 10_001);
}

#[tokio::test]
async fn a_recording_reads_back_identically() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("bus.jsonl");
    let bus = Bus::new(64, RuntimeState::default());
    let recorder = Recorder::start(&path, bus.tap(), Feeds::default()).expect("recorder");
    let turn = bus.next_turn();
    let published = [
        bus.publish(Source::Range, reading(12.5)),
        bus.publish_in(Source::Stt, Some(turn), Event::UtteranceTranscribed { text: "stop".into(), stt_ms: 640 }),
        bus.publish(Source::Supervisor, Event::ActorStarted { child: Source::Motion }),
    ];
    bus.close_taps();
    let written = recorder.finish().expect("flushed");
    assert_eq!(written, 3);
    let read = read_recording(&path).expect("readable");
    let expected: Vec<_> = published.iter().map(|envelope| envelope.as_ref().clone()).collect();
    assert_eq!(read, expected);
}

/// What an MCAP recording reads back is what the bus carried, in order (the channels for viewers
/// aside: the range, the log and the camera are there too, on their own schemas), and a name that
/// is neither `.jsonl` nor `.mcap` is refused before anything is written.
#[tokio::test]
async fn an_mcap_recording_reads_back_what_the_bus_carried() {
    use botronka_bus::record::channels::{CameraSnapshot, LogLevel, LogLine, RangeView};
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let bus = Bus::new(64, RuntimeState::default());
    let (log, logs) = tokio::sync::broadcast::channel(8);
    let (camera, snapshots) = tokio::sync::broadcast::channel(8);
    let feeds = Feeds { views: vec![Box::new(RangeView)], logs: Some(logs), camera: Some(snapshots) };
    let recorder = Recorder::start(&path, bus.tap(), feeds).expect("recorder");
    let line = LogLine {
        time_ns: 1_000,
        level: LogLevel::Warning,
        target: "world".into(),
        message: "obstacle".into(),
        file: None,
        line: None,
    };
    log.send(std::sync::Arc::new(line)).expect("a listener");
    let face =
        botronka_bus::Face { bbox: [1, 2, 3, 4], name: Some("anna".into()), trust: Trust::Friend, distance: None };
    let published = [
        bus.publish(Source::Range, reading(42.5)),
        bus.publish(Source::Vision, Event::IdentityObserved(Identity::nobody())),
        bus.publish(Source::Range, reading(40.0)),
    ];
    let taken_at = published[0].mono_us + 2;
    let snapshot = CameraSnapshot { mono_us: taken_at, jpeg: vec![0xff, 0xd8], width: 8, height: 8, faces: vec![face] };
    camera.send(std::sync::Arc::new(snapshot)).expect("a listener");
    bus.close_taps();
    assert_eq!(recorder.finish().expect("flushed"), 3);
    let bytes = std::fs::read(&path).expect("written");
    assert!(bytes.starts_with(b"\x89MCAP0\r\n"));
    let read = read_recording(&path).expect("readable");
    let expected: Vec<_> = published.iter().map(|envelope| envelope.as_ref().clone()).collect();
    assert_eq!(read, expected);
    let mut viewed = std::collections::BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("MCAP") {
        let message = message.expect("a message");
        let schema = message.channel.schema.as_ref().map(|schema| schema.name.clone()).unwrap_or_default();
        viewed.insert(message.channel.topic.clone(), (schema, message.log_time));
    }
    assert_eq!(viewed["/botronka/log"], ("foxglove.Log".to_owned(), 1_000));
    // On the events' timeline: the first envelope's time, 2 µs later.
    let first = published[0].wall_ms * 1_000_000 - published[0].mono_us * 1000 + taken_at * 1000;
    assert_eq!(viewed["/botronka/camera"], ("foxglove.CompressedImage".to_owned(), first));
    assert_eq!(viewed["/botronka/camera/faces"], ("foxglove.ImageAnnotations".to_owned(), first));
    assert_eq!(viewed["/botronka/range"].0, "botronka.Range");
    let error = Recorder::start(&dir.path().join("run.txt"), bus.tap(), Feeds::default())
        .expect_err("no such format")
        .to_string();
    assert!(error.ends_with("run.txt: expected a file name ending in .jsonl or .mcap"), "{error}");
    assert!(!dir.path().join("run.txt").exists());
}

#[test]
fn a_malformed_recording_names_the_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("bad.jsonl");
    std::fs::write(&path, "{\"schema\":1}\n").expect("written");
    let error = read_recording(&path).expect_err("malformed").to_string();
    assert!(error.contains("line 1") && error.contains("expected a bus envelope"), "{error}");
}

/// Found by fuzzing (tests/fuzz.rs): a range too large for an `f32` read as infinity, which no
/// recorder can write; and a line that is not UTF-8 is named like any other malformed line.
#[test]
fn a_recording_with_a_number_out_of_range_or_bytes_not_text_names_the_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("forged.jsonl");
    let good = r#"{"schema":2,"seq":1,"mono_us":0,"wall_ms":0,"source":"range","event":{"type":"distance_measured","reading":{"status":"measured","cm":30.0}}}"#;
    std::fs::write(&path, format!("{good}\n{}\n", good.replace("30.0", "3e39"))).expect("written");
    let error = read_recording(&path).expect_err("out of range").to_string();
    assert!(error.ends_with("line 2: a number is too large for its field: expected a finite value"), "{error}");
    std::fs::write(&path, [good.as_bytes(), b"\n{\"schema\":\xFF}\n"].concat()).expect("written");
    let error = read_recording(&path).expect_err("not UTF-8").to_string();
    assert!(error.contains("line 2: expected a bus envelope"), "{error}");
}
