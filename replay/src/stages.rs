//! The stateful stages of a frame, in file order: track, rectify (or the camera's calibrated
//! homography), localize, proximity and the phase-1 verdict; then every stage's record, the
//! Foxglove overlay and the ground-plane scene written for the frame. A frame that did not
//! decode still gets every record, each saying so, so no frame is ever silently absent.

use crate::annotations::TrueFrame;
use crate::engine::{Decoded, StageTimes};
use crate::localize::{self, Placed};
use crate::onnx_model::ModelError;
use crate::overlay;
use crate::pipeline::{HomographySource, LoadedPipeline, VerdictConfig};
use crate::pose::{self, Joints, KeypointHistory, Lifter};
use crate::predict::{self, PredictParams, Predictor};
use crate::rectify::{Outcome, Rectifier, RectifyParams, H3};
use crate::relate::{Boxes, RelateError, Relater};
use crate::track::{TrackParams, Tracked, Tracker};
use crate::trajectory_model::TrajectoryModel;
use schemas::proto::{self, rectification::Status, Box2D, FrameRef, Point2, Point3};
use schemas::topics;
use schemas::writer::{LayerWriter, WriteError};
use std::collections::BTreeMap;
use std::time::Instant;

/// What the stages need of the session's site.
pub(crate) struct Site {
    /// Class name -> (kind, action radius in metres).
    pub classes: BTreeMap<String, (String, f64)>,
    pub buffer_m: f64,
    pub reference_width_m: f64,
    /// Calibrated image-to-ground homographies of fixed cameras, by camera name.
    pub calibrated: BTreeMap<String, H3>,
    /// Pinhole intrinsics (fx, fy, cx, cy) of the cameras that have them.
    pub intrinsics: BTreeMap<String, [f64; 4]>,
    /// The moving part of each robot class that the site file describes.
    pub robots: BTreeMap<String, proto::RobotParameters>,
}

impl Site {
    pub fn from_info(info: &proto::SessionInfo) -> Site {
        Site {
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
            calibrated: info
                .cameras
                .iter()
                .filter_map(|c| {
                    let h = c.homography.as_ref()?;
                    Some((c.name.clone(), <[f64; 9]>::try_from(h.h.clone()).ok()?))
                })
                .collect(),
            intrinsics: info
                .cameras
                .iter()
                .filter(|c| c.fx > 0.0 && c.fy > 0.0)
                .map(|c| (c.name.clone(), [c.fx, c.fy, c.cx, c.cy]))
                .collect(),
            robots: info
                .classes
                .iter()
                .filter_map(|c| Some((c.name.clone(), c.robot?)))
                .collect(),
        }
    }
}

/// The models of the stages after detection, loaded once for the run.
#[derive(Default)]
pub(crate) struct Models {
    pub relater: Option<Relater>,
    pub trajectory: Option<TrajectoryModel>,
    pub lifter: Option<Lifter>,
}

/// Ground truth handed to a frame: true tracks (`--tracks-from`) and 2D keypoints
/// (`--keypoints-from`).
#[derive(Default)]
pub(crate) struct Truth {
    pub tracks: Option<TrueFrame>,
    pub keypoints: Option<TrueFrame>,
    /// The robots' telemetry as of the frame (sessions that have it).
    pub telemetry: Vec<proto::RobotState>,
}

/// Where a camera's homographies come from.
enum Ground {
    /// The reference object, frame by frame.
    Reference(Rectifier),
    Calibrated(H3),
    /// None available; the reason goes into every frame's rectification record.
    Unavailable(String),
}

