//! Playing the robot's voice: the [`Player`] trait, `aplay`, and the simulator's WAV speaker (the
//! sound card's player is [`crate::sound_card::CpalPlayer`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::process::Command;

use crate::echo::SoundStarts;
use crate::tool::run_tool;
use crate::{AudioError, Boxed};

/// Plays a WAV file to its end.
pub trait Player: Send + Sync {
    /// Plays `wav` to its end, telling `starts` when its first sample is heard; `text` is the
    /// phrase it holds (for the log) and `duration` the sound's length.
    fn play<'a>(
        &'a self,
        wav: &'a Path,
        text: &'a str,
        duration: Duration,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>>;
}

/// `aplay`, a new process for each phrase, on `device`.
#[derive(Debug)]
pub struct Aplay {
    /// Unset: the default device.
    pub device: Option<String>,
}

impl Player for Aplay {
    fn play<'a>(
        &'a self,
        wav: &'a Path,
        _text: &'a str,
        _duration: Duration,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            let mut command = Command::new("aplay");
            command.arg("-q");
            if let Some(device) = &self.device {
                command.args(["-D", device]);
            }
            // aplay says nothing of when its sound starts: about as it is started.
            starts.now();
            run_tool(command.arg(wav)).await
        })
    }
}

/// The simulator's speaker: every phrase becomes a numbered WAV file in `dir` and a line in the log,
/// and takes as long as the sound; in a room, the simulated microphone hears it too.
#[derive(Debug)]
pub struct WavSpeaker {
    dir: PathBuf,
    spoken: AtomicU64,
    room: Option<crate::SimMicrophone>,
}

impl WavSpeaker {
    /// Writes `reply_001.wav`, `reply_002.wav`, … into `dir` (made when first needed); no room hears it.
    pub fn new(dir: PathBuf) -> WavSpeaker {
        WavSpeaker { dir, spoken: AtomicU64::new(0), room: None }
    }

    /// What it plays reaches `microphone` through the room.
    pub fn in_room(self, microphone: crate::SimMicrophone) -> WavSpeaker {
        WavSpeaker { room: Some(microphone), ..self }
    }
}

/// Stops the room hearing a phrase whose playback was dropped before its end.
struct CutInRoom<'a>(Option<&'a crate::SimMicrophone>);

impl Drop for CutInRoom<'_> {
    fn drop(&mut self) {
        if let Some(microphone) = self.0 {
            microphone.robot_stops();
        }
    }
}

impl Player for WavSpeaker {
    fn play<'a>(
        &'a self,
        wav: &'a Path,
        text: &'a str,
        duration: Duration,
        starts: SoundStarts,
    ) -> Boxed<'a, Result<(), AudioError>> {
        Box::pin(async move {
            // The sound starts first, as a sound card's would: a slow disk must not push the voice
            // past its reach. The echo reference is told at the moment the room hears it.
            let ends = tokio::time::Instant::now() + duration;
            match &self.room {
                Some(microphone) => {
                    // As the TTS decoded it for the echo reference; read anew only if that failed.
                    match starts.sound() {
                        Some(sound) => microphone.robot_plays(sound),
                        None => microphone.robot_plays(&crate::wav::read_wav(wav)?),
                    }
                    starts.now();
                }
                None => starts.now(),
            }
            let mut cut = CutInRoom(self.room.as_ref());
            let number = self.spoken.fetch_add(1, Ordering::Relaxed) + 1;
            let out = self.dir.join(format!("reply_{number:03}.wav"));
            tokio::fs::create_dir_all(&self.dir).await.map_err(|source| AudioError::File {
                action: "create the speaker folder",
                path: self.dir.clone(),
                source,
            })?;
            tokio::fs::copy(wav, &out).await.map_err(|source| AudioError::File {
                action: "write",
                path: out.clone(),
                source,
            })?;
            tracing::info!(target: "world", text, wav = %out.display(), "the robot says");
            tokio::time::sleep_until(ends).await;
            cut.0 = None;
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::echo::EchoReference;

    /// The simulated speaker stamps the echo reference at the very instant the room hears the
    /// phrase, however long it took to be asked: each phrase comes back at the room's delay.
    #[tokio::test(start_paused = true)]
    async fn the_simulated_speaker_stamps_the_echo_reference_when_the_room_hears_it() {
        let dir = tempfile::tempdir().unwrap();
        let wav = dir.path().join("phrase.wav");
        let buzz: Vec<i16> = (0..1_600).map(|i| if i % 2 == 0 { 8_000 } else { -8_000 }).collect();
        crate::wav::write_wav(&wav, 16_000, &buzz).unwrap();
        let speaker = WavSpeaker::new(dir.path().join("out")).in_room(crate::SimMicrophone::default());
        let reference = EchoReference::default();
        let starts = crate::echo::SoundStarts::of(&reference, vec![0.25; 1_600]);
        // Asked, then a while before the player gets to it.
        tokio::time::advance(Duration::from_millis(70)).await;
        let heard = tokio::time::Instant::now();
        speaker.play(&wav, "a phrase", Duration::from_millis(100), starts).await.expect("plays");
        assert_eq!(reference.started(), Some(heard));
    }
}
