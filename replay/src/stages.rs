//! The stateful stages of a frame, in file order: track, rectify (or the camera's calibrated
//! homography), localize, proximity and the phase-1 verdict; then every stage's record, the
//! Foxglove overlay and the ground-plane scene written for the frame. A frame that did not
//! decode still gets every record, each saying so, so no frame is ever silently absent.

use crate::engine::{Decoded, StageTimes};
use crate::localize::{self, Placed};
use crate::overlay;
use crate::pipeline::{HomographySource, LoadedPipeline};
use crate::predict::{self, PredictParams, Predictor};
use crate::rectify::{Outcome, Rectifier, RectifyParams, H3};
use crate::relate::{Boxes, RelateError, Relater};
use crate::track::{TrackParams, Tracked, Tracker};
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
        }
    }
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
}

impl Camera {
    pub fn new(p: &LoadedPipeline, s: &Site, camera: &str) -> Camera {
        let t = &p.pipeline.track;
        let r = &p.pipeline.rectify;
        let ground = match (r.enabled, r.source) {
            (false, _) => Ground::Unavailable("rectification is off in the pipeline".into()),
            (true, HomographySource::Calibrated) => match s.calibrated.get(camera) {
                Some(h) => Ground::Calibrated(*h),
                None => Ground::Unavailable(format!(
                    "camera {camera} has no calibrated homography in the session's site file"
                )),
            },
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
                Predictor::new(PredictParams {
                    observe_s: pr.observe_s,
                    horizon_s: pr.horizon_s,
                    step_s: pr.step_s,
                })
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
    /// Why the frame has no detections at all (it did not decode), else empty.
    pub failure: String,
    pub homography: Option<H3>,
}

/// Runs the stateful stages over one frame.
pub(crate) fn run(
    site: &Site,
    cam: &mut Camera,
    classes: &[String],
    fr: FrameRef,
    decoded: Decoded,
    relater: Option<&mut Relater>,
    times: &mut StageTimes,
) -> Result<FrameOutput, StageError> {
    let (mat, detections) = match decoded {
        Decoded::Ok { mat, detections } => (mat, detections),
        Decoded::Failed(why) => return Ok(failed_frame(fr, why)),
    };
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
    let rect = rectify(&mat, &tracked, classes, cam, &fr)?;
    times.rectify_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let h = rect
        .image_to_ground
        .as_ref()
        .and_then(|h| <[f64; 9]>::try_from(h.h.clone()).ok());
    let (objects, placed) = localize_all(site, &tracked, classes, h.as_ref());
    let pairs = localize::proximities(&placed, site.buffer_m);
    times.localize_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let trajectories = cam.predictor.as_mut().map(|pr| {
        let agents = pr.step(fr.timestamp_ns, &placed);
        let predicted = predict::proximities(&placed, &agents, site.buffer_m, pr.params.step_s);
        proto::FrameTrajectories {
            frame: Some(fr.clone()),
            agents,
            proximities: predicted,
        }
    });
    times.predict_s += started.elapsed().as_secs_f64();
    let started = Instant::now();
    let frame_no = cam.frames;
    cam.frames += 1;
    let tracked_boxes: Vec<(u32, [f64; 4])> = tracked
        .iter()
        .filter(|t| t.track_id != 0)
        .map(|t| (t.track_id, t.detection.bbox))
        .collect();
    cam.boxes.step(frame_no, &tracked_boxes);
    let relations = match relater {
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
    let verdicts = if trajectories.is_none() && relations.is_none() {
        pairs.iter().map(localize::phase1_verdict).collect()
    } else {
        let predicted = trajectories
            .as_ref()
            .map_or(&[][..], |t| &t.proximities[..]);
        let related = relations.as_ref().map_or(&[][..], |r| &r.relations[..]);
        pairs
            .iter()
            .map(|p| decide(p, predicted, related))
            .collect()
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
        failure: String::new(),
        homography: h,
    })
}

/// The roadmap's verdict of a pair with its predicted distances and its relation (where
/// the pipeline has those stages; no pose stage yet, so a co-working pair inside the zone
/// stays cautious, "contact force unknown").
fn decide(
    p: &proto::Proximity,
    predicted: &[proto::PredictedProximity],
    related: &[proto::Relation],
) -> proto::Verdict {
    let relation = related.iter().find(|r| {
        r.subject_track_id == p.worker_track_id && r.object_track_id == p.machine_track_id
    });
    let pred = predicted.iter().find(|q| {
        q.worker_track_id == p.worker_track_id && q.machine_track_id == p.machine_track_id
    });
    schemas::hazard::decide(&schemas::hazard::PairFacts {
        worker_track_id: p.worker_track_id,
        machine_track_id: p.machine_track_id,
        machine_class: p.machine_class.clone(),
        distance_m: p.distance_m,
        zone_radius_m: p.zone_radius_m,
        predicted_min_distance_m: pred.map(|q| q.min_distance_m),
        time_to_entry_s: pred.map(|q| q.time_to_entry_s).filter(|t| *t >= 0.0),
        p_coworking: relation.map(|r| r.p_coworking),
        force: None,
    })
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
        run(site, cam, &classes, fr, d, None, &mut StageTimes::default()).expect("stages")
    }

    #[test]
    fn a_session_without_a_reference_object_skips_localization_with_the_reason() {
        let s = site(0.0, None);
        let mut cam = Camera::new(&pipeline(HomographySource::Reference), &s, "cam");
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
        let mut cam = Camera::new(&pipeline(HomographySource::Calibrated), &s, "cam");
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
        let mut other = Camera::new(&pipeline(HomographySource::Calibrated), &s, "cam2");
        let out = frame(&s, &mut other);
        assert!(out
            .rectification
            .reason
            .contains("camera cam2 has no calibrated homography"));
    }
}
