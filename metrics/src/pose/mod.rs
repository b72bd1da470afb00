//! 3D pose: MPJPE (seed eq. 5.1), P-MPJPE (after similarity alignment), N-MPJPE (after
//! scale alignment) and the mean per-joint velocity error, per joint and per action, as
//! VideoPose3D's `common/loss.py` defines them (`mpjpe`, `p_mpjpe`, `n_mpjpe`,
//! `mean_velocity_error`). Inputs are in metres (or any unit); results are scaled by the
//! state's `to_mm` factor (1000 for metres) and reported in millimetres.
//!
//! VideoPose3D normalises N-MPJPE's scale per frame (it averages over joints only), and
//! the velocity error uses consecutive frames of one sequence: frames carry an index, and
//! a velocity term exists only between indices `i` and `i + 1` of the same sequence, so
//! that states split anywhere and merged give the single-pass result.

pub mod npy;
pub mod procrustes;

use crate::error::{Error, Result};
use crate::state::Mergeable;
use crate::sum::Mean;
use std::collections::BTreeMap;

pub type Joint = [f64; 3];

fn dist(a: &Joint, b: &Joint) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A contiguous run of frames of one sequence: its first and last poses (gt, pred).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Segment {
    end: i64,
    first: (Vec<Joint>, Vec<Joint>),
    last: (Vec<Joint>, Vec<Joint>),
}

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct ActionState {
    mpjpe: Vec<Mean>,
    p_mpjpe: Vec<Mean>,
    n_mpjpe: Vec<Mean>,
    velocity: Vec<Mean>,
    /// (sequence, first frame index) → segment.
    #[serde(with = "crate::state::pairs")]
    segments: BTreeMap<(String, i64), Segment>,
}

impl ActionState {
    fn new(joints: usize) -> Self {
        ActionState {
            mpjpe: vec![Mean::default(); joints],
            p_mpjpe: vec![Mean::default(); joints],
            n_mpjpe: vec![Mean::default(); joints],
            velocity: vec![Mean::default(); joints],
            segments: BTreeMap::new(),
        }
    }

    fn add_velocity(&mut self, from: &(Vec<Joint>, Vec<Joint>), to: &(Vec<Joint>, Vec<Joint>)) {
        for j in 0..self.velocity.len() {
            let vp = sub(&to.1[j], &from.1[j]);
            let vt = sub(&to.0[j], &from.0[j]);
            self.velocity[j].add(dist(&vp, &vt));
        }
    }

    /// Inserts a segment, joining it to the segments right before and after it.
    fn insert(&mut self, seq: &str, start: i64, mut seg: Segment) -> Result<()> {
        let before = self
            .segments
            .range((seq.to_string(), i64::MIN)..=(seq.to_string(), seg.end))
            .next_back()
            .map(|(k, s)| (k.1, s.end));
        let mut start = start;
        if let Some((bs, bend)) = before {
            if bend >= start {
                return Err(Error::Merge(format!(
                    "sequence {seq:?} frame {} given twice",
                    start.max(bs)
                )));
            }
            if bend + 1 == start {
                if let Some(prev) = self.segments.remove(&(seq.to_string(), bs)) {
                    self.add_velocity(&prev.last, &seg.first);
                    seg.first = prev.first;
                    start = bs;
                }
            }
        }
        if let Some(next) = self.segments.remove(&(seq.to_string(), seg.end + 1)) {
            self.add_velocity(&seg.last, &next.first);
            seg.last = next.last;
            seg.end = next.end;
        }
        self.segments.insert((seq.to_string(), start), seg);
        Ok(())
    }

    fn merge(&mut self, other: ActionState) -> Result<()> {
        for (mine, theirs) in [
            (&mut self.mpjpe, &other.mpjpe),
            (&mut self.p_mpjpe, &other.p_mpjpe),
            (&mut self.n_mpjpe, &other.n_mpjpe),
            (&mut self.velocity, &other.velocity),
        ] {
            mine.iter_mut().zip(theirs).for_each(|(a, b)| a.merge(b));
        }
        for ((seq, start), seg) in other.segments {
            self.insert(&seq, start, seg)?;
        }
        Ok(())
    }
}

