//! The replay engine: one session through one pipeline into one run file. Frames are read
//! in file order (one stream, never the whole session in memory), each camera keeps its own
//! tracker and rectifier state, and every stage's output is written for every frame — with a
//! status and reason where a stage could not do its work — so the run can be reviewed and
//! scored frame by frame. The run id hashes the session id, the pipeline text, every model's
//! sha256 and the sitecap version.

use crate::detect::{Detector, DetectorSpec, Layout};
use crate::localize::{self, Placed};
use crate::onnx_runtime;
use crate::pipeline::LoadedPipeline;
use crate::rectify::{Outcome, Rectifier, RectifyParams};
use crate::registry::{Located, Registry};
use crate::track::{TrackParams, Tracked, Tracker};
use prost::Message;
use schemas::foxglove_types::CompressedImage;
use schemas::layer::{layer_record, Layer, LAYER_RECORD};
use schemas::proto::{self, rectification::Status, Box2D, FrameRef, Point2, Point3};
use schemas::reader::{self, Flow};
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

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

#[derive(Debug, Clone, serde::Serialize)]
pub struct RunResult {
    pub path: PathBuf,
    pub run_id: String,
    pub session_id: String,
    pub frames: u64,
}

struct Camera {
    tracker: Option<Tracker>,
    rectifier: Option<Rectifier>,
    /// Detector class of the reference object (the pipeline's `[rectify] reference_class`).
    reference_class: String,
    frames: u64,
}

struct Site {
    classes: BTreeMap<String, (String, f64)>,
    buffer_m: f64,
    reference_width_m: f64,
}

/// Replays one session into `out_dir/<run-id>.mcap`.
pub fn replay(
    session: &Path,
    p: &LoadedPipeline,
    registry: &Registry,
    out_dir: &Path,
) -> Result<RunResult, ReplayError> {
    let sess_err = |message: String| ReplayError::Session {
        path: session.display().to_string(),
        message,
    };
    let session_id =
        schemas::writer::sha256_file(session).map_err(|e| sess_err(format!("cannot read: {e}")))?;
    let model = registry.locate(&p.detector)?;
    let spec = detector_spec(&model, p)?;
    let mut detector = Detector::load(&model.model_path, spec)?;
    let ort = onnx_runtime::info()?;
    let run_id = run_id(&session_id, p, &model);
    std::fs::create_dir_all(out_dir)
        .map_err(|e| sess_err(format!("cannot create {}: {e}", out_dir.display())))?;
    let mut w = LayerWriter::create(out_dir, "run", &LayerOptions::default())?;
    let model_version = model.reference.to_string();
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Run,
            &[
                ("session_id", session_id.clone()),
                ("run_id", run_id.clone()),
                ("model_version", model_version.clone()),
            ],
        ),
    )?;
    let mut prov = BTreeMap::new();
    prov.insert("pipeline_toml".to_string(), p.text.clone());
    prov.insert("pipeline_sha256".to_string(), p.sha256.clone());
    prov.insert(
        "detector".to_string(),
        format!("{model_version} sha256 {}", model.card.sha256),
    );
    prov.insert("onnxruntime_version".to_string(), ort.version.clone());
    prov.insert(
        "intra_op_threads".to_string(),
        p.pipeline.detect.threads.to_string(),
    );
    w.metadata("sitecap.run", prov)?;
    let info = proto::RunInfo {
        run_id: run_id.clone(),
        session_id: session_id.clone(),
        pipeline_toml: p.text.clone(),
        pipeline_sha256: p.sha256.clone(),
        models: vec![proto::ModelRef {
            stage: "detect".into(),
            name: model.card.name.clone(),
            version: model.card.version.clone(),
            sha256: model.card.sha256.clone(),
        }],
        sitecap_version: schemas::SITECAP_VERSION.into(),
        git_commit: option_env!("SITECAP_GIT_COMMIT").unwrap_or("").into(),
        onnxruntime_version: ort.version,
        intra_op_threads: p.pipeline.detect.threads as u32,
    };
    let (frames, first_ts) = run_frames(session, p, &mut detector, &mut w)?;
    // After the frames, stamped with the first one's time, so the run spans the session.
    let ch = w.sitecap_channel::<proto::RunInfo>(topics::RUN_INFO)?;
    w.write_sitecap(ch, first_ts, &info)?;
    let done = w.finish()?;
    let path = done.persist(&out_dir.join(format!("{run_id}.mcap")))?;
    Ok(RunResult {
        path,
        run_id,
        session_id,
        frames,
    })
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

