//! The people database: names, trust and face embeddings, in one JSON file that perception alone writes.
//!
//! ```json
//! { "schema": 1,
//!   "people": [ { "name": "Yassine", "trust": "OWNER", "embeddings": { "dlib": [0.01, …] },
//!                 "samples": 3, "enrolled_ms": 1765000000000 } ] }
//! ```
//!
//! Embeddings are kept per face model (`dlib`, `sface`, `sim`): each model matches only its own.
//!
//! Writing is atomic with a backup: the new content goes to a temporary file of this writer's own
//! (`<file>.tmp-XXXXXX`, mode 0600 or the file's own mode: it holds biometric data), is synced; the
//! current file becomes `<file>.bak` atomically (a hard link renamed into place, so a full disk
//! cannot tear it), and the temporary file is renamed over `<file>` (then the folder is
//! synced). A reader sees the old file or the new one, never half of either; a crash at any point
//! leaves a whole database at `<file>` or, before the first write finished, at `<file>.bak`. A
//! database that would not load is never written.
//!
//! Writers take the advisory lock `<file>.lock` ([`PeopleDb::lock`]) around read, change and save,
//! so two writers (the robot and `botronka people`) never lose each other's change.
//!
//! Reading never repairs: a file that is not a database is an error naming the file and what was
//! expected, and nothing overwrites it. A missing file is an empty database (a new robot). Only
//! the robot's own writer recovers ([`PeopleDb::open_recovering`]): it moves a corrupt file aside,
//! writes the backup back in its place, and removes temporary files a killed writer left.

use std::collections::{BTreeMap, HashSet};
use std::io::Write as _;
use std::path::{Path, PathBuf};

use botronka_bus::Trust;
use botronka_bus::people::PersonName;
use serde::{Deserialize, Serialize};

impl Person {
    /// A person enrolled with one model's embedding.
    pub fn new(name: PersonName, trust: Trust, model: &str, embedding: Vec<f32>, samples: u32) -> Person {
        let enrolled_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |since| u64::try_from(since.as_millis()).unwrap_or(u64::MAX));
        Person { name, trust, embeddings: BTreeMap::from([(model.to_owned(), embedding)]), samples, enrolled_ms }
    }

    /// This person's embedding for `model`.
    pub fn embedding(&self, model: &str) -> Option<&[f32]> {
        self.embeddings.get(model).map(Vec::as_slice)
    }
}

/// How an embedder's vectors compare, with the threshold that belongs to the model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Metric {
    /// Same person when the Euclidean distance is below `max` (dlib ResNet: 0.6).
    Euclidean {
        /// Distances below this (exclusive) are the same person.
        max: f32,
    },
    /// Same person when the cosine similarity is above `min` (SFace).
    Cosine {
        /// Similarities above this (exclusive) are the same person; 0.363 for SFace.
        min: f32,
    },
}

impl Metric {
    /// The distance in the metric's own measure, and whether it is a match.
    pub fn compare(self, a: &[f32], b: &[f32]) -> (f32, bool) {
        match self {
            Metric::Euclidean { max } => {
                let distance = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
                (distance, distance < max)
            }
            Metric::Cosine { min } => {
                let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                let norms = a.iter().map(|x| x * x).sum::<f32>().sqrt() * b.iter().map(|y| y * y).sum::<f32>().sqrt();
                let similarity = if norms > 0.0 { dot / norms } else { 0.0 };
                (similarity, similarity > min)
            }
        }
    }

    /// The 0–100 trust score published with a recognised face: the match quality in the metric's
    /// own measure, mapped onto 60–100 and capped per level (GUEST 80, FRIEND 90), 0 for UNKNOWN.
    pub fn trust_score(self, distance: f32, trust: Trust) -> u8 {
        let quality = match self {
            Metric::Euclidean { max } => 1.0 - (distance / max).clamp(0.0, 1.0),
            Metric::Cosine { min } => (distance.clamp(min, 1.0) - min) / (1.0 - min).max(f32::EPSILON),
        };
        let cap = match trust {
            Trust::Unknown => return 0,
            Trust::Guest => 80.0,
            Trust::Friend => 90.0,
            Trust::Owner => 100.0,
        };
        (60.0 + 40.0 * quality).min(cap).clamp(1.0, 100.0) as u8
    }

