//! The `audio_io` child: when to open the microphone, recordings, wake probes and greetings.
//!
//! ```text
//!            ┌──────────── greeting due? ──▶ Say(Greeting)
//!            ▼
//!  ┌─▶ decide ── can_open_mic ──▶ LISTENING: ListeningStarted … ListeningFinished
//!  │     │                                        speech ──▶ UtteranceRecorded + clip (new turn) ──▶ stt
//!  │     ├─ wake.enabled and can_probe_wake ──▶ PROBE (no listening events, shorter limits)
//!  │     │                                        speech ──▶ WakeCandidateRecorded + clip ──▶ stt
//!  │     └─ otherwise ──▶ wait listen.poll_s
//!  └──── rest listen.cooldown_s (wake.poll_s after a probe)
//! ```
//!
//! Full duplex: the mic stays open while the robot speaks, thinks and moves, so a person can talk
//! over it and stop it by voice. Nothing holds the mic open after a greeting: it is open anyway
//! while the face that was greeted is in view. While the buzzer sounds its frames count as silence
//! (`mic_muted`); frames the robot's own voice explains ([`EchoGate`]) are not speech (their sound
//! is kept, so a person who starts under the robot's voice is heard whole, and the robot's words in
//! a transcript go to the own-voice filter). Speech its voice does not explain, for
//! `duplex.barge_in_ms` while it plays, is someone talking over it: `BargeIn`, and the TTS child
//! cuts the phrase. Greetings are spoken when due, never while someone is already talking. While
//! not recording, captured frames are discarded. The mic permission comes from the state store
//! ([`RuntimeState::can_open_mic`], [`RuntimeState::can_probe_wake`]); a probe that has heard
//! nothing yet gives way to listening as soon as that opens.
//!
//! Greetings ([`Greeter`]): `greeting.delay_s` after a face arrives, and again only after
//! `greeting.idle_s` without one; by name when the person is known (a name recognised while the
//! greeting waits is used), `greeting.unknown_text` otherwise. When the greeting is due while the
//! face matches a known person whose name has not passed the stability gate yet, the greeter waits
//! up to `greeting.settle_s` for it instead of asking a known person who they are.

use std::sync::Arc;
use std::time::Duration;

use botronka_bus::{ActorContext, Delivery, Event, Identity, RuntimeState, Source, Speech, SpeechKind, Subscriber};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use crate::clip::{Clip, ClipKind, Heard, Looking};
use crate::echo::{EchoGate, EchoReference};
use crate::endpoint::{Endpointer, LookLimits, Step};
use crate::mic::{Captured, FrameStream, Microphone};
use crate::stt::Transcriber;
use crate::vad::{Limits, NoiseFloor, Outcome};
use crate::{AudioConfig, GreetingConfig, SAMPLE_RATE};

/// The transcriber `stt` has loaded (`None` until it has), shared for the looks at the end of an
/// utterance.
pub type LoadedTranscriber = watch::Receiver<Option<Arc<dyn Transcriber>>>;

/// What ends a turn early: the transcriber for looks, and cognition's judgement of the words.
#[derive(Clone)]
pub struct TurnEnd {
    /// Where `stt` shares its loaded transcriber; a recording looks at the words so far only once one is
    /// loaded.
    pub transcriber: LoadedTranscriber,
    /// The words so far are a whole request (`botronka_cognition::turn_end::is_complete` with the
    /// robot's grammar).
    pub complete: Arc<dyn Fn(&str) -> bool + Send + Sync>,
}

impl std::fmt::Debug for TurnEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TurnEnd").finish_non_exhaustive()
    }
}

