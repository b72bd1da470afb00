//! The replay engine: one session through one pipeline into one run file. Frames are read
//! in file order (one stream, never the whole session in memory) in small batches; a batch is
//! decoded and detected in parallel (each worker thread has its own detector session with the
//! pipeline's fixed intra-op thread count, so a frame's detections do not depend on which
//! thread ran it), then tracking, rectification, localization and proximity run frame by
//! frame in file order, because they carry state from one frame to the next. Every stage's
//! output is written for every frame — with a status and reason where a stage could not do
//! its work — so the run can be reviewed and scored frame by frame. The run id hashes the
//! session id, the pipeline text, every model's sha256 and the sitecap version.

use crate::annotations::Feed;
use crate::detect::{Detection, Detector, DetectorSpec, Layout};
use crate::onnx_runtime;
use crate::pipeline::LoadedPipeline;
use crate::pose::Lifter;
use crate::registry::{Located, Registry};
use crate::relate::Relater;
use crate::stages::{self, Camera, Models, Site, Truth};
use crate::trajectory_model::TrajectoryModel;
use prost::Message;
use rayon::prelude::*;
use schemas::foxglove_types::CompressedImage;
use schemas::layer::{layer_record, Layer, LAYER_RECORD};
use schemas::proto;
use schemas::reader::{self, Flow};
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Frames decoded and detected together; bounds memory (a 1280x720 frame is 2.7 MB decoded).
const BATCH: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}")]
    Registry(#[from] crate::registry::RegistryError),
    #[error("{0}")]
    Detect(#[from] crate::detect::DetectError),
    #[error("{0}")]
    Write(#[from] schemas::writer::WriteError),
    #[error("{0}")]
    Runtime(#[from] onnx_runtime::RuntimeError),
    #[error("{0}")]
    Relate(#[from] crate::relate::RelateError),
    #[error("{0}")]
    Model(#[from] crate::onnx_model::ModelError),
    #[error("{0}")]
    Annotations(#[from] crate::annotations::AnnotationError),
    #[error("pipeline {path}: {message}")]
    Pipeline { path: String, message: String },
    #[error("session {path}: {message}")]
    Session { path: String, message: String },
    #[error("session {path}, frame {frame} of camera {camera}: {message}")]
    Frame {
        path: String,
        camera: String,
        frame: u64,
        message: String,
    },
}

/// What the caller adds to the run and wants to hear while it runs.
#[derive(Default)]
pub struct ReplayOptions<'a> {
    /// The commit the sitecap binary was built from (recorded in the provenance).
    pub git_commit: String,
    /// Called with the bytes of the session read so far.
    pub progress: Option<&'a (dyn Fn(u64) + Sync)>,
    /// An annotation layer whose tracks replace detect, track, rectify and localize.
    pub tracks_from: Option<PathBuf>,
    /// An annotation layer with the 2D keypoints the pose stage lifts.
    pub keypoints_from: Option<PathBuf>,
}

/// Seconds spent in each stage. Decode and detect run on several threads and are summed
/// over frames, so they can exceed the wall time.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageTimes {
    pub read_s: f64,
    pub decode_s: f64,
    pub detect_s: f64,
    pub track_s: f64,
    pub rectify_s: f64,
    pub localize_s: f64,
    pub predict_s: f64,
    pub relate_s: f64,
    pub pose_s: f64,
    pub write_s: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct RunResult {
    pub path: PathBuf,
    pub run_id: String,
    pub session_id: String,
    pub frames: u64,
    /// Frames recorded as failed (they did not decode).
    pub failed_frames: u64,
    pub stage_times: StageTimes,
}

/// Replays one session into `out_dir/<run-id>.mcap`.
pub fn replay(
    session: &Path,
    p: &LoadedPipeline,
    registry: &Registry,
    out_dir: &Path,
    opts: &ReplayOptions<'_>,
) -> Result<RunResult, ReplayError> {
    let sess_err = |message: String| ReplayError::Session {
        path: session.display().to_string(),
        message,
    };
    let session_id =
        schemas::writer::sha256_file(session).map_err(|e| sess_err(format!("cannot read: {e}")))?;
    let model = registry.locate(&p.detector)?;
    let spec = detector_spec(&model, p)?;
    // With true tracks nothing is detected, so no detector session is made.
    let pool = match opts.tracks_from {
        None => Some(DetectorPool::load(&model.model_path, &spec)?),
        Some(_) => None,
    };
    let located =
        |r: &Option<crate::registry::ModelRef>| r.as_ref().map(|r| registry.locate(r)).transpose();
    let (relation, trajectory, pose) = (
        located(&p.relation)?,
        located(&p.trajectory)?,
        located(&p.pose)?,
    );
    let models = load_models(p, relation.as_ref(), trajectory.as_ref(), pose.as_ref())?;
    let inputs = input_layers(p, opts)?;
    let ort = onnx_runtime::info()?;
    let located: Vec<&Located> = std::iter::once(&model)
        .chain(relation.as_ref())
        .chain(trajectory.as_ref())
        .chain(pose.as_ref())
        .collect();
    let run_id = run_id(&session_id, p, &located, &inputs);
    let feeds = Feeds {
        tracks: opts
            .tracks_from
            .as_deref()
            .map(|g| Feed::open(g, &session_id))
            .transpose()?,
        keypoints: opts
            .keypoints_from
            .as_deref()
            .map(|g| Feed::open(g, &session_id))
            .transpose()?,
    };
    std::fs::create_dir_all(out_dir)
        .map_err(|e| sess_err(format!("cannot create {}: {e}", out_dir.display())))?;
    let mut w = LayerWriter::create(out_dir, "run", &LayerOptions::default())?;
    let mut info = run_info(&run_id, &session_id, p, &located, &ort.version, opts);
    info.inputs = inputs;
    write_provenance(&mut w, &info)?;
    let mut run = Run {
        session,
        p,
        classes: spec.classes.clone(),
        pool: pool.as_ref(),
        models,
        feeds,
        w: &mut w,
        site: None,
        cameras: BTreeMap::new(),
        frames: 0,
        failed: 0,
        first_ts: None,
        times: StageTimes::default(),
    };
    let outcome = run.scan(opts.progress);
    let (frames, failed, first_ts, times) = (run.frames, run.failed, run.first_ts, run.times);
    if let Err(e) = outcome {
        w.finish()?.discard();
        return Err(e);
    }
    // After the frames, stamped with the first one's time, so the run spans the session.
    let ch = w.sitecap_channel::<proto::RunInfo>(topics::RUN_INFO)?;
    w.write_sitecap(ch, first_ts.unwrap_or(0), &info)?;
    let done = w.finish()?;
    let path = done.persist(&out_dir.join(format!("{run_id}.mcap")))?;
    Ok(RunResult {
        path,
        run_id,
        session_id,
        frames,
        failed_frames: failed,
        stage_times: times,
    })
}

fn run_info(
    run_id: &str,
    session_id: &str,
    p: &LoadedPipeline,
    models: &[&Located],
    ort_version: &str,
    opts: &ReplayOptions<'_>,
) -> proto::RunInfo {
    proto::RunInfo {
        run_id: run_id.to_string(),
        session_id: session_id.to_string(),
        pipeline_toml: p.text.clone(),
        pipeline_sha256: p.sha256.clone(),
        models: models
            .iter()
            .map(|m| proto::ModelRef {
                stage: m.card.task.clone(),
                name: m.card.name.clone(),
                version: m.card.version.clone(),
                sha256: m.card.sha256.clone(),
            })
            .collect(),
        sitecap_version: schemas::SITECAP_VERSION.into(),
        git_commit: opts.git_commit.clone(),
        onnxruntime_version: ort_version.to_string(),
        intra_op_threads: p.pipeline.detect.threads as u32,
        inputs: Vec::new(),
    }
}

/// The models of the stages after detection, each checked against its contract at load.
fn load_models(
    p: &LoadedPipeline,
    relation: Option<&Located>,
    trajectory: Option<&Located>,
    pose: Option<&Located>,
) -> Result<Models, ReplayError> {
    let threads = p.pipeline.detect.threads;
    let pr = &p.pipeline.predict;
    let trajectory = trajectory
        .map(|m| TrajectoryModel::load(m, threads, pr.samples, pr.seed))
        .transpose()?;
    if let Some(t) = &trajectory {
        // The futures are resampled onto the pipeline's grid, which must lie within them.
        let grid = crate::predict::PredictParams {
            observe_s: pr.observe_s,
            horizon_s: pr.horizon_s,
            step_s: pr.step_s,
        };
        let last = pr.step_s * grid.predicted() as f64;
        if last > t.horizon_s() + 1e-9 {
            return Err(ReplayError::Pipeline {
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
    Ok(Models {
        relater: relation.map(|m| Relater::load(m, threads)).transpose()?,
        trajectory,
        lifter: pose.map(|m| Lifter::load(m, threads)).transpose()?,
    })
}

/// The annotation layers the run reads, hashed for the run id and the provenance. The pose
/// stage's keypoints come from one, so it is required when the pipeline has that stage.
fn input_layers(
    p: &LoadedPipeline,
    opts: &ReplayOptions<'_>,
) -> Result<Vec<proto::InputLayer>, ReplayError> {
    if p.pose.is_some() && opts.keypoints_from.is_none() {
        return Err(ReplayError::Pipeline {
            path: p.path.display().to_string(),
            message: "[pose] takes its 2D keypoints from an annotation layer: pass --keypoints-from GT.mcap".into(),
        });
    }
    if p.pose.is_none() && opts.keypoints_from.is_some() {
        return Err(ReplayError::Pipeline {
            path: p.path.display().to_string(),
            message: "--keypoints-from is given but the pipeline has no [pose] stage to use it"
                .into(),
        });
    }
    let mut out = Vec::new();
    for (role, path) in [
        ("tracks", &opts.tracks_from),
        ("keypoints", &opts.keypoints_from),
    ] {
        let Some(path) = path else { continue };
        let sha256 = schemas::writer::sha256_file(path).map_err(|e| {
            crate::annotations::AnnotationError {
                path: path.clone(),
                message: format!("cannot read: {e}"),
            }
        })?;
        // The file name only: the same layer given by another path makes the same run.
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        out.push(proto::InputLayer {
            role: role.into(),
            sha256,
            path: name.into_owned(),
        });
    }
    Ok(out)
}

/// The layer record and the `sitecap.run` metadata. Only settings that can change the output
/// are recorded: the intra-op thread count and the batch size, not the size of the frame
/// thread pool, which does not (tested: RAYON_NUM_THREADS=1 and 2 give the same file).
fn write_provenance(w: &mut LayerWriter, info: &proto::RunInfo) -> Result<(), ReplayError> {
    let model = info.models.first().cloned().unwrap_or_default();
    let model_version = format!("{}@{}", model.name, model.version);
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Run,
            &[
                ("session_id", info.session_id.clone()),
                ("run_id", info.run_id.clone()),
                ("model_version", model_version.clone()),
            ],
        ),
    )?;
    let mut prov = BTreeMap::new();
    prov.insert("pipeline_toml".to_string(), info.pipeline_toml.clone());
    prov.insert("pipeline_sha256".to_string(), info.pipeline_sha256.clone());
    prov.insert(
        "detector".to_string(),
        format!("{model_version} sha256 {}", model.sha256),
    );
    for m in info.models.iter().skip(1) {
        prov.insert(
            m.stage.clone(),
            format!("{}@{} sha256 {}", m.name, m.version, m.sha256),
        );
    }
    prov.insert("sitecap_version".to_string(), info.sitecap_version.clone());
    prov.insert("git_commit".to_string(), info.git_commit.clone());
    prov.insert(
        "onnxruntime_version".to_string(),
        info.onnxruntime_version.clone(),
    );
    prov.insert(
        "intra_op_threads".to_string(),
        info.intra_op_threads.to_string(),
    );
    prov.insert("frame_batch".to_string(), BATCH.to_string());
    for i in &info.inputs {
        prov.insert(
            format!("{}_from", i.role),
            format!("{} sha256 {}", i.path, i.sha256),
        );
    }
    w.metadata("sitecap.run", prov)?;
    Ok(())
}

fn detector_spec(m: &Located, p: &LoadedPipeline) -> Result<DetectorSpec, ReplayError> {
    let bad = |message: String| crate::registry::RegistryError::Card {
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
        other => {
            return Err(bad(format!("[output] layout {other:?} is not yolov8 or yolov5")).into())
        }
    };
    let d = &p.pipeline.detect;
    Ok(DetectorSpec {
        input_name: m.card.input.name.clone(),
        output_name: m.card.output.name.clone(),
        input_width: shape[3] as usize,
        input_height: shape[2] as usize,
        classes: m.card.classes.clone(),
        layout,
        score_threshold: d.score_threshold,
        iou_threshold: d.iou_threshold,
        intra_op_threads: d.threads,
    })
}

fn run_id(
    session_id: &str,
    p: &LoadedPipeline,
    models: &[&Located],
    inputs: &[proto::InputLayer],
) -> String {
    let mut h = Sha256::new();
    // Session, pipeline, detector and version as ever (a detector-only pipeline keeps its
    // run ids), then any further model.
    let detector = models.first().map(|m| m.card.sha256.as_str()).unwrap_or("");
    let mut parts = vec![
        session_id,
        p.sha256.as_str(),
        detector,
        schemas::SITECAP_VERSION,
    ];
    parts.extend(models.iter().skip(1).map(|m| m.card.sha256.as_str()));
    let roles: Vec<String> = inputs
        .iter()
        .map(|i| format!("{}:{}", i.role, i.sha256))
        .collect();
    parts.extend(roles.iter().map(String::as_str));
    for part in parts {
        h.update(part.as_bytes());
        h.update([0]);
    }
    hex::encode(h.finalize())
}

/// One detector session per frame thread; a thread always takes its own, so no two threads
/// share a session and none waits on another.
struct DetectorPool {
    detectors: Vec<Mutex<Detector>>,
}

impl DetectorPool {
    fn load(path: &Path, spec: &DetectorSpec) -> Result<Self, ReplayError> {
        let n = rayon::current_num_threads().max(1);
        let detectors = (0..n)
            .map(|_| Detector::load(path, spec.clone()).map(Mutex::new))
            .collect::<Result<_, _>>()?;
        Ok(DetectorPool { detectors })
    }

    fn detect(
        &self,
        mat: &opencv::core::Mat,
        frame: u64,
    ) -> Result<Vec<Detection>, crate::detect::DetectError> {
        let i = rayon::current_thread_index().unwrap_or(0) % self.detectors.len();
        // A poisoned lock only means another frame's detection panicked; the session itself
        // holds no state between frames.
        let mut d = self.detectors[i]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        d.detect(mat, frame)
    }
}

/// The annotation layers a run reads alongside the session.
struct Feeds {
    tracks: Option<Feed>,
    keypoints: Option<Feed>,
}

/// A frame as read from the session, waiting for its batch.
struct Pending {
    camera: String,
    timestamp_ns: u64,
    index: u64,
    data: Vec<u8>,
    /// Every robot's telemetry as of this frame.
    telemetry: Vec<proto::RobotState>,
}

/// A frame after the parallel part: its pixels and detections, or why it has none.
pub(crate) enum Decoded {
    Ok {
        mat: opencv::core::Mat,
        detections: Vec<Detection>,
    },
    Failed(String),
}

struct Run<'a> {
    session: &'a Path,
    p: &'a LoadedPipeline,
    classes: Vec<String>,
    /// None with true tracks (`--tracks-from`).
    pool: Option<&'a DetectorPool>,
    models: Models,
    feeds: Feeds,
    w: &'a mut LayerWriter,
    site: Option<Site>,
    cameras: BTreeMap<String, Camera>,
    frames: u64,
    failed: u64,
    first_ts: Option<u64>,
    times: StageTimes,
}

impl Run<'_> {
    fn session_err(&self, message: String) -> ReplayError {
        ReplayError::Session {
            path: self.session.display().to_string(),
            message,
        }
    }

    /// Streams the session's records, batching frames for the parallel stages.
    fn scan(&mut self, progress: Option<&(dyn Fn(u64) + Sync)>) -> Result<(), ReplayError> {
        let file = std::fs::File::open(self.session)
            .map_err(|e| self.session_err(format!("cannot read: {e}")))?;
        let mut channels: BTreeMap<u16, String> = BTreeMap::new();
        let mut batch: Vec<Pending> = Vec::with_capacity(BATCH);
        let mut per_camera: BTreeMap<String, u64> = BTreeMap::new();
        // The latest state of each robot that reports telemetry, by name.
        let mut telemetry: BTreeMap<String, proto::RobotState> = BTreeMap::new();
        let mut read_started = Instant::now();
        let end = reader::scan(file, |pos, rec| {
            match rec {
                mcap::records::Record::Channel(c) => {
                    channels.insert(c.id, c.topic.clone());
                }
                mcap::records::Record::Message { header, data } => {
                    let Some(topic) = channels.get(&header.channel_id) else {
                        return Ok::<_, ReplayError>(Flow::Continue);
                    };
                    if topic == topics::SESSION_INFO {
                        self.site = Some(self.site_info(data)?);
                    } else if let Some(robot) = topics::robot_of(topic) {
                        let state = proto::RobotState::decode(&data[..]).map_err(|e| {
                            self.session_err(format!(
                                "unreadable {topic} at {} ns: {e}",
                                header.log_time
                            ))
                        })?;
                        telemetry.insert(robot.to_string(), state);
                    } else if let (Some(cam), true) =
                        (topics::camera_of(topic), topic.ends_with("/image"))
                    {
                        let next = per_camera.entry(cam.to_string()).or_insert(0);
                        batch.push(Pending {
                            camera: cam.to_string(),
                            timestamp_ns: header.log_time,
                            index: *next,
                            data: data.to_vec(),
                            telemetry: telemetry.values().cloned().collect(),
                        });
                        *next += 1;
                        if batch.len() == BATCH {
                            self.times.read_s += read_started.elapsed().as_secs_f64();
                            self.process(std::mem::take(&mut batch))?;
                            read_started = Instant::now();
                            if let Some(report) = progress {
                                report(pos.offset);
                            }
                        }
                    }
                }
                _ => {}
            }
            Ok(Flow::Continue)
        })?;
        end.map_err(|e| self.session_err(e.to_string()))?;
        self.times.read_s += read_started.elapsed().as_secs_f64();
        self.process(batch)
    }

    fn site_info(&self, data: &[u8]) -> Result<Site, ReplayError> {
        let info = proto::SessionInfo::decode(data)
            .map_err(|e| self.session_err(format!("unreadable session info: {e}")))?;
        Ok(Site::from_info(&info))
    }

    /// Decodes and detects a batch in parallel, then runs the stateful stages in file order.
    fn process(&mut self, batch: Vec<Pending>) -> Result<(), ReplayError> {
        if batch.is_empty() {
            return Ok(());
        }
        let site = self
            .site
            .take()
            .ok_or_else(|| self.session_err("frames before /session/info".into()))?;
        let pool = self.pool;
        let decoded: Vec<(
            Result<Decoded, crate::detect::DetectError>,
            Duration,
            Duration,
        )> = batch
            .par_iter()
            .map(|f| decode_and_detect(pool, f))
            .collect();
        let mut result = Ok(());
        for (f, (d, decode_t, detect_t)) in batch.into_iter().zip(decoded) {
            self.times.decode_s += decode_t.as_secs_f64();
            self.times.detect_s += detect_t.as_secs_f64();
            result = d
                .map_err(ReplayError::from)
                .and_then(|d| self.frame(&site, f, d));
            if result.is_err() {
                break;
            }
        }
        self.site = Some(site);
        result
    }

    fn frame(&mut self, site: &Site, f: Pending, d: Decoded) -> Result<(), ReplayError> {
        let models = &self.models;
        let state = self
            .cameras
            .entry(f.camera.clone())
            .or_insert_with(|| Camera::new(self.p, site, &f.camera, models));
        let fr = proto::FrameRef {
            camera: f.camera.clone(),
            timestamp_ns: f.timestamp_ns,
            frame_index: f.index as u32,
        };
        if matches!(d, Decoded::Failed(_)) {
            self.failed += 1;
        }
        let truth = Truth {
            tracks: match self.feeds.tracks.as_mut() {
                Some(feed) => Some(feed.frame(&f.camera, f.timestamp_ns)?),
                None => None,
            },
            keypoints: match self.feeds.keypoints.as_mut() {
                Some(feed) => Some(feed.frame(&f.camera, f.timestamp_ns)?),
                None => None,
            },
            telemetry: f.telemetry,
        };
        let out = stages::run(
            site,
            state,
            &self.classes,
            fr,
            d,
            truth,
            &mut self.models,
            &mut self.times,
        )
        .map_err(|e| match e {
            stages::StageError::Relate(e) => ReplayError::Relate(e),
            stages::StageError::Model(e) => ReplayError::Model(e),
            e => ReplayError::Frame {
                path: self.session.display().to_string(),
                camera: f.camera.clone(),
                frame: f.index,
                message: e.to_string(),
            },
        })?;
        let started = Instant::now();
        stages::write(self.w, &f.camera, f.timestamp_ns, &out)?;
        self.times.write_s += started.elapsed().as_secs_f64();
        self.first_ts.get_or_insert(f.timestamp_ns);
        self.frames += 1;
        Ok(())
    }
}

/// The parallel part of a frame: its image decoded and its objects detected. A frame that
/// does not decode is not an error of the run: it is recorded as failed, frame by frame.
fn decode_and_detect(
    pool: Option<&DetectorPool>,
    f: &Pending,
) -> (
    Result<Decoded, crate::detect::DetectError>,
    Duration,
    Duration,
) {
    let started = Instant::now();
    let mat = match decode_image(&f.data) {
        Ok(m) => m,
        Err(why) => return (Ok(Decoded::Failed(why)), started.elapsed(), Duration::ZERO),
    };
    let decode_t = started.elapsed();
    let started = Instant::now();
    // With true tracks (--tracks-from) nothing is detected.
    let Some(pool) = pool else {
        let d = Decoded::Ok {
            mat,
            detections: Vec::new(),
        };
        return (Ok(d), decode_t, Duration::ZERO);
    };
    let result = pool
        .detect(&mat, f.index)
        .map(|detections| Decoded::Ok { mat, detections });
    (result, decode_t, started.elapsed())
}

fn decode_image(data: &[u8]) -> Result<opencv::core::Mat, String> {
    use opencv::prelude::MatTraitConst;
    let img = CompressedImage::decode(data)
        .map_err(|e| format!("not a foxglove.CompressedImage: {e}"))?;
    let mat = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&img.data),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .map_err(|e| format!("the {} image does not decode: {e}", img.format))?;
    if mat.empty() {
        return Err(format!(
            "the {} image ({} bytes) does not decode",
            img.format,
            img.data.len()
        ));
    }
    Ok(mat)
}