fn run_id(session_id: &str, p: &LoadedPipeline, m: &Located) -> String {
    let mut h = Sha256::new();
    for part in [
        session_id,
        &p.sha256,
        &m.card.sha256,
        schemas::SITECAP_VERSION,
    ] {
        h.update(part.as_bytes());
        h.update([0]);
    }
    hex::encode(h.finalize())
}

/// Streams the session's frames through the stages.
fn run_frames(
    session: &Path,
    p: &LoadedPipeline,
    detector: &mut Detector,
    w: &mut LayerWriter,
) -> Result<(u64, u64), ReplayError> {
    let file = std::fs::File::open(session).map_err(|e| ReplayError::Session {
        path: session.display().to_string(),
        message: format!("cannot read: {e}"),
    })?;
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let mut site: Option<Site> = None;
    let mut cameras: BTreeMap<String, Camera> = BTreeMap::new();
    let mut total = 0u64;
    let mut first_ts = None;
    let end = reader::scan(file, |_, rec| {
        match rec {
            mcap::records::Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            mcap::records::Record::Message { header, data } => {
                let Some(topic) = channels.get(&header.channel_id) else {
                    return Ok::<_, ReplayError>(Flow::Continue);
                };
                if topic == topics::SESSION_INFO {
                    let info = proto::SessionInfo::decode(&data[..]).map_err(|e| {
                        ReplayError::Session {
                            path: session.display().to_string(),
                            message: format!("unreadable session info: {e}"),
                        }
                    })?;
                    site = Some(Site {
                        classes: info
                            .classes
                            .iter()
                            .map(|c| (c.name.clone(), (c.kind.clone(), c.action_radius_m)))
                            .collect(),
                        buffer_m: info.hazard_buffer_m,
                        reference_width_m: info
                            .reference_objects
                            .first()
                            .map(|r| r.width_m)
                            .unwrap_or(0.0),
                    });
                } else if let (Some(cam), true) =
                    (topics::camera_of(topic), topic.ends_with("/image"))
                {
                    let s = site.as_ref().ok_or_else(|| ReplayError::Session {
                        path: session.display().to_string(),
                        message: "frames before /session/info".into(),
                    })?;
                    let state = cameras
                        .entry(cam.to_string())
                        .or_insert_with(|| new_camera(p, s));
                    frame(session, cam, header.log_time, data, s, state, detector, w)?;
                    first_ts.get_or_insert(header.log_time);
                    total += 1;
                }
            }
            _ => {}
        }
        Ok(Flow::Continue)
    })?;
    end.map_err(|e| ReplayError::Session {
        path: session.display().to_string(),
        message: e.to_string(),
    })?;
    Ok((total, first_ts.unwrap_or(0)))
}

fn new_camera(p: &LoadedPipeline, s: &Site) -> Camera {
    let t = &p.pipeline.track;
    let r = &p.pipeline.rectify;
    Camera {
        tracker: t.enabled.then(|| {
            Tracker::new(TrackParams {
                iou_threshold: t.iou_threshold,
                max_misses: t.max_misses,
                ..TrackParams::default()
            })
        }),
        rectifier: (r.enabled && s.reference_width_m > 0.0).then(|| {
            Rectifier::new(RectifyParams {
                reference_width_m: s.reference_width_m,
                seed: r.seed,
                ..RectifyParams::default()
            })
        }),
        reference_class: r.reference_class.clone(),
        frames: 0,
    }
}

