//! Paused-time tests of every state-store rule, through the real bus.

use std::time::Duration;

use botronka_bus::{
    AudioMode, Bus, DegradedMode, Event, Face, Identity, RangeReading, RuntimeState, Source, Speech, SpeechKind,
    StateLimits, Trust,
};
use tokio::time::advance;

fn bus() -> Bus {
    Bus::new(64, RuntimeState::new(StateLimits { thinking_timeout: Duration::from_secs(15) }))
}

fn seen(name: Option<&str>, trust: Trust) -> Event {
    Event::IdentityObserved(Identity {
        face_present: true,
        name: name.map(str::to_owned),
        trust,
        stable: name.is_some(),
        ..Identity::nobody()
    })
}

fn nobody() -> Event {
    Event::IdentityObserved(Identity::nobody())
}

fn speech(text: &str) -> Speech {
    Speech { text: text.into(), kind: SpeechKind::Reply }
}

fn can_open(bus: &Bus) -> bool {
    bus.snapshot().can_open_mic(bus.since_start())
}

#[tokio::test(start_paused = true)]
async fn a_face_engages_and_opens_the_mic() {
    let bus = bus();
    assert!(!can_open(&bus), "nobody in view, no wake: closed");
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    let state = bus.snapshot();
    assert_eq!(state.mode, AudioMode::Engaged);
    assert_eq!((state.person.as_deref(), state.trust), (Some("anna"), Trust::Friend));
    assert!(can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn losing_the_face_drops_identity_and_returns_to_idle() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    bus.publish(Source::Vision, nobody());
    let state = bus.snapshot();
    assert_eq!(state.mode, AudioMode::Idle);
    assert_eq!((state.person, state.trust), (None, Trust::Unknown));
    assert!(!can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn the_wake_window_opens_the_mic_without_a_face_to_the_millisecond() {
    let bus = bus();
    bus.publish(Source::Stt, Event::WakePhraseDetected { text: "hello botronka".into(), window_s: 13.0, stt_ms: 900 });
    assert_eq!(bus.snapshot().mode, AudioMode::Engaged);
    assert!(can_open(&bus));
    advance(Duration::from_millis(12_999)).await;
    assert!(can_open(&bus), "still inside the window");
    assert_eq!(bus.snapshot().mode_at(bus.since_start()), AudioMode::Engaged);
    advance(Duration::from_millis(1)).await;
    assert!(!can_open(&bus), "the window has closed");
    assert_eq!(bus.snapshot().mode_at(bus.since_start()), AudioMode::Idle, "expired ENGAGED reads as IDLE");
}

#[tokio::test(start_paused = true)]
async fn wake_windows_are_at_least_half_a_second_and_nonsense_counts_as_ten() {
    let bus = bus();
    bus.publish(Source::Stt, Event::WakePhraseDetected { text: "hi botronka".into(), window_s: 0.1, stt_ms: 0 });
    advance(Duration::from_millis(499)).await;
    assert!(can_open(&bus));
    advance(Duration::from_millis(1)).await;
    assert!(!can_open(&bus));

    bus.publish(Source::Stt, Event::WakePhraseDetected { text: "hi botronka".into(), window_s: -3.0, stt_ms: 0 });
    advance(Duration::from_millis(9_999)).await;
    assert!(can_open(&bus));
    advance(Duration::from_millis(1)).await;
    assert!(!can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn losing_the_face_inside_the_wake_window_stays_engaged() {
    let bus = bus();
    bus.publish(Source::Stt, Event::WakePhraseDetected { text: "hello botronka".into(), window_s: 13.0, stt_ms: 0 });
    bus.publish(Source::Vision, seen(None, Trust::Unknown));
    bus.publish(Source::Vision, nobody());
    assert_eq!(bus.snapshot().mode, AudioMode::Engaged);
}

#[tokio::test(start_paused = true)]
async fn a_turn_goes_listening_thinking_speaking_and_back() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::AudioIo, Event::ListeningStarted);
    assert_eq!(bus.snapshot().mode, AudioMode::Listening);
    bus.publish(Source::AudioIo, Event::ListeningFinished);
    assert_eq!(bus.snapshot().mode, AudioMode::Engaged);
    let turn = bus.next_turn();
    bus.publish_in(Source::Stt, Some(turn), Event::UtteranceTranscribed { text: "hello".into(), stt_ms: 700 });
    let state = bus.snapshot();
    assert_eq!((state.mode, state.turn), (AudioMode::Thinking, Some(turn)));
    bus.publish_in(Source::Tts, Some(turn), Event::SpeechStarted(speech("Hi!")));
    let state = bus.snapshot();
    assert_eq!(state.mode, AudioMode::Speaking);
    assert!(state.tts_playing);
    bus.publish_in(Source::Tts, Some(turn), Event::SpeechFinished(speech("Hi!")));
    let state = bus.snapshot();
    assert_eq!(state.mode, AudioMode::Engaged);
    assert!(can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn the_mic_stays_open_while_the_robot_thinks_speaks_and_moves() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::AudioIo, Event::ListeningStarted);
    bus.publish(Source::Stt, Event::UtteranceTranscribed { text: "tell me a joke".into(), stt_ms: 700 });
    bus.publish(Source::Agent, Event::LlmThinkingChanged { thinking: true });
    assert!(can_open(&bus), "thinking");
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Let me think.")));
    assert!(can_open(&bus) && !bus.snapshot().mic_muted(), "speaking");
    bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    assert!(can_open(&bus) && !bus.snapshot().mic_muted(), "moving");
    assert!(bus.snapshot().listening, "the listening window is still open");
}

#[tokio::test(start_paused = true)]
async fn listening_while_speaking_keeps_speaking_and_returns_to_listening() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Hello.")));
    bus.publish(Source::AudioIo, Event::ListeningStarted);
    assert_eq!(bus.snapshot().mode, AudioMode::Speaking, "the robot is still talking");
    bus.publish(Source::Tts, Event::SpeechFinished(speech("Hello.")));
    assert_eq!(bus.snapshot().mode, AudioMode::Listening);
    bus.publish(
        Source::Supervisor,
        Event::ActorFailed { child: Source::AudioIo, error: "mic lost".into(), panicked: false },
    );
    let state = bus.snapshot();
    assert!(!state.listening);
    assert_eq!(state.mode, AudioMode::Engaged, "a failed audio_io child is not listening");
}

#[tokio::test(start_paused = true)]
async fn a_tts_error_ends_speaking_and_returns_to_engaged() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Hi!")));
    bus.publish(Source::Tts, Event::SpeechFailed { speech: speech("Hi!"), error: "aplay: device busy".into() });
    let state = bus.snapshot();
    assert!(!state.tts_playing && !state.mic_muted());
    assert_eq!(state.mode, AudioMode::Engaged);
    assert!(can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn a_crashed_tts_child_cannot_keep_the_mic_muted() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Hi!")));
    bus.publish(
        Source::Supervisor,
        Event::ActorFailed { child: Source::Tts, error: "panicked".into(), panicked: true },
    );
    assert!(can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn an_agent_error_ends_thinking() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Stt, Event::UtteranceTranscribed { text: "tell me a joke".into(), stt_ms: 700 });
    bus.publish(Source::Agent, Event::LlmThinkingChanged { thinking: true });
    assert_eq!(bus.snapshot().mode, AudioMode::Thinking);
    bus.publish(Source::Agent, Event::AgentFailed { error: "connection refused".into() });
    let state = bus.snapshot();
    assert!(!state.llm_thinking);
    assert_eq!(state.mode, AudioMode::Engaged);
    assert!(can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn an_older_turns_agent_error_leaves_the_newer_turn_thinking() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    let (older, newer) = (bus.next_turn(), bus.next_turn());
    bus.publish_in(
        Source::Stt,
        Some(older),
        Event::UtteranceTranscribed { text: "tell me a joke".into(), stt_ms: 700 },
    );
    bus.publish_in(Source::Stt, Some(newer), Event::UtteranceTranscribed { text: "and another".into(), stt_ms: 700 });
    bus.publish_in(
        Source::Agent,
        Some(older),
        Event::AgentFailed { error: "the LLM missed the turn's deadline".into() },
    );
    assert_eq!(bus.snapshot().mode, AudioMode::Thinking, "the newer turn still waits for its answer");
    bus.publish_in(Source::Agent, Some(newer), Event::AgentFailed { error: "connection refused".into() });
    assert_eq!(bus.snapshot().mode, AudioMode::Engaged);
}

#[tokio::test(start_paused = true)]
async fn thinking_without_an_answer_expires_at_the_turn_deadline() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Stt, Event::UtteranceTranscribed { text: "tell me a joke".into(), stt_ms: 700 });
    bus.publish(Source::Agent, Event::LlmThinkingChanged { thinking: true });
    advance(Duration::from_millis(14_999)).await;
    assert!(bus.snapshot().llm_busy(bus.since_start()), "the LLM still has time");
    assert_eq!(bus.snapshot().mode_at(bus.since_start()), AudioMode::Thinking);
    advance(Duration::from_millis(1)).await;
    assert!(!bus.snapshot().llm_busy(bus.since_start()), "a hung agent cannot keep the robot thinking");
    assert_eq!(bus.snapshot().mode_at(bus.since_start()), AudioMode::Engaged);
}

#[tokio::test(start_paused = true)]
async fn a_filler_ending_while_the_llm_thinks_stays_thinking() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Stt, Event::UtteranceTranscribed { text: "tell me a joke".into(), stt_ms: 700 });
    bus.publish(Source::Agent, Event::LlmThinkingChanged { thinking: true });
    let filler = Speech { text: "Let me think.".into(), kind: SpeechKind::Filler };
    bus.publish(Source::Tts, Event::SpeechStarted(filler.clone()));
    bus.publish(Source::Tts, Event::SpeechFinished(filler));
    assert_eq!(bus.snapshot().mode, AudioMode::Thinking);
}

