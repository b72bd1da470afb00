//! The one interface every stateful stage implements, and the seconds the engine spends in
//! each stage. A stage reads the [`FrameContext`] that earlier stages wrote, writes its own
//! part, and keeps whatever it carries from frame to frame per camera (`ctx.frame.camera`).
//! The engine times every call, so no stage times itself.

use crate::frame::FrameContext;
use crate::onnx_model::ModelError;
use crate::relate::RelateError;
use std::collections::BTreeMap;

/// Why a frame's stages failed (the run fails with it).
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("image processing: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("{0}")]
    Relate(#[from] RelateError),
    #[error("{0}")]
    Model(#[from] ModelError),
    /// A stage of its own (one added outside this crate) that failed.
    #[error("stage {stage}: {message}")]
    Other {
        stage: &'static str,
        message: String,
    },
}

/// A stage of the engine, run once per decoded frame in file order.
pub trait Stage: Send {
    /// The stage's name: the [`StageTimes`] entry its seconds are added to.
    fn name(&self) -> &'static str;

    /// Reads and writes the frame's context; state across frames lives in the stage, one
    /// entry per camera.
    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError>;
}

/// Seconds spent in each stage. Decode and detect run on several threads and are summed
/// over frames, so they can exceed the wall time. The verdict is timed with localize, whose
/// proximities it judges.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageTimes {
    pub read_s: f64,
    pub decode_s: f64,
    pub detect_s: f64,
    /// The keypoint model (the stateless part) and the matching of its people to workers.
    pub keypoints_s: f64,
    pub track_s: f64,
    pub rectify_s: f64,
    pub localize_s: f64,
    pub predict_s: f64,
    pub relate_s: f64,
    pub pose_s: f64,
    pub write_s: f64,
    /// Stages added outside this crate, by name (not printed).
    #[serde(skip)]
    pub other_s: BTreeMap<&'static str, f64>,
}

impl StageTimes {
    /// Adds `secs` to the entry of the stage named `stage`.
    pub fn add(&mut self, stage: &'static str, secs: f64) {
        let slot = match stage {
            "read" => &mut self.read_s,
            "decode" => &mut self.decode_s,
            "detect" => &mut self.detect_s,
            "keypoints" => &mut self.keypoints_s,
            "track" => &mut self.track_s,
            "rectify" => &mut self.rectify_s,
            "localize" | "verdict" => &mut self.localize_s,
            "predict" => &mut self.predict_s,
            "relate" => &mut self.relate_s,
            "pose" => &mut self.pose_s,
            "write" => &mut self.write_s,
            other => self.other_s.entry(other).or_insert(0.0),
        };
        *slot += secs;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_stage_adds_to_its_own_entry() {
        let mut t = StageTimes::default();
        t.add("track", 1.0);
        t.add("track", 0.5);
        t.add("verdict", 2.0);
        t.add("segment", 3.0);
        assert_eq!((t.track_s, t.localize_s), (1.5, 2.0));
        assert_eq!(t.other_s.get("segment"), Some(&3.0));
        let json = serde_json::to_value(&t).expect("serializes");
        assert_eq!(json.as_object().map(|o| o.len()), Some(11), "{json}");
    }
}