/// Why the microphone child stopped.
#[derive(Debug, thiserror::Error)]
pub enum MicError {
    /// The microphone could not be opened when the child started.
    #[error("the microphone could not be opened: {0}")]
    Open(#[source] crate::AudioError),
    /// The device failed, or its capture stream ended, while the child ran (the reason, for the log).
    #[error("the microphone was lost: {0}")]
    Lost(String),
}

/// The greeting rules: when a face is greeted, and with what words (pure).
#[derive(Debug)]
pub struct Greeter {
    config: GreetingConfig,
    greeted: bool,
    face: bool,
    lost_at: Option<Duration>,
    pending: Option<PendingGreeting>,
}

#[derive(Debug)]
struct PendingGreeting {
    due: Duration,
    name: Option<String>,
    /// The face matches a known person whose name is not stable yet.
    settling: bool,
}

impl Greeter {
    /// Greeting rules from `[audio.greeting]`, before any face has been seen or greeted.
    pub fn new(config: &GreetingConfig) -> Greeter {
        Greeter { config: config.clone(), greeted: false, face: false, lost_at: None, pending: None }
    }

    /// Takes in who vision sees.
    pub fn observe(&mut self, identity: &Identity, now: Duration) {
        let settling = identity.name.is_none() && identity.faces.first().is_some_and(|face| face.name.is_some());
        if identity.face_present && !self.face {
            let idle = self.lost_at.map_or(Duration::MAX, |lost| now.saturating_sub(lost));
            if !self.greeted || idle >= self.config.idle_s.duration() {
                let due = now + self.config.delay_s.duration();
                self.pending = Some(PendingGreeting { due, name: identity.name.clone(), settling });
            }
        } else if !identity.face_present && self.face {
            self.lost_at = Some(now);
        }
        if identity.face_present
            && let Some(pending) = &mut self.pending
        {
            if identity.name.is_some() {
                pending.name.clone_from(&identity.name);
            }
            pending.settling = settling;
        }
        self.face = identity.face_present;
    }