/// Why a frame's stages failed (the run fails with it).
#[derive(Debug, thiserror::Error)]
pub(crate) enum StageError {
    #[error("image processing: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("{0}")]
    Relate(#[from] RelateError),
    #[error("{0}")]
    Model(#[from] ModelError),
}

/// A camera's state across frames.
pub(crate) struct Camera {
    /// Box histories for the relate stage.
    boxes: Boxes,
    frames: u64,
    tracker: Option<Tracker>,
    predictor: Option<Predictor>,
    ground: Ground,
    /// Detector class of the reference object (the pipeline's `[rectify] reference_class`).
    reference_class: String,
    /// 2D keypoint histories for the pose stage.
    keypoints: KeypointHistory,
    verdict: VerdictConfig,
}

impl Camera {
    pub fn new(p: &LoadedPipeline, s: &Site, camera: &str, models: &Models) -> Camera {
        let t = &p.pipeline.track;
        let r = &p.pipeline.rectify;
        let source = match r.source {
            HomographySource::Auto if s.calibrated.contains_key(camera) => {
                HomographySource::Calibrated
            }
            HomographySource::Auto => HomographySource::Reference,
            other => other,
        };
        let ground = match (r.enabled, source) {
            (false, _) => Ground::Unavailable("rectification is off in the pipeline".into()),
            (true, HomographySource::Calibrated | HomographySource::Auto) => {
                match s.calibrated.get(camera) {
                    Some(h) => Ground::Calibrated(*h),
                    None => Ground::Unavailable(format!(
                        "camera {camera} has no calibrated homography in the session's site file"
                    )),
                }
            }
            (true, HomographySource::Reference) if s.reference_width_m <= 0.0 => {
                Ground::Unavailable("the session names no reference object".into())
            }
            (true, HomographySource::Reference) => {
                Ground::Reference(Rectifier::new(RectifyParams {
                    reference_width_m: s.reference_width_m,
                    seed: r.seed,
                    ..RectifyParams::default()
                }))
            }
        };
        let pr = &p.pipeline.predict;
        Camera {
            boxes: Boxes::default(),
            frames: 0,
            predictor: pr.enabled.then(|| {
                let window = models.trajectory.as_ref().map_or(0.0, |m| {
                    m.contract.step_s * (m.contract.observed - 1) as f64
                });
                Predictor::new(PredictParams {
                    observe_s: pr.observe_s,
                    horizon_s: pr.horizon_s,
                    step_s: pr.step_s,
                })
                .observing(window)
            }),
            tracker: t.enabled.then(|| {
                Tracker::new(TrackParams {
                    iou_threshold: t.iou_threshold,
                    max_misses: t.max_misses,
                    ..TrackParams::default()
                })
            }),
            ground,
            reference_class: r.reference_class.clone(),
            keypoints: KeypointHistory::default(),
            verdict: p.pipeline.verdict.clone(),
        }
    }
}

/// Every record of one frame.
pub(crate) struct FrameOutput {
    pub objects: proto::FrameObjects,
    pub rectification: proto::Rectification,
    pub proximities: proto::FrameProximities,
    pub verdicts: proto::FrameVerdicts,
    /// The predict stage's output, when the pipeline has it.
    pub trajectories: Option<proto::FrameTrajectories>,
    /// The relate stage's output, when the pipeline has it.
    pub relations: Option<proto::FrameRelations>,
    /// The pose stage's output, when the pipeline has it.
    pub poses: Option<proto::FramePoses>,
    /// Why the frame has no detections at all (it did not decode), else empty.
    pub failure: String,
    pub homography: Option<H3>,
}

/// Runs the stateful stages over one frame.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(
    site: &Site,
    cam: &mut Camera,
    classes: &[String],
    fr: FrameRef,
    decoded: Decoded,
    truth: Truth,
    models: &mut Models,
    times: &mut StageTimes,
) -> Result<FrameOutput, StageError> {
    let (mat, detections) = match decoded {
        Decoded::Ok { mat, detections } => (mat, detections),
        Decoded::Failed(why) => return Ok(failed_frame(fr, why)),
    };
    let started = Instant::now();
    let (objects, placed, rect, h, boxes) = match &truth.tracks {
        Some(t) => {
            let (objects, placed) = localize_truth(site, t, classes);
            let rect = from_annotations(site, &fr);
            let h = rect
                .image_to_ground
                .as_ref()
                .and_then(|h| <[f64; 9]>::try_from(h.h.clone()).ok());
            let boxes = t.objects.iter().map(|o| (o.track_id, o.bbox)).collect();
            (objects, placed, rect, h, boxes)
        }
        None => detected(site, cam, classes, &mat, &fr, detections, times)?,
    };
    let pairs = localize::proximities(&placed, site.buffer_m);
    times.localize_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let frame_no = cam.frames;
    cam.frames += 1;
    let trajectories = match cam.predictor.as_mut() {
        Some(pr) => {
            let agents = pr.step(
                u64::from(fr.frame_index),
                fr.timestamp_ns,
                &placed,
                models.trajectory.as_mut(),
            )?;
            let predicted = predict::proximities(&placed, &agents, site.buffer_m, pr.params.step_s);
            Some(proto::FrameTrajectories {
                frame: Some(fr.clone()),
                agents,
                proximities: predicted,
            })
        }
        None => None,
    };
    times.predict_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let tracked_boxes: Vec<(u32, [f64; 4])> =
        boxes.iter().copied().filter(|(id, _)| *id != 0).collect();
    cam.boxes.step(frame_no, &tracked_boxes);
    let relations = match models.relater.as_mut() {
        Some(r) => {
            use opencv::prelude::MatTraitConst;
            let size = (f64::from(mat.cols()), f64::from(mat.rows()));
            Some(proto::FrameRelations {
                frame: Some(fr.clone()),
                relations: r.relate(u64::from(fr.frame_index), &pairs, &cam.boxes, size)?,
            })
        }
        None => None,
    };
    times.relate_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let (poses, bodies) = match models.lifter.as_mut() {
        Some(lifter) => {
            let workers = workers(&placed, &tracked_boxes);
            let (poses, bodies) = pose_stage(
                site,
                cam,
                &fr,
                frame_no,
                &workers,
                truth.keypoints.as_ref(),
                lifter,
                h.as_ref(),
            )?;
            (Some(poses), Some(bodies))
        }
        None => (None, None),
    };
    times.pose_s += started.elapsed().as_secs_f64();
    let verdicts = if trajectories.is_none() && relations.is_none() && poses.is_none() {
        pairs.iter().map(localize::phase1_verdict).collect()
    } else {
        let facts = Facts {
            site,
            placed: &placed,
            predicted: trajectories
                .as_ref()
                .map_or(&[][..], |t| &t.proximities[..]),
            related: relations.as_ref().map_or(&[][..], |r| &r.relations[..]),
            bodies: bodies.as_ref(),
            verdict: &cam.verdict,
            // Telemetry is in the site's frame; so are positions from a calibrated camera or
            // an annotation layer, but not those from a reference object.
            telemetry: if matches!(
                Status::try_from(rect.status),
                Ok(Status::Calibrated | Status::FromAnnotations)
            ) {
                &truth.telemetry
            } else {
                &[]
            },
        };
        pairs.iter().map(|p| facts.decide(p)).collect()
    };
    Ok(FrameOutput {
        objects: proto::FrameObjects {
            frame: Some(fr.clone()),
            objects,
        },
        rectification: rect,
        proximities: proto::FrameProximities {
            frame: Some(fr.clone()),
            pairs,
        },
        verdicts: proto::FrameVerdicts {
            frame: Some(fr),
            verdicts,
        },
        trajectories,
        relations,
        poses,
        failure: String::new(),
        homography: h,
    })
}

/// What detect, track, rectify and localize give a frame: its object records, the placed
/// objects, the rectification record, the homography and the tracked boxes.
type Located = (
    Vec<proto::DetectedObject>,
    Vec<Placed>,
    proto::Rectification,
    Option<H3>,
    Vec<(u32, [f64; 4])>,
);

fn detected(
    site: &Site,
    cam: &mut Camera,
    classes: &[String],
    mat: &opencv::core::Mat,
    fr: &FrameRef,
    detections: Vec<crate::detect::Detection>,
    times: &mut StageTimes,
) -> Result<Located, StageError> {
    let started = Instant::now();
    let tracked: Vec<Tracked> = match &mut cam.tracker {
        Some(t) => t.step(&detections),
        None => detections
            .into_iter()
            .map(|d| Tracked {
                track_id: 0,
                detection: d,
            })
            .collect(),
    };
    times.track_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let rect = rectify(mat, &tracked, classes, cam, fr)?;
    times.rectify_s += started.elapsed().as_secs_f64();
    let h = rect
        .image_to_ground
        .as_ref()
        .and_then(|h| <[f64; 9]>::try_from(h.h.clone()).ok());
    let (objects, placed) = localize_all(site, &tracked, classes, h.as_ref());
    let boxes = tracked
        .iter()
        .map(|t| (t.track_id, t.detection.bbox))
        .collect();
    Ok((objects, placed, rect, h, boxes))
}

/// The rectification record of a frame whose positions came from an annotation layer; it
/// carries the camera's calibrated homography when the site file has one (the pose stage
/// needs it to stand a body on the ground).
fn from_annotations(site: &Site, fr: &FrameRef) -> proto::Rectification {
    proto::Rectification {
        frame: Some(fr.clone()),
        status: Status::FromAnnotations as i32,
        reason: "positions from the annotation layer (replay --tracks-from); nothing rectified"
            .into(),
        image_to_ground: site
            .calibrated
            .get(&fr.camera)
            .map(|h| proto::Homography { h: h.to_vec() }),
        ..Default::default()
    }
}

/// Object records and placed objects from true tracks: their boxes, track ids and world
/// positions as the annotation layer gives them.
fn localize_truth(
    site: &Site,
    t: &TrueFrame,
    classes: &[String],
) -> (Vec<proto::DetectedObject>, Vec<Placed>) {
    let mut objects = Vec::new();
    let mut placed = Vec::new();
    for o in &t.objects {
        if let (Some(pos), Some((kind, radius))) = (o.world, site.classes.get(&o.class_name)) {
            placed.push(Placed {
                track_id: o.track_id,
                class_name: o.class_name.clone(),
                kind: kind.clone(),
                action_radius_m: *radius,
                position: pos,
            });
        }
        let gp = localize::ground_contact(&o.bbox);
        objects.push(proto::DetectedObject {
            r#box: Some(Box2D {
                x: o.bbox[0],
                y: o.bbox[1],
                width: o.bbox[2],
                height: o.bbox[3],
            }),
            class_name: o.class_name.clone(),
            class_id: classes
                .iter()
                .position(|c| *c == o.class_name)
                .unwrap_or(classes.len()) as u32,
            score: 1.0,
            track_id: o.track_id,
            ground_point: Some(Point2 { x: gp.0, y: gp.1 }),
            world_position: o.world.map(|(x, y)| Point3 { x, y, z: 0.0 }),
            has_world_position: o.world.is_some(),
            ignore: false,
        });
    }
    (objects, placed)
}