#[tokio::test(start_paused = true)]
async fn listening_finished_does_not_override_speaking() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::AudioIo, Event::ListeningStarted);
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Hello.")));
    bus.publish(Source::AudioIo, Event::ListeningFinished);
    assert_eq!(bus.snapshot().mode, AudioMode::Speaking);
}

#[tokio::test(start_paused = true)]
async fn the_buzzer_mutes_exactly_while_it_sounds() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Buzzer, Event::BuzzerChanged { active: true });
    assert!(bus.snapshot().mic_muted() && can_open(&bus), "muted, but the recording goes on");
    bus.publish(Source::Buzzer, Event::BuzzerChanged { active: false });
    assert!(!bus.snapshot().mic_muted());
}

#[tokio::test(start_paused = true)]
async fn turning_wheels_keep_the_mic_open_with_nobody_in_view() {
    let bus = bus();
    bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    assert!(can_open(&bus), "whoever moved the robot can stop it from anywhere");
    assert!(!bus.snapshot().can_probe_wake(bus.since_start()), "listening, not probing");
    bus.publish(Source::Motion, Event::MotionChanged { moving: false });
    assert!(!can_open(&bus));
}

#[tokio::test(start_paused = true)]
async fn only_the_vision_child_says_who_is_in_view() {
    let bus = bus();
    for forger in Source::ALL.into_iter().filter(|source| *source != Source::Vision) {
        bus.publish(forger, seen(Some("mallory"), Trust::Owner));
        let state = bus.snapshot();
        assert!(!state.face_present && state.person.is_none() && state.trust == Trust::Unknown, "from {forger}");
    }
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    assert_eq!(bus.snapshot().trust, Trust::Owner);
    bus.publish(Source::Console, nobody());
    assert!(bus.snapshot().face_present, "nor can anyone else say that nobody is there");
}

