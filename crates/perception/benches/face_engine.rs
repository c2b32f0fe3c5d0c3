//! Face engine speed on the real models and photos (`cargo xtask bench` sets BOTRONKA_MODELS):
//! YuNet at 640×480 and 320×240, one dlib embedding, and a whole frame → identity.
#![allow(missing_docs, reason = "criterion_group! makes a public function without docs; a bench is no library")]

use std::path::{Path, PathBuf};
use std::time::Duration;

use botronka_perception::face::{Backend, FaceEngine};
use criterion::{Criterion, criterion_group, criterion_main};

fn folder(variable: &str, beside: &str) -> PathBuf {
    std::env::var_os(variable)
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../..").join(beside), PathBuf::from)
}

fn face_engine(c: &mut Criterion) {
    let models = folder("BOTRONKA_MODELS", "shared/models");
    let photo =
        image::open(folder("BOTRONKA_FIXTURES", "shared/fixtures/faces").join("obama_3.jpg")).expect("photo").to_rgb8();
    let vga = image::imageops::resize(&photo, 640, 480, image::imageops::FilterType::Triangle);
    let qvga = image::imageops::resize(&photo, 320, 240, image::imageops::FilterType::Triangle);
    for &backend in Backend::available() {
        let engine = FaceEngine::standard(&models, backend).expect("the models load (set BOTRONKA_MODELS)");
        let face = engine.detect(&vga).expect("inference").into_iter().next().expect("a face");
        let mut group = c.benchmark_group(format!("face/{backend:?}"));
        group.measurement_time(Duration::from_secs(8)).sample_size(30);
        group.bench_function("detect 640x480", |b| b.iter(|| engine.detect(&vga).expect("inference")));
        group.bench_function("detect 320x240", |b| b.iter(|| engine.detect(&qvga).expect("inference")));
        group.bench_function("embed one face", |b| b.iter(|| engine.embed(&vga, &face).expect("inference")));
        group.bench_function("frame to identity 640x480", |b| b.iter(|| engine.seen(&vga).expect("inference")));
        group.finish();
    }
}

criterion_group!(benches, face_engine);
criterion_main!(benches);