/// A worker the pose stage looks at: track id, box and ground position.
struct Worker {
    track_id: u32,
    bbox: [f64; 4],
    ground: (f64, f64),
}

fn workers(placed: &[Placed], boxes: &[(u32, [f64; 4])]) -> Vec<Worker> {
    placed
        .iter()
        .filter(|p| p.kind == "worker")
        .filter_map(|p| {
            let (_, b) = boxes.iter().find(|(id, _)| *id == p.track_id)?;
            Some(Worker {
                track_id: p.track_id,
                bbox: *b,
                ground: p.position,
            })
        })
        .collect()
}

/// Each worker's body on the ground, or why there is none.
type Bodies = BTreeMap<u32, Result<Joints, String>>;

/// The pose stage: each worker's true 2D keypoints (matched by box overlap), lifted over
/// its recent frames to 3D, and stood on the ground through the camera's axes.
#[allow(clippy::too_many_arguments)]
fn pose_stage(
    site: &Site,
    cam: &mut Camera,
    fr: &FrameRef,
    frame_no: u64,
    workers: &[Worker],
    keypoints: Option<&TrueFrame>,
    lifter: &mut Lifter,
    h: Option<&H3>,
) -> Result<(proto::FramePoses, Bodies), StageError> {
    let matched = match_keypoints(workers, keypoints);
    cam.keypoints.step(frame_no, lifter.window, &matched);
    let mut bodies: Bodies = BTreeMap::new();
    let mut windows = Vec::new();
    let mut lifted_ids = Vec::new();
    for w in workers {
        let input = cam
            .keypoints
            .window(w.track_id, lifter.window)
            .filter(|_| matched.iter().any(|(id, _)| *id == w.track_id));
        match input.as_deref().map(pose::normalize) {
            Some(Some(x)) => {
                windows.push(x);
                lifted_ids.push(w.track_id);
            }
            Some(None) => {
                bodies.insert(w.track_id, Err("2D keypoints not all in view".into()));
            }
            None => {
                bodies.insert(
                    w.track_id,
                    Err("no 2D keypoints for this worker in this frame".into()),
                );
            }
        }
    }
    let lifted = lifter.lift(u64::from(fr.frame_index), &windows)?;
    let axes = match (site.intrinsics.get(&fr.camera), h) {
        (None, _) => Err(format!(
            "camera {} has no intrinsics in the site file",
            fr.camera
        )),
        (_, None) => Err("no homography in this frame".to_string()),
        (Some(k), Some(h)) => Ok((k, h)),
    };
    let mut poses = Vec::new();
    for (id, rel) in lifted_ids.iter().zip(&lifted) {
        let Some(w) = workers.iter().find(|w| w.track_id == *id) else {
            continue;
        };
        let body = axes.clone().and_then(|(k, h)| {
            let foot = localize::ground_contact(&w.bbox);
            let g = overlay::invert(h, foot).ok_or("the homography is singular")?;
            let axes = pose::ground_axes(*k, &g)
                .ok_or("the camera's axes do not follow from its homography")?;
            Ok(axes.place(rel, w.ground))
        });
        bodies.insert(*id, body);
        let k2 = matched
            .iter()
            .find(|(m, _)| m == id)
            .map(|(_, k)| *k)
            .unwrap_or([[0.0; 2]; pose::JOINTS]);
        poses.push(proto::Pose {
            track_id: *id,
            keypoints_2d: k2.iter().map(|p| Point2 { x: p[0], y: p[1] }).collect(),
            keypoint_scores: Vec::new(),
            joints_3d: rel
                .iter()
                .map(|p| Point3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                })
                .collect(),
            action: String::new(),
        });
    }
    Ok((
        proto::FramePoses {
            frame: Some(fr.clone()),
            poses,
        },
        bodies,
    ))
}

