//! `audio_io` and `stt` together under paused time, with a scripted microphone (frames already
//! classified) and a fast fake transcriber in place of whisper: greetings, the mic opening only
//! while the state allows it, full duplex (speaking and moving never cut a person off, a beep is
//! heard as silence), cooldowns,
//! wake probes and the wake window, stale candidates, the STT budget, a lost microphone.

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use botronka_audio::echo::EchoReference;
use botronka_audio::mic::{Captured, FrameStream};
use botronka_audio::vad::Frame;
use botronka_audio::whisper::SttError;
use botronka_audio::{
    AudioConfig, Clip, ClipKind, Heard, HearingSettings, LoadTranscriber, Microphone, Transcriber, TurnEnd, VadConfig,
    clip_channel, run_audio_io, run_stt, transcriber_slot,
};
use botronka_bus::config::Seconds;
use botronka_bus::{ActorContext, Bus, Event, Face, Identity, Source, Speech, SpeechKind, Trust};
use botronka_testkit::{Probe, test_bus};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use crate::common;

fn config() -> AudioConfig {
    common::default_audio()
}

/// Frames at the real pace: silence unless speech was scripted; `lose` ends the stream with an error.
/// Each frame is stamped with when it was captured; `lag` makes them reach `audio_io` late, as on
/// a busy machine.
#[derive(Clone, Default)]
struct ScriptedMic {
    script: Arc<Mutex<VecDeque<Captured>>>,
    lag: Arc<Mutex<Duration>>,
}

impl ScriptedMic {
    fn speak(&self, frames: usize) {
        self.speak_at(frames, 1000);
    }

    /// Speech frames whose samples are all ±`level`.
    fn speak_at(&self, frames: usize, level: i16) {
        self.speak_cleaned(frames, level, 0.0);
    }

    /// Speech frames whose samples are all ±`level`, out of which a canceller took `echo_removed_db`.
    fn speak_cleaned(&self, frames: usize, level: i16, echo_removed_db: f32) {
        let samples: Vec<i16> = (0..480).map(|i| if i % 2 == 0 { level } else { -level }).collect();
        let mut script = self.script.lock().unwrap();
        script.extend((0..frames).map(|_| Captured::Frame {
            frame: Frame { samples: samples.clone(), speech: true, echo_removed_db },
            at: Instant::now(),
        }));
    }

    /// Frames captured from now on reach `audio_io` `lag` after their capture.
    fn lag(&self, lag: Duration) {
        *self.lag.lock().unwrap() = lag;
    }

    fn lose(&self) {
        self.script.lock().unwrap().push_back(Captured::Lost("device unplugged".into()));
    }
}

impl Microphone for ScriptedMic {
    fn open(&self, vad: &VadConfig, _echo: Option<EchoReference>) -> Result<FrameStream, botronka_audio::AudioError> {
        let (frames, stream) = mpsc::channel(64);
        let (script, lag) = (Arc::clone(&self.script), Arc::clone(&self.lag));
        let period = Duration::from_millis(u64::from(vad.frame_ms));
        let task = tokio::spawn(async move {
            let mut ticks = tokio::time::interval(period);
            let mut on_their_way = VecDeque::new();
            loop {
                let now = ticks.tick().await;
                let captured = match script.lock().unwrap().pop_front() {
                    Some(Captured::Frame { frame, .. }) => Captured::Frame { frame, at: now },
                    Some(lost) => lost,
                    None => Captured::Frame {
                        frame: Frame { samples: vec![0; 480], speech: false, echo_removed_db: 0.0 },
                        at: now,
                    },
                };
                on_their_way.push_back((now + *lag.lock().unwrap(), captured));
                while on_their_way.front().is_some_and(|(arrives, _)| *arrives <= now) {
                    let (_, captured) = on_their_way.pop_front().expect("one is due");
                    let lost = matches!(captured, Captured::Lost(_));
                    if frames.try_send(captured).is_err() && lost {
                        return;
                    }
                }
            }
        });
        Ok(FrameStream::new(stream, Box::new(botronka_bus::AbortOnDrop(task))))
    }
}

/// Hears `answer` in any clip with sound in it, after `takes`; silence is nothing.
#[derive(Debug)]
struct FakeStt {
    takes: Duration,
    answer: &'static str,
}

