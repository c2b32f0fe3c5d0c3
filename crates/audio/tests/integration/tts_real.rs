//! The real voice: Piper resident in the venv's Python (`cargo xtask test` installs piper-tts and
//! a voice and passes their paths), checked by ear with the real whisper; espeak-ng as the
//! fallback; the phrase cache; the TTS child speaking through the simulator's WAV speaker and
//! through a broken player.
// Real engines take real time: these tests log wall-clock durations (never assert on them).
#![allow(clippy::disallowed_methods)]

use crate::common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use botronka_audio::playback::{Aplay, Player, WavSpeaker};
use botronka_audio::voice::{Espeak, PhraseCache, Piper, SpeakingVoice, Synthesiser, valid_wav};
use botronka_audio::{Playback, Voice, run_tts};
use botronka_bus::{ActorContext, Event, Source, Speech, SpeechKind};
use botronka_testkit::{Probe, test_bus};
use common::{default_audio, engine, heard, normalised, whisper};
use tokio_util::sync::CancellationToken;

fn piper() -> Piper {
    Piper::new(engine("BOTRONKA_PIPER_PYTHON"), engine("BOTRONKA_PIPER_VOICE"), 1).expect("the Piper voice is there")
}

fn voice(cache: &Path, player: Box<dyn Player>) -> SpeakingVoice {
    SpeakingVoice::new(Some(Arc::new(piper())), Espeak::new("en-us"), PhraseCache::new(cache.to_owned()), player)
}

/// The share of `said`'s words whisper heard in `wav`.
fn words_heard(wav: &Path, said: &str) -> f64 {
    let heard = normalised(&heard(&whisper(), wav));
    eprintln!("tts: {said:?} heard as {heard:?}");
    let heard: Vec<&str> = heard.split_whitespace().collect();
    let said = normalised(said);
    let words: Vec<&str> = said.split_whitespace().collect();
    words.iter().filter(|word| heard.contains(word)).count() as f64 / words.len() as f64
}

#[tokio::test]
#[ignore = "real engine: cargo xtask test"]
async fn every_common_phrase_spoken_by_piper_is_understood_by_whisper() {
    let cache = tempfile::tempdir().unwrap();
    let voice = voice(cache.path(), Box::new(Aplay { device: None }));
    let started = Instant::now();
    let phrases = default_audio().tts.phrases;
    voice.warm_up(&phrases).await;
    eprintln!("tts: Piper loaded and {} phrases synthesised in {} ms", phrases.len(), started.elapsed().as_millis());
    for phrase in &phrases {
        let prepared = voice.prepare(phrase).await.expect("prepared");
        assert!(prepared.cached, "{phrase:?} was synthesised at start-up");
        // Piper samples its durations and noise, so each synthesis sounds a little different, and
        // tiny.en sometimes mishears one ("let me think" → "what me think", three times in a row
        // in one CI run): the phrase counts as understood when one of six syntheses is heard back.
        let mut wav = prepared.wav.expect("a WAV");
        let mut share = words_heard(&wav, phrase);
        for _ in 1..6 {
            if share >= 0.75 {
                break;
            }
            std::fs::remove_file(&wav).expect("the cache entry removed");
            wav = voice.prepare(phrase).await.expect("synthesised again").wav.expect("a WAV");
            share = share.max(words_heard(&wav, phrase));
        }
        eprintln!("tts: {phrase:?} → {:.0} % of its words heard back", share * 100.0);
        assert!(share >= 0.75, "{phrase:?}: only {:.0} % of its words heard back", share * 100.0);
    }
}

