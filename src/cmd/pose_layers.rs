//! Scoring a run's 3D poses (the pose stage) against an annotation layer's: MPJPE and
//! P-MPJPE in mm (seed eq. 5.1), per action. A run pose is matched to the true pose of the
//! same frame whose 2D keypoints it was lifted from (the nearest by mean keypoint distance,
//! within 5 px); both are compared root-relative (pelvis at the origin), in camera axes.

use annotate::Annotations;
use anyhow::Result;
use metrics::pose::{Joint, PoseState, PoseSummary};
use schemas::proto::Pose;
use std::collections::BTreeMap;

/// Mean distance of two poses' 2D keypoints, pixels (infinite when either lacks some).
fn keypoint_distance(a: &Pose, b: &Pose) -> f64 {
    if a.keypoints_2d.len() != b.keypoints_2d.len() || a.keypoints_2d.is_empty() {
        return f64::INFINITY;
    }
    let sum: f64 = a
        .keypoints_2d
        .iter()
        .zip(&b.keypoints_2d)
        .map(|(p, q)| ((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt())
        .sum();
    let d = sum / a.keypoints_2d.len() as f64;
    if d.is_finite() {
        d
    } else {
        f64::INFINITY
    }
}

fn root_relative(p: &Pose) -> Option<Vec<Joint>> {
    let root = p.joints_3d.first()?;
    Some(
        p.joints_3d
            .iter()
            .map(|j| [j.x - root.x, j.y - root.y, j.z - root.z])
            .collect(),
    )
}

/// MPJPE and P-MPJPE of the run's poses, or None when the run has none.
pub fn evaluate(run: &Annotations, gt: &Annotations) -> Result<Option<PoseSummary>> {
    if run.frames.values().all(|f| f.poses.is_empty()) {
        return Ok(None);
    }
    let mut state = PoseState::new(17, 1000.0)?;
    let mut order: BTreeMap<String, i64> = BTreeMap::new();
    for ((cam, ts), r) in &run.frames {
        let index = order.entry(cam.clone()).or_insert(0);
        *index += 1;
        let Some(g) = gt.frames.get(&(cam.clone(), *ts)) else {
            continue;
        };
        for p in r.poses.iter().filter(|p| p.joints_3d.len() == 17) {
            let best = g
                .poses
                .iter()
                .filter(|q| q.joints_3d.len() == 17)
                .map(|q| (keypoint_distance(p, q), q))
                .filter(|(d, _)| *d <= 5.0)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((_, truth)) = best else { continue };
            let (Some(t), Some(pred)) = (root_relative(truth), root_relative(p)) else {
                continue;
            };
            if t.iter().flatten().any(|v| !v.is_finite()) {
                continue;
            }
            let action = if truth.action.is_empty() {
                "unknown"
            } else {
                truth.action.as_str()
            };
            let sequence = format!("{cam}/{}", truth.track_id);
            state.add_frame(action, &sequence, *index, &t, &pred)?;
        }
    }
    Ok(Some(state.summarize()))
}
