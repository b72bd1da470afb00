//! The pose stage: each worker's true 2D keypoints (matched by box overlap), lifted over
//! its recent frames to 3D, and stood on the ground through the camera's axes.

use crate::annotations::TrueFrame;
use crate::frame::{Bodies, FrameContext, Site};
use crate::localize::{self, Placed};
use crate::pose::{self, KeypointHistory, Lifter};
use crate::stage::{Stage, StageError};
use schemas::geometry::{self, H3};
use schemas::proto::{self, FrameRef, Point2, Point3};
use std::collections::BTreeMap;

pub struct Pose {
    lifter: Lifter,
    /// 2D keypoint histories, by camera.
    keypoints: BTreeMap<String, KeypointHistory>,
    /// With the keypoint stage's keypoints (`[pose] keypoints = "model"`): its visibility
    /// threshold; None: the annotation layer's keypoints.
    from_model: Option<f64>,
}

impl Pose {
    pub fn new(lifter: Lifter, from_model: Option<f64>) -> Pose {
        Pose {
            lifter,
            keypoints: BTreeMap::new(),
            from_model,
        }
    }
}

impl Stage for Pose {
    fn name(&self) -> &'static str {
        "pose"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let workers = workers(&ctx.placed, &ctx.tracked_boxes());
        let (matched, unusable) = match (self.from_model, &ctx.keypoints) {
            (Some(at), Some(k)) => from_stage(k, at),
            _ => (match_keypoints(&workers, ctx.true_keypoints), Vec::new()),
        };
        let history = self.keypoints.entry(ctx.frame.camera.clone()).or_default();
        history.step(ctx.decoded_index, self.lifter.window, &matched);
        let (lifted_ids, windows, mut bodies) = windows(history, &workers, &matched, &self.lifter);
        for (id, why) in unusable {
            if let Some(b @ Err(_)) = bodies.get_mut(&id) {
                *b = Err(format!("no usable 2D keypoints: {why}"));
            }
        }
        let lifted = self
            .lifter
            .lift(u64::from(ctx.frame.frame_index), &windows)?;
        let axes = Axes::of(ctx.site, &ctx.frame, ctx.homography.as_ref());
        let mut poses = Vec::new();
        for (id, rel) in lifted_ids.iter().zip(&lifted) {
            let Some(w) = workers.iter().find(|w| w.track_id == *id) else {
                continue;
            };
            bodies.insert(*id, axes.place(w, rel));
            let k2 = matched
                .iter()
                .find(|(m, _)| m == id)
                .map(|(_, k)| *k)
                .unwrap_or([[0.0; 2]; pose::JOINTS]);
            // The keypoint stage's keypoints are on its own topic, in its order.
            let k2 = if self.from_model.is_some() {
                None
            } else {
                Some(&k2)
            };
            poses.push(pose_record(*id, k2, rel));
        }
        ctx.poses = Some(proto::FramePoses {
            frame: Some(ctx.frame.clone()),
            poses,
        });
        ctx.bodies = Some(bodies);
        Ok(())
    }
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

/// The lifter's inputs: the ids of the workers with a full window of keypoints in view and
/// their normalized windows; every other worker has its reason in the bodies.
fn windows(
    history: &KeypointHistory,
    workers: &[Worker],
    matched: &[(u32, pose::Keypoints)],
    lifter: &Lifter,
) -> (Vec<u32>, Vec<Vec<f32>>, Bodies) {
    let window = lifter.window;
    let mut bodies: Bodies = BTreeMap::new();
    let mut windows = Vec::new();
    let mut lifted_ids = Vec::new();
    for w in workers {
        let input = history
            .window(w.track_id, window)
            .filter(|_| matched.iter().any(|(id, _)| *id == w.track_id));
        match input.as_deref().map(|w| lifter.normalize(w)) {
            Some(Some(x)) => {
                windows.push(x);
                lifted_ids.push(w.track_id);
            }
            Some(None) if lifter.order == "coco17" => {
                bodies.insert(
                    w.track_id,
                    Err("2D keypoints without both hips or a height".into()),
                );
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
    (lifted_ids, windows, bodies)
}

/// The camera's intrinsics and the frame's homography, or why a body cannot be stood on the
/// ground this frame.
struct Axes<'a>(Result<(&'a [f64; 4], &'a H3), String>);

impl<'a> Axes<'a> {
    fn of(site: &'a Site, fr: &FrameRef, h: Option<&'a H3>) -> Axes<'a> {
        Axes(match (site.intrinsics.get(&fr.camera), h) {
            (None, _) => Err(format!(
                "camera {} has no intrinsics in the site file",
                fr.camera
            )),
            (_, None) => Err("no homography in this frame".to_string()),
            (Some(k), Some(h)) => Ok((k, h)),
        })
    }

    /// A lifted body (relative joints) stood on the worker's ground position.
    fn place(&self, w: &Worker, rel: &pose::Joints) -> Result<pose::Joints, String> {
        let (k, h) = self.0.clone()?;
        let foot = localize::ground_contact(&w.bbox);
        let g = geometry::invert_towards(h, foot).ok_or("the homography is singular")?;
        let axes = pose::ground_axes(*k, &g)
            .ok_or("the camera's axes do not follow from its homography")?;
        Ok(axes.place(rel, w.ground))
    }
}

fn pose_record(track_id: u32, k2: Option<&pose::Keypoints>, rel: &pose::Joints) -> proto::Pose {
    proto::Pose {
        track_id,
        keypoints_2d: k2
            .into_iter()
            .flatten()
            .map(|p| Point2 { x: p[0], y: p[1] })
            .collect(),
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
    }
}

/// Something per worker, by track id.
type PerWorker<T> = Vec<(u32, T)>;

/// The keypoint stage's usable keypoints of each worker, and why the others have none.
fn from_stage(
    k: &proto::FrameKeypoints,
    visible_at: f64,
) -> (PerWorker<pose::Keypoints>, PerWorker<String>) {
    let (mut usable, mut not) = (Vec::new(), Vec::new());
    for w in &k.workers {
        match super::keypoints::usable(w, visible_at) {
            Some(kp) => usable.push((w.track_id, kp)),
            None if w.reason.is_empty() => not.push((
                w.track_id,
                format!("{} keypoints, not {}", w.keypoints.len(), pose::JOINTS),
            )),
            None => not.push((w.track_id, w.reason.clone())),
        }
    }
    (usable, not)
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
                let iou = geometry::iou(&w.bbox, &o.bbox);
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