    /// Whether `a` is closer than `b`.
    pub fn better(self, a: f32, b: f32) -> bool {
        match self {
            Metric::Euclidean { .. } => a < b,
            Metric::Cosine { .. } => a > b,
        }
    }
}

/// The file format's version.
pub const PEOPLE_SCHEMA: u32 = 1;

/// One person.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Person {
    /// How they are called and shown; unique in the database however it is capitalised.
    pub name: PersonName,
    /// Their trust level, published once their face is recognised; by voice the last OWNER cannot
    /// be demoted or removed.
    pub trust: Trust,
    /// Per face model, the mean of the enrolment samples, L2-normalised.
    pub embeddings: BTreeMap<String, Vec<f32>>,
    /// How many samples were averaged.
    pub samples: u32,
    /// Wall-clock enrolment time, ms since the epoch.
    pub enrolled_ms: u64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PeopleFile {
    schema: u32,
    people: Vec<Person>,
}

/// A database that could not be read or written; names the file.
#[derive(Debug, thiserror::Error)]
pub enum PeopleDbError {
    /// A file could not be read: the database, or a prototype file being imported.
    #[error("cannot read the people database {path}: {source}")]
    Read {
        /// The file that could not be read.
        path: PathBuf,
        /// Why reading it failed.
        source: std::io::Error,
    },
    /// A file's content is not a database (bad JSON, another schema, a broken invariant such as a
    /// name listed twice or an embedding of the wrong length); nothing overwrites it.
    #[error(
        "the people database {path} is not valid: {problem} (expected {{\"schema\": 1, \"people\": [{{\"name\", \"trust\", \"embeddings\": {{MODEL: [numbers]}}, \"samples\", \"enrolled_ms\"}}]}})"
    )]
    Invalid {
        /// The file whose content is wrong.
        path: PathBuf,
        /// What is wrong with it, for the message.
        problem: String,
    },
    /// Locking, moving aside or saving the database failed; the last saved file stays in place.
    #[error("cannot write the people database {path}: {}", describe_write(source))]
    Write {
        /// The database file (also for a failure on its lock or temporary file).
        path: PathBuf,
        /// The I/O error; a full disk gets its own message.
        source: std::io::Error,
    },
}

fn describe_write(error: &std::io::Error) -> String {
    match error.kind() {
        std::io::ErrorKind::StorageFull => "the disk is full (free some space; the last saved version is kept)".into(),
        _ => error.to_string(),
    }
}

/// The database's write lock, held while alive (`flock` on `<file>.lock`).
#[derive(Debug)]
pub struct WriteLock {
    _file: std::fs::File,
}

/// Why a change was not made; spoken after "I could not …".
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ChangeRefused {
    /// Someone already has this name (compared case-insensitively); registration never overwrites.
    #[error("{0} is already registered")]
    AlreadyRegistered(PersonName),
    /// Nobody has this name, so there is no trust to change or person to remove.
    #[error("{0} is not registered")]
    NotRegistered(PersonName),
    /// The change would leave no OWNER and was asked under [`LastOwner::Protect`] (by voice).
    #[error("there must always be an owner, so the last owner can only be changed from the command line")]
    LastOwner,
}

/// Whether a change may leave the robot without an OWNER.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LastOwner {
    /// By voice: the last OWNER stays.
    Protect,
    /// From the command line, by whoever owns the file.
    Allow,
}

/// The database in memory, with the file it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct PeopleDb {
    path: PathBuf,
    people: Vec<Person>,
}

