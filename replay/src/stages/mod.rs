//! The engine's stateful stages, built in order from the pipeline: track, rectify and
//! localize (or true tracks in their place), then predict, relate and pose where the
//! pipeline has them, and the verdict last. Each is a [`Stage`]; see the crate docs'
//! "Adding a stage" for how a new one joins them.

pub mod keypoints;
pub mod locate;
pub mod pose;
pub mod predict;
pub mod relate;
pub mod verdict;

use crate::pipeline::LoadedPipeline;
use crate::pose::Lifter;
use crate::relate::Relater;
use crate::stage::Stage;
use crate::trajectory_model::TrajectoryModel;

/// The models of the stages after detection, loaded once for the run; each goes to the
/// stage that runs it.
#[derive(Default)]
pub struct StageModels {
    pub relater: Option<Relater>,
    pub trajectory: Option<TrajectoryModel>,
    pub lifter: Option<Lifter>,
    /// The keypoint model's name@version and keypoint order (its sessions are the
    /// engine's, in the stateless part).
    pub keypoints: Option<(String, String)>,
}

/// The pipeline's stages in the order they run. With `true_tracks` one stage takes the
/// annotation layer's objects in place of track, rectify and localize.
pub fn build(p: &LoadedPipeline, models: StageModels, true_tracks: bool) -> Vec<Box<dyn Stage>> {
    let mut stages: Vec<Box<dyn Stage>> = Vec::new();
    if true_tracks {
        stages.push(Box::new(locate::TrueTracks));
    } else {
        stages.push(Box::new(locate::Track::new(p)));
        stages.push(Box::new(locate::Rectify::new(p)));
        stages.push(Box::new(locate::Localize::new(p)));
    }
    if p.pipeline.predict.enabled {
        stages.push(Box::new(predict::Predict::new(
            &p.pipeline.predict,
            models.trajectory,
        )));
    }
    if let Some(r) = models.relater {
        stages.push(Box::new(relate::Relate::new(r)));
    }
    if let Some((model, order)) = models.keypoints {
        stages.push(Box::new(keypoints::Keypoints::new(
            model,
            order,
            &p.pipeline.keypoints,
        )));
    }
    if let Some(l) = models.lifter {
        let from_model = (p.pipeline.pose.keypoints == "model")
            .then_some(p.pipeline.keypoints.visible_threshold);
        stages.push(Box::new(pose::Pose::new(l, from_model)));
    }
    stages.push(Box::new(verdict::Verdict::new(&p.pipeline.verdict)));
    stages
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::Detection;
    use crate::frame::{Bodies, FrameContext, FrameOutput, Site};
    use crate::localize::{self, Placed};
    use crate::pipeline::{HomographySource, VerdictConfig};
    use crate::pose;
    use opencv::core::{Mat, Scalar, CV_8UC3};
    use schemas::geometry::H3;
    use schemas::proto::{self, rectification::Status, FrameRef, HazardLevel};
    use std::collections::BTreeMap;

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

    /// One frame with a worker 100 px left of an excavator, ground points on one image row,
    /// through every stage of the pipeline.
    fn frame(site: &Site, stages: &mut [Box<dyn Stage>], camera: &str) -> FrameOutput {
        let mat =
            Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(90.0)).expect("mat");
        let det = |class_id, x| Detection {
            bbox: [x, 100.0, 40.0, 100.0],
            class_id,
            score: 0.9,
        };
        let classes: Vec<String> = CLASSES.iter().map(|c| c.to_string()).collect();
        let fr = FrameRef {
            camera: camera.into(),
            timestamp_ns: 1,
            frame_index: 0,
        };
        let mut ctx = FrameContext::new(site, &classes, fr, &mat);
        ctx.detections = vec![det(0, 100.0), det(1, 200.0)];
        for s in stages.iter_mut() {
            s.run(&mut ctx).expect("stage");
        }
        ctx.into_output()
    }

    fn stages_of(source: HomographySource) -> Vec<Box<dyn Stage>> {
        build(&pipeline(source), StageModels::default(), false)
    }

    #[test]
    fn the_stages_run_in_the_pipeline_order() {
        let names: Vec<&str> = stages_of(HomographySource::Reference)
            .iter()
            .map(|s| s.name())
            .collect();
        assert_eq!(names, ["track", "rectify", "localize", "verdict"]);
        let p = pipeline(HomographySource::Reference);
        let names: Vec<&str> = build(&p, StageModels::default(), true)
            .iter()
            .map(|s| s.name())
            .collect();
        assert_eq!(names, ["localize", "verdict"]);
    }

    #[test]
    fn a_session_without_a_reference_object_skips_localization_with_the_reason() {
        let s = site(0.0, None);
        let out = frame(&s, &mut stages_of(HomographySource::Reference), "cam");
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
        let mut stages = stages_of(HomographySource::Calibrated);
        let out = frame(&s, &mut stages, "cam");
        assert_eq!(out.rectification.status, Status::Calibrated as i32);
        let p = &out.proximities.pairs;
        assert_eq!(p.len(), 1);
        assert!((p[0].distance_m - 5.0).abs() < 1e-9, "{p:?}");
        assert!(
            p[0].inside_zone,
            "5 m is inside the excavator's 13.1 m zone"
        );
        let v = &out.verdicts.verdicts[0];
        assert_eq!((v.level, v.phase), (HazardLevel::Cautious as i32, 1));
        assert_eq!(
            v.reason,
            "5.00 m from the excavator, inside its 13.1 m zone"
        );
        // A camera the site file gives no homography: said per frame, by the same stages.
        let out = frame(&s, &mut stages, "cam2");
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
            verdict::Facts {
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