impl Transcriber for FakeStt {
    fn transcribe(
        &self,
        samples: Vec<f32>,
    ) -> Pin<Box<dyn Future<Output = Result<Option<String>, SttError>> + Send + '_>> {
        Box::pin(async move {
            tokio::time::sleep(self.takes).await;
            Ok(samples.iter().any(|&sample| sample != 0.0).then(|| self.answer.to_owned()))
        })
    }
}

struct Robot {
    bus: Bus,
    probe: Probe,
    mic: ScriptedMic,
    shutdown: CancellationToken,
    audio_io: tokio::task::JoinHandle<Result<(), botronka_audio::audio_io::MicError>>,
}

async fn start(stt: FakeStt) -> Robot {
    start_with(config(), stt).await
}

async fn start_with(config: AudioConfig, stt: FakeStt) -> Robot {
    start_playing(config, stt, EchoReference::default()).await
}

/// With the speaker's playback in `played`.
async fn start_playing(config: AudioConfig, stt: FakeStt, played: EchoReference) -> Robot {
    let bus = test_bus();
    let probe = Probe::new(&bus);
    let mic = ScriptedMic::default();
    let shutdown = CancellationToken::new();
    let ctx = ActorContext::new(bus.clone(), shutdown.clone());
    let (clips, inbox) = clip_channel();
    let transcriber: Arc<dyn Transcriber> = Arc::new(stt);
    let loaded = transcriber_slot();
    let turn_end = TurnEnd { transcriber: loaded.subscribe(), complete: Arc::new(whole) };
    let load: LoadTranscriber = Arc::new(move || Ok(Arc::clone(&transcriber)));
    let hearing = HearingSettings { audio: config.clone(), load: Some(load), inbox, loaded };
    tokio::spawn(run_stt(ctx.clone(), hearing));
    let microphone = Arc::new(mic.clone());
    let audio_io =
        tokio::spawn(async move { run_audio_io(ctx, &config, Some(microphone), clips, played, Some(turn_end)).await });
    // Both children subscribe before the test publishes.
    tokio::time::sleep(Duration::from_millis(1)).await;
    Robot { bus, probe, mic, shutdown, audio_io }
}

/// Cognition's judgement, for these tests: a stop and a question are whole requests.
fn whole(text: &str) -> bool {
    text == "stop" || text.ends_with('?')
}

fn someone(name: Option<&str>) -> Event {
    Event::IdentityObserved(Identity {
        face_present: true,
        faces: vec![Face { bbox: [0, 0, 50, 50], name: name.map(str::to_owned), trust: Trust::Friend, distance: None }],
        name: name.map(str::to_owned),
        trust: if name.is_some() { Trust::Friend } else { Trust::Unknown },
        stable: name.is_some(),
        ..Identity::nobody()
    })
}

fn said(text: &str) -> impl Fn(&Event) -> bool + '_ {
    move |event| matches!(event, Event::Say(speech) if speech.text == text)
}

#[tokio::test(start_paused = true)]
async fn a_face_is_greeted_then_heard_and_the_transcript_keeps_the_turn() {
    // No looks: the stt child transcribes the clip itself.
    let mut config = config();
    config.vad.look_ms = 0;
    let mut robot = start_with(config, FakeStt { takes: Duration::from_millis(900), answer: "turn left" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    let greeting = robot.probe.expect(Duration::from_secs(2), said("Greetings Anna.")).await;
    assert!(greeting.since_start() >= Duration::from_millis(800), "greeted after greeting.delay_s");
    assert!(greeting.since_start() < Duration::from_millis(900), "greeted on time, while the mic was open");
    robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::ListeningStarted)).await;
    robot.mic.speak(40);
    let recorded = robot.probe.expect(Duration::from_secs(5), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    let heard = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceTranscribed { .. })).await;
    assert!(matches!(&heard.event, Event::UtteranceTranscribed { text, stt_ms: 900 } if text == "turn left"));
    assert!(recorded.turn.is_some());
    assert_eq!(heard.turn, recorded.turn, "the transcript belongs to the recording's turn");
    assert_eq!(heard.since_start() - recorded.since_start(), Duration::from_millis(900));
}

