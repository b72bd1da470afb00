//! Scoring a run's 3D poses (the pose stage) against an annotation layer's: MPJPE and
//! P-MPJPE in mm (seed eq. 5.1), per action. A run pose is matched to the true pose of the
//! same frame whose 2D keypoints it was lifted from (the nearest by mean keypoint distance,
//! within 5 px) or, for poses lifted from a keypoint model, the true pose of the worker its
//! box matched; both are compared root-relative (pelvis at the origin), in camera axes.

use crate::join::truth_ids;
use annotate::Annotations;
use metrics::pose::{Joint, PoseState};
use metrics::Result;
use schemas::proto::Pose;
use std::collections::BTreeMap;

/// Joints of a pose (Human3.6M's 17).
const JOINTS: usize = 17;
/// Largest mean keypoint distance, pixels, at which a run pose is the true pose's.
const MATCH_PX: f64 = 5.0;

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

/// The true pose whose 2D keypoints are those the run pose was lifted from (within
/// `MATCH_PX` on average), when the keypoints came from the annotation layer.
fn nearest_by_keypoints<'a>(p: &Pose, truths: &'a [Pose]) -> Option<&'a Pose> {
    truths
        .iter()
        .filter(|q| q.joints_3d.len() == JOINTS)
        .map(|q| (keypoint_distance(p, q), q))
        .filter(|(d, _)| *d <= MATCH_PX)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, q)| q)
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

/// The pose state of one run, or None when the run has no poses. `scope` prefixes the
/// sequence keys, so that sequences of different sessions never meet.
pub fn score(run: &Annotations, gt: &Annotations, scope: &str) -> Result<Option<PoseState>> {
    if run.frames.values().all(|f| f.poses.is_empty()) {
        return Ok(None);
    }
    let mut state = PoseState::new(JOINTS, 1000.0)?;
    let mut order: BTreeMap<String, i64> = BTreeMap::new();
    for ((cam, ts), r) in &run.frames {
        let index = order.entry(cam.clone()).or_insert(0);
        *index += 1;
        let Some(g) = gt.frames.get(&(cam.clone(), *ts)) else {
            continue;
        };
        // A keypoint stage's poses were lifted from a model's keypoints (in its own order,
        // never exactly the truth's): they find their true pose through the box matching.
        let by_box = r.keypoints.is_some().then(|| truth_ids(g, r));
        for p in r.poses.iter().filter(|p| p.joints_3d.len() == JOINTS) {
            let truth = match &by_box {
                Some(ids) => ids
                    .get(&p.track_id)
                    .and_then(|t| g.poses.iter().find(|q| q.track_id == *t)),
                None => nearest_by_keypoints(p, &g.poses),
            };
            let Some(truth) = truth.filter(|q| q.joints_3d.len() == JOINTS) else {
                continue;
            };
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
            let sequence = format!("{scope}{cam}/{}", truth.track_id);
            state.add_frame(action, &sequence, *index, &t, &pred)?;
        }
    }
    Ok(Some(state))
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::proto::{Point2, Point3};

    fn pose(shift: f64) -> Pose {
        Pose {
            keypoints_2d: (0..JOINTS)
                .map(|i| Point2 {
                    x: i as f64 + shift,
                    y: 0.0,
                })
                .collect(),
            joints_3d: (0..JOINTS)
                .map(|i| Point3 {
                    x: i as f64 * 0.1,
                    y: shift,
                    z: 0.0,
                })
                .collect(),
            action: "walking".into(),
            ..Default::default()
        }
    }

    #[test]
    fn poses_match_by_keypoints_and_compare_root_relative() {
        let (mut run, mut gt) = (Annotations::default(), Annotations::default());
        gt.frame("cam", 0, 0).poses.push(pose(0.0));
        run.frame("cam", 0, 0).poses.push(pose(1.0));
        let s = score(&run, &gt, "").unwrap().unwrap().summarize();
        assert_eq!(s.frames, 1);
        // Shifted by 1 m in y at every joint: root-relative, the two poses are equal.
        assert_eq!(s.mpjpe.mean, Some(0.0));
        run.frame("cam", 0, 0).poses[0] = pose(6.0);
        let s = score(&run, &gt, "").unwrap().unwrap().summarize();
        assert_eq!(s.frames, 0, "6 px apart is not the same pose");
    }
}
