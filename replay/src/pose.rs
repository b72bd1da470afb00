//! The pose stage: a co-worker's 3D joints from 2D keypoints over time, by a causal temporal
//! 2D→3D lifter (VideoPose3D family, through ONNX Runtime), and the ISO/TS 15066 check of
//! the robot's moving part against the nearest body region (phase 3 of the roadmap).
//!
//! The 2D keypoints come from an annotation layer (`replay --keypoints-from GT.mcap`),
//! matched to the run's worker tracks by box overlap. The lifter sees the last
//! `receptive_field` frames of a track (edge-padded while the track is young, as
//! VideoPose3D pads at a sequence's start) and gives the last frame's joints, root-relative,
//! in the camera's axes; the camera's intrinsics and the frame's image-to-ground homography
//! turn them into ground axes, standing on the worker's ground point.

use crate::onnx_model::{Expect, ModelError, OnnxModel};
use crate::registry::Located;
use schemas::geometry::H3;
use schemas::hazard::{self, ForceCheck};
use schemas::proto::{RobotParameters, RobotState};
use std::collections::{BTreeMap, VecDeque};

/// Human3.6M joints.
pub const JOINTS: usize = 17;
pub type Keypoints = [[f64; 2]; JOINTS];
pub type Joints = [[f64; 3]; JOINTS];

/// The lifter and its window length (the card's `[input] shape[1]`).
pub struct Lifter {
    model: OnnxModel,
    input: String,
    output: String,
    pub window: usize,
    /// The keypoint order it takes (`h36m17`, `coco17`; the card's `[input] keypoints`).
    pub order: String,
}

impl Lifter {
    /// Loads the lifter; its contract is `[-1, W, 17, 2]` in, `[-1, 17, 3]` out.
    pub fn load(m: &Located, threads: usize) -> Result<Self, ModelError> {
        let shape = &m.card.input.shape;
        let window = match shape.as_slice() {
            [_, w, 17, 2] if *w > 0 && *w <= 1024 => *w as usize,
            _ => {
                return Err(ModelError::Load {
                    model: m.reference.to_string(),
                    stage: "pose",
                    message: format!(
                        "card {}: [input] shape {shape:?} is not [-1, frames, 17, 2]",
                        m.card_path.display()
                    ),
                })
            }
        };
        let model = OnnxModel::load(
            m,
            "pose",
            threads,
            &[Expect {
                name: &m.card.input.name,
                shape: &[-1, window as i64, 17, 2],
            }],
            &[Expect {
                name: &m.card.output.name,
                shape: &[-1, 17, 3],
            }],
        )?;
        let order = match m.card.input.keypoints.as_str() {
            "" => "h36m17".to_string(),
            o => o.to_string(),
        };
        if !matches!(order.as_str(), "h36m17" | "coco17") {
            return Err(ModelError::Load {
                model: m.reference.to_string(),
                stage: "pose",
                message: format!(
                    "card {}: [input] keypoints {order:?} is not h36m17 or coco17",
                    m.card_path.display()
                ),
            });
        }
        Ok(Lifter {
            model,
            input: m.card.input.name.clone(),
            output: m.card.output.name.clone(),
            window,
            order,
        })
    }

    /// The lifter's input for one window in its keypoint order (see [`normalize`] and
    /// [`normalize_coco`]).
    pub fn normalize(&self, window: &[Keypoints]) -> Option<Vec<f32>> {
        match self.order.as_str() {
            "coco17" => normalize_coco(window),
            _ => normalize(window),
        }
    }

    /// Root-relative joints (metres, camera axes) of the last frame of each window.
    pub fn lift(&mut self, frame: u64, windows: &[Vec<f32>]) -> Result<Vec<Joints>, ModelError> {
        if windows.is_empty() {
            return Ok(Vec::new());
        }
        let data: Vec<f32> = windows.iter().flatten().copied().collect();
        let shape = vec![windows.len(), self.window, JOINTS, 2];
        let out = self.model.run(
            frame,
            vec![(self.input.as_str(), shape, data)],
            &self.output,
            windows.len() * JOINTS * 3,
        )?;
        Ok(out
            .chunks(JOINTS * 3)
            .map(|c| {
                let mut j = [[0.0; 3]; JOINTS];
                for (k, p) in j.iter_mut().enumerate() {
                    *p = [
                        f64::from(c[3 * k]),
                        f64::from(c[3 * k + 1]),
                        f64::from(c[3 * k + 2]),
                    ];
                }
                j
            })
            .collect())
    }
}

