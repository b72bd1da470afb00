//! The keypoint stage: the keypoint model's people of the frame (found in the engine's
//! stateless part) matched to the tracked workers by box overlap, each worker's 2D
//! keypoints recorded with their scores, or why it has none usable.

use crate::frame::FrameContext;
use crate::keypoints::{self, Person};
use crate::pipeline::KeypointsConfig;
use crate::stage::{Stage, StageError};
use schemas::proto::{self, Box2D, Point2, WorkerKeypoints};

pub struct Keypoints {
    model: String,
    order: String,
    config: KeypointsConfig,
}

impl Keypoints {
    pub fn new(model: String, order: String, config: &KeypointsConfig) -> Keypoints {
        Keypoints {
            model,
            order,
            config: config.clone(),
        }
    }
}

impl Stage for Keypoints {
    fn name(&self) -> &'static str {
        "keypoints"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let people = ctx.people.take().unwrap_or_default();
        let workers = tracked_workers(ctx);
        let matched = keypoints::match_people(&workers, &people, self.config.match_iou);
        let records = workers
            .iter()
            .map(|(id, _)| {
                let person = matched.iter().find(|(m, _)| m == id).map(|(_, p)| *p);
                self.record(*id, person)
            })
            .collect();
        ctx.keypoints = Some(proto::FrameKeypoints {
            frame: Some(ctx.frame.clone()),
            model: self.model.clone(),
            order: self.order.clone(),
            workers: records,
        });
        Ok(())
    }
}

impl Keypoints {
    fn record(&self, track_id: u32, person: Option<&Person>) -> WorkerKeypoints {
        let Some(p) = person else {
            return WorkerKeypoints {
                track_id,
                reason: format!(
                    "no person of the keypoint model overlaps this worker's box (IoU at least {})",
                    self.config.match_iou
                ),
                ..Default::default()
            };
        };
        let visible_at = self.config.visible_threshold;
        let visible = p.keypoints.iter().filter(|k| k[2] >= visible_at).count();
        let hips_seen = self.order != "coco17"
            || [11, 12]
                .iter()
                .all(|&i| p.keypoints.get(i).is_some_and(|k| k[2] >= visible_at));
        let reason = if visible < self.config.min_visible {
            format!(
                "only {visible} of {} keypoints visible (score at least {visible_at}; {} needed)",
                p.keypoints.len(),
                self.config.min_visible
            )
        } else if !hips_seen {
            "a hip keypoint is not visible (the lifter's root)".to_string()
        } else {
            String::new()
        };
        WorkerKeypoints {
            track_id,
            r#box: Some(Box2D {
                x: p.bbox[0],
                y: p.bbox[1],
                width: p.bbox[2],
                height: p.bbox[3],
            }),
            score: p.score,
            keypoints: p
                .keypoints
                .iter()
                .map(|k| Point2 { x: k[0], y: k[1] })
                .collect(),
            scores: p.keypoints.iter().map(|k| k[2]).collect(),
            visible: visible as u32,
            reason,
        }
    }
}

/// The (track id, box) of every tracked object whose class is a worker.
fn tracked_workers(ctx: &FrameContext<'_>) -> Vec<(u32, [f64; 4])> {
    let is_worker = |class: &str| {
        ctx.site
            .classes
            .get(class)
            .is_some_and(|(kind, _)| kind == "worker")
    };
    let mut out: Vec<(u32, [f64; 4])> = ctx
        .objects
        .iter()
        .filter(|o| o.track_id != 0 && is_worker(&o.class_name))
        .filter_map(|o| {
            let b = o.r#box.as_ref()?;
            Some((o.track_id, [b.x, b.y, b.width, b.height]))
        })
        .collect();
    out.sort_by_key(|(id, _)| *id);
    out
}

/// A worker's usable keypoints for the lifter: visible ones as they are, the others NaN
/// (the lifter's normalization says what becomes of them).
pub fn usable(w: &WorkerKeypoints, visible_at: f64) -> Option<crate::pose::Keypoints> {
    if !w.reason.is_empty() || w.keypoints.len() != crate::pose::JOINTS {
        return None;
    }
    let mut k = [[f64::NAN; 2]; crate::pose::JOINTS];
    for (i, (p, s)) in w.keypoints.iter().zip(&w.scores).enumerate() {
        if *s >= visible_at {
            k[i] = [p.x, p.y];
        }
    }
    Some(k)
}
