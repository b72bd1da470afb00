//! Scoring a run's 2D keypoints (the keypoint stage, `/run/<camera>/keypoints`) against the
//! true keypoints of the annotation layer's poses: PCK@0.1 of the torso and the mean pixel
//! error, per keypoint ([`metrics::keypoints`]).
//!
//! The truth is the simulator's skeleton projected into the frame, in Human3.6M order. A
//! COCO-17 model's twelve limb keypoints (shoulders, elbows, wrists, hips, knees, ankles)
//! are the Human3.6M joints of the same name and are scored; its five face points have no
//! true counterpart in the layer and are not. A run worker is matched to a true person
//! through the frame's box matching ([`crate::join::truth_ids`]), the same matching every
//! other per-object score uses.

use crate::error::{Error, Result};
use crate::join::truth_ids;
use annotate::{Annotations, FrameAnnotations};
use metrics::keypoints::{KeypointState, Point};
use schemas::proto::{Point2, Pose};
use schemas::skeleton::{COCO_LIMBS, H36M_JOINTS};
use std::collections::BTreeMap;

/// PCK's threshold, in torso lengths.
pub const ALPHA: f64 = 0.1;
/// Human3.6M joints of the torso: left and right shoulder, left and right hip.
const TORSO: [usize; 4] = [11, 14, 4, 1];
/// Joints of a true pose (Human3.6M's 17).
const JOINTS: usize = 17;

/// The scored keypoints of a keypoint order: (index in the run's order, Human3.6M joint,
/// name). None for an order that cannot be scored against the truth.
fn scored_keypoints(order: &str) -> Option<Vec<(usize, usize, &'static str)>> {
    let named = |(k, j): (usize, usize)| (k, j, H36M_JOINTS[j]);
    match order {
        "coco17" => Some(COCO_LIMBS.into_iter().map(named).collect()),
        "h36m17" => Some((0..JOINTS).map(|j| named((j, j))).collect()),
        _ => None,
    }
}

fn finite(p: Option<&Point2>) -> Point {
    p.filter(|p| p.x.is_finite() && p.y.is_finite())
        .map(|p| [p.x, p.y])
}

/// The torso length of a true pose in pixels: shoulder midpoint to hip midpoint.
fn torso_px(truth: &Pose) -> Option<f64> {
    let [ls, rs, lh, rh] = TORSO.map(|j| finite(truth.keypoints_2d.get(j)));
    let mid = |a: Point, b: Point| Some([(a?[0] + b?[0]) / 2.0, (a?[1] + b?[1]) / 2.0]);
    let (s, h) = (mid(ls, rs)?, mid(lh, rh)?);
    let d = ((s[0] - h[0]).powi(2) + (s[1] - h[1]).powi(2)).sqrt();
    (d > 0.0).then_some(d)
}

/// The keypoint state of one run, or None when the run has no keypoint stage.
pub fn score(run: &Annotations, gt: &Annotations) -> Result<Option<KeypointState>> {
    let mut state: Option<(String, KeypointState)> = None;
    for (key, r) in &run.frames {
        let (Some(k), Some(g)) = (&r.keypoints, gt.frames.get(key)) else {
            continue;
        };
        let slots = scored_keypoints(&k.order).ok_or_else(|| {
            Error::Input(format!(
                "keypoints of order {:?} (model {}) cannot be scored against the truth's Human3.6M joints",
                k.order, k.model
            ))
        })?;
        let (order, mut st) = match state.take() {
            Some(s) => s,
            None => {
                let names: Vec<&str> = slots.iter().map(|s| s.2).collect();
                (k.order.clone(), KeypointState::new(ALPHA, &names)?)
            }
        };
        if order != k.order {
            return Err(Error::Input(format!(
                "a run with keypoints in two orders ({order} and {})",
                k.order
            )));
        }
        score_frame(&mut st, &slots, k, g, r)?;
        state = Some((order, st));
    }
    Ok(state.map(|(_, s)| s))
}