    /// The greeting to speak now, if one is due.
    pub fn due(&mut self, now: Duration) -> Option<String> {
        let pending = self.pending.as_ref().filter(|pending| now >= pending.due)?;
        let text = match &pending.name {
            Some(name) => self.config.known_template.replace("{name}", name),
            None if pending.settling => {
                if now < pending.due + self.config.settle_s.duration() {
                    return None;
                }
                tracing::info!("no greeting: the face looks like someone known, but recognition has not settled");
                self.pending = None;
                return None;
            }
            None => self.config.unknown_text.clone(),
        };
        self.pending = None;
        self.greeted = true;
        Some(text)
    }
}

/// Runs until shutdown; without a microphone it only greets (the simulator's text mode hands
/// transcripts to the agent itself). A microphone that fails to open or is lost is reported
/// (`AudioFailed`) and fails the child, which the supervisor restarts with backoff.
pub async fn run_audio_io(
    ctx: ActorContext,
    config: &AudioConfig,
    microphone: Option<Arc<dyn Microphone>>,
    clips: mpsc::Sender<Clip>,
    played: EchoReference,
    turn_end: Option<TurnEnd>,
) -> Result<(), MicError> {
    let bus = ctx.bus.clone();
    listen(ctx, config, microphone, &clips, played, turn_end).await.inspect_err(|error| {
        bus.publish(Source::AudioIo, Event::AudioFailed { error: error.to_string() });
    })
}

async fn listen(
    ctx: ActorContext,
    config: &AudioConfig,
    microphone: Option<Arc<dyn Microphone>>,
    clips: &mpsc::Sender<Clip>,
    played: EchoReference,
    turn_end: Option<TurnEnd>,
) -> Result<(), MicError> {
    let clips = clips.clone();
    let stream = match microphone {
        Some(microphone) => {
            let echo = config.duplex.echo_canceller.then(|| played.clone());
            Some(microphone.open(&config.vad, echo).map_err(MicError::Open)?)
        }
        None => {
            tracing::info!(child = %Source::AudioIo, "no microphone: the robot greets but cannot hear");
            None
        }
    };
    let mut ear = Ear {
        clips,
        identities: ctx.bus.subscribe("audio_io"),
        state: ctx.bus.watch_state(),
        greeter: Greeter::new(&config.greeting),
        stream,
        ctx,
        echo: Echo {
            played,
            gate: config.duplex.echo_gate(),
            frame: Duration::from_millis(u64::from(config.vad.frame_ms)),
            barge_in: config.duplex.barge_in.then(|| config.duplex.barge_in_ms.div_ceil(config.vad.frame_ms)),
        },
        turn_end,
        looks: LookLimits::from_config(&config.vad),
        floor: NoiseFloor::from_config(&config.vad),
        was_moving: false,
        hum_due: None,
        since_speech: u32::MAX,
    };
    let (normal, probe) = (Limits::normal(&config.vad), Limits::wake_probe(&config.vad, &config.wake));
    loop {
        ear.greet_if_due();
        let now = ear.ctx.bus.since_start();
        let state = ear.state.borrow_and_update().clone();
        let rest = if ear.stream.is_none() {
            config.listen.poll_s.duration()
        } else if state.can_open_mic(now) {
            let Some(()) = ear.record(ClipKind::Utterance, normal).await? else { return Ok(()) };
            config.listen.cooldown_s.duration()
        } else if config.wake.enabled && state.can_probe_wake(now) {
            let Some(()) = ear.record(ClipKind::WakeCandidate, probe).await? else { return Ok(()) };
            config.wake.poll_s.duration()
        } else {
            config.listen.poll_s.duration()
        };
        if ear.wait(rest).await?.is_none() {
            return Ok(());
        }
    }
}

/// The child's inputs while it runs.
struct Ear {
    ctx: ActorContext,
    clips: mpsc::Sender<Clip>,
    identities: Subscriber,
    state: watch::Receiver<RuntimeState>,
    greeter: Greeter,
    /// `None` without a microphone.
    stream: Option<FrameStream>,
    echo: Echo,
    turn_end: Option<TurnEnd>,
    looks: Option<LookLimits>,
    floor: NoiseFloor,
    /// The motors were running at the last frame.
    was_moving: bool,
    /// The motors started and the noise floor has not learned their hum yet.
    hum_due: Option<HumDue>,
    /// Frames since the last one that was speech (the final verdict, echo gate included).
    since_speech: u32,
}

/// Frames without speech that make a pause in someone's talking (150 ms).
const TALK_PAUSE_FRAMES: u32 = 5;

/// The motors started: the noise floor is to learn their hum.
#[derive(Clone, Copy, Debug)]
struct HumDue {
    /// When they started, on the frames' clock.
    started: Instant,
    /// Someone was talking as they started: the floor waits for a pause in their words.
    over_talk: bool,
}

/// The robot's own voice in what the mic hears.
struct Echo {
    played: EchoReference,
    gate: EchoGate,
    frame: Duration,
    /// Frames of unexplained speech while the robot plays that make a barge-in; `None`: off.
    barge_in: Option<u32>,
}

/// How often a due greeting is looked for while waiting or recording.
const GREETING_CHECK: Duration = Duration::from_millis(50);

impl Ear {
    fn greet_if_due(&mut self) {
        let now = self.ctx.bus.since_start();
        if let Some(text) = self.greeter.due(now) {
            self.ctx.bus.publish(Source::AudioIo, Event::Say(Speech { text, kind: SpeechKind::Greeting }));
        }
    }

    /// Waits `rest`, discarding frames and keeping the greeter informed; `None` at shutdown.
    async fn wait(&mut self, rest: Duration) -> Result<Option<()>, MicError> {
        let until = tokio::time::Instant::now() + rest;
        let mut greeting_check = tokio::time::interval(GREETING_CHECK);
        loop {
            tokio::select! {
                () = self.ctx.shutdown.cancelled() => return Ok(None),
                () = tokio::time::sleep_until(until) => return Ok(Some(())),
                _ = greeting_check.tick() => self.greet_if_due(),
                captured = next_frame(&mut self.stream) => match captured {
                    Some(Captured::Frame { mut frame, at }) => {
                        self.hear(&mut frame, at);
                        self.heard(frame.speech, at);
                    }
                    other => lost(other)?,
                },
                delivery = self.identities.recv() => match delivery {
                    Some(delivery) => self.observe(delivery),
                    None => return Ok(None),
                },
            }
        }
    }

