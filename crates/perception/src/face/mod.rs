//! The face engine: YuNet 2023mar detection with our own decoding and NMS, landmark alignment, and
//! an embedder chosen by configuration (dlib ResNet, the default, or SFace), run with `tract-onnx`.
//!
//! Detection scales the image so its longer side is at most 640 px and pads it (bottom, right) to
//! a multiple of 32, as the fixture counts were measured; every face is kept, largest first.
//! Each embedder brings its template, input layout and threshold ([`Embedder::metric`]).
//! Everything here blocks: the vision child calls it from `spawn_blocking`.

pub mod geometry;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use image::RgbImage;
use tract_onnx::prelude::*;

use crate::people::Metric;
use crate::vision::{SeenFace, VisionConfig};
use botronka_bus::config::Paths;
pub use geometry::Detection;
use geometry::{DLIB_TEMPLATE, SFACE_TEMPLATE, Similarity, StrideOutputs, aligned_crop, decode, suppress};

/// The longest side YuNet sees.
pub const DETECTION_MAX_SIDE: u32 = 640;
const STRIDES: [usize; 3] = [8, 16, 32];

/// Which face embedder, with what belongs to its model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Embedder {
    /// dlib's ResNet: 150×150 RGB planar 0..255, Euclidean distance < 0.6.
    Dlib,
    /// SFace 2021dec (the original's): 112×112 BGR planar 0..255, cosine similarity > 0.363.
    Sface,
}

impl Embedder {
    /// From the configuration's name (`dlib` or `sface`).
    pub fn named(name: &str) -> Option<Embedder> {
        match name {
            "dlib" => Some(Embedder::Dlib),
            "sface" => Some(Embedder::Sface),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Embedder::Dlib => "dlib",
            Embedder::Sface => "sface",
        }
    }

    /// The model file in the models folder.
    pub fn model_file(self) -> &'static str {
        match self {
            Embedder::Dlib => "dlib_face_recognition_resnet_model_v1.onnx",
            Embedder::Sface => "face_recognition_sface_2021dec.onnx",
        }
    }

    /// How two embeddings compare, with the model's own threshold.
    pub fn metric(self) -> Metric {
        match self {
            Embedder::Dlib => Metric::Euclidean { max: 0.6 },
            // OpenCV's published threshold for SFace.
            Embedder::Sface => Metric::Cosine { min: 0.363 },
        }
    }

    fn size(self) -> usize {
        match self {
            Embedder::Dlib => 150,
            Embedder::Sface => 112,
        }
    }

    fn template(self) -> &'static [[f32; 2]; 5] {
        match self {
            Embedder::Dlib => &DLIB_TEMPLATE,
            Embedder::Sface => &SFACE_TEMPLATE,
        }
    }

    /// The source channel of each input plane.
    fn channels(self) -> [usize; 3] {
        match self {
            Embedder::Dlib => [0, 1, 2],
            Embedder::Sface => [2, 1, 0],
        }
    }
}

/// A model or image the engine could not use; names the file.
#[derive(Debug, thiserror::Error)]
pub enum FaceError {
    #[error(transparent)]
    Missing(#[from] botronka_bus::config::MissingModel),
    #[error("cannot load the face model {path}: {reason}")]
    Model { path: PathBuf, reason: String },
    #[error("face inference failed: {0}")]
    Inference(String),
}

type Plan = Arc<TypedRunnableModel>;

/// Detector and embedder, loaded once and shared (the detector is planned once per input size).
pub struct FaceEngine {
    detector: PathBuf,
    detectors: Mutex<HashMap<(usize, usize), Plan>>,
    embedder: Plan,
    kind: Embedder,
    score_threshold: f32,
    nms_iou: f32,
}

impl std::fmt::Debug for FaceEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaceEngine").field("detector", &self.detector).field("embedder", &self.kind).finish()
    }
}

fn inference(error: impl std::fmt::Display) -> FaceError {
    FaceError::Inference(error.to_string())
}

fn plan(path: &Path, shape: [usize; 4]) -> Result<Plan, FaceError> {
    let failed = |error: TractError| FaceError::Model { path: path.to_owned(), reason: format!("{error:#}") };
    tract_onnx::onnx()
        .with_ignore_output_shapes(true)
        .with_ignore_value_info(true)
        .model_for_path(path)
        .and_then(|model| model.with_input_fact(0, f32::fact(shape).into()))
        .and_then(|model| model.into_optimized())
        .and_then(|model| model.into_runnable())
        .map_err(failed)
}

impl FaceEngine {
    /// The engine `[perception.vision]` names, with its models from `paths.models_dir`.
    pub fn from_config(config: &VisionConfig, paths: &Paths) -> Result<FaceEngine, FaceError> {
        let kind = Embedder::named(&config.embedder).unwrap_or(Embedder::Dlib);
        let detector = paths.model(&config.detector_model)?;
        let embedder = paths.model(kind.model_file())?;
        FaceEngine::load(&detector, &embedder, kind, config.detector_score, config.detector_nms)
    }

