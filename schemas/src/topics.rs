//! Every topic name sitecap reads or writes, in one place. Per-camera topics follow
//! Foxglove's convention of a camera namespace with `image`, `calibration` and overlay
//! topics beside each other, so the panels find them.

/// Session description (`sitecap.SessionInfo`), one message at session start.
pub const SESSION_INFO: &str = "/session/info";
/// Source file hashes (`sitecap.SessionSources`), one message at session end.
pub const SESSION_SOURCES: &str = "/session/sources";

/// Provenance of an annotation layer (`sitecap.AnnotationInfo`), one message.
pub const GT_INFO: &str = "/gt/info";

/// Provenance of a run (`sitecap.RunInfo`), one message.
pub const RUN_INFO: &str = "/run/info";

/// Camera frames (`foxglove.CompressedImage`).
pub fn camera_image(camera: &str) -> String {
    format!("/cam/{camera}/image")
}

/// A camera's own H.264/H.265 bitstream (`foxglove.CompressedVideo`, Annex B, one access
/// unit per message in decode order, stamped with its presentation time).
pub fn camera_video(camera: &str) -> String {
    format!("/cam/{camera}/video")
}

/// A recorded camera's gaps (`sitecap.RecordingGap`): stretches it sent nothing, with start
/// and end (`sitecap record`).
pub fn camera_gap(camera: &str) -> String {
    format!("/cam/{camera}/gap")
}

/// The metadata record of a recorded segment: recording id, index, previous segment's id.
pub const SEGMENT_METADATA: &str = "sitecap.segment";

/// The metadata record of a recorded camera's clock mapping (RTP time to wall time).
pub fn clock_metadata(camera: &str) -> String {
    format!("sitecap.clock.{camera}")
}

/// The session metadata record describing a camera's archived video (`ingest`).
pub fn video_metadata(camera: &str) -> String {
    format!("sitecap.video.{camera}")
}

/// A robot's telemetry (`sitecap.RobotState`), in a session beside the frames.
pub fn robot_state(robot: &str) -> String {
    format!("/robot/{robot}/state")
}

/// The robot of a telemetry topic.
pub fn robot_of(topic: &str) -> Option<&str> {
    topic.strip_prefix("/robot/")?.strip_suffix("/state")
}

/// Camera intrinsics (`foxglove.CameraCalibration`), one message at session start.
pub fn camera_calibration(camera: &str) -> String {
    format!("/cam/{camera}/calibration")
}

/// Ground-truth objects of a camera (`sitecap.FrameObjects`).
pub fn gt_objects(camera: &str) -> String {
    format!("/gt/{camera}/objects")
}

/// Ground-truth homography and reference corners (`sitecap.Rectification`).
pub fn gt_rectification(camera: &str) -> String {
    format!("/gt/{camera}/rectification")
}

/// Ground-truth worker-machine distances (`sitecap.FrameProximities`).
pub fn gt_proximities(camera: &str) -> String {
    format!("/gt/{camera}/proximities")
}

/// Ground-truth relations (`sitecap.FrameRelations`).
pub fn gt_relations(camera: &str) -> String {
    format!("/gt/{camera}/relations")
}

/// Ground-truth poses (`sitecap.FramePoses`).
pub fn gt_poses(camera: &str) -> String {
    format!("/gt/{camera}/poses")
}

/// Ground-truth verdicts (`sitecap.FrameVerdicts`).
pub fn gt_verdicts(camera: &str) -> String {
    format!("/gt/{camera}/verdicts")
}

/// A run's detections after tracking and localization (`sitecap.FrameObjects`).
pub fn run_objects(camera: &str) -> String {
    format!("/run/{camera}/objects")
}

/// A run's rectification per frame (`sitecap.Rectification`).
pub fn run_rectification(camera: &str) -> String {
    format!("/run/{camera}/rectification")
}

/// A run's worker-machine distances (`sitecap.FrameProximities`).
pub fn run_proximities(camera: &str) -> String {
    format!("/run/{camera}/proximities")
}

/// A run's predicted trajectories (`sitecap.FrameTrajectories`).
pub fn run_trajectories(camera: &str) -> String {
    format!("/run/{camera}/trajectories")
}

/// A run's relations (`sitecap.FrameRelations`).
pub fn run_relations(camera: &str) -> String {
    format!("/run/{camera}/relations")
}

/// A run's 3D poses (`sitecap.FramePoses`).
pub fn run_poses(camera: &str) -> String {
    format!("/run/{camera}/poses")
}

/// A run's 2D keypoints of each tracked worker (`sitecap.FrameKeypoints`).
pub fn run_keypoints(camera: &str) -> String {
    format!("/run/{camera}/keypoints")
}

/// A run's verdicts (`sitecap.FrameVerdicts`).
pub fn run_verdicts(camera: &str) -> String {
    format!("/run/{camera}/verdicts")
}

/// Frames of a run that a stage could not process, with why (`sitecap.FrameFailure`).
pub fn run_failures(camera: &str) -> String {
    format!("/run/{camera}/failures")
}

/// Overlay of boxes, ids and verdicts for Foxglove's image panel (`foxglove.ImageAnnotations`).
pub fn run_overlay(camera: &str) -> String {
    format!("/cam/{camera}/overlay")
}

/// Ground-plane scene of positions and zones for Foxglove's 3D panel (`foxglove.SceneUpdate`).
pub fn run_scene(camera: &str) -> String {
    format!("/run/{camera}/scene")
}

/// The camera name of a per-camera topic, if it is one (`/cam/<camera>/...`, `/gt/...`, `/run/...`).
pub fn camera_of(topic: &str) -> Option<&str> {
    let mut parts = topic.trim_start_matches('/').splitn(3, '/');
    let ns = parts.next()?;
    let camera = parts.next()?;
    parts.next()?;
    matches!(ns, "cam" | "gt" | "run").then_some(camera)
}

/// Camera names become topic path segments: keep them to a safe alphabet.
pub fn is_valid_camera_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_is_recovered_from_per_camera_topics() {
        assert_eq!(camera_of(&camera_image("uav1")), Some("uav1"));
        assert_eq!(camera_of(&gt_objects("cctv-2")), Some("cctv-2"));
        assert_eq!(camera_of(SESSION_INFO), None);
        assert_eq!(camera_of("/cam/only"), None);
    }

    #[test]
    fn camera_names_are_checked() {
        assert!(is_valid_camera_name("uav_1"));
        assert!(!is_valid_camera_name("uav/1"));
        assert!(!is_valid_camera_name(""));
        assert!(!is_valid_camera_name("a b"));
    }
}
