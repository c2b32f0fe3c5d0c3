//! The networks on `tract-onnx`: pure Rust, cross-compiles with only a linker (the robot's backend).
//! The detector is planned once per input size (the file stores 640×640 shapes).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use tract_onnx::prelude::*;

use super::{FaceError, Networks, Outputs, inference};

type Plan = Arc<TypedRunnableModel>;

pub(super) struct TractNetworks {
    detector: PathBuf,
    detectors: Mutex<HashMap<(usize, usize), Plan>>,
    embedder: Plan,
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

impl TractNetworks {
    pub(super) fn load(detector: &Path, embedder: &Path, size: usize) -> Result<TractNetworks, FaceError> {
        let networks = TractNetworks {
            detector: detector.to_owned(),
            detectors: Mutex::new(HashMap::new()),
            embedder: plan(embedder, [1, 3, size, size])?,
        };
        networks.detector_for(640, 480)?;
        Ok(networks)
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
}

fn floats(value: &TValue) -> Result<Vec<f32>, FaceError> {
    let plain = value.try_as_plain_ram().map_err(inference)?;
    Ok(plain.as_slice::<f32>().map_err(inference)?.to_vec())
}

impl Networks for TractNetworks {
    fn prepare(&self, width: usize, height: usize) -> Result<(), FaceError> {
        self.detector_for(width, height).map(drop)
    }

    fn detect(&self, input: &[f32], width: usize, height: usize) -> Result<Outputs, FaceError> {
        let plan = self.detector_for(width, height)?;
        let tensor = Tensor::from_shape(&[1, 3, height, width], input).map_err(inference)?;
        let outputs = plan.run(tvec!(tensor.into())).map_err(inference)?;
        let model = plan.model();
        let outlets = model.output_outlets().map_err(inference)?;
        outlets
            .iter()
            .zip(outputs.iter())
            .map(|(&outlet, value)| {
                let name = model.outlet_label(outlet).unwrap_or(&model.node(outlet.node).name).to_owned();
                Ok((name, floats(value)?))
            })
            .collect()
    }

    fn embed(&self, input: &[f32], size: usize) -> Result<Vec<f32>, FaceError> {
        let tensor = Tensor::from_shape(&[1, 3, size, size], input).map_err(inference)?;
        let outputs = self.embedder.run(tvec!(tensor.into())).map_err(inference)?;
        floats(&outputs[0])
    }
}