#[tokio::test(start_paused = true)]
async fn a_person_talking_over_the_robot_is_heard_whole_while_it_speaks_and_moves() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "stop" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    let reply = Speech { text: "Moving forward.".into(), kind: SpeechKind::Reply };
    robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
    robot.bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    robot.mic.speak(20);
    tokio::time::sleep(Duration::from_millis(300)).await;
    robot.bus.publish(Source::Tts, Event::SpeechFinished(reply));
    let recorded = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    let Event::UtteranceRecorded { duration_ms } = recorded.event else { unreachable!() };
    assert!(duration_ms >= 600, "all 600 ms of speech are in the clip, not cut when the speech ended: {duration_ms}");
    robot
        .probe
        .expect(Duration::from_secs(1), |e| matches!(e, Event::UtteranceTranscribed { text, .. } if text == "stop"))
        .await;
}

#[tokio::test(start_paused = true)]
async fn the_buzzer_is_heard_as_silence_without_ending_the_recording() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "hello" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    // A beep alone is no speech.
    robot.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: true });
    robot.mic.speak(20);
    tokio::time::sleep(Duration::from_millis(700)).await;
    robot.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: false });
    let quiet = robot.probe.collect_for(Duration::from_secs(3)).await;
    assert!(!quiet.iter().any(|e| matches!(e.event, Event::UtteranceRecorded { .. })), "{quiet:?}");
    // Words, a beep in their middle, more words: one utterance.
    robot.mic.speak(10);
    tokio::time::sleep(Duration::from_millis(300)).await;
    robot.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: true });
    tokio::time::sleep(Duration::from_millis(200)).await;
    robot.bus.publish(Source::Buzzer, Event::BuzzerChanged { active: false });
    robot.mic.speak(10);
    let recorded = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    let Event::UtteranceRecorded { duration_ms } = recorded.event else { unreachable!() };
    assert!(duration_ms >= 800, "both halves and the beep's silence between them: {duration_ms}");
}

#[tokio::test(start_paused = true)]
async fn after_a_recording_the_mic_rests_for_the_cooldown() {
    let mut resting = config();
    resting.listen.cooldown_s = Seconds::new(0.2);
    for (config, expected) in [(config(), Duration::ZERO), (resting, Duration::from_millis(200))] {
        let mut robot = start_with(config, FakeStt { takes: Duration::from_millis(10), answer: "hello" }).await;
        robot.bus.publish(Source::Vision, someone(Some("Anna")));
        robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
        let finished = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::ListeningFinished)).await;
        let next = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::ListeningStarted)).await;
        let rest = next.since_start() - finished.since_start();
        assert_eq!(rest, expected, "the shipped cooldown is none: nothing said between recordings is lost");
    }
}

/// From the end of `frames` of speech scripted now to the transcript: (the delay, its stt_ms).
async fn speech_end_to_transcript(robot: &mut Robot, frames: usize) -> (Duration, u32) {
    robot.mic.speak(frames);
    let spoken = tokio::time::Instant::now() + Duration::from_millis(30 * frames as u64);
    let heard = robot.probe.expect(Duration::from_secs(5), |e| matches!(e, Event::UtteranceTranscribed { .. })).await;
    let Event::UtteranceTranscribed { stt_ms, .. } = heard.event else { unreachable!() };
    (tokio::time::Instant::now() - spoken, stt_ms)
}

#[tokio::test(start_paused = true)]
async fn a_whole_request_ends_the_turn_after_a_short_silence_with_the_words_already_heard() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(100), answer: "stop" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    let (delay, stt_ms) = speech_end_to_transcript(&mut robot, 20).await;
    let vad = &config().vad;
    assert!(delay >= Duration::from_millis(u64::from(vad.complete_silence_ms)), "{delay:?}");
    assert!(
        delay <= Duration::from_millis(u64::from(vad.complete_silence_ms) + 60),
        "not the long hangover: {delay:?}"
    );
    assert_eq!(stt_ms, 0, "the look's words are the transcript: not transcribed twice");
}