impl PeopleDb {
    /// Reads `path`; a missing file is an empty database.
    pub fn load(path: &Path) -> Result<PeopleDb, PeopleDbError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(PeopleDb::empty(path)),
            Err(source) => return Err(PeopleDbError::Read { path: path.to_owned(), source }),
        };
        let invalid = |problem: String| PeopleDbError::Invalid { path: path.to_owned(), problem };
        let file: PeopleFile = serde_json::from_str(&text).map_err(|error| invalid(error.to_string()))?;
        if file.schema != PEOPLE_SCHEMA {
            return Err(invalid(format!("schema {} is not supported", file.schema)));
        }
        let db = PeopleDb { path: path.to_owned(), people: file.people };
        db.check().map_err(invalid)?;
        Ok(db)
    }

    /// Opens the database for its writer. A file that is not a database is moved aside to
    /// `<file>.corrupt-<ms>` (nothing is lost) and the backup is used when it is valid, else an empty
    /// database; the second value says what happened. Only an unreadable file is an error.
    pub fn open_recovering(path: &Path) -> Result<(PeopleDb, Option<String>), PeopleDbError> {
        let _lock = PeopleDb::lock(path)?;
        remove_stray_temporaries(path);
        let problem = match PeopleDb::load(path) {
            Ok(db) => return Ok((db, None)),
            Err(PeopleDbError::Invalid { problem, .. }) => problem,
            Err(error) => return Err(error),
        };
        let millis =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |since| since.as_millis());
        let aside = sibling(path, &format!("corrupt-{millis}"));
        std::fs::rename(path, &aside).map_err(|source| PeopleDbError::Write { path: path.to_owned(), source })?;
        let backup = sibling(path, "bak");
        let (people, used) = match PeopleDb::load(&backup) {
            Ok(db) if backup.exists() => (db.people, format!("the backup {}", backup.display())),
            _ => (Vec::new(), "an empty database".to_owned()),
        };
        let recovered = PeopleDb { path: path.to_owned(), people };
        // Written back at once, so the next start does not begin empty beside a good backup.
        recovered.save()?;
        let report = format!(
            "the people database {} was not valid ({problem}); it was moved to {} and the robot starts with {used}",
            path.display(),
            aside.display()
        );
        Ok((recovered, Some(report)))
    }

    /// Takes the database's write lock, waiting for another writer to finish.
    pub fn lock(path: &Path) -> Result<WriteLock, PeopleDbError> {
        let write_error = |source| PeopleDbError::Write { path: path.to_owned(), source };
        if let Some(folder) = path.parent().filter(|folder| !folder.as_os_str().is_empty()) {
            std::fs::create_dir_all(folder).map_err(write_error)?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(sibling(path, "lock"))
            .map_err(write_error)?;
        rustix::fs::flock(&file, rustix::fs::FlockOperation::LockExclusive)
            .map_err(|errno| write_error(errno.into()))?;
        Ok(WriteLock { _file: file })
    }

    /// The file's modification time, to notice a change by another writer (the CLI).
    pub fn modified(path: &Path) -> Option<std::time::SystemTime> {
        std::fs::metadata(path).and_then(|meta| meta.modified()).ok()
    }

    /// Names unique (case-insensitively); every person has an embedding; per model all embeddings
    /// are non-empty, finite and of one length.
    fn check(&self) -> Result<(), String> {
        let mut dimensions: BTreeMap<&str, usize> = BTreeMap::new();
        let mut names = HashSet::with_capacity(self.people.len());
        for person in &self.people {
            if person.embeddings.is_empty() {
                return Err(format!("{} has no embedding", person.name));
            }
            for (model, embedding) in &person.embeddings {
                let dimension = *dimensions.entry(model).or_insert(embedding.len());
                if embedding.is_empty() || embedding.len() != dimension {
                    return Err(format!("{} has a {model} embedding of {} numbers", person.name, embedding.len()));
                }
                if !embedding.iter().all(|value| value.is_finite()) {
                    return Err(format!("{} has a {model} embedding with a value that is not a number", person.name));
                }
            }
            if !names.insert(person.name.as_str().to_lowercase()) {
                return Err(format!("{} is listed twice", person.name));
            }
        }
        Ok(())
    }

    /// A database with nobody in it, to be saved at `path`.
    pub fn empty(path: &Path) -> PeopleDb {
        PeopleDb { path: path.to_owned(), people: Vec::new() }
    }

    /// The file this database was loaded from and is saved to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Everyone in the database, in file order (people added here come last).
    pub fn people(&self) -> &[Person] {
        &self.people
    }

    /// The person called `name`, however it is capitalised.
    pub fn find(&self, name: &str) -> Option<&Person> {
        self.people.iter().find(|person| person.name.same_as(name))
    }

    /// The closest person for `model`'s `embedding`, when close enough, and the best distance found.
    pub fn closest(&self, model: &str, metric: Metric, embedding: &[f32]) -> (Option<&Person>, Option<f32>) {
        let mut best: Option<(&Person, f32, bool)> = None;
        for person in &self.people {
            let Some(known) = person.embedding(model) else { continue };
            let (distance, matches) = metric.compare(embedding, known);
            if best.is_none_or(|(_, so_far, _)| metric.better(distance, so_far)) {
                best = Some((person, distance, matches));
            }
        }
        match best {
            Some((person, distance, true)) => (Some(person), Some(distance)),
            Some((_, distance, false)) => (None, Some(distance)),
            None => (None, None),
        }
    }

    /// Adds a new person; an existing name is never overwritten.
    pub fn add(&mut self, person: Person) -> Result<(), ChangeRefused> {
        if self.find(person.name.as_str()).is_some() {
            return Err(ChangeRefused::AlreadyRegistered(person.name));
        }
        self.people.push(person);
        Ok(())
    }

    /// Sets `name`'s trust; returns the trust it had.
    pub fn set_trust(&mut self, name: &PersonName, trust: Trust, guard: LastOwner) -> Result<Trust, ChangeRefused> {
        let is_last_owner = guard == LastOwner::Protect && self.is_last_owner(name);
        let person = self.find_mut(name)?;
        if is_last_owner && trust != Trust::Owner {
            return Err(ChangeRefused::LastOwner);
        }
        Ok(std::mem::replace(&mut person.trust, trust))
    }

    /// Removes `name`; returns the person removed.
    pub fn remove(&mut self, name: &PersonName, guard: LastOwner) -> Result<Person, ChangeRefused> {
        self.find_mut(name)?;
        if guard == LastOwner::Protect && self.is_last_owner(name) {
            return Err(ChangeRefused::LastOwner);
        }
        let at = self.people.iter().position(|person| person.name.same_as(name.as_str())).expect("found above");
        Ok(self.people.remove(at))
    }

    fn find_mut(&mut self, name: &PersonName) -> Result<&mut Person, ChangeRefused> {
        self.people
            .iter_mut()
            .find(|person| person.name.same_as(name.as_str()))
            .ok_or_else(|| ChangeRefused::NotRegistered(name.clone()))
    }

    fn is_last_owner(&self, name: &PersonName) -> bool {
        let owners: Vec<&Person> = self.people.iter().filter(|person| person.trust == Trust::Owner).collect();
        matches!(owners.as_slice(), [only] if only.name.same_as(name.as_str()))
    }

    /// Writes the database atomically, keeping the previous file as `<file>.bak`. Call it under
    /// [`PeopleDb::lock`] when another writer may run.
    pub fn save(&self) -> Result<(), PeopleDbError> {
        use std::os::unix::fs::PermissionsExt as _;
        self.check().map_err(|problem| PeopleDbError::Invalid { path: self.path.clone(), problem })?;
        let write_error = |source| PeopleDbError::Write { path: self.path.clone(), source };
        let file = PeopleFile { schema: PEOPLE_SCHEMA, people: self.people.clone() };
        let mut text = serde_json::to_string_pretty(&file).expect("a people file always serialises");
        text.push('\n');
        let folder = match self.path.parent().filter(|folder| !folder.as_os_str().is_empty()) {
            Some(folder) => folder.to_owned(),
            None => PathBuf::from("."),
        };
        std::fs::create_dir_all(&folder).map_err(write_error)?;
        let prefix = format!("{}.tmp-", self.path.file_name().unwrap_or_default().to_string_lossy());
        // Removed on any error below: a failed write leaves nothing behind.
        let mut out = tempfile::Builder::new().prefix(&prefix).tempfile_in(&folder).map_err(write_error)?;
        let mode = std::fs::metadata(&self.path).map_or(0o600, |meta| meta.permissions().mode() & 0o777);
        out.as_file().set_permissions(std::fs::Permissions::from_mode(mode)).map_err(write_error)?;
        out.write_all(text.as_bytes()).and_then(|()| out.as_file().sync_all()).map_err(write_error)?;
        if self.path.exists() {
            keep_as_backup(&self.path).map_err(write_error)?;
        }
        out.persist(&self.path).map_err(|error| write_error(error.error))?;
        std::fs::File::open(&folder).and_then(|folder| folder.sync_all()).map_err(write_error)?;
        Ok(())
    }
}