#[tokio::test]
#[ignore = "real engine: cargo xtask test"]
async fn the_cache_is_keyed_by_voice_and_a_broken_entry_is_made_again() {
    let cache_dir = tempfile::tempdir().unwrap();
    let cache = PhraseCache::new(cache_dir.path().to_owned());
    let (piper, espeak) = (piper(), Espeak::new("en-us"));
    let text = "Hi, who are you?";
    let first = cache.get_or_make(&piper, text).await.expect("synthesised");
    assert!(!first.cached);
    let again = cache.get_or_make(&piper, text).await.expect("cached");
    assert!(again.cached && again.wav == first.wav);
    let other_voice = cache.get_or_make(&espeak, text).await.expect("synthesised by espeak-ng");
    assert_ne!(other_voice.wav, first.wav, "another voice never plays this voice's phrase");
    // A truncated entry (what a crash mid-write leaves) is not a hit: it is made again.
    let wav: PathBuf = first.wav.clone().unwrap();
    let bytes = std::fs::read(&wav).unwrap();
    std::fs::write(&wav, &bytes[..bytes.len() / 3]).unwrap();
    let remade = cache.get_or_make(&piper, text).await.expect("made again");
    assert!(!remade.cached);
    assert!(valid_wav(&wav).is_some(), "the entry is whole again");
    let leftovers: Vec<_> = std::fs::read_dir(cache_dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .filter(|entry| entry.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[tokio::test]
#[ignore = "real engine: cargo xtask test"]
async fn without_piper_espeak_speaks_and_a_killed_helper_is_replaced() {
    let cache = tempfile::tempdir().unwrap();
    let missing = Piper::new(PathBuf::from("/nonexistent/python"), engine("BOTRONKA_PIPER_VOICE"), 1).unwrap();
    let fallback = SpeakingVoice::new(
        Some(Arc::new(missing)),
        Espeak::new("en-us"),
        PhraseCache::new(cache.path().to_owned()),
        Box::new(Aplay { device: None }),
    );
    let prepared = fallback.prepare("Working on it.").await.expect("espeak-ng speaks");
    let wav = prepared.wav.expect("a WAV");
    assert!(words_heard(&wav, "Working on it.") >= 0.75);

    let piper = piper();
    piper.start().await.expect("Piper starts");
    let out = cache.path().join("one.wav");
    piper.synthesise("Let me think.", &out).await.expect("first phrase");
    // The helper dies (the supervisor of a real robot would see an OOM kill like this).
    let pid = piper.helper_pid().await.expect("a helper runs");
    let killed = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status().expect("kill runs");
    assert!(killed.success());
    let second = cache.path().join("two.wav");
    let started = Instant::now();
    piper.synthesise("Okay, got it.", &second).await.expect("a new helper speaks the phrase");
    eprintln!("tts: helper replaced in {} ms", started.elapsed().as_millis());
    assert!(valid_wav(&second).is_some());
}

fn say(text: &str) -> Event {
    Event::Say(Speech { text: text.into(), kind: SpeechKind::Reply })
}

#[tokio::test]
#[ignore = "real engine: cargo xtask test"]
async fn the_tts_child_speaks_wav_replies_and_a_broken_speaker_ends_playing() {
    let (cache, speaker) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let config = default_audio().tts;
    let spoken: Arc<dyn Voice> = Arc::new(voice(cache.path(), Box::new(WavSpeaker::new(speaker.path().to_owned()))));
    tokio::spawn(async move { run_tts(ctx, &config, Some(spoken), Playback::default()).await });
    let started = probe.expect(Duration::from_secs(60), |e| matches!(e, Event::SpeechStarted(_))).await;
    assert!(bus.snapshot().tts_playing);
    let finished = probe.expect(Duration::from_secs(10), |e| matches!(e, Event::SpeechFinished(_))).await;
    eprintln!("tts: the announcement played for {} ms", (finished.since_start() - started.since_start()).as_millis());
    assert!(!bus.snapshot().tts_playing);
    bus.publish(Source::Agent, say("Turning left!"));
    probe.expect(Duration::from_secs(10), |e| matches!(e, Event::SpeechFinished(_))).await;
    let replies: Vec<PathBuf> = (1..=2).map(|n| speaker.path().join(format!("reply_{n:03}.wav"))).collect();
    assert!(replies.iter().all(|wav| valid_wav(wav).is_some()), "the sim speaker wrote both replies");
    assert!(words_heard(&replies[1], "Turning left!") >= 0.75);

    // A speaker that fails: playing ends all the same.
    let bus = test_bus();
    let mut probe = Probe::new(&bus);
    let ctx = ActorContext::new(bus.clone(), CancellationToken::new());
    let config = botronka_audio::TtsConfig { startup_announcement: false, ..default_audio().tts };
    let broken: Arc<dyn Voice> = Arc::new(voice(cache.path(), Box::new(Aplay { device: Some("no-such-card".into()) })));
    tokio::spawn(async move { run_tts(ctx, &config, Some(broken), Playback::default()).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    bus.publish(Source::Agent, say("Hi, who are you?"));
    let failed = probe.expect(Duration::from_secs(30), |e| matches!(e, Event::SpeechFailed { .. })).await;
    eprintln!("tts: {failed:?}");
    assert!(!bus.snapshot().tts_playing, "a playback failure ends playing");
}
