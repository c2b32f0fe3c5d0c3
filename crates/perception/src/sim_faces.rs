//! The simulated camera and face engine: every person the [`SimWorld`] puts in view has a face.
//!
//! A simulated person's embedding is a unit vector drawn from their world name, so the same person
//! always looks the same and two people never look alike (distance ≈ 1.4, far beyond dlib's 0.6).
//! Everything after the face engine (matching, the stability gate, the people database,
//! enrolment) is the real code. Faces are listed in the order people appeared, the first the largest.
//! [`PhotoCamera`] (`sim.camera = "photos"`) shows the people's photos to the real face engine instead.

use std::sync::{Arc, Mutex};

use botronka_hal::sim::SimWorld;

use crate::people::Metric;
use crate::vision::{FaceSource, SeenFace, SightError};

/// Numbers in a simulated embedding (dlib's size).
pub const SIM_EMBEDDING_LEN: usize = 128;

/// The faces of the people in view of the simulated world.
#[derive(Debug)]
pub struct WorldFaces {
    world: Arc<SimWorld>,
}

impl WorldFaces {
    /// The faces of whoever `world` puts in view, read at each call.
    pub fn new(world: Arc<SimWorld>) -> WorldFaces {
        WorldFaces { world }
    }
}

/// The database key of simulated faces.
pub const SIM_MODEL: &str = "sim";

impl FaceSource for WorldFaces {
    fn model(&self) -> &str {
        SIM_MODEL
    }

    fn metric(&self) -> Metric {
        Metric::Euclidean { max: 0.6 }
    }

    fn faces(&self) -> Result<Vec<SeenFace>, SightError> {
        let people = self.world.people_at(self.world.now());
        Ok(people
            .iter()
            .zip(0..)
            .map(|(name, at)| SeenFace { bbox: face_box(at), embedding: sim_embedding(name) })
            .collect())
    }

    /// The room at 640×480: a wall, a floor, and each person in view as a plain face in its box.
    fn snapshot(&self) -> Result<Option<image::RgbImage>, SightError> {
        let people = self.world.people_at(self.world.now());
        let boxes: Vec<[i32; 4]> = people.iter().zip(0..).map(|(_, at)| face_box(at)).collect();
        let inside = |x: i32, y: i32, [left, top, width, height]: [i32; 4]| {
            (left..left + width).contains(&x) && (top..top + height).contains(&y)
        };
        Ok(Some(image::RgbImage::from_fn(640, 480, |x, y| {
            let (x, y) = (x as i32, y as i32);
            let face = boxes.iter().find(|&&bbox| inside(x, y, bbox));
            match face {
                Some(&[left, top, side, _]) => {
                    let eye = |at: i32| (x - (left + side * at / 10)).abs() < side / 14;
                    let eyes = (y - (top + side * 2 / 5)).abs() < side / 14 && (eye(3) || eye(7));
                    let mouth =
                        (y - (top + side * 3 / 4)).abs() < side / 30 && (x - (left + side / 2)).abs() < side / 5;
                    if eyes || mouth { image::Rgb([60, 40, 30]) } else { image::Rgb([225, 185, 150]) }
                }
                None if y < 330 => image::Rgb([170, 185, 200]),
                None => image::Rgb([120, 100, 80]),
            }
        })))
    }
}

/// Where the `at`th person in view is in the frame: the first the largest.
fn face_box(at: i32) -> [i32; 4] {
    let side = (220 - 40 * at).max(40);
    [40 + 200 * at, 60, side, side]
}

/// The simulated face of `name`: a unit vector from a hash of the name.
pub fn sim_embedding(name: &str) -> Vec<f32> {
    // FNV-1a seeds a xorshift stream; stable across runs and platforms.
    let mut state = name
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |hash, byte| (hash ^ u64::from(byte)).wrapping_mul(0x100_0000_01b3));
    let mut values: Vec<f32> = (0..SIM_EMBEDDING_LEN)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect();
    let norm = values.iter().map(|x| x * x).sum::<f32>().sqrt();
    values.iter_mut().for_each(|x| *x /= norm);
    values
}

/// The simulated camera of `sim.camera = "photos"`: each person in view is shown by their photo
/// (`<name>_1.jpg`, `.jpeg` or `.png` in the fixtures folder), side by side, each fitted into an
/// equal share of a frame of the camera's size, as a real camera always gives. Seen through
/// [`CameraFaces`](crate::camera::CameraFaces), the real face engine sees them. A person without a
/// photo is not shown (a warning names the folder looked in). The frame is composed again only
/// when the people in view change.
#[derive(Debug)]
pub struct PhotoCamera {
    world: Arc<SimWorld>,
    fixtures: std::path::PathBuf,
    size: (u32, u32),
    last: Mutex<Option<(Vec<String>, image::RgbImage)>>,
}

/// The photo of `name` numbered `number` in `fixtures`, if there is one.
pub fn person_photo(fixtures: &std::path::Path, name: &str, number: u32) -> Option<std::path::PathBuf> {
    ["jpg", "jpeg", "png"]
        .iter()
        .map(|ext| fixtures.join(format!("{}_{number}.{ext}", name.to_lowercase())))
        .find(|path| path.is_file())
}

