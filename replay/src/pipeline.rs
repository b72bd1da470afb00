//! The pipeline configuration (TOML): which stages run, with which model versions and
//! parameters. Unknown keys are refused. `examples/pipeline-v1.toml` documents every key.

use crate::registry::ModelRef;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
#[error("pipeline {path}: {message}")]
pub struct PipelineError {
    pub path: PathBuf,
    pub message: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pipeline {
    pub pipeline: Meta,
    pub detect: DetectConfig,
    #[serde(default)]
    pub track: TrackConfig,
    #[serde(default)]
    pub rectify: RectifyConfig,
    #[serde(default)]
    pub localize: LocalizeConfig,
    #[serde(default)]
    pub predict: PredictConfig,
    #[serde(default)]
    pub relate: RelateConfig,
    #[serde(default)]
    pub keypoints: KeypointsConfig,
    #[serde(default)]
    pub pose: PoseConfig,
    #[serde(default)]
    pub verdict: VerdictConfig,
}

/// The keypoint stage (off unless the pipeline has `[keypoints]` with a model): a 2D pose
/// model run on every frame, its people matched to the tracked workers.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointsConfig {
    /// `name@version` of a keypoint model (`task = "keypoints"`) in the registry.
    #[serde(default)]
    pub model: String,
    /// A person's least score.
    #[serde(default = "default_kp_score")]
    pub score_threshold: f64,
    /// NMS overlap between people.
    #[serde(default = "default_kp_iou")]
    pub iou_threshold: f64,
    /// Least box overlap of a person with a worker's track to be its keypoints.
    #[serde(default = "default_kp_match")]
    pub match_iou: f64,
    /// A keypoint is visible when its score reaches this.
    #[serde(default = "default_kp_visible")]
    pub visible_threshold: f64,
    /// A worker's keypoints are usable with at least this many visible (both hips always).
    #[serde(default = "default_kp_min_visible")]
    pub min_visible: usize,
}

fn default_kp_score() -> f64 {
    0.25
}
fn default_kp_iou() -> f64 {
    0.45
}
fn default_kp_match() -> f64 {
    0.3
}
fn default_kp_visible() -> f64 {
    0.5
}
fn default_kp_min_visible() -> usize {
    10
}

impl Default for KeypointsConfig {
    fn default() -> Self {
        KeypointsConfig {
            model: String::new(),
            score_threshold: default_kp_score(),
            iou_threshold: default_kp_iou(),
            match_iou: default_kp_match(),
            visible_threshold: default_kp_visible(),
            min_visible: default_kp_min_visible(),
        }
    }
}

/// The pose stage (off unless the pipeline has `[pose]` with `enabled = true`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    #[serde(default)]
    pub enabled: bool,
    /// `name@version` of a 2D→3D lifter in the registry.
    #[serde(default)]
    pub model: String,
    /// Where the 2D keypoints come from: "annotations" (`replay --keypoints-from GT.mcap`)
    /// or "model" (the keypoint stage's, `[keypoints] model`).
    #[serde(default = "default_keypoints")]
    pub keypoints: String,
}

fn default_keypoints() -> String {
    "annotations".into()
}

/// The verdict stage's thresholds (DESIGN.md's roadmap).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerdictConfig {
    /// A pair is co-working when p(co-working) is at least this.
    #[serde(default = "default_coworking")]
    pub coworking_threshold: f64,
    /// A predicted entry into the zone counts when it is at most this many seconds ahead
    /// (the whole horizon when unset).
    #[serde(default)]
    pub entry_within_s: Option<f64>,
}

fn default_coworking() -> f64 {
    schemas::hazard::COWORKING_THRESHOLD
}

impl Default for VerdictConfig {
    fn default() -> Self {
        VerdictConfig {
            coworking_threshold: default_coworking(),
            entry_within_s: None,
        }
    }
}

/// The relate stage (off unless the pipeline has `[relate]` with `enabled = true`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelateConfig {
    #[serde(default)]
    pub enabled: bool,
    /// `name@version` of a relation classifier in the registry.
    #[serde(default)]
    pub model: String,
}