    /// The noise floor's verdict on a frame captured `at`, relearned when the motors start (their
    /// hum is the robot's own, known from the moment it starts).
    ///
    /// The floor is relearned from the first frame captured wholly after the start, however late
    /// it is read: relearned from a frame captured before (queued while the machine was busy),
    /// it would stay below the hum, and the hum would be speech for a second (whisper heard "I'm
    /// a robot." in it). Someone talking as the motors start (a "stop!" as the robot sets off)
    /// must not become the floor: the relearn waits for a pause in their words, and until then
    /// the hum may count as speech (the floor learns it within
    /// [`NOISE_WINDOW`](crate::vad::NOISE_WINDOW) frames anyway).
    fn hear(&mut self, frame: &mut crate::vad::Frame, at: Instant) {
        let (moving, since) = {
            let state = self.state.borrow();
            (state.moving, state.moving_since)
        };
        if !moving {
            self.hum_due = None;
        } else if !self.was_moving {
            let started = self.ctx.bus.started() + since;
            self.hum_due = Some(HumDue { started, over_talk: self.since_speech < TALK_PAUSE_FRAMES });
        }
        self.was_moving = moving;
        if let Some(due) = self.hum_due
            && at.checked_sub(self.echo.frame).is_some_and(|first_sample| first_sample >= due.started)
            && (!due.over_talk || self.since_speech >= TALK_PAUSE_FRAMES)
        {
            self.floor.relearn();
            self.hum_due = None;
        }
        self.floor.judge(frame);
    }

    /// Keeps the final verdict on a frame captured `at`, for telling when someone pauses.
    fn heard(&mut self, speech: bool, at: Instant) {
        self.since_speech = if speech { 0 } else { self.since_speech.saturating_add(1) };
        if let Some(due) = &mut self.hum_due
            && at <= due.started
        {
            due.over_talk = self.since_speech < TALK_PAUSE_FRAMES;
        }
    }

    fn observe(&mut self, delivery: Delivery) {
        if let Delivery::Event(envelope) = delivery
            && let Some(identity) = envelope.observed_identity()
        {
            self.greeter.observe(identity, envelope.since_start());
        }
    }

