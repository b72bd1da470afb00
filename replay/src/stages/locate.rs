//! The stages that put a frame's objects on the ground: track (detections to tracks),
//! rectify (the frame's image-to-ground homography: the reference object in view, or the
//! camera's calibrated one), and localize with proximity (each object's ground contact
//! through the homography, every worker–machine distance and zone). With true tracks
//! (`replay --tracks-from`) one stage takes the annotation layer's objects instead.

use crate::annotations::TrueFrame;
use crate::footprint::{self, Camera};
use crate::frame::{FrameContext, Site};
use crate::localize::{self, Placed};
use crate::pipeline::{
    GroundPoint, HomographySource, LoadedPipeline, LocalizeConfig, RectifyConfig, TrackConfig,
};
use crate::rectify::{Outcome, Rectifier, RectifyParams};
use crate::stage::{Stage, StageError};
use crate::track::{TrackParams, Tracked, Tracker};
use opencv::prelude::MatTraitConst;
use schemas::geometry::H3;
use schemas::proto::{self, rectification::Status, Box2D, FrameRef, Point2, Point3};
use std::collections::BTreeMap;

/// Detections to tracks, one tracker per camera; with tracking off every detection keeps
/// track id 0 (and so takes no part in proximity).
pub struct Track {
    config: TrackConfig,
    trackers: BTreeMap<String, Tracker>,
}

impl Track {
    pub fn new(p: &LoadedPipeline) -> Track {
        Track {
            config: p.pipeline.track.clone(),
            trackers: BTreeMap::new(),
        }
    }
}

impl Stage for Track {
    fn name(&self) -> &'static str {
        "track"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let detections = std::mem::take(&mut ctx.detections);
        ctx.tracked = if self.config.enabled {
            let t = &self.config;
            let tracker = self
                .trackers
                .entry(ctx.frame.camera.clone())
                .or_insert_with(|| {
                    Tracker::new(TrackParams {
                        iou_threshold: t.iou_threshold,
                        max_misses: t.max_misses,
                        ..TrackParams::default()
                    })
                });
            tracker.step(&detections)
        } else {
            detections
                .into_iter()
                .map(|d| Tracked {
                    track_id: 0,
                    detection: d,
                })
                .collect()
        };
        Ok(())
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

impl Ground {
    /// The source the pipeline asks for on `camera`, as far as the site allows.
    fn of(r: &RectifyConfig, s: &Site, camera: &str) -> Ground {
        let source = match r.source {
            HomographySource::Auto if s.calibrated.contains_key(camera) => {
                HomographySource::Calibrated
            }
            HomographySource::Auto => HomographySource::Reference,
            other => other,
        };
        match (r.enabled, source) {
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
        }
    }
}

/// The rectify stage's record of every frame: always written, with why when there is no
/// homography. Each camera's source is chosen at its first frame.
pub struct Rectify {
    config: RectifyConfig,
    grounds: BTreeMap<String, Ground>,
}

impl Rectify {
    pub fn new(p: &LoadedPipeline) -> Rectify {
        Rectify {
            config: p.pipeline.rectify.clone(),
            grounds: BTreeMap::new(),
        }
    }
}

impl Stage for Rectify {
    fn name(&self) -> &'static str {
        "rectify"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let camera = &ctx.frame.camera;
        let ground = self
            .grounds
            .entry(camera.clone())
            .or_insert_with(|| Ground::of(&self.config, ctx.site, camera));
        let reference_class = self.config.reference_class.as_str();
        let r = rectify(ctx, ground, reference_class)?;
        ctx.homography = homography_of(&r);
        ctx.rectification = r;
        Ok(())
    }
}

fn homography_of(r: &proto::Rectification) -> Option<H3> {
    r.image_to_ground
        .as_ref()
        .and_then(|h| <[f64; 9]>::try_from(h.h.clone()).ok())
}