/// The predict stage (off unless the pipeline has a `[predict]` table with `enabled = true`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictConfig {
    #[serde(default)]
    pub enabled: bool,
    /// "constant-velocity" (built in) or "onnx" (a trajectory model, `model`).
    #[serde(default = "default_predictor")]
    pub method: String,
    /// `name@version` of a trajectory model in the registry (method "onnx").
    #[serde(default)]
    pub model: String,
    /// Futures sampled per agent by the model (its noise input); 1 is the model's central
    /// prediction, with zero noise.
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// Seed of the model's noise (recorded; the same seed gives the same run).
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_observe")]
    pub observe_s: f64,
    #[serde(default = "default_horizon")]
    pub horizon_s: f64,
    #[serde(default = "default_step")]
    pub step_s: f64,
}

fn default_predictor() -> String {
    "constant-velocity".into()
}
fn default_samples() -> usize {
    20
}
fn default_observe() -> f64 {
    3.96
}
fn default_horizon() -> f64 {
    5.28
}
fn default_step() -> f64 {
    0.66
}

impl Default for PredictConfig {
    fn default() -> Self {
        PredictConfig {
            enabled: false,
            method: default_predictor(),
            model: String::new(),
            samples: default_samples(),
            seed: 0,
            observe_s: default_observe(),
            horizon_s: default_horizon(),
            step_s: default_step(),
        }
    }
}