fn sub(a: &Joint, b: &Joint) -> Joint {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Mergeable pose state, by action.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseState {
    pub joints: usize,
    pub to_mm: f64,
    actions: BTreeMap<String, ActionState>,
}

/// One family of errors: the mean, per joint, in millimetres.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseError {
    pub mean: Option<f64>,
    pub per_joint: Vec<Option<f64>>,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseSummary {
    pub frames: u64,
    pub mpjpe: PoseError,
    pub p_mpjpe: PoseError,
    pub n_mpjpe: PoseError,
    pub mpjve: PoseError,
    /// Per action: MPJPE, P-MPJPE, N-MPJPE, MPJVE means.
    pub per_action: BTreeMap<String, [Option<f64>; 4]>,
}

impl PoseState {
    pub fn new(joints: usize, to_mm: f64) -> Result<Self> {
        if joints == 0 || !(to_mm.is_finite() && to_mm > 0.0) {
            return Err(Error::Invalid(format!(
                "pose state needs joints > 0 and a positive unit (got {joints}, {to_mm})"
            )));
        }
        Ok(PoseState {
            joints,
            to_mm,
            actions: BTreeMap::new(),
        })
    }

    /// Adds frame `index` of `sequence` (of `action`): ground truth and prediction.
    pub fn add_frame(
        &mut self,
        action: &str,
        sequence: &str,
        index: i64,
        gt: &[Joint],
        pred: &[Joint],
    ) -> Result<()> {
        if gt.len() != self.joints || pred.len() != self.joints {
            return Err(Error::Invalid(format!(
                "frame {index}: {} and {} joints, expected {}",
                gt.len(),
                pred.len(),
                self.joints
            )));
        }
        if let Some(v) = gt.iter().chain(pred).flatten().find(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "frame {index}: joint coordinate is not finite ({v})"
            )));
        }
        let joints = self.joints;
        let st = self
            .actions
            .entry(action.to_string())
            .or_insert_with(|| ActionState::new(joints));
        let seg = Segment {
            end: index,
            first: (gt.to_vec(), pred.to_vec()),
            last: (gt.to_vec(), pred.to_vec()),
        };
        st.insert(sequence, index, seg)
            .map_err(|e| Error::Invalid(e.to_string()))?;
        let aligned = procrustes::align(gt, pred);
        let scale = n_scale(gt, pred);
        for j in 0..joints {
            st.mpjpe[j].add(dist(&pred[j], &gt[j]));
            st.p_mpjpe[j].add(dist(&aligned[j], &gt[j]));
            st.n_mpjpe[j].add(dist(&pred[j].map(|v| scale * v), &gt[j]));
        }
        Ok(())
    }

    /// Adds a whole sequence: `gt` and `pred` as frames × joints.
    pub fn add_sequence(
        &mut self,
        action: &str,
        sequence: &str,
        gt: &[Vec<Joint>],
        pred: &[Vec<Joint>],
    ) -> Result<()> {
        if gt.len() != pred.len() {
            return Err(Error::Invalid(format!(
                "{} ground-truth frames and {} predicted",
                gt.len(),
                pred.len()
            )));
        }
        for (i, (g, p)) in gt.iter().zip(pred).enumerate() {
            self.add_frame(action, sequence, i as i64, g, p)?;
        }
        Ok(())
    }

    pub fn summarize(&self) -> PoseSummary {
        let j = self.joints;
        let mut all = ActionState::new(j);
        let mut per_action = BTreeMap::new();
        for (name, a) in &self.actions {
            let fams = [&a.mpjpe, &a.p_mpjpe, &a.n_mpjpe, &a.velocity];
            per_action.insert(name.clone(), fams.map(|f| self.family(f).mean));
            for (mine, theirs) in [
                (&mut all.mpjpe, &a.mpjpe),
                (&mut all.p_mpjpe, &a.p_mpjpe),
                (&mut all.n_mpjpe, &a.n_mpjpe),
                (&mut all.velocity, &a.velocity),
            ] {
                mine.iter_mut().zip(theirs).for_each(|(x, y)| x.merge(y));
            }
        }
        PoseSummary {
            frames: all.mpjpe.first().map_or(0, |m| m.count),
            mpjpe: self.family(&all.mpjpe),
            p_mpjpe: self.family(&all.p_mpjpe),
            n_mpjpe: self.family(&all.n_mpjpe),
            mpjve: self.family(&all.velocity),
            per_action,
        }
    }

    fn family(&self, per_joint: &[Mean]) -> PoseError {
        let mut all = Mean::default();
        per_joint.iter().for_each(|m| all.merge(m));
        PoseError {
            mean: all.value().map(|v| v * self.to_mm),
            per_joint: per_joint
                .iter()
                .map(|m| m.value().map(|v| v * self.to_mm))
                .collect(),
        }
    }
}

/// VideoPose3D's N-MPJPE scale: mean over joints of target·pred over mean of pred·pred.
fn n_scale(gt: &[Joint], pred: &[Joint]) -> f64 {
    let n = gt.len() as f64;
    let dot = |a: &Joint, b: &Joint| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let pp: f64 = pred.iter().map(|p| dot(p, p)).sum::<f64>() / n;
    let tp: f64 = gt.iter().zip(pred).map(|(g, p)| dot(g, p)).sum::<f64>() / n;
    if pp == 0.0 {
        0.0
    } else {
        tp / pp
    }
}

impl Mergeable for PoseState {
    fn merge(&mut self, other: Self) -> Result<()> {
        if self.joints == 0 {
            *self = other;
            return Ok(());
        }
        if other.joints != self.joints || other.to_mm != self.to_mm {
            return Err(Error::Merge(
                "pose states of different joints or units".to_string(),
            ));
        }
        for (name, a) in other.actions {
            match self.actions.get_mut(&name) {
                Some(mine) => mine.merge(a)?,
                None => {
                    self.actions.insert(name, a);
                }
            }
        }
        Ok(())
    }
}

/// Frames × joints × 3 from a `.npy` array.
pub fn poses_of(a: &npy::Array) -> Result<Vec<Vec<Joint>>> {
    if a.shape.len() != 3 || a.shape[2] != 3 || a.shape[1] == 0 {
        return Err(Error::Invalid(format!(
            "array of shape {:?}; expected frames × joints × 3",
            a.shape
        )));
    }
    let j = a.shape[1];
    Ok(a.data
        .chunks_exact(j * 3)
        .map(|f| f.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        .collect())
}