    /// One recording; `None` at shutdown.
    async fn record(&mut self, kind: ClipKind, limits: Limits) -> Result<Option<()>, MicError> {
        let Some(stream) = self.stream.as_mut() else { return Ok(Some(())) };
        if let Some(error) = stream.drain() {
            return Err(MicError::Lost(error));
        }
        let bus = self.ctx.bus.clone();
        let listening = kind == ClipKind::Utterance;
        if listening {
            bus.publish(Source::AudioIo, Event::ListeningStarted);
        }
        let transcriber = match (&self.turn_end, self.looks) {
            (Some(turn_end), Some(_)) if listening => turn_end.transcriber.borrow().clone(),
            _ => None,
        };
        let looks = self.looks.filter(|_| transcriber.is_some());
        let mut recording = Endpointer::new(limits, looks);
        let mut looking: Option<Looking> = None;
        let mut greeting_check = tokio::time::interval(GREETING_CHECK);
        // Frames in a row of speech the robot's voice does not explain, while it plays.
        let mut over_the_robot = 0;
        let outcome = loop {
            tokio::select! {
                () = self.ctx.shutdown.cancelled() => break None,
                // A greeting never interrupts someone already talking.
                _ = greeting_check.tick(), if !recording.heard_speech() => self.greet_if_due(),
                captured = next_frame(&mut self.stream) => match captured {
                    Some(Captured::Frame { mut frame, at }) => {
                        self.hear(&mut frame, at);
                        let playing = {
                            let state = self.state.borrow();
                            // The motors' hum under the robot's voice; without them the floor would
                            // be the echo itself while the robot talks on, and blunt the barge-in.
                            let hum = if state.moving { self.floor.peak() } else { 0.0 };
                            let echo = self.echo.gate.explains(
                                &self.echo.played,
                                &frame,
                                self.echo.frame,
                                at,
                                hum,
                            );
                            if state.mic_muted() {
                                frame.silence();
                            } else if echo {
                                // Not speech, but kept: the start of someone's words may be under it.
                                frame.speech = false;
                            }
                            state.tts_playing
                        };
                        self.heard(frame.speech, at);
                        over_the_robot = if playing && frame.speech { over_the_robot + 1 } else { 0 };
                        if listening && self.echo.barge_in == Some(over_the_robot) {
                            tracing::info!("someone is talking over the robot");
                            bus.publish(Source::AudioIo, Event::BargeIn);
                        }
                        match recording.push(&frame) {
                            Step::Listen => {}
                            Step::Look(samples) => {
                                looking = transcriber.clone().map(|transcriber| -> Looking {
                                    Box::pin(async move {
                                        transcriber.transcribe(crate::wav::pcm_to_f32(&samples)).await.ok().flatten()
                                    })
                                });
                            }
                            Step::DropLook => looking = None,
                            Step::End(outcome, words) => break Some((outcome, words.map_or(Heard::Nothing, Heard::Words))),
                            Step::EndWhenLooked(outcome) => {
                                let heard = looking.take().map_or(Heard::Nothing, Heard::looking);
                                break Some((outcome, heard));
                            }
                        }
                    }
                    other => {
                        if listening {
                            bus.publish(Source::AudioIo, Event::ListeningFinished);
                        }
                        lost(other)?;
                    }
                },
                words = look_done(&mut looking) => {
                    looking = None;
                    let complete = words.as_deref().is_some_and(|text| self.turn_end.as_ref().is_some_and(|end| (end.complete)(text)));
                    tracing::debug!(?words, complete, "looked at the words so far");
                    if let Step::End(outcome, words) = recording.heard(words, complete) {
                        break Some((outcome, words.map_or(Heard::Nothing, Heard::Words)));
                    }
                }
                changed = self.state.changed() => {
                    if changed.is_err() {
                        break None;
                    }
                    // Woken, approached or moved before anyone spoke in this probe: listen properly now.
                    let now = bus.since_start();
                    if kind == ClipKind::WakeCandidate
                        && self.state.borrow_and_update().can_open_mic(now)
                        && !recording.heard_speech()
                    {
                        break Some((Outcome::NoSpeech, Heard::Nothing));
                    }
                }
                delivery = self.identities.recv() => match delivery {
                    Some(delivery) => self.observe(delivery),
                    None => break None,
                },
            }
        };
        if listening {
            bus.publish(Source::AudioIo, Event::ListeningFinished);
        }
        let Some((outcome, heard)) = outcome else { return Ok(None) };
        if let Outcome::Speech { samples, .. } = outcome {
            let duration_ms = (samples.len() as u64 * 1000 / u64::from(SAMPLE_RATE)) as u32;
            let turn = match kind {
                ClipKind::Utterance => {
                    let turn = bus.next_turn();
                    bus.publish_in(Source::AudioIo, Some(turn), Event::UtteranceRecorded { duration_ms });
                    Some(turn)
                }
                ClipKind::WakeCandidate => {
                    bus.publish(Source::AudioIo, Event::WakeCandidateRecorded { duration_ms });
                    None
                }
            };
            let clip = Clip { kind, samples, turn, ended_at: bus.since_start(), heard };
            if self.clips.try_send(clip).is_err() {
                tracing::warn!(?kind, "speech dropped: STT is not keeping up");
            }
        }
        Ok(Some(()))
    }
}

/// The look's words when it is done; never, without a look in flight.
async fn look_done(looking: &mut Option<Looking>) -> Option<String> {
    match looking {
        Some(look) => look.await,
        None => std::future::pending().await,
    }
}

/// The next frame; never, without a microphone.
async fn next_frame(stream: &mut Option<FrameStream>) -> Option<Captured> {
    match stream {
        Some(stream) => stream.recv().await,
        None => std::future::pending().await,
    }
}

/// A stream item outside a recording: frames are discarded, a lost device is an error.
fn lost(captured: Option<Captured>) -> Result<(), MicError> {
    match captured {
        Some(Captured::Frame { .. }) => Ok(()),
        Some(Captured::Lost(error)) => Err(MicError::Lost(error)),
        None => Err(MicError::Lost("the capture stream ended".into())),
    }
}

#[cfg(test)]
mod tests {
    use botronka_bus::{Face, Trust};

