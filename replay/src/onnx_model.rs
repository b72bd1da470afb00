//! Every model of a pipeline (the detector, the relation classifier, the trajectory model,
//! the lifter) loaded through ONNX Runtime the same way: its session with the pipeline's
//! fixed intra-op thread count, checked at load against the shapes the stage's contract
//! needs, and run with every output value checked, so that a model with the wrong shapes is
//! refused before the first frame and a NaN is an error that names the model, the stage and
//! the frame.

use crate::onnx_runtime;
use crate::registry::Located;
use ort::session::Session;
use ort::value::Tensor;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{0}")]
    Runtime(#[from] onnx_runtime::RuntimeError),
    #[error("model {model} (stage {stage}): {message}")]
    Load {
        model: String,
        stage: &'static str,
        message: String,
    },
    #[error("model {model}, stage {stage}, frame {frame}: {message}")]
    Frame {
        model: String,
        stage: &'static str,
        frame: u64,
        message: String,
    },
}

/// One tensor the contract expects: its name and shape, -1 for a dynamic axis.
pub struct Expect<'a> {
    pub name: &'a str,
    pub shape: &'a [i64],
}

pub struct OnnxModel {
    session: Session,
    pub model: String,
    pub stage: &'static str,
}

impl OnnxModel {
    /// Loads `m` with a fixed intra-op thread count and checks its inputs and outputs.
    pub fn load(
        m: &Located,
        stage: &'static str,
        threads: usize,
        inputs: &[Expect<'_>],
        outputs: &[Expect<'_>],
    ) -> Result<Self, ModelError> {
        let model = Self::open(&m.model_path, m.reference.to_string(), stage, threads)?;
        for e in inputs {
            check_shape("input", e, model.input_shape(e.name)).map_err(|m| model.load_error(m))?;
        }
        for e in outputs {
            check_shape("output", e, model.output_shape(e.name))
                .map_err(|m| model.load_error(m))?;
        }
        Ok(model)
    }

    /// Loads the model file at `path` (named `model` in errors) with a fixed intra-op thread
    /// count; the caller checks its contract through [`input_shape`](Self::input_shape) and
    /// [`output_shape`](Self::output_shape).
    pub fn open(
        path: &Path,
        model: String,
        stage: &'static str,
        threads: usize,
    ) -> Result<Self, ModelError> {
        let cannot = |e: String| ModelError::Load {
            model: model.clone(),
            stage,
            message: format!("cannot load {}: {e}", path.display()),
        };
        let env = onnx_runtime::environment()?;
        let mut builder = Session::builder(env)
            .map_err(|e| cannot(e.to_string()))?
            .with_intra_threads(threads)
            .map_err(|e| cannot(e.to_string()))?;
        let session = builder
            .commit_from_file(path)
            .map_err(|e| cannot(e.to_string()))?;
        Ok(OnnxModel {
            session,
            model,
            stage,
        })
    }

    /// A load error of this model.
    pub fn load_error(&self, message: String) -> ModelError {
        ModelError::Load {
            model: self.model.clone(),
            stage: self.stage,
            message,
        }
    }

    /// The names of the model's inputs.
    pub fn input_names(&self) -> Vec<String> {
        self.session
            .inputs()
            .iter()
            .map(|i| i.name().to_string())
            .collect()
    }

    /// The shape of input `name` (-1 for a dynamic axis), None when there is no such tensor.
    pub fn input_shape(&self, name: &str) -> Option<Vec<i64>> {
        let found = self.session.inputs().iter().find(|i| i.name() == name)?;
        found.dtype().tensor_shape().map(|s| s.to_vec())
    }

    /// The shape of output `name` (-1 for a dynamic axis), None when there is no such tensor.
    pub fn output_shape(&self, name: &str) -> Option<Vec<i64>> {
        let found = self.session.outputs().iter().find(|o| o.name() == name)?;
        found.dtype().tensor_shape().map(|s| s.to_vec())
    }

    /// Runs the model on `inputs` (name, shape, values) and returns `output`'s values,
    /// refusing a wrong size or any value that is not finite.
    pub fn run(
        &mut self,
        frame: u64,
        inputs: Vec<(&str, Vec<usize>, Vec<f32>)>,
        output: &str,
        expect_len: usize,
    ) -> Result<Vec<f32>, ModelError> {
        let (shape, data) = self.run_shaped(frame, inputs, output)?;
        if data.len() != expect_len {
            return Err(self.frame_error(
                frame,
                format!(
                    "output {output} has shape {shape:?} ({} values), expected {expect_len}",
                    data.len()
                ),
            ));
        }
        Ok(data)
    }

    /// Runs the model on `inputs` (name, shape, values) and returns `output`'s shape and
    /// values, refusing any value that is not finite.
    pub fn run_shaped(
        &mut self,
        frame: u64,
        inputs: Vec<(&str, Vec<usize>, Vec<f32>)>,
        output: &str,
    ) -> Result<(Vec<i64>, Vec<f32>), ModelError> {
        let (model, stage) = (self.model.clone(), self.stage);
        let fail = |message: String| ModelError::Frame {
            model: model.clone(),
            stage,
            frame,
            message,
        };
        let mut values = Vec::with_capacity(inputs.len());
        for (name, shape, data) in inputs {
            let t = Tensor::from_array((shape, data)).map_err(|e| fail(e.to_string()))?;
            values.push((name.to_string(), t.into_dyn()));
        }
        let outputs = self.session.run(values).map_err(|e| fail(e.to_string()))?;
        let out = outputs
            .get(output)
            .ok_or_else(|| fail(format!("no output {output}")))?;
        let (shape, data) = out
            .try_extract_tensor::<f32>()
            .map_err(|e| fail(e.to_string()))?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(fail(format!(
                "output {output} value {i} is {} (NaN or infinite)",
                data[i]
            )));
        }
        Ok((shape.to_vec(), data.to_vec()))
    }

    /// [`run_shaped`](Self::run_shaped) for a float16 model: one input, given as float32 and
    /// rounded to float16 (to nearest, as Ultralytics' `half` export expects it), and the
    /// output widened back to float32 (exactly).
    pub fn run_shaped_f16(
        &mut self,
        frame: u64,
        input: (&str, Vec<usize>, Vec<f32>),
        output: &str,
    ) -> Result<(Vec<i64>, Vec<f32>), ModelError> {
        let (model, stage) = (self.model.clone(), self.stage);
        let fail = |message: String| ModelError::Frame {
            model: model.clone(),
            stage,
            frame,
            message,
        };
        let (name, shape, data) = input;
        let half: Vec<half::f16> = data.iter().map(|v| half::f16::from_f32(*v)).collect();
        let t = Tensor::from_array((shape, half)).map_err(|e| fail(e.to_string()))?;
        let outputs = self
            .session
            .run(vec![(name.to_string(), t.into_dyn())])
            .map_err(|e| fail(e.to_string()))?;
        let out = outputs
            .get(output)
            .ok_or_else(|| fail(format!("no output {output}")))?;
        let (shape, data): (Vec<i64>, Vec<f32>) = match out.try_extract_tensor::<half::f16>() {
            Ok((s, d)) => (s.to_vec(), d.iter().map(|v| v.to_f32()).collect()),
            Err(_) => {
                let (s, d) = out
                    .try_extract_tensor::<f32>()
                    .map_err(|e| fail(e.to_string()))?;
                (s.to_vec(), d.to_vec())
            }
        };
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(fail(format!(
                "output {output} value {i} is {} (NaN or infinite)",
                data[i]
            )));
        }
        Ok((shape.to_vec(), data))
    }