#[tokio::test(start_paused = true)]
async fn a_look_still_running_at_the_end_is_the_transcript_not_a_second_transcription() {
    // The look (900 ms) outlasts the long hangover: its words come as soon as it is done.
    let mut robot = start(FakeStt { takes: Duration::from_millis(900), answer: "turn left" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    let (delay, stt_ms) = speech_end_to_transcript(&mut robot, 20).await;
    let vad = &config().vad;
    let looked = Duration::from_millis(u64::from(vad.look_ms) + 900);
    assert!(delay.abs_diff(looked) <= Duration::from_millis(60), "{delay:?}");
    let waited = looked - Duration::from_millis(u64::from(vad.silence_ms));
    assert!(u64::from(stt_ms).abs_diff(waited.as_millis() as u64) <= 60, "waited for the look only: {stt_ms} ms");
}

#[tokio::test(start_paused = true)]
async fn words_that_may_go_on_wait_the_long_silence_and_a_pause_mid_sentence_is_not_cut() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(100), answer: "move forward" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    // "move forward" … 450 ms … "for three seconds": one utterance.
    let mut everything = Probe::new(&robot.bus);
    robot.mic.speak(20);
    tokio::time::sleep(Duration::from_millis(20 * 30 + 450)).await;
    let (delay, stt_ms) = speech_end_to_transcript(&mut robot, 20).await;
    let recorded: Vec<Event> = (everything.collect_for(Duration::from_millis(1)).await.iter())
        .filter(|e| matches!(e.event, Event::UtteranceRecorded { .. }))
        .map(|e| e.event.clone())
        .collect();
    let [Event::UtteranceRecorded { duration_ms }] = recorded[..] else { panic!("one utterance: {recorded:?}") };
    assert!(duration_ms >= 40 * 30 + 450, "both halves and the pause: {duration_ms}");
    let silence = Duration::from_millis(u64::from(config().vad.silence_ms));
    assert!(delay >= silence && delay <= silence + Duration::from_millis(60), "the long hangover: {delay:?}");
    assert_eq!(stt_ms, 0, "the look at the end is reused");
}

#[tokio::test(start_paused = true)]
async fn a_wake_phrase_opens_the_mic_without_a_face_for_the_window_then_probes_resume() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(400), answer: "Hello, Botronka." }).await;
    // Nobody in view: probes run without listening events.
    tokio::time::sleep(Duration::from_millis(500)).await;
    robot.mic.speak(20);
    robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::WakeCandidateRecorded { .. })).await;
    let woke = robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::WakePhraseDetected { .. })).await;
    let Event::WakePhraseDetected { window_s, stt_ms, .. } = &woke.event else { unreachable!() };
    assert_eq!((*window_s, *stt_ms), (13.0, 400), "window_s + max(1 s, STT time)");
    robot.probe.expect(Duration::from_millis(10), |e| matches!(e, Event::Beep { .. })).await;
    let listening = robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::ListeningStarted)).await;
    assert!(listening.since_start() - woke.since_start() <= Duration::from_millis(300), "the probe gave way at once");
    // Listening continues until the window closes, then only probes.
    let rest = robot.probe.collect_for(Duration::from_secs(20)).await;
    let last_listening =
        rest.iter().filter(|e| matches!(e.event, Event::ListeningStarted)).map(|e| e.since_start()).max();
    let closes = woke.since_start() + Duration::from_secs(13);
    assert!(last_listening.is_some_and(|at| at < closes), "listening only inside the window");
    assert!(rest.iter().all(|e| !matches!(e.event, Event::ListeningStarted) || e.since_start() < closes));
}

#[tokio::test(start_paused = true)]
async fn a_greeting_alone_does_not_wake_it() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(300), answer: "Hey you." }).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    robot.mic.speak(20);
    robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::WakeCandidateRecorded { .. })).await;
    let after = robot.probe.collect_for(Duration::from_secs(3)).await;
    assert!(!after.iter().any(|e| matches!(e.event, Event::WakePhraseDetected { .. } | Event::ListeningStarted)));
}