/// The element-wise mean, L2-normalised: several enrolment samples become one unit-length embedding.
pub fn mean_unit(samples: &[Vec<f32>]) -> Vec<f32> {
    let dimension = samples[0].len();
    let mut mean = vec![0.0f32; dimension];
    for sample in samples {
        for (sum, value) in mean.iter_mut().zip(sample) {
            *sum += value;
        }
    }
    let norm = mean.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        mean.iter_mut().for_each(|x| *x /= norm);
    }
    mean
}

/// The face model the Python prototype's database was made with (SFace): imported embeddings are
/// stored under it.
pub const ORIGINAL_MODEL: &str = "sface";

/// Reads the Python prototype's `face_db.json` (name → 128 floats, raw or normalised) and
/// `trust_map.json` (name → "Guest"/"Friend"/"OWNER"): the people they hold, embeddings
/// L2-normalised under [`ORIGINAL_MODEL`], trust `default_trust` where the map has none (GUEST in
/// the default configuration, as in the prototype).
pub fn import_original(face_db: &Path, trust_map: &Path, default_trust: Trust) -> Result<Vec<Person>, PeopleDbError> {
    let read = |path: &Path| -> Result<serde_json::Map<String, serde_json::Value>, PeopleDbError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| PeopleDbError::Read { path: path.to_owned(), source })?;
        serde_json::from_str(&text).map_err(|error| PeopleDbError::Invalid {
            path: path.to_owned(),
            problem: format!("expected a JSON object: {error}"),
        })
    };
    let invalid = |path: &Path, problem: String| PeopleDbError::Invalid { path: path.to_owned(), problem };
    let vectors = read(face_db)?;
    let levels = if trust_map.exists() { read(trust_map)? } else { serde_json::Map::new() };
    let mut people = Vec::new();
    for (key, value) in vectors {
        let name = PersonName::parse(&key).map_err(|error| invalid(face_db, error.to_string()))?;
        let embedding: Vec<f32> = serde_json::from_value(value)
            .map_err(|_| invalid(face_db, format!("{key:?}: expected an array of numbers")))?;
        let norm = embedding.iter().map(|x| x * x).sum::<f32>().sqrt();
        if embedding.is_empty() || !norm.is_finite() || norm == 0.0 {
            return Err(invalid(face_db, format!("{key:?}: expected a non-zero vector of finite numbers")));
        }
        let trust = match levels.get(&key) {
            None => default_trust,
            Some(level) => level
                .as_str()
                .and_then(|level| level.parse::<Trust>().ok())
                .ok_or_else(|| invalid(trust_map, format!("{key:?}: {level} is not a trust level")))?,
        };
        if let Some(first) = people.first().and_then(|first: &Person| first.embedding(ORIGINAL_MODEL))
            && first.len() != embedding.len()
        {
            let expected = first.len();
            return Err(invalid(
                face_db,
                format!("{key:?}: expected {expected} numbers like the others, found {}", embedding.len()),
            ));
        }
        let unit = embedding.iter().map(|x| x / norm).collect();
        people.push(Person::new(name, trust, ORIGINAL_MODEL, unit, 1));
    }
    Ok(people)
}

