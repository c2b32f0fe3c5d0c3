//! The networks on OpenCV's dnn (`read_net_from_onnx`; Debian's OpenCV 4.6 `FaceDetectorYN`
//! cannot read the 2023mar model, so the decoding stays ours). Behind the `opencv` feature.

use std::path::Path;
use std::sync::Mutex;

use opencv::core::{Mat, Vector};
use opencv::dnn::Net;
use opencv::prelude::*;

use super::{FaceError, Networks, Outputs, inference};

pub(super) struct OpenCvNetworks {
    detector: Mutex<Net>,
    embedder: Mutex<Net>,
}

fn read(path: &Path) -> Result<Net, FaceError> {
    let name = path.to_str().ok_or_else(|| FaceError::Model { path: path.to_owned(), reason: "not UTF-8".into() })?;
    opencv::dnn::read_net_from_onnx(name)
        .map_err(|error| FaceError::Model { path: path.to_owned(), reason: error.to_string() })
}

fn blob(input: &[f32], shape: [usize; 4]) -> Result<Mat, FaceError> {
    let sizes: Vec<i32> = shape.iter().map(|&side| i32::try_from(side).unwrap_or(i32::MAX)).collect();
    let view = Mat::new_nd_with_data(&sizes, input).map_err(inference)?;
    view.try_clone().map_err(inference)
}

fn floats(mat: &Mat) -> Result<Vec<f32>, FaceError> {
    Ok(mat.data_typed::<f32>().map_err(inference)?.to_vec())
}

impl OpenCvNetworks {
    pub(super) fn load(detector: &Path, embedder: &Path) -> Result<OpenCvNetworks, FaceError> {
        Ok(OpenCvNetworks { detector: Mutex::new(read(detector)?), embedder: Mutex::new(read(embedder)?) })
    }
}

impl Networks for OpenCvNetworks {
    fn detect(&self, input: &[f32], width: usize, height: usize) -> Result<Outputs, FaceError> {
        let mut net = self.detector.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        net.set_input(&blob(input, [1, 3, height, width])?, "", 1.0, opencv::core::Scalar::default())
            .map_err(inference)?;
        let names = net.get_unconnected_out_layers_names().map_err(inference)?;
        let mut outputs: Vector<Mat> = Vector::new();
        net.forward(&mut outputs, &names).map_err(inference)?;
        names.iter().zip(outputs.iter()).map(|(name, mat)| Ok((name, floats(&mat)?))).collect()
    }

    fn embed(&self, input: &[f32], size: usize) -> Result<Vec<f32>, FaceError> {
        let mut net = self.embedder.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        net.set_input(&blob(input, [1, 3, size, size])?, "", 1.0, opencv::core::Scalar::default())
            .map_err(inference)?;
        let output = net.forward_single("").map_err(inference)?;
        floats(&output)
    }
}