#[tokio::test(start_paused = true)]
async fn a_transcription_over_budget_is_answered_with_sorry() {
    let mut robot = start(FakeStt { takes: Duration::from_secs(60), answer: "hello" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    robot.mic.speak(30);
    let recorded = robot.probe.expect(Duration::from_secs(5), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    let failed = robot.probe.expect(Duration::from_secs(11), |e| matches!(e, Event::TranscriptionFailed { .. })).await;
    assert_eq!(failed.since_start() - recorded.since_start(), config().stt.timeout_s.duration());
    let sorry = robot.probe.expect(Duration::from_millis(10), said("Sorry, I did not catch that.")).await;
    assert_eq!(sorry.turn, recorded.turn);
}

#[tokio::test(start_paused = true)]
async fn a_lost_microphone_fails_the_child_so_the_supervisor_restarts_it() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "hello" }).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    robot.mic.lose();
    let result = tokio::time::timeout(Duration::from_secs(1), robot.audio_io).await.expect("ends").expect("no panic");
    assert!(result.is_err_and(|error| error.to_string().contains("device unplugged")));
    let reported = robot.probe.expect(Duration::from_millis(10), |e| matches!(e, Event::AudioFailed { .. })).await;
    assert!(matches!(&reported.event, Event::AudioFailed { error } if error.contains("device unplugged")));
    robot.shutdown.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_wake_candidate_that_waited_too_long_is_dropped() {
    // The transcriber is busy with an utterance for 6 s; a candidate recorded meanwhile is stale.
    let mut config = config();
    config.wake.candidate_max_age_s = Seconds::new(4.0);
    let (clips, inbox) = clip_channel();
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let stt: Arc<dyn Transcriber> = Arc::new(FakeStt { takes: Duration::from_secs(6), answer: "Hello Botronka" });
    let load: LoadTranscriber = Arc::new(move || Ok(Arc::clone(&stt)));
    let hearing = HearingSettings { audio: config, load: Some(load), inbox, loaded: transcriber_slot() };
    tokio::spawn(run_stt(ctx, hearing));
    let clip =
        |kind| Clip { kind, samples: vec![500; 4800], turn: None, ended_at: bus.since_start(), heard: Heard::Nothing };
    clips.send(clip(ClipKind::Utterance)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    clips.send(clip(ClipKind::WakeCandidate)).await.unwrap();
    let events = probe.collect_for(Duration::from_secs(20)).await;
    assert!(!events.iter().any(|e| matches!(e.event, Event::WakePhraseDetected { .. })), "{events:?}");
    clips.send(clip(ClipKind::WakeCandidate)).await.unwrap();
    probe.expect(Duration::from_secs(7), |e| matches!(e, Event::WakePhraseDetected { .. })).await;
}

#[tokio::test(start_paused = true)]
async fn after_a_greeting_the_mic_is_open_for_the_answer_even_while_the_agent_thinks() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "hello" }).await;
    // The agent is thinking about an earlier turn: full duplex listens all the same.
    robot.bus.publish(Source::Stt, Event::UtteranceTranscribed { text: "tell me a story".into(), stt_ms: 5 });
    robot.bus.publish(Source::Agent, Event::LlmThinkingChanged { thinking: true });
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    let greeting = robot.probe.expect(Duration::from_secs(2), said("Greetings Anna.")).await;
    robot.bus.publish(
        Source::Tts,
        Event::SpeechStarted(Speech { text: "Greetings Anna.".into(), kind: SpeechKind::Greeting }),
    );
    robot.mic.speak(20);
    let recorded = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    assert!(recorded.since_start() < greeting.since_start() + Duration::from_secs(2), "heard during the greeting");
}

#[tokio::test(start_paused = true)]
async fn the_robots_own_voice_is_dropped_and_what_a_person_says_over_it_is_kept() {
    for (heard, kept) in [("Hello there, Anna.", None), ("Hello there. Stop!", Some("Stop!"))] {
        let mut robot = start(FakeStt { takes: Duration::from_millis(200), answer: heard }).await;
        robot.bus.publish(Source::Vision, someone(Some("Anna")));
        robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
        let reply = Speech { text: "Hello there, Anna.".into(), kind: SpeechKind::Reply };
        robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
        robot.mic.speak(20);
        tokio::time::sleep(Duration::from_millis(600)).await;
        robot.bus.publish(Source::Tts, Event::SpeechFinished(reply));
        let events = robot.probe.collect_for(Duration::from_secs(3)).await;
        let transcribed = events.iter().find_map(|e| match &e.event {
            Event::UtteranceTranscribed { text, .. } => Some(text.as_str()),
            _ => None,
        });
        let own = events.iter().any(|e| matches!(&e.event, Event::OwnVoiceHeard { text } if text == heard));
        assert_eq!((transcribed, own), (kept, kept.is_none()), "{heard:?}: {events:?}");
    }
}

