//! Phase 3: the 3D pose error (MPJPE and P-MPJPE, seed eq. 5.1) of runs with a pose stage,
//! and the 2D error of runs with a keypoint stage (PCK of the torso and the pixel error,
//! overall and per keypoint), from the `pose` and `keypoints` rows of each run's summary.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{MetricsDir, Run};

pub const NONE: &str = "no 3D poses or 2D keypoints in these runs (phase 3 runs with a pose stage; the 2D error needs a keypoint stage)";

/// The PCK metric of a run's keypoint rows (its name carries the threshold).
fn pck_metric(run: &Run) -> Option<&str> {
    run.summary
        .iter()
        .find(|r| r.family == "keypoints" && r.metric.starts_with("PCK@"))
        .map(|r| r.metric.as_str())
}

fn pose_rows(m: &MetricsDir) -> Vec<Vec<Cell>> {
    m.runs
        .iter()
        .filter(|r| r.overall("pose", "MPJPE_mm").is_some())
        .map(|r| {
            vec![
                Cell::text(&r.label),
                Cell::num(format::opt(r.overall("pose", "MPJPE_mm"))),
                Cell::num(format::opt(r.overall("pose", "P-MPJPE_mm"))),
            ]
        })
        .collect()
}

/// One row per run and keypoint, the run's overall row first.
fn keypoint_rows(m: &MetricsDir) -> Vec<Vec<Cell>> {
    let mut out = Vec::new();
    for run in &m.runs {
        let Some(pck) = pck_metric(run) else { continue };
        let people = format!(
            "{} scored, {} missed",
            format::opt(run.overall("keypoints", "people")),
            format::opt(run.overall("keypoints", "missed"))
        );
        out.push(vec![
            Cell::text(&run.label),
            Cell::text(format!("all ({people})")),
            Cell::num(format::opt(
                run.overall("keypoints", pck).map(|v| 100.0 * v),
            )),
            Cell::num(format::opt(run.overall("keypoints", "pixel_error_px"))),
        ]);
        for r in run.rows("keypoints", pck) {
            let Some(name) = r.category_name.as_deref() else {
                continue;
            };
            let error = run
                .rows("keypoints", "pixel_error_px")
                .find(|e| e.category_name.as_deref() == Some(name))
                .and_then(|e| e.value);
            out.push(vec![
                Cell::text(&run.label),
                Cell::text(name),
                Cell::num(format::opt(r.value.map(|v| 100.0 * v))),
                Cell::num(format::opt(error)),
            ]);
        }
    }
    out
}

pub fn render(m: &MetricsDir) -> String {
    let (poses, keypoints) = (pose_rows(m), keypoint_rows(m));
    if poses.is_empty() && keypoints.is_empty() {
        return html::para(NONE);
    }
    let mut out = String::new();
    if !poses.is_empty() {
        out.push_str(&html::para("3D pose: MPJPE, the mean distance of the run's 17 joints from the true ones after moving both pelvises to the origin (seed eq. 5.1), and P-MPJPE after a similarity alignment, in mm."));
        out.push_str(&html::table(
            "pose",
            &["run", "MPJPE (mm)", "P-MPJPE (mm)"],
            &poses,
        ));
    }
    if !keypoints.is_empty() {
        out.push_str(&html::para("2D keypoints: PCK, the share of keypoints within 0.1 of the person's torso length (true shoulder midpoint to hip midpoint) of the true keypoint, and the mean pixel error, over the people whose box matched a true worker; COCO's five face points have no true counterpart and are not scored. Missed: true poses whose worker got no keypoints."));
        out.push_str(&html::table(
            "keypoints",
            &["run", "keypoint", "PCK (%)", "pixel error (px)"],
            &keypoints,
        ));
    }
    out
}
