//! The pipe camera against a fake producer that writes I420 frames, as `rpicam-vid` does.

use std::path::Path;
use std::time::Duration;

use botronka_perception::camera::{Camera, CameraError, CameraFaces, PipeCamera, rgb_to_yuv420};
use botronka_perception::face::{Backend, FaceEngine};
use botronka_perception::vision::FaceSource;
use image::RgbImage;

/// A producer that writes `frames` once, then stays alive (or exits when `then_exit`).
fn producer(dir: &Path, frames: &[RgbImage], then_exit: bool) -> Vec<String> {
    let file = dir.join("frames.yuv");
    let bytes: Vec<u8> = frames.iter().flat_map(rgb_to_yuv420).collect();
    std::fs::write(&file, bytes).unwrap();
    let tail = if then_exit { "" } else { "; sleep 30" };
    vec!["sh".into(), "-c".into(), format!("cat {}{tail}", file.display())]
}

fn solid(width: u32, height: u32, rgb: [u8; 3]) -> RgbImage {
    RgbImage::from_pixel(width, height, image::Rgb(rgb))
}

#[test]
fn frames_arrive_decoded_and_the_newest_wins() {
    let dir = tempfile::tempdir().unwrap();
    let frames = [solid(64, 48, [200, 30, 30]), solid(64, 48, [30, 30, 200])];
    let camera = PipeCamera::new(producer(dir.path(), &frames, false), 64, 48, Duration::from_secs(2));
    let mut frame = camera.frame().expect("a frame");
    // Both frames are written at once: the reader keeps the newest one, or the first if it was quick.
    if frame.get_pixel(10, 10)[0] > 100 {
        frame = camera.frame().unwrap_or(frame);
    }
    assert_eq!(frame.dimensions(), (64, 48));
    let pixel = frame.get_pixel(10, 10);
    assert!(pixel[2] > 150 && pixel[0] < 80, "{pixel:?}");
    let stalled = camera.frame().unwrap_err().to_string();
    assert!(stalled.contains("no frame from the camera"), "{stalled}");
}

#[test]
fn a_producer_that_exits_is_started_again_and_one_that_gives_nothing_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let once =
        PipeCamera::new(producer(dir.path(), &[solid(32, 32, [0, 255, 0])], true), 32, 32, Duration::from_secs(2));
    assert!(once.frame().is_ok());
    // Its end may be reported once ("stopped"); then it is started afresh and frames come again.
    assert!((0..3).any(|_| once.frame().is_ok()), "started afresh");
    let nothing = PipeCamera::new(vec!["true".into()], 32, 32, Duration::from_secs(2));
    let error = nothing.frame().unwrap_err().to_string();
    assert!(error.contains("the camera (true) stopped"), "{error}");
}

#[test]
fn a_missing_camera_program_is_named() {
    let camera = PipeCamera::new(vec!["/nonexistent/rpicam-vid".into()], 32, 32, Duration::from_secs(1));
    let error = camera.frame().unwrap_err();
    assert!(matches!(&error, CameraError::Start { program, .. } if program == "/nonexistent/rpicam-vid"), "{error:?}");
    assert!(error.to_string().starts_with("cannot start the camera (/nonexistent/rpicam-vid): "), "{error}");
}

#[test]
#[ignore = "real engine: cargo xtask test"]
fn the_face_engine_finds_the_person_on_a_piped_fixture_frame() {
    let models = std::env::var_os("BOTRONKA_MODELS").expect("real engine missing: BOTRONKA_MODELS");
    let models = Path::new(&models);
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/faces");
    let photo = image::open(fixtures.join("multi_obama_biden.jpg")).expect("fixture").to_rgb8();
    let frame = image::imageops::resize(&photo, 640, 480, image::imageops::FilterType::Triangle);
    let dir = tempfile::tempdir().unwrap();
    let camera = PipeCamera::new(producer(dir.path(), &[frame], false), 640, 480, Duration::from_secs(2));
    let engine = FaceEngine::standard(models, Backend::Tract).expect("models");
    let faces = CameraFaces::new(Box::new(camera), std::sync::Arc::new(engine)).faces().expect("faces");
    assert_eq!(faces.len(), 2, "both faces survive the I420 round trip");
    assert_eq!(faces[0].embedding.len(), 128);
}