#[tokio::test(start_paused = true)]
async fn the_robots_echo_is_no_speech_and_a_louder_voice_over_it_barges_in_and_is_heard() {
    let played = EchoReference::default();
    let mut robot =
        start_playing(config(), FakeStt { takes: Duration::from_millis(100), answer: "wait a moment" }, played.clone())
            .await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    let reply = Speech { text: "Let me tell you a long story.".into(), kind: SpeechKind::Reply };
    robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
    played.playing(vec![0.8; 16_000 * 10]);
    // Its own voice comes back 8 dB down: no speech, however long.
    robot.mic.speak_at(60, 9_800);
    let echo = robot.probe.collect_for(Duration::from_secs(3)).await;
    assert!(
        !echo.iter().any(|e| matches!(e.event, Event::BargeIn | Event::UtteranceRecorded { .. })),
        "the echo is neither a barge-in nor speech: {echo:?}"
    );
    // Someone louder than any echo can be: a barge-in after barge_in_ms, and their words are heard.
    robot.mic.speak_at(30, 30_000);
    let onset = tokio::time::Instant::now();
    robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::BargeIn)).await;
    let after = onset.elapsed();
    let barge_in = Duration::from_millis(u64::from(config().duplex.barge_in_ms));
    // (the first loud frame comes at the mic's next 30 ms tick)
    let frame = Duration::from_millis(30);
    assert!(after + frame >= barge_in && after <= barge_in + frame, "barge-in after {after:?}");
    played.stopped();
    robot.bus.publish(Source::Tts, Event::SpeechInterrupted(reply));
    let recorded = robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    let Event::UtteranceRecorded { duration_ms } = recorded.event else { unreachable!() };
    assert!(duration_ms >= 900, "the whole 900 ms of their speech: {duration_ms}");
    robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::UtteranceTranscribed { .. })).await;
}

/// A person quieter than the robot's voice at the mic: the echo gate alone takes them for its echo,
/// but in frames the canceller cleaned (it says it took 20 dB of echo out) they are someone.
#[tokio::test(start_paused = true)]
async fn a_person_softer_than_the_robots_echo_barges_in_once_the_canceller_has_cleaned_the_frames() {
    let played = EchoReference::default();
    let mut robot =
        start_playing(config(), FakeStt { takes: Duration::from_millis(100), answer: "wait" }, played.clone()).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    let reply = Speech { text: "Let me tell you a long story.".into(), kind: SpeechKind::Reply };
    robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
    played.playing(vec![0.8; 16_000 * 10]);
    // The robot's echo comes back at 0.3 of the played level; the person at 0.2 (−12 dB under
    // what the speaker plays, 3.5 dB under its echo). Uncancelled, Geigel's rule (0.5 × 0.8 = 0.4)
    // takes them both for the echo.
    robot.mic.speak_at(30, 7_900);
    robot.mic.speak_at(30, 6_500);
    let uncancelled = robot.probe.collect_for(Duration::from_secs(2)).await;
    assert!(
        !uncancelled.iter().any(|e| matches!(e.event, Event::BargeIn | Event::UtteranceRecorded { .. })),
        "uncancelled, a voice under the echo's reach is taken for it: {uncancelled:?}"
    );
    // Cleaned: the echo left is 20 dB down (0.03), believed up to 10 dB (the gate allows 0.13).
    robot.mic.speak_cleaned(30, 800, 20.0);
    let residue = robot.probe.collect_for(Duration::from_secs(1)).await;
    assert!(
        !residue.iter().any(|e| matches!(e.event, Event::BargeIn | Event::UtteranceRecorded { .. })),
        "what the canceller left of the echo is no speech: {residue:?}"
    );
    // The person over the cleaned echo: 0.2 of full scale.
    robot.mic.speak_cleaned(30, 6_500, 20.0);
    robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::BargeIn)).await;
    played.stopped();
    robot.bus.publish(Source::Tts, Event::SpeechInterrupted(reply));
    robot.probe.expect(Duration::from_secs(3), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
}

