//! `botronka people`: the people database from the command line. `add` is how the first OWNER is
//! made (never by voice); `identify` runs the real face engine on photos.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use botronka_bus::Trust;
use botronka_bus::people::PersonName;
use botronka_perception::face::FaceEngine;
use botronka_perception::people::{LastOwner, ORIGINAL_MODEL, PeopleDb, Person, import_original, mean_unit};
use clap::Subcommand;

use crate::settings::Settings;

#[derive(Debug, Subcommand)]
pub(crate) enum PeopleCommand {
    /// Everyone the robot knows, with their trust.
    List,
    /// Enrol a person from photos (the largest face of each image is theirs).
    Add {
        name: String,
        #[arg(long, value_name = "LEVEL")]
        trust: Trust,
        /// A folder of .jpg/.jpeg/.png photos of this person.
        #[arg(long, value_name = "DIR")]
        from_images: PathBuf,
    },
    /// Set a person's trust level (the command line may change the last OWNER).
    Promote { name: String, level: Trust },
    /// Forget a person.
    Remove { name: String },
    /// Import the original robot's `face_db.json` and `trust_map.json` (SFace embeddings); names
    /// already known are kept as they are.
    Import {
        #[arg(long, value_name = "FILE")]
        face_db: PathBuf,
        #[arg(long, value_name = "FILE")]
        trust_map: PathBuf,
    },
    /// Who is in these photos: every face, largest first.
    Identify {
        #[arg(required = true)]
        images: Vec<PathBuf>,
        /// One JSON object per image on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// The database at `path` under its write lock, for one change. A file that is not a people
/// database is refused with the error and left as it is (only the robot moves a corrupt one aside).
fn open_for_writing(path: &Path) -> anyhow::Result<(PeopleDb, botronka_perception::people::WriteLock)> {
    let lock = PeopleDb::lock(path)?;
    Ok((PeopleDb::load(path)?, lock))
}

/// Runs a `people` subcommand against `db` (or `paths.people_db`).
pub(crate) fn run(settings: &Settings, db: Option<PathBuf>, command: PeopleCommand) -> anyhow::Result<ExitCode> {
    let path = db.unwrap_or_else(|| settings.paths.people_db.clone());
    let out = |text: String| crate::output::print_stdout(&text);
    match command {
        PeopleCommand::List => {
            let db = PeopleDb::load(&path)?;
            if db.people().is_empty() {
                out(format!("nobody yet in {}\n", path.display()));
            }
            for person in db.people() {
                let models: Vec<&str> = person.embeddings.keys().map(String::as_str).collect();
                out(format!("{}\t{}\t{}\n", person.name, person.trust, models.join(",")));
            }
        }
        PeopleCommand::Add { name, trust, from_images } => {
            let name = PersonName::parse(&name)?;
            anyhow::ensure!(
                PeopleDb::load(&path)?.find(name.as_str()).is_none(),
                "{name} is already in {}",
                path.display()
            );
            let engine = FaceEngine::from_config(&settings.perception.vision, &settings.paths)?;
            let (embedding, samples) = enrol_from_images(&engine, &from_images)?;
            let model = engine.embedder().name();
            let (mut db, _lock) = open_for_writing(&path)?;
            db.add(Person::new(name.clone(), trust, model, embedding, samples))?;
            db.save()?;
            out(format!("added {name} as {trust} from {samples} photos ({model})\n"));
        }
        PeopleCommand::Promote { name, level } => {
            let name = PersonName::parse(&name)?;
            let (mut db, _lock) = open_for_writing(&path)?;
            let before = db.set_trust(&name, level, LastOwner::Allow)?;
            db.save()?;
            out(format!("{name}: {before} → {level}\n"));
        }
        PeopleCommand::Remove { name } => {
            let name = PersonName::parse(&name)?;
            let (mut db, _lock) = open_for_writing(&path)?;
            let removed = db.remove(&name, LastOwner::Allow)?;
            db.save()?;
            out(format!("removed {}\n", removed.name));
        }
        PeopleCommand::Import { face_db, trust_map } => {
            let vision = &settings.perception.vision;
            let people = import_original(&face_db, &trust_map, vision.default_trust)?;
            let (mut db, _lock) = open_for_writing(&path)?;
            for person in people {
                let (name, trust) = (person.name.clone(), person.trust);
                match db.add(person) {
                    Ok(()) => out(format!("imported {name} as {trust}\n")),
                    Err(refused) => eprintln!("botronka: {refused}; kept as it is"),
                }
            }
            db.save()?;
            if vision.embedder != ORIGINAL_MODEL {
                eprintln!(
                    "botronka: the imported faces are {ORIGINAL_MODEL} embeddings (the original's recogniser), and this robot recognises with {}: \
                     nobody imported is recognised until they are enrolled again (botronka people add NAME --trust LEVEL --from-images PHOTO…), \
                     or set perception.vision.embedder = \"{ORIGINAL_MODEL}\" with the SFace model",
                    vision.embedder
                );
            }
        }
        PeopleCommand::Identify { images, json } => {
            let db = PeopleDb::load(&path)?;
            let engine = FaceEngine::from_config(&settings.perception.vision, &settings.paths)?;
            for image in images {
                let report = identify(&engine, &db, &image);
                if json {
                    out(format!("{report}\n"));
                } else {
                    out(describe(&report));
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The mean embedding (L2-normalised) of the largest face of every photo in `dir`.
fn enrol_from_images(engine: &FaceEngine, dir: &Path) -> anyhow::Result<(Vec<f32>, u32)> {
    let mut photos: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the folder {}", dir.display()))?
        .flatten()
        .map(|entry| entry.path())
        .filter(|path| {
            path.extension()
                .and_then(|ext| ext.to_str())
                .is_some_and(|ext| matches!(ext.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    photos.sort();
    let mut samples: Vec<Vec<f32>> = Vec::new();
    for photo in &photos {
        let image = match image::open(photo) {
            Ok(image) => image.to_rgb8(),
            Err(error) => {
                eprintln!("botronka: skipping {}: {error}", photo.display());
                continue;
            }
        };
        let Some((_, embedding)) = engine.faces(&image)?.into_iter().next() else {
            eprintln!("botronka: skipping {}: no face found", photo.display());
            continue;
        };
        samples.push(embedding);
    }
    anyhow::ensure!(!samples.is_empty(), "no face found in the .jpg/.jpeg/.png photos of {}", dir.display());
    Ok((mean_unit(&samples), u32::try_from(samples.len()).unwrap_or(u32::MAX)))
}

/// One image's faces as `identify --json` prints them.
fn identify(engine: &FaceEngine, db: &PeopleDb, image: &Path) -> serde_json::Value {
    let picture = match image::open(image) {
        Ok(picture) => picture.to_rgb8(),
        Err(error) => {
            return serde_json::json!({ "image": image.display().to_string(), "error": format!("cannot read {}: {error}", image.display()) });
        }
    };
    let faces = match engine.faces(&picture) {
        Ok(faces) => faces,
        Err(error) => return serde_json::json!({ "image": image.display().to_string(), "error": error.to_string() }),
    };
    let model = engine.embedder().name();
    let metric = engine.embedder().metric();
    let faces: Vec<serde_json::Value> = faces
        .iter()
        .map(|(face, embedding)| {
            let (person, distance) = db.closest(model, metric, embedding);
            serde_json::json!({
                "bbox": face.pixel_box(),
                "score": face.score,
                "name": person.map(|p| p.name.to_string()),
                "trust": person.map_or(Trust::Unknown, |p| p.trust),
                "distance": distance,
            })
        })
        .collect();
    serde_json::json!({ "image": image.display().to_string(), "faces": faces })
}

fn describe(report: &serde_json::Value) -> String {
    let image = report["image"].as_str().unwrap_or_default();
    if let Some(error) = report["error"].as_str() {
        return format!("{image}: {error}\n");
    }
    let faces = report["faces"].as_array().map_or(&[][..], Vec::as_slice);
    let mut text = format!("{image}: {} face(s)\n", faces.len());
    for face in faces {
        let name = face["name"].as_str().unwrap_or("unknown");
        let trust = face["trust"].as_str().unwrap_or("UNKNOWN");
        text.push_str(&format!("  {name} ({trust}) at {} distance {}\n", face["bbox"], face["distance"]));
    }
    text
}