impl PhotoCamera {
    /// A camera of `width`×`height` pixels looking at `world`'s people.
    pub fn new(world: Arc<SimWorld>, fixtures: std::path::PathBuf, (width, height): (u32, u32)) -> PhotoCamera {
        PhotoCamera { world, fixtures, size: (width.max(1), height.max(1)), last: Mutex::default() }
    }

    /// The photo of `name`, if it has one that can be read.
    fn photo(&self, name: &str) -> Option<image::RgbImage> {
        let Some(path) = person_photo(&self.fixtures, name, 1) else {
            tracing::warn!(name, folder = %self.fixtures.display(), "no photo of this simulated person");
            return None;
        };
        image::open(&path)
            .map(|photo| photo.to_rgb8())
            .inspect_err(|error| tracing::warn!(%error, path = %path.display(), "unreadable photo"))
            .ok()
    }

    /// The frame showing `people`.
    fn compose(&self, people: &[String]) -> image::RgbImage {
        let photos: Vec<image::RgbImage> = people.iter().filter_map(|name| self.photo(name)).collect();
        let (width, height) = self.size;
        let mut frame = image::RgbImage::new(width, height);
        let share = width / u32::try_from(photos.len().max(1)).unwrap_or(u32::MAX);
        for (photo, at) in photos.iter().zip(0u32..) {
            let scale = (share as f32 / photo.width() as f32).min(height as f32 / photo.height() as f32);
            let (w, h) = ((photo.width() as f32 * scale) as u32, (photo.height() as f32 * scale) as u32);
            let fitted = image::imageops::resize(photo, w.max(1), h.max(1), image::imageops::FilterType::Triangle);
            image::imageops::overlay(&mut frame, &fitted, i64::from(share * at), 0);
        }
        frame
    }
}

impl crate::camera::Camera for PhotoCamera {
    fn frame(&self) -> Result<image::RgbImage, crate::camera::CameraError> {
        let people = self.world.people_at(self.world.now());
        let mut last = self.last.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        match last.as_ref() {
            Some((shown, frame)) if *shown == people => Ok(frame.clone()),
            _ => {
                let frame = self.compose(&people);
                *last = Some((people, frame.clone()));
                Ok(frame)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use botronka_hal::WheelPins;
    use botronka_hal::sim::{SimConfig, Step, WorldChange};

    use super::*;
    use crate::camera::Camera;

    #[test]
    fn the_photo_camera_always_gives_its_own_size_with_each_person_in_an_equal_share() {
        let fixtures = tempfile::tempdir().expect("temp dir");
        // A tall red photo and a wide blue one: each is fitted into its share, left to right.
        image::RgbImage::from_pixel(300, 600, image::Rgb([255, 0, 0])).save(fixtures.path().join("ann_1.png")).unwrap();
        image::RgbImage::from_pixel(900, 300, image::Rgb([0, 0, 255])).save(fixtures.path().join("bob_1.jpg")).unwrap();
        let step = |at_s, change| Step { at: Duration::from_secs(at_s), line: 0, change };
        let timeline = vec![
            step(0, WorldChange::PersonAppears { name: "Ann".into() }),
            step(0, WorldChange::PersonAppears { name: "bob".into() }),
            step(0, WorldChange::PersonAppears { name: "nophoto".into() }),
        ];
        let wiring = WheelPins { in1: 5, in2: 6, in3: 13, in4: 19 };
        let world = Arc::new(SimWorld::new(tokio::time::Instant::now(), SimConfig::default(), wiring, timeline));
        let camera = PhotoCamera::new(world, fixtures.path().to_owned(), (640, 480));
        let frame = camera.frame().expect("a frame");
        assert_eq!(frame.dimensions(), (640, 480), "the camera's size, whoever is in view");
        assert_eq!(frame.get_pixel(100, 200).0, [255, 0, 0], "Ann fills the left half's height");
        assert_eq!(frame.get_pixel(100, 479).0, [255, 0, 0]);
        assert_eq!(frame.get_pixel(260, 10).0, [0, 0, 0], "Ann is 240 wide at most");
        let blue = frame.get_pixel(480, 50).0;
        assert!(blue[2] > 200 && blue[0] < 40, "Bob in the right half: {blue:?}");
        assert_eq!(frame.get_pixel(480, 200).0, [0, 0, 0], "Bob is 320×107");
        assert_eq!(camera.frame().expect("again"), frame, "the same people, the same frame");
    }

    #[test]
    fn the_same_name_always_looks_the_same_and_two_names_never_alike() {
        assert_eq!(sim_embedding("anna"), sim_embedding("anna"));
        let names = ["anna", "bob", "owner", "stranger", "stranger2", "yassine"];
        for a in names {
            let norm: f32 = sim_embedding(a).iter().map(|x| x * x).sum();
            assert!((norm - 1.0).abs() < 1e-4);
            for b in names.iter().filter(|&&b| b != a) {
                let distance =
                    sim_embedding(a).iter().zip(sim_embedding(b)).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
                assert!(distance > 1.0, "{a} and {b} are {distance} apart, far beyond dlib's 0.6");
            }
        }
    }
}
