//! The people database survives its writer being SIGKILLed at any point: every load afterwards
//! gives the last committed version or the one after it, never an error.

use std::io::{BufRead as _, Write as _};
use std::process::{Command, Stdio};
use std::time::Duration;

use botronka_bus::Trust;
use botronka_bus::people::PersonName;
use botronka_perception::people::{PeopleDb, Person};

const WRITER: &str = "BOTRONKA_DB_WRITER";
const TEST: &str = "db_crash::writers_killed_at_random_points_never_leave_a_broken_database";

/// The child's side: rewrite the database forever (nine people, long embeddings, so a write takes
/// a while), printing each committed version.
fn write_forever(path: &std::path::Path) -> ! {
    let writer = PersonName::parse("Writer").unwrap();
    let mut out = std::io::stdout().lock();
    loop {
        let current = PeopleDb::load(path).expect("the writer loads what it wrote");
        let version = current.find("writer").map_or(0, |person| person.samples) + 1;
        let mut next = PeopleDb::empty(path);
        let embedding: Vec<f32> = (0..512).map(|i| (i as f32 + version as f32).sin()).collect();
        next.add(Person::new(writer.clone(), Trust::Guest, "dlib", embedding, version)).unwrap();
        for extra in ["a", "b", "c", "d", "e", "f", "g", "h"] {
            let other = PersonName::parse(&format!("Extra {extra}")).unwrap();
            next.add(Person::new(other, Trust::Guest, "dlib", vec![0.5; 512], 1)).unwrap();
        }
        next.save().expect("saved");
        writeln!(out, "committed {version}").unwrap();
        out.flush().unwrap();
    }
}

#[test]
#[allow(clippy::disallowed_methods)] // the parent waits in real time for the child it kills
fn writers_killed_at_random_points_never_leave_a_broken_database() {
    if let Some(path) = std::env::var_os(WRITER) {
        write_forever(std::path::Path::new(&path));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("people.json");
    let mut committed = 0u32;
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for round in 0..200 {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", TEST, "--nocapture", "--test-threads=1"])
            .env(WRITER, &path)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        std::thread::sleep(Duration::from_micros(2_000 + state % 30_000));
        child.kill().unwrap();
        child.wait().unwrap();
        let output = std::io::BufReader::new(child.stdout.take().unwrap());
        for line in output.lines().map_while(Result::ok) {
            // libtest may print "test NAME ... " before the first line on the same line.
            if let Some(version) = line.split("committed ").nth(1).and_then(|v| v.trim().parse().ok()) {
                committed = version;
            }
        }
        let db = PeopleDb::load(&path).unwrap_or_else(|error| panic!("round {round}: {error}"));
        let version = db.find("writer").map_or(0, |person| person.samples);
        assert!(
            version == committed || version == committed + 1,
            "round {round}: version {version} after committing {committed}"
        );
        committed = version;
    }
    assert!(committed > 0, "the writer committed something");
}