fn rectify(
    ctx: &FrameContext<'_>,
    ground: &mut Ground,
    reference_class: &str,
) -> opencv::Result<proto::Rectification> {
    let fr = &ctx.frame;
    let mut r = proto::Rectification {
        frame: Some(fr.clone()),
        ..Default::default()
    };
    let rectifier = match ground {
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
    r.reference_object = reference_class.to_string();
    let reference = ctx
        .tracked
        .iter()
        .filter(|t| {
            ctx.classes.get(t.detection.class_id).map(String::as_str)
                == Some(r.reference_object.as_str())
        })
        .max_by(|a, b| a.detection.score.total_cmp(&b.detection.score))
        .map(|t| t.detection.bbox);
    let e = rectifier.estimate(ctx.image, reference, fr.frame_index as u64)?;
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

/// Each tracked object's record and ground position, and every worker–machine pair.
pub struct Localize {
    config: LocalizeConfig,
    /// Footprint centres: each camera's focal lengths so far, sorted (their median is the
    /// frame's; one frame's reference homography is too noisy to give it alone).
    focals: BTreeMap<String, Vec<f64>>,
}

impl Localize {
    pub fn new(p: &LoadedPipeline) -> Localize {
        Localize {
            config: p.pipeline.localize.clone(),
            focals: BTreeMap::new(),
        }
    }

    /// The frame's camera, where the pipeline places footprint centres and one is known.
    fn camera(&mut self, ctx: &FrameContext<'_>) -> Option<Camera> {
        if self.config.ground_point != GroundPoint::FootprintCentre {
            return None;
        }
        let h = ctx.homography.as_ref()?;
        let (w, hh) = (ctx.image.cols() as f64, ctx.image.rows() as f64);
        let pool = self.focals.entry(ctx.frame.camera.clone()).or_default();
        if let Some(f) = Camera::focal_of(h, w, hh) {
            let at = pool.partition_point(|x| *x < f);
            pool.insert(at, f);
        }
        let focal = *pool.get(pool.len() / 2)?;
        Camera::from_homography(h, w, hh, focal)
    }
}

impl Stage for Localize {
    fn name(&self) -> &'static str {
        "localize"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let ground = Grounding {
            h: ctx.homography.as_ref(),
            camera: self.camera(ctx),
            sizes: &self.config.size_m,
            image: (ctx.image.cols() as f64, ctx.image.rows() as f64),
        };
        let (objects, placed) = localize_all(ctx.site, &ctx.tracked, ctx.classes, &ground);
        ctx.boxes = ctx
            .tracked
            .iter()
            .map(|t| (t.track_id, t.detection.bbox))
            .collect();
        ctx.proximities = localize::proximities(&placed, ctx.site.buffer_m);
        ctx.objects = objects;
        ctx.placed = placed;
        Ok(())
    }
}

/// Each tracked object's record, and those that proximity can use (placed on the ground,
/// tracked, of a class the site knows).
fn localize_all(
    site: &Site,
    tracked: &[Tracked],
    classes: &[String],
    ground: &Grounding<'_>,
) -> (Vec<proto::DetectedObject>, Vec<Placed>) {
    let mut objects = Vec::new();
    let mut placed = Vec::new();
    for t in tracked {
        let d = &t.detection;
        let class = classes.get(d.class_id).cloned().unwrap_or_default();
        let world = ground.position(&class, &d.bbox);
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
        objects.push(object_record(
            &d.bbox,
            class,
            d.class_id as u32,
            d.score,
            t.track_id,
            world,
        ));
    }
    (objects, placed)
}

/// How a frame's boxes go onto the ground: the bottom centre through the homography, or
/// (`ground_point = "footprint-centre"`) the centre of the class's box fitted to the
/// detection through the camera recovered from the homography.
struct Grounding<'a> {
    h: Option<&'a H3>,
    camera: Option<Camera>,
    sizes: &'a BTreeMap<String, [f64; 3]>,
    image: (f64, f64),
}

impl Grounding<'_> {
    fn position(&self, class: &str, bbox: &[f64; 4]) -> Option<(f64, f64)> {
        let bottom = localize::to_ground(self.h?, localize::ground_contact(bbox))?;
        let (Some(cam), Some(size)) = (self.camera.as_ref(), self.sizes.get(class)) else {
            return Some(bottom);
        };
        footprint::ground_centre(cam, *size, bbox, self.image, bottom).or(Some(bottom))
    }
}

/// An object's record: its box, class, score and track, its ground contact pixel and, where
/// it is known, its position on the ground.
fn object_record(
    bbox: &[f64; 4],
    class_name: String,
    class_id: u32,
    score: f64,
    track_id: u32,
    world: Option<(f64, f64)>,
) -> proto::DetectedObject {
    let gp = localize::ground_contact(bbox);
    proto::DetectedObject {
        r#box: Some(Box2D {
            x: bbox[0],
            y: bbox[1],
            width: bbox[2],
            height: bbox[3],
        }),
        class_name,
        class_id,
        score,
        track_id,
        ground_point: Some(Point2 { x: gp.0, y: gp.1 }),
        world_position: world.map(|(x, y)| Point3 { x, y, z: 0.0 }),
        has_world_position: world.is_some(),
        ignore: false,
    }
}

/// Detect, track, rectify and localize replaced by an annotation layer's true tracks:
/// their boxes, track ids and world positions as the layer gives them.
pub struct TrueTracks;

impl Stage for TrueTracks {
    fn name(&self) -> &'static str {
        "localize"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let empty = TrueFrame::default();
        let t = ctx.true_tracks.unwrap_or(&empty);
        let (objects, placed) = localize_truth(ctx.site, t, ctx.classes);
        let rect = from_annotations(ctx.site, &ctx.frame);
        ctx.homography = homography_of(&rect);
        ctx.rectification = rect;
        ctx.boxes = t.objects.iter().map(|o| (o.track_id, o.bbox)).collect();
        ctx.proximities = localize::proximities(&placed, ctx.site.buffer_m);
        ctx.objects = objects;
        ctx.placed = placed;
        Ok(())
    }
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

/// Object records and placed objects from true tracks.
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
        let class_id = classes
            .iter()
            .position(|c| *c == o.class_name)
            .unwrap_or(classes.len()) as u32;
        objects.push(object_record(
            &o.bbox,
            o.class_name.clone(),
            class_id,
            1.0,
            o.track_id,
            o.world,
        ));
    }
    (objects, placed)
}