/// Makes `path`'s current content `<path>.bak`, atomically: a hard link (no space needed, so a
/// full disk cannot tear it) or else a synced copy, renamed into place.
fn keep_as_backup(path: &Path) -> std::io::Result<()> {
    let (backup, staged) = (sibling(path, "bak"), sibling(path, "bak.tmp"));
    let _ = std::fs::remove_file(&staged);
    if std::fs::hard_link(path, &staged).is_err() {
        std::fs::copy(path, &staged)?;
        std::fs::File::open(&staged)?.sync_all()?;
    }
    std::fs::rename(&staged, &backup)
}

/// Removes what a writer killed mid-save left: its temporary file, a staged backup.
fn remove_stray_temporaries(path: &Path) {
    let Some(name) = path.file_name().map(|name| name.to_string_lossy().into_owned()) else { return };
    let folder = path.parent().filter(|folder| !folder.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let Ok(entries) = std::fs::read_dir(folder) else { return };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let stray = file.strip_prefix(&name).is_some_and(|rest| rest.starts_with(".tmp") || rest == ".bak.tmp");
        if stray {
            match std::fs::remove_file(entry.path()) {
                Ok(()) => tracing::info!(file = %entry.path().display(), "removed what an interrupted save left"),
                Err(error) => {
                    tracing::warn!(%error, file = %entry.path().display(), "cannot remove a stray temporary file")
                }
            }
        }
    }
}