/// Scores every true pose of one frame against the run worker its box matched.
fn score_frame(
    st: &mut KeypointState,
    slots: &[(usize, usize, &str)],
    k: &schemas::proto::FrameKeypoints,
    g: &FrameAnnotations,
    r: &FrameAnnotations,
) -> Result<()> {
    let to_truth = truth_ids(g, r);
    let by_truth: BTreeMap<u32, &schemas::proto::WorkerKeypoints> = k
        .workers
        .iter()
        .filter(|w| !w.keypoints.is_empty())
        .filter_map(|w| Some((*to_truth.get(&w.track_id)?, w)))
        .collect();
    for truth in g.poses.iter().filter(|p| p.keypoints_2d.len() == JOINTS) {
        let Some(torso) = torso_px(truth) else {
            continue;
        };
        let Some(w) = by_truth.get(&truth.track_id) else {
            st.add_missed();
            continue;
        };
        let pred: Vec<Point> = slots
            .iter()
            .map(|(i, _, _)| finite(w.keypoints.get(*i)))
            .collect();
        let truth_points: Vec<Point> = slots
            .iter()
            .map(|(_, j, _)| finite(truth.keypoints_2d.get(*j)))
            .collect();
        st.add_person(&pred, &truth_points, torso)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::proto::{Box2D, DetectedObject, FrameKeypoints, WorkerKeypoints};

    fn worker(track_id: u32) -> DetectedObject {
        DetectedObject {
            track_id,
            class_name: "worker".into(),
            score: 0.9,
            r#box: Some(Box2D {
                x: 100.0,
                y: 100.0,
                width: 50.0,
                height: 120.0,
            }),
            ..Default::default()
        }
    }

    /// A true pose whose joint j stands at (200 + j, 100 + 10 j): the shoulders (11, 14)
    /// and hips (4, 1) put the torso at (10, 100), 100.5 px.
    fn true_pose(track_id: u32) -> Pose {
        Pose {
            track_id,
            keypoints_2d: (0..JOINTS)
                .map(|j| Point2 {
                    x: 200.0 + j as f64,
                    y: 100.0 + 10.0 * j as f64,
                })
                .collect(),
            ..Default::default()
        }
    }

    /// COCO keypoints at the truth's limb joints, shifted by `dx` px.
    fn coco_keypoints(truth: &Pose, dx: f64) -> Vec<Point2> {
        let slots = scored_keypoints("coco17").unwrap();
        (0..17)
            .map(|i| match slots.iter().find(|s| s.0 == i) {
                Some((_, j, _)) => Point2 {
                    x: truth.keypoints_2d[*j].x + dx,
                    y: truth.keypoints_2d[*j].y,
                },
                None => Point2 { x: 0.0, y: 0.0 },
            })
            .collect()
    }

    fn layers(dx: f64, run_track: u32) -> (Annotations, Annotations) {
        let (mut run, mut gt) = (Annotations::default(), Annotations::default());
        let g = gt.frame("cam", 0, 0);
        g.objects.push(worker(7));
        g.objects.push(DetectedObject {
            r#box: Some(Box2D {
                x: 400.0,
                y: 100.0,
                width: 50.0,
                height: 120.0,
            }),
            ..worker(8)
        });
        g.poses.push(true_pose(7));
        g.poses.push(true_pose(8));
        let r = run.frame("cam", 0, 0);
        r.objects.push(worker(run_track));
        r.keypoints = Some(FrameKeypoints {
            order: "coco17".into(),
            model: "kp@v1".into(),
            workers: vec![WorkerKeypoints {
                track_id: run_track,
                keypoints: coco_keypoints(&true_pose(7), dx),
                ..Default::default()
            }],
            ..Default::default()
        });
        (run, gt)
    }

    #[test]
    fn limb_keypoints_score_against_the_matched_true_pose() {
        let torso = torso_px(&true_pose(7)).unwrap();
        assert_eq!(torso, 10_100f64.sqrt());
        // 5 px off is within 0.1 of a 100.5 px torso; worker 8 has no keypoints: missed.
        let (run, gt) = layers(5.0, 3);
        let s = score(&run, &gt).unwrap().unwrap().summarize();
        assert_eq!((s.people, s.missed, s.per_keypoint.len()), (1, 1, 12));
        assert_eq!((s.pck, s.pixel_error_px), (Some(1.0), Some(5.0)));
        let (run, gt) = layers(10.1, 3);
        assert_eq!(
            score(&run, &gt).unwrap().unwrap().summarize().pck,
            Some(0.0)
        );
        assert_eq!(
            score(&gt, &gt).unwrap(),
            None,
            "no keypoint stage, no state"
        );
    }

    #[test]
    fn an_order_without_true_counterparts_is_refused_by_name() {
        let (mut run, gt) = layers(0.0, 3);
        if let Some(k) = run.frames.values_mut().next().unwrap().keypoints.as_mut() {
            k.order = "mpii16".into();
        }
        let e = score(&run, &gt).unwrap_err().to_string();
        assert!(e.contains("mpii16") && e.contains("kp@v1"), "{e}");
    }
}
