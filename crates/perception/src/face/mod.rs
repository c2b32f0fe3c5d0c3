//! The face engine: YuNet 2023mar detection with our own decoding and NMS, landmark alignment, and
//! an embedder chosen by configuration (dlib ResNet, the default, or SFace). The networks run on an
//! inference [`Backend`]: `tract-onnx` (pure Rust, the robot's) or OpenCV's dnn behind the `opencv`
//! feature; everything before and after the networks is the same code for both.
//!
//! Detection scales the image so its longer side is at most 640 px and pads it (bottom, right) to
//! a multiple of 32, as the fixture counts were measured; every face is kept, largest first.
//! Each embedder brings its template, input layout and threshold ([`Embedder::metric`]).
//! Everything here blocks: the vision child calls it from `spawn_blocking`.

pub mod geometry;
#[cfg(feature = "opencv")]
mod opencv_backend;
mod tract_backend;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use image::RgbImage;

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
    /// SFace 2021dec (the model of the Python prototype's face database, so it can be imported):
    /// 112×112 BGR planar 0..255, cosine similarity > 0.363.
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

    /// The configuration's name (`dlib` or `sface`), also the key of its embeddings in the people database.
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
    /// A model file the configuration names is not in `paths.models_dir`.
    #[error(transparent)]
    Missing(#[from] botronka_bus::config::MissingModel),
    /// A model file is not at the path given to [`FaceEngine::load`], or the backend cannot load it.
    #[error("cannot load the face model {path}: {reason}")]
    Model {
        /// The detector or embedder file that failed.
        path: PathBuf,
        /// Why: "no such file", "not UTF-8", or the backend's error.
        reason: String,
    },
    /// A network failed to run, or the detector lacks an expected output; the backend's message.
    #[error("face inference failed: {0}")]
    Inference(String),
    /// The configured backend is not compiled into this build; carries its feature's name.
    #[error("this build has no {0} backend (build with `--features {0}`)")]
    NoBackend(&'static str),
}

/// Which library runs the networks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// `tract-onnx`, pure Rust, in every build; the robot's.
    Tract,
    /// OpenCV's dnn (`read_net_from_onnx`), in builds with the `opencv` feature.
    OpenCv,
}

impl Backend {
    /// From the configuration's name (`tract` or `opencv`).
    pub fn named(name: &str) -> Option<Backend> {
        match name {
            "tract" => Some(Backend::Tract),
            "opencv" => Some(Backend::OpenCv),
            _ => None,
        }
    }

    /// The backends this build has.
    pub fn available() -> &'static [Backend] {
        if cfg!(feature = "opencv") { &[Backend::Tract, Backend::OpenCv] } else { &[Backend::Tract] }
    }
}

/// The two networks on one backend.
trait Networks: Send + Sync {
    /// Readies YuNet for a `[1, 3, height, width]` input, so the first frame of that size costs
    /// no more than the next (tract plans the network once per input size).
    fn prepare(&self, _width: usize, _height: usize) -> Result<(), FaceError> {
        Ok(())
    }
    /// YuNet on a `[1, 3, height, width]` BGR input: the output named `name`.
    fn detect(&self, input: &[f32], width: usize, height: usize) -> Result<Outputs, FaceError>;
    /// The embedder on a `[1, 3, size, size]` input.
    fn embed(&self, input: &[f32], size: usize) -> Result<Vec<f32>, FaceError>;
}

/// The detector's outputs by name.
type Outputs = HashMap<String, Vec<f32>>;

/// What YuNet is given for an image: scaled to at most [`DETECTION_MAX_SIDE`], then padded with
/// black to multiples of 32 (its largest stride).
#[derive(Clone, Copy, Debug, PartialEq)]
struct DetectorInput {
    scale: f32,
    scaled: (usize, usize),
    padded: (usize, usize),
}

impl DetectorInput {
    fn of(width: u32, height: u32) -> DetectorInput {
        let scale = (DETECTION_MAX_SIDE as f32 / width.max(height).max(1) as f32).min(1.0);
        let scaled = if scale < 1.0 {
            let side = |pixels: u32| ((pixels as f32 * scale).round() as usize).max(1);
            (side(width), side(height))
        } else {
            (width.max(1) as usize, height.max(1) as usize)
        };
        DetectorInput { scale, scaled, padded: (scaled.0.div_ceil(32) * 32, scaled.1.div_ceil(32) * 32) }
    }
}

/// Detector and embedder, loaded once and shared.
pub struct FaceEngine {
    networks: Box<dyn Networks>,
    backend: Backend,
    kind: Embedder,
    score_threshold: f32,
    nms_iou: f32,
}

impl std::fmt::Debug for FaceEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaceEngine").field("backend", &self.backend).field("embedder", &self.kind).finish()
    }
}

