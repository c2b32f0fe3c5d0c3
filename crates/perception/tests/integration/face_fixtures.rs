//! The real face engine (YuNet 2023mar + dlib ResNet through tract) on the real photos of
//! `../shared/fixtures/faces`: `cargo xtask test` runs these (`--ignored`) with the models folder.

use std::path::{Path, PathBuf};

use botronka_perception::face::{Backend, FaceEngine};

fn folder(variable: &str, beside: &str) -> PathBuf {
    let dir = std::env::var_os(variable)
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../..").join(beside), PathBuf::from);
    assert!(dir.is_dir(), "real engine missing: {} not found (set {variable})", dir.display());
    dir
}

/// The engine on every backend this build has: each must pass the same fixture tests.
fn engines() -> Vec<FaceEngine> {
    let models = folder("BOTRONKA_MODELS", "shared/models");
    Backend::available()
        .iter()
        .map(|&backend| {
            FaceEngine::standard(&models, backend)
                .unwrap_or_else(|error| panic!("the real models load on {backend:?}: {error}"))
        })
        .collect()
}

fn photo(name: &str) -> image::RgbImage {
    let path = folder("BOTRONKA_FIXTURES", "shared/fixtures/faces").join(name);
    image::open(&path).unwrap_or_else(|error| panic!("{}: {error}", path.display())).to_rgb8()
}

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// The embedding of the one (largest) face of a portrait.
fn portrait(engine: &FaceEngine, name: &str) -> Vec<f32> {
    let faces = engine.faces(&photo(name)).expect("inference");
    faces.into_iter().next().unwrap_or_else(|| panic!("{name}: no face")).1
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn yunet_finds_the_faces_the_fixture_readme_lists() {
    for engine in engines() {
        finds_the_listed_faces(&engine);
    }
}

fn finds_the_listed_faces(engine: &FaceEngine) {
    let expected = [
        ("obama_1.jpg", 1),
        ("obama_2.jpg", 1),
        ("obama_3.jpg", 1),
        ("biden_1.jpg", 1),
        ("biden_2.jpg", 1),
        ("kit_harington_1.jpg", 1),
        ("kit_harington_2.jpg", 1),
        ("rose_leslie_1.jpg", 1),
        ("rose_leslie_2.jpg", 1),
        ("alex_lacamoire_1.jpg", 1),
        ("alex_lacamoire_2.png", 1),
        ("multi_obama_biden.jpg", 2),
        ("multi_obama_biden_stage.jpg", 3),
        ("multi_kit_rose.jpg", 2),
        ("astronaut_1.jpg", 1),
        ("noface_cat.jpg", 0),
        ("noface_coffee.jpg", 0),
        ("noface_rocket.jpg", 0),
        ("noface_motorcycle.jpg", 0),
    ];
    let mut wrong = Vec::new();
    for (name, count) in expected {
        let faces = engine.detect(&photo(name)).expect("inference");
        if faces.len() != count {
            wrong.push(format!("{name}: {} faces, expected {count}", faces.len()));
        }
        assert!(faces.windows(2).all(|pair| pair[0].area() >= pair[1].area()), "{name}: largest first");
    }
    assert!(wrong.is_empty(), "{:?}: {wrong:?}", engine.backend());
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn every_same_person_pair_matches_and_every_different_pair_does_not() {
    for engine in engines() {
        pairs_match_exactly_within_a_person(&engine);
    }
}

fn pairs_match_exactly_within_a_person(engine: &FaceEngine) {
    let people: [(&str, &[&str]); 5] = [
        ("obama", &["obama_1.jpg", "obama_2.jpg", "obama_3.jpg"]),
        ("biden", &["biden_1.jpg", "biden_2.jpg"]),
        ("kit", &["kit_harington_1.jpg", "kit_harington_2.jpg"]),
        ("rose", &["rose_leslie_1.jpg", "rose_leslie_2.jpg"]),
        ("alex", &["alex_lacamoire_1.jpg", "alex_lacamoire_2.png"]),
    ];
    let embedded: Vec<(&str, &str, Vec<f32>)> = people
        .iter()
        .flat_map(|(person, photos)| photos.iter().map(|name| (*person, *name, portrait(engine, name))))
        .collect();
    let mut wrong = Vec::new();
    for (i, (person_a, photo_a, a)) in embedded.iter().enumerate() {
        for (person_b, photo_b, b) in &embedded[i + 1..] {
            let d = distance(a, b);
            let same = person_a == person_b;
            eprintln!("{photo_a} ~ {photo_b}: {d:.3} ({})", if same { "same" } else { "different" });
            if same != (d < 0.6) {
                wrong.push(format!("{photo_a} ~ {photo_b}: {d:.3}"));
            }
        }
    }
    assert!(wrong.is_empty(), "{:?}: {wrong:?}", engine.backend());
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn people_in_group_photos_are_identified_and_the_stranger_stays_unknown() {
    for engine in engines() {
        groups_are_identified(&engine);
    }
}

fn groups_are_identified(engine: &FaceEngine) {
    let enrolled: Vec<(&str, Vec<f32>)> = [
        ("obama", "obama_1.jpg"),
        ("biden", "biden_1.jpg"),
        ("kit", "kit_harington_1.jpg"),
        ("rose", "rose_leslie_1.jpg"),
        ("alex", "alex_lacamoire_1.jpg"),
    ]
    .into_iter()
    .map(|(person, name)| (person, portrait(engine, name)))
    .collect();
    let identify = |embedding: &[f32]| {
        enrolled
            .iter()
            .map(|(person, known)| (*person, distance(embedding, known)))
            .filter(|(_, d)| *d < 0.6)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(person, _)| person)
    };
    for (name, left_to_right) in [
        ("multi_obama_biden.jpg", vec![Some("obama"), Some("biden")]),
        ("multi_kit_rose.jpg", vec![Some("rose"), Some("kit")]),
    ] {
        let mut faces = engine.faces(&photo(name)).expect("inference");
        faces.sort_by(|a, b| a.0.bbox[0].total_cmp(&b.0.bbox[0]));
        let names: Vec<Option<&str>> = faces.iter().map(|(_, embedding)| identify(embedding)).collect();
        assert_eq!(names, left_to_right, "{name} on {:?}", engine.backend());
    }
    // On stage: Biden left, Obama right, and a child in the crowd nobody enrolled.
    let stage = engine.faces(&photo("multi_obama_biden_stage.jpg")).expect("inference");
    let mut named: Vec<(f32, Option<&str>)> = stage.iter().map(|(face, e)| (face.bbox[0], identify(e))).collect();
    named.sort_by(|a, b| a.0.total_cmp(&b.0));
    let known: Vec<&str> = named.iter().filter_map(|(_, name)| *name).collect();
    assert_eq!(known, ["biden", "obama"], "{named:?}");
    assert_eq!(identify(&portrait(engine, "astronaut_1.jpg")), None, "the stranger is nobody");
}
