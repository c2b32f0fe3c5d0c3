//! The TTS child under paused time with the simulated voice: requests in order, one at a time,
//! `tts_playing` held exactly while speaking, a voice that hangs cut off by the synthesis timeout,
//! replies for an older turn dropped.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use botronka_audio::echo::SoundStarts;
use botronka_audio::{PLAYBACK_MARGIN, Playback, Prepared, SimVoice, TtsConfig, Voice, run_tts};
use botronka_bus::config::Seconds;
use botronka_bus::{ActorContext, Event, Source, Speech, SpeechKind};
use botronka_testkit::{Probe, test_bus};
use tokio_util::sync::CancellationToken;

fn config() -> TtsConfig {
    TtsConfig {
        voice: "en_US-lessac-medium.onnx".into(),
        piper_python: "python3".into(),
        threads: 1,
        fallback_voice: "en-us".into(),
        cache_dir: "tts-cache".into(),
        cache_max_mb: 200,
        player: botronka_audio::PlayerKind::Cpal,
        device: None,
        startup_announcement: false,
        startup_text: "Botronka is waking up".into(),
        phrases: Vec::new(),
        synthesis_timeout_s: Seconds::new(10.0),
    }
}

fn say(text: &str) -> Event {
    Event::Say(Speech { text: text.into(), kind: SpeechKind::Reply })
}

#[tokio::test(start_paused = true)]
async fn requests_are_spoken_in_order_one_at_a_time_while_tts_playing_holds() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let voice = SimVoice::default();
    tokio::spawn(async move { run_tts(ctx, &config(), Some(Arc::new(voice)), Playback::default()).await });
    tokio::task::yield_now().await;
    bus.publish(Source::Agent, say("Moving forward."));
    bus.publish(Source::Agent, say("Hi there."));
    let first = probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    assert!(matches!(&first.event, Event::SpeechStarted(s) if s.text == "Moving forward."));
    assert!(bus.snapshot().tts_playing, "playing while speaking");
    let done = probe.expect(Duration::from_secs(5), |e| matches!(e, Event::SpeechFinished(_))).await;
    assert_eq!(done.since_start() - first.since_start(), voice.duration("Moving forward."));
    let second = probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    assert!(matches!(&second.event, Event::SpeechStarted(s) if s.text == "Hi there."));
    probe.expect(Duration::from_secs(5), |e| matches!(e, Event::SpeechFinished(_))).await;
    assert!(!bus.snapshot().tts_playing, "done after the last phrase");
}

#[tokio::test(start_paused = true)]
async fn the_start_up_announcement_is_said_once_not_again_after_a_restart() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let playback = Playback::default();
    let config = TtsConfig { startup_announcement: true, ..config() };
    let start = |shutdown: CancellationToken| {
        let (ctx, config, playback) = (ActorContext::new(bus.clone(), shutdown), config.clone(), playback.clone());
        tokio::spawn(async move { run_tts(ctx, &config, Some(Arc::new(SimVoice::default())), playback).await })
    };
    let first = CancellationToken::new();
    let child = start(first.clone());
    let said = probe.expect(Duration::from_secs(5), |e| matches!(e, Event::SpeechFinished(_))).await;
    assert!(matches!(&said.event, Event::SpeechFinished(s) if s.text == "Botronka is waking up"));
    first.cancel();
    child.await.expect("ends").expect("cleanly");
    // Restarted, as the supervisor does after a failure.
    start(CancellationToken::new());
    tokio::task::yield_now().await;
    bus.publish(Source::Agent, say("Hi there."));
    let next = probe.expect(Duration::from_secs(5), |e| matches!(e, Event::SpeechStarted(_))).await;
    assert!(matches!(&next.event, Event::SpeechStarted(s) if s.text == "Hi there."), "{:?}", next.event);
}

/// A voice that hangs in synthesis, or (with `playing`) in playback: fault injection beside the
/// simulated one.
struct Hanging {
    in_playback: bool,
}

impl Voice for Hanging {
    fn prepare<'a>(
        &'a self,
        _text: &'a str,
    ) -> Pin<Box<dyn Future<Output = Result<Prepared, botronka_audio::AudioError>> + Send + 'a>> {
        if self.in_playback {
            Box::pin(async { Ok(Prepared { wav: None, duration: Duration::from_secs(3), cached: false }) })
        } else {
            Box::pin(std::future::pending())
        }
    }

    fn play<'a>(
        &'a self,
        _: &'a Prepared,
        _: &'a str,
        _: SoundStarts,
    ) -> Pin<Box<dyn Future<Output = Result<(), botronka_audio::AudioError>> + Send + 'a>> {
        Box::pin(std::future::pending())
    }
}

#[tokio::test(start_paused = true)]
async fn a_voice_hanging_in_synthesis_fails_after_the_timeout_without_muting() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let voice = Arc::new(Hanging { in_playback: false });
    tokio::spawn(async move {
        run_tts(ctx, &TtsConfig { startup_announcement: true, ..config() }, Some(voice), Playback::default()).await
    });
    let failed = probe.expect(Duration::from_secs(11), |e| matches!(e, Event::SpeechFailed { .. })).await;
    assert!(
        matches!(&failed.event, Event::SpeechFailed { speech, .. } if speech.text == "Botronka is waking up"),
        "the announcement first"
    );
    assert_eq!(failed.since_start(), Duration::from_secs(10), "synthesis_timeout_s");
    assert!(!bus.snapshot().tts_playing);
}