#[tokio::test(start_paused = true)]
async fn the_robots_voice_over_its_motors_hum_is_no_speech_and_a_person_over_both_barges_in() {
    let played = EchoReference::default();
    let mut robot =
        start_playing(config(), FakeStt { takes: Duration::from_millis(100), answer: "stop" }, played.clone()).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    robot.bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    let reply = Speech { text: "Moving forward, and telling you a story.".into(), kind: SpeechKind::Reply };
    robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
    played.playing(vec![0.8; 16_000 * 10]);
    // The hum (peak 0.09), then the robot's voice over it: its echo 8 dB down plus the hum peaks at
    // 0.46, above the 0.4 that the echo alone may reach.
    robot.mic.speak_at(40, 3_000);
    robot.mic.speak_at(20, 15_000);
    let heard = robot.probe.collect_for(Duration::from_secs(2)).await;
    assert!(
        !heard.iter().any(|e| matches!(e.event, Event::BargeIn | Event::UtteranceRecorded { .. })),
        "voice and hum are the robot's own: {heard:?}"
    );
    robot.mic.speak_at(30, 30_000);
    robot.probe.expect(Duration::from_secs(1), |e| matches!(e, Event::BargeIn)).await;
}

#[tokio::test(start_paused = true)]
async fn a_person_talking_as_the_motors_start_is_heard_their_words_never_become_the_noise_floor() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "stop" }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    // "stop!" as the robot sets off: their words, then the motors' hum.
    robot.mic.speak_at(15, 8_000);
    robot.mic.speak_at(60, 2_000);
    tokio::time::sleep(Duration::from_millis(95)).await;
    robot.bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    robot.probe.expect(Duration::from_secs(5), |e| matches!(e, Event::UtteranceRecorded { .. })).await;
    robot
        .probe
        .expect(Duration::from_secs(1), |e| matches!(e, Event::UtteranceTranscribed { text, .. } if text == "stop"))
        .await;
}

/// On a busy machine frames reach `audio_io` late: the quiet captured before the motors started,
/// read after they did, is not the floor their hum is judged by.
#[tokio::test(start_paused = true)]
async fn the_motors_hum_is_no_speech_when_the_frames_before_it_are_read_late() {
    let mut robot = start(FakeStt { takes: Duration::from_millis(10), answer: "I'm a robot." }).await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    robot.mic.lag(Duration::from_millis(300));
    tokio::time::sleep(Duration::from_millis(600)).await;
    robot.bus.publish(Source::Motion, Event::MotionChanged { moving: true });
    // webrtc-vad calls a loud hum speech; only the floor tells it apart.
    robot.mic.speak_at(100, 2_000);
    let heard = robot.probe.collect_for(Duration::from_secs(4)).await;
    assert!(
        !heard.iter().any(|e| matches!(e.event, Event::UtteranceRecorded { .. })),
        "the hum is the robot's own: {heard:?}"
    );
}

/// On a busy machine frames reach `audio_io` late: the robot's echo is judged against what the
/// speaker played when it was captured, not when it is read.
#[tokio::test(start_paused = true)]
async fn the_robots_echo_read_late_is_still_its_own() {
    let played = EchoReference::default();
    let mut robot =
        start_playing(config(), FakeStt { takes: Duration::from_millis(10), answer: "a long story" }, played.clone())
            .await;
    robot.bus.publish(Source::Vision, someone(Some("Anna")));
    robot.probe.expect(Duration::from_secs(2), |e| matches!(e, Event::ListeningStarted)).await;
    robot.mic.lag(Duration::from_millis(700));
    let reply = Speech { text: "Let me tell you a long story.".into(), kind: SpeechKind::Reply };
    robot.bus.publish(Source::Tts, Event::SpeechStarted(reply.clone()));
    played.playing(vec![0.8; 16_000]);
    robot.mic.speak_at(33, 9_800);
    tokio::time::sleep(Duration::from_secs(1)).await;
    played.stopped();
    robot.bus.publish(Source::Tts, Event::SpeechFinished(reply));
    let heard = robot.probe.collect_for(Duration::from_secs(4)).await;
    assert!(
        !heard.iter().any(|e| matches!(e.event, Event::BargeIn | Event::UtteranceRecorded { .. })),
        "its own voice, however late it is read: {heard:?}"
    );
}