/// `people.json` → `people.json.<suffix>`.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_owned();
    name.push(".");
    name.push(suffix);
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn person(name: &str, trust: Trust) -> Person {
        Person::new(PersonName::parse(name).unwrap(), trust, "dlib", vec![0.6, 0.8], 3)
    }

    fn name(text: &str) -> PersonName {
        PersonName::parse(text).unwrap()
    }

    #[test]
    fn a_missing_file_is_an_empty_database_and_a_saved_one_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people").join("people.json");
        let mut db = PeopleDb::load(&path).unwrap();
        assert!(db.people().is_empty());
        db.add(person("Yassine", Trust::Owner)).unwrap();
        db.save().unwrap();
        assert!(!sibling(&path, "bak").exists(), "no backup of a file that did not exist");
        assert_eq!(PeopleDb::load(&path).unwrap(), db);
        db.add(person("Anna", Trust::Guest)).unwrap();
        db.save().unwrap();
        assert_eq!(
            PeopleDb::load(&sibling(&path, "bak")).unwrap().people().len(),
            1,
            "the backup is the previous file"
        );
        assert!(!sibling(&path, "tmp").exists());
    }

    #[test]
    fn names_are_never_overwritten_and_match_in_any_case() {
        let mut db = PeopleDb { path: "p.json".into(), people: vec![person("Anna", Trust::Guest)] };
        assert_eq!(db.add(person("ANNA", Trust::Owner)), Err(ChangeRefused::AlreadyRegistered(name("Anna"))));
        assert_eq!(db.find("anna").map(|p| p.trust), Some(Trust::Guest));
        assert_eq!(db.set_trust(&name("aNNa"), Trust::Friend, LastOwner::Protect), Ok(Trust::Guest));
        assert_eq!(
            db.set_trust(&name("Bob"), Trust::Friend, LastOwner::Protect),
            Err(ChangeRefused::NotRegistered(name("Bob")))
        );
    }

    #[test]
    fn the_last_owner_cannot_be_demoted_or_forgotten() {
        let mut db = PeopleDb { path: "p.json".into(), people: vec![person("Yassine", Trust::Owner)] };
        assert_eq!(db.set_trust(&name("yassine"), Trust::Friend, LastOwner::Protect), Err(ChangeRefused::LastOwner));
        assert_eq!(db.remove(&name("yassine"), LastOwner::Protect).map(|p| p.name), Err(ChangeRefused::LastOwner));
        assert!(db.clone().remove(&name("yassine"), LastOwner::Allow).is_ok(), "the command line may");
        db.add(person("Ola", Trust::Owner)).unwrap();
        assert_eq!(db.set_trust(&name("yassine"), Trust::Friend, LastOwner::Protect), Ok(Trust::Owner));
        assert_eq!(db.remove(&name("yassine"), LastOwner::Protect).map(|p| p.trust), Ok(Trust::Friend));
    }

    #[test]
    fn the_writer_moves_a_corrupt_file_aside_and_starts_from_the_backup() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        let mut db = PeopleDb::load(&path).unwrap();
        db.add(person("Yassine", Trust::Owner)).unwrap();
        db.save().unwrap();
        db.add(person("Anna", Trust::Guest)).unwrap();
        db.save().unwrap();
        std::fs::write(&path, "{\"schema\": 1, \"people\": [{\"na").unwrap();
        let (recovered, report) = PeopleDb::open_recovering(&path).unwrap();
        assert_eq!(recovered.people().len(), 1, "the backup holds the previous version");
        let report = report.expect("reported");
        assert!(report.contains("was not valid") && report.contains("the backup"), "{report}");
        let aside: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().contains("corrupt-"))
            .collect();
        assert_eq!(aside.len(), 1, "the corrupt file is kept aside");
        assert_eq!(std::fs::read_to_string(aside[0].path()).unwrap(), "{\"schema\": 1, \"people\": [{\"na");
        // Written back at once: the next start finds the owner on disk, and reports nothing.
        assert_eq!(PeopleDb::load(&path).unwrap().people().len(), 1, "recovered to disk");
        let (again, report) = PeopleDb::open_recovering(&path).unwrap();
        assert_eq!((again.people().len(), report), (1, None), "a second restart in a row");
        // No backup at all: an empty database.
        std::fs::remove_file(sibling(&path, "bak")).unwrap();
        std::fs::write(&path, "garbage").unwrap();
        let (empty, report) = PeopleDb::open_recovering(&path).unwrap();
        assert!(empty.people().is_empty() && report.unwrap().contains("an empty database"));
    }

    fn files_in(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> =
            std::fs::read_dir(dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        names
    }

    #[test]
    fn the_database_is_private_and_keeps_its_mode_and_a_save_leaves_no_temporary_file() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        let mode = |path: &Path| std::fs::metadata(path).unwrap().permissions().mode() & 0o777;
        let mut db = PeopleDb::load(&path).unwrap();
        db.add(person("Yassine", Trust::Owner)).unwrap();
        db.save().unwrap();
        assert_eq!(mode(&path), 0o600, "biometric data: only its owner reads it");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        db.add(person("Anna", Trust::Guest)).unwrap();
        db.save().unwrap();
        assert_eq!(mode(&path), 0o640, "a mode set by hand is kept");
        assert_eq!(files_in(dir.path()), ["people.json", "people.json.bak"]);
        assert_eq!(PeopleDb::load(&sibling(&path, "bak")).unwrap().people().len(), 1, "the previous version, whole");
    }

    #[test]
    fn a_database_that_would_not_load_is_never_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        let mut db = PeopleDb::load(&path).unwrap();
        db.add(person("Yassine", Trust::Owner)).unwrap();
        db.save().unwrap();
        let before = std::fs::read_to_string(&path).unwrap();
        db.add(Person::new(PersonName::parse("Anna").unwrap(), Trust::Guest, "dlib", vec![1.0, 0.0, 0.0], 1)).unwrap();
        let error = db.save().unwrap_err().to_string();
        assert!(error.contains("Anna has a dlib embedding of 3 numbers"), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), before, "untouched");
        assert_eq!(files_in(dir.path()), ["people.json"], "no temporary file, no backup of a write that never was");
    }

    #[test]
    fn what_a_killed_writer_left_is_removed_when_the_robot_opens_the_database() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        let mut db = PeopleDb::load(&path).unwrap();
        db.add(person("Yassine", Trust::Owner)).unwrap();
        db.save().unwrap();
        for stray in ["people.json.tmp", "people.json.tmp-a1B2c3", "people.json.bak.tmp"] {
            std::fs::write(dir.path().join(stray), "half a database").unwrap();
        }
        std::fs::write(dir.path().join("people.json.notes"), "not ours to remove").unwrap();
        PeopleDb::open_recovering(&path).unwrap();
        assert_eq!(files_in(dir.path()), ["people.json", "people.json.lock", "people.json.notes"]);
    }

    #[test]
    fn a_full_disk_is_said_in_words() {
        let error = PeopleDbError::Write {
            path: "/var/lib/botronka/people.json".into(),
            source: std::io::Error::from(std::io::ErrorKind::StorageFull),
        };
        assert_eq!(
            error.to_string(),
            "cannot write the people database /var/lib/botronka/people.json: the disk is full (free some space; the last saved version is kept)"
        );
    }

    #[test]
    fn a_lock_waits_for_the_writer_holding_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        let held = PeopleDb::lock(&path).unwrap();
        let (taken, waited) = std::sync::mpsc::channel();
        let other = path.clone();
        let writer = std::thread::spawn(move || {
            let _second = PeopleDb::lock(&other).unwrap();
            taken.send(()).unwrap();
        });
        assert!(waited.recv_timeout(std::time::Duration::from_millis(200)).is_err(), "waits while held");
        drop(held);
        waited.recv().expect("taken once released");
        writer.join().unwrap();
    }

    #[test]
    fn the_originals_files_import_normalised_with_their_mixed_case_trust() {
        let dir = tempfile::tempdir().unwrap();
        let (face_db, trust_map) = (dir.path().join("face_db.json"), dir.path().join("trust_map.json"));
        std::fs::write(&face_db, r#"{"yassine": [3.0, 4.0], "ola": [0.0, 2.0]}"#).unwrap();
        std::fs::write(&trust_map, r#"{"yassine": "OWNER", "ola": "Friend"}"#).unwrap();
        let people = import_original(&face_db, &trust_map, Trust::Guest).unwrap();
        assert_eq!(people.len(), 2);
        let yassine = people.iter().find(|p| p.name.same_as("Yassine")).unwrap();
        assert_eq!((yassine.trust, yassine.embedding(ORIGINAL_MODEL)), (Trust::Owner, Some(&[0.6f32, 0.8][..])));
        std::fs::write(&trust_map, r#"{"yassine": "BOSS"}"#).unwrap();
        let error = import_original(&face_db, &trust_map, Trust::Guest).unwrap_err().to_string();
        assert!(error.contains("trust_map.json") && error.contains("\"BOSS\" is not a trust level"), "{error}");
    }

    #[test]
    fn a_bad_file_is_an_error_naming_it_and_is_left_as_it_is() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("people.json");
        for (content, problem) in [
            ("{not json", "key must be a string"),
            (r#"{"schema": 2, "people": []}"#, "schema 2 is not supported"),
            (
                r#"{"schema": 1, "people": [{"name": "r2d2", "trust": "GUEST", "embeddings": {"dlib": [1]}, "samples": 1, "enrolled_ms": 0}]}"#,
                "\"r2d2\" is not a name",
            ),
            (
                r#"{"schema": 1, "people": [{"name": "Bo", "trust": "BOSS", "embeddings": {"dlib": [1]}, "samples": 1, "enrolled_ms": 0}]}"#,
                "unknown trust level",
            ),
            (
                r#"{"schema": 1, "people": [{"name": "Bo", "trust": "GUEST", "embeddings": {"dlib": []}, "samples": 1, "enrolled_ms": 0}]}"#,
                "Bo has a dlib embedding of 0 numbers",
            ),
            (
                r#"{"schema": 1, "people": [{"name": "Bo", "trust": "GUEST", "embeddings": {"dlib": [1]}, "samples": 1, "enrolled_ms": 0}, {"name": "bo", "trust": "OWNER", "embeddings": {"dlib": [1]}, "samples": 1, "enrolled_ms": 0}]}"#,
                "Bo is listed twice",
            ),
        ] {
            std::fs::write(&path, content).unwrap();
            let error = PeopleDb::load(&path).unwrap_err().to_string();
            assert!(error.contains(&path.display().to_string()) && error.contains(problem), "{error}");
            assert!(error.contains("expected {\"schema\": 1"), "{error}");
            assert_eq!(std::fs::read_to_string(&path).unwrap(), content);
        }
    }
}