#[tokio::test(start_paused = true)]
async fn a_playback_that_hangs_is_cut_off_after_its_duration_plus_2_s_and_ends_playing() {
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    tokio::spawn(async move {
        run_tts(ctx, &config(), Some(Arc::new(Hanging { in_playback: true })), Playback::default()).await
    });
    tokio::task::yield_now().await;
    bus.publish(Source::Agent, say("Hello there."));
    let started = probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    assert!(bus.snapshot().tts_playing);
    let failed = probe.expect(Duration::from_secs(6), |e| matches!(e, Event::SpeechFailed { .. })).await;
    assert_eq!(failed.since_start() - started.since_start(), Duration::from_secs(3) + PLAYBACK_MARGIN);
    assert!(!bus.snapshot().tts_playing, "a failed playback ends playing");
}

/// A TTS child with the simulated voice on a fresh bus.
async fn simulated_voice(playback: Playback) -> (botronka_bus::Bus, Probe) {
    let bus = test_bus();
    let probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    tokio::spawn(async move { run_tts(ctx, &config(), Some(Arc::new(SimVoice::default())), playback).await });
    tokio::task::yield_now().await;
    (bus, probe)
}

/// The texts whose speech started within `within`, in order.
async fn started_within(probe: &mut Probe, within: Duration) -> Vec<String> {
    let events = probe.collect_for(within).await;
    events
        .iter()
        .filter_map(|e| match &e.event {
            Event::SpeechStarted(speech) => Some(speech.text.clone()),
            _ => None,
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn a_reply_for_an_older_turn_is_dropped_not_spoken_late() {
    let (bus, mut probe) = simulated_voice(Playback::default()).await;
    let (older, newer) = (bus.next_turn(), bus.next_turn());
    bus.publish_in(Source::Agent, None, say("Hello there, nice to see you."));
    bus.publish_in(Source::Agent, Some(older), say("The moon is far away."));
    bus.publish_in(Source::Stt, Some(newer), Event::UtteranceTranscribed { text: "stop".into(), stt_ms: 300 });
    bus.publish_in(Source::Agent, Some(newer), say("Stopping now."));
    bus.publish_in(Source::Agent, Some(older), say("It is made of rock."));
    let spoken = started_within(&mut probe, Duration::from_secs(10)).await;
    assert_eq!(spoken, ["Hello there, nice to see you.", "Stopping now."], "outside a turn is never stale");
}

#[tokio::test(start_paused = true)]
async fn someone_talking_over_the_robot_cuts_the_phrase_and_it_is_not_said_again() {
    let (bus, mut probe) = simulated_voice(Playback { barge_in: true, ..Playback::default() }).await;
    let turn = bus.next_turn();
    bus.publish_in(
        Source::Agent,
        Some(turn),
        say("The moon is about three hundred and eighty thousand kilometres away."),
    );
    let started = probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    tokio::time::sleep(Duration::from_millis(700)).await;
    bus.publish(Source::AudioIo, Event::BargeIn);
    let cut = probe.expect(Duration::from_millis(10), |e| matches!(e, Event::SpeechInterrupted(_))).await;
    assert_eq!(cut.since_start() - started.since_start(), Duration::from_millis(700), "cut at once");
    assert_eq!(cut.turn, Some(turn));
    assert!(!bus.snapshot().tts_playing);
    // Speech outside a turn (a greeting) gives way to the first transcript.
    bus.publish(Source::AudioIo, say("Greetings Anna, how nice to see you again today."));
    probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    bus.publish_in(Source::Stt, Some(bus.next_turn()), Event::UtteranceTranscribed { text: "hi".into(), stt_ms: 200 });
    probe.expect(Duration::from_millis(10), |e| matches!(e, Event::SpeechInterrupted(_))).await;
    let after = probe.collect_for(Duration::from_secs(10)).await;
    assert!(!after.iter().any(|e| matches!(e.event, Event::SpeechStarted(_))), "nothing is said again: {after:?}");
}

#[tokio::test(start_paused = true)]
async fn talking_over_a_streamed_reply_cuts_the_rest_of_it_too() {
    let (bus, mut probe) = simulated_voice(Playback { barge_in: true, ..Playback::default() }).await;
    let turn = bus.next_turn();
    bus.publish_in(
        Source::Agent,
        Some(turn),
        say("The moon is about three hundred and eighty thousand kilometres away."),
    );
    bus.publish_in(Source::Agent, Some(turn), say("It is made of rock."));
    probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    tokio::time::sleep(Duration::from_millis(700)).await;
    bus.publish(Source::AudioIo, Event::BargeIn);
    probe.expect(Duration::from_millis(10), |e| matches!(e, Event::SpeechInterrupted(_))).await;
    bus.publish_in(Source::Agent, Some(turn), say("And it has no air."));
    let next = bus.next_turn();
    bus.publish_in(Source::Agent, Some(next), say("Yes?"));
    let spoken = started_within(&mut probe, Duration::from_secs(10)).await;
    assert_eq!(spoken, ["Yes?"], "neither the queued nor the later sentences of the cut reply");
}

#[tokio::test(start_paused = true)]
async fn with_barge_in_off_the_robot_finishes_its_phrase() {
    let (bus, mut probe) = simulated_voice(Playback::default()).await;
    bus.publish(Source::Agent, say("Hello there."));
    probe.expect(Duration::from_secs(1), |e| matches!(e, Event::SpeechStarted(_))).await;
    bus.publish(Source::AudioIo, Event::BargeIn);
    probe.expect(Duration::from_secs(3), |e| matches!(e, Event::SpeechFinished(_))).await;
}