    fn frame_error(&self, frame: u64, message: String) -> ModelError {
        ModelError::Frame {
            model: self.model.clone(),
            stage: self.stage,
            frame,
            message,
        }
    }
}

/// A model's tensor against the contract: same rank, and every fixed axis equal (a dynamic
/// axis on either side matches anything).
fn check_shape(kind: &str, e: &Expect<'_>, got: Option<Vec<i64>>) -> Result<(), String> {
    let Some(got) = got else {
        return Err(format!(
            "the model has no {kind} tensor {:?} (the stage's contract needs {:?})",
            e.name, e.shape
        ));
    };
    let fits = got.len() == e.shape.len()
        && got
            .iter()
            .zip(e.shape)
            .all(|(g, w)| *g < 0 || *w < 0 || g == w);
    if fits {
        Ok(())
    } else {
        Err(format!(
            "{kind} {:?} has shape {got:?}, but the stage's contract is {:?} (-1: any size)",
            e.name, e.shape
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_match_on_fixed_axes_only() {
        let e = Expect {
            name: "x",
            shape: &[-1, 8, 2],
        };
        assert!(check_shape("input", &e, Some(vec![-1, 8, 2])).is_ok());
        assert!(check_shape("input", &e, Some(vec![5, 8, 2])).is_ok());
        let wrong = check_shape("input", &e, Some(vec![-1, 12, 2])).unwrap_err();
        assert!(
            wrong.contains("[-1, 12, 2]") && wrong.contains("[-1, 8, 2]"),
            "{wrong}"
        );
        assert!(check_shape("input", &e, Some(vec![-1, 8])).is_err());
        assert!(check_shape("input", &e, None)
            .unwrap_err()
            .contains("no input tensor"));
    }
}