impl PredictConfig {
    fn check(&self) -> Result<(), String> {
        match self.method.as_str() {
            "constant-velocity" => {}
            "onnx" if self.model.is_empty() => {
                return Err("[predict] method \"onnx\" needs model = \"name@version\"".into())
            }
            "onnx" if !(1..=100).contains(&self.samples) => {
                return Err(format!("[predict] samples must be 1-100 (got {})", self.samples))
            }
            "onnx" => {}
            other => {
                return Err(format!(
                    "[predict] method {other:?} is not available (\"constant-velocity\", built in, or \"onnx\" with a model)"
                ))
            }
        }
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.step_s)
            || !ok(self.observe_s)
            || !ok(self.horizon_s)
            || self.observe_s < 2.0 * self.step_s
            || self.horizon_s < self.step_s
        {
            return Err(format!(
                "[predict] needs step_s > 0, observe_s >= 2 steps and horizon_s >= 1 step (got step_s {}, observe_s {}, horizon_s {})",
                self.step_s, self.observe_s, self.horizon_s
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    pub name: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectConfig {
    /// `name@version` in the model registry.
    pub model: String,
    #[serde(default = "default_score")]
    pub score_threshold: f64,
    /// NMS overlap; unset: 0.5, or Ultralytics' 0.7 for a card with `preprocess =
    /// "ultralytics"`.
    #[serde(default)]
    pub iou_threshold: Option<f64>,
    /// ONNX Runtime intra-op threads (recorded in the run's provenance).
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Frames per detector run; above 1 the model needs a dynamic batch axis.
    #[serde(default = "default_batch")]
    pub batch: usize,
    /// Model class -> site class (`person = "worker"`); when given, the model's other
    /// classes are dropped (and counted in the run's provenance).
    #[serde(default)]
    pub classes: std::collections::BTreeMap<String, String>,
}

impl DetectConfig {
    /// The NMS overlap: the pipeline's, else the default of the model's post-processing.
    pub fn iou_for(&self, ultralytics: bool) -> f64 {
        self.iou_threshold
            .unwrap_or(if ultralytics { 0.7 } else { default_nms() })
    }
}

fn default_score() -> f64 {
    0.25
}
fn default_nms() -> f64 {
    0.5
}
fn default_threads() -> usize {
    1
}
fn default_batch() -> usize {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackConfig {
    #[serde(default = "yes")]
    pub enabled: bool,
    #[serde(default = "default_track_iou")]
    pub iou_threshold: f64,
    #[serde(default = "default_misses")]
    pub max_misses: u32,
}

fn yes() -> bool {
    true
}
fn default_track_iou() -> f64 {
    0.3
}
fn default_misses() -> u32 {
    10
}

impl Default for TrackConfig {
    fn default() -> Self {
        TrackConfig {
            enabled: true,
            iou_threshold: default_track_iou(),
            max_misses: default_misses(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectifyConfig {
    #[serde(default = "yes")]
    pub enabled: bool,
    /// Detector class of the reference object.
    #[serde(default = "default_reference")]
    pub reference_class: String,
    /// Seed of RANSAC's sampling (recorded; the same seed gives the same run).
    #[serde(default)]
    pub seed: u64,
    /// Where each frame's homography comes from: the reference object in view (seed §2.6),
    /// or the camera's calibrated homography from the session's site file (fixed cameras).
    #[serde(default)]
    pub source: HomographySource,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HomographySource {
    #[default]
    Reference,
    Calibrated,
    /// The camera's calibrated homography when the site file gives one, else the reference.
    Auto,
}

fn default_reference() -> String {
    "footing".into()
}

impl Default for RectifyConfig {
    fn default() -> Self {
        RectifyConfig {
            enabled: true,
            reference_class: default_reference(),
            seed: 0,
            source: HomographySource::Reference,
        }
    }
}

/// Which ground point of a box stands for its object (`[localize]`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalizeConfig {
    #[serde(default)]
    pub ground_point: GroundPoint,
    /// Length, width and height (metres) of each class placed at its footprint's centre.
    #[serde(default)]
    pub size_m: std::collections::BTreeMap<String, [f64; 3]>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GroundPoint {
    /// The box's bottom centre (every pipeline before reference-v3).
    #[default]
    BottomCentre,
    /// The ground centre of a box of the class's `size_m` fitted to the detection
    /// (`replay::footprint`); the bottom centre for classes without a size.
    FootprintCentre,
}

/// A parsed pipeline with its verbatim text and hash (both go into every run's provenance).
#[derive(Debug, Clone)]
pub struct LoadedPipeline {
    pub path: PathBuf,
    pub text: String,
    pub sha256: String,
    pub pipeline: Pipeline,
    pub detector: ModelRef,
    /// The relation classifier, when the relate stage is on.
    pub relation: Option<ModelRef>,
    /// The trajectory model, when the predict stage runs one.
    pub trajectory: Option<ModelRef>,
    /// The 2D→3D lifter, when the pose stage is on.
    pub pose: Option<ModelRef>,
    /// The 2D keypoint model, when the keypoint stage is on.
    pub keypoints: Option<ModelRef>,
}

impl LoadedPipeline {
    /// Reads and checks the pipeline file at `path`.
    pub fn load(path: &Path) -> Result<Self, PipelineError> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError {
            path: path.to_path_buf(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, path)
    }

    /// Checks a pipeline's text; `path` names it in errors and in [`LoadedPipeline::path`].
    /// The same text gives the same pipeline (and hash) as [`load`](Self::load) of a file
    /// holding it.
    ///
    /// ```
    /// use replay::pipeline::LoadedPipeline;
    /// let text = "[pipeline]\nname = \"v1\"\n[detect]\nmodel = \"yolov8n-sim@1.0.0\"\n";
    /// let p = LoadedPipeline::parse(text, "v1.toml").unwrap();
    /// assert_eq!((p.detector.name.as_str(), p.pipeline.detect.threads), ("yolov8n-sim", 1));
    /// assert_eq!(p.sha256.len(), 64);
    /// let e = LoadedPipeline::parse("[detect]\nmodel = \"x@1\"\nspeed = 2\n", "bad.toml").unwrap_err();
    /// assert!(e.to_string().starts_with("pipeline bad.toml: "), "{e}");
    /// ```
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, PipelineError> {
        let path = path.as_ref();
        let err = |message: String| PipelineError {
            path: path.to_path_buf(),
            message,
        };
        let text = text.to_string();
        let pipeline: Pipeline =
            toml::from_str(&text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        let detector: ModelRef = pipeline
            .detect
            .model
            .parse()
            .map_err(|e: crate::registry::RegistryError| err(format!("[detect] model: {e}")))?;
        let d = &pipeline.detect;
        if !(0.0..=1.0).contains(&d.score_threshold)
            || !(0.0..=1.0).contains(&d.iou_for(false))
            || d.threads == 0
            || d.threads > 64
            || !(1..=256).contains(&d.batch)
        {
            return Err(err(
                "[detect] score_threshold and iou_threshold must be in [0, 1], threads in 1..=64, batch in 1..=256"
                    .into(),
            ));
        }
        if let Some((from, _)) = d.classes.iter().find(|(_, to)| to.is_empty()) {
            return Err(err(format!(
                "[detect.classes] maps {from:?} onto an empty name; name a site class or leave the class out to drop it"
            )));
        }
        if let Some((class, size)) = pipeline
            .localize
            .size_m
            .iter()
            .find(|(_, s)| !s.iter().all(|x| x.is_finite() && *x > 0.0))
        {
            return Err(err(format!(
                "[localize.size_m] {class:?} = {size:?}: length, width and height must be positive metres"
            )));
        }
        pipeline.predict.check().map_err(err)?;
        let relation = match &pipeline.relate {
            r if !r.enabled => None,
            r if r.model.is_empty() => {
                return Err(err("[relate] enabled needs model = \"name@version\"".into()))
            }
            r => Some(
                r.model
                    .parse()
                    .map_err(|e: crate::registry::RegistryError| {
                        err(format!("[relate] model: {e}"))
                    })?,
            ),
        };
        let model_of = |on: bool,
                        stage: &str,
                        model: &str|
         -> Result<Option<ModelRef>, PipelineError> {
            if !on {
                return Ok(None);
            }
            model
                .parse()
                .map(Some)
                .map_err(|e: crate::registry::RegistryError| err(format!("[{stage}] model: {e}")))
        };
        let pr = &pipeline.predict;
        let trajectory = model_of(pr.enabled && pr.method == "onnx", "predict", &pr.model)?;
        let po = &pipeline.pose;
        if po.enabled && po.model.is_empty() {
            return Err(err("[pose] enabled needs model = \"name@version\"".into()));
        }
        let kp = &pipeline.keypoints;
        let keypoints = model_of(!kp.model.is_empty(), "keypoints", &kp.model)?;
        match po.keypoints.as_str() {
            _ if !po.enabled => {}
            "annotations" => {}
            "model" if keypoints.is_some() => {}
            "model" => {
                return Err(err(
                    "[pose] keypoints = \"model\" needs a keypoint model: [keypoints] model = \"name@version\"".into(),
                ))
            }
            other => {
                return Err(err(format!(
                    "[pose] keypoints {other:?} is not available (\"annotations\": 2D keypoints of an annotation layer, `replay --keypoints-from GT.mcap`; \"model\": the keypoint stage's)"
                )))
            }
        }
        if !(0.0..=1.0).contains(&kp.score_threshold)
            || !(0.0..=1.0).contains(&kp.iou_threshold)
            || !(0.0..=1.0).contains(&kp.match_iou)
            || !(0.0..=1.0).contains(&kp.visible_threshold)
        {
            return Err(err(
                "[keypoints] score_threshold, iou_threshold, match_iou and visible_threshold must be in [0, 1]".into(),
            ));
        }
        let pose = model_of(po.enabled, "pose", &po.model)?;
        let v = &pipeline.verdict;
        if !(0.0..=1.0).contains(&v.coworking_threshold)
            || v.entry_within_s
                .is_some_and(|s| !(s.is_finite() && s >= 0.0))
        {
            return Err(err(
                "[verdict] coworking_threshold must be in [0, 1] and entry_within_s >= 0".into(),
            ));
        }
        let sha256 = hex::encode(Sha256::digest(text.as_bytes()));
        Ok(LoadedPipeline {
            path: path.to_path_buf(),
            text,
            sha256,
            pipeline,
            detector,
            relation,
            trajectory,
            pose,
            keypoints,
        })
    }
}
