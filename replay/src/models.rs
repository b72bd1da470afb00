//! A pipeline's models, found in the registry and loaded once for a run: the detector (one
//! session per frame thread, so frames detect in parallel with none waiting on another) and
//! the models of the later stages, each checked against its contract at load. Loading reads
//! model files; everything after it (the `Engine`) does no I/O.

use crate::classes::{ClassCheck, ClassMap};
use crate::detect::{DetectError, Detection, Detector, DetectorSpec, Layout, Preprocess};
use crate::keypoints::{KeypointModel, KeypointSpec, Person};
use crate::onnx_model::ModelError;
use crate::pipeline::LoadedPipeline;
use crate::pose::Lifter;
use crate::predict::PredictParams;
use crate::registry::{Located, ModelRef, Registry, RegistryError};
use crate::relate::{RelateError, Relater};
use crate::stages::StageModels;
use crate::trajectory_model::TrajectoryModel;
use crate::warm::Pools;
use std::sync::Mutex;

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{0}")]
    Registry(#[from] RegistryError),
    #[error("{0}")]
    Detect(#[from] DetectError),
    #[error("{0}")]
    Relate(#[from] RelateError),
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error("pipeline {path}: {message}")]
    Pipeline { path: String, message: String },
}

/// The registry entries of a pipeline's models: the detector's, then each later stage's.
pub struct LocatedModels {
    pub detector: Located,
    pub relation: Option<Located>,
    pub trajectory: Option<Located>,
    pub pose: Option<Located>,
    pub keypoints: Option<Located>,
}

impl LocatedModels {
    /// Finds every model the pipeline names.
    pub fn locate(p: &LoadedPipeline, registry: &Registry) -> Result<Self, LoadError> {
        let located = |r: &Option<ModelRef>| r.as_ref().map(|r| registry.locate(r)).transpose();
        Ok(LocatedModels {
            detector: registry.locate(&p.detector)?,
            relation: located(&p.relation)?,
            trajectory: located(&p.trajectory)?,
            pose: located(&p.pose)?,
            keypoints: located(&p.keypoints)?,
        })
    }

    /// All of them, the detector first (the order of the run's provenance and run id).
    pub fn all(&self) -> Vec<&Located> {
        std::iter::once(&self.detector)
            .chain(self.relation.as_ref())
            .chain(self.trajectory.as_ref())
            .chain(self.pose.as_ref())
            .chain(self.keypoints.as_ref())
            .collect()
    }
}

/// A pipeline's loaded models.
#[derive(Default)]
pub struct Models {
    /// The detector's class names, by class id (from its card).
    pub classes: Vec<String>,
    /// None when nothing is detected (true tracks, `replay --tracks-from`).
    pub detector: Option<DetectorPool>,
    /// The models of the stages after detection.
    pub stages: StageModels,
    /// The detector's classes against each session's site, and `[detect.classes]`.
    pub class_check: Option<ClassCheck>,
    /// The keypoint stage's model, one session per frame thread (runs in the stateless
    /// part, like the detector).
    pub keypoints: Option<KeypointPool>,
}

impl Models {
    /// Loads the located models; the detector only when `detect` (with true tracks nothing
    /// is detected, so no detector session is made).
    pub fn load(p: &LoadedPipeline, m: &LocatedModels, detect: bool) -> Result<Self, LoadError> {
        Self::load_with(p, m, detect, Pools::default())
    }

    /// [`load`](Self::load), taking the detector's and keypoint model's sessions from
    /// `kept` where it has them (`crate::warm`: loaded by an earlier run of the same
    /// pipeline and models).
    pub fn load_with(
        p: &LoadedPipeline,
        m: &LocatedModels,
        detect: bool,
        kept: Pools,
    ) -> Result<Self, LoadError> {
        let spec = detector_spec(&m.detector, p)?;
        let check = class_check(&m.detector, p)?;
        let detector = match (detect, kept.detector) {
            (true, Some(d)) => Some(d),
            (true, None) => Some(DetectorPool::load(&m.detector, &spec, check.map.clone())?),
            (false, _) => None,
        };
        let classes = match &check.map {
            Some(map) => map.site.clone(),
            None => spec.classes,
        };
        let keypoints = match (kept.keypoints, &m.keypoints) {
            (Some(k), Some(_)) => Some(k),
            (_, located) => located
                .as_ref()
                .map(|k| KeypointPool::load(k, p))
                .transpose()?,
        };
        let mut stages = stage_models(p, m)?;
        check_orders(p, m, stages.lifter.as_ref(), keypoints.as_ref())?;
        stages.keypoints = keypoints
            .as_ref()
            .zip(m.keypoints.as_ref())
            .map(|(k, l)| (l.reference.to_string(), k.order.clone()));
        Ok(Models {
            classes,
            detector,
            keypoints,
            stages,
            // With true tracks nothing is detected, so there is nothing to check.
            class_check: detect.then_some(check),
        })
    }
}

/// The models of the stages after detection, each checked against its contract at load.
fn stage_models(p: &LoadedPipeline, m: &LocatedModels) -> Result<StageModels, LoadError> {
    let threads = p.pipeline.detect.threads;
    let pr = &p.pipeline.predict;
    let trajectory = m
        .trajectory
        .as_ref()
        .map(|m| TrajectoryModel::load(m, threads, pr.samples, pr.seed))
        .transpose()?;
    if let Some(t) = &trajectory {
        // The futures are resampled onto the pipeline's grid, which must lie within them.
        let grid = PredictParams {
            observe_s: pr.observe_s,
            horizon_s: pr.horizon_s,
            step_s: pr.step_s,
        };
        let last = pr.step_s * grid.predicted() as f64;
        if last > t.horizon_s() + 1e-9 {
            return Err(LoadError::Pipeline {
                path: p.path.display().to_string(),
                message: format!(
                    "[predict] horizon_s {} reaches past what {} predicts ({:.2} s); lower it",
                    pr.horizon_s,
                    pr.model,
                    t.horizon_s()
                ),
            });
        }
    }
    Ok(StageModels {
        relater: m
            .relation
            .as_ref()
            .map(|m| Relater::load(m, threads))
            .transpose()?,
        trajectory,
        lifter: m
            .pose
            .as_ref()
            .map(|m| Lifter::load(m, threads))
            .transpose()?,
        keypoints: None,
    })
}

/// The lifter's keypoint order against where its keypoints come from: the keypoint
/// model's order, or Human3.6M-17 from an annotation layer. Refused at load, naming both.
fn check_orders(
    p: &LoadedPipeline,
    m: &LocatedModels,
    lifter: Option<&Lifter>,
    keypoints: Option<&KeypointPool>,
) -> Result<(), LoadError> {
    let Some(l) = lifter else { return Ok(()) };
    let lifter_ref = m
        .pose
        .as_ref()
        .map(|x| x.reference.to_string())
        .unwrap_or_default();
    let (source, order) = match (p.pipeline.pose.keypoints.as_str(), keypoints, &m.keypoints) {
        ("model", Some(k), Some(located)) => (
            format!("keypoint model {}", located.reference),
            k.order.clone(),
        ),
        _ => (
            "an annotation layer (--keypoints-from)".to_string(),
            "h36m17".to_string(),
        ),
    };
    if l.order == order {
        return Ok(());
    }
    Err(LoadError::Pipeline {
        path: p.path.display().to_string(),
        message: format!(
            "[pose] lifter {lifter_ref} expects {} keypoints, but its keypoints come from {source}, which gives {order}; use a lifter that takes {order}",
            l.order
        ),
    })
}

/// One keypoint model session per frame thread, as [`DetectorPool`].
pub struct KeypointPool {
    models: Vec<Mutex<KeypointModel>>,
    pub order: String,
}

impl KeypointPool {
    pub fn load(m: &Located, p: &LoadedPipeline) -> Result<Self, LoadError> {
        let c = &p.pipeline.keypoints;
        let spec = KeypointSpec::of(m, c.score_threshold, c.iou_threshold).map_err(|message| {
            LoadError::Model(ModelError::Load {
                model: m.reference.to_string(),
                stage: "keypoints",
                message,
            })
        })?;
        let n = rayon::current_num_threads().max(1);
        let threads = p.pipeline.detect.threads;
        let models = (0..n)
            .map(|_| KeypointModel::load(m, spec.clone(), threads).map(Mutex::new))
            .collect::<Result<_, _>>()?;
        Ok(KeypointPool {
            models,
            order: spec.order,
        })
    }

    /// The people of a frame, on the calling thread's own session.
    pub fn run(&self, mat: &opencv::core::Mat, frame: u64) -> Result<Vec<Person>, ModelError> {
        let i = rayon::current_thread_index().unwrap_or(0) % self.models.len();
        let mut k = self.models[i]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        k.run(mat, frame)
    }
}

/// The detector's contract from its card, with the pipeline's thresholds and threads.
pub fn detector_spec(m: &Located, p: &LoadedPipeline) -> Result<DetectorSpec, LoadError> {
    let bad = |message: String| RegistryError::Card {
        path: m.card_path.display().to_string(),
        message,
    };
    let shape = &m.card.input.shape;
    if shape.len() != 4 || shape[2] <= 0 || shape[3] <= 0 {
        return Err(bad(format!("[input] shape {shape:?} is not [1, 3, H, W]")).into());
    }
    let layout = match m.card.output.layout.as_str() {
        "yolov8" => Layout::YoloV8,
        "yolov5" => Layout::YoloV5,
        "end2end" => Layout::End2End,
        other => {
            return Err(bad(format!(
                "[output] layout {other:?} is not yolov8, yolov5 or end2end"
            ))
            .into())
        }
    };
    let preprocess = match m.card.input.preprocess.as_str() {
        "" | "letterbox" => Preprocess::Letterbox,
        "ultralytics" => Preprocess::Ultralytics,
        other => {
            return Err(bad(format!(
                "[input] preprocess {other:?} is not \"ultralytics\" or \"letterbox\""
            ))
            .into())
        }
    };
    let fp16 = match m.card.input.dtype.as_str() {
        "" | "float32" => false,
        "float16" => true,
        other => {
            return Err(bad(format!("[input] dtype {other:?} is not float32 or float16")).into())
        }
    };
    let d = &p.pipeline.detect;
    let ultralytics = preprocess == Preprocess::Ultralytics;
    Ok(DetectorSpec {
        input_name: m.card.input.name.clone(),
        output_name: m.card.output.name.clone(),
        input_width: shape[3] as usize,
        input_height: shape[2] as usize,
        classes: m.card.classes.clone(),
        layout,
        score_threshold: d.score_threshold,
        iou_threshold: d.iou_for(ultralytics),
        intra_op_threads: d.threads,
        preprocess,
        // Ultralytics' `max_det`; sitecap's own post-processing keeps every detection.
        max_det: if ultralytics { 300 } else { 0 },
        fp16,
        batch: d.batch,
    })
}

/// The detector's classes and the pipeline's `[detect.classes]`.
fn class_check(m: &Located, p: &LoadedPipeline) -> Result<ClassCheck, LoadError> {
    let detector = m.reference.to_string();
    let pairs = &p.pipeline.detect.classes;
    let map = match pairs.is_empty() {
        true => None,
        false => Some(
            ClassMap::new(&detector, &m.card.classes, pairs).map_err(|message| {
                LoadError::Pipeline {
                    path: p.path.display().to_string(),
                    message,
                }
            })?,
        ),
    };
    Ok(ClassCheck {
        detector,
        model: m.card.classes.clone(),
        map,
        imported: m.card.source.is_some(),
    })
}

/// One detector session per frame thread; a thread always takes its own, so no two threads
/// share a session and none waits on another.
pub struct DetectorPool {
    detectors: Vec<Mutex<Detector>>,
    map: Option<ClassMap>,
    batch: usize,
}

/// A frame's detections, and the model class ids `[detect.classes]` dropped.
pub type Detected = (Vec<Detection>, Vec<usize>);

impl DetectorPool {
    /// As many sessions as the current thread pool has threads.
    pub fn load(
        m: &Located,
        spec: &DetectorSpec,
        map: Option<ClassMap>,
    ) -> Result<Self, DetectError> {
        let n = rayon::current_num_threads().max(1);
        let detectors = (0..n)
            .map(|_| Detector::load(&m.model_path, spec.clone()).map(Mutex::new))
            .collect::<Result<_, _>>()?;
        Ok(DetectorPool {
            detectors,
            map,
            batch: spec.batch.max(1),
        })
    }

    /// Frames per model run.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Detects on the calling thread's own session.
    pub fn detect(
        &self,
        mat: &opencv::core::Mat,
        frame: u64,
    ) -> Result<Vec<Detection>, DetectError> {
        let mut all = self.detect_many(&[mat], frame)?;
        Ok(all.pop().map(|(d, _)| d).unwrap_or_default())
    }

    /// Detects a batch of frames in one model run on the calling thread's own session, each
    /// frame's detections mapped onto the site's classes.
    pub fn detect_many(
        &self,
        mats: &[&opencv::core::Mat],
        frame: u64,
    ) -> Result<Vec<Detected>, DetectError> {
        let i = rayon::current_thread_index().unwrap_or(0) % self.detectors.len();
        // A poisoned lock only means another frame's detection panicked; the session itself
        // holds no state between frames.
        let mut d = self.detectors[i]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let all = d.detect_many(mats, frame)?;
        Ok(all
            .into_iter()
            .map(|dets| match &self.map {
                Some(map) => map.apply(dets),
                None => (dets, Vec::new()),
            })
            .collect())
    }
}