#[tokio::test(start_paused = true)]
async fn the_state_knows_since_when_the_wheels_turn_or_stand() {
    let bus = bus();
    advance(Duration::from_secs(2)).await;
    bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    assert_eq!(bus.snapshot().moving_since, Duration::from_secs(2));
    advance(Duration::from_secs(1)).await;
    bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    assert_eq!(bus.snapshot().moving_since, Duration::from_secs(2), "still the same start");
    bus.publish(Source::Supervisor, Event::ActorFailed { child: Source::Motion, error: "boom".into(), panicked: true });
    let state = bus.snapshot();
    assert_eq!((state.moving, state.moving_since), (false, Duration::from_secs(3)), "stopped with its child");
}

#[tokio::test(start_paused = true)]
async fn crashed_motion_and_buzzer_children_release_their_mute() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    bus.publish(Source::Buzzer, Event::BuzzerChanged { active: true });
    for child in [Source::Motion, Source::Buzzer] {
        bus.publish(Source::Supervisor, Event::ActorFailed { child, error: "boom".into(), panicked: true });
    }
    assert!(!bus.snapshot().mic_muted());
}

#[tokio::test(start_paused = true)]
async fn a_crashed_vision_child_leaves_nobody_trusted_in_view() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    bus.publish(
        Source::Supervisor,
        Event::ActorFailed { child: Source::Vision, error: "camera".into(), panicked: false },
    );
    let state = bus.snapshot();
    assert!(!state.face_present);
    assert_eq!((state.person, state.trust), (None, Trust::Unknown));
}

