//! A model of a later stage (predict, pose) loaded through ONNX Runtime: its session, checked
//! at load against the shapes the stage's contract needs, and run with every output value
//! checked, so that a model with the wrong shapes is refused before the first frame and a
//! NaN is an error that names the model, the stage and the frame.

use crate::onnx_runtime;
use crate::registry::Located;
use ort::session::Session;
use ort::value::Tensor;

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
        let model = m.reference.to_string();
        let err = |message: String| ModelError::Load {
            model: model.clone(),
            stage,
            message,
        };
        let env = onnx_runtime::environment()?;
        let cannot = |e: String| err(format!("cannot load {}: {e}", m.model_path.display()));
        let mut builder = Session::builder(env)
            .map_err(|e| cannot(e.to_string()))?
            .with_intra_threads(threads)
            .map_err(|e| cannot(e.to_string()))?;
        let session = builder
            .commit_from_file(&m.model_path)
            .map_err(|e| cannot(e.to_string()))?;
        let dims = |t: &ort::value::ValueType| t.tensor_shape().map(|s| s.to_vec());
        for e in inputs {
            let found = session.inputs().iter().find(|i| i.name() == e.name);
            let shape = found.and_then(|i| dims(i.dtype()));
            check_shape("input", e, shape).map_err(&err)?;
        }
        for e in outputs {
            let found = session.outputs().iter().find(|o| o.name() == e.name);
            let shape = found.and_then(|o| dims(o.dtype()));
            check_shape("output", e, shape).map_err(&err)?;
        }
        Ok(OnnxModel {
            session,
            model,
            stage,
        })
    }

    /// Runs the model on `inputs` (name, shape, values) and returns `output`'s shape and
    /// values, refusing a wrong size or any value that is not finite.
    pub fn run(
        &mut self,
        frame: u64,
        inputs: Vec<(&str, Vec<usize>, Vec<f32>)>,
        output: &str,
        expect_len: usize,
    ) -> Result<Vec<f32>, ModelError> {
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
        if data.len() != expect_len {
            return Err(fail(format!(
                "output {output} has shape {shape:?} ({} values), expected {expect_len}",
                data.len()
            )));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(fail(format!(
                "output {output} value {i} is {} (NaN or infinite)",
                data[i]
            )));
        }
        Ok(data.to_vec())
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