/// The annotation layer's keypoints of each worker: the true object whose box overlaps the
/// worker's most (IoU at least 0.3), each true object taken once, best overlaps first.
fn match_keypoints(workers: &[Worker], truth: Option<&TrueFrame>) -> Vec<(u32, pose::Keypoints)> {
    let Some(t) = truth else {
        return Vec::new();
    };
    let mut candidates: Vec<(f64, usize, u32)> = Vec::new();
    for (i, w) in workers.iter().enumerate() {
        for o in &t.objects {
            if t.keypoints.contains_key(&o.track_id) {
                let iou = crate::detect::iou(&w.bbox, &o.bbox);
                if iou >= 0.3 {
                    candidates.push((iou, i, o.track_id));
                }
            }
        }
    }
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_w, mut used_t) = (Vec::new(), Vec::new());
    let mut out = Vec::new();
    for (_, i, gt) in candidates {
        if used_w.contains(&i) || used_t.contains(&gt) {
            continue;
        }
        used_w.push(i);
        used_t.push(gt);
        if let Some(k) = t.keypoints.get(&gt) {
            out.push((workers[i].track_id, *k));
        }
    }
    out.sort_by_key(|(id, _)| *id);
    out
}

/// Everything a frame's verdicts are decided from.
struct Facts<'a> {
    site: &'a Site,
    placed: &'a [Placed],
    predicted: &'a [proto::PredictedProximity],
    related: &'a [proto::Relation],
    bodies: Option<&'a Bodies>,
    verdict: &'a VerdictConfig,
    /// Robot telemetry in the run's ground frame (empty where the frames differ).
    telemetry: &'a [proto::RobotState],
}

