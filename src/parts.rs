//! The model files each part needs, checked at start-up: a missing one is never silent and never
//! fatal to the rest.
//!
//! ```text
//!  missing_parts(settings) ─▶ check-config: a warning per file      (exit 0: the config is valid)
//!                          ─▶ selftest:     the "models" check fails, naming the files
//!                          ─▶ run:          PartMissing on the bus (the state keeps it: ANGRY, "NO WHISPER")
//!                                           and, once the TTS child is up, one sentence per part
//! ```
//!
//! The part's own child fails as it would anyway (and is restarted, then degraded); everything
//! else keeps working. A missing voice is spoken with espeak-ng, the TTS child's fallback.

use std::path::PathBuf;

use botronka_bus::config::MissingModel;
use botronka_bus::{Bus, Delivery, Event, Part, Source, Speech, SpeechKind};
use botronka_perception::face::Embedder;

use crate::settings::Settings;

/// A model file a part needs that is not there (or cannot be read).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MissingFile {
    /// The part left without its model (and so degraded) while the file is missing.
    pub part: Part,
    /// The file as configured: a name looked up in `paths.models_dir`, or an absolute path.
    pub file: PathBuf,
    /// What went wrong, naming the file and where it was looked for.
    pub problem: String,
}

/// Every model file the robot's parts need, missing or unreadable.
pub fn missing_parts(settings: &Settings) -> Vec<MissingFile> {
    let vision = &settings.perception.vision;
    let embedder = Embedder::named(&vision.embedder).unwrap_or(Embedder::Dlib);
    let voice = &settings.audio.tts.voice;
    let mut needed = vec![
        (Part::FaceModel, vision.detector_model.clone()),
        (Part::FaceModel, embedder.model_file().to_owned()),
        (Part::SpeechModel, settings.audio.stt.model.clone()),
        (Part::Voice, voice.clone()),
        (Part::Voice, format!("{voice}.json")),
    ];
    let llm = &settings.cognition.llm;
    if llm.enabled && llm.server.spawn {
        needed.push((Part::LanguageModel, llm.server.model.clone()));
        if !llm.server.chat_template.is_empty() {
            needed.push((Part::LanguageModel, llm.server.chat_template.clone()));
        }
    }
    needed
        .into_iter()
        .filter_map(|(part, file)| {
            let problem = match settings.paths.model(&file) {
                Err(MissingModel { file, searched }) => format!("{file} not found in {searched}"),
                Ok(path) => match std::fs::File::open(&path) {
                    Ok(_) => return None,
                    Err(error) => format!("{} cannot be read: {error}", path.display()),
                },
            };
            Some(MissingFile { part, file: PathBuf::from(file), problem })
        })
        .collect()
}

/// Puts the missing parts on the bus at once (the display shows them), then says each once as
/// soon as the TTS child has started. Call it before the children start: it subscribes first.
pub fn announce(bus: &Bus, missing: &[MissingFile]) -> Option<tokio::task::JoinHandle<()>> {
    if missing.is_empty() {
        return None;
    }
    let mut events = bus.subscribe("parts");
    let mut parts: Vec<Part> = Vec::new();
    for missing in missing {
        tracing::error!(part = ?missing.part, "{}", missing.problem);
        let file = missing.file.display().to_string();
        bus.publish(Source::Supervisor, Event::PartMissing { part: missing.part, file });
        if !parts.contains(&missing.part) {
            parts.push(missing.part);
        }
    }
    let bus = bus.clone();
    Some(tokio::spawn(async move {
        loop {
            match events.recv().await {
                Some(Delivery::Event(envelope))
                    if matches!(envelope.event, Event::ActorStarted { child: Source::Tts }) =>
                {
                    break;
                }
                Some(_) => {}
                None => return,
            }
        }
        for part in parts {
            let speech = Speech { text: part.spoken().to_owned(), kind: SpeechKind::Startup };
            bus.publish(Source::Supervisor, Event::Say(speech));
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::{Environ, load};
    use std::time::Duration;

    #[test]
    fn every_missing_model_is_named_with_its_part() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut settings = load(None, &Environ::default()).expect("defaults").settings;
        settings.paths.models_dir = dir.path().to_owned();
        settings.cognition.llm.server.spawn = true;
        let missing = missing_parts(&settings);
        let parts: Vec<Part> = missing.iter().map(|m| m.part).collect();
        for part in Part::ALL {
            assert!(parts.contains(&part), "{part:?} in {missing:?}");
        }
        let whisper = missing.iter().find(|m| m.part == Part::SpeechModel).expect("whisper");
        assert!(
            whisper.problem.contains("ggml-tiny.en-q8_0.bin")
                && whisper.problem.contains(&dir.path().display().to_string())
        );
        // With every file present, nothing is missing.
        for file in missing.iter().map(|m| dir.path().join(&m.file)) {
            std::fs::create_dir_all(file.parent().expect("a folder")).expect("folder");
            std::fs::write(file, b"model").expect("written");
        }
        assert_eq!(missing_parts(&settings), []);
    }

    #[tokio::test(start_paused = true)]
    async fn missing_parts_are_shown_at_once_and_said_once_when_the_voice_is_up() {
        let bus = botronka_testkit::test_bus();
        let tap = bus.tap();
        let missing = [
            MissingFile { part: Part::SpeechModel, file: "ggml-tiny.en.bin".into(), problem: "gone".into() },
            MissingFile { part: Part::LanguageModel, file: "llm/a.gguf".into(), problem: "gone".into() },
            MissingFile { part: Part::LanguageModel, file: "llm/a.jinja".into(), problem: "gone".into() },
        ];
        let task = announce(&bus, &missing).expect("a task");
        assert_eq!(bus.snapshot().missing.len(), 2, "the state knows at once");
        tokio::time::sleep(Duration::from_secs(3)).await;
        bus.publish(Source::Supervisor, Event::ActorStarted { child: Source::Tts });
        task.await.expect("joined");
        let said: Vec<String> = std::iter::from_fn(|| tap.try_recv().ok())
            .filter_map(|envelope| match &envelope.event {
                Event::Say(speech) => Some(speech.text.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(said, [Part::SpeechModel.spoken(), Part::LanguageModel.spoken()]);
    }
}