    use super::*;
    use botronka_bus::config::Seconds;

    fn config() -> GreetingConfig {
        GreetingConfig {
            idle_s: Seconds::new(20.0),
            delay_s: Seconds::new(0.8),
            settle_s: Seconds::new(2.0),
            known_template: "Greetings {name}.".into(),
            unknown_text: "Hi, who are you?".into(),
        }
    }

    fn seen(name: Option<&str>, match_: Option<&str>) -> Identity {
        Identity {
            face_present: true,
            faces: vec![Face {
                bbox: [0, 0, 10, 10],
                name: match_.map(str::to_owned),
                trust: Trust::Unknown,
                distance: None,
            }],
            name: name.map(str::to_owned),
            trust: if name.is_some() { Trust::Friend } else { Trust::Unknown },
            ..Identity::nobody()
        }
    }

    fn s(seconds: f64) -> Duration {
        Duration::from_secs_f64(seconds)
    }

    #[test]
    fn an_unknown_face_is_asked_who_it_is_after_the_delay() {
        let mut greeter = Greeter::new(&config());
        greeter.observe(&seen(None, None), s(0.0));
        assert_eq!(greeter.due(s(0.7)), None);
        assert_eq!(greeter.due(s(0.8)).as_deref(), Some("Hi, who are you?"));
        assert_eq!(greeter.due(s(1.0)), None, "greeted once");
    }

    #[test]
    fn a_name_known_within_the_delay_is_greeted_by_name() {
        let mut greeter = Greeter::new(&config());
        greeter.observe(&seen(None, Some("Yassine")), s(0.0));
        greeter.observe(&seen(Some("Yassine"), Some("Yassine")), s(0.5));
        assert_eq!(greeter.due(s(0.8)).as_deref(), Some("Greetings Yassine."));
    }

    #[test]
    fn a_known_face_still_settling_is_not_asked_who_it_is() {
        let mut greeter = Greeter::new(&config());
        greeter.observe(&seen(None, Some("Anna")), s(0.0));
        assert_eq!(greeter.due(s(0.8)), None, "waits for recognition to settle");
        greeter.observe(&seen(Some("Anna"), Some("Anna")), s(1.2));
        assert_eq!(greeter.due(s(1.3)).as_deref(), Some("Greetings Anna."));

        let mut unsure = Greeter::new(&config());
        unsure.observe(&seen(None, Some("Anna")), s(0.0));
        assert_eq!(unsure.due(s(2.7)), None);
        assert_eq!(unsure.due(s(2.8)), None, "never settled: no question, no greeting");
        assert_eq!(unsure.due(s(5.0)), None);
    }

    #[test]
    fn a_face_back_after_5_s_is_not_greeted_again_but_after_20_s_it_is() {
        let mut greeter = Greeter::new(&config());
        greeter.observe(&seen(None, None), s(0.0));
        assert!(greeter.due(s(1.0)).is_some());
        greeter.observe(&Identity::nobody(), s(10.0));
        greeter.observe(&seen(None, None), s(15.0));
        assert_eq!(greeter.due(s(16.0)), None);
        greeter.observe(&Identity::nobody(), s(20.0));
        greeter.observe(&seen(None, None), s(40.0));
        assert_eq!(greeter.due(s(41.0)).as_deref(), Some("Hi, who are you?"));
    }
}