#[tokio::test(start_paused = true)]
async fn without_vision_everyone_is_unknown() {
    let bus = bus();
    bus.publish(Source::Supervisor, Event::DegradedEntered { mode: DegradedMode::NoVision });
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    assert_eq!(bus.snapshot().trust, Trust::Unknown);
    bus.publish(Source::Supervisor, Event::DegradedLeft { mode: DegradedMode::NoVision });
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Owner));
    assert_eq!(bus.snapshot().trust, Trust::Owner);
}

#[tokio::test(start_paused = true)]
async fn wake_probes_run_only_when_nobody_is_in_view_and_nobody_is_awake() {
    let bus = bus();
    let probe = |bus: &Bus| bus.snapshot().can_probe_wake(bus.since_start());
    assert!(probe(&bus));
    bus.publish(Source::Tts, Event::SpeechStarted(speech("Botronka is waking up")));
    assert!(probe(&bus), "full duplex: also while it speaks");
    bus.publish(Source::Tts, Event::SpeechFinished(speech("Botronka is waking up")));
    bus.publish(Source::Vision, seen(None, Trust::Unknown));
    assert!(!probe(&bus), "a face is in view");
    bus.publish(Source::Vision, nobody());
    bus.publish(Source::Stt, Event::WakePhraseDetected { text: "hello botronka".into(), window_s: 13.0, stt_ms: 0 });
    assert!(!probe(&bus), "already awake");
}

#[tokio::test(start_paused = true)]
async fn distance_readings_are_stored_with_their_time() {
    let bus = bus();
    advance(Duration::from_millis(250)).await;
    bus.publish(Source::Range, Event::DistanceMeasured { reading: RangeReading::Measured { cm: 42.0 } });
    let range = bus.snapshot().range.expect("a reading");
    assert_eq!(range.reading.cm(), Some(42.0));
    assert_eq!(range.at, Duration::from_millis(250));
}

#[tokio::test(start_paused = true)]
async fn the_owner_counts_as_seen_for_the_approval_window_after_leaving() {
    let bus = bus();
    let window = Duration::from_secs(10);
    assert!(!bus.snapshot().owner_seen_within(bus.since_start(), window), "never seen");
    let stranger_beside_owner = Event::IdentityObserved(Identity {
        face_present: true,
        faces: vec![
            Face { bbox: [0, 0, 90, 90], name: None, trust: Trust::Unknown, distance: None },
            Face { bbox: [200, 0, 60, 60], name: Some("Yassine".into()), trust: Trust::Owner, distance: Some(0.3) },
        ],
        owner_in_view: true,
        ..Identity::nobody()
    });
    bus.publish(Source::Vision, stranger_beside_owner);
    let state = bus.snapshot();
    assert!(state.owner_in_view, "an owner beside the primary face is in view");
    assert_eq!(state.trust, Trust::Unknown, "the primary face keeps its own trust");
    bus.publish(Source::Vision, nobody());
    advance(window).await;
    let state = bus.snapshot();
    assert!(!state.owner_in_view && state.owner_seen_within(bus.since_start(), window));
    advance(Duration::from_millis(1)).await;
    assert!(!bus.snapshot().owner_seen_within(bus.since_start(), window));
}

/// The owner as the primary face, with a stranger beside them.
fn owner_with_stranger() -> Event {
    Event::IdentityObserved(Identity {
        face_present: true,
        faces: vec![
            Face { bbox: [0, 0, 200, 200], name: Some("Yassine".into()), trust: Trust::Owner, distance: Some(0.2) },
            Face { bbox: [300, 0, 90, 90], name: None, trust: Trust::Unknown, distance: Some(1.3) },
        ],
        name: Some("Yassine".into()),
        trust: Trust::Owner,
        stable: true,
        owner_in_view: true,
        ..Identity::nobody()
    })
}