    /// Loads the detector and the embedder; fails naming the file that is missing or unusable.
    pub fn load(
        detector: &Path,
        embedder: &Path,
        kind: Embedder,
        score_threshold: f32,
        nms_iou: f32,
    ) -> Result<FaceEngine, FaceError> {
        if !detector.is_file() {
            return Err(FaceError::Model { path: detector.to_owned(), reason: "no such file".into() });
        }
        let size = kind.size();
        let embedder = plan(embedder, [1, 3, size, size])?;
        let engine = FaceEngine {
            detector: detector.to_owned(),
            detectors: Mutex::new(HashMap::new()),
            embedder,
            kind,
            score_threshold,
            nms_iou,
        };
        engine.detector_for(DETECTION_MAX_SIDE as usize, 480)?;
        Ok(engine)
    }

    pub fn embedder(&self) -> Embedder {
        self.kind
    }

    fn detector_for(&self, width: usize, height: usize) -> Result<Plan, FaceError> {
        let mut detectors = self.detectors.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(plan) = detectors.get(&(width, height)) {
            return Ok(Arc::clone(plan));
        }
        let planned = plan(&self.detector, [1, 3, height, width])?;
        detectors.insert((width, height), Arc::clone(&planned));
        Ok(planned)
    }

    /// Every face in `image` scoring at least the threshold, in `image`'s pixels, largest first.
    pub fn detect(&self, image: &RgbImage) -> Result<Vec<Detection>, FaceError> {
        let (width, height) = image.dimensions();
        let scale = (DETECTION_MAX_SIDE as f32 / width.max(height) as f32).min(1.0);
        let scaled = if scale < 1.0 {
            let (w, h) = (((width as f32) * scale).round() as u32, ((height as f32) * scale).round() as u32);
            image::imageops::resize(image, w.max(1), h.max(1), image::imageops::FilterType::Triangle)
        } else {
            image.clone()
        };
        let (w, h) = (scaled.width() as usize, scaled.height() as usize);
        let (padded_w, padded_h) = (w.div_ceil(32) * 32, h.div_ceil(32) * 32);
        let mut input = vec![0.0f32; 3 * padded_w * padded_h];
        for (x, y, pixel) in scaled.enumerate_pixels() {
            let at = y as usize * padded_w + x as usize;
            // BGR planes, 0..255, no normalisation.
            for (plane, channel) in [2, 1, 0].into_iter().enumerate() {
                input[plane * padded_w * padded_h + at] = f32::from(pixel[channel]);
            }
        }
        let plan = self.detector_for(padded_w, padded_h)?;
        let tensor = Tensor::from_shape(&[1, 3, padded_h, padded_w], &input).map_err(inference)?;
        let outputs = plan.run(tvec!(tensor.into())).map_err(inference)?;
        let model = plan.model();
        let named = |name: String| -> Result<&[f32], FaceError> {
            let outlets = model.output_outlets().map_err(inference)?;
            let index = outlets
                .iter()
                .position(|&outlet| model.outlet_label(outlet).unwrap_or(&model.node(outlet.node).name) == name)
                .ok_or_else(|| FaceError::Inference(format!("the detector has no output {name}")))?;
            outputs[index].try_as_plain_ram().and_then(|plain| plain.as_slice::<f32>()).map_err(inference)
        };
        let mut faces = Vec::new();
        for stride in STRIDES {
            let stride_outputs = StrideOutputs {
                stride,
                cls: named(format!("cls_{stride}"))?,
                obj: named(format!("obj_{stride}"))?,
                bbox: named(format!("bbox_{stride}"))?,
                kps: named(format!("kps_{stride}"))?,
            };
            decode(&stride_outputs, padded_w, self.score_threshold, &mut faces);
        }
        Ok(suppress(faces, self.nms_iou).into_iter().map(|face| face.scaled(1.0 / scale)).collect())
    }

    /// The embedding of `face`, aligned on the embedder's template.
    pub fn embed(&self, image: &RgbImage, face: &Detection) -> Result<Vec<f32>, FaceError> {
        let size = self.kind.size();
        let transform = Similarity::estimate(&face.landmarks, self.kind.template());
        let (width, height) = (image.width() as usize, image.height() as usize);
        let planes = aligned_crop(image.as_raw(), width, height, transform, size, self.kind.channels());
        let tensor = Tensor::from_shape(&[1, 3, size, size], &planes).map_err(inference)?;
        let outputs = self.embedder.run(tvec!(tensor.into())).map_err(inference)?;
        let plain = outputs[0].try_as_plain_ram().map_err(inference)?;
        Ok(plain.as_slice::<f32>().map_err(inference)?.to_vec())
    }

    /// Every face with its embedding, largest first.
    pub fn faces(&self, image: &RgbImage) -> Result<Vec<(Detection, Vec<f32>)>, FaceError> {
        self.detect(image)?
            .into_iter()
            .map(|face| {
                let embedding = self.embed(image, &face)?;
                Ok((face, embedding))
            })
            .collect()
    }

    /// The faces of `image` as the vision child sees them.
    pub fn seen(&self, image: &RgbImage) -> Result<Vec<SeenFace>, FaceError> {
        Ok(self
            .faces(image)?
            .into_iter()
            .map(|(face, embedding)| SeenFace { bbox: face.pixel_box(), embedding })
            .collect())
    }
}