impl Facts<'_> {
    /// The roadmap's verdict of a pair with its predicted distances, its relation and the
    /// force check (where the pipeline has those stages).
    fn decide(&self, p: &proto::Proximity) -> proto::Verdict {
        let relation = self.related.iter().find(|r| {
            r.subject_track_id == p.worker_track_id && r.object_track_id == p.machine_track_id
        });
        let pred = self.predicted.iter().find(|q| {
            q.worker_track_id == p.worker_track_id && q.machine_track_id == p.machine_track_id
        });
        let within = self.verdict.entry_within_s.unwrap_or(f64::INFINITY);
        let (force, force_unknown) = match self.force(p) {
            Ok(c) => (Some(c), String::new()),
            Err(why) => (None, why),
        };
        schemas::hazard::decide_with(
            &schemas::hazard::PairFacts {
                worker_track_id: p.worker_track_id,
                machine_track_id: p.machine_track_id,
                machine_class: p.machine_class.clone(),
                distance_m: p.distance_m,
                zone_radius_m: p.zone_radius_m,
                predicted_min_distance_m: pred.map(|q| q.min_distance_m),
                time_to_entry_s: pred
                    .map(|q| q.time_to_entry_s)
                    .filter(|t| *t >= 0.0 && *t <= within),
                p_coworking: relation.map(|r| r.p_coworking),
                force,
                force_unknown,
            },
            self.verdict.coworking_threshold,
        )
    }

    /// Phase 3's force check of a pair, or why it cannot be made.
    fn force(&self, p: &proto::Proximity) -> Result<schemas::hazard::ForceCheck, String> {
        let Some(bodies) = self.bodies else {
            return Err("the pipeline has no pose stage".into());
        };
        let at = |id: u32| {
            self.placed
                .iter()
                .find(|o| o.track_id == id)
                .map(|o| o.position)
        };
        let (Some(worker), Some(robot)) = (at(p.worker_track_id), at(p.machine_track_id)) else {
            return Err("the pair is not on the ground".into());
        };
        let body = || {
            bodies
                .get(&p.worker_track_id)
                .cloned()
                .unwrap_or_else(|| Err("no pose for this worker".into()))
                .map_err(|why| format!("no 3D pose: {why}"))
        };
        let unlisted = || "the nearest body region is not in the ISO/TS 15066 table".to_string();
        if let Some(state) = self.reporting(robot) {
            return pose::force_from_telemetry(&body()?, state).ok_or_else(unlisted);
        }
        let params = self.site.robots.get(&p.machine_class).ok_or_else(|| {
            format!(
                "unknown: no telemetry, and the site file gives no robot parameters for class {:?}",
                p.machine_class
            )
        })?;
        pose::force_check(&body()?, worker, robot, params).ok_or_else(unlisted)
    }

    /// The telemetry of the robot standing at `at`: the nearest reporting base within 1.5 m.
    fn reporting(&self, at: (f64, f64)) -> Option<&proto::RobotState> {
        self.telemetry
            .iter()
            .filter_map(|s| {
                let b = s.base.as_ref()?;
                let d = ((b.x - at.0).powi(2) + (b.y - at.1).powi(2)).sqrt();
                (d <= 1.5).then_some((d, s))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, s)| s)
    }
}