fn owner_alone() -> Event {
    Event::IdentityObserved(Identity {
        face_present: true,
        faces: vec![Face { bbox: [0, 0, 200, 200], name: Some("Yassine".into()), trust: Trust::Owner, distance: None }],
        name: Some("Yassine".into()),
        trust: Trust::Owner,
        stable: true,
        owner_in_view: true,
        ..Identity::nobody()
    })
}

/// An utterance of `spoken` that ends now, recorded in a new turn.
fn recorded(bus: &Bus, spoken: Duration) -> botronka_bus::TurnId {
    let turn = bus.next_turn();
    let duration_ms = u32::try_from(spoken.as_millis()).unwrap();
    bus.publish_in(Source::AudioIo, Some(turn), Event::UtteranceRecorded { duration_ms });
    turn
}

#[tokio::test(start_paused = true)]
async fn with_a_stranger_beside_the_owner_an_utterance_acts_with_the_strangers_trust() {
    let bus = bus();
    bus.publish(Source::Vision, owner_with_stranger());
    let state = bus.snapshot();
    assert_eq!(state.trust, Trust::Owner, "the face shown is still the owner's");
    let in_view = state.in_view();
    assert_eq!(
        (in_view.trust, in_view.faces, in_view.alone(), in_view.owner_alone()),
        (Trust::Unknown, 2, false, false)
    );
    let requester = in_view.requester();
    assert_eq!(
        (requester.person.as_deref(), requester.trust, requester.company),
        (Some("Yassine"), Trust::Unknown, true)
    );
    bus.publish(Source::Vision, owner_alone());
    assert!(bus.snapshot().in_view().owner_alone());
}

#[tokio::test(start_paused = true)]
async fn an_utterance_is_judged_by_who_was_in_view_while_it_was_spoken() {
    let bus = bus();
    // A stranger beside the owner while the words are said; they step back before the transcript.
    bus.publish(Source::Vision, owner_with_stranger());
    advance(Duration::from_millis(1500)).await;
    let turn = recorded(&bus, Duration::from_millis(1200));
    bus.publish(Source::Vision, owner_alone());
    advance(Duration::from_millis(800)).await;
    let state = bus.snapshot();
    assert!(state.in_view().owner_alone(), "alone by the time the transcript comes");
    let heard_from = state.heard_from(Some(turn));
    assert_eq!((heard_from.trust, heard_from.faces, heard_from.owner_alone()), (Trust::Unknown, 2, false));
    // Stepping back during the words counts too: the stranger was in view while they were spoken.
    advance(Duration::from_secs(5)).await;
    bus.publish(Source::Vision, owner_with_stranger());
    advance(Duration::from_millis(300)).await;
    bus.publish(Source::Vision, owner_alone());
    advance(Duration::from_millis(900)).await;
    let turn = recorded(&bus, Duration::from_millis(1500));
    assert_eq!(bus.snapshot().heard_from(Some(turn)).trust, Trust::Unknown);
    // A stranger who left before the words began does not count.
    advance(Duration::from_secs(5)).await;
    let turn = recorded(&bus, Duration::from_millis(1500));
    assert!(bus.snapshot().heard_from(Some(turn)).owner_alone());
    // An utterance not recorded (a wake phrase) acts for who is in view now.
    bus.publish(Source::Vision, owner_with_stranger());
    assert_eq!(bus.snapshot().heard_from(Some(bus.next_turn())).trust, Trust::Unknown);
}

#[tokio::test(start_paused = true)]
async fn an_utterance_that_began_with_someone_else_in_front_keeps_no_name() {
    let bus = bus();
    bus.publish(Source::Vision, seen(Some("anna"), Trust::Friend));
    advance(Duration::from_millis(700)).await;
    bus.publish(Source::Vision, owner_alone());
    advance(Duration::from_millis(700)).await;
    let turn = recorded(&bus, Duration::from_millis(1000));
    let heard_from = bus.snapshot().heard_from(Some(turn));
    assert_eq!((heard_from.person, heard_from.trust, heard_from.owner_in_view), (None, Trust::Friend, false));
}