/// The lifter's input for one window (oldest first): every keypoint minus the last frame's
/// pelvis (joint 0), divided by the last frame's 2D height (max y − min y of its 17
/// keypoints). None when a keypoint is not finite or the person has no height.
pub fn normalize(window: &[Keypoints]) -> Option<Vec<f32>> {
    let last = window.last()?;
    let (lo, hi) = last
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    let height = hi - lo;
    if !(height.is_finite() && height >= 1.0) {
        return None;
    }
    let root = last[0];
    let mut out = Vec::with_capacity(window.len() * JOINTS * 2);
    for frame in window {
        for p in frame {
            let (x, y) = ((p[0] - root[0]) / height, (p[1] - root[1]) / height);
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            out.push(x as f32);
            out.push(y as f32);
        }
    }
    Some(out)
}

/// A COCO-17 lifter's input for one window (oldest first; `pose@v2`'s contract): the root
/// is the midpoint of the last frame's hips (COCO 11, 12); every keypoint minus the root,
/// divided by the last frame's 2D height (max y − min y of its visible keypoints). A
/// keypoint that is not visible (NaN) is (0, 0). None when a hip of the last frame is not
/// visible or the person has no height.
pub fn normalize_coco(window: &[Keypoints]) -> Option<Vec<f32>> {
    let last = window.last()?;
    let (l, r) = (last[11], last[12]);
    if !(l.iter().chain(&r).all(|v| v.is_finite())) {
        return None;
    }
    let root = [(l[0] + r[0]) / 2.0, (l[1] + r[1]) / 2.0];
    let (lo, hi) = last
        .iter()
        .filter(|p| p[1].is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    let height = (hi - lo).max(1.0);
    if !height.is_finite() {
        return None;
    }
    let mut out = Vec::with_capacity(window.len() * JOINTS * 2);
    for frame in window {
        for p in frame {
            let (x, y) = ((p[0] - root[0]) / height, (p[1] - root[1]) / height);
            let visible = x.is_finite() && y.is_finite();
            out.push(if visible { x as f32 } else { 0.0 });
            out.push(if visible { y as f32 } else { 0.0 });
        }
    }
    Some(out)
}

/// Each worker track's recent 2D keypoints, newest last.
#[derive(Default)]
pub struct KeypointHistory {
    tracks: BTreeMap<u32, VecDeque<Keypoints>>,
    seen: BTreeMap<u32, u64>,
}

impl KeypointHistory {
    /// Records the frame's keypoints; a track unseen for a whole window starts afresh.
    pub fn step(&mut self, frame: u64, window: usize, keypoints: &[(u32, Keypoints)]) {
        for (id, k) in keypoints {
            if self.seen.get(id).is_some_and(|f| frame - f > window as u64) {
                self.tracks.remove(id);
            }
            let h = self.tracks.entry(*id).or_default();
            h.push_back(*k);
            while h.len() > window {
                h.pop_front();
            }
            self.seen.insert(*id, frame);
        }
        self.seen.retain(|_, f| frame - *f <= window as u64);
        let seen = &self.seen;
        self.tracks.retain(|id, _| seen.contains_key(id));
    }

    /// The track's last `window` keypoint frames, the oldest repeated while there are fewer.
    pub fn window(&self, id: u32, window: usize) -> Option<Vec<Keypoints>> {
        let h = self.tracks.get(&id)?;
        let first = *h.front()?;
        let pad = window.saturating_sub(h.len());
        Some(
            std::iter::repeat_n(first, pad)
                .chain(h.iter().copied())
                .collect(),
        )
    }
}

/// The ground frame's axes seen from the camera: x and y along the ground, z up.
#[derive(Debug, Clone, Copy)]
pub struct GroundAxes {
    axes: [[f64; 3]; 3],
}

/// The camera's rotation from its intrinsics (fx, fy, cx, cy) and a ground-to-image
/// homography G ∝ K [r1 r2 t]: r1 and r2 are the ground's axes in camera coordinates,
/// r3 = r1 × r2, turned so that the camera centre is above the ground.
pub fn ground_axes(k: [f64; 4], ground_to_image: &H3) -> Option<GroundAxes> {
    let [fx, fy, cx, cy] = k;
    if !(fx > 0.0 && fy > 0.0) {
        return None;
    }
    let g = ground_to_image;
    // K⁻¹ applied to each column of G.
    let col = |c: usize| {
        let (u, v, w) = (g[c], g[3 + c], g[6 + c]);
        [(u - cx * w) / fx, (v - cy * w) / fy, w]
    };
    let (m1, m2, m3) = (col(0), col(1), col(2));
    let norm = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let (n1, n2) = (norm(m1), norm(m2));
    if !(n1 > 1e-12 && n2 > 1e-12 && n1.is_finite() && n2.is_finite()) {
        return None;
    }
    let lambda = 2.0 / (n1 + n2);
    let r1 = m1.map(|v| v / n1);
    let r2 = m2.map(|v| v / n2);
    let t = m3.map(|v| v * lambda);
    let mut r3 = cross(r1, r2);
    let n3 = norm(r3);
    if n3 < 1e-9 {
        return None;
    }
    r3 = r3.map(|v| v / n3);
    // Camera centre C = -Rᵀ t; its height is -(r3 · t). It must be above the ground.
    if dot(r3, t) > 0.0 {
        r3 = r3.map(|v| -v);
    }
    Some(GroundAxes { axes: [r1, r2, r3] })
}

impl GroundAxes {
    /// Root-relative joints in camera axes, placed on the ground at `foot` (metres): ground
    /// axes, the pelvis above `foot`, the lowest joint on the ground.
    pub fn place(&self, rel: &Joints, foot: (f64, f64)) -> Joints {
        let mut out = [[0.0; 3]; JOINTS];
        for (o, j) in out.iter_mut().zip(rel) {
            *o = [
                dot(self.axes[0], *j),
                dot(self.axes[1], *j),
                dot(self.axes[2], *j),
            ];
        }
        let lowest = out.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
        for p in out.iter_mut() {
            p[0] += foot.0;
            p[1] += foot.1;
            p[2] -= lowest;
        }
        out
    }
}

/// Phase 3 for one worker–robot pair: the tool at full reach from the robot's ground point
/// towards the worker, at the tool's height, against the body region nearest to it.
pub fn force_check(
    joints: &Joints,
    worker: (f64, f64),
    robot: (f64, f64),
    params: &RobotParameters,
) -> Option<ForceCheck> {
    let (dx, dy) = (worker.0 - robot.0, worker.1 - robot.1);
    let d = (dx * dx + dy * dy).sqrt();
    let reach = params.reach_m.min(d);
    let (ux, uy) = if d > 1e-9 {
        (dx / d, dy / d)
    } else {
        (0.0, 0.0)
    };
    let tool = [
        robot.0 + ux * reach,
        robot.1 + uy * reach,
        params.tool_height_m,
    ];
    let (name, _) = hazard::nearest_region(joints, tool);
    let region = hazard::region(name)?;
    Some(hazard::transient_contact(
        region,
        params.max_speed_m_s,
        params.moving_mass_kg,
        params.payload_kg,
    ))
}

/// Phase 3 from a robot's telemetry: its tool where and as fast as it reports, against the
/// body region nearest to it.
pub fn force_from_telemetry(joints: &Joints, state: &RobotState) -> Option<ForceCheck> {
    let t = state.tool.as_ref()?;
    let (name, _) = hazard::nearest_region(joints, [t.x, t.y, t.z]);
    let region = hazard::region(name)?;
    Some(hazard::transient_contact(
        region,
        state.tool_speed_m_s,
        state.moving_mass_kg,
        state.payload_kg,
    ))
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kp(dx: f64) -> Keypoints {
        let mut k = [[0.0; 2]; JOINTS];
        for (i, p) in k.iter_mut().enumerate() {
            *p = [100.0 + dx + i as f64, 200.0 + 10.0 * i as f64];
        }
        k
    }

    #[test]
    fn normalization_is_relative_to_the_last_pelvis_and_height() {
        let w = [kp(0.0), kp(5.0)];
        let n = normalize(&w).expect("finite");
        assert_eq!(n.len(), 2 * JOINTS * 2);
        // Last frame: pelvis at the origin; height 160 px; joint 16 at (16/160, 1).
        let last = &n[JOINTS * 2..];
        assert_eq!((last[0], last[1]), (0.0, 0.0));
        assert!((last[33] - 1.0).abs() < 1e-6 && (last[32] - 0.1).abs() < 1e-6);
        // The first frame is 5 px to the left of the last pelvis.
        assert!((n[0] + 5.0 / 160.0).abs() < 1e-6);
        let mut bad = kp(0.0);
        bad[3][0] = f64::NAN;
        assert!(normalize(&[bad]).is_none());
    }

    #[test]
    fn young_tracks_are_edge_padded_and_stale_ones_forgotten() {
        let mut h = KeypointHistory::default();
        h.step(0, 3, &[(1, kp(0.0))]);
        h.step(1, 3, &[(1, kp(1.0))]);
        let w = h.window(1, 3).expect("track");
        assert_eq!(w.len(), 3);
        assert_eq!((w[0][0][0], w[1][0][0], w[2][0][0]), (100.0, 100.0, 101.0));
        h.step(10, 3, &[(2, kp(0.0))]);
        assert!(h.window(1, 3).is_none(), "unseen for more than a window");
    }

    /// A camera 5 m up at the origin looking straight down (x right = ground x, y down =
    /// ground -y): joints hanging down the camera's z axis stand up on the ground.
    #[test]
    fn camera_axes_from_a_homography_stand_a_body_upright() {
        let (f, c) = (500.0, 320.0);
        // Camera coordinates of ground (X, Y, 0): (X, -Y, 5). Pixel = K · that.
        let g: H3 = [f, 0.0, c * 5.0, 0.0, -f, c * 5.0, 0.0, 0.0, 5.0];
        let axes = ground_axes([f, f, c, c], &g).expect("axes");
        let mut rel = [[0.0; 3]; JOINTS];
        rel[10] = [0.0, 0.0, -1.7]; // head: towards the camera
        rel[3] = [0.0, 0.0, 0.9]; // foot: away from the camera
        let placed = axes.place(&rel, (2.0, 3.0));
        assert!((placed[3][2]).abs() < 1e-9, "the foot is on the ground");
        assert!((placed[10][2] - 2.6).abs() < 1e-9, "{:?}", placed[10]);
        assert!((placed[0][0] - 2.0).abs() < 1e-9 && (placed[0][1] - 3.0).abs() < 1e-9);
    }

    #[test]
    fn the_tool_reaches_towards_the_worker() {
        // A standing body at (1, 0); the robot at the origin reaching 1 m at 1.6 m height.
        let mut j = [[1.0, 0.0, 0.0]; JOINTS];
        for (k, h) in [
            0.95, 0.95, 0.5, 0.08, 0.95, 0.5, 0.08, 1.2, 1.45, 1.55, 1.72, 1.41, 1.13, 0.88, 1.41,
            1.13, 0.88,
        ]
        .iter()
        .enumerate()
        {
            j[k][2] = *h;
        }
        let params = RobotParameters {
            moving_mass_kg: 25.0,
            payload_kg: 2.0,
            max_speed_m_s: 1.0,
            tool_height_m: 1.6,
            reach_m: 1.0,
        };
        let c = force_check(&j, (1.0, 0.0), (0.0, 0.0), &params).expect("region");
        assert_eq!(c.region, "skull/forehead");
        assert!(c.force_n > 0.0 && c.limit_n == 260.0);
    }
}