#[allow(clippy::too_many_arguments)]
fn frame(
    session: &Path,
    cam: &str,
    ts: u64,
    data: &[u8],
    s: &Site,
    state: &mut Camera,
    detector: &mut Detector,
    w: &mut LayerWriter,
) -> Result<(), ReplayError> {
    let index = state.frames;
    state.frames += 1;
    let ferr = |message: String| ReplayError::Frame {
        path: session.display().to_string(),
        camera: cam.to_string(),
        frame: index,
        message,
    };
    let fr = FrameRef {
        camera: cam.to_string(),
        timestamp_ns: ts,
        frame_index: index as u32,
    };
    let img =
        CompressedImage::decode(data).map_err(|e| ferr(format!("not a CompressedImage: {e}")))?;
    let mat = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&img.data),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .map_err(|e| ferr(format!("cannot decode the image: {e}")))?;
    use opencv::prelude::MatTraitConst;
    if mat.empty() {
        return Err(ferr("the image does not decode".into()));
    }
    let dets = detector.detect(&mat, index)?;
    let tracked: Vec<Tracked> = match &mut state.tracker {
        Some(t) => t.step(&dets),
        None => dets
            .into_iter()
            .map(|d| Tracked {
                track_id: 0,
                detection: d,
            })
            .collect(),
    };
    let classes = detector.spec().classes.clone();
    let rect =
        rectify(&mat, &tracked, &classes, state, index, &fr).map_err(|e| ferr(e.to_string()))?;
    let h = rect
        .image_to_ground
        .as_ref()
        .map(|h| h.h.clone())
        .and_then(|v| <[f64; 9]>::try_from(v).ok());
    let mut objects = Vec::new();
    let mut placed = Vec::new();
    for t in &tracked {
        let d = &t.detection;
        let class = classes.get(d.class_id).cloned().unwrap_or_default();
        let gp = localize::ground_contact(&d.bbox);
        let world = h.as_ref().and_then(|h| localize::to_ground(h, gp));
        if let (Some(pos), Some((kind, radius))) = (world, s.classes.get(&class)) {
            if t.track_id != 0 {
                placed.push(Placed {
                    track_id: t.track_id,
                    class_name: class.clone(),
                    kind: kind.clone(),
                    action_radius_m: *radius,
                    position: pos,
                });
            }
        }
        objects.push(proto::DetectedObject {
            r#box: Some(Box2D {
                x: d.bbox[0],
                y: d.bbox[1],
                width: d.bbox[2],
                height: d.bbox[3],
            }),
            class_name: class,
            class_id: d.class_id as u32,
            score: d.score,
            track_id: t.track_id,
            ground_point: Some(Point2 { x: gp.0, y: gp.1 }),
            world_position: world.map(|(x, y)| Point3 { x, y, z: 0.0 }),
            has_world_position: world.is_some(),
            ignore: false,
        });
    }
    let pairs = localize::proximities(&placed, s.buffer_m);
    let verdicts = pairs.iter().map(localize::phase1_verdict).collect();
    let ch = w.sitecap_channel::<proto::FrameObjects>(&topics::run_objects(cam))?;
    w.write_sitecap(
        ch,
        ts,
        &proto::FrameObjects {
            frame: Some(fr.clone()),
            objects,
        },
    )?;
    let ch = w.sitecap_channel::<proto::Rectification>(&topics::run_rectification(cam))?;
    w.write_sitecap(ch, ts, &rect)?;
    let ch = w.sitecap_channel::<proto::FrameProximities>(&topics::run_proximities(cam))?;
    w.write_sitecap(
        ch,
        ts,
        &proto::FrameProximities {
            frame: Some(fr.clone()),
            pairs,
        },
    )?;
    let ch = w.sitecap_channel::<proto::FrameVerdicts>(&topics::run_verdicts(cam))?;
    w.write_sitecap(
        ch,
        ts,
        &proto::FrameVerdicts {
            frame: Some(fr),
            verdicts,
        },
    )?;
    Ok(())
}

/// The rectify stage's record of a frame: always written, with why when there is no homography.
fn rectify(
    mat: &opencv::core::Mat,
    tracked: &[Tracked],
    classes: &[String],
    state: &mut Camera,
    index: u64,
    fr: &FrameRef,
) -> opencv::Result<proto::Rectification> {
    let mut r = proto::Rectification {
        frame: Some(fr.clone()),
        ..Default::default()
    };
    let Some(rectifier) = &mut state.rectifier else {
        r.status = Status::NoReference as i32;
        r.reason =
            "the session names no reference object (or rectification is off); localization skipped"
                .into();
        return Ok(r);
    };
    r.reference_object = state.reference_class.clone();
    let reference = tracked
        .iter()
        .filter(|t| {
            classes.get(t.detection.class_id).map(String::as_str)
                == Some(r.reference_object.as_str())
        })
        .max_by(|a, b| a.detection.score.total_cmp(&b.detection.score))
        .map(|t| t.detection.bbox);
    let e = rectifier.estimate(mat, reference, index)?;
    r.status = match e.outcome {
        Outcome::Ok => Status::Ok,
        Outcome::Replaced => Status::ReplacedByFilter,
        Outcome::Failed if reference.is_none() => Status::NoReference,
        Outcome::Failed => Status::Failed,
    } as i32;
    r.reason = e.reason;
    r.corners = e
        .corners
        .iter()
        .map(|(x, y)| Point2 { x: *x, y: *y })
        .collect();
    r.image_to_ground = e.homography.map(|h| proto::Homography { h: h.to_vec() });
    Ok(r)
}