fn inference(error: impl std::fmt::Display) -> FaceError {
    FaceError::Inference(error.to_string())
}

impl FaceEngine {
    /// The engine `[perception.vision]` names, with its models from `paths.models_dir`.
    pub fn from_config(config: &VisionConfig, paths: &Paths) -> Result<FaceEngine, FaceError> {
        let kind = Embedder::named(&config.embedder).unwrap_or(Embedder::Dlib);
        let backend = Backend::named(&config.backend).unwrap_or(Backend::Tract);
        let detector = paths.model(&config.detector_model)?;
        let embedder = paths.model(kind.model_file())?;
        let engine = FaceEngine::load(&detector, &embedder, kind, backend, config.detector_score, config.detector_nms)?;
        // The vision child's two frame sizes: recognition, and presence at half size. Readied
        // here, so no call of the child (each timed against a hang) ever pays for it.
        for (width, height) in [(config.width, config.height), (config.width / 2, config.height / 2)] {
            let input = DetectorInput::of(width, height);
            engine.networks.prepare(input.padded.0, input.padded.1)?;
        }
        Ok(engine)
    }

    /// YuNet and dlib from `models` with the default thresholds (score 0.8, NMS IoU 0.3).
    pub fn standard(models: &Path, backend: Backend) -> Result<FaceEngine, FaceError> {
        let (detector, embedder) = (models.join("face_detection_yunet.onnx"), models.join(Embedder::Dlib.model_file()));
        FaceEngine::load(&detector, &embedder, Embedder::Dlib, backend, 0.8, 0.3)
    }

    /// Loads the detector and the embedder on `backend`; fails naming the file that is missing or
    /// unusable, or the backend this build lacks.
    pub fn load(
        detector: &Path,
        embedder: &Path,
        kind: Embedder,
        backend: Backend,
        score_threshold: f32,
        nms_iou: f32,
    ) -> Result<FaceEngine, FaceError> {
        for path in [detector, embedder] {
            if !path.is_file() {
                return Err(FaceError::Model { path: path.to_owned(), reason: "no such file".into() });
            }
        }
        let networks: Box<dyn Networks> = match backend {
            Backend::Tract => Box::new(tract_backend::TractNetworks::load(detector, embedder, kind.size())?),
            #[cfg(feature = "opencv")]
            Backend::OpenCv => Box::new(opencv_backend::OpenCvNetworks::load(detector, embedder)?),
            #[cfg(not(feature = "opencv"))]
            Backend::OpenCv => return Err(FaceError::NoBackend("opencv")),
        };
        Ok(FaceEngine { networks, backend, kind, score_threshold, nms_iou })
    }

    /// The embedder the engine runs: its name keys the embeddings, its metric compares them.
    pub fn embedder(&self) -> Embedder {
        self.kind
    }

    /// The library the engine's networks run on.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Every face in `image` scoring at least the threshold, in `image`'s pixels, largest first.
    pub fn detect(&self, image: &RgbImage) -> Result<Vec<Detection>, FaceError> {
        let (width, height) = image.dimensions();
        let DetectorInput { scale, scaled: (w, h), padded: (padded_w, padded_h) } = DetectorInput::of(width, height);
        let scaled = if scale < 1.0 {
            image::imageops::resize(image, w as u32, h as u32, image::imageops::FilterType::Triangle)
        } else {
            image.clone()
        };
        let mut input = vec![0.0f32; 3 * padded_w * padded_h];
        for (x, y, pixel) in scaled.enumerate_pixels() {
            let at = y as usize * padded_w + x as usize;
            // BGR planes, 0..255, no normalisation.
            for (plane, channel) in [2, 1, 0].into_iter().enumerate() {
                input[plane * padded_w * padded_h + at] = f32::from(pixel[channel]);
            }
        }
        let outputs = self.networks.detect(&input, padded_w, padded_h)?;
        let named = |name: String| -> Result<&[f32], FaceError> {
            outputs
                .get(&name)
                .map(Vec::as_slice)
                .ok_or_else(|| FaceError::Inference(format!("the detector has no output {name}")))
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
        self.networks.embed(&planes, size)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detector_input_is_scaled_to_640_at_most_then_padded_to_multiples_of_32() {
        let input = |width, height| {
            let DetectorInput { scale, scaled, padded } = DetectorInput::of(width, height);
            (scale, scaled, padded)
        };
        assert_eq!(input(640, 480), (1.0, (640, 480), (640, 480)));
        assert_eq!(input(320, 240), (1.0, (320, 240), (320, 256)));
        assert_eq!(input(1280, 480), (0.5, (640, 240), (640, 256)));
        assert_eq!(input(910, 1137).2, (512, 640));
        assert_eq!(input(0, 0), (1.0, (1, 1), (32, 32)));
    }
}