/// The records of a frame that did not decode: empty, each stage saying why.
fn failed_frame(fr: FrameRef, why: String) -> FrameOutput {
    FrameOutput {
        objects: proto::FrameObjects {
            frame: Some(fr.clone()),
            objects: Vec::new(),
        },
        rectification: proto::Rectification {
            frame: Some(fr.clone()),
            status: Status::Failed as i32,
            reason: format!("frame failed: {why}"),
            ..Default::default()
        },
        proximities: proto::FrameProximities {
            frame: Some(fr.clone()),
            pairs: Vec::new(),
        },
        verdicts: proto::FrameVerdicts {
            frame: Some(fr),
            verdicts: Vec::new(),
        },
        trajectories: None,
        relations: None,
        poses: None,
        failure: why,
        homography: None,
    }
}

/// Each tracked object's record, and those that proximity can use (placed on the ground,
/// tracked, of a class the site knows).
fn localize_all(
    site: &Site,
    tracked: &[Tracked],
    classes: &[String],
    h: Option<&H3>,
) -> (Vec<proto::DetectedObject>, Vec<Placed>) {
    let mut objects = Vec::new();
    let mut placed = Vec::new();
    for t in tracked {
        let d = &t.detection;
        let class = classes.get(d.class_id).cloned().unwrap_or_default();
        let gp = localize::ground_contact(&d.bbox);
        let world = h.and_then(|h| localize::to_ground(h, gp));
        if let (Some(pos), Some((kind, radius)), true) =
            (world, site.classes.get(&class), t.track_id != 0)
        {
            placed.push(Placed {
                track_id: t.track_id,
                class_name: class.clone(),
                kind: kind.clone(),
                action_radius_m: *radius,
                position: pos,
            });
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
    (objects, placed)
}

/// The rectify stage's record of a frame: always written, with why when there is no homography.
fn rectify(
    mat: &opencv::core::Mat,
    tracked: &[Tracked],
    classes: &[String],
    cam: &mut Camera,
    fr: &FrameRef,
) -> opencv::Result<proto::Rectification> {
    let mut r = proto::Rectification {
        frame: Some(fr.clone()),
        ..Default::default()
    };
    let rectifier = match &mut cam.ground {
        Ground::Unavailable(why) => {
            r.status = Status::NoReference as i32;
            r.reason = format!("{why}; localization skipped");
            return Ok(r);
        }
        Ground::Calibrated(h) => {
            r.status = Status::Calibrated as i32;
            r.reason = format!("calibrated homography of camera {}", fr.camera);
            r.image_to_ground = Some(proto::Homography { h: h.to_vec() });
            return Ok(r);
        }
        Ground::Reference(rectifier) => rectifier,
    };
    r.reference_object = cam.reference_class.clone();
    let reference = tracked
        .iter()
        .filter(|t| {
            classes.get(t.detection.class_id).map(String::as_str)
                == Some(r.reference_object.as_str())
        })
        .max_by(|a, b| a.detection.score.total_cmp(&b.detection.score))
        .map(|t| t.detection.bbox);
    let e = rectifier.estimate(mat, reference, fr.frame_index as u64)?;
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

/// Writes the frame's records, overlay and scene, all stamped with the frame's time.
pub(crate) fn write(
    w: &mut LayerWriter,
    cam: &str,
    ts: u64,
    out: &FrameOutput,
) -> Result<(), WriteError> {
    let ch = w.sitecap_channel::<proto::FrameObjects>(&topics::run_objects(cam))?;
    w.write_sitecap(ch, ts, &out.objects)?;
    let ch = w.sitecap_channel::<proto::Rectification>(&topics::run_rectification(cam))?;
    w.write_sitecap(ch, ts, &out.rectification)?;
    let ch = w.sitecap_channel::<proto::FrameProximities>(&topics::run_proximities(cam))?;
    w.write_sitecap(ch, ts, &out.proximities)?;
    let ch = w.sitecap_channel::<proto::FrameVerdicts>(&topics::run_verdicts(cam))?;
    w.write_sitecap(ch, ts, &out.verdicts)?;
    if let Some(r) = &out.relations {
        let ch = w.sitecap_channel::<proto::FrameRelations>(&topics::run_relations(cam))?;
        w.write_sitecap(ch, ts, r)?;
    }
    if let Some(t) = &out.trajectories {
        let ch = w.sitecap_channel::<proto::FrameTrajectories>(&topics::run_trajectories(cam))?;
        w.write_sitecap(ch, ts, t)?;
    }
    if let Some(p) = &out.poses {
        let ch = w.sitecap_channel::<proto::FramePoses>(&topics::run_poses(cam))?;
        w.write_sitecap(ch, ts, p)?;
    }
    if !out.failure.is_empty() {
        let ch = w.sitecap_channel::<proto::FrameFailure>(&topics::run_failures(cam))?;
        w.write_sitecap(
            ch,
            ts,
            &proto::FrameFailure {
                frame: out.objects.frame.clone(),
                stage: "decode".into(),
                reason: out.failure.clone(),
            },
        )?;
    }
    let mut scratch = Vec::new();
    let annotations = overlay::image_annotations(ts, out);
    let ch =
        w.foxglove_channel::<schemas::foxglove_types::ImageAnnotations>(&topics::run_overlay(cam))?;
    w.write_foxglove(ch, ts, &annotations, &mut scratch)?;
    let scene = overlay::scene_update(cam, ts, out);
    let ch = w.foxglove_channel::<schemas::foxglove_types::SceneUpdate>(&topics::run_scene(cam))?;
    w.write_foxglove(ch, ts, &scene, &mut scratch)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::Detection;
    use crate::engine::{Decoded, StageTimes};
    use opencv::core::{Mat, Scalar, CV_8UC3};
    use schemas::proto::HazardLevel;

    const CLASSES: [&str; 3] = ["worker", "excavator", "footing"];

    fn site(reference_width_m: f64, calibrated: Option<H3>) -> Site {
        Site {
            classes: [
                ("worker".to_string(), ("worker".to_string(), 2.0)),
                ("excavator".to_string(), ("machine".to_string(), 12.1)),
            ]
            .into(),
            buffer_m: 1.0,
            reference_width_m,
            calibrated: calibrated
                .map(|h| [("cam".to_string(), h)].into())
                .unwrap_or_default(),
            intrinsics: BTreeMap::new(),
            robots: BTreeMap::new(),
        }
    }

    fn pipeline(source: HomographySource) -> LoadedPipeline {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/pipeline-v1.toml");
        let mut p = LoadedPipeline::load(&path).expect("the example pipeline");
        p.pipeline.rectify.source = source;
        p
    }

    /// One frame with a worker 100 px left of an excavator, ground points on one image row.
    fn frame(site: &Site, cam: &mut Camera) -> FrameOutput {
        let mat =
            Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(90.0)).expect("mat");
        let det = |class_id, x| Detection {
            bbox: [x, 100.0, 40.0, 100.0],
            class_id,
            score: 0.9,
        };
        let classes: Vec<String> = CLASSES.iter().map(|c| c.to_string()).collect();
        let fr = FrameRef {
            camera: "cam".into(),
            timestamp_ns: 1,
            frame_index: 0,
        };
        let d = Decoded::Ok {
            mat,
            detections: vec![det(0, 100.0), det(1, 200.0)],
        };
        run(
            site,
            cam,
            &classes,
            fr,
            d,
            Truth::default(),
            &mut Models::default(),
            &mut StageTimes::default(),
        )
        .expect("stages")
    }

    #[test]
    fn a_session_without_a_reference_object_skips_localization_with_the_reason() {
        let s = site(0.0, None);
        let mut cam = Camera::new(
            &pipeline(HomographySource::Reference),
            &s,
            "cam",
            &Models::default(),
        );
        let out = frame(&s, &mut cam);
        assert_eq!(out.rectification.status, Status::NoReference as i32);
        assert!(
            out.rectification
                .reason
                .contains("names no reference object; localization skipped"),
            "{}",
            out.rectification.reason
        );
        assert_eq!(
            out.objects.objects.len(),
            2,
            "detections are still recorded"
        );
        assert!(out.objects.objects.iter().all(|o| !o.has_world_position));
        assert!(out.proximities.pairs.is_empty() && out.verdicts.verdicts.is_empty());
    }

    #[test]
    fn a_calibrated_camera_localizes_every_frame() {
        // 5 cm per pixel: the ground points 100 px apart are 5 m apart.
        let h: H3 = [0.05, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0];
        let s = site(0.0, Some(h));
        let mut cam = Camera::new(
            &pipeline(HomographySource::Calibrated),
            &s,
            "cam",
            &Models::default(),
        );
        let out = frame(&s, &mut cam);
        assert_eq!(out.rectification.status, Status::Calibrated as i32);
        let p = &out.proximities.pairs;
        assert_eq!(p.len(), 1);
        assert!((p[0].distance_m - 5.0).abs() < 1e-9, "{p:?}");
        assert!(
            p[0].inside_zone,
            "5 m is inside the excavator's 13.1 m zone"
        );
        assert_eq!(
            out.verdicts.verdicts[0].level,
            schemas::proto::HazardLevel::Cautious as i32
        );
        // A camera the site file gives no homography: said per frame.
        let mut other = Camera::new(
            &pipeline(HomographySource::Calibrated),
            &s,
            "cam2",
            &Models::default(),
        );
        let out = frame(&s, &mut other);
        assert!(out
            .rectification
            .reason
            .contains("camera cam2 has no calibrated homography"));
    }

    #[test]
    fn phase_three_without_robot_parameters_stays_cautious_and_says_why() {
        let mut s = site(0.0, None);
        s.classes.insert("robot".into(), ("robot".into(), 1.5));
        let placed = [
            Placed {
                track_id: 1,
                class_name: "worker".into(),
                kind: "worker".into(),
                action_radius_m: 2.0,
                position: (1.0, 0.0),
            },
            Placed {
                track_id: 2,
                class_name: "robot".into(),
                kind: "robot".into(),
                action_radius_m: 1.5,
                position: (0.0, 0.0),
            },
        ];
        let pairs = localize::proximities(&placed, s.buffer_m);
        let related = [proto::Relation {
            subject_track_id: 1,
            object_track_id: 2,
            p_coworking: 0.9,
            ..Default::default()
        }];
        let mut body = [[1.0, 0.0, 0.0]; pose::JOINTS];
        body[10][2] = 1.7;
        let bodies: Bodies = [(1, Ok(body))].into();
        let verdict = VerdictConfig::default();
        let decide = |site: &Site| {
            Facts {
                site,
                placed: &placed,
                predicted: &[],
                related: &related,
                bodies: Some(&bodies),
                verdict: &verdict,
                telemetry: &[],
            }
            .decide(&pairs[0])
        };
        let v = decide(&s);
        assert_eq!((v.level, v.phase), (HazardLevel::Cautious as i32, 3));
        assert!(
            v.reason
                .contains("the site file gives no robot parameters for class \"robot\""),
            "{}",
            v.reason
        );
        // With parameters the check is made: 25 kg at 1 m/s against the region at 1.6 m.
        s.robots.insert(
            "robot".into(),
            proto::RobotParameters {
                moving_mass_kg: 25.0,
                payload_kg: 2.0,
                max_speed_m_s: 3.0,
                tool_height_m: 1.6,
                reach_m: 1.0,
            },
        );
        let v = decide(&s);
        assert_eq!(v.phase, 3);
        assert!(!v.body_region.is_empty() && v.force_n > 0.0, "{v:?}");
        let expected = if v.force_n > v.force_limit_n {
            HazardLevel::Hazardous
        } else {
            HazardLevel::Cautious
        };
        assert_eq!(v.level, expected as i32);
    }
}
